"""Why the runs of an ``lwhr-qp evaluate`` folder that did not complete fell: each one rerun.

    python scripts/evaluate_falls.py runs/eval [more folders ...]

For every record of ``records.jsonl`` with ``completed`` false, the run is repeated from its own
spec (the same course, strategy, gains and flags, through ``lwhr_qp.studies.stress.run_one``, as
``evaluate`` ran it) and one line is printed: the course, the strategy, the run's fall event (the
criterion that fired: tilt above 45 deg, base height below 60 % of nominal, a body touching the
ground), the CoM's x at the end and where that lies on the course (the last panel it passed, and
how far past that panel's ramp).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from lwhr_qp.studies.stress import RunSpec, run_one


def _fall(result) -> dict:
    event = next((e for e in result.events if "fell" in e), "")
    return {"fall": event, "x_end_m": float(result.log["com_x_m"][-1])}


def _where(panels: list[dict], x: float) -> str:
    passed = [p for p in panels if p["x"] <= x]
    if not passed:
        return "before the first panel"
    p = passed[-1]
    end = p["x"] + p["length"] * math.cos(math.radians(p["slope_deg"]))
    place = "on its ramp" if x <= end else f"{x - end:.2f} m past its ramp"
    return f"panel {len(passed)}/{len(panels)} ({p['slope_deg']:.1f} deg, {p['wheels']}) {place}"


def main(argv=None) -> int:
    folders = [Path(a) for a in (sys.argv[1:] if argv is None else argv)]
    if not folders:
        print("usage: python scripts/evaluate_falls.py EVALUATE_DIR [...]", file=sys.stderr)
        return 2
    for folder in folders:
        path = folder / "records.jsonl"
        if not path.is_file():
            print(f"{path}: no such file (an evaluate --out folder holds it)", file=sys.stderr)
            return 2
        for line in path.read_text().splitlines():
            rec = json.loads(line)
            if rec["record"]["completed"]:
                continue
            spec = dict(rec["spec"])
            spec["push"] = tuple(spec["push"]) if spec["push"] else None
            out = run_one(RunSpec(**spec), extra=_fall)
            course, x = spec["course"]["course"], out.get("x_end_m", math.nan)
            where = _where(course.get("panel", []), x) if math.isfinite(x) else "no log"
            print(f"{course['name']}  {spec['strategy']:<12} t = {out['sim_time_s']:.3f} s  "
                  f"{out.get('fall') or out['error']}  CoM x {x:.2f} m, {where}", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
