"""Why qpbenchmark's runtimes exceed `lwhr-qp timing`'s on the same problems (docs/QPBENCHMARK.md).

qpbenchmark times one ``qpsolvers.solve_problem`` per (problem, solver, settings) and then appends
the row to its results ``DataFrame`` (a drop and a concat) before the next solve.  This script
times the same call, qpbenchmark's own ``time_solve_problem``, on the same problems three ways in
one process: with that bookkeeping between solves, as ``qpbenchmark run`` does; back to back, as
``lwhr-qp timing`` does; and after a pass over a 16 MB array between solves, which evicts the
caches without any pandas (if this matches the first, the difference is cold caches).

    python scripts/qpbench_overhead.py DIR [family] [solver]   # DIR: a `lwhr-qp timing --out` folder
"""

import sys

import numpy as np

if __name__ == "__main__":
    import qpbenchmark
    from qpbenchmark.utils import time_solve_problem

    from lwhr_qp.studies.qpbenchmark_sets import make_test_set

    root = sys.argv[1]
    family = sys.argv[2] if len(sys.argv) > 2 else "force"
    solver = sys.argv[3] if len(sys.argv) > 3 else "daqp"
    ts = make_test_set(family, root)
    problems = list(ts)
    for _ in range(2):
        results = qpbenchmark.Results(None, ts)
        with_rows, back_to_back, flushed = [], [], []
        junk = np.ones(2_000_000)
        for p in problems:
            sol, t = time_solve_problem(p, solver)
            results.update(p, solver, "default", sol, t)
            with_rows.append(t)
        for p in problems:
            back_to_back.append(time_solve_problem(p, solver)[1])
        for p in problems:
            junk.sum()
            flushed.append(time_solve_problem(p, solver)[1])
        med = [float(np.median(t) * 1e6) for t in (with_rows, back_to_back, flushed)]
        print(f"{family} {solver}, {len(problems)} problems, median: {med[0]:.1f} us with qpbenchmark's results "
              f"update between solves, {med[1]:.1f} us back to back, {med[2]:.1f} us after a 16 MB pass")
