"""`lwhr-qp`: thin argument parsing and error reporting over the library."""

from __future__ import annotations

import argparse
import sys

from .errors import LwhrError


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit code 2, no usage dump
        raise SystemExit(_fail(f"{self.prog}: {message}"))


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def _cmd_demo(args) -> int:
    from .demo import gravity_compensation_demo

    summary = gravity_compensation_demo(args.course, args.duration)
    for k, v in summary.items():
        print(f"{k:>18}: {v}")
    return 0


def _cmd_run(args) -> int:
    import datetime
    from pathlib import Path

    from .distribution import check_strategy, make_distributor
    from .outputs import write_run
    from .sim import RunConfig, simulate
    from .terrain import load_course

    course = load_course(args.course)
    check_strategy(args.strategy)
    make_distributor(args.strategy, solver=args.solver, formulation=args.formulation)  # validates names and files
    cfg = RunConfig(
        course=course,
        strategy=args.strategy,
        solver=args.solver,
        formulation=args.formulation,
        gains=args.gains,
        speed_mps=args.speed,
        duration_s=args.duration,
        control_dt_s=1.0 / args.control_rate,
        friction=args.friction,
        quiet=args.quiet,
        viewer=args.viewer,
        progress=not args.quiet,
    )
    out = Path(args.out) if args.out else Path("runs") / datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    if args.video:
        cfg.video_path = str(out / "video.mp4")
    result = simulate(cfg)
    paths = write_run(out, result, cfg.course)
    if not args.quiet:
        _print_summary(result.metrics)
        print(
            f"\noutputs in {out}/: " + ", ".join(p.name for p in paths.values()) + (", video.mp4" if args.video else "")
        )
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
        ("max friction ratio", f"{m['max_friction_ratio']:.3f}"),
        ("max slip speed (m/s)", f"{m['max_slip_speed_mps']:.3f}"),
        ("GRF tracking RMSE (N)", f"{m['grf_tracking_rmse_n']:.2f}"),
        (
            "controller step median / p99 (us)",
            f"{m['controller_step_us']['median']:.0f} / {m['controller_step_us']['p99']:.0f}",
        ),
        ("real-time factor", f"{m['real_time_factor']:.1f}"),
        ("fallbacks", m["fallbacks"]),
    ]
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


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="lwhr-qp", description="Balance control of a legged-wheel hybrid robot (LWHR).")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    demo = sub.add_parser("demo", help="model demo: the paper course under gravity-compensating torques")
    demo.add_argument("--course", default="paper")
    demo.add_argument("--duration", type=float, default=3.0)
    demo.set_defaults(func=_cmd_demo)

    run = sub.add_parser("run", help="the balance controller on a course in MuJoCo (the main job)")
    run.add_argument("--course", default="paper", help="paper, flat, slope, or a path to a course TOML file")
    run.add_argument("--strategy", default="closed-form", choices=["closed-form", "qp", "auto"])
    run.add_argument(
        "--solver", default=None, help="QP solver (qpsolvers name or proxqp-native, osqp-native, daqp-native)"
    )
    run.add_argument("--formulation", default=None, help="wrench_tracking, torque_limited, free_fx, or a TOML path")
    run.add_argument(
        "--gains", default="tuned", choices=["tuned", "minimal", "paper"], help="'paper' is eq. (33) as printed"
    )
    run.add_argument("--speed", type=_finite_float, default=5.0, help="desired forward speed v_d (m/s); paper: 5")
    run.add_argument("--duration", type=_positive_float, default=10.0, help="time limit (s)")
    run.add_argument("--control-rate", type=_positive_float, default=1000.0, help="control rate (Hz); default 1 kHz")
    run.add_argument("--friction", type=_positive_float, default=None, help="override the course's friction")
    run.add_argument("--out", default=None, help="output folder; default runs/<timestamp>")
    run.add_argument("--video", action="store_true", help="write video.mp4 (offscreen, MUJOCO_GL=egl)")
    run.add_argument("--viewer", action="store_true", help="open MuJoCo's interactive viewer")
    run.add_argument("--quiet", action="store_true")
    run.set_defaults(func=_cmd_run)
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        return int(args.func(args) or 0)
    except SystemExit as exc:
        return int(exc.code) if isinstance(exc.code, int) else 2
    except LwhrError as exc:
        return _fail(str(exc))
    except KeyboardInterrupt:
        return _fail("interrupted")


if __name__ == "__main__":
    sys.exit(main())
