"""The recorded problem sets as ``qpbenchmark`` test sets (docs/QPBENCHMARK.md).

``lwhr-qp timing`` saves two families of problems recorded along a paper-course run, one
``.npz`` per problem: ``problems/`` (the force distribution of a closed-form run, the
``wrench_tracking`` QP of formulations/wrench_tracking.toml) and ``problems_wbc/`` (the
whole-body QP of a ``wbc`` run, docs/WBC.md).  Here each family becomes a ``qpbenchmark`` test set,
``lwhr_force_qp`` and ``lwhr_wbc``, with qpbenchmark's own four settings and tolerances
(``default``, ``low_accuracy``, ``mid_accuracy``, ``high_accuracy``, as in its published
model-predictive-control test set), so that its report ranks every installed solver by
success rate and shifted geometric means.

This module needs no ``qpbenchmark``: it names and loads the problems, and runs the benchmark
(:func:`run_benchmark`) only when asked, importing ``qpbenchmark`` then.  The test-set classes
themselves are in :mod:`lwhr_qp.studies.qpbenchmark_sets`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import qpsolvers

from ..errors import InvalidInputError, LwhrError
from .timing import load_problem, problem_files

PROBLEMS_ENV = "LWHR_QP_PROBLEMS"  # the folder of `lwhr-qp timing --out`, for `qpbenchmark <set>.py run`


@dataclass(frozen=True)
class Family:
    subdir: str  # inside the folder `lwhr-qp timing --out` wrote
    test_set: str  # qpbenchmark's name: the test-set file, the report's file name
    title: str
    description: str


FAMILIES = {
    "force": Family(
        "problems",
        "lwhr_force_qp",
        "Wheel-legged robot force-distribution test set",
        "Force-distribution QPs of a two-legged wheel-legged robot (the wrench_tracking formulation of "
        "lwhr_qp: 6 variables, the two wheels' ground forces; 12 inequalities, linearised friction cones "
        "and normal-force bounds), recorded at evenly spread control steps of a closed-form run of the "
        "paper course by `lwhr-qp timing`.",
    ),
    "wbc": Family(
        "problems_wbc",
        "lwhr_wbc",
        "Wheel-legged robot whole-body QP test set",
        "Whole-body QPs of a two-legged wheel-legged robot (lwhr_qp's wbc strategy: 20 variables, the "
        "base and joint accelerations, the joint torques and the two wheels' ground forces; equalities "
        "for the floating-base dynamics and rolling contacts; inequalities for friction cones and "
        "torque limits), recorded at evenly spread control steps of a wbc run of the paper course by "
        "`lwhr-qp timing`.",
    ),
}


class QpbenchmarkMissing(LwhrError, ImportError):
    """``qpbenchmark`` is not installed (the ``qpbenchmark`` extra)."""


def family(name: str) -> Family:
    if name not in FAMILIES:
        raise InvalidInputError(f"family {name!r}: must be one of {', '.join(FAMILIES)}")
    return FAMILIES[name]


def family_files(root: Path | str, name: str) -> list[Path]:
    """The ``.npz`` files of family ``name`` under ``root`` (a `lwhr-qp timing` output folder)."""
    folder = Path(root) / family(name).subdir
    files = problem_files(folder)
    if not files:
        raise InvalidInputError(f"{folder}: no problem_*.npz files (write them with `lwhr-qp timing --out {root}`)")
    return files


def problem_name(name: str, path: Path) -> str:
    """The benchmark's name of a recorded problem: family and file, e.g. ``force_problem_00017``."""
    return f"{name}_{Path(path).stem}"


def named_problems(root: Path | str, name: str) -> Iterator[tuple[str, qpsolvers.Problem]]:
    """``(name, problem)`` for every recorded problem of family ``name``, in recording order."""
    for f in family_files(root, name):
        yield problem_name(name, f), load_problem(f)


def problems_root(root: Path | str | None = None) -> Path:
    """``root``, or the folder named by ``$LWHR_QP_PROBLEMS`` when ``root`` is ``None``."""
    if root is None:
        root = os.environ.get(PROBLEMS_ENV)
        if not root:
            raise InvalidInputError(
                f"${PROBLEMS_ENV} is not set: point it at the folder `lwhr-qp timing --out DIR` wrote"
            )
    return Path(root)


