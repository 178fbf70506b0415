"""`lwhr-qp scan --task-layer` and `--friction-range` (scan and evaluate), and `scripts/scan_holdout.py`
reading the scan's task layer and friction range back.

The layer a run used is checked from its result, not from the spec's label: a record's tracking
error equals a direct simulation with the friction-aware layer and differs from the paper
layer's (at mu = 0.3 the layer's cap on the forward force binds from the start on flat ground,
docs/TASK_LAYER.md, (C2)).
"""

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from lwhr_qp.cli import main
from lwhr_qp.sim import RunConfig, simulate
from lwhr_qp.studies import evaluate as ev
from lwhr_qp.studies.stress import JOURNAL_NAME
from lwhr_qp.terrain import load_course

ROOT = Path(__file__).resolve().parents[1]
DUR = 0.3  # s: long enough for the two layers' forward commands to part


def _rms_deg(course, task_layer, gains="hand-tuned", strategy="closed-form", flight_handling=True):
    """The combined RMS orientation error (deg) of a direct run, computed from its log."""
    res = simulate(RunConfig(course, strategy=strategy, gains=gains, duration_s=DUR, task_layer=task_layer,
                             flight_handling=flight_handling, settle=False))  # fmt: skip
    phi = [np.degrees(res.log[f"phi_{k}_rad"]) for k in ("roll", "pitch", "yaw")]
    return math.sqrt(sum(np.mean(p**2) for p in phi))


def test_friction_range_redraws_only_the_friction():
    """Course k of a seed keeps its geometry and pushes; its friction moves to LO + (HI - LO) u, with u the
    same uniform draw as in the default range 0.6-1.0 (rounded to 3 decimals in both)."""
    assert ev.ranges_with_friction(None) == ev.RANGES and ev.RANGES["friction"] == [0.6, 1.0]
    base = ev.random_courses(40, 3)
    low = ev.random_courses(40, 3, ev.ranges_with_friction((0.3, 0.45)))
    for b, c in zip(base, low):
        b, c = b["course"], c["course"]
        assert {k: v for k, v in b.items() if k != "friction"} == {k: v for k, v in c.items() if k != "friction"}
        u = (b["friction"] - 0.6) / 0.4
        assert 0.3 <= c["friction"] <= 0.45
        assert c["friction"] == pytest.approx(0.3 + 0.15 * u, abs=1.1e-3)
    spread = [c["course"]["friction"] for c in low]
    assert max(spread) - min(spread) > 0.1  # drawn across the range, not pinned to an end
    fixed = ev.random_courses(3, 3, ev.ranges_with_friction((0.35, 0.35)))
    assert [c["course"]["friction"] for c in fixed] == [0.35] * 3
    assert ev.parse_friction_range(" 0.35 , 0.6 ") == (0.35, 0.6)


BAD_RANGES = {"one value": "0.6", "reversed": "1.0,0.5", "zero": "0,1", "text": "a,b", "nan": "nan,1",
              "too high": "0.5,20", "three": "0.3,0.4,0.5"}  # fmt: skip


