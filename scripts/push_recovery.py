"""Largest push (N, 0.1 s at the base, flat ground, standing) each strategy recovers from."""

import json
from pathlib import Path

from lwhr_qp.studies.push import push_recovery_table

if __name__ == "__main__":
    rows = push_recovery_table()
    for r in rows:
        print(f"{r['strategy']:<12} {r['solver'] or '':<14} {r['direction']:<9} {r['max_push_n']:7.0f} N")
    out = Path(__file__).resolve().parent.parent / "docs" / "push_recovery.json"
    out.write_text(json.dumps(rows, indent=2) + "\n")
    print(f"wrote {out}")
