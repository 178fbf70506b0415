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
    from .control.contact_map import closed_form_forces, reset_wrench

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
    from .control.contact_map import reset_wrench
    from .control.distribution.qp import build
    from .control.formulation import Formulation, load_formulation
    from .control.model import terrain_normal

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

    from .control.distribution import make_distributor
    from .control.distribution.solvers import SOLVER_OPTIONS, installed_solvers, qpsolvers_installed
    from .control.distribution.workspaces import NATIVE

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
    from .control.distribution.qp import QPBuilder, build
    from .control.formulation import load_formulation

    form = load_formulation("wrench_tracking")
    rows["build() alone"] = _median_over(lambda a: build(form, *a, mu=0.6), [a for a, _ in items])
    builder = QPBuilder(form)
    rows["QPBuilder.build (in place)"] = _median_over(lambda a: builder.build(*a, mu=0.6), [a for a, _ in items])
    return rows


def free_fx_coping(cases: int = 200) -> dict[str, float]:
    """Success rate of each solver on ``free_fx`` (rank-deficient equalities), random cases."""
    from .control.distribution import installed_solvers, make_distributor
    from .control.model import terrain_normal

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


# the closed loop, per strategy: (label, strategy, solver)
LOOP_CONFIGS = (
    ("closed-form", "closed-form", None),
    ("qp daqp-native", "qp", "daqp-native"),
    ("qp proxqp-native", "qp", "proxqp-native"),
    ("auto proxqp-native", "auto", "proxqp-native"),
    ("wbc", "wbc", None),
    ("wbc proxqp-native", "wbc", "proxqp-native"),
)


def _run_summary(result) -> dict:
    """Medians and means over every step of one run: the whole loop, each part of it, and their ratios
    to mj_step (the mean's ratio: the loop's total time over mj_step's, what a sweep pays per step)."""
    t = result.timings
    med = {k: float(np.median(v)) for k, v in t.items()}
    mean = {k: float(np.mean(v, dtype=np.float64)) for k, v in t.items()}
    mj = med["mj_step"]
    return {
        "steps": int(t["loop"].size),
        "loop_us": med["loop"],
        "mj_step_us": mj,
        "loop_per_mj_step": med["loop"] / mj,
        # the same ratio from totals, less sensitive to how the steps' times are spread
        "loop_per_mj_step_of_means": float(t["loop"].sum() / t["mj_step"].sum()),
        "loop_mean_us": mean["loop"],
        "mj_step_mean_us": mean["mj_step"],
        "loop_mean_per_mj_step": mean["loop"] / mean["mj_step"],
        "parts_us": {k: med[k] for k in TIMING_PARTS_REPORTED},
        "parts_mean_us": {k: mean[k] for k in TIMING_PARTS_REPORTED},
        "real_time_factor": float(result.metrics["real_time_factor"]),
        # the controller step (the log's step_time_us: Controller.step, or the compiled step's kernels)
        "controller_step_us": float(result.metrics["controller_step_us"]["median"]),
        "completed": bool(result.metrics["completed"]),
    }


TIMING_PARTS_REPORTED = ("state", "task", "distribution_build", "solve", "contacts", "logging", "mj_step", "other")

# the targets for the mean loop cost per step, as a multiple of mj_step (docs/PERFORMANCE.md)
MEAN_TARGETS = {"closed-form": 3.5, "qp daqp-native": 4.5, "qp proxqp-native": 4.5, "wbc": 7.0}
LOGGING_TARGET_US = 5.0  # the log row's cost per step (docs/PERFORMANCE.md)