@pytest.mark.parametrize("command", ["evaluate", "scan"])
@pytest.mark.parametrize("case", sorted(BAD_RANGES))
def test_bad_friction_range_exits_2_with_one_line(command, case, tmp_path, capsys):
    args = [command, "--friction-range", BAD_RANGES[case], "--random", "1", "--out", str(tmp_path / "o"), "--quiet"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--friction-range" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_scan_runs_the_named_task_layer_and_records_it(tmp_path):
    out = tmp_path / "scan"
    args = ["scan", "--task-layer", "friction-aware", "--friction-range", "0.3,0.3", "--random", "1", "--seed", "5",
            "--strategies", "closed-form", "--orientation", "100/30,150/45", "--position", "200/60",
            "--duration", str(DUR), "--workers", "1", "--quiet", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    rep = json.loads((out / "scan.json").read_text())
    assert rep["task_layer"] == "friction-aware" and rep["ranges"]["friction"] == [0.3, 0.3]
    assert [c["course"]["friction"] for c in rep["course_definitions"]] == [0.3]
    # the layer's default (hand-tuned, 100/30 with the shared position task) is found on the grid and compared
    assert rep["layer_default_gains"] == "hand-tuned"
    d = rep["layer_default"]
    assert (d["kp_o"], d["kd_o"], d["kp_i"], d["kd_i"]) == (100.0, 30.0, 200.0, 60.0)
    assert rep["best_is_layer_default"] == (rep["best"] == d)
    assert set(rep["layer_default_against_best"]) == {"row_only", "other_only", "p_value"}
    journal = [json.loads(x) for x in (out / JOURNAL_NAME).read_text().splitlines()]
    (other,) = rep["layer_default_against_each"]  # against 150/45, counted from the journal by hand
    done = {j["spec"]["gains"]["kp_o"][0]: j["record"]["completed"] and not j["record"]["error"] for j in journal}
    assert (other["kp_o"], other["kd_o"]) == (150.0, 45.0)
    assert (other["row_only"], other["other_only"]) == (int(done[100.0] and not done[150.0]),
                                                        int(done[150.0] and not done[100.0]))  # fmt: skip
    assert len(journal) == 2 and all(j["spec"]["task_layer"] == "friction-aware" for j in journal)
    course = load_course(rep["course_definitions"][0])
    (rec,) = [j["record"] for j in journal if j["spec"]["gains"]["kp_o"][0] == 100.0]
    mine, paper = _rms_deg(course, "friction-aware"), _rms_deg(course, "paper")
    assert rec["rms_orientation_deg"] == pytest.approx(mine, rel=1e-9)
    assert abs(paper - mine) > 1e-4 * mine  # the check above can tell the two layers apart
    row = next(r for r in rep["rows"] if r["kp_o"] == 100.0)
    assert row["rms_orientation_deg"] == pytest.approx(mine, rel=1e-9)
    # without --task-layer the scan is the paper layer's, compared with tuned (unchanged)
    out2 = tmp_path / "scan-paper"
    assert main([*args[:1], *args[3:-1], str(out2)]) == 0
    rep2 = json.loads((out2 / "scan.json").read_text())
    assert rep2["task_layer"] == "paper" and rep2["layer_default_gains"] == "tuned"
    assert rep2["layer_default"] == rep2["tuned"] and rep2["tuned"]["kp_o"] == 150.0
    # scripts/scan_union.py: one scan pooled alone is that scan; scans of two layers are not pooled
    union = _script("scan_union")
    assert union.main([str(out), "--out", str(tmp_path / "u.json")]) == 0
    u = json.loads((tmp_path / "u.json").read_text())
    assert u["rows"] == rep["rows"] and u["layer_default_against_each"] == rep["layer_default_against_each"]
    with pytest.raises(SystemExit, match="task_layer differs"):
        union.main([str(out), str(out2), "--out", str(tmp_path / "u2.json")])


def test_evaluate_records_its_friction_range(tmp_path):
    out = tmp_path / "e"
    args = ["evaluate", "--friction-range", "0.4,0.5", "--random", "2", "--seed", "5", "--strategies", "closed-form",
            "--duration", "0.2", "--workers", "1", "--quiet", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    rep = json.loads((out / "evaluate.json").read_text())
    assert rep["ranges"]["friction"] == [0.4, 0.5] and rep["ranges"]["slope_deg"] == ev.RANGES["slope_deg"]
    got = [c["course"]["friction"] for c in rep["course_definitions"]]
    assert all(0.4 <= f <= 0.5 for f in got)
    assert got == [c["course"]["friction"] for c in ev.random_courses(2, 5, ev.ranges_with_friction((0.4, 0.5)))]


def _script(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _holdout_module():
    return _script("scan_holdout")


def test_scan_holdout_uses_the_scans_task_layer_and_friction(tmp_path):
    holdout = _holdout_module()
    best = {"kp_o": 100.0, "kd_o": 30.0, "kp_i": 200.0, "kd_i": 60.0}  # = hand-tuned
    scan = {"seed": 2000, "best": best, "flight_handling": True, "task_layer": "friction-aware",
            "ranges": ev.ranges_with_friction((0.3, 0.3))}  # fmt: skip
    (tmp_path / "scan.json").write_text(json.dumps(scan))
    common = ["--scan", str(tmp_path / "scan.json"), "--strategies", "closed-form", "--duration", str(DUR),
              "--workers", "1"]  # fmt: skip
    assert holdout.main([*common, "--random", "1", "--seed", "5", "--out", str(tmp_path / "held")]) == 0
    rep = json.loads((tmp_path / "held" / "evaluate.json").read_text())
    assert rep["task_layer"] == "friction-aware" and rep["ranges"]["friction"] == [0.3, 0.3]
    (c,) = rep["course_definitions"]
    assert c["course"]["friction"] == 0.3
    (j,) = [json.loads(x) for x in (tmp_path / "held" / JOURNAL_NAME).read_text().splitlines()]
    assert j["record"]["rms_orientation_deg"] == pytest.approx(_rms_deg(load_course(c), "friction-aware"), rel=1e-9)
    # --paper: the paper course at the named friction, the layer's default beside the scan's best
    assert holdout.main([*common, "--paper", "--friction", "0.35", "--out", str(tmp_path / "paper")]) == 0
    pc = json.loads((tmp_path / "paper" / "paper_course.json").read_text())
    assert pc["task_layer"] == "friction-aware" and pc["friction"] == 0.35 and list(pc["by_gains"]) == [
        "hand-tuned", "scan-best"]  # fmt: skip
    paper = load_course("paper").with_friction(0.35)
    want = _rms_deg(paper, "friction-aware")
    assert pc["by_gains"]["hand-tuned"]["closed-form"]["rms_orientation_deg"] == pytest.approx(want, rel=1e-9)
    assert pc["by_gains"]["scan-best"]["closed-form"]["rms_orientation_deg"] == pytest.approx(want, rel=1e-9)
    # a scan.json without the keys (written before them) is the paper layer's, on the default friction range
    old = {k: v for k, v in scan.items() if k not in ("task_layer", "ranges")}
    (tmp_path / "old.json").write_text(json.dumps(old))
    common[1] = str(tmp_path / "old.json")
    assert holdout.main([*common, "--random", "1", "--seed", "5", "--out", str(tmp_path / "held-old")]) == 0
    rep = json.loads((tmp_path / "held-old" / "evaluate.json").read_text())
    assert rep["task_layer"] == "paper" and rep["ranges"]["friction"] == ev.RANGES["friction"]
    assert rep["course_definitions"] == ev.random_courses(1, 5)


def test_scan_holdout_rejects_a_bad_friction_range(tmp_path):
    holdout = _holdout_module()
    (tmp_path / "scan.json").write_text(json.dumps({"seed": 2000, "best": {}}))
    with pytest.raises(SystemExit, match="--friction-range"):
        holdout.main(["--scan", str(tmp_path / "scan.json"), "--friction-range", "1,0.2"])
