"""`lwhr-qp`: thin argument parsing and error reporting over the library.

Exit codes: 0 a result was written (completed, fell or timed out); 2 bad input, an OS or
library error (one line on stderr, nothing mixed into ``--out``), an interrupted run (its
partial outputs written, ``completed: false``) or an unstable simulation (outputs written,
reported as a fall).
"""

from __future__ import annotations

import argparse
import contextlib
import sys

from . import __version__
from .errors import ConfigError, LwhrError, UnknownSolverError

FALLBACK_WARNING_FRACTION = 0.10  # more QP fallbacks than this (of the control steps) -> a warning line
MAX_SAMPLES = 1_000_000  # rank --samples
MAX_STEPS = 600_000  # timing --steps: 600 s at 1 kHz, the --duration bound
MAX_WORKERS = 256  # stress --workers
COURSE_HELP = "paper, flat, slope, or a path to a course TOML file"
FLIGHT_HELP = "the paper's maps see the contact estimate (--no-flight-handling: two contacts always)"
FRICTION_HELP = "friction coefficient in (0, 10], replacing the course's; default: the course's"


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Every option's help ends with its default, except where there is none (``None``)."""

    def _get_help_string(self, action):
        if action.default is None:
            return action.help
        return super()._get_help_string(action)


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _HelpFormatter)  # the subcommands' parsers too
        super().__init__(*args, **kwargs)

    def error(self, message):  # one line, exit code 2, no usage dump
        raise SystemExit(_fail(f"{self.prog}: {message}"))


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


@contextlib.contextmanager
def _typed(file_option: str | None = None, solver_option: str | None = None):
    """Errors about a value the user typed, worded after the option: a name that is no file
    (``--course nosuch``, ``--formulation``) and an unknown solver (``--solver``, ``--strategies
    qp:nosuch``).  The errors inside a file that exists name the file and the key, as they are."""
    try:
        yield
    except ConfigError as exc:
        if file_option is None or exc.key != "<file>":
            raise
        raise SystemExit(_fail(f"{file_option} {exc.value}: {exc.why}")) from None
    except UnknownSolverError as exc:
        if solver_option is None:
            raise
        raise SystemExit(_fail(f"{solver_option}: {exc}")) from None


def _cmd_demo(args) -> int:
    from .demo import gravity_compensation_demo
    from .sim import check_run_options
    from .terrain import load_course

    check_run_options(0.0, args.duration)
    with _typed("--course"):
        load_course(args.course)
    summary = gravity_compensation_demo(args.course, args.duration, args.robot)
    for k, v in summary.items():
        print(f"{k:>18}: {v}")
    return 0


def _cmd_run(args) -> int:
    import datetime
    from pathlib import Path

    from .config import config_record
    from .outputs import _temp_in, output_folder, write_run
    from .sim import RunConfig, check_control_rate, realism_record, simulate
    from .terrain import load_course

    if args.config:
        _apply_config(args)
    if args.strategy == "closed-form" and args.solver is not None:
        src = getattr(args, "from_config", ())  # the keys the run file set: named after the file
        solver = f"{args.config}: key 'solver' = {args.solver!r}" if "solver" in src else f"--solver {args.solver}"
        strategy = f"{args.config}: key 'strategy' = 'closed-form'" if "strategy" in src else "--strategy closed-form"
        raise SystemExit(_fail(f"{solver}: {strategy} solves no QP; a solver goes with qp, auto or wbc"))
    with _typed("--course"):
        course = load_course(args.course)
    control_dt_s = check_control_rate(args.control_rate, "--control-rate")
    from .control.strategies import make_actuation

    with _typed("--formulation", "--solver"):  # validates names, files
        make_actuation(None, args.strategy, solver=args.solver, formulation=args.formulation)
    cfg = RunConfig(
        course=course,
        strategy=args.strategy,
        solver=args.solver,
        formulation=args.formulation,
        gains=args.gains,
        speed_mps=args.speed,
        duration_s=args.duration,
        control_dt_s=control_dt_s,
        friction=args.friction,
        quiet=args.quiet,
        viewer=args.viewer,
        progress=not args.quiet,
        flight_handling=args.flight_handling,
        spawn_height_m=args.spawn_height,
        initial_wheel_speed_radps=args.wheel_speed,
        task_layer=args.task_layer,
        robot=args.robot,
        terrain_knowledge=args.terrain_knowledge,
        realism=args.realism,
        seed=args.seed,
    )
    out = Path(args.out) if args.out else Path("runs") / datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    if args.video:
        try:
            import imageio  # noqa: F401
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise SystemExit(_fail("--video needs the 'video' extra: pip install 'lwhr_qp[video]'")) from None
    with output_folder(out):
        video = _temp_in(out, "video.mp4") if args.video else None
        try:
            if video is not None:
                cfg.video_path = str(video)
            result = simulate(cfg)
            result.metrics["config"] = config_record({**vars(args), "gains": cfg.gains, **realism_record(cfg)})
            paths = write_run(out, result, cfg.course, video=video)
        finally:
            if video is not None:
                video.unlink(missing_ok=True)  # published (renamed) already, or a failed run's
    m = result.metrics
    if not args.quiet:
        _print_summary(m)
        print(f"\noutputs in {out}/: " + ", ".join(p.name for p in paths.values()))
    if m["fallback_fraction"] > FALLBACK_WARNING_FRACTION:
        print(f"warning: {m['fallbacks']} QP fallbacks in {len(result.log['t_s'])} control steps "
              f"({100 * m['fallback_fraction']:.0f}%): the formulation is infeasible or the solver fails; "
              "see the status column of log.csv", file=sys.stderr)  # fmt: skip
    last = m["events"][-1] if m["events"] else ""
    if m["unstable"] or m["interrupted"]:
        return _fail(f"{last} (outputs in {out}/, completed: false)")
    return 0


def _apply_config(args) -> None:
    """``run --config FILE``: the file's options, except those given on the command line (they override it)."""
    from .config import load_run_config

    options = load_run_config(args.config)
    parser = build_parser()
    run = parser._subparsers._group_actions[0].choices["run"]
    for action in run._actions:
        action.default = argparse.SUPPRESS
    explicit = vars(parser.parse_args(args.argv))  # only the options typed (and the subcommand's defaults)
    args.from_config = set()
    for key, value in options.items():
        if key not in explicit:
            setattr(args, key, value)
            args.from_config.add(key)


def _out_dir(args, name: str):
    """The command's output folder (created and locked for the command: a context manager)."""
    import datetime
    from pathlib import Path

    from .outputs import output_folder

    default = Path("runs") / f"{name}-{datetime.datetime.now():%Y%m%d-%H%M%S}"
    return output_folder(Path(args.out) if args.out else default)


def _cmd_rank(args) -> int:
    from .outputs import Staged, _write_json, machine_info
    from .studies.rank import RANK_KEYS, rank_figure, rank_study

    if not 1 <= args.samples <= MAX_SAMPLES:
        raise SystemExit(_fail(f"--samples {args.samples}: must be in [1, {MAX_SAMPLES}]"))
    if args.seed < 0:
        raise SystemExit(_fail(f"--seed {args.seed}: must be >= 0"))
    _check_robot(args.robot)
    with _out_dir(args, "rank") as out:
        report, arrays = rank_study(args.samples, seed=args.seed, progress=not args.quiet, robot=args.robot)
        report["robot"] = args.robot or "lwhr"
        report["machine"] = machine_info()
        with Staged(out, marker="rank.json") as st:
            rank_figure(arrays, st.path("rank.png"))
            _write_json(st.path("rank.json"), report)
            st.publish()
    if not args.quiet:
        for k in RANK_KEYS:
            print(f"{k:<26} {report[k]}")
        print(f"outputs in {out}/: rank.json, rank.png")
    return 0


