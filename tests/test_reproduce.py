"""``lwhr-qp reproduce``: the docs' quoted numbers against docs/results, the marker check itself, and the
quick run (the CI check: it regenerates a subset and compares the docs' numbers with it)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from lwhr_qp.studies import reproduce as rp

DOCS = Path(__file__).resolve().parent.parent / "docs"


def test_every_quoted_number_matches_docs_results():
    results = rp.load_results(DOCS / "results")
    assert set(rp.STUDIES) <= set(results), "docs/results lacks a study: run `make reproduce`"
    for name, data in results.items():
        st = data["stamp"]
        assert st["version"] and st["commit"] and st["date"] and st["command"].startswith("lwhr-qp reproduce")
        assert st["quick"] is False, f"docs/results/{name}.json is from a --quick run"
    quoted = [q for name in rp.DOC_FILES for q in rp.quoted_numbers(DOCS / name)]
    assert len(quoted) > 100  # the docs quote their numbers through markers
    assert rp.check_docs(DOCS, results) == []


def test_reproduction_md_is_at_most_400_lines():
    assert len((DOCS / "REPRODUCTION.md").read_text().splitlines()) <= 400


def _doc(tmp_path, text: str) -> Path:
    (tmp_path / "REPRODUCTION.md").write_text(text)
    return tmp_path


def test_check_docs_compares_to_the_printed_digits(tmp_path):
    results = {"paper": {"cf": {"v": 2.7596, "ok": True, "roll": [7.5024]}}, "rank": {"n": 5}}
    good = "v <!--r:paper/cf/v-->2.76 m/s, <!--r:paper/cf/v*100-->276 cm/s, <!--r:paper/cf/ok-->true, " \
           "<!--r:paper/cf/roll/0-->7.5 deg, rank <!--r:rank/n-->5"
    assert rp.check_docs(_doc(tmp_path, good), results) == []
    # one digit off in the last place, a scale forgotten, a wrong flag, a key that is not there
    for bad in ("<!--r:paper/cf/v-->2.75", "<!--r:paper/cf/v-->276", "<!--r:paper/cf/ok-->false",
                "<!--r:paper/cf/speed-->2.76", "<!--r:rank/n-->4"):  # fmt: skip
        lines = rp.check_docs(_doc(tmp_path, bad), results)
        assert len(lines) == 1 and "REPRODUCTION.md:1:" in lines[0], bad


def test_check_docs_with_tolerances_names_unquoted_keys(tmp_path):
    results = {"paper": {"cf": {"v": 2.7596, "w": 1.0}}}
    docs = _doc(tmp_path, "<!--r:paper/cf/v-->2.78 and <!--r:paper/cf/w-->3")
    # 2.78 is within 0.02 (+ its rounding) of 2.7596; w is not in the tolerance table, so not compared
    assert rp.check_docs(docs, results, {"paper/cf/v": 0.02}) == []
    assert len(rp.check_docs(docs, results, {"paper/cf/v": 0.01})) == 1
    lines = rp.check_docs(docs, results, {"paper/cf/v": 0.02, "paper/cf/x": 0.0})
    assert len(lines) == 1 and lines[0].startswith("paper/cf/x: checked by --quick but quoted in none")


def test_quick_checks_are_quoted_and_generated_by_the_quick_studies():
    results = rp.load_results(DOCS / "results")
    for key, tol in rp.QUICK_CHECKS:
        assert key.split("/")[0] in rp.QUICK and tol >= 0
        rp.lookup(results, key)  # the full run has every key the quick run checks


def test_quick_refuses_to_replace_a_full_run(tmp_path):
    (tmp_path / "results").mkdir()
    full = tmp_path / "results" / "paper.json"
    full.write_text(json.dumps({"stamp": {"quick": False}, "closed-form": {}}))
    before = full.read_text()
    with pytest.raises(rp.InvalidInputError, match="full run"):
        rp.reproduce(tmp_path, quick=True, progress=False)
    assert full.read_text() == before and not (tmp_path / "figures").exists()


def test_only_rejects_unknown_studies():
    with pytest.raises(rp.InvalidInputError, match="--only"):
        rp.parse_only("paper,nosuch")


def test_reproduce_quick_regenerates_and_checks_the_docs(tmp_path, capsys):
    from lwhr_qp.cli import main

    rc = main(["reproduce", "--quick", "--out", str(tmp_path / "r"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 0, err
    names = sorted(p.stem for p in (tmp_path / "r" / "results").glob("*.json"))
    assert names == sorted(rp.QUICK)
    data = json.loads((tmp_path / "r" / "results" / "paper.json").read_text())
    assert data["stamp"]["quick"] is True and data["stamp"]["command"].startswith("lwhr-qp reproduce")
    assert (tmp_path / "r" / "figures" / "paper_wbc_fig7.png").stat().st_size > 1000
    assert not list((tmp_path / "r").rglob(".*.tmp*"))  # no temporary file left


def _fake_study(fail):
    def study(ctx):
        ctx.figure("fake.png", lambda p: Path(p).write_bytes(b"png"))
        if fail is not None:
            raise fail
        return {"value": 1.0}

    return study


@pytest.mark.parametrize("fail", [None, ValueError("boom"), KeyboardInterrupt()])
def test_a_study_publishes_its_figures_with_its_json(fail, tmp_path, monkeypatch):
    """A study's figures land with its JSON: a failed or interrupted one (SIGINT/SIGTERM) publishes none
    (its figure once landed before its JSON), and an interrupted one leaves no folder in a new --out."""
    monkeypatch.setattr(rp, "STUDIES", {"fake": (_fake_study(fail), True, "lwhr-qp fake")})
    out = tmp_path / "new" / "r"
    if isinstance(fail, KeyboardInterrupt):
        with pytest.raises(KeyboardInterrupt):
            rp.reproduce(out, progress=False)
        assert not (tmp_path / "new").exists()
        return
    if fail is None:
        rp.reproduce(out, progress=False)
        assert (out / "figures" / "fake.png").read_bytes() == b"png"
        assert json.loads((out / "results" / "fake.json").read_text())["value"] == 1.0
    else:
        with pytest.raises(rp.ReproduceError, match="boom"):
            rp.reproduce(out, progress=False)
        assert sorted(p.name for p in out.iterdir()) == []  # no figure, no JSON, no empty sub-folder
    assert not list(out.rglob(".*.tmp*"))