def loop_benchmarks(
    configs=LOOP_CONFIGS, course: str = "paper", duration_s: float = 10.0, repeats: int = 3, progress=None,
    robot=None, realism=None,
) -> dict:
    """The closed loop's cost per simulated step as a multiple of ``mj_step``, measured in the same run.

    Every configuration runs ``repeats`` times, interleaved with the others, after one warm-up
    run of each; each run's per-step medians come from :attr:`~lwhr_qp.sim.RunResult.timings`,
    and the report gives, per configuration, the median over runs of each figure (and the
    per-run ratios, to show the spread).  On a shared machine absolute times move with the
    load; the ratio to ``mj_step`` is measured on the same steps, so it moves much less.

    ``realism`` (a name of :data:`lwhr_qp.realism.PRESETS`, a realism file, or None): where it is not
    ideal, each ideal run is followed by the same run under it, and each configuration gains the keys of
    :func:`realism_keys` (its mean loop cost beside ideal's, their ratio and :data:`REALISM_TARGET`).
    """
    from .realism import resolve_realism
    from .sim import RunConfig, simulate_whole
    from .terrain import load_course

    c = load_course(course)
    rz = resolve_realism(realism)
    rz = None if rz.is_ideal else rz

    def one(strategy, solver, duration, realism=None):
        return simulate_whole(RunConfig(c, strategy=strategy, solver=solver, duration_s=duration, robot=robot,
                                        realism=realism))  # fmt: skip

    for _, strategy, solver in configs:  # warm-up: imports, caches, solver set-up
        one(strategy, solver, 0.5)
        if rz is not None:
            one(strategy, solver, 0.5, rz)
    runs: dict[str, list[dict]] = {label: [] for label, _, _ in configs}
    real_runs: dict[str, list[dict]] = {label: [] for label, _, _ in configs}
    for r in range(repeats):
        for label, strategy, solver in configs:
            runs[label].append(_run_summary(one(strategy, solver, duration_s)))
            if rz is not None:  # interleaved: the same run under the realism, right after the ideal one
                real_runs[label].append(_run_summary(one(strategy, solver, duration_s, rz)))
            if progress is not None:
                x = runs[label][-1]
                line = (f"run {r + 1}/{repeats}: {label}: loop / mj_step = {x['loop_per_mj_step']:.2f} (median), "
                        f"{x['loop_mean_per_mj_step']:.2f} (mean)")  # fmt: skip
                if rz is not None:
                    ratio = real_runs[label][-1]["loop_mean_us"] / x["loop_mean_us"]
                    line += f"; {rz.name} / ideal = {ratio:.2f} (mean)"
                progress(line)
    out = {}
    for label, strategy, solver in configs:
        rs = runs[label]
        out[label] = _loop_row(strategy, solver, rs)
        target = MEAN_TARGETS.get(label)
        out[label]["mean_target"] = target
        out[label]["mean_target_met"] = None if target is None else out[label]["loop_mean_per_mj_step"] <= target
        if rz is not None:
            out[label].update(realism_keys(rs, real_runs[label], rz.name))
    return out


def _loop_row(strategy: str, solver: str | None, rs: list[dict]) -> dict:
    """One configuration's row of :func:`loop_benchmarks` from its runs' summaries (medians over runs)."""
    return {
        "strategy": strategy,
        "solver": solver,
        "runs": len(rs),
        "steps": rs[0]["steps"],
        "loop_per_mj_step": statistics.median(x["loop_per_mj_step"] for x in rs),
        "loop_per_mj_step_runs": [round(x["loop_per_mj_step"], 3) for x in rs],
        "loop_per_mj_step_of_means": statistics.median(x["loop_per_mj_step_of_means"] for x in rs),
        "loop_mean_per_mj_step": statistics.median(x["loop_mean_per_mj_step"] for x in rs),
        "loop_mean_per_mj_step_runs": [round(x["loop_mean_per_mj_step"], 3) for x in rs],
        "loop_mean_us": statistics.median(x["loop_mean_us"] for x in rs),
        "mj_step_mean_us": statistics.median(x["mj_step_mean_us"] for x in rs),
        "parts_mean_us": {k: statistics.median(x["parts_mean_us"][k] for x in rs) for k in TIMING_PARTS_REPORTED},
        "loop_us": statistics.median(x["loop_us"] for x in rs),
        "mj_step_us": statistics.median(x["mj_step_us"] for x in rs),
        "real_time_factor": statistics.median(x["real_time_factor"] for x in rs),
        "controller_step_us": statistics.median(x["controller_step_us"] for x in rs),
        "controller_step_us_runs": [round(x["controller_step_us"], 1) for x in rs],
        "parts_us": {k: statistics.median(x["parts_us"][k] for x in rs) for k in TIMING_PARTS_REPORTED},
        "parts_per_mj_step": {
            k: statistics.median(x["parts_us"][k] / x["mj_step_us"] for x in rs) for k in TIMING_PARTS_REPORTED
        },
        "completed": all(x["completed"] for x in rs),
    }


REALISM_TARGET = 1.2  # a realism's mean loop cost per step at most this multiple of ideal's (docs/PERFORMANCE.md)


