"""The gain scan: a grid over the orientation PD (K_P,o / K_D,o) and the position task (K_P,i / K_D,i).

Each grid point replaces ``kp_o, kd_o`` (all three axes, as eq. (33) does) and ``kp_i, kd_i``
(x only, as eq. (33)) of the ``tuned`` set's other gains, and runs on a *training* set of
random courses (:func:`lwhr_qp.studies.evaluate.random_courses`, a seed of its own; the paper
course is never among them).  Score of a grid point, over its runs (every course and strategy)::

    score = completion_rate - rms_orientation_deg / 100 - rms_torque_nm / 1000

with ``rms_orientation_deg`` (the RMS roll/pitch/yaw error, combined) and ``rms_torque_nm``
(over every joint and step) averaged over the runs that produced a result (a fall's large
errors count against it; a grid point with no result at all scores ``completion_rate - 1``).
CHOICE: the weights make completion dominate (one course of ten is 0.1; a 1 deg tracking
difference 0.01, a 10 N m effort difference 0.01).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from ..errors import InvalidInputError
from .stress import RunSpec

DEFAULT_ORIENTATION = "30/10,60/20,100/30,150/45"  # K_P,o / K_D,o pairs: eq. (33), ..., tuned, ...
DEFAULT_POSITION = "500/30,300/60,200/60,150/40"  # K_P,i / K_D,i pairs: eq. (33), ..., tuned, ...
DEFAULT_SEED = 1000  # the training seed; docs/REPRODUCTION.md evaluates on seed 1
TRACKING_WEIGHT = 1.0 / 100.0  # per deg of RMS orientation error
EFFORT_WEIGHT = 1.0 / 1000.0  # per N m of RMS joint torque
TUNED = {"kp_o": 100.0, "kd_o": 30.0, "kp_i": 200.0, "kd_i": 60.0}  # the shipped set (lwhr_qp.controller)
SCAN_FIELDS = (
    "kp_o", "kd_o", "kp_i", "kd_i", "score", "completion_rate", "completed", "runs", "rms_orientation_deg",
    "rms_torque_nm", "median_avg_speed_mps", "failed_runs",
)  # fmt: skip


def parse_pairs(text: str, flag: str) -> list[tuple[float, float]]:
    """``"30/10,100/30"`` -> [(30, 10), (100, 30)]: (K_P, K_D) pairs, each >= 0 and finite."""
    out = []
    for item in [t.strip() for t in text.split(",") if t.strip()]:
        kp, sep, kd = item.partition("/")
        try:
            pair = (float(kp), float(kd))
        except ValueError:
            raise InvalidInputError(f"{flag} {item!r}: expected KP/KD, e.g. 100/30") from None
        if not sep or not all(math.isfinite(v) and v >= 0 for v in pair):
            raise InvalidInputError(f"{flag} {item!r}: expected KP/KD, two finite numbers >= 0")
        out.append(pair)
    if not out:
        raise InvalidInputError(f"{flag} is empty")
    if len(set(out)) != len(out):
        raise InvalidInputError(f"{flag} {text!r}: a pair is listed twice")
    return out


def is_paper_course(course: dict) -> bool:
    """Whether a course dict has the paper course's geometry and friction (the scan must not train on it)."""
    from ..terrain import course_from_dict, load_course

    paper, c = load_course("paper"), course_from_dict(course)
    return (c.friction, c.panels) == (paper.friction, paper.panels)


def gains_of(o: tuple[float, float], p: tuple[float, float]) -> dict:
    """The spec gains of a grid point (``lwhr_qp.studies.stress.spec_gains`` resolves them)."""
    return {"base": "tuned", "kp_o": [o[0]] * 3, "kd_o": [o[1]] * 3, "kp_i": [p[0], 0.0, 0.0], "kd_i": [p[1], 0.0, 0.0]}


def build_specs(courses, strategies, orientation, position, speed_mps=5.0, duration_s=10.0) -> list[RunSpec]:
    return [
        RunSpec(
            course=c,
            friction=c["course"]["friction"],
            strategy=s,
            solver=sv,
            push=None,
            speed_mps=speed_mps,
            duration_s=duration_s,
            gains=gains_of(o, p),
        )  # fmt: skip
        for o in orientation
        for p in position
        for c in courses
        for _, s, sv in strategies
    ]


