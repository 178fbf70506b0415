"""The four studies, through the CLI and the library."""

import csv
import json
import subprocess
import sys
import time

import numpy as np
import pytest

from lwhr_qp.cli import main
from lwhr_qp.studies.stress import build_specs, parse_strategies, records_equal, run_sweep, summarise

from .crashy import CRASH_FRICTION, crash_or_run


def test_rank_cli(tmp_path, capsys):
    assert main(["rank", "--samples", "300", "--out", str(tmp_path), "--quiet"]) == 0
    r = json.loads((tmp_path / "rank.json").read_text())
    for k in (
        "samples",
        "min_rank",
        "max_rank",
        "max_sigma6_over_sigma1",
        "max_null_axle_angle_deg",
        "reformed_cond_max",
    ):
        assert k in r
    assert r["samples"] == 300 and r["min_rank"] == r["max_rank"] == 5
    assert r["max_sigma6_over_sigma1"] < 1e-12
    assert r["max_null_axle_angle_deg"] < 1e-6
    # cond(L_p L_f) at 90 deg is max(1,k)/min(1,k) with k = |dp|: the widest-apart sample bounds it
    assert 1.0 <= r["reformed_cond_max"] <= 1.0 / (r["wheel_spacing_m"]["min"] / 2) + 1e-9
    assert r["min_sigma5_over_sigma1"] > 1e-6  # exactly one direction is lost
    assert (tmp_path / "rank.png").stat().st_size > 20_000
    assert "mujoco" in r["machine"]["packages"]


SWEEP = dict(course="paper", frictions=[0.3, 0.5, 1.0], strategies=parse_strategies("closed-form,qp"), pushes=[None])


@pytest.fixture(scope="module")
def pool_records():
    specs = build_specs(SWEEP["course"], SWEEP["frictions"], SWEEP["strategies"], SWEEP["pushes"])
    return run_sweep(specs, workers=2, progress=False)


@pytest.mark.slow
def test_stress_sweep_process_pool(pool_records):
    assert len(pool_records) == 6 and not any(r["error"] for r in pool_records)
    summary = summarise(pool_records)
    # measured: the closed form completes at 0.5, the QP at 0.5 too, neither at 0.3
    for label, s in summary.items():
        assert s["lowest_friction_completed"] in (0.5, 1.0), (label, s)
    qp = summary["qp (proxqp-native)"]
    assert qp["max_friction_ratio_where_completed"] <= 1.0  # the QP respects its cones where it completes
    cf = summary["closed-form"]
    assert cf["max_friction_ratio_where_completed"] > 1.0  # the closed form does not


@pytest.mark.slow
def test_stress_sweep_on_dask_equals_process_pool(pool_records):
    distributed = pytest.importorskip("distributed")
    specs = build_specs(SWEEP["course"], SWEEP["frictions"], SWEEP["strategies"], SWEEP["pushes"])
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        with distributed.Client(cl) as client:
            dask_records = run_sweep(specs, client=client, progress=False)
    assert records_equal(dask_records, pool_records)


def test_worker_errors_and_crashes_are_recorded(tmp_path):
    specs = build_specs("flat", [CRASH_FRICTION, 1.0], [("closed-form", None)], [None], duration_s=0.3)
    specs += build_specs(str(tmp_path / "missing.toml"), [1.0], [("closed-form", None)], [None], duration_s=0.3)
    recs = run_sweep(specs, workers=2, progress=False, runner=crash_or_run)
    assert "died" in recs[0]["error"] and not recs[0]["completed"]
    assert recs[1]["error"] == "" and recs[1]["sim_time_s"] == pytest.approx(0.3, abs=2e-3)
    assert "ConfigError" in recs[2]["error"] and "missing.toml" in recs[2]["error"]


def test_stress_cli_outputs(tmp_path):
    code = main(["stress", "--friction", "1.0", "--strategies", "closed-form", "--course", "flat", "--duration", "0.5",
                 "--workers", "1", "--out", str(tmp_path), "--quiet"])  # fmt: skip
    assert code == 0
    data = json.loads((tmp_path / "stress.json").read_text())
    rec = data["runs"][0]
    for k in ("friction", "strategy", "solver", "push", "completed", "fell", "max_friction_ratio",
              "max_slip_speed_mps", "avg_com_speed_mps", "fallbacks", "error"):  # fmt: skip
        assert k in rec
    assert "summary" in data and "machine" in data
    assert (tmp_path / "stress.csv").read_text().startswith("friction,strategy,solver,push,completed")
    assert (tmp_path / "stress.png").is_file()