def _import_qpbenchmark():
    try:
        import qpbenchmark
    except ImportError:
        raise QpbenchmarkMissing("qpbenchmark is not installed: pip install 'lwhr_qp[qpbenchmark]'") from None
    return qpbenchmark


def results_path(out: Path, name: str) -> Path:
    """Where :func:`run_benchmark` keeps family ``name``'s results CSV (its report: ``.md`` beside it)."""
    return Path(out) / f"{family(name).test_set}.csv"


def run_benchmark(root, out, name, solver=None, settings=None, author="lwhr-qp", quiet=False) -> dict:
    """qpbenchmark on family ``name``: ``OUT/<test set>.csv`` (one row per problem, solver and
    settings) and its report ``OUT/<test set>.md``.  Rows already in the CSV are kept, as
    ``qpbenchmark <set>.py run`` keeps them.  Returns :func:`summarize`'s dict."""
    qpbenchmark = _import_qpbenchmark()
    from .qpbenchmark_sets import make_test_set

    ts = make_test_set(name, root)
    if solver is not None and solver not in ts.solvers:
        raise InvalidInputError(f"--solver {solver!r}: qpbenchmark has {', '.join(sorted(ts.solvers))}")
    if settings is not None and settings not in ts.solver_settings:
        raise InvalidInputError(f"--settings {settings!r}: must be one of {', '.join(ts.solver_settings)}")
    # the report covers every solver and settings of its test set: narrow the set itself
    if solver is not None:
        ts.solvers = {solver}
    if settings is not None:
        ts.tolerances = {settings: ts.tolerances[settings]}
        ts.solver_settings = {settings: ts.solver_settings[settings]}
    csv = results_path(out, name)
    results = qpbenchmark.Results(csv, ts)
    level = qpbenchmark.logging.getLogger().level
    if quiet:
        qpbenchmark.logging.getLogger().setLevel(qpbenchmark.logging.WARNING)
    try:
        # verbose=True drops qpbenchmark's progress bar for a log line per solve, which WARNING hides
        qpbenchmark.run(ts, results, verbose=quiet)
        qpbenchmark.Report(author, results).write(str(csv.with_suffix(".md")))
    finally:
        qpbenchmark.logging.getLogger().setLevel(level)
    return summarize(results)


def summarize(results) -> dict:
    """Per settings and solver of a ``qpbenchmark.Results``: qpbenchmark's success rate (found, and
    every residual within the settings' tolerance), the median and the shifted geometric mean of
    the runtime in µs (qpbenchmark's shift, 10 s, and a failure counted at the time limit, as in
    its report, which prints the mean as a ratio to the best solver's), and the problem count."""
    from qpbenchmark.shgeom import shgeom

    tolerances = results.test_set.tolerances
    rates = results.build_success_rate_df(*({k: getattr(t, f) for k, t in tolerances.items()}
                                             for f in ("primal", "dual", "gap")))  # fmt: skip
    out = {}
    for (settings, solver), g in results.df.groupby(["settings", "solver"]):
        t = np.where(g["found"].to_numpy(bool), g["runtime"].to_numpy(float), tolerances[settings].runtime)
        out.setdefault(settings, {})[solver] = {
            "success_rate_pct": float(rates.at[solver, settings]),
            "median_runtime_us": float(np.median(g["runtime"]) * 1e6),
            "shgeom_runtime_us": float(shgeom(t, 10.0) * 1e6),
            "problems": len(g),
        }
    return out


def summary_markdown(name: str, summary: dict) -> str:
    """The summary as one markdown table per family: every settings, every solver."""
    lines = [f"### `{family(name).test_set}`", "",
             "| settings | solver | success | median µs | shgeom µs (shift 10 s) | problems |",
             "| --- | --- | ---: | ---: | ---: | ---: |"]  # fmt: skip
    for settings in sorted(summary):
        for solver, e in sorted(summary[settings].items()):
            lines.append(f"| {settings} | {solver} | {e['success_rate_pct']:.1f}% | {e['median_runtime_us']:.1f} | "
                         f"{e['shgeom_runtime_us']:.1f} | {e['problems']} |")  # fmt: skip
    return "\n".join(lines) + "\n"