def realism_keys(ideal_runs: list[dict], realism_runs: list[dict], name: str) -> dict:
    """One configuration's realism keys from its interleaved runs (:func:`_run_summary` each, run ``i``
    of both lists one after the other): the realism's mean loop cost per step (us, and per its own
    ``mj_step``), and its ratio to the ideal run's beside it (per pair, then the median over pairs),
    against :data:`REALISM_TARGET`."""
    ratios = [b["loop_mean_us"] / a["loop_mean_us"] for a, b in zip(ideal_runs, realism_runs, strict=True)]
    ratio = statistics.median(ratios)
    return {
        "realism": name,
        "realism_steps": realism_runs[0]["steps"],  # fewer than the ideal run's where the robot fell first
        "realism_loop_mean_us": statistics.median(x["loop_mean_us"] for x in realism_runs),
        "realism_mean_per_mj_step": statistics.median(x["loop_mean_per_mj_step"] for x in realism_runs),
        "realism_mean_per_mj_step_runs": [round(x["loop_mean_per_mj_step"], 3) for x in realism_runs],
        "realism_parts_mean_us": {
            k: statistics.median(x["parts_mean_us"][k] for x in realism_runs) for k in TIMING_PARTS_REPORTED
        },
        "realism_completed": all(x["completed"] for x in realism_runs),
        "realism_over_ideal_mean": ratio,
        "realism_over_ideal_mean_runs": [round(x, 3) for x in ratios],
        "realism_target": REALISM_TARGET,
        "realism_target_met": ratio <= REALISM_TARGET,
    }


def realism_lines(rows: dict) -> str:
    """The console's lines of the realism keys (:func:`realism_keys`), one per configuration."""
    out = []
    for label, r in rows.items():
        met = "yes" if r["realism_target_met"] else "no"
        out.append(f"{label}: {r['realism']} {r['realism_loop_mean_us']:.1f} us per step (mean) against ideal's "
                   f"{r['loop_mean_us']:.1f}: x {r['realism_over_ideal_mean']:.2f} (target {r['realism_target']}: "
                   f"{met})")  # fmt: skip
    return "\n".join(out)


# the task layers, per strategy: (label, strategy, solver, task layer); the first is the reference
TASK_LAYER_CONFIGS = (
    ("closed-form", "closed-form", None, "paper"),
    ("closed-form friction-aware", "closed-form", None, "friction-aware"),
    ("qp proxqp-native", "qp", "proxqp-native", "paper"),
    ("qp proxqp-native friction-aware", "qp", "proxqp-native", "friction-aware"),
    ("wbc", "wbc", None, "paper"),
    ("wbc friction-aware", "wbc", None, "friction-aware"),
)


def task_layer_benchmarks(
    configs=TASK_LAYER_CONFIGS, course: str = "paper", duration_s: float = 10.0, repeats: int = 3, progress=None,
    robot=None,
) -> dict:
    """The controller step (``Controller.step``: task layer and actuation, median over the steps of a run)
    of each configuration as a ratio to the closed form's with the paper's task layer, in the same
    repeat: the configurations run interleaved, after one warm-up run each.  Every configuration
    runs on the Python path (``fast_path=False``), so that the layers are compared on the same code path
    (both run on the compiled loop by default, lwhr_qp.control.loop)."""
    from .sim import RunConfig, simulate_whole
    from .terrain import load_course

    c = load_course(course)

    def step_us(strategy, solver, layer, duration) -> float:
        r = simulate_whole(RunConfig(c, strategy=strategy, solver=solver, task_layer=layer, duration_s=duration,
                                     fast_path=False, robot=robot))  # fmt: skip
        return float(r.metrics["controller_step_us"]["median"])

    for _, strategy, solver, layer in configs:  # warm-up
        step_us(strategy, solver, layer, min(0.5, duration_s))
    per: dict[str, list[float]] = {label: [] for label, *_ in configs}
    for r in range(repeats):
        for label, strategy, solver, layer in configs:
            per[label].append(step_us(strategy, solver, layer, duration_s))
        if progress is not None:
            progress(f"task layers, run {r + 1}/{repeats}: " + ", ".join(f"{k} {v[-1]:.0f} us" for k, v in per.items()))
    ref = configs[0][0]
    return {
        label: {
            "strategy": strategy,
            "solver": solver,
            "task_layer": layer,
            "step_us": statistics.median(per[label]),
            "step_per_closed_form": statistics.median(a / b for a, b in zip(per[label], per[ref])),
            "step_per_closed_form_runs": [round(a / b, 3) for a, b in zip(per[label], per[ref])],
        }
        for label, strategy, solver, layer in configs
    }


