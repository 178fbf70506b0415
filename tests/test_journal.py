"""A sweep's journal (``records.jsonl``) is append-only: nothing a later command does loses it, a line
it cannot read is reported and its run rerun, and ``--resume`` reruns exactly the unfinished runs."""

import csv
import dataclasses
import json
import os
from pathlib import Path

import pytest

from lwhr_qp.cli import main
from lwhr_qp.studies.stress import JOURNAL_NAME, JournalError, build_specs, read_journal, run_sweep, write_stress

from .crashy import fake_run, must_not_run, nan_run
from .test_hardening import one_line_error

SPECS = build_specs("flat", [0.8, 1.0], [("closed-form", None)], [None], duration_s=0.3)
STRESS = ["stress", "--quiet", "--friction", "0.8,1.0", "--strategies", "closed-form", "--course", "flat",
          "--duration", "0.3", "--workers", "1"]  # fmt: skip


def line(spec, rec) -> bytes:
    return (json.dumps({"spec": dataclasses.asdict(spec), "record": rec}) + "\n").encode()


def done(spec) -> dict:
    rec = fake_run(spec)
    del rec["rerun"]
    return rec


# each: the journal's bytes for SPECS[1] (SPECS[0] has a finished record before it); True: a warning line
SECOND = {
    "failed": (lambda s: line(s, {**done(s), "completed": False, "error": "ValueError: bad"}), False),
    "interrupted": (lambda s: line(s, {**done(s), "error": "interrupted"}), False),
    "nan": (lambda s: line(s, {**done(s), "max_slip_speed_mps": float("nan")}), True),
    "infinity": (lambda s: line(s, {**done(s), "max_friction_ratio": float("inf")}), True),
    "empty record": (lambda s: line(s, {}), True),
    "record not a dict": (lambda s: line(s, [1, 2]), True),
    "completed a string": (lambda s: line(s, {**done(s), "completed": "yes"}), True),
    "fallbacks a float": (lambda s: line(s, {**done(s), "fallbacks": 0.5}), True),
    "missing field": (lambda s: line(s, {k: v for k, v in done(s).items() if k != "sim_time_s"}), True),
    "another run's friction": (lambda s: line(s, {**done(s), "friction": 0.3}), True),
    "duplicated key": (lambda s: line(s, done(s))[:-2] + b', "record": ' + json.dumps(done(s)).encode() + b"}\n",
                       True),
    "non-utf8": (lambda s: line(s, {**done(s), "strategy": "closed-form\udcff"}).replace(b"\\udcff", b"\xff"), True),
    "cut short": (lambda s: line(s, done(s))[:40], True),
    "not json": (lambda s: b"{spec: 1}\n", True),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(SECOND))
def test_resume_reruns_exactly_the_unfinished_records(case, tmp_path):
    """The finished record is kept (its runner would raise), the other is rerun; the journal only grows."""
    journal = tmp_path / JOURNAL_NAME
    make, warned = SECOND[case]
    old = line(SPECS[0], done(SPECS[0])) + make(SPECS[1])
    journal.write_bytes(old)
    warnings = []
    recs = run_sweep(SPECS, workers=1, progress=False, runner=fake_run, journal=journal, resume=True,
                     warn=warnings.append)  # fmt: skip
    assert recs[0] == done(SPECS[0]) and recs[1]["rerun"] is True
    assert len(warnings) == int(warned) and all(JOURNAL_NAME in w and "line 2" in w for w in warnings), warnings
    new = journal.read_bytes()
    assert new.startswith(old)  # append-only: not one byte of the old journal changed
    assert read_journal(journal, SPECS, problems=[]) == dict(enumerate(recs))  # the new line is read back
    # every spec finished now: a second resume runs nothing (the runner would raise) and warns as before
    assert run_sweep(SPECS, workers=1, progress=False, runner=must_not_run, journal=journal, resume=True,
                     warn=warnings.append) == recs  # fmt: skip


def test_a_later_failed_line_of_a_spec_decides(tmp_path):
    journal = tmp_path / JOURNAL_NAME
    journal.write_bytes(
        b"".join(line(s, done(s)) for s in SPECS) + line(SPECS[0], {**done(SPECS[0]), "error": "interrupted"})
    )
    assert set(read_journal(journal, SPECS)) == {1}