def _cmd_stress(args) -> int:
    from .outputs import machine_info
    from .sim import check_run_options
    from .studies.stress import (
        JOURNAL_NAME,
        build_specs,
        parse_frictions,
        parse_pushes,
        parse_strategies,
        parse_task_layers,
        run_sweep,
        summarise,
        write_stress,
    )
    from .terrain import load_course

    frictions = parse_frictions(args.friction)
    with _typed(solver_option="--strategies"):
        strategies = parse_strategies(args.strategies)
    pushes = parse_pushes(args.push)
    task_layers = parse_task_layers(args.task_layer)
    with _typed("--course"):
        load_course(args.course).build_model()  # validate (file and MuJoCo scene) before any worker starts
    check_run_options(args.speed, args.duration)
    if not 1 <= args.workers <= MAX_WORKERS:
        raise SystemExit(_fail(f"--workers {args.workers}: must be in [1, {MAX_WORKERS}]"))
    specs = build_specs(args.course, frictions, strategies, pushes, task_layers=task_layers, speed_mps=args.speed,
                        duration_s=args.duration, flight_handling=args.flight_handling)  # fmt: skip
    specs = _with_realism(_with_robot(specs, args.robot), args.realism, args.seed)
    with _out_dir(args, "stress") as out:  # checked writable (and held) before the sweep
        records = run_sweep(specs, workers=args.workers, dask_address=args.dask, progress=not args.quiet,
                            journal=out / JOURNAL_NAME, resume=args.resume, stale=out / "stress.json")  # fmt: skip
        summary = summarise(records)
        meta = {"course": args.course, "task_layers": task_layers, "robot": args.robot or "lwhr",
                "realism": args.realism or "ideal", "seed": args.seed,
                "executor": f"dask {args.dask}" if args.dask else f"processes x{args.workers}",
                "machine": machine_info()}  # fmt: skip
        paths = write_stress(out, records, summary, meta)
    if not args.quiet:
        for label, s in summary.items():
            print(stress_line(label, s))
        failed = sum(1 for r in records if r["error"])
        print(f"{len(records)} runs, {failed} failed; outputs in {out}/: " + ", ".join(p.name for p in paths.values()))
    unstable = [r for r in records if r.get("unstable")]
    if unstable:
        u = unstable[0]
        return _fail(f"{len(unstable)} of {len(records)} runs became unstable (reported as falls, unstable = True "
                     f"in {out / 'stress.csv'}), e.g. friction {u['friction']}, push {u['push']}")  # fmt: skip
    return 0


def _num(value, fmt: str, unit: str = "") -> str:
    """``value`` rounded (``fmt``) with its unit, or ``none`` where there is no value (no run completed)."""
    if value is None:
        return "none"
    return format(value, fmt) + (f" {unit}" if unit else "")


def stress_line(label: str, s: dict) -> str:
    """One combination of a stress sweep, as printed (the friction coefficient and the ratio are unitless)."""
    commanded = _num(s["max_friction_ratio_commanded_where_completed"], ".2f")
    realized = _num(s["max_friction_ratio_realized_where_completed"], ".2f")
    return f"{label:<40} lowest friction completed: {_num(s['lowest_friction_completed'], 'g')}  " + (
        f"(max friction ratio where completed: commanded {commanded}, realized {realized})"
    )


def evaluate_line(gains: str, label: str, s: dict) -> str:
    """One strategy and gain set of ``evaluate``, as printed: the rate, the median speed and the worst pitch."""
    land = s.get("landing_slip_within_0_5_rate")
    return (f"gains {gains:<8} {label:<22} completed {s['completed']}/{s['total']} "
            f"({100 * s['completion_rate']:.0f}%)  within bounds {s['completed_within_bounds']}/{s['total']} "
            f"({100 * s['within_bounds_rate']:.0f}%)  median speed {_num(s['median_avg_speed_mps'], '.2f', 'm/s')}  "
            f"worst pitch {_num(s['worst_pitch_deg'], '.1f', 'deg')}  landing slip <= 0.5 m/s "
            f"{'none' if land is None else f'{100 * land:.0f}%'}")  # fmt: skip
def _with_realism(specs, realism, seed: int):
    """The sweep's runs under ``--realism`` (validated before any worker starts), each with its noise seed
    drawn from the sweep's ``seed`` and the run's place: its course, friction and push, so the strategies of
    one place see the same noise (a paired comparison).  ``ideal`` (or none): the specs as they are."""
    import dataclasses

    import numpy as np

    from .realism import resolve_realism
    from .sim import check_seed

    if realism is None:
        return specs
    with _typed("--realism"):
        if resolve_realism(realism).name == "ideal":
            return specs
    seed = check_seed(seed, "--seed")
    places: dict = {}
    out = []
    for s in specs:
        place = places.setdefault(repr((s.course, s.friction, s.push)), len(places))
        noise = int(np.random.SeedSequence([seed, place]).generate_state(1, np.uint32)[0])
        out.append(dataclasses.replace(s, realism=realism, seed=noise))
    return out


def _realism_option(parser, seed: bool) -> None:
    parser.add_argument("--realism", default=None, metavar="ideal|sensors|robot|PATH.toml",
                        help="the robot side of every run: ideal (default, the exact loop), sensors, robot or a "
                        "realism file (docs/REALISM.md); each run's noise seed is drawn from --seed and its "
                        "place in the sweep")  # fmt: skip
    if seed:
        parser.add_argument("--seed", type=int, default=0, help="seed of the runs' noise, >= 0")


def _with_robot(specs, robot):
    """The sweep's runs on ``--robot`` (validated before any worker starts)."""
    import dataclasses

    if robot is None:
        return specs
    _check_robot(robot)
    return [dataclasses.replace(s, robot=robot) for s in specs]


def _check_robot(robot) -> None:
    """``--robot``: a bad name or file is refused before any run or output folder (naming the file and key)."""
    if robot is not None:
        from .robot import load_robot

        load_robot(robot)


def _sweep_setup(args):
    """Strategies, the checks shared by ``evaluate`` and ``scan``, and the random courses."""
    from .sim import check_run_options
    from .studies.evaluate import parse_friction_range, random_courses, strategy_labels
    from .studies.ranges import ranges_by_name

    with _typed(solver_option="--strategies"):
        strategies = strategy_labels(args.strategies)
    check_run_options(args.speed, args.duration)
    if not 1 <= args.workers <= MAX_WORKERS:
        raise SystemExit(_fail(f"--workers {args.workers}: must be in [1, {MAX_WORKERS}]"))
    friction = None if args.friction_range is None else parse_friction_range(args.friction_range)
    args.ranges = ranges_by_name(args.ranges_name, friction)
    return strategies, random_courses(args.random, args.seed, args.ranges)


def _executor_name(args) -> str:
    return f"dask {args.dask}" if args.dask else f"processes x{args.workers}"


