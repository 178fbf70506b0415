"""Largest push (N, 0.1 s at the base, flat ground, standing) each strategy recovers from.

    python scripts/push_recovery.py [--gains NAME] [--flight-handling]

The paper's two-contact loop (flight handling off) and the default gains unless named, as
docs/REPRODUCTION.md's table; only the default run (no option) writes docs/push_recovery.json.
"""

import argparse
import json
from pathlib import Path

from lwhr_qp.studies.push import push_recovery_table

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--gains", default=None, help="a gain set name (default: the loop's default, tuned)")
    p.add_argument("--flight-handling", action="store_true", help="the default loop instead of the two-contact one")
    a = p.parse_args()
    kw = {"flight_handling": a.flight_handling} | ({"gains": a.gains} if a.gains else {})
    rows = push_recovery_table(**kw)
    for r in rows:
        print(f"{r['strategy']:<12} {r['solver'] or '':<14} {r['direction']:<9} {r['max_push_n']:7.0f} N")
    if a.gains is None and not a.flight_handling:
        out = Path(__file__).resolve().parent.parent / "docs" / "push_recovery.json"
        out.write_text(json.dumps(rows, indent=2) + "\n")
        print(f"wrote {out}")
