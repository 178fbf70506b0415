"""Figures: the paper's Fig. 7 (orientation errors) and Fig. 8 (contact x-positions and f_G,x).

Where the log has the contact columns, each wheel's airborne intervals (MuJoCo's truth) are shaded.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np


def _agg_pyplot():
    """``matplotlib.pyplot`` on the Agg backend: the library only writes PNG files.  ``MPLBACKEND``,
    which only picks a display backend, is set aside while matplotlib is first imported (a value it
    does not know made ``import matplotlib`` raise)."""
    if "matplotlib" not in sys.modules:
        saved = os.environ.pop("MPLBACKEND", None)
        try:
            import matplotlib
        finally:
            if saved is not None:
                os.environ["MPLBACKEND"] = saved
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot

    return matplotlib.pyplot


plt = _agg_pyplot()  # every figure of the library draws with this one (studies included)

# CHOICE: a line longer than this is drawn as its min/max envelope over MAX_LINE_POINTS / 2 buckets
# of consecutive samples.  The figures are 960 to 1200 px wide, so a bucket is under a third of a
# pixel: the drawing is the same, and matplotlib's paths of a 60 s run (60 000 steps) stay small.
MAX_LINE_POINTS = 8000


def envelope(t, y, max_points: int = MAX_LINE_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """``(t, y)`` itself if it has at most ``max_points`` samples, else, per bucket of consecutive
    samples, its smallest and its largest sample (in time order): every extreme of the line stays."""
    t, y = np.asarray(t), np.asarray(y)
    n = y.size
    if n <= max_points:
        return t, y
    buckets = max_points // 2
    width = -(-n // buckets)
    rows = -(-n // width)
    padded = np.concatenate([y, np.full(rows * width - n, y[-1], dtype=y.dtype)]).reshape(rows, width)
    base = np.arange(rows) * width
    i_min = np.minimum(base + np.argmin(padded, axis=1), n - 1)
    i_max = np.minimum(base + np.argmax(padded, axis=1), n - 1)
    idx = np.stack([np.minimum(i_min, i_max), np.maximum(i_min, i_max)], axis=1).ravel()
    return t[idx], y[idx]


def _panel_times(log, course) -> list[tuple[float, str]]:
    """Times at which the CoM passes the start of each panel."""
    out = []
    x, t = log["com_x_m"], log["t_s"]
    for k, p in enumerate(course.panels if course is not None else ()):
        idx = np.flatnonzero(x >= p.x)
        if idx.size:
            out.append((float(t[idx[0]]), f"panel {k + 1} ({p.wheels})"))
    return out


def _finish_time(log, course) -> float | None:
    """The time of the first step with the CoM past the course's end (None if none)."""
    if course is None or not len(log["t_s"]):
        return None
    idx = np.flatnonzero(np.asarray(log["com_x_m"]) > course.length)
    return float(log["t_s"][idx[0]]) if idx.size else None


def _longest(logs: dict[str, dict]) -> dict:
    return max(logs.values(), key=lambda lg: float(lg["com_x_m"][-1]) if len(lg["com_x_m"]) else -1e9)


def _mark_panels(ax, marks):
    for t, label in marks:
        ax.axvline(t, color="0.6", ls=":", lw=1)
        ax.text(
            t,
            0.98,
            label,
            fontsize=7,
            rotation=90,
            va="top",
            ha="right",
            color="0.4",
            transform=ax.get_xaxis_transform(),
        )


AIRBORNE_COLOURS = {1: "tab:orange", 2: "tab:purple"}


def airborne_intervals(log, wheel: int) -> list[tuple[float, float]]:
    """``(t_start, t_end)`` of each interval in which MuJoCo has wheel ``wheel`` (1 or 2) off the ground."""
    key = f"contact_true_{wheel}"
    if key not in log or len(log[key]) == 0:
        return []
    t = np.asarray(log["t_s"], dtype=float)
    air = np.asarray(log[key]) == 0
    edges = np.diff(np.r_[0, air.astype(int), 0])
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    dt = float(t[1] - t[0]) if t.size > 1 else 0.0
    return [(float(t[a]), float(t[b - 1]) + dt) for a, b in zip(starts, ends)]


def _shade_airborne(axes, log) -> None:
    """Shade each wheel's airborne intervals (MuJoCo's truth) on every axis; one legend entry per wheel."""
    for w, side in ((1, "right"), (2, "left")):
        for k, (t0, t1) in enumerate(airborne_intervals(log, w)):
            for j, ax in enumerate(axes):
                label = f"wheel {w} ({side}) airborne" if k == 0 and j == 0 else None
                ax.axvspan(t0, t1, color=AIRBORNE_COLOURS[w], alpha=0.18, lw=0, label=label)