def _cmd_evaluate(args) -> int:
    from .outputs import machine_info
    from .studies import evaluate as ev
    from .studies.stress import JOURNAL_NAME, run_sweep

    gain_sets = ev.parse_gain_sets(args.gains)
    strategies, courses = _sweep_setup(args)
    specs = ev.build_specs(courses, strategies, gain_sets, speed_mps=args.speed, duration_s=args.duration,
                           flight_handling=args.flight_handling, task_layer=args.task_layer)  # fmt: skip
    specs = _with_realism(_with_robot(specs, args.robot), args.realism, args.seed)
    with _out_dir(args, "evaluate") as out:
        records = run_sweep(specs, workers=args.workers, dask_address=args.dask, progress=not args.quiet,
                            runner=ev.run_eval, journal=out / JOURNAL_NAME, resume=args.resume,
                            desc="evaluate", stale=out / "evaluate.json", extra_fields=ev.EXTRA_FIELDS)  # fmt: skip
        records = ev.label_records(specs, records, strategies)
        summary = ev.summarise(records, strategies, gain_sets)
        report = {"seed": args.seed, "courses": len(courses), "strategies": summary[gain_sets[0]],
                  "gains": gain_sets, "by_gains": summary, "ranges_name": args.ranges_name, "ranges": args.ranges,
                  "quality_bounds": ev.QUALITY_BOUNDS, "landing_slip_bound_mps": ev.LANDING_SLIP_BOUND_MPS,
                  "duration_s": args.duration,
                  "speed_mps": args.speed, "task_layer": args.task_layer, "executor": _executor_name(args),
                  "robot": args.robot or "lwhr", "realism": args.realism or "ideal",
                  "machine": machine_info(),
                  "course_definitions": courses}  # fmt: skip
        paths = ev.write_evaluate(out, records, report)
    if not args.quiet:
        for g, rows in summary.items():
            for label, s in rows.items():
                print(evaluate_line(g, label, s))
        print(f"{len(records)} runs; outputs in {out}/: " + ", ".join(p.name for p in paths.values()))
    unstable = [r for r in records if r.get("unstable")]
    if unstable:
        return _fail(f"{len(unstable)} of {len(records)} runs became unstable (reported as falls, unstable = True "
                     f"in {out / 'evaluate.csv'}), e.g. {unstable[0]['course']} "
                     f"with {unstable[0]['label']}")  # fmt: skip
    return 0


def _cmd_robustness(args) -> int:
    from .outputs import machine_info
    from .sim import check_run_options
    from .studies import robustness as rb
    from .studies.evaluate import random_courses, strategy_labels
    from .studies.stress import JOURNAL_NAME, run_sweep
    from .terrain import load_course

    with _typed(solver_option="--strategies"):
        strategies = strategy_labels(args.strategies)
    axes = rb.parse_axes(args.latency_ms, args.noise_scale, args.mass_error)
    available = rb.realism_available()
    rb.check_axes(axes, available)
    check_run_options(args.speed, args.duration)
    if not 1 <= args.workers <= MAX_WORKERS:
        raise SystemExit(_fail(f"--workers {args.workers}: must be in [1, {MAX_WORKERS}]"))
    if args.seed < 0:
        raise SystemExit(_fail(f"--seed {args.seed}: must be >= 0"))
    defs = None if args.random is None else random_courses(args.random, args.seed)
    args.course = None if defs else args.course or "paper"
    if defs is None:
        with _typed("--course"):
            courses = [(args.course, load_course(args.course).friction)]
            load_course(args.course).build_model()  # file and MuJoCo scene, before any worker starts
    else:
        courses = [(c, c["course"]["friction"]) for c in defs]
    _check_robot(args.robot)
    if available:
        rb.check_realism(courses[0][0], rb.grid_cells(axes))
    specs = rb.build_specs(courses, strategies, rb.grid_cells(axes), args.seed, available, speed_mps=args.speed,
                           duration_s=args.duration, flight_handling=args.flight_handling,
                           task_layer=args.task_layer, robot=args.robot)  # fmt: skip
    with _out_dir(args, "robustness") as out:
        records = run_sweep(specs, workers=args.workers, dask_address=args.dask, progress=not args.quiet,
                            runner=rb.run_cell, journal=out / JOURNAL_NAME, resume=args.resume,
                            desc="robustness", stale=out / "robustness.json")  # fmt: skip
        records = rb.label_records(specs, records, strategies, rb.grid_cells(axes), courses)
        where = f"{len(courses)} random courses, seed {args.seed}" if defs else f"course {args.course}"
        meta = {"course": None if defs else args.course, "random": args.random, "seed": args.seed,
                "courses": len(courses), "course_label": where, "realism_available": available,
                "duration_s": args.duration, "speed_mps": args.speed, "task_layer": args.task_layer,
                "flight_handling": bool(args.flight_handling), "robot": args.robot or "lwhr",
                "executor": _executor_name(args), "machine": machine_info(), "course_definitions": defs}  # fmt: skip
        report = rb.study_report(records, strategies, axes, meta)
        paths = rb.write_robustness(out, records, report)
    if not args.quiet:
        for lab in report["strategies"]:
            mine = [c for c in report["cells"] if c["strategy"] == lab]
            print(f"{lab:<22} completed {sum(c['completed'] for c in mine)}/{sum(c['total'] for c in mine)} runs "
                  f"over {len(mine)} cells; largest latency completed: "
                  f"{_num(report['largest_latency_completed_ms'][lab], 'g', 'ms')}")  # fmt: skip
        print(f"{len(records)} runs; outputs in {out}/: " + ", ".join(p.name for p in paths.values()))
    unstable = [r for r in records if r.get("unstable")]
    if unstable:
        return _fail(f"{len(unstable)} of {len(records)} runs became unstable (reported as falls, unstable = True "
                     f"in {out / 'robustness.csv'})")  # fmt: skip
    return 0


def _cmd_scan(args) -> int:
    from .control.task_layer import default_gains
    from .outputs import machine_info
    from .studies import scan as sc
    from .studies.evaluate import EXTRA_FIELDS, run_eval
    from .studies.stress import JOURNAL_NAME, run_sweep

    orientation = sc.parse_pairs(args.orientation, "--orientation")
    position = sc.parse_pairs(args.position, "--position")
    strategies, courses = _sweep_setup(args)
    paper = [c["course"]["name"] for c in courses if sc.is_paper_course(c)]
    if paper:
        raise SystemExit(_fail(f"--seed {args.seed}: course {paper[0]} is the paper course; choose another seed"))
    specs = sc.build_specs(courses, strategies, orientation, position, speed_mps=args.speed, duration_s=args.duration,
                          flight_handling=args.flight_handling, task_layer=args.task_layer)  # fmt: skip
    specs = _with_robot(specs, args.robot)
    with _out_dir(args, "scan") as out:
        records = run_sweep(specs, workers=args.workers, dask_address=args.dask, progress=not args.quiet,
                            runner=run_eval, journal=out / JOURNAL_NAME, resume=args.resume, desc="scan",
                            stale=out / "scan.json", extra_fields=EXTRA_FIELDS)  # fmt: skip
        rows = sc.score_grid(specs, records)
        best = sc.best_row(rows)
        tuned = sc.find_row(rows, sc.TUNED)
        layer_default = default_gains(args.task_layer)  # the set the layer runs when none is named
        default = sc.find_row(rows, sc.grid_point_of(layer_default))
        report = {"seed": args.seed, "courses": len(courses), "strategies": [lab for lab, _, _ in strategies],
                  "grid": {"orientation": orientation, "position": position}, "rows": rows, "best": best,
                  "tuned": tuned, "best_is_tuned": tuned is not None and best is tuned,
                  "tuned_against_best": None if tuned is None else sc.paired_against(specs, records, tuned, best),
                  "tuned_against_each": sc.paired_against_each(specs, records, tuned, rows),
                  "task_layer": args.task_layer, "layer_default_gains": layer_default, "layer_default": default,
                  "best_is_layer_default": default is not None and best is default,
                  "layer_default_against_best": None if default is None else sc.paired_against(specs, records,
                                                                                                default, best),
                  "layer_default_against_each": sc.paired_against_each(specs, records, default, rows),
                  "score": {"ranking": "completion_rate, then score", "tracking_weight_per_deg": sc.TRACKING_WEIGHT,
                            "effort_weight_per_nm": sc.EFFORT_WEIGHT},
                  "ranges_name": args.ranges_name, "ranges": args.ranges, "duration_s": args.duration,
                  "speed_mps": args.speed, "flight_handling": bool(args.flight_handling), "robot": args.robot or "lwhr",
                  "machine": machine_info(), "course_definitions": courses}  # fmt: skip
        paths = sc.write_scan(out, rows, orientation, position, report)
    if not args.quiet:
        for r in sorted(rows, key=lambda r: r["rank"]):
            score = "none" if r["score"] is None else f"{r['score']:.4f}"
            print(f"#{r['rank']:<3} K_P,o/K_D,o {r['kp_o']:g}/{r['kd_o']:g}  K_P,i/K_D,i {r['kp_i']:g}/{r['kd_i']:g}  "
                  f"completed {r['completed']}/{r['runs']}  score {score}")  # fmt: skip
        is_default = f" (the {args.task_layer} layer's default, {layer_default})"
        print(f"best: {best['kp_o']:g}/{best['kd_o']:g}, {best['kp_i']:g}/{best['kd_i']:g}"
              f"{' (the shipped tuned set)' if report['best_is_tuned'] else ''}"
              f"{is_default if report['best_is_layer_default'] else ''}")  # fmt: skip
        if default is not None and default is not best:
            d = report["layer_default_against_best"]
            print(f"the {args.task_layer} layer default ({layer_default}) is #{default['rank']}: against the best it "
                  f"alone completes {d['row_only']}, the best alone {d['other_only']} (sign test p {d['p_value']:.3g})")
        print(f"{len(records)} runs; outputs in {out}/: " + ", ".join(p.name for p in paths.values()))
    return 0


