"""The mean loop cost per step in `lwhr-qp bench` (lwhr_qp.benchmarks), against the run's own clock."""

import math

import pytest

from lwhr_qp.benchmarks import (
    MEAN_TARGETS,
    TIMING_PARTS_REPORTED,
    _run_summary,
    logging_benchmarks,
    loop_table,
    mean_table,
)
from lwhr_qp.sim import TIMING_PARTS, RunConfig, simulate
from lwhr_qp.terrain import load_course


@pytest.fixture(scope="module")
def tiny_run():
    return simulate(RunConfig(load_course("paper"), duration_s=0.15))


def test_mean_ratio_recomputed_from_the_run_clock(tiny_run):
    """The mean loop cost per step is the loop's wall time over its steps: recomputed here from the
    metrics' real-time factor (the loop's wall time without the kernels' load, which the first step's
    stamps include) rather than from the stamps; and the parts' means add up to the loop's."""
    r = _run_summary(tiny_run)
    n, dt = r["steps"], 1e-3
    assert n == 150 == tiny_run.timings["loop"].size
    wall = n * dt / tiny_run.metrics["real_time_factor"] + tiny_run.metrics["startup_s"]
    assert r["loop_mean_us"] * n * 1e-6 == pytest.approx(wall, abs=2e-4)
    mj = tiny_run.timings["mj_step"].astype(float)
    assert r["mj_step_mean_us"] == pytest.approx(sum(mj.tolist()) / n, rel=1e-9)
    assert r["loop_mean_per_mj_step"] == pytest.approx(r["loop_mean_us"] / r["mj_step_mean_us"], rel=1e-12)
    # the same ratio as the older key computed from totals
    assert r["loop_mean_per_mj_step"] == pytest.approx(r["loop_per_mj_step_of_means"], rel=1e-6)
    assert set(r["parts_mean_us"]) == set(TIMING_PARTS_REPORTED) == set(TIMING_PARTS) - {"loop"}
    assert sum(r["parts_mean_us"].values()) == pytest.approx(r["loop_mean_us"], rel=1e-5)
    for k in ("state", "task", "contacts", "logging", "mj_step"):
        assert r["parts_mean_us"][k] >= 0.0 and r["parts_us"][k] >= 0.0, k
    assert r["loop_mean_us"] >= r["parts_mean_us"]["mj_step"] > 0.0


def test_mean_table_marks_targets():
    row = {"steps": 4362, "loop_mean_us": 120.0, "mj_step_mean_us": 20.0, "loop_mean_per_mj_step": 6.0,
           "loop_per_mj_step": 4.0}  # fmt: skip
    rows = {
        "closed-form": {**row, "mean_target": MEAN_TARGETS["closed-form"], "mean_target_met": False},
        "wbc": {**row, "mean_target": 7.0, "mean_target_met": True},
        "auto proxqp-native": {**row, "mean_target": None, "mean_target_met": None},
    }
    lines = mean_table(rows).splitlines()
    head, rule = lines[0], lines[1]
    assert len(head) == len(rule) and all(len(line) == len(head) for line in lines[2:5])
    assert lines[2].split()[-2:] == ["3.5", "no"] and lines[3].split()[-2:] == ["7", "yes"]
    assert lines[4].split()[-2:] == ["6.00", "4.00"]  # no target: mean and median only
    assert MEAN_TARGETS == {"closed-form": 3.5, "qp daqp-native": 4.5, "qp proxqp-native": 4.5, "wbc": 7.0}
    parts = dict.fromkeys(TIMING_PARTS_REPORTED, 1.0)
    loop = loop_table({"closed-form": {**row, "mj_step_us": 20.0, "loop_us": 80.0, "real_time_factor": 1.0,
                                       "controller_step_us": 9.0, "parts_us": parts}})  # fmt: skip
    assert "contacts" in loop.splitlines()[0].split()


