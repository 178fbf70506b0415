"""The closed loop reproduces its recorded reference run on the paper course, bit for bit.

Why bit for bit (``rtol = atol = 0``): the closed loop amplifies rounding.  Nudging the
initial forward velocity by 1e-15 m/s moves the recorded columns by up to 1e-4 (closed form)
and 0.1 (QP) relative to max(|value|, 1e-3), and the metrics by up to 1.3e-4 relative, within
the 4.5 s course (``test_reference_detects_a_nudge`` checks that such a nudge is caught).
A tolerance wide enough to absorb a reordered sum would therefore also hide a real change to
the control law; speed work must keep every floating-point operation.  A change that
legitimately changes the loop re-records the file with ``scripts/record_reference.py``
(which also notes the machine and package versions it ran on).
"""

import mujoco
import pytest

from lwhr_qp import sim
from lwhr_qp.reference import (
    REFERENCE_CONFIGS,
    compare_run,
    differences,
    load_reference,
    reference_record,
    reference_steps,
    run_reference,
)

HINT = "if the control law changed on purpose, re-record with scripts/record_reference.py"


@pytest.fixture(scope="module")
def reference():
    return load_reference()


@pytest.mark.slow
@pytest.mark.parametrize("label, strategy, solver", REFERENCE_CONFIGS)
def test_loop_reproduces_reference(reference, label, strategy, solver):
    diffs = compare_run(reference["runs"][label], run_reference(strategy, solver))
    assert not diffs, f"{len(diffs)} differences from the recorded {label} run, e.g. {diffs[:5]} ({HINT})"


@pytest.mark.slow
def test_reference_detects_a_nudge(reference, monkeypatch):
    """A 1e-15 m/s change of the initial velocity is visible: the comparison is not vacuous."""
    reset = mujoco.mj_resetDataKeyframe

    def nudged(m, d, key):
        reset(m, d, key)
        d.qvel[0] += 1e-15

    monkeypatch.setattr(sim.mujoco, "mj_resetDataKeyframe", nudged)
    diffs = compare_run(reference["runs"]["closed-form"], run_reference("closed-form", None))
    assert len(diffs) > 10


def test_reference_file_shape(reference):
    for label, _, _ in REFERENCE_CONFIGS:
        run = reference["runs"][label]
        assert run["steps"] == reference_steps(run["n_steps"])
        assert all(len(v) == len(run["steps"]) for v in run["columns"].values())
        assert "controller_step_us" not in run["metrics"] and "real_time_factor" not in run["metrics"]
        assert run["metrics"]["completed"] is True


def test_reference_steps():
    assert reference_steps(1001, 500) == [0, 500, 1000]
    assert reference_steps(1002, 500) == [0, 500, 1000, 1001]
    assert reference_steps(0) == []


def test_differences():
    rec = {"a": 1.0, "b": [1.0, 2.0], "s": "qp", "n": None, "d": {"x": 0.5}}
    assert differences(rec, {**rec, "new_key": 3.0}) == []  # new metrics do not invalidate
    assert differences(rec, {**rec, "a": 1.0 + 2e-16}) == ["a: recorded 1.0, now 1.0000000000000002"]
    assert differences(rec, {**rec, "a": 1.0 + 1e-10}, rtol=1e-9) == []
    assert differences(rec, {**rec, "b": [1.0]}) != []
    assert differences(rec, {**rec, "s": "closed-form"}) != []
    assert differences(rec, {**rec, "d": {"x": 0.25}}) == ["d.x: recorded 0.5, now 0.25"]
    missing = dict(rec)
    del missing["a"]
    assert differences(rec, missing) == ["a: missing"]


def test_reference_record_drops_timing():
    class Fake:
        metrics = {"completed": True, "controller_step_us": {"median": 1.0}, "real_time_factor": 5.0, "x": (1, 2)}
        log = {c: [float(k) for k in range(3)] for c in ("t_s",)}

    import lwhr_qp.reference as R

    cols = R.REFERENCE_COLUMNS
    try:
        R.REFERENCE_COLUMNS = ("t_s",)
        rec = reference_record(Fake())
    finally:
        R.REFERENCE_COLUMNS = cols
    assert rec["metrics"] == {"completed": True, "x": [1, 2]}
    assert rec["steps"] == [0, 2] and rec["columns"]["t_s"] == [0.0, 2.0]
