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
