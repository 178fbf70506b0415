"""Closed form against QP on a course of your own, with the paper's Fig. 7 for both runs.

    python examples/closed_form_vs_qp.py --duration 10 --out runs/example_compare

The course is a dict with what a course TOML file holds (see lwhr_qp/terrain.py): a
two-wheel ramp, then a one-wheel ramp under the right wheel, on a floor of friction 0.4.
Both complete it; at the one-wheel ramp the closed form commands up to 1.28 times the
friction limit (max_friction_ratio), the QP keeps its forces inside the cones (1.00).
Writes fig_orientation.png (roll, pitch, yaw errors of both runs), fig_grfs.png and
metrics.json (both runs' metrics).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import lwhr_qp
from lwhr_qp.plots import fig_grfs, fig_orientation

MY_COURSE = {
    "course": {
        "name": "two_ramps",
        "friction": 0.4,
        "length": 8.0,
        "panel": [
            {"x": 2.0, "slope_deg": 10.0, "length": 0.6, "wheels": "both"},
            {"x": 4.5, "slope_deg": 15.0, "length": 0.4, "wheels": "right"},
        ],
    }
}


def main(argv: list[str] | None = None) -> dict[str, Path]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="time limit of each run (s)")
    ap.add_argument("--out", type=Path, default=Path("runs/example_compare"))
    args = ap.parse_args(argv)

    course = lwhr_qp.load_course(MY_COURSE)  # validated like a file
    runs = {
        "closed form": lwhr_qp.run(course, strategy="closed-form", duration=args.duration),
        "QP (proxqp-native)": lwhr_qp.run(course, strategy="qp", solver="proxqp-native", duration=args.duration),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    logs = {label: r.log for label, r in runs.items()}
    paths = {
        "orientation": fig_orientation(logs, args.out / "fig_orientation.png", course, title=f"{course.name}: Fig. 7"),
        "grfs": fig_grfs(logs, args.out / "fig_grfs.png", course, title=f"{course.name}: wheel GRFs"),
        "metrics": args.out / "metrics.json",
    }
    keys = ("completed", "fell", "distance_m", "max_friction_ratio", "rms_orientation_error_deg", "version")
    paths["metrics"].write_text(json.dumps({k: {n: r.metrics[n] for n in keys} for k, r in runs.items()}, indent=2))
    for label, r in runs.items():
        m = r.metrics
        rms = ", ".join(f"{m['rms_orientation_error_deg'][a]:.2f}" for a in ("roll", "pitch", "yaw"))
        print(f"{label:<20} completed={m['completed']!s:<5} rms roll/pitch/yaw (deg) {rms}  "
              f"max friction ratio {m['max_friction_ratio']:.3f}")  # fmt: skip
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return paths


if __name__ == "__main__":
    main()
