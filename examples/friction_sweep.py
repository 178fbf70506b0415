"""A friction sweep in a dozen lines: how far each strategy gets on the paper course, per friction.

    python examples/friction_sweep.py --duration 10 --out runs/example_sweep

Writes sweep.json (one row per run) and sweep.png (distance and friction ratio against mu).
"""

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import lwhr_qp  # noqa: E402

if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=10.0, help="time limit of each run (s)")
    ap.add_argument("--out", type=Path, default=Path("runs/example_sweep"))
    args = ap.parse_args()
    frictions, keys = (0.3, 0.4, 0.6, 1.0), ("completed", "fell", "distance_m", "max_friction_ratio")
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, layout="constrained")
    rows = []
    for strategy in ("closed-form", "auto"):
        runs = [lwhr_qp.run("paper", strategy=strategy, friction=mu, duration=args.duration).metrics
                for mu in frictions]  # fmt: skip
        rows += [{"strategy": strategy, "friction": mu, **{k: m[k] for k in keys}} for mu, m in zip(frictions, runs)]
        ax1.plot(frictions, [m["distance_m"] for m in runs], "o-", label=strategy)
        ax2.plot(frictions, [m["max_friction_ratio"] for m in runs], "o-", label=strategy)
    ax1.set(ylabel="distance (m)"), ax2.set(ylabel="max friction ratio", xlabel="friction coefficient mu")
    ax1.legend()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "sweep.png", dpi=100)
    (args.out / "sweep.json").write_text(json.dumps(rows, indent=2))
    print("\n".join(str(r) for r in rows))