def test_non_finite_results_are_never_written(tmp_path):
    """A run whose numbers come back NaN or Infinity: empty fields in stress.csv, null in the journal."""
    journal = tmp_path / JOURNAL_NAME
    recs = run_sweep(SPECS[:1], workers=1, progress=False, runner=nan_run, journal=journal)
    assert recs[0]["max_friction_ratio"] is None and recs[0]["max_slip_speed_mps"] is None
    write_stress(tmp_path, recs, {}, {})
    text = (tmp_path / "stress.csv").read_text() + journal.read_text()
    assert not any(w in text.lower() for w in ("nan", "inf")), text
    row = next(csv.DictReader(open(tmp_path / "stress.csv")))
    assert row["max_friction_ratio"] == "" and row["max_slip_speed_mps"] == ""


def _finished(folder):
    """A finished sweep's folder (its files' content is the command's business alone: any bytes do)."""
    folder.mkdir()
    files = {JOURNAL_NAME: b"".join(line(s, done(s)) for s in SPECS), "stress.json": b'{"runs": []}\n',
             "stress.csv": b"old\n", "stress.png": b"old"}  # fmt: skip
    for name, data in files.items():
        (folder / name).write_bytes(data)
    return files


@pytest.mark.parametrize(("address", "resume"), [("tcp://127.0.0.1:1", True), ("nonsense::", False)])
def test_bad_dask_address_leaves_a_finished_sweep_untouched(address, resume, tmp_path, capsys):
    pytest.importorskip("distributed")
    out = tmp_path / "s"
    files = _finished(out)
    args = [*STRESS, "--dask", address, "--out", str(out)] + (["--resume"] if resume else [])
    assert main(args) == 2
    one_line_error(capsys.readouterr().err, f"--dask {address}")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == files  # byte-identical, nothing added
    new = tmp_path / "new" / "deeper"
    assert main([*STRESS, "--dask", address, "--out", str(new)]) == 2
    assert not (tmp_path / "new").exists()  # no empty journal, no folder left


def test_a_new_sweep_on_a_finished_folder_appends(tmp_path, capsys, monkeypatch):
    """Without --resume every run is rerun, and its records go after the old ones."""
    import lwhr_qp.studies.stress as stress

    out = tmp_path / "s"
    files = _finished(out)
    monkeypatch.setattr(stress, "run_one", fake_run)
    assert main([*STRESS, "--out", str(out)]) == 0
    journal = (out / JOURNAL_NAME).read_bytes()
    assert journal.startswith(files[JOURNAL_NAME]) and len(journal.splitlines()) == 4
    assert json.loads((out / "stress.json").read_text())["runs"][0]["rerun"] is True