def _cmd_timing(args) -> int:
    from .outputs import atomic_path, machine_info, write_json_atomic
    from .studies.timing import (
        save_problems,
        save_wbc_problems,
        timing_boxplot,
        timing_markdown,
        timing_study,
        wbc_timing_markdown,
        wbc_timing_study,
    )

    if not 1 <= args.steps <= MAX_STEPS:
        raise SystemExit(_fail(f"--steps {args.steps}: must be in [1, {MAX_STEPS}]"))
    from .terrain import load_course

    with _typed("--course"):
        load_course(args.course)  # before the folder
    _check_robot(args.robot)
    with _out_dir(args, "timing") as out:
        entries, inputs, problems, inactive = timing_study(args.steps, args.course, args.robot)
        wbc_entries, wbc_recs = wbc_timing_study(args.steps, args.course, args.robot)  # both before any file changes
        meta = {"problems": len(problems), "course": args.course, "inequalities": int(problems[0].G.shape[0]),
                "inactive": sum(inactive), "machine": machine_info()}  # fmt: skip
        clean = [{k: v for k, v in e.items() if k != "times_us"} for e in entries]
        (out / "timing.json").unlink(missing_ok=True)  # timing.json last: its presence means a complete study
        timing_boxplot(entries, out / "timing.png")
        save_problems(out / "problems", inputs, problems)
        wbc_clean = [{k: v for k, v in e.items() if k != "times_us"} for e in wbc_entries]
        save_wbc_problems(out / "problems_wbc", wbc_recs)
        with atomic_path(out / "timing_wbc.md") as tmp:
            tmp.write_text(wbc_timing_markdown(wbc_clean, wbc_recs, meta))
        write_json_atomic(out / "timing_wbc.json", wbc_clean)
        with atomic_path(out / "timing.md") as tmp:
            tmp.write_text(timing_markdown(clean, meta))
        write_json_atomic(out / "timing.json", clean)
    if not args.quiet:
        print(timing_markdown(clean, meta))
        print(wbc_timing_markdown(wbc_clean, wbc_recs, meta))
        print(f"outputs in {out}/: timing.json, timing.md, timing.png, problems/ ({len(problems)} .npz), "
              f"timing_wbc.json, timing_wbc.md, problems_wbc/ ({len(wbc_recs)} .npz)")  # fmt: skip
    return 0


def _cmd_qpbenchmark(args) -> int:
    from pathlib import Path

    from .outputs import write_json_atomic
    from .studies.qpbench import FAMILIES, family_files, run_benchmark, summary_markdown

    names = [f.strip() for f in args.families.split(",") if f.strip()]
    for name in names:
        if name not in FAMILIES:
            raise SystemExit(_fail(f"--families {args.families}: {name!r} is not one of {', '.join(FAMILIES)}"))
        family_files(Path(args.problems), name)  # a missing or empty folder fails before any output
    with _out_dir(args, "qpbenchmark") as out:
        summary = {}
        for name in names:
            summary[name] = run_benchmark(args.problems, out, name, solver=args.solver, settings=args.settings,
                                          author=args.author, quiet=args.quiet)  # fmt: skip
        write_json_atomic(out / "qpbenchmark.json", summary)
    if not args.quiet:
        for name in names:
            print(summary_markdown(name, summary[name]))
        tests = [FAMILIES[n].test_set for n in names]
        print(f"outputs in {out}/: " + ", ".join(f"{t}.csv, {t}.md" for t in tests) + ", qpbenchmark.json")
    return 0


def _cmd_compare(args) -> int:
    from .outputs import machine_info
    from .sim import check_run_options
    from .studies.compare import compare_study, write_compare
    from .studies.stress import parse_strategies
    from .terrain import load_course

    with _typed("--course"):
        course = load_course(args.course)
    if args.friction is not None:
        course = course.with_friction(args.friction)
    with _typed(solver_option="--strategies"):
        strategies = parse_strategies(args.strategies)
    check_run_options(5.0, args.duration)
    _check_robot(args.robot)
    _with_realism([], args.realism, args.seed)  # validated before the output folder
    with _out_dir(args, "compare") as out:
        result = compare_study(course, strategies, duration_s=args.duration, task_layer=args.task_layer,
                               robot=args.robot, realism=args.realism, seed=args.seed)  # fmt: skip
        paths = write_compare(out, result, course, {"course": course.name, "friction": course.friction,
                                                    "robot": args.robot or "lwhr",
                                                    "realism": args.realism or "ideal", "seed": args.seed,
                                                    "task_layer": args.task_layer,
                                                    "machine": machine_info()})  # fmt: skip
    if not args.quiet:
        print(paths["markdown"].read_text())
        print(f"outputs in {out}/: " + ", ".join(str(p.relative_to(out)) for p in paths.values()))
    unstable = [k for k, r in result["runs"].items() if r.metrics["unstable"]]
    if unstable:
        return _fail(f"the {', '.join(unstable)} run became unstable (reported as a fall); outputs in {out}/")
    return 0