def fig_orientation(logs: dict[str, dict], path: Path, course=None, title: str = "") -> Path:
    """Fig. 7: roll, pitch, yaw errors (ZYX Euler of eq. 30) against time; one line per run."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True, layout="constrained")
    names = ("roll", "pitch", "yaw")
    for label, log in logs.items():
        for ax, n in zip(axes, names):
            ax.plot(*envelope(log["t_s"], np.degrees(log[f"phi_{n}_rad"])), lw=1.2, label=label)
    for ax, n in zip(axes, names):
        ax.set_ylabel(f"{n} error φ (deg)")
        ax.grid(alpha=0.3)
    marks = _panel_times(_longest(logs), course)
    finish = _finish_time(_longest(logs), course)
    if finish is not None:  # the run goes on past the finish until the errors settle (lwhr_qp.sim)
        marks.append((finish, "finish"))
    for ax in axes:
        _mark_panels(ax, marks)
        ax.axhspan(-0.5, 0.5, color="tab:green", alpha=0.12, lw=0)  # the settling band of settle_time_s
    _shade_airborne(axes, _longest(logs))
    axes[-1].set_xlabel("time (s)")
    axes[0].legend(loc="upper right", fontsize=8)
    fig.suptitle(title or "Orientation errors (paper Fig. 7; green: the 0.5 deg settling band)")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def fig_contacts(logs: dict[str, dict], path: Path, course=None, title: str = "") -> Path:
    """Fig. 8: desired and actual contact x-positions relative to the CoM, and f_G,x."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True, layout="constrained")
    single = len(logs) == 1
    for label, log in logs.items():
        t = log["t_s"]
        pre = "" if single else f"{label}: "
        for ax, i in zip(axes[:2], (1, 2)):
            ax.plot(*envelope(t, log[f"p{i}x_desired_m"]), "b-" if single else "-", lw=1.0,
                    label=f"{pre}desired p*_{i}x")  # fmt: skip
            ax.plot(*envelope(t, log[f"p{i}x_m"]), "r-" if single else "--", lw=1.0, label=f"{pre}actual p_{i}x")
        axes[2].plot(*envelope(t, log["fGx_desired_n"]), "b-" if single else "-", lw=1.0, label=f"{pre}desired f*_G,x")
        axes[2].plot(*envelope(t, log["fGx_command_n"]), "r-" if single else "--", lw=1.0,
                     label=f"{pre}re-set f_G,x (18)")  # fmt: skip
        if single:
            axes[2].plot(*envelope(t, log["fGx_measured_n"]), color="0.5", lw=0.6, alpha=0.7,
                         label="MuJoCo-measured f_G,x")  # fmt: skip
    axes[0].set_ylabel("p_1x, right (m)")
    axes[1].set_ylabel("p_2x, left (m)")
    axes[2].set_ylabel("f_G,x (N)")
    axes[2].set_xlabel("time (s)")
    marks = _panel_times(_longest(logs), course)
    _shade_airborne(axes, _longest(logs))
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
        _mark_panels(ax, marks)
    f = np.concatenate([np.r_[lg["fGx_desired_n"], lg["fGx_command_n"]] for lg in logs.values()])
    lo, hi = np.percentile(f, [1, 99])
    pad = 0.2 * (hi - lo + 1.0)
    axes[2].set_ylim(lo - pad, hi + pad)
    fig.suptitle(title or "Contact x-positions relative to the CoM and f_G,x (paper Fig. 8)")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def fig_grfs(logs: dict[str, dict], path: Path, course=None, title: str = "") -> Path:
    """Commanded normal and tangential GRFs per wheel, one line per run."""
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True, layout="constrained")
    for label, log in logs.items():
        t = log["t_s"]
        for w in (1, 2):
            axes[0, w - 1].plot(*envelope(t, log[f"grf_cmd_{w}z_n"]), lw=1.0, label=label)
            axes[1, w - 1].plot(*envelope(t, log[f"grf_cmd_{w}x_n"]), lw=1.0, label=label)
    for w, side in ((1, "right"), (2, "left")):
        axes[0, w - 1].set_title(f"wheel {w} ({side})")
        axes[0, w - 1].set_ylabel("f_z commanded (N)")
        axes[1, w - 1].set_ylabel("f_x commanded (N)")
        axes[1, w - 1].set_xlabel("time (s)")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(title or "Commanded GRFs")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
