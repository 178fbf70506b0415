"""Figures: the paper's Fig. 7 (orientation errors) and Fig. 8 (contact x-positions and f_G,x), and the GRFs.

For a notebook or a script, :func:`plot_orientation`, :func:`plot_contacts` and :func:`plot_grf` take
one or several runs (:class:`lwhr_qp.RunResult`, or a log: a dict of ``log.csv`` columns) and return a
``matplotlib.figure.Figure``, overlaying the runs::

    import lwhr_qp
    from lwhr_qp.plots import plot_orientation

    a, b = lwhr_qp.run(strategy="closed-form", duration=3), lwhr_qp.run(strategy="qp", duration=3)
    fig = plot_orientation(a, b)          # or a.plot(b); fig.savefig("fig7.png")

Runs overlaid take distinct line styles and widths (the first widest, solid; later ones narrower,
dashed or dotted, on top), so identical lines all stay visible.  Where the log has the contact
columns, the airborne intervals (MuJoCo's truth) are drawn: for one run each wheel's are shaded;
for several, each run has its own labelled strip at the bottom of every axis (lower half wheel 1,
upper half wheel 2).  ``fig_orientation``, ``fig_contacts`` and ``fig_grfs`` write the same
figures to a PNG file (the CLI's outputs).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np


def _import_matplotlib() -> None:
    """Import matplotlib with ``MPLBACKEND`` set aside: it only picks a display backend, and a value
    matplotlib does not know made ``import matplotlib`` raise.  No backend is chosen here."""
    if "matplotlib" not in sys.modules:
        saved = os.environ.pop("MPLBACKEND", None)
        try:
            import matplotlib  # noqa: F401
        finally:
            if saved is not None:
                os.environ["MPLBACKEND"] = saved


_import_matplotlib()
from matplotlib.figure import Figure  # noqa: E402 - not pyplot: no backend chosen here, none kept open
from matplotlib.patches import Rectangle  # noqa: E402


def __getattr__(name: str):
    """``lwhr_qp.plots.plt``: the studies' ``matplotlib.pyplot``, on Agg (they only write PNG files)
    unless pyplot was already in use (a notebook keeps its backend)."""
    if name != "plt":
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import matplotlib

    if "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg")
    import matplotlib.pyplot

    return matplotlib.pyplot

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
# overlaid runs: line style and width per run, cycled (the first widest, under the others)
RUN_STYLES = (("-", 2.6), ("--", 1.7), (":", 1.6), ("-.", 1.1))
AIRBORNE_STRIP = 0.05  # the height of one run's airborne strip, a fraction of the axis height


def _run_log(run) -> dict:
    return run.log if hasattr(run, "log") else run


def _run_label(run) -> str:
    m = getattr(run, "metrics", None) or {}
    if "strategy" not in m:
        return "run"
    return m["strategy"] + (f" ({m['solver']})" if m.get("solver") else "")


ORIENTATION_COLUMNS = ("t_s", "phi_roll_rad", "phi_pitch_rad", "phi_yaw_rad")
CONTACT_COLUMNS = ("t_s", "p1x_desired_m", "p1x_m", "p2x_desired_m", "p2x_m", "fGx_desired_n", "fGx_command_n",
                   "fGx_measured_n")
GRF_COLUMNS = ("t_s", "grf_cmd_1z_n", "grf_cmd_2z_n", "grf_cmd_1x_n", "grf_cmd_2x_n")


def _as_logs(runs, labels=None, columns: tuple[str, ...] = ()) -> dict[str, dict]:
    """``{label: log}`` for runs given as RunResults or logs; a repeated label gets `` #k``.  At least
    one run, each holding ``columns``, else an :class:`~lwhr_qp.errors.InvalidInputError` naming it."""
    from .errors import InvalidInputError

    if not runs:
        raise InvalidInputError("runs: give at least one RunResult or log")
    if labels is not None and len(labels) != len(runs):
        raise InvalidInputError(f"labels: {len(labels)} labels for {len(runs)} runs")
    out: dict[str, dict] = {}
    for k, run in enumerate(runs):
        log = _run_log(run)
        if not hasattr(log, "keys"):
            raise InvalidInputError(f"runs[{k}]: {type(run).__name__} is neither a RunResult nor a log (a dict)")
        missing = [c for c in columns if c not in log]
        if missing:
            raise InvalidInputError(f"runs[{k}]: the log has no column {missing[0]!r} (docs/OUTPUTS.md, log.csv)")
        label = str(labels[k]) if labels is not None else _run_label(run)
        if label in out:
            label = f"{label} #{k + 1}"
        out[label] = log
    return out


def _course_of(runs, course):
    return course if course is not None else next((r.course for r in runs if getattr(r, "course", None)), None)


def _style(k: int, runs: int, lw: float) -> dict:
    """Line style of run ``k`` of ``runs`` overlaid (one run: solid, width ``lw``)."""
    if runs == 1:
        return {"ls": "-", "lw": lw}
    ls, width = RUN_STYLES[k % len(RUN_STYLES)]
    return {"ls": ls, "lw": width, "zorder": 2 + k}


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


def _airborne_strips(axes, logs: dict[str, dict], colours: dict[str, str]) -> None:
    """Each run's airborne intervals as its own strip at the bottom of every axis, in the run's colour.

    Run ``k``'s strip spans ``[k h, (k + 1) h]`` of the axis height (h = AIRBORNE_STRIP),
    wheel 1 in its lower half, wheel 2 in its upper half; one ``PatchCollection`` per run and axis,
    its gid ``airborne: <label>``, labelled in the first axis's legend (the first run's label says
    which half is which).
    """
    from matplotlib.collections import PatchCollection

    for k, (label, log) in enumerate(logs.items()):
        y0 = k * AIRBORNE_STRIP
        for j, ax in enumerate(axes):
            rects = [Rectangle((t0, y0 + (w - 1) * AIRBORNE_STRIP / 2), t1 - t0, AIRBORNE_STRIP / 2)
                     for w in (1, 2) for t0, t1 in airborne_intervals(log, w)]  # fmt: skip
            pc = PatchCollection(rects, transform=ax.get_xaxis_transform(), facecolor=colours[label], alpha=0.55,
                                 edgecolor="none", gid=f"airborne: {label}")  # fmt: skip
            if j == 0:
                key = " (strips: wheel 1 lower half, 2 upper)" if k == 0 else ""
                pc.set_label(f"{label}: airborne" + (key if rects else " (never)"))
            ax.add_collection(pc, autolim=False)


def _airborne(axes, logs: dict[str, dict], colours: dict[str, str]) -> None:
    if len(logs) == 1:
        _shade_airborne(axes, next(iter(logs.values())))
    else:
        _airborne_strips(axes, logs, colours)


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=120)
    return path


def plot_orientation(*runs, labels: list[str] | None = None, course=None, title: str = "") -> Figure:
    """Fig. 7: roll, pitch, yaw errors (ZYX Euler of eq. 30, deg) against time (s); one line per run.

    ``runs``: :class:`lwhr_qp.RunResult` s or logs (dicts of ``log.csv`` columns); ``labels``: one per
    run (default: strategy and solver); ``course``: marks its panels and finish (default: the first
    run's course).  Returns the ``Figure`` (three axes, top to bottom roll, pitch, yaw).
    """
    return _orientation_figure(_as_logs(runs, labels, ORIENTATION_COLUMNS), _course_of(runs, course), title)


def _orientation_figure(logs: dict[str, dict], course, title: str) -> Figure:
    fig = Figure(figsize=(8, 7), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    names = ("roll", "pitch", "yaw")
    colours = {}
    for k, (label, log) in enumerate(logs.items()):
        for ax, n in zip(axes, names):
            (line,) = ax.plot(*envelope(log["t_s"], np.degrees(log[f"phi_{n}_rad"])), label=label,
                              **_style(k, len(logs), 1.2))  # fmt: skip
        colours[label] = line.get_color()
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
    _airborne(axes, logs, colours)
    axes[-1].set_xlabel("time (s)")
    axes[0].legend(loc="upper right", fontsize=8)
    fig.suptitle(title or "Orientation errors (paper Fig. 7; green: the 0.5 deg settling band)")
    return fig


def fig_orientation(logs: dict[str, dict], path: Path, course=None, title: str = "") -> Path:
    """:func:`plot_orientation` of ``{label: log}``, written to the PNG ``path``."""
    return _save(_orientation_figure(logs, course, title), path)


def plot_contacts(*runs, labels: list[str] | None = None, course=None, title: str = "") -> Figure:
    """Fig. 8: desired and actual contact x-positions relative to the CoM (m), and f_G,x (N), against time.

    Arguments as :func:`plot_orientation`.  Three axes: p_1x (right wheel), p_2x (left), f_G,x.
    """
    return _contacts_figure(_as_logs(runs, labels, CONTACT_COLUMNS), _course_of(runs, course), title)


def _contacts_figure(logs: dict[str, dict], course, title: str) -> Figure:
    fig = Figure(figsize=(8, 7.5), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    single = len(logs) == 1
    colours = {}
    for k, (label, log) in enumerate(logs.items()):
        t = log["t_s"]
        pre = "" if single else f"{label}: "
        if single:  # desired blue, actual red
            desired, actual = {"color": "b", "lw": 1.0}, {"color": "r", "lw": 1.0}
        else:  # the run's colour; desired solid, actual dashed; narrower for each later run
            width = 0.6 * RUN_STYLES[k % len(RUN_STYLES)][1]
            desired = {"color": f"C{k % 10}", "lw": width, "ls": "-", "zorder": 2 + k}
            actual = {**desired, "ls": "--"}
        colours[label] = desired["color"]
        for ax, i in zip(axes[:2], (1, 2)):
            ax.plot(*envelope(t, log[f"p{i}x_desired_m"]), label=f"{pre}desired p*_{i}x", **desired)
            ax.plot(*envelope(t, log[f"p{i}x_m"]), label=f"{pre}actual p_{i}x", **actual)
        axes[2].plot(*envelope(t, log["fGx_desired_n"]), label=f"{pre}desired f*_G,x", **desired)
        axes[2].plot(*envelope(t, log["fGx_command_n"]), label=f"{pre}re-set f_G,x (18)", **actual)
        if single:
            axes[2].plot(*envelope(t, log["fGx_measured_n"]), color="0.5", lw=0.6, alpha=0.7,
                         label="MuJoCo-measured f_G,x")  # fmt: skip
    axes[0].set_ylabel("p_1x, right (m)")
    axes[1].set_ylabel("p_2x, left (m)")
    axes[2].set_ylabel("f_G,x (N)")
    axes[2].set_xlabel("time (s)")
    marks = _panel_times(_longest(logs), course)
    _airborne(axes, logs, colours)
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
        _mark_panels(ax, marks)
    f = np.concatenate([np.r_[lg["fGx_desired_n"], lg["fGx_command_n"]] for lg in logs.values()])
    lo, hi = np.percentile(f, [1, 99])
    pad = 0.2 * (hi - lo + 1.0)
    axes[2].set_ylim(lo - pad, hi + pad)
    fig.suptitle(title or "Contact x-positions relative to the CoM and f_G,x (paper Fig. 8)")
    return fig


def fig_contacts(logs: dict[str, dict], path: Path, course=None, title: str = "") -> Path:
    """:func:`plot_contacts` of ``{label: log}``, written to the PNG ``path``."""
    return _save(_contacts_figure(logs, course, title), path)


def plot_grf(*runs, labels: list[str] | None = None, course=None, title: str = "") -> Figure:
    """Commanded normal and tangential GRFs (N, world frame) per wheel against time; one line per run.

    Arguments as :func:`plot_orientation`.  Axes ``[0, w - 1]``: f_z of wheel w; ``[1, w - 1]``: f_x.
    """
    return _grf_figure(_as_logs(runs, labels, GRF_COLUMNS), _course_of(runs, course), title)


def _grf_figure(logs: dict[str, dict], course, title: str) -> Figure:
    fig = Figure(figsize=(10, 6), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True)
    colours = {}
    for k, (label, log) in enumerate(logs.items()):
        t = log["t_s"]
        for w in (1, 2):
            style = _style(k, len(logs), 1.0)
            (line,) = axes[0, w - 1].plot(*envelope(t, log[f"grf_cmd_{w}z_n"]), label=label, **style)
            axes[1, w - 1].plot(*envelope(t, log[f"grf_cmd_{w}x_n"]), label=label, **style)
        colours[label] = line.get_color()
    for w, side in ((1, "right"), (2, "left")):
        axes[0, w - 1].set_title(f"wheel {w} ({side})")
        axes[0, w - 1].set_ylabel("f_z commanded (N)")
        axes[1, w - 1].set_ylabel("f_x commanded (N)")
        axes[1, w - 1].set_xlabel("time (s)")
    if len(logs) > 1:
        _airborne_strips(list(axes.ravel()), logs, colours)
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(title or "Commanded GRFs")
    return fig


def fig_grfs(logs: dict[str, dict], path: Path, course=None, title: str = "") -> Path:
    """:func:`plot_grf` of ``{label: log}``, written to the PNG ``path``."""
    return _save(_grf_figure(logs, course, title), path)