def test_logging_benchmark_parts_add_up():
    g = logging_benchmarks(calls=50, batches=3)
    assert g["contacts_in_state"] > 0  # both wheels on the ground: the pass has contacts to read
    for k in ("contact_scan_us", "tags_us", "stamps_us"):
        assert math.isfinite(g[k]) and g[k] >= 0.0, k
    assert g["log_row_us"] == g["tags_us"] + g["stamps_us"]
    assert g["total_us"] == g["log_row_us"] + g["contact_scan_us"] and g["target_us"] == 5.0
    assert all(math.isfinite(v) for v in [*g["best"].values(), g["total_us"], g["empty_call_us"]])
    b = g["best"]  # the fastest batch of each: no slower than the median batch
    assert all(b[k] <= g[k] + g["empty_call_us"] for k in ("contact_scan_us", "tags_us", "stamps_us"))
    assert b["total_us"] == b["tags_us"] + b["stamps_us"] + b["contact_scan_us"]


def test_startup_benchmark_failure_is_one_line(monkeypatch):
    """A start-up process that fails is the library's error naming the failure (its last stderr line),
    one that hangs is stopped at the time limit with the same kind of error."""
    from lwhr_qp import benchmarks
    from lwhr_qp.errors import LwhrError

    monkeypatch.setattr(benchmarks, "_STARTUP_CODE", "import sys; print('a line before', file=sys.stderr); "
                        "sys.exit('no robot named nosuchrobot')")  # fmt: skip
    with pytest.raises(LwhrError, match=r"start-up measurement's process failed \(exit 1\): no robot named nosuch"):
        benchmarks.startup_benchmark()
    monkeypatch.setattr(benchmarks, "_STARTUP_CODE", "import time; time.sleep(30)")
    with pytest.raises(LwhrError, match=r"did not finish within 0.5 s"):
        benchmarks.startup_benchmark(timeout_s=0.5)


def test_loop_benchmarks_without_progress_and_the_mean_target():
    """`bench --quiet` (no progress callback); a configuration with a target says whether its mean met it."""
    from lwhr_qp.benchmarks import loop_benchmarks

    row = loop_benchmarks(configs=(("closed-form", "closed-form", None),), duration_s=0.02, repeats=1)["closed-form"]
    assert row["steps"] == 20 and row["mean_target"] == 3.5
    assert row["mean_target_met"] == (row["loop_mean_per_mj_step"] <= 3.5)
    assert row["loop_mean_per_mj_step_runs"] == [round(row["loop_mean_per_mj_step"], 3)]


def test_loop_benchmarks_under_a_realism_beside_ideal():
    """`bench --realism robot`: the ideal row keeps its keys; the realism's mean loop cost per step sits
    beside it, its ratio to ideal's is the two means' (one pair of runs) and meets the 1.2 target or not."""
    from lwhr_qp.benchmarks import REALISM_TARGET, loop_benchmarks

    configs = (("closed-form", "closed-form", None),)
    plain = loop_benchmarks(configs=configs, duration_s=0.03, repeats=1)["closed-form"]
    row = loop_benchmarks(configs=configs, duration_s=0.03, repeats=1, realism="robot")["closed-form"]
    assert set(plain) < set(row) and not any(k.startswith("realism") for k in plain)
    assert row["steps"] == 30 == row["realism_steps"] and row["realism"] == "robot"
    assert REALISM_TARGET == 1.2 == row["realism_target"]
    assert row["realism_over_ideal_mean"] == pytest.approx(row["realism_loop_mean_us"] / row["loop_mean_us"], rel=1e-12)
    assert row["realism_over_ideal_mean_runs"] == [round(row["realism_over_ideal_mean"], 3)]
    assert row["realism_target_met"] == (row["realism_over_ideal_mean"] <= 1.2)
    parts = row["realism_parts_mean_us"]
    assert sum(parts.values()) == pytest.approx(row["realism_loop_mean_us"], rel=1e-5)
    assert row["realism_mean_per_mj_step"] == pytest.approx(row["realism_loop_mean_us"] / parts["mj_step"], rel=1e-9)
