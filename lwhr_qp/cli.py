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


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="lwhr-qp", description="Balance control of a legged-wheel hybrid robot (LWHR).")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    demo = sub.add_parser("demo", help="model demo: the paper course under gravity-compensating torques")
    demo.add_argument("--course", default="paper")
    demo.add_argument("--duration", type=float, default=3.0)
    demo.set_defaults(func=_cmd_demo)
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
