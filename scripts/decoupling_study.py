"""Eq. (28) under MuJoCo's dynamics: docs/decoupling.json and docs/figures/decoupling.png.

    python scripts/decoupling_study.py [--workers 2]

Every case of ``lwhr_qp.studies.decoupling.cases()`` (strategies closed-form and wbc, gain sets
tuned, hand-tuned, minimal and paper, hip pitches 0.3, 0.5, 0.7 rad): a 10 N position-task force on each
contact, switched on at 1.0 s of standing for 0.3 s, against the same run without it.
"""

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from lwhr_qp.outputs import machine_info
from lwhr_qp.studies import decoupling as dc

DOCS = Path(__file__).resolve().parent.parent / "docs"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workers", type=int, default=2)
    a = p.parse_args()
    cases = dc.cases()
    with ProcessPoolExecutor(a.workers) as pool:
        results = list(pool.map(dc.measure, cases))
    for r in results:
        f, h = r["first"]["grf_measured"], r["hold_mean"]["com_wrench_measured"]
        print(f"{r['strategy']:<12} {r['gains']:<8} hip {r['hip_pitch_rad']:.1f}: first step df1z {f['f1z']:+6.2f} "
              f"df2z {f['f2z']:+6.2f} dfGx {r['first']['com_wrench_measured']['fGx']:+6.2f} N; hold mean dfGz "
              f"{h['fGz']:+6.2f} N dmuGy {h['muGy']:+6.2f} N m")  # fmt: skip
    doc = {
        "command": "python scripts/decoupling_study.py",
        "force_n": dc.FORCE_N, "t_perturb_s": dc.T_PERTURB_S, "hold_s": dc.HOLD_S,
        "machine": machine_info(),
        "cases": [{k: v for k, v in r.items() if k != "series"} for r in results],
    }  # fmt: skip
    (DOCS / "decoupling.json").write_text(json.dumps(doc, indent=1) + "\n")
    dc.figure(results, DOCS / "figures" / "decoupling.png")
    print(f"wrote {DOCS / 'decoupling.json'} and {DOCS / 'figures' / 'decoupling.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
