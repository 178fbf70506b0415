"""The held-out check of a gain scan: `lwhr-qp evaluate` with the scan's best grid point.

    python scripts/scan_holdout.py --scan runs/scan-wide/scan.json --random 50 --seed 1 --out runs/eval-scan-best

Reads ``best`` of a ``scan.json`` (``lwhr-qp scan``), runs it on the evaluation courses of
``--seed`` (which must differ from the scan's training seed) with every strategy, and writes
``evaluate.json`` / ``.csv`` / ``.png`` in the format of ``lwhr-qp evaluate``; the gain set is
named ``scan-best`` there.
"""

import argparse
import json
import sys
from pathlib import Path

from lwhr_qp.outputs import machine_info, output_folder
from lwhr_qp.studies import evaluate as ev
from lwhr_qp.studies import scan as sc
from lwhr_qp.studies.stress import JOURNAL_NAME, run_sweep


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scan", required=True, help="a scan.json")
    p.add_argument("--random", type=int, default=50)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--strategies", default=ev.DEFAULT_STRATEGIES)
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default="runs/eval-scan-best")
    p.add_argument("--resume", action="store_true")
    a = p.parse_args()
    scan = json.loads(Path(a.scan).read_text())
    if scan["seed"] == a.seed:
        sys.exit(f"error: --seed {a.seed} is the scan's training seed; evaluate on another")
    b = scan["best"]
    gains = sc.gains_of((b["kp_o"], b["kd_o"]), (b["kp_i"], b["kd_i"]))
    strategies = ev.strategy_labels(a.strategies)
    courses = ev.random_courses(a.random, a.seed)
    specs = ev.build_specs(courses, strategies, [gains], duration_s=a.duration)
    with output_folder(Path(a.out)) as out:
        (out / "evaluate.json").unlink(missing_ok=True)
        records = run_sweep(specs, workers=a.workers, runner=ev.run_eval, journal=out / JOURNAL_NAME,
                            resume=a.resume, desc="scan-best")  # fmt: skip
        records = [{**r, "gains": "scan-best"} for r in ev.label_records(specs, records, strategies)]
        summary = ev.summarise(records, strategies, ["scan-best"])
        report = {"seed": a.seed, "courses": len(courses), "strategies": summary["scan-best"], "gains": ["scan-best"],
                  "by_gains": summary, "scan_best": b, "scan": str(a.scan), "scan_seed": scan["seed"],
                  "ranges": ev.RANGES, "duration_s": a.duration, "machine": machine_info(),
                  "course_definitions": courses}  # fmt: skip
        ev.write_evaluate(out, records, report)
    for label, s in summary["scan-best"].items():
        print(f"{label:<12} completed {s['completed']}/{s['total']}  median speed {s['median_avg_speed_mps']}  "
              f"worst pitch {s['worst_pitch_deg']}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
