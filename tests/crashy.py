"""A worker function for the stress tests: kills its process for one friction value."""

import os

from lwhr_qp.studies.stress import run_one

CRASH_FRICTION = 0.123


def crash_or_run(spec):
    if spec.friction == CRASH_FRICTION:
        os._exit(3)  # a hard crash: the process dies, the pool breaks
    return run_one(spec)


def must_not_run(spec):
    raise AssertionError(f"ran {spec} although its record was finished")


def tagged_run(spec):
    rec = run_one(spec)
    rec["rerun"] = True
    return rec


STARTED_DIR_ENV = "LWHR_QP_TEST_STARTED_DIR"


def announce_and_wait(spec):
    """A run that never ends by itself: writes ``<$LWHR_QP_TEST_STARTED_DIR>/<pid>`` as it starts, then sleeps."""
    import time
    from pathlib import Path

    (Path(os.environ[STARTED_DIR_ENV]) / str(os.getpid())).write_text(str(spec.friction))
    time.sleep(600)
    raise AssertionError("a sweep interrupted in the test went on")


def fake_run(spec):
    """A finished record without a simulation: the spec's own fields, fixed outcome numbers, ``rerun``."""
    from lwhr_qp.studies.stress import _failed_record

    rec = _failed_record(spec, "")
    rec.update(completed=True, max_friction_ratio=0.5, max_slip_speed_mps=0.01, avg_com_speed_mps=1.0,
               sim_time_s=spec.duration_s, landing_slip_mps=0.0, rerun=True)  # fmt: skip
    return rec


def nan_run(spec):
    """A finished record whose outcome numbers are NaN and Infinity."""
    rec = fake_run(spec)
    rec.update(max_friction_ratio=float("nan"), max_slip_speed_mps=float("inf"))
    return rec
