"""The gain scan: a grid over the orientation PD (K_P,o / K_D,o) and the position task (K_P,i / K_D,i).

Each grid point replaces ``kp_o, kd_o`` (all three axes, as eq. (33) does) and ``kp_i, kd_i``
(x only, as eq. (33)) of the ``tuned`` set's other gains, and runs on a *training* set of
random courses (:func:`lwhr_qp.studies.evaluate.random_courses`, a seed of its own; the paper
course is never among them).  Grid points are ranked lexicographically, completion first::

    1. completion_rate (completed runs / runs, every course and strategy), higher first;
    2. score = -(rms_orientation_deg / 100 + rms_torque_nm / 1000), higher first;
    3. the grid order (ties).

with ``rms_orientation_deg`` (the RMS roll/pitch/yaw error, combined) and ``rms_torque_nm``
(over every joint and step) averaged over the runs that produced a result (a grid point with no
result at all has ``score`` None and ranks below every point with one at its completion rate).
CHOICE: completion comes first because a gain set that falls on one more course is worse for
whoever runs the robot, whatever its tracking; a weighted sum cannot promise that, since a
fall's tracking error is unbounded and one fall is 1/runs of the rate (docs/REPRODUCTION.md,
"Held-out courses and the gain scan").  Among equal completion the score ranks on tracking,
with 1 deg of RMS error worth 10 N m of RMS torque.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..control.controller import GAIN_SETS
from ..errors import InvalidInputError
from .evaluate import build_specs as evaluate_specs
from .stress import RunSpec

DEFAULT_ORIENTATION = "60/20,100/30,150/45,400/120,2400/720"  # K_P,o / K_D,o pairs around hand-tuned (100/30)
DEFAULT_POSITION = "150/40,200/60,300/60"  # K_P,i / K_D,i pairs around hand-tuned (200/60)
DEFAULT_SEED = 2000  # the training seed; docs/REPRODUCTION.md evaluates on seeds 1 and 7
DEFAULT_COURSES = 30
DEFAULT_STRATEGIES = "closed-form,qp,wbc"  # auto left out: it answers with the closed form or the QP
TRACKING_WEIGHT = 1.0 / 100.0  # per deg of RMS orientation error
EFFORT_WEIGHT = 1.0 / 1000.0  # per N m of RMS joint torque
GRID_KEYS = ("kp_o", "kd_o", "kp_i", "kd_i")  # a grid point: the x-axis values of these Gains fields


def grid_point_of(name: str) -> dict[str, float]:
    """``{kp_o, kd_o, kp_i, kd_i}`` of a shipped gain set (x axis), the grid point that reproduces it."""
    return {k: float(getattr(GAIN_SETS[name], k)[0]) for k in GRID_KEYS}


TUNED = grid_point_of("tuned")  # the shipped set
SCAN_FIELDS = (
    "kp_o", "kd_o", "kp_i", "kd_i", "rank", "score", "completion_rate", "completed", "runs", "rms_orientation_deg",
    "rms_torque_nm", "median_avg_speed_mps", "failed_runs", "completed_by_strategy",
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


def build_specs(courses, strategies, orientation, position, speed_mps=5.0, duration_s=10.0,
                flight_handling=False, task_layer="paper") -> list[RunSpec]:  # fmt: skip
    """One run per (grid point, course, strategy), grid point outermost (evaluate's runs per point).
    ``flight_handling``: the loop the paper's maps run (``lwhr-qp scan`` passes its
    ``--flight-handling``, on by default like every command's); ``task_layer``: the task layer every
    run uses (``lwhr-qp scan --task-layer``, docs/TASK_LAYER.md)."""
    return [
        spec
        for o in orientation
        for p in position
        for spec in evaluate_specs(courses, strategies, [gains_of(o, p)], speed_mps=speed_mps, duration_s=duration_s,
                                    flight_handling=flight_handling, task_layer=task_layer)
    ]


def find_row(rows: list[dict], point: dict[str, float]) -> dict | None:
    """The row of a grid point (``None`` when it is not on the grid)."""
    return next((r for r in rows if all(r[k] == v for k, v in point.items())), None)


def _strategy_key(spec: RunSpec) -> str:
    return spec.strategy if spec.solver is None else f"{spec.strategy}:{spec.solver}"


def score_grid(specs: list[RunSpec], records: list[dict]) -> list[dict]:
    """One row per grid point (the order of ``specs``), with its score.

    ``completed_by_strategy``: ``{strategy[:solver]: completed runs}`` of the point (shown, not ranked on)."""
    groups: dict[tuple, list[dict]] = {}
    for spec, rec in zip(specs, records):
        g = spec.gains
        groups.setdefault((g["kp_o"][0], g["kd_o"][0], g["kp_i"][0], g["kd_i"][0]), []).append((spec, rec))
    rows = []
    for (kp_o, kd_o, kp_i, kd_i), pairs in groups.items():
        recs = [r for _, r in pairs]
        by_strategy: dict[str, int] = {}
        for spec, r in pairs:
            key = _strategy_key(spec)
            by_strategy[key] = by_strategy.get(key, 0) + bool(r["completed"] and not r["error"])
        done = [r for r in recs if r["completed"] and not r["error"]]
        ran = [r for r in recs if not r["error"] and r.get("rms_orientation_deg") is not None]
        rate = len(done) / len(recs)
        track = float(np.mean([r["rms_orientation_deg"] for r in ran])) if ran else None
        effort = float(np.mean([r["rms_torque_nm"] for r in ran])) if ran else None
        score = -(TRACKING_WEIGHT * track + EFFORT_WEIGHT * effort) if ran else None
        rows.append({
            "kp_o": kp_o, "kd_o": kd_o, "kp_i": kp_i, "kd_i": kd_i, "rank": None, "score": score,
            "completion_rate": rate,
            "completed": len(done), "runs": len(recs), "rms_orientation_deg": track, "rms_torque_nm": effort,
            "median_avg_speed_mps": float(np.median([r["avg_com_speed_mps"] for r in done])) if done else None,
            "failed_runs": sum(1 for r in recs if r["error"]), "completed_by_strategy": by_strategy,
        })  # fmt: skip
    for k, i in enumerate(sorted(range(len(rows)), key=lambda i: rank_key(rows[i], i))):
        rows[i]["rank"] = k + 1
    return rows


def rank_key(row: dict, order: int = 0) -> tuple:
    """Sort key, best first: completion rate, then score (None last), then the grid order."""
    score = row["score"]
    return (-row["completion_rate"], score is None, -(score or 0.0), order)


def best_row(rows: list[dict]) -> dict:
    """The first in rank (completion first; ties: the first in grid order)."""
    return min(enumerate(rows), key=lambda t: rank_key(t[1], t[0]))[1]


def paired_against(specs: list[RunSpec], records: list[dict], row: dict, other: dict) -> dict:
    """Courses x strategies on which exactly one of two grid points completes (the discordant pairs).

    ``row_only`` / ``other_only``: the runs that ``row`` / ``other`` completes and the other does not.
    Under "both sets fall equally often" the smaller count is Binomial(n, 1/2) of n = their sum; the
    two-sided exact sign-test p-value is ``p_value``."""

    def done(point):
        key = tuple(point[k] for k in GRID_KEYS)
        out = {}
        for spec, rec in zip(specs, records):
            g = spec.gains
            if (g["kp_o"][0], g["kd_o"][0], g["kp_i"][0], g["kd_i"][0]) == key:
                run = (spec.course["course"]["name"], spec.strategy, spec.solver)
                out[run] = bool(rec["completed"] and not rec["error"])
        return out

    a, b = done(row), done(other)
    a_only = sum(1 for k in a if a[k] and not b.get(k, False))
    b_only = sum(1 for k in b if b[k] and not a.get(k, False))
    n, k = a_only + b_only, min(a_only, b_only)
    p = min(1.0, 2 * sum(math.comb(n, i) for i in range(k + 1)) / 2**n) if n else 1.0
    return {"row_only": a_only, "other_only": b_only, "p_value": p}


def paired_against_each(specs: list[RunSpec], records: list[dict], row: dict | None, rows: list[dict]) -> list | None:
    """:func:`paired_against` of ``row`` against every other grid point, each entry keyed by that
    point's gains (``None`` when ``row`` is not on the grid)."""
    if row is None:
        return None
    return [{**{k: r[k] for k in GRID_KEYS}, **paired_against(specs, records, row, r)} for r in rows if r is not row]


def write_scan(out_dir: Path, rows: list[dict], orientation, position, report: dict) -> dict[str, Path]:
    """``scan.csv``, ``scan.png`` and ``scan.json``, published together (``scan.json`` last:
    :func:`lwhr_qp.outputs.write_study`); the CSV's ``completed_by_strategy`` is ``strategy=n`` pairs."""
    from ..outputs import write_study

    def by_strategy(r):
        return " ".join(f"{k}={v}" for k, v in r["completed_by_strategy"].items())

    def draw(path):
        scan_heatmap(rows, orientation, position, path)

    csv_rows = [{**r, "completed_by_strategy": by_strategy(r)} for r in rows]
    return write_study(out_dir, "scan", SCAN_FIELDS, csv_rows, draw, report)


def scan_heatmap(rows: list[dict], orientation, position, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    score = np.full((len(orientation), len(position)), np.nan)
    rate = np.full_like(score, np.nan)
    for r in rows:
        i, j = orientation.index((r["kp_o"], r["kd_o"])), position.index((r["kp_i"], r["kd_i"]))
        score[i, j] = np.nan if r["score"] is None else r["score"]
        rate[i, j] = r["completion_rate"]
    fig, ax = plt.subplots(figsize=(1.6 * len(position) + 2.5, 1.0 * len(orientation) + 1.8), layout="constrained")
    im = ax.imshow(100 * rate, cmap="viridis", vmin=min(50.0, np.nanmin(100 * rate)), vmax=100.0)
    for r in rows:
        i, j = orientation.index((r["kp_o"], r["kd_o"])), position.index((r["kp_i"], r["kd_i"]))
        ax.text(j, i, f"#{r['rank']}  {r['completed']}/{r['runs']}\nscore {score[i, j]:.4f}", ha="center",
                va="center", fontsize=8, color="k" if rate[i, j] > 0.8 else "w")  # fmt: skip
    ax.set_xticks(range(len(position)), [f"{kp:g}/{kd:g}" for kp, kd in position])
    ax.set_yticks(range(len(orientation)), [f"{kp:g}/{kd:g}" for kp, kd in orientation])
    ax.set_xlabel("position task K_P,i / K_D,i (x)")
    ax.set_ylabel("orientation K_P,o / K_D,o")
    fig.colorbar(im, ax=ax, label="completed runs (%); ranked on this first, then on the score")
    ax.set_title("Gain scan on the training courses")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


__all__ = [
    "GRID_KEYS", "best_row", "build_specs", "find_row", "gains_of", "grid_point_of", "paired_against",
    "paired_against_each", "parse_pairs", "rank_key", "score_grid", "write_scan",
]  # fmt: skip