def _cmd_bench(args) -> int:
    from .benchmarks import (
        bench_report,
        logging_line,
        loop_table,
        mean_table,
        realism_lines,
        startup_lines,
        task_layer_table,
    )
    from .outputs import write_json_atomic
    from .sim import check_run_options
    from .terrain import load_course

    check_run_options(5.0, args.duration)
    if args.repeats < 1:
        raise SystemExit(_fail(f"--repeats {args.repeats}: must be >= 1"))
    with _typed("--course"):
        load_course(args.course)  # validate before any run or folder
    _check_robot(args.robot)
    from .realism import resolve_realism

    resolve_realism(args.realism)  # a bad name or file: refused before any run or folder
    progress = None if args.quiet else (lambda line: print(line, file=sys.stderr))
    with _out_dir(args, "bench") as out:
        report = bench_report(course=args.course, duration_s=args.duration, repeats=args.repeats, progress=progress,
                              robot=args.robot, realism=args.realism)  # fmt: skip
        write_json_atomic(out / "bench.json", report)
    if not args.quiet:
        print(loop_table(report["loop"]))
        print("\nmean loop cost per step over every step of each run, beside the median (multiples of mj_step)")
        print(mean_table(report["loop"]))
        if report["realism"] != "ideal":
            print(realism_lines(report["loop"]))
        print(logging_line(report["logging"]))
        print(startup_lines(report["startup"]))
        print("\ncontroller step per task layer on the Python path (Controller.step, every run fast_path=False, "
              "so the layers are compared on one code path), as a multiple of the closed form's (paper layer)")
        print(task_layer_table(report["task_layer"]))
        print(f"outputs in {out}/: bench.json")
    return 0


def _ratio(r: float | None) -> str:
    """A friction ratio (tangential over mu times normal; <= 1 inside the cone) for the console."""
    return "none" if r is None else f"{r:.3f}"


def _cmd_reproduce(args) -> int:
    from pathlib import Path

    from .studies import reproduce as rp

    rp.parse_only(args.only)  # before the folder is created
    out = Path(args.out) if args.out else Path("runs") / "reproduce"
    command = ("lwhr-qp reproduce" + (" --quick" if args.quick else "") + (f" --only {args.only}" if args.only else "")
               + f" --out {out}")  # fmt: skip
    results = rp.reproduce(out, quick=args.quick, only=args.only, progress=not args.quiet, command=command)
    docs = rp.default_docs()
    if args.quick and docs is not None:
        bad = rp.check_docs(docs, results, dict(rp.QUICK_CHECKS))
        for line in bad:
            print(f"mismatch: {line}", file=sys.stderr)
        if bad:
            return _fail(f"{len(bad)} quoted number(s) differ from the fresh results (outputs in {out}/)")
    if not args.quiet:
        print(f"outputs in {out}/: results/ ({', '.join(results)}), figures/"
              + ("" if not args.quick or docs is None else f"; the docs' quoted numbers hold ({docs})"))  # fmt: skip
    return 0


def _cmd_paper_notes(args) -> int:
    import warnings

    from .studies import paper_notes

    for name in paper_notes.check_names(args.checks):  # all named checks known, before any runs
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            print(paper_notes.CHECKS[name](), flush=True)
    return 0


def _cmd_aim_grid(args) -> int:
    from .outputs import machine_info, write_json_atomic
    from .sim import check_run_options
    from .studies import aim_grid as ag
    from .studies.scan import parse_pairs

    orientation, position = parse_pairs(args.orientation, "--orientation"), parse_pairs(args.position, "--position")
    check_run_options(5.0, args.duration)
    progress = None if args.quiet else (lambda row: print(ag.row_line(row), flush=True))
    with _out_dir(args, "aim-grid") as out:
        rows = ag.aim_grid(orientation, position, args.friction, args.strategy, args.duration, progress=progress)
        write_json_atomic(out / "aim_grid.json", {"friction": args.friction, "strategy": args.strategy,
                                                  "task_layer": "friction-aware", "duration_s": args.duration,
                                                  "rows": rows, "machine": machine_info()})  # fmt: skip
    if not args.quiet:
        print(f"outputs in {out}/: aim_grid.json")
    return 0


def _print_summary(m: dict) -> None:
    rows = [
        ("course", m["course"]),
        ("strategy", m["strategy"] + (f" / {m['solver']}" if m["solver"] else "")),
        ("gains", m["gains"]),
        ("completed", m["completed"]),
        ("fell", m["fell"]),
        ("sim time (s)", f"{m['sim_time_s']:.3f}"),
        ("distance (m)", f"{m['distance_m']:.2f}"),
        ("avg CoM speed (m/s)", f"{m['avg_com_speed_mps']:.2f}"),
        (
            "max |roll, pitch, yaw| (deg)",
            ", ".join(f"{m['max_abs_orientation_error_deg'][k]:.2f}" for k in ("roll", "pitch", "yaw")),
        ),
        (
            "rms roll, pitch, yaw (deg)",
            ", ".join(f"{m['rms_orientation_error_deg'][k]:.2f}" for k in ("roll", "pitch", "yaw")),
        ),
        ("CoM height range (m)", f"{m['com_height_range_m']:.3f}"),
        ("max friction ratio, commanded GRFs", _ratio(m["max_friction_ratio_commanded"])),
        ("max friction ratio, realized (MuJoCo)", _ratio(m["max_friction_ratio_realized"])),
        ("steps commanding tension (f_n <= 0)", m["tension_steps"]),
        ("max slip speed (m/s)", f"{m['max_slip_speed_mps']:.3f}"),
        ("GRF tracking RMSE (N)", f"{m['grf_tracking_rmse_n']:.2f}"),
        (
            "controller step median / p99 (us)",
            f"{m['controller_step_us']['median']:.0f} / {m['controller_step_us']['p99']:.0f}",
        ),
        ("real-time factor", f"{m['real_time_factor']:.1f}"),
        ("fallbacks", m["fallbacks"]),
    ]
    st = m.get("standing")
    if st is not None:  # a standing run (speed 0): what it measured
        what = (f"{'stood' if st['stood'] else 'did not stand'} {st['stood_s']:.3f} s, CoM drift {st['drift_m']:.3f} m "
                f"(max {st['max_drift_m']:.3f} m), peak orientation error {st['peak_orientation_error_deg']:.2f} deg")
        rows.insert([k for k, _ in rows].index("fell") + 1, ("standing", what))
    w = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{w}}  {v}")
    for e in m.get("events", []):
        print(f"  - {e}")


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
    return v


def _finite_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if v != v or v in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"{text!r} must be finite")
    return v


def _friction(text: str) -> float:
    """A friction coefficient typed on the command line, in (0, MAX_FRICTION]."""
    from .terrain import MAX_FRICTION

    v = _positive_float(text)
    if v > MAX_FRICTION:
        raise argparse.ArgumentTypeError(f"{text!r} must be in (0, {MAX_FRICTION:g}] (a friction coefficient)")
    return v
def _spawn_height(text: str) -> float:
    """``--spawn-height`` (m), in [0, MAX_SPAWN_HEIGHT_M]: refused naming the option, not in the simulator's words."""
    from .sim import MAX_SPAWN_HEIGHT_M

    v = _finite_float(text)
    if not 0.0 <= v <= MAX_SPAWN_HEIGHT_M:
        raise argparse.ArgumentTypeError(f"{text!r} must be in [0, {MAX_SPAWN_HEIGHT_M:g}] m")
    return v


def _wheel_speed(text: str) -> float:
    """``--wheel-speed`` (rad/s), at most MAX_WHEEL_SPEED_RADPS in magnitude."""
    from .sim import MAX_WHEEL_SPEED_RADPS

    v = _finite_float(text)
    if abs(v) > MAX_WHEEL_SPEED_RADPS:
        raise argparse.ArgumentTypeError(f"{text!r} must be within +-{MAX_WHEEL_SPEED_RADPS:g} rad/s")
    return v


