"""The default loop (flight handling) on the paper course: the compiled run against the Python path's.

For the closed form, qp daqp-native, qp proxqp-native and auto, one whole run each way
(``fast_path`` True / False); prints the differences beyond the reference tolerance
(``lwhr_qp.reference.compare_run_within_tolerance``, the Python run as the record) and the
largest relative difference of any metric.  Its history: docs/design/007-compiled-step.md.
Run: ``.venv/bin/python scripts/compare_default_loop.py``.
"""

import time

from lwhr_qp.reference import compare_run_within_tolerance, reference_record
from lwhr_qp.sim import RunConfig, simulate
from lwhr_qp.terrain import load_course


def _worst(x, y, path=""):
    """(relative difference, where) of the largest difference between two metric trees."""
    if isinstance(x, dict):
        return max((_worst(x[k], y[k], f"{path}/{k}") for k in x), default=(0.0, path))
    if isinstance(x, list):
        return max((_worst(p, q, f"{path}[{i}]") for i, (p, q) in enumerate(zip(x, y))), default=(0.0, path))
    if isinstance(x, (int, float)) and not isinstance(x, bool) and isinstance(y, (int, float)):
        return abs(x - y) / (abs(x) + 1e-3), path
    return 0.0, path


def main() -> None:
    course = load_course("paper")
    for strategy, solver in [("closed-form", None), ("qp", "daqp-native"), ("qp", "proxqp-native"), ("auto", None)]:
        t0 = time.time()
        fast = simulate(RunConfig(course, strategy=strategy, solver=solver, duration_s=12.0))
        t1 = time.time()
        python = simulate(RunConfig(course, strategy=strategy, solver=solver, duration_s=12.0, fast_path=False))
        t2 = time.time()
        rec, now = reference_record(python), reference_record(fast)
        diffs = compare_run_within_tolerance(rec, fast)
        worst, where = _worst(rec["metrics"], now["metrics"])
        print(f"{strategy} {solver}: compiled {t1 - t0:.1f} s, Python {t2 - t1:.1f} s, steps {now['n_steps']} / "
              f"{rec['n_steps']}, completed {fast.metrics['completed']} / {python.metrics['completed']}, "
              f"{len(diffs)} differences beyond the tolerance {diffs[:3]}, worst metric {worst:.1e} at {where}",
              flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
