"""The two task layers side by side: the shipped courses at their friction (1.0; `slope` also with
the `stiff-height` gains, the set that climbs it), and the paper
course at mu = 0.35 with and without flight handling, every strategy.  Writes
docs/task_layer_results.json (one record per run, the stress sweep's fields).

Usage: python scripts/task_layer_study.py [--workers N]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lwhr_qp.studies.stress import RunSpec, run_sweep

STRATEGIES = (("closed-form", None), ("qp", "proxqp-native"), ("auto", "proxqp-native"), ("wbc", None))
LAYERS = ("paper", "friction-aware")
OUT = Path(__file__).parent.parent / "docs" / "task_layer_results.json"


def specs() -> list[RunSpec]:
    out = []
    for layer in LAYERS:
        for s, sv in STRATEGIES:
            for course in ("paper", "flat", "slope"):
                out.append(RunSpec(course=course, friction=1.0, strategy=s, solver=sv, push=None, task_layer=layer))
            # slope.toml with the gain set that climbs it (docs/REPRODUCTION.md)
            out.append(RunSpec(course="slope", friction=1.0, strategy=s, solver=sv, push=None, task_layer=layer,
                               gains="stiff-height"))  # fmt: skip
            for fh in (False, True):
                if s == "wbc" and fh:
                    continue  # the whole-body QP always sees the contact estimate: the same run
                out.append(RunSpec(course="paper", friction=0.35, strategy=s, solver=sv, push=None,
                                   flight_handling=fh, task_layer=layer))  # fmt: skip
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    sp = specs()
    records = run_sweep(sp, workers=args.workers, progress=True, desc="task layers")
    rows = [{"course": s.course, "gains": s.gains, "flight_handling": s.flight_handling, **r}
            for s, r in zip(sp, records)]  # fmt: skip
    OUT.write_text(json.dumps({"command": "python scripts/task_layer_study.py", "runs": rows}, indent=1) + "\n")
    for r in rows:
        print(f"{r['task_layer']:<15} {r['strategy']:<12} {r['course']:<6} {r['gains']:<12} mu {r['friction']:<5} "
              f"fh {r['flight_handling']!s:<5} completed {r['completed']!s:<5} speed {r['avg_com_speed_mps']:.2f}  "
              f"ratio {r['max_friction_ratio']:.3f}  slip {r['max_slip_speed_mps']:.3f}  "
              f"landing {r['landing_slip_mps']}")  # fmt: skip