def _gains_option(text: str) -> str:
    """``--gains``: a gain-set name, or a gain file (checked when the run is assembled, naming the key)."""
    from .config import is_gain_file
    from .control.controller import GAIN_SETS

    if text in GAIN_SETS or is_gain_file(text):
        return text
    raise argparse.ArgumentTypeError(f"{text!r}: not a gain set ({', '.join(GAIN_SETS)}) nor a gain file (PATH.toml)")


def _robot_option(parser) -> None:
    parser.add_argument("--robot", default=None, metavar="NAME|PATH",
                        help="the robot: lwhr (the paper's, the default), lwhr_large, or a robot file "
                        "(docs/ROBOTS.md); the gains follow it by the same closed-loop frequencies")  # fmt: skip


def _task_layer_option(parser) -> None:
    from .control.task_layer import TASK_LAYERS

    parser.add_argument("--task-layer", default="paper", choices=TASK_LAYERS,
                        help="the task layer: the paper's, or friction-aware (docs/TASK_LAYER.md)")  # fmt: skip


def _add_demo_and_run(sub) -> None:
    """The subcommands demo and run: one robot on one course."""
    demo = sub.add_parser("demo", help="model demo: the paper course under gravity-compensating torques")
    demo.add_argument("--course", default="paper", help=COURSE_HELP)
    demo.add_argument("--duration", type=float, default=3.0, help="simulated time (s)")
    _robot_option(demo)
    demo.set_defaults(func=_cmd_demo)

    run = sub.add_parser("run", help="the balance controller on a course in MuJoCo (the main job)")
    run.add_argument("--course", default="paper", help=COURSE_HELP)
    run.add_argument("--strategy", default="closed-form", choices=["closed-form", "qp", "auto", "wbc"],
                     help="force distribution: the closed form (19)-(21), a QP, auto (closed form, QP where a "
                     "cone binds), or the whole-body QP (docs/WBC.md)")  # fmt: skip
    run.add_argument(
        "--solver", default=None, help="QP solver for qp, auto and wbc (qpsolvers name or proxqp-native, "
        "osqp-native, daqp-native); default: the formulation's; refused with closed-form, which uses none"
    )
    run.add_argument("--formulation", default=None, help="QP formulation: wrench_tracking, torque_limited, free_fx, "
                     "or a TOML path; default: wrench_tracking (wbc: formulations/wbc.toml)")  # fmt: skip
    run.add_argument(
        "--gains",
        default=None,
        type=_gains_option,
        metavar="NAME|PATH.toml",
        help="tuned, hand-tuned, minimal, paper, stiff-height, or a gain file (keys of lwhr_qp.params.Gains, "
        "unnamed ones from tuned; docs/OUTPUTS.md); 'paper' is eq. (33) as printed (docs/REPRODUCTION.md); "
        "default: the task layer's (tuned for paper, hand-tuned for friction-aware)",
    )
    run.add_argument("--speed", type=_finite_float, default=5.0, help="desired forward speed v_d (m/s); paper: 5")
    run.add_argument("--duration", type=_positive_float, default=10.0, help="time limit (s), at most 600")
    run.add_argument("--control-rate", type=_positive_float, default=1000.0, help="control rate (Hz)")
    run.add_argument("--friction", type=_friction, default=None,
                     help=FRICTION_HELP)
    run.add_argument(
        "--flight-handling",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="let the controller see the per-wheel contact estimate and handle flight and landing "
        "(--no-flight-handling: the paper's two contacts at every step; see docs/REPRODUCTION.md)",
    )
    _task_layer_option(run)
    run.add_argument("--terrain-knowledge", default=None, choices=["map", "noisy-map", "none"],
                     help="what the controller knows of the terrain: map, the course's panels (slope "
                     "feed-forward, contact estimate, drop and ramp previews), noisy-map (with the realism's "
                     "offset and slope error), or none (the ground sensed under the wheels, previews off); "
                     "default: the realism's (map but for robot)")  # fmt: skip
    run.add_argument("--realism", default=None, metavar="ideal|sensors|robot|PATH.toml",
                     help="the robot side: ideal (default, the exact loop), sensors (sensor noise and latency), "
                     "robot (sensors, actuator model, model mismatch, noisy-map) or a realism file "
                     "(docs/REALISM.md)")  # fmt: skip
    run.add_argument("--seed", type=int, default=0, help="seed of every noise of the run, >= 0")
    run.add_argument("--spawn-height", type=_spawn_height, default=0.0, help="spawn this far above the ground (m)")
    run.add_argument("--wheel-speed", type=_wheel_speed, default=0.0, help="initial wheel rate of both wheels (rad/s)")
    run.add_argument("--out", default=None, help="output folder; default runs/<timestamp>")
    run.add_argument("--video", action="store_true", help="write video.mp4 (offscreen, MUJOCO_GL=egl)")
    run.add_argument("--viewer", action="store_true", help="open MuJoCo's interactive viewer")
    run.add_argument("--quiet", action="store_true", help="no summary and no progress bar; errors and warnings only")
    _robot_option(run)
    run.add_argument("--config", default=None, metavar="PATH.toml",
                     help="a run file holding any of these options (docs/OUTPUTS.md, 'Run file'); options given "
                     "on the command line override it; metrics.json's config is such a file")  # fmt: skip
    run.set_defaults(func=_cmd_run)


def _add_rank_and_stress(sub) -> None:
    """The subcommands rank and the friction sweep."""
    rank = sub.add_parser("rank", help="rank of G_C on sampled reachable configurations (rank.json, rank.png)")
    rank.add_argument("--samples", type=int, default=2000, help="configurations sampled, at most 1000000")
    rank.add_argument("--seed", type=int, default=0, help="random seed, >= 0")
    rank.add_argument("--out", default=None, help="output folder; default runs/rank-<timestamp>")
    _robot_option(rank)
    rank.add_argument("--quiet", action="store_true", help="print nothing but errors")
    rank.set_defaults(func=_cmd_rank)

    stress = sub.add_parser("stress", help="friction-limit sweep over strategies (stress.csv, stress.json, stress.png)")
    stress.add_argument("--friction", default="0.2,0.3,0.4,0.5,0.6,0.8,1.0",
                        help="friction coefficients to sweep, comma-separated, each in (0, 10]")  # fmt: skip
    stress.add_argument("--strategies", default="closed-form,qp,auto",
                        help="strategies, comma-separated, each with an optional :solver "
                        "(e.g. closed-form,qp:proxqp-native,auto,wbc; qp and auto alone: proxqp-native)")  # fmt: skip
    stress.add_argument("--course", default="paper", help=COURSE_HELP)
    stress.add_argument("--push", action="append", default=None,
                        help="a lateral push fx,fy,fz (N) at t = 1 s for 0.1 s, swept as one more axis; "
                        "repeatable; default: no push")  # fmt: skip
    stress.add_argument("--speed", type=_finite_float, default=5.0, help="desired forward speed v_d (m/s)")
    stress.add_argument("--duration", type=_positive_float, default=10.0, help="time limit of each run (s)")
    stress.add_argument("--workers", type=int, default=2, help="runs in parallel (processes), 1 to 256")
    stress.add_argument("--dask", default=None, metavar="ADDRESS", help="run on a Dask scheduler (tcp://host:port)")
    stress.add_argument("--out", default=None, help="output folder; default runs/stress-<timestamp>")
    stress.add_argument("--resume", action="store_true",
                        help="keep the finished runs in OUT/records.jsonl and run only the others")  # fmt: skip
    stress.add_argument("--flight-handling", action=argparse.BooleanOptionalAction, default=True,
                        help=FLIGHT_HELP)
    stress.add_argument("--task-layer", "--task-layers", dest="task_layer", default="paper",
                        help="task layers, comma-separated: paper, friction-aware (docs/TASK_LAYER.md)")  # fmt: skip
    _robot_option(stress)
    _realism_option(stress, seed=True)
    stress.add_argument("--quiet", action="store_true", help="print nothing but errors")
    stress.set_defaults(func=_cmd_stress)