def test_bad_lines_through_the_cli_are_one_warning(tmp_path, capsys, monkeypatch):
    import lwhr_qp.studies.stress as stress

    out = tmp_path / "s"
    out.mkdir()
    (out / JOURNAL_NAME).write_bytes(line(SPECS[0], {}) + b"\xff\xfe\n" + line(SPECS[1], done(SPECS[1]))[:30])
    monkeypatch.setattr(stress, "run_one", fake_run)
    assert main([*STRESS, "--out", str(out), "--resume"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning:") and "3 unreadable line" in err[0], err
    assert "not UTF-8" in err[0] and "cut short" in err[0]
    runs = json.loads((out / "stress.json").read_text())["runs"]
    assert [r["rerun"] for r in runs] == [True, True]


def _unblock_later(fifo, seconds=30.0):
    """From ``seconds`` on, keep opening both ends of ``fifo``: a command blocked opening it fails the
    test instead of hanging it.  Returns the event that stops it."""
    import threading

    stop = threading.Event()

    def open_both():
        while not stop.wait(0.5):
            for flags in (os.O_RDONLY, os.O_WRONLY):
                try:
                    os.close(os.open(fifo, flags | os.O_NONBLOCK))
                except OSError:
                    pass

    timer = threading.Timer(seconds, open_both)
    timer.daemon = True
    timer.start()
    return stop


KINDS = {"fifo": "FIFO", "folder": "folder", "symlink to a fifo": "FIFO", "symlink to a folder": "folder",
         "symlink to /dev/full": "device"}  # fmt: skip


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_a_journal_that_is_not_a_file_is_refused(kind, tmp_path, capsys):
    """One line naming the journal, at once (a FIFO used to block the command forever)."""
    out = tmp_path / "s"
    out.mkdir()
    target = out / JOURNAL_NAME if not kind.startswith("symlink") else tmp_path / "elsewhere"
    if kind.endswith("/dev/full"):
        target = Path("/dev/full")
        if not target.exists():
            pytest.skip("no /dev/full")
    else:
        os.mkfifo(target) if kind.endswith("fifo") else target.mkdir()
    if kind.startswith("symlink"):
        (out / JOURNAL_NAME).symlink_to(target)
    stop = _unblock_later(target) if kind.endswith("fifo") else None
    try:
        for resume in ([], ["--resume"]):
            assert main([*STRESS, "--out", str(out), *resume]) == 2
            one_line_error(capsys.readouterr().err, JOURNAL_NAME)
    finally:
        if stop is not None:
            stop.set()
    assert sorted(p.name for p in out.iterdir()) == [JOURNAL_NAME]
    with pytest.raises(JournalError, match=KINDS[kind]):
        read_journal(out / JOURNAL_NAME, SPECS)


# ---------------------------------------------------------------- summaries count every run
def test_evaluate_completion_rate_counts_the_runs_that_raised():
    """Three courses: one completed, one fell, one raised.  The rate is 1/3 (a denominator without
    the raised run would give 1/2); the speed and pitch are the completed run's alone."""
    from lwhr_qp.studies import evaluate as ev
    from lwhr_qp.studies.stress import _failed_record

    courses = ev.random_courses(3, 5)
    strategies = ev.strategy_labels("closed-form")
    specs = ev.build_specs(courses, strategies, ["tuned"], duration_s=0.3)
    extra = {"max_abs_roll_deg": 1.0, "max_abs_yaw_deg": 1.0, "rms_orientation_deg": 1.0, "rms_torque_nm": 1.0,
             "avg_com_speed_window_mps": 1.0}  # fmt: skip
    ok = {**fake_run(specs[0]), **extra, "avg_com_speed_mps": 2.5, "max_abs_pitch_deg": 3.0}
    fell = {**fake_run(specs[1]), **extra, "completed": False, "fell": True, "max_abs_pitch_deg": 50.0}
    raised = _failed_record(specs[2], "ValueError: boom")
    recs = ev.label_records(specs, [ok, fell, raised], strategies)
    s = ev.summarise(recs, strategies, ["tuned"])["tuned"]["closed-form"]
    assert (s["completed"], s["total"], s["failed_runs"]) == (1, 3, 1)
    assert s["completion_rate"] == pytest.approx(1 / 3)
    assert s["not_completed"] == sorted(c["course"]["name"] for c in courses[1:])
    assert s["median_avg_speed_mps"] == 2.5 and s["worst_pitch_deg"] == 3.0 and s["worst_pitch_deg_all_runs"] == 50.0


def test_evaluate_records_resume_only_with_their_extra_fields(tmp_path):
    from lwhr_qp.studies import evaluate as ev

    specs = ev.build_specs(ev.random_courses(1, 5), ev.strategy_labels("closed-form"), ["tuned"], duration_s=0.3)
    full = {**done(specs[0]), **{k: 1.0 for k in ev.EXTRA_FIELDS}}
    journal = tmp_path / JOURNAL_NAME
    for rec, kept in ((full, True), ({**full, "rms_torque_nm": "1"}, False),
                      ({k: v for k, v in full.items() if k != "max_abs_pitch_deg"}, False)):  # fmt: skip
        journal.write_bytes(line(specs[0], rec))
        problems = []
        assert bool(read_journal(journal, specs, ev.EXTRA_FIELDS, problems)) is kept and len(problems) == int(not kept)


EVALUATE = ["evaluate", "--quiet", "--random", "1", "--strategies", "closed-form", "--duration", "0.3",
            "--workers", "1"]  # fmt: skip


def test_evaluate_shares_the_journal_checks(tmp_path, capsys):
    """evaluate's journal is the sweep's: an unreachable --dask leaves a finished evaluate folder byte for
    byte as it was (evaluate.json once went first), and a FIFO journal is one line, not a hang."""
    pytest.importorskip("distributed")
    out = tmp_path / "e"
    out.mkdir()
    files = {JOURNAL_NAME: b"finished\n", "evaluate.json": b"{}\n", "evaluate.csv": b"old\n", "evaluate.png": b"old"}
    for name, data in files.items():
        (out / name).write_bytes(data)
    for resume in ([], ["--resume"]):
        assert main([*EVALUATE, "--dask", "tcp://127.0.0.1:1", "--out", str(out), *resume]) == 2
        one_line_error(capsys.readouterr().err, "--dask tcp://127.0.0.1:1")
        assert {p.name: p.read_bytes() for p in out.iterdir()} == files
    fifo_out = tmp_path / "f"
    fifo_out.mkdir()
    os.mkfifo(fifo_out / JOURNAL_NAME)
    stop = _unblock_later(fifo_out / JOURNAL_NAME)
    try:
        assert main([*EVALUATE, "--out", str(fifo_out), "--resume"]) == 2
    finally:
        stop.set()
    one_line_error(capsys.readouterr().err, "FIFO")
    assert sorted(p.name for p in fifo_out.iterdir()) == [JOURNAL_NAME]
