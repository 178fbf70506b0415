"""Hand-written mutants of the library, each applied to a scratch copy and run against tests.

    python scripts/mutants.py                      # every mutant against its catching tests
    python scripts/mutants.py --tests tests        # ... against the whole suite
    python scripts/mutants.py --only rms-no-sqrt --tests tests/test_sim.py
    python scripts/mutants.py --tests tests --control  # ... not counting what fails unmutated
    python scripts/mutants.py --check                  # does each mutant's text still occur once? (no tests)

A mutant is one exact text replacement in one file (it must occur exactly once).  For
each, the repository's ``lwhr_qp``, ``models``, ``formulations``, ``tests`` and
``pyproject.toml`` are copied to a temporary folder, the replacement is made there,
and pytest runs in that folder (so it imports the mutated copy).  A mutant is
*killed* when at least one test fails.  ``--control`` first runs the same tests on an unmutated
copy: a test that fails there (one that reads files the copy lacks, such as ``README.md`` or
``.venv``) is listed and then not counted against any mutant.  ``docs/MUTANTS.md`` lists the results.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Mutant:
    name: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]  # the tests written to catch it


MUTANTS = (
    Mutant("orientation-D-uses-KPo", "lwhr_qp/control/stages/task.py",
           "l0 = kp[0] * p0 - kd[0] * w0\n    l1 = kp[1] * p1 - kd[1] * w1\n    l2 = kp[2] * p2 - kd[2] * w2",
           "l0 = kp[0] * p0 - kp[0] * w0\n    l1 = kp[1] * p1 - kp[1] * w1\n    l2 = kp[2] * p2 - kp[2] * w2",
           ("tests/test_controller.py",)),
    Mutant("minus-a-sign", "lwhr_qp/control/stages/task.py",
           "- b.accel_fb * b.accel", "+ b.accel_fb * b.accel",
           ("tests/test_controller.py",)),
    Mutant("grf-to-torque-sign", "lwhr_qp/control/stages/distribution.py",
           "T[a, 3 * i + k] = -(jac[3 + 3 * i + k, c] - jac[k, c])",
           "T[a, 3 * i + k] = jac[3 + 3 * i + k, c] - jac[k, c]",
           ("tests/test_controller.py",)),
    Mutant("auto-ignores-torque-limits", "lwhr_qp/control/distribution/__init__.py",
           "if not (res.inside_cones and self._within_torque(res.forces)):", "if not res.inside_cones:",
           ("tests/test_distribution_policy.py",)),
    Mutant("fast-auto-ignores-torque-limits", "lwhr_qp/control/stages/compose.py",
           "if b.tl == 0.0 or SD.within_torque(b.tmap, b.fclosed, b.tau_max):", "if True:",
           ("tests/test_loop.py::test_fast_step_equals_python_step_with_a_formulation[torque_limited-auto-4600]",)),
    Mutant("fallback-no-fmax-clamp", "lwhr_qp/control/stages/distribution.py",
           "fn = min(max(n0 * f0 + n1 * f1 + n2 * f2, f_min), f_max)", "fn = max(n0 * f0 + n1 * f1 + n2 * f2, f_min)",
           ("tests/test_distribution_policy.py", "tests/test_loop.py")),
    Mutant("ok-found-or-residual", "lwhr_qp/control/distribution/__init__.py",
           "ok = found and residual <= FEASIBILITY_TOL * h_scale",
           "ok = found or residual <= FEASIBILITY_TOL * h_scale",
           ("tests/test_distribution_policy.py",)),
    Mutant("slope-on-level-top", "lwhr_qp/control/stages/terrain.py",  # the one slope look-up, both paths
           "and r[2] <= y <= r[3] and x < r[0] + r[4]:", "and r[2] <= y <= r[3]:",
           ("tests/test_course_geometry.py", "tests/test_log.py")),
    Mutant("rms-no-sqrt", "lwhr_qp/sim.py",
           "max_abs[k], rms[k] = peak, math.sqrt(squares_deg / t.size)",
           "max_abs[k], rms[k] = peak, squares_deg / t.size",
           ("tests/test_metrics.py",)),
    Mutant("max-slip-ignores-wheel-2", "lwhr_qp/sim.py",
           'float(max(log["slip_1_mps"].max(), log["slip_2_mps"].max()))', 'float(log["slip_1_mps"].max())',
           ("tests/test_metrics.py",)),
    Mutant("friction-ratio-wheel-1-slope", "lwhr_qp/friction.py",
           'th = np.asarray(log[f"theta_g{wheel}_rad"])[rows]', 'th = np.asarray(log["theta_g1_rad"])[rows]',
           ("tests/test_metrics.py", "tests/test_friction.py")),
    Mutant("log-csv-values-shifted", "lwhr_qp/outputs.py",
           "cols = [log[c] for c in LOG_COLUMNS]", "cols = [log[c] for c in LOG_COLUMNS[1:] + LOG_COLUMNS[:1]]",
           ("tests/test_log.py",)),
    Mutant("log-csv-header-shifted", "lwhr_qp/outputs.py",
           "w.writerow(LOG_COLUMNS)", "w.writerow(LOG_COLUMNS[1:] + LOG_COLUMNS[:1])",
           ("tests/test_log.py",)),
    Mutant("log-columns-p1x-p2x-swapped", "lwhr_qp/sim.py",
           'out["p1x_m"], out["p2x_m"] = cols["p_x"][:, 0], cols["p_x"][:, 1]',
           'out["p1x_m"], out["p2x_m"] = cols["p_x"][:, 1], cols["p_x"][:, 0]',
           ("tests/test_log.py",)),
    Mutant("log-columns-slip-swapped", "lwhr_qp/sim.py",
           'out["slip_1_mps"], out["slip_2_mps"] = slip[:, 0], slip[:, 1]',
           'out["slip_1_mps"], out["slip_2_mps"] = slip[:, 1], slip[:, 0]',
           ("tests/test_log.py",)),
    # the same bugs in the compiled step's own code (lwhr_qp/control/stages: one home for both paths)
    Mutant("paper-maps-grf-sign", "lwhr_qp/control/stages/maps.py",
           "y0[j] = s + s1", "y0[j] = -s + s1",
           ("tests/test_controller.py",)),
    Mutant("fast-auto-inside-ignores-fmax", "lwhr_qp/control/stages/distribution.py",
           "min(cone * fn - worst, fn - f_min, f_max - fn)", "min(cone * fn - worst, fn - f_min)",
           ("tests/test_loop.py",)),
    Mutant("fast-ok-found-or-residual", "lwhr_qp/control/stages/distribution.py",
           "if found and resid <= FEASIBILITY_TOL * b.h_scale:", "if found or resid <= FEASIBILITY_TOL * b.h_scale:",
           ("tests/test_loop.py",)),
    Mutant("fast-slope-wheel-1-for-both", "lwhr_qp/control/stages/state.py",
           "if sensed else T.slope(spans, s.prev_centre[i, 0], s.prev_centre[i, 1])",
           "if sensed else T.slope(spans, s.prev_centre[0, 0], s.prev_centre[0, 1])",
           ("tests/test_loop.py",)),
    Mutant("fast-log-theta-g-wheel-1", "lwhr_qp/control/stages/logrow.py",
           "row[C_SLOPE + i] = slopes[i]", "row[C_SLOPE + i] = slopes[0]",
           ("tests/test_loop.py",)),
    Mutant("fast-log-p1x-p2x-swapped", "lwhr_qp/control/stages/logrow.py",
           "pxd[0], pxd[1], q[0], q[3]", "pxd[0], pxd[1], q[3], q[0]",
           ("tests/test_loop.py",)),
    Mutant("fast-log-slip-input-swapped", "lwhr_qp/control/loop.py",
           "vcontact[k, r] = s", "vcontact[k, (r + 3) % 6] = s",
           ("tests/test_loop.py",)),
    # the sweeps' journal, the evaluation's summary and the atomic write (docs/OUTPUTS.md)
    Mutant("resume-keeps-failed-records", "lwhr_qp/studies/stress.py",
           "if why is None and not rec[\"error\"]:", "if why is None:",
           ("tests/test_journal.py::test_resume_reruns_exactly_the_unfinished_records",)),
    Mutant("resume-keeps-non-finite-records", "lwhr_qp/studies/stress.py",
           "object_pairs_hook=_no_duplicates, parse_constant=_reject)", "object_pairs_hook=_no_duplicates)",
           ("tests/test_journal.py::test_resume_reruns_exactly_the_unfinished_records",)),
    Mutant("completion-rate-drops-raised-runs", "lwhr_qp/studies/evaluate.py",
           "\"completion_rate\": len(done) / len(rows) if rows else None,",
           "\"completion_rate\": len(done) / len([r for r in rows if not r[\"error\"]]) if rows else None,",
           ("tests/test_journal.py::test_evaluate_completion_rate_counts_the_runs_that_raised",)),
    Mutant("atomic-marker-renamed-first", "lwhr_qp/outputs.py",
           "key=lambda n: n == self.marker)", "key=lambda n: n != self.marker)",
           ("tests/test_signals_files.py::test_each_stage_of_the_atomic_write",
            "tests/test_signals_files.py::test_write_run_renames_metrics_last")),
    Mutant("atomic-stale-marker-kept", "lwhr_qp/outputs.py",
           "            (self.folder / self.marker).unlink(missing_ok=True)\n", "",
           ("tests/test_signals_files.py::test_each_stage_of_the_atomic_write",
            "tests/test_signals_files.py::test_json_of_a_sweep_published_last")),
)  # fmt: skip

# what the suite reads besides the package: the README's commands, the examples, the scripts some
# tests run, the packaging files (tests needing ``.venv`` still fail in the copy: see --control)
COPIED = ("lwhr_qp", "models", "formulations", "tests", "pyproject.toml", "README.md", "CHANGELOG.md",
          "MANIFEST.in", "setup.py", "examples", "scripts", "docs")  # fmt: skip


def run_mutant(
    mutant: Mutant | None, tests: list[str] | None, python: str, ignored: frozenset[str] = frozenset()
) -> tuple[str, list[str]]:
    """``("killed" | "survived" | "not applicable", failing test ids)``; ``mutant`` None: the
    unmutated copy (the control).  Failures in ``ignored`` (the control's) do not kill."""
    if mutant is not None:
        source = (ROOT / mutant.path).read_text()
        if source.count(mutant.old) != 1:
            return "not applicable", [f"{mutant.path}: the text to replace occurs {source.count(mutant.old)} times"]
    with tempfile.TemporaryDirectory(prefix=f"mutant-{mutant.name if mutant else 'control'}-") as tmp:
        for name in COPIED:
            src, dst = ROOT / name, Path(tmp) / name
            if src.is_dir():
                shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__"))
            else:
                shutil.copy2(src, dst)
        if mutant is not None:
            (Path(tmp) / mutant.path).write_text(source.replace(mutant.old, mutant.new))
        env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
        cmd = [python, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--continue-on-collection-errors",
               *(tests or mutant.tests)]  # fmt: skip
        proc = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True)
        failed = re.findall(r"^(?:FAILED|ERROR) (\S+)", proc.stdout, flags=re.M)
        if proc.returncode == 0 or (failed and set(failed) <= ignored):
            return "survived", []
        failed = [f for f in failed if f not in ignored]
        return "killed", failed or [proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else "pytest failed"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", help="mutant names (default: all)")
    ap.add_argument("--tests", nargs="+", help="test paths to run (default: each mutant's catching tests)")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--check", action="store_true",
                    help="only check that each mutant's text occurs once (no tests run); exit 1 if not")  # fmt: skip
    ap.add_argument(
        "--control",
        action="store_true",
        help="run the tests on an unmutated copy first; what fails there does not kill a mutant",
    )
    args = ap.parse_args(argv)
    names = {m.name for m in MUTANTS}
    for n in args.only or ():
        if n not in names:
            print(f"unknown mutant {n!r}; choose from: {', '.join(sorted(names))}", file=sys.stderr)
            return 2
    chosen = [m for m in MUTANTS if not args.only or m.name in args.only]
    if args.list:
        for m in chosen:
            print(f"{m.name:<32} {m.path}: {m.old!r} -> {m.new!r}")
        return 0
    if args.check:
        stale = [m for m in chosen if (ROOT / m.path).exists() and (ROOT / m.path).read_text().count(m.old) == 1]
        stale = [m for m in chosen if m not in stale]
        for m in stale:
            print(f"{m.name:<32} not applicable: {m.path} lacks its text or holds it more than once", flush=True)
        print(f"{len(chosen) - len(stale)} of {len(chosen)} mutants apply")
        return 1 if stale else 0
    if args.control and not args.tests:
        print("--control needs --tests (each mutant's own tests differ)", file=sys.stderr)
        return 2
    ignored: frozenset[str] = frozenset()
    if args.control:
        verdict, failed = run_mutant(None, args.tests, sys.executable)
        ignored = frozenset(failed if verdict == "killed" else ())
        print(f"{'(control: unmutated copy)':<32} {len(ignored)} failing {' '.join(sorted(ignored))}", flush=True)
    survivors = 0
    for m in chosen:
        verdict, failed = run_mutant(m, args.tests, sys.executable, ignored)
        survivors += verdict != "killed"
        print(f"{m.name:<32} {verdict:<15} {' '.join(failed)}", flush=True)
    return 1 if survivors else 0


if __name__ == "__main__":
    sys.exit(main())