def task_layer_table(rows: dict) -> str:
    """The task-layer benchmark as a fixed-width table: the Python path's controller step (us) per configuration."""
    head = f"{'configuration':<34} {'Python step us':>14} {'step / closed-form step':>24}"
    lines = [head, "-" * len(head)]
    for label, r in rows.items():
        lines.append(f"{label:<34} {r['step_us']:>14.1f} {r['step_per_closed_form']:>24.2f}")
    lines.append("Python step us: Controller.step's median (the log's step_time_us) with fast_path=False; the "
                 "loop table's 'ctrl step us' is the same step on the loop's own path, compiled where it applies")
    return "\n".join(lines)


def loop_table(rows: dict) -> str:
    """The loop benchmark as a fixed-width table (one line per configuration)."""
    parts = TIMING_PARTS_REPORTED
    widths = {p: max(10, len(p)) for p in parts}  # every part's whole name in its header
    head = f"{'configuration':<20} {'loop/mj_step':>12} {'loop us':>8} {'mj_step us':>10} {'x real time':>11} "
    head += f"{'ctrl step us':>12}  "
    head += " ".join(f"{p:>{widths[p]}}" for p in parts)
    lines = [head, "-" * len(head)]
    for label, r in rows.items():
        line = f"{label:<20} {r['loop_per_mj_step']:>12.2f} {r['loop_us']:>8.1f} {r['mj_step_us']:>10.1f} "
        line += f"{r['real_time_factor']:>11.2f} {r['controller_step_us']:>12.1f}  "
        line += " ".join(f"{r['parts_us'][p]:>{widths[p]}.1f}" for p in parts)
        lines.append(line)
    lines.append(
        "parts: median us per step (their sum need not equal the loop's median); ctrl step us: the controller "
        "step's median (the log's step_time_us) on the loop's own path: the compiled step's kernels where the "
        "run takes it (lwhr_qp.control.loop: closed form, qp, auto, wbc), else Controller.step"
    )
    return "\n".join(lines)


def mean_table(rows: dict) -> str:
    """The mean loop cost per step (every step of each run) beside the median, as multiples of mj_step,
    and the mean's target where the project states one (MEAN_TARGETS)."""
    head = f"{'configuration':<20} {'steps':>6} {'mean us':>8} {'mj mean us':>10} {'mean/mj_step':>12} "
    head += f"{'median/mj_step':>14} {'target':>7} {'met':>4}"
    lines = [head, "-" * len(head)]
    for label, r in rows.items():
        target = r.get("mean_target")
        met = "" if target is None else "yes" if r["mean_target_met"] else "no"
        line = f"{label:<20} {r['steps']:>6} {r['loop_mean_us']:>8.1f} {r['mj_step_mean_us']:>10.1f} "
        line += f"{r['loop_mean_per_mj_step']:>12.2f} {r['loop_per_mj_step']:>14.2f} "
        line += f"{'' if target is None else f'{target:g}':>7} {met:>4}"
        lines.append(line)
    lines.append("mean/mj_step: the loop's total time over mj_step's on every step of a run (what a sweep pays); "
                 "median/mj_step: the medians' ratio (the loop table's loop/mj_step)")  # fmt: skip
    return "\n".join(lines)


