"""Push recovery: the largest push (N, held 0.1 s, at the base) each strategy recovers from on flat ground."""

from __future__ import annotations

from ..sim import RunConfig, simulate
from ..terrain import course_from_dict


def push_course(force: tuple[float, float, float], t: float = 1.0, duration: float = 0.1):
    doc = {"course": {"friction": 1.0, "length": 50.0, "push": [{"t": t, "force": list(force), "duration": duration}]}}
    return course_from_dict(doc, f"<push {force}>")


def recovers(strategy: str, solver: str | None, force, duration_s: float = 4.0, **run_kw) -> bool:
    """``run_kw``: further ``RunConfig`` fields (``gains``, ``flight_handling``, ...)."""
    r = simulate(RunConfig(push_course(force), strategy=strategy, solver=solver, speed_mps=0.0, duration_s=duration_s,
                           **run_kw))  # fmt: skip
    return not r.metrics["fell"]


def largest_push(strategy: str, solver: str | None, direction, lo: float = 0.0, hi: float = 1600.0, tol: float = 10.0,
                 **run_kw):  # fmt: skip
    """Bisection on the push magnitude along ``direction`` (unit 3-vector)."""
    if not recovers(strategy, solver, [hi * c for c in direction], **run_kw):
        while hi - lo > tol:
            mid = 0.5 * (lo + hi)
            if recovers(strategy, solver, [mid * c for c in direction], **run_kw):
                lo = mid
            else:
                hi = mid
        return lo
    return hi


def push_recovery_table(strategies=(("closed-form", None), ("qp", "proxqp-native")), **run_kw) -> list[dict]:
    rows = []
    for strategy, solver in strategies:
        for name, direction in (
            ("forward", (1.0, 0.0, 0.0)),
            ("backward", (-1.0, 0.0, 0.0)),
            ("lateral", (0.0, 1.0, 0.0)),
        ):
            rows.append(
                {
                    "strategy": strategy,
                    "solver": solver,
                    "direction": name,
                    "max_push_n": largest_push(strategy, solver, direction, **run_kw),
                }
            )
    return rows