def score_grid(specs: list[RunSpec], records: list[dict]) -> list[dict]:
    """One row per grid point (the order of ``specs``), with its score."""
    groups: dict[tuple, list[dict]] = {}
    for spec, rec in zip(specs, records):
        g = spec.gains
        groups.setdefault((g["kp_o"][0], g["kd_o"][0], g["kp_i"][0], g["kd_i"][0]), []).append(rec)
    rows = []
    for (kp_o, kd_o, kp_i, kd_i), recs in groups.items():
        done = [r for r in recs if r["completed"] and not r["error"]]
        ran = [r for r in recs if not r["error"] and r.get("rms_orientation_deg") is not None]
        rate = len(done) / len(recs)
        track = float(np.mean([r["rms_orientation_deg"] for r in ran])) if ran else None
        effort = float(np.mean([r["rms_torque_nm"] for r in ran])) if ran else None
        score = rate - (TRACKING_WEIGHT * track + EFFORT_WEIGHT * effort if ran else 1.0)
        rows.append({
            "kp_o": kp_o, "kd_o": kd_o, "kp_i": kp_i, "kd_i": kd_i, "score": score, "completion_rate": rate,
            "completed": len(done), "runs": len(recs), "rms_orientation_deg": track, "rms_torque_nm": effort,
            "median_avg_speed_mps": float(np.median([r["avg_com_speed_mps"] for r in done])) if done else None,
            "failed_runs": sum(1 for r in recs if r["error"]),
        })  # fmt: skip
    return rows


def best_row(rows: list[dict]) -> dict:
    """The highest score (ties: the first in grid order)."""
    return max(rows, key=lambda r: r["score"])


def write_scan(out_dir: Path, rows: list[dict], orientation, position, report: dict) -> dict[str, Path]:
    """``scan.csv``, ``scan.png`` and ``scan.json``, published together (``scan.json`` last)."""
    from ..outputs import Staged, _write_json

    out_dir = Path(out_dir)
    with Staged(out_dir, marker="scan.json") as st:
        with open(st.path("scan.csv"), "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=SCAN_FIELDS)
            w.writeheader()
            w.writerows(rows)
        scan_heatmap(rows, orientation, position, st.path("scan.png"))
        _write_json(st.path("scan.json"), report)
        st.publish()
    return {"json": out_dir / "scan.json", "csv": out_dir / "scan.csv", "figure": out_dir / "scan.png"}


def scan_heatmap(rows: list[dict], orientation, position, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    score = np.full((len(orientation), len(position)), np.nan)
    rate = np.full_like(score, np.nan)
    for r in rows:
        i, j = orientation.index((r["kp_o"], r["kd_o"])), position.index((r["kp_i"], r["kd_i"]))
        score[i, j], rate[i, j] = r["score"], r["completion_rate"]
    fig, ax = plt.subplots(figsize=(1.6 * len(position) + 2.5, 1.0 * len(orientation) + 1.8), layout="constrained")
    im = ax.imshow(score, cmap="viridis", vmin=min(0.0, np.nanmin(score)), vmax=1.0)
    for i in range(len(orientation)):
        for j in range(len(position)):
            ax.text(j, i, f"{score[i, j]:.3f}\n{100 * rate[i, j]:.0f}% done", ha="center", va="center", fontsize=8,
                    color="w" if score[i, j] < 0.6 else "k")  # fmt: skip
    ax.set_xticks(range(len(position)), [f"{kp:g}/{kd:g}" for kp, kd in position])
    ax.set_yticks(range(len(orientation)), [f"{kp:g}/{kd:g}" for kp, kd in orientation])
    ax.set_xlabel("position task K_P,i / K_D,i (x)")
    ax.set_ylabel("orientation K_P,o / K_D,o")
    fig.colorbar(im, ax=ax, label="score: completion - RMS error/100 deg - RMS torque/1000 N m")
    ax.set_title("Gain scan on the training courses")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


__all__ = ["build_specs", "gains_of", "parse_pairs", "score_grid", "write_scan"]