def logging_benchmarks(calls: int = 2000, batches: int = 15) -> dict:
    """The per-step cost (us, median over batches) of what the loop does for its log after ``mj_step``,
    on a state of the paper course with both wheels on the ground: the pass over MuJoCo's contacts
    (lwhr_qp.plant.mj_contacts: the measured GRFs and contact truth into the row, the fall check's body),
    the interned strings (ColumnLog.tags) and the row of stamps behind RunResult.timings."""
    import mujoco

    from .control.model import LwhrModel
    from .plant.mj_contacts import ContactScan
    from .plant.mujoco_robot import ground_touchers as _ground_touchers
    from .runlog import ColumnLog
    from .sim import LOG_FLOATS, LOG_TAGS
    from .terrain import load_course

    robot = LwhrModel()
    m = load_course("paper").for_robot(robot.robot).build_model(robot.mjcf_path)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    for _ in range(5):
        mujoco.mj_step(m, d)
    wheels = (m.geom("right_wheel_collision").id, m.geom("left_wheel_collision").id)
    log = ColumnLog(calls)
    log.float_layout(LOG_FLOATS)
    log.tag_layout(LOG_TAGS)
    touchers = _ground_touchers(m, (m.body("right_wheel").id, m.body("left_wheel").id))
    scan = ContactScan(m, wheels, touchers, log.float_rows(calls), log.column_of("grf_meas"),
                       log.column_of("contact_true"))  # fmt: skip
    strings = {"strategy": "qp", "solver": "daqp-native", "status": "solved"}
    times, perf, extra = np.zeros((calls, 10)), time.perf_counter, (0.0, 1.0, 1.0)

    def stamps(k):
        times[k] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, perf(), *extra)  # as the loop writes them

    out, best = {"contacts_in_state": int(d.ncon)}, {}
    for name, fn in (("contact_scan_us", lambda k: scan(d, k)), ("tags_us", lambda k: log.tags(k, strings)),
                     ("stamps_us", stamps), ("empty_call_us", lambda k: None)):  # fmt: skip
        fn(0)
        samples = []
        for _ in range(batches):
            t0 = perf()
            for k in range(calls):
                fn(k)
            samples.append((perf() - t0) / calls * 1e6)
        out[name], best[name] = statistics.median(samples), min(samples)
    # the loop calls each directly: the benchmark's own call through a lambda is taken off
    for name in ("contact_scan_us", "tags_us", "stamps_us"):
        out[name] = max(0.0, out[name] - out["empty_call_us"])
        best[name] = max(0.0, best[name] - best["empty_call_us"])
    del best["empty_call_us"]
    for r in (out, best):
        r["log_row_us"] = r["tags_us"] + r["stamps_us"]
        r["total_us"] = r["log_row_us"] + r["contact_scan_us"]
    out["best"] = best  # the fastest batch's: the cost without the other jobs of a shared machine
    out["target_us"] = LOGGING_TARGET_US
    return out


_STARTUP_CODE = """
import json, sys, time
t0 = time.perf_counter()
from lwhr_qp.sim import RunConfig, simulate_whole
from lwhr_qp.terrain import load_course
t1 = time.perf_counter()
try:
    import numba  # noqa: F401 - the compiled kernels' compiler, imported by a run's first kernel otherwise
except ImportError:
    pass
t2 = time.perf_counter()
course, robot, configs = json.loads(sys.argv[1])
c = load_course(course)
out = {"import_s": t1 - t0, "numba_import_s": t2 - t1, "runs": {}}
for label, strategy, solver in configs:
    row = out["runs"][label] = {}
    for key in ("first_run_s", "second_run_s"):
        t = time.perf_counter()
        r = simulate_whole(RunConfig(c, strategy=strategy, solver=solver, duration_s=0.001, robot=robot))
        row[key] = time.perf_counter() - t
        if key == "first_run_s":
            row["kernels_s"], row["compile_s"] = r.metrics["startup_s"], r.metrics["compile_s"]
print(json.dumps(out))
"""

STARTUP_CONFIGS = tuple(c for c in LOOP_CONFIGS if c[0] in MEAN_TARGETS)