def _add_evaluate_and_scan(sub) -> None:
    """The subcommands the random-course sweeps: evaluate (held out) and scan (training)."""
    for name, helptext in (("evaluate", "every strategy on random held-out courses (evaluate.json, .csv, .png)"),
                           ("scan", "grid scan of the orientation and position gains on random training courses")):
        sp = sub.add_parser(name, help=helptext)
        from .studies import scan as _sc

        sp.add_argument("--random", type=int, default=50 if name == "evaluate" else _sc.DEFAULT_COURSES, metavar="N",
                        help="number of random courses")  # fmt: skip
        sp.add_argument("--seed", type=int, default=1 if name == "evaluate" else _sc.DEFAULT_SEED,
                        help="course seed, >= 0")  # fmt: skip
        strategies = "closed-form,qp,auto,wbc" if name == "evaluate" else _sc.DEFAULT_STRATEGIES
        sp.add_argument("--strategies", default=strategies,
                        help="strategies, comma-separated, each with an optional :solver (as stress)")  # fmt: skip
        if name == "evaluate":
            sp.add_argument("--gains", default="tuned",
                            help="comma-separated gain sets or gain files, e.g. tuned,paper,mine.toml")
        else:
            from .studies.scan import DEFAULT_ORIENTATION, DEFAULT_POSITION

            sp.add_argument("--orientation", default=DEFAULT_ORIENTATION, help="K_P,o/K_D,o pairs, comma-separated")
            sp.add_argument("--position", default=DEFAULT_POSITION, help="K_P,i/K_D,i pairs, comma-separated")
        sp.add_argument("--speed", type=_finite_float, default=5.0, help="desired forward speed v_d (m/s)")
        sp.add_argument("--duration", type=_positive_float, default=10.0, help="time limit of each run (s)")
        sp.add_argument("--workers", type=int, default=2, help="runs in parallel (processes), 1 to 256")
        sp.add_argument("--dask", default=None, metavar="ADDRESS", help="run on a Dask scheduler (tcp://host:port)")
        sp.add_argument("--out", default=None, help=f"output folder; default runs/{name}-<timestamp>")
        sp.add_argument("--resume", action="store_true", help="keep the finished runs in OUT/records.jsonl")
        sp.add_argument("--flight-handling", action=argparse.BooleanOptionalAction, default=True,
                        help=FLIGHT_HELP)
        sp.add_argument("--ranges", dest="ranges_name", default="paper", choices=("paper", "wide"),
                        help="the generator's ranges: paper (lwhr_qp.studies.evaluate.RANGES) or wide "
                        "(steeper, tighter, longer, harder pushes; docs/RANGES.md)")  # fmt: skip
        sp.add_argument("--friction-range", default=None, metavar="LO,HI",
                        help="friction of the generated courses, drawn uniformly; default: 0.6,1.0 "
                        "(lwhr_qp.studies.evaluate.RANGES)")  # fmt: skip
        _task_layer_option(sp)
        _robot_option(sp)
        if name == "evaluate":
            _realism_option(sp, seed=False)  # --seed draws the courses and the runs' noise
        sp.add_argument("--quiet", action="store_true", help="print nothing but errors")
        sp.set_defaults(func=_cmd_evaluate if name == "evaluate" else _cmd_scan)


def _add_robustness(sub) -> None:
    """The subcommand robustness: every strategy over a latency x noise x mass-error grid."""
    from .studies import robustness as rb

    sp = sub.add_parser("robustness", help="completion of every strategy over latency, sensor noise and mass "
                        "error (robustness.json, .csv, .png)")  # fmt: skip
    sp.add_argument("--strategies", default=rb.DEFAULT_STRATEGIES,
                    help="strategies, comma-separated, each with an optional :solver (as stress)")  # fmt: skip
    sp.add_argument("--latency-ms", default=rb.DEFAULT_LATENCY_MS, help="total latencies (ms), each in [0, 1000]")
    sp.add_argument("--noise-scale", default=rb.DEFAULT_NOISE_SCALE, help="factors on the sensor noise, each >= 0")
    sp.add_argument("--mass-error", default=rb.DEFAULT_MASS_ERROR,
                    help="robot mass errors e (mass x (1 + e), the model nominal), each > -1")  # fmt: skip
    where = sp.add_mutually_exclusive_group()
    where.add_argument("--course", default=None, help=COURSE_HELP + "; default: paper")  # None: --random tells
    where.add_argument("--random", type=int, default=None, metavar="N", help="N random courses instead of --course")
    sp.add_argument("--seed", type=int, default=1, help="sweep seed, >= 0: the random courses and every run's noise")
    sp.add_argument("--speed", type=_finite_float, default=5.0, help="desired forward speed v_d (m/s)")
    sp.add_argument("--duration", type=_positive_float, default=10.0, help="time limit of each run (s)")
    sp.add_argument("--workers", type=int, default=2, help="runs in parallel (processes), 1 to 256")
    sp.add_argument("--dask", default=None, metavar="ADDRESS", help="run on a Dask scheduler (tcp://host:port)")
    sp.add_argument("--out", default=None, help="output folder; default runs/robustness-<timestamp>")
    sp.add_argument("--resume", action="store_true", help="keep the finished runs in OUT/records.jsonl")
    sp.add_argument("--flight-handling", action=argparse.BooleanOptionalAction, default=True, help=FLIGHT_HELP)
    _task_layer_option(sp)
    _robot_option(sp)
    sp.add_argument("--quiet", action="store_true", help="print nothing but errors")
    sp.set_defaults(func=_cmd_robustness)


def _add_solver_studies(sub) -> None:
    """The subcommands the solver and loop-cost studies: timing, qpbenchmark, bench."""
    timing = sub.add_parser("timing", help="replay recorded paper-course problems through every solver")
    timing.add_argument("--steps", type=int, default=1000, help="control steps recorded (problems), at most 600000")
    timing.add_argument("--course", default="paper", help=COURSE_HELP)
    timing.add_argument("--out", default=None, help="output folder; default runs/timing-<timestamp>")
    _robot_option(timing)
    timing.add_argument("--quiet", action="store_true", help="print nothing but errors")
    timing.set_defaults(func=_cmd_timing)

    qpb = sub.add_parser("qpbenchmark", help="qpbenchmark report on the problems timing recorded (extra: qpbenchmark)")
    qpb.add_argument("--problems", required=True, metavar="DIR", help="the folder `timing --out DIR` wrote")
    qpb.add_argument("--families", default="force,wbc",
                     help="comma-separated: force (problems/), wbc (problems_wbc/); default force,wbc")  # fmt: skip
    qpb.add_argument("--solver", default=None, help="only this solver (default: every installed one)")
    qpb.add_argument("--settings", default=None, help="only these settings: default, low_accuracy, mid_accuracy, "
                     "high_accuracy (default: all four)")  # fmt: skip
    qpb.add_argument("--author", default="lwhr-qp", help="the report's 'Run by' field; default lwhr-qp")
    qpb.add_argument("--out", default=None, help="output folder; default runs/qpbenchmark-<timestamp>")
    qpb.add_argument("--quiet", action="store_true", help="no progress bar, log lines or summary tables")
    qpb.set_defaults(func=_cmd_qpbenchmark)

    bench = sub.add_parser("bench", help="closed-loop cost per step as a multiple of mj_step (bench.json)")
    bench.add_argument("--course", default="paper", help=COURSE_HELP)
    bench.add_argument("--duration", type=_positive_float, default=10.0, help="time limit of each run (s)")
    bench.add_argument("--repeats", type=int, default=3, help="runs per strategy, interleaved")
    bench.add_argument("--out", default=None, help="output folder; default runs/bench-<timestamp>")
    _robot_option(bench)
    bench.add_argument("--realism", default="ideal", metavar="ideal|sensors|robot|PATH.toml",
                       help="also run every strategy under this realism (docs/REALISM.md), interleaved with its "
                       "ideal runs: bench.json gains its mean loop cost per step and its ratio to ideal's "
                       "(target 1.2); default ideal (none)")  # fmt: skip
    bench.add_argument("--quiet", action="store_true", help="print nothing but errors (no progress lines)")
    bench.set_defaults(func=_cmd_bench)


