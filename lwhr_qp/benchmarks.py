"""Micro-benchmarks behind ``make bench``: medians of per-call times, measured side by side."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import numpy as np


def per_call_us(fn: Callable[[], object], calls: int = 200, batches: int = 50) -> dict[str, float]:
    """Median and p90 over ``batches`` of the mean per-call time of ``calls`` calls (us)."""
    fn()  # warm up
    samples = []
    for _ in range(batches):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        samples.append((time.perf_counter() - t0) / calls * 1e6)
    samples.sort()
    return {"median_us": statistics.median(samples), "p90_us": samples[int(0.9 * (len(samples) - 1))]}


def contact_map_benchmarks() -> dict[str, dict[str, float]]:
    from .contact_map import closed_form_forces, reset_wrench

    p1 = np.array([0.03, -0.30, -0.94])
    p2 = np.array([0.03, 0.30, -0.94])
    w = np.array([0.0, 0.0, 235.0, 1.0, 2.0, 3.0])
    wr = reset_wrench(w, p1, p2)
    return {
        "reset_wrench": per_call_us(lambda: reset_wrench(w, p1, p2)),
        "closed_form_forces": per_call_us(lambda: closed_form_forces(wr, p1, p2)),
        "closed_form_forces(theta_o=60deg)": per_call_us(lambda: closed_form_forces(wr, p1, p2, 1.0471975511965976)),
        "np.cross (reference)": per_call_us(lambda: np.cross(p1, p2)),
    }


def print_table(title: str, rows: dict[str, dict[str, float]]) -> None:
    print(f"\n{title}")
    print(f"{'entry':<44} {'median us':>10} {'p90 us':>10}")
    for name, r in rows.items():
        print(f"{name:<44} {r['median_us']:>10.2f} {r['p90_us']:>10.2f}")


def _problems(count: int = 200, facets: int = 4, seed: int = 0):
    from .contact_map import reset_wrench
    from .distribution.qp import build
    from .formulation import Formulation, load_formulation
    from .model import terrain_normal

    rng = np.random.default_rng(seed)
    base = load_formulation("wrench_tracking")
    form = Formulation(**{**base.__dict__, "facets": facets})
    out = []
    for _ in range(count):
        p1 = rng.normal(size=3) * [0.1, 0.05, 0.05] + [0, -0.3, -0.9]
        p2 = rng.normal(size=3) * [0.1, 0.05, 0.05] + [0, 0.3, -0.9]
        w = reset_wrench(rng.normal(size=6) * [5, 5, 20, 5, 5, 5] + [0, 0, 235, 0, 0, 0], p1, p2)
        n1, n2 = terrain_normal(rng.uniform(-0.3, 0.3)), terrain_normal(rng.uniform(-0.3, 0.3))
        out.append(((w, p1, p2, n1, n2), build(form, w, p1, p2, n1, n2, mu=0.6)))
    return out


def _median_over(fn, items, repeats: int = 5) -> dict[str, float]:
    times = []
    for _ in range(repeats):
        for it in items:
            t0 = time.perf_counter()
            fn(it)
            times.append((time.perf_counter() - t0) * 1e6)
    times.sort()
    return {"median_us": statistics.median(times), "p90_us": times[int(0.9 * (len(times) - 1))]}


def distribution_benchmarks(facets: int = 4) -> dict[str, dict[str, float]]:
    """Solve time per call on the 6-variable force QP (2*facets + 4 inequalities)."""
    import qpsolvers

    from .distribution import make_distributor
    from .distribution.solvers import SOLVER_OPTIONS, installed_solvers, qpsolvers_installed
    from .distribution.workspaces import NATIVE

    items = _problems(facets=facets)
    probs = [p for _, p in items]
    rows: dict[str, dict[str, float]] = {}
    for s in qpsolvers_installed():
        opts = SOLVER_OPTIONS.get(s, {})
        rows[f"qpsolvers.solve_problem({s})"] = _median_over(
            lambda p, s=s, o=opts: qpsolvers.solve_problem(p, s, **o), probs, 2
        )
    for name, cls in NATIVE.items():
        if name in installed_solvers():
            ws = cls()
            rows[f"native {name}"] = _median_over(ws.solve, probs)
    for strategy, solver in (
        ("closed-form", None),
        ("qp", "proxqp-native"),
        ("qp", "daqp-native"),
        ("qp", "osqp-native"),
    ):
        d = make_distributor(strategy, solver=solver)
        rows[f"distributor.solve {strategy} {solver or ''} (build+solve)"] = _median_over(
            lambda a, d=d: d.solve(*a, mu=0.6), [a for a, _ in items]
        )
    from .distribution.qp import build
    from .formulation import load_formulation

    form = load_formulation("wrench_tracking")
    rows["build() alone"] = _median_over(lambda a: build(form, *a, mu=0.6), [a for a, _ in items])
    return rows


def free_fx_coping(cases: int = 200) -> dict[str, float]:
    """Success rate of each solver on ``free_fx`` (rank-deficient equalities), random cases."""
    from .distribution import installed_solvers, make_distributor
    from .model import terrain_normal

    rng = np.random.default_rng(1)
    rates = {}
    for s in installed_solvers():
        d = make_distributor("qp", solver=s, formulation="free_fx")
        ok = 0
        for _ in range(cases):
            p1 = rng.normal(size=3) * [0.1, 0.05, 0.05] + [0, -0.3, -0.9]
            p2 = rng.normal(size=3) * [0.1, 0.05, 0.05] + [0, 0.3, -0.9]
            w = np.r_[0.0, 0.0, 235 + rng.normal() * 20, rng.normal(size=3) * 5]
            n1, n2 = terrain_normal(rng.uniform(-0.3, 0.3)), terrain_normal(rng.uniform(-0.3, 0.3))
            d.solve(w, p1, p2, n1, n2, 1.0)
            ok += d.last.found
        rates[s] = ok / cases
    return rates


def controller_benchmarks(duration_s: float = 10.0, repeats: int = 3) -> dict[str, dict[str, float]]:
    """Controller step (state -> torques) and the whole paper-course simulation, per strategy.

    Each strategy runs ``repeats`` times, interleaved with the others, after one warm-up run;
    the table gives the median over runs of the per-run median step time and real-time factor.
    """
    from .sim import RunConfig, simulate
    from .terrain import load_course

    course = load_course("paper")
    configs = (
        ("closed-form", None),
        ("qp", "proxqp-native"),
        ("qp", "daqp-native"),
        ("qp", "osqp-native"),
        ("qp", "proxqp"),
        ("auto", "proxqp-native"),
    )
    simulate(RunConfig(course, duration_s=1.0))  # warm-up: imports, caches
    runs: dict[str, list] = {}
    for _ in range(repeats):
        for strategy, solver in configs:
            r = simulate(RunConfig(course, strategy=strategy, solver=solver, duration_s=duration_s))
            name = f"{strategy} {solver or ''}".strip()
            step = np.sort(r.log["step_time_us"])
            runs.setdefault(name, []).append(
                (
                    float(np.median(step)),
                    float(step[int(0.9 * (len(step) - 1))]),
                    r.metrics["real_time_factor"],
                    r.metrics["completed"],
                )  # fmt: skip
            )
    return {
        name: {
            "median_us": statistics.median(x[0] for x in v),
            "p90_us": statistics.median(x[1] for x in v),
            "real_time_factor": statistics.median(x[2] for x in v),
            "real_time_factor_range": (min(x[2] for x in v), max(x[2] for x in v)),
            "completed": all(x[3] for x in v),
        }
        for name, v in runs.items()
    }