def startup_benchmark(course: str = "paper", robot=None, configs=STARTUP_CONFIGS, timeout_s: float = 300.0) -> dict:
    """A run's fixed start-up in a fresh process (``python -c``): the imports (``import_s``: lwhr_qp's run
    and course modules, with MuJoCo, Pinocchio and the solvers), numba's (``numba_import_s``), then per
    configuration, in order, a 1-step run twice: ``first_run_s`` (with what that strategy loads the first
    time: numba's compiler set-up and its cached kernels, ``kernels_s`` of it by numba's own events,
    ``compile_s`` where the cache missed) and ``second_run_s`` (a run's own set-up: model, scene,
    metrics).  ``process_s``: the whole process, interpreter start included.  ``fresh_run_s``: the two
    imports plus the first configuration's ``first_run_s``: what one run in a new process pays."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    from .errors import LwhrError

    root = str(Path(__file__).resolve().parent.parent)  # this lwhr_qp, first on the child's path
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))}
    arg = json.dumps([course, robot, [list(c) for c in configs]])
    t0 = time.perf_counter()
    try:
        r = subprocess.run([sys.executable, "-c", _STARTUP_CODE, arg], capture_output=True, text=True, env=env,
                           timeout=timeout_s, check=False)  # fmt: skip
    except subprocess.TimeoutExpired:
        raise LwhrError(f"the start-up measurement's process did not finish within {timeout_s:g} s") from None
    process_s = time.perf_counter() - t0
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or ["no output"])[-1]
        raise LwhrError(f"the start-up measurement's process failed (exit {r.returncode}): {last}")
    out = json.loads(r.stdout.strip().splitlines()[-1])
    out["process_s"] = process_s
    out["fresh_run_s"] = out["import_s"] + out["numba_import_s"] + out["runs"][configs[0][0]]["first_run_s"]
    out["first_configuration"] = configs[0][0]
    return out


def startup_lines(s: dict) -> str:
    """The start-up measurement, for the console."""
    lines = [f"start-up in a fresh process: imports {s['import_s']:.2f} s, numba {s['numba_import_s']:.2f} s; "
             f"a 1-step {s['first_configuration']} run "
             f"there {s['runs'][s['first_configuration']]['first_run_s']:.2f} s (fresh_run_s {s['fresh_run_s']:.2f} s; "
             f"whole process {s['process_s']:.2f} s)"]  # fmt: skip
    for label, r in s["runs"].items():
        lines.append(f"  {label:<20} first 1-step run {r['first_run_s']:.3f} s (numba kernels {r['kernels_s']:.3f} s, "
                     f"compiling {r['compile_s']:.3f} s), second {r['second_run_s']:.3f} s")  # fmt: skip
    return "\n".join(lines)


def logging_line(g: dict) -> str:
    """The logging benchmark, for the console."""
    return (f"logging per step: log row {g['log_row_us']:.2f} us (strings {g['tags_us']:.2f}, stamps "
            f"{g['stamps_us']:.2f}), contact pass {g['contact_scan_us']:.2f} us ({g['contacts_in_state']} contacts); "
            f"total {g['total_us']:.2f} us (fastest batch {g['best']['total_us']:.2f} us), "
            f"target <= {g['target_us']:g} us")  # fmt: skip


def bench_report(course: str = "paper", duration_s: float = 10.0, repeats: int = 3, progress=None, robot=None,
                 realism=None) -> dict:  # fmt: skip
    """What ``lwhr-qp bench`` writes to ``bench.json``: the loop benchmark with its settings and machine
    (``robot``: a shipped robot or a robot file, None: the paper's; ``realism``: the loop's configurations
    also under it, :func:`loop_benchmarks`)."""
    import os
    import sys

    from .outputs import machine_info
    from .realism import resolve_realism
    from .terrain import load_course

    load_course(course)  # a bad name fails here, before any run
    resolve_realism(realism)  # and a bad realism
    startup = startup_benchmark(course=course, robot=robot)  # first: a fresh process, nothing else of ours running
    if progress is not None:
        progress(startup_lines(startup).splitlines()[0])
    loop = loop_benchmarks(course=course, duration_s=duration_s, repeats=repeats, progress=progress, robot=robot,
                           realism=realism)  # fmt: skip
    layers = task_layer_benchmarks(course=course, duration_s=duration_s, repeats=repeats, progress=progress,
                                   robot=robot)  # fmt: skip
    try:
        load = os.getloadavg()
    except OSError:  # pragma: no cover - not on every platform
        load = None
    return {
        "what": "closed-loop cost per simulated step, as a multiple of the time inside mujoco.mj_step on the "
        "same steps; medians over steps (loop_per_mj_step) and means over every step (loop_mean_per_mj_step), "
        "then medians over runs",
        "course": course,
        "robot": robot or "lwhr",
        "realism": resolve_realism(realism).name,
        "duration_s": duration_s,
        "repeats": repeats,
        "parts": {
            "state": "MuJoCo -> Pinocchio state (mj_to_pin, LwhrModel.state, slope and ground look-ups)",
            "task": "Controller.step without the force distribution",
            "distribution_build": "force distribution without the solver call (QP build, result bookkeeping)",
            "solve": "the solver call (closed form: its computation)",
            "contacts": "the pass over MuJoCo's contacts after mj_step: measured GRFs and contact truth into the "
            "log row, the fall check's body (lwhr_qp.plant.mj_contacts)",
            "logging": "the rest of the log row (its interned strings)",
            "mj_step": "mujoco.mj_step",
            "other": "the rest of the step (the stamps, the stability and termination checks, loop overhead)",
        },
        "loop": loop,
        "task_layer": layers,
        "mean_targets": dict(MEAN_TARGETS),
        "logging": logging_benchmarks(),
        "startup": startup,
        "load_average": load,
        "command": " ".join(sys.argv),
        "machine": machine_info(),
    }
