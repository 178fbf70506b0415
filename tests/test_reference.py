"""The closed loop reproduces its recorded reference run on the paper course, to a stated tolerance.

The tolerance (``lwhr_qp.reference``: ``EARLY_RTOL`` on the columns of the first ``EARLY_STEPS``
steps, ``METRIC_RTOL`` on the metrics) is measured, not guessed: the closed loop amplifies
rounding, so a nudge of the initial forward velocity by 1e-15 m/s, the size of a reordered sum,
moves the columns after the first panel by up to 1e-4 (closed form) and 0.1 (QP) relative and
the metrics by up to 1.3e-4, but the columns of the first 2 s by about 1e-11 at most.
``test_reference_tolerates_a_nudge`` checks that such a nudge passes; the tests below it check
that a 1 % change of one gain and a flipped sign of the smallest term of the forward command
are caught, so the comparison is not vacuous.  A change that legitimately changes the loop
re-records the file with ``scripts/record_reference.py`` (which also notes the machine and
package versions it ran on).
"""

import dataclasses

import mujoco
import pytest

from lwhr_qp import controller, sim
from lwhr_qp.reference import (
    DEFAULT_LOOP_CONFIGS,
    EARLY_STEPS,
    REFERENCE_CONFIGS,
    REFERENCE_GAINS,
    compare_run,
    compare_run_within_tolerance,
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
    diffs = compare_run_within_tolerance(reference["runs"][label], run_reference(strategy, solver))
    assert not diffs, f"{len(diffs)} differences from the recorded {label} run, e.g. {diffs[:5]} ({HINT})"


@pytest.mark.slow
@pytest.mark.parametrize("label, strategy, solver", DEFAULT_LOOP_CONFIGS)
def test_default_loop_reproduces_reference(reference, label, strategy, solver):
    """The default loop (flight handling) has its own entry; the entries above are the two-contact loop's."""
    run = run_reference(strategy, solver, flight_handling=True)
    assert run.metrics["flight_handling"] is True and reference["runs"][label]["metrics"]["flight_handling"] is True
    diffs = compare_run_within_tolerance(reference["runs"][label], run)
    assert not diffs, f"{len(diffs)} differences from the recorded {label} run, e.g. {diffs[:5]} ({HINT})"


@pytest.mark.slow
def test_reference_tolerates_a_nudge(reference, monkeypatch):
    """A 1e-15 m/s change of the initial velocity (rounding-sized) changes the run, but within the tolerance."""
    reset = mujoco.mj_resetDataKeyframe

    def nudged(m, d, key):
        reset(m, d, key)
        d.qvel[0] += 1e-15

    monkeypatch.setattr(sim.mujoco, "mj_resetDataKeyframe", nudged)
    run = run_reference("closed-form", None)
    recorded = reference["runs"]["closed-form"]
    assert len(compare_run(recorded, run)) > 10  # bit for bit, the nudge is visible ...
    assert compare_run_within_tolerance(recorded, run) == []  # ... and within the stated tolerance


def _caught(recorded, run) -> tuple[list[str], list[str]]:
    diffs = compare_run_within_tolerance(recorded, run)
    return [d for d in diffs if d.startswith("columns")], [d for d in diffs if d.startswith("metrics")]


@pytest.mark.slow
def test_reference_catches_a_one_percent_gain_change(reference, monkeypatch):
    """K_P,o (31) of the reference entries' gains 1 % higher: both the early columns and the metrics see it."""
    tuned = controller.GAIN_SETS[REFERENCE_GAINS]
    faster = dataclasses.replace(tuned, kp_o=tuple(1.01 * k for k in tuned.kp_o))
    monkeypatch.setitem(controller.GAIN_SETS, REFERENCE_GAINS, faster)
    columns, metrics = _caught(reference["runs"]["closed-form"], run_reference("closed-form", None))
    assert columns and metrics


@pytest.mark.slow
def test_reference_catches_a_flipped_small_term(reference, monkeypatch):
    """The "- a" of the forward command (Sec. IV-B, 1 N s^2/m times a filtered acceleration) as "+ a"."""
    tuned = controller.GAIN_SETS[REFERENCE_GAINS]
    flipped = dataclasses.replace(tuned, accel_feedback=-tuned.accel_feedback)
    monkeypatch.setitem(controller.GAIN_SETS, REFERENCE_GAINS, flipped)
    columns, metrics = _caught(reference["runs"]["qp proxqp-native"], run_reference("qp", "proxqp-native"))
    assert columns and metrics


def test_early_steps_are_recorded(reference):
    """The tight part of the comparison holds several recorded steps, the first among them."""
    steps = reference["runs"]["closed-form"]["steps"]
    assert [s for s in steps if s <= EARLY_STEPS] == [0, 500, 1000, 1500, 2000]


def test_reference_file_shape(reference):
    for label, _, _ in REFERENCE_CONFIGS + DEFAULT_LOOP_CONFIGS:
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


def test_noise_peaks_are_left_out_of_the_metric_comparison():
    """Only the peak and return time of an axis whose recorded error stayed inside the recovery band go."""
    from lwhr_qp.reference import _without_noise_peaks

    entry = {"panel": 1, "peak_pitch_deg": 8.5, "pitch_return_s": 0.3, "pitch_settle_s": 0.4,
             "peak_yaw_deg": 0.006, "yaw_return_s": 0.21, "yaw_settle_s": 0.0}  # fmt: skip
    metrics = {"panel_recovery_s": [entry], "fell": False}
    out = _without_noise_peaks(metrics)
    assert out["panel_recovery_s"] == [{"panel": 1, "peak_pitch_deg": 8.5, "pitch_return_s": 0.3,
                                        "pitch_settle_s": 0.4, "yaw_settle_s": 0.0}]  # fmt: skip
    assert out["fell"] is False and metrics["panel_recovery_s"][0] is entry and "peak_yaw_deg" in entry
    # judged by the recorded peak: a rerun whose noise peak grew past the band is still left out
    grown = {"panel_recovery_s": [{**entry, "peak_yaw_deg": 2.5}], "fell": False}
    assert "peak_yaw_deg" not in _without_noise_peaks(grown, metrics)["panel_recovery_s"][0]