@pytest.mark.slow
def test_timing_cli(tmp_path):
    from lwhr_qp.studies.timing import load_problems

    assert main(["timing", "--steps", "60", "--out", str(tmp_path), "--quiet"]) == 0
    entries = json.loads((tmp_path / "timing.json").read_text())
    names = {e["name"] for e in entries}
    for needed in ("closed-form", "qpsolvers/proxqp cold", "qpsolvers/osqp cold", "native/proxqp-native warm",
                   "native/osqp-native warm"):  # fmt: skip
        assert needed in names
    for e in entries:
        assert {"name", "median_us", "p99_us", "success_rate", "max_dev_n"} <= set(e)
        assert e["median_us"] > 0 and e["p99_us"] >= e["median_us"]
        if e["success_rate"] == 1.0 and e["name"] != "closed-form":
            assert e["max_dev_n"] < 1e-3, e  # equals the closed form where no cone binds
    problems = load_problems(tmp_path / "problems")
    assert len(problems) == 60 and problems[0].P.shape == (6, 6)
    assert (tmp_path / "timing.md").read_text().startswith("# Force-distribution solver timing")
    assert (tmp_path / "timing.png").is_file()
    # the whole-body QP family: 20 variables with equality rows; any solver reproduces the loop's solution
    wbc = {e["name"]: e for e in json.loads((tmp_path / "timing_wbc.json").read_text())}
    assert wbc["native/daqp-native cold"]["success_rate"] == 1.0
    for e in wbc.values():
        if e["success_rate"] == 1.0:
            assert e["max_dev_n"] < 1e-3, e
    files = sorted((tmp_path / "problems_wbc").glob("problem_*.npz"))
    assert len(files) == 60
    with np.load(files[30], allow_pickle=False) as z:
        import qpsolvers

        prob = qpsolvers.Problem(z["P"], z["q"], z["G"], z["h"], z["A"], z["b"])
        assert prob.P.shape == (20, 20) and prob.A.shape[0] in (9, 12)
        assert len(z["labels"]) == prob.A.shape[0] + prob.G.shape[0]
        x = qpsolvers.solve_problem(prob, "quadprog").x  # another solver than the loop's (DAQP)
        np.testing.assert_allclose(x[14:], z["solution"][14:], atol=1e-6)  # GRFs, N


@pytest.mark.slow
def test_compare_cli_paper_course(tmp_path):
    assert main(["compare", "--course", "paper", "--friction", "0.5", "--out", str(tmp_path), "--quiet"]) == 0
    data = json.loads((tmp_path / "compare.json").read_text())
    assert set(data["metrics"]) == {"closed-form", "qp (proxqp-native)", "auto (proxqp-native)", "wbc"}
    assert data["differing_steps"] > 0
    assert any("friction facet" in k for k in data["active_constraints"])
    rows = (tmp_path / "compare_differences.csv").read_text().splitlines()
    assert len(rows) == data["differing_steps"] + 1
    # the whole-body QP against the closed form at the same states: every listed step differs by > 1 N
    # and names why, from the QP's own row labels or the contact state
    wbc_rows = list(csv.DictReader(open(tmp_path / "compare_wbc_differences.csv")))
    assert len(wbc_rows) == data["wbc_differing_steps"] > 0
    allowed = ("wheel 1 airborne", "wheel 2 airborne", "tracking trade-off (no constraint active)", "cone_",
               "f_max_", "f_min_", "support_cap_", "tau_max", "tau_min", "q_limit", "QP failed")  # fmt: skip
    for r in wbc_rows[:200]:
        f_cf = np.array([float(r[f"closed_form_{j}"]) for j in range(6)])
        f_wbc = np.array([float(r[f"wbc_{j}"]) for j in range(6)])
        d = np.abs(f_cf - f_wbc).max()
        assert d == pytest.approx(float(r["max_force_difference_n"])) and d > 1.0
        assert all(item.startswith(allowed) for item in r["why"].split("; "))
    for name in ("compare_orientation.png", "compare_grfs.png"):
        assert (tmp_path / name).stat().st_size > 20_000


BAD_STUDY_ARGS = {
    "unknown strategy": (["stress", "--strategies", "closed-form,magic"], "magic"),
    "empty friction list": (["stress", "--friction", ""], "empty"),
    "bad friction": (["stress", "--friction", "0.5,slippery"], "slippery"),
    "unknown compare strategy": (["compare", "--strategies", "nope"], "nope"),
    "zero samples": (["rank", "--samples", "0"], "samples"),
}


@pytest.mark.parametrize("case", sorted(BAD_STUDY_ARGS))
def test_bad_study_arguments(case, tmp_path, capsys):
    args, needle = BAD_STUDY_ARGS[case]
    assert main([*args, "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "Traceback" not in err


def test_unreachable_dask_is_a_clear_error_promptly(tmp_path):
    """Not a speed test: the connection attempt is bounded (Dask's own default waits 30 s or more);
    20 s leaves room for the interpreter's start on a loaded machine."""
    t0 = time.monotonic()
    r = subprocess.run(
        [sys.executable, "-m", "lwhr_qp.cli", "stress", "--friction", "1.0", "--strategies", "closed-form",
         "--dask", "tcp://127.0.0.1:9", "--quiet", "--out", str(tmp_path)],  # fmt: skip
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert time.monotonic() - t0 < 20.0
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "Dask" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "stress.json").exists()