def _add_compare_and_reproduce(sub) -> None:
    """The subcommands compare on one course, and reproduce the docs' numbers."""
    compare = sub.add_parser("compare", help="closed form vs QP vs auto vs wbc on one course, and why their forces "
                             "differ (compare.md, compare.json, per-run log.csv)")  # fmt: skip
    compare.add_argument("--course", default="paper", help=COURSE_HELP)
    compare.add_argument("--friction", type=_friction, default=None,
                         help=FRICTION_HELP)
    compare.add_argument("--strategies", default="closed-form,qp,auto,wbc",
                         help="strategies, comma-separated, each with an optional :solver (as stress)")  # fmt: skip
    compare.add_argument("--duration", type=_positive_float, default=10.0, help="time limit of each run (s)")
    _task_layer_option(compare)
    _robot_option(compare)
    _realism_option(compare, seed=True)
    compare.add_argument("--out", default=None, help="output folder; default runs/compare-<timestamp>")
    compare.add_argument("--quiet", action="store_true", help="print nothing but errors")
    compare.set_defaults(func=_cmd_compare)
    reproduce = sub.add_parser("reproduce", help="regenerate every number and figure the docs quote "
                               "(results/*.json, figures/*.png; docs/REPRODUCTION.md)")  # fmt: skip
    reproduce.add_argument("--quick", action="store_true",
                           help="a subset, then check the docs' numbers it covers against it (exit 2 on a mismatch)")
    reproduce.add_argument("--only", default=None, metavar="STUDIES", help="comma-separated studies to run")
    reproduce.add_argument("--out", default=None, help="output folder; default runs/reproduce")
    reproduce.add_argument("--quiet", action="store_true", help="no progress lines")
    reproduce.set_defaults(func=_cmd_reproduce)
    notes = sub.add_parser("paper-notes", help="measure the facts docs/PAPER_NOTES.md relies on, one line per check")
    notes.add_argument("checks", nargs="*", metavar="CHECK", help="checks to run (default: all): inertia, home, "
                       "material-point, osqp-tolerance, regularisation, osqp-backend")  # fmt: skip
    notes.set_defaults(func=_cmd_paper_notes)
    aim = sub.add_parser("aim-grid", help="the friction-aware layer's aim (docs/TASK_LAYER.md) at every point of a "
                         "gain grid, one paper-course run each (aim_grid.json)")  # fmt: skip
    aim.add_argument("--orientation", default="60/20,100/30,150/45", help="K_P,o/K_D,o pairs, comma-separated")
    aim.add_argument("--position", default="150/40,200/60", help="K_P,i/K_D,i pairs, comma-separated")
    aim.add_argument("--friction", type=_friction, default=0.35, help="the paper course's friction coefficient")
    aim.add_argument("--strategy", default="wbc", choices=["closed-form", "qp", "auto", "wbc"],
                     help="force distribution, as run's")  # fmt: skip
    aim.add_argument("--duration", type=_positive_float, default=10.0, help="time limit of each run (s)")
    aim.add_argument("--out", default=None, help="output folder; default runs/aim-grid-<timestamp>")
    aim.add_argument("--quiet", action="store_true", help="print nothing but errors")
    aim.set_defaults(func=_cmd_aim_grid)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="lwhr-qp", description="Balance control of a legged-wheel hybrid robot (LWHR).")
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_demo_and_run(sub)
    _add_rank_and_stress(sub)
    _add_evaluate_and_scan(sub)
    _add_robustness(sub)
    _add_solver_studies(sub)
    _add_compare_and_reproduce(sub)
    for choice in sub._choices_actions:  # each subcommand's --help opens with its one-line summary
        sub.choices[choice.dest].description = sub.choices[choice.dest].description or choice.help
    return p


def _os_error(exc: OSError) -> str:
    """One line naming the file and the cause of an OS error."""
    cause = exc.strerror or str(exc) or type(exc).__name__
    names = [str(f) for f in (exc.filename, exc.filename2) if f is not None]
    if not names and "shared object" in cause:  # llvmlite (numba) that cannot map its library
        return f"cannot load a shared library: {' '.join(cause.split())[:160]} (is ulimit -v too low?)"
    return f"{' -> '.join(names)}: {cause}" if names else f"{type(exc).__name__}: {cause}"


def _library_error(exc: Exception) -> str | None:
    """MuJoCo's own errors, as one line; None for anything else."""
    mj = sys.modules.get("mujoco")
    kinds = tuple(k for k in (getattr(mj, "FatalError", None), getattr(mj, "UnexpectedError", None)) if k)
    if kinds and isinstance(exc, kinds):
        return "MuJoCo: " + " ".join(str(exc).split())
    return None


class _Interrupt:
    """SIGINT and SIGTERM alike: the first raises ``KeyboardInterrupt`` (the clean-up of a Ctrl-C:
    temporary files removed, workers stopped); a repeated one is ignored while that clean-up runs."""

    def __init__(self):
        self.seen = False

    def __call__(self, signum, frame):
        if not self.seen:
            self.seen = True
            raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    import signal
    import threading
    import warnings

    # GLFW reports a missing display through warnings before MuJoCo raises; the error we print says it all
    warnings.filterwarnings("ignore", module=r"glfw(\..*)?")
    old, interrupt, sigs = {}, _Interrupt(), (signal.SIGINT, signal.SIGTERM)
    if threading.current_thread() is threading.main_thread():
        old = {s: signal.signal(s, interrupt) for s in sigs}
    try:
        args = build_parser().parse_args(argv)
        args.argv = list(sys.argv[1:] if argv is None else argv)  # run --config: which options were typed
        return int(args.func(args) or 0)
    except SystemExit as exc:
        return int(exc.code) if isinstance(exc.code, int) else 2
    except LwhrError as exc:
        return _fail(" ".join(str(exc).split()))
    except OSError as exc:
        return _fail(_os_error(exc))
    except KeyboardInterrupt:
        interrupt.seen = True
        return _fail("interrupted")
    except MemoryError:
        return _fail("out of memory")
    except ImportError as exc:  # a dependency that cannot load (missing, broken, or out of address space)
        why = " ".join(str(exc).split())
        return _fail(f"cannot import {exc.name or 'a dependency'}: {why[:160]} (is ulimit -v too low?)")
    except Exception as exc:
        line = _library_error(exc)
        if line is None:
            raise
        return _fail(line)
    finally:
        for s, h in old.items():  # the program itself (argv None), interrupted: a repeated signal
            # during the interpreter's exit must not turn exit 2 into a death by signal (143)
            signal.signal(s, signal.SIG_IGN if interrupt.seen and argv is None else h)


if __name__ == "__main__":
    sys.exit(main())
