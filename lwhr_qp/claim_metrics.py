"""Metrics for the paper's Fig. 7 and Fig. 8 claims, computed from a run's log columns.

* ``settle_time_s``: per axis (roll, pitch, yaw), the time from the CoM leaving the last
  panel until the start of the first stretch of at least ``SETTLE_HOLD_S`` during which
  ``|error| <= SETTLE_BAND_DEG``; ``None`` when the log ends first.  The run goes on past the
  finish until every axis has had that stretch (:class:`SettleWatch`), at most
  ``SETTLE_CAP_S`` (``lwhr_qp.sim``); this metric is the only one that reads those steps.
* ``avg_com_speed_window_mps``: the average CoM x-speed between the first crossings of
  ``SPEED_WINDOW_M`` (a fixed stretch, so that courses of different lengths compare; the
  whole-course ``avg_com_speed_mps`` grows with the course length while the robot still
  accelerates); ``None`` when the run does not reach the window's end before the finish.
* ``fGx_tracking_rmse_n``: RMS of ``f*_G,x`` (Sec. IV-B) minus the re-set ``f_G,x`` of (18)
  (``"command"``) and minus the measured sum of the wheels' x-forces (``"measured"``).
* ``contact_x_error_rms_m``: RMS over both wheels of ``p*_ix - p_ix`` (eq. 23 against the
  actual contact x relative to the CoM, local frame).

The last two are split by ``"all"``, ``"on_panels"`` and ``"off_panels"``: a step is on a
panel when either wheel's contact x (CoM x plus ``p_ix``) lies between the panel's start
and ``PANEL_LANDING_M`` past its end (the drop's landing).
"""

from __future__ import annotations

import math

import numpy as np

SETTLE_BAND_DEG = 0.5
SETTLE_HOLD_S = 0.5
PANEL_LANDING_M = 0.3  # CHOICE: the landing after a panel's drop counts as on the panel
SETTLE_CAP_S = 5.0  # CHOICE: the longest the run goes on past the finish to see the errors settle
SPEED_WINDOW_M = (0.0, 10.0)  # CHOICE: CoM x from 0 to 10 m (the paper course's finish is at 12 m)


def on_panel_mask(log, course) -> np.ndarray:
    """Steps where either wheel's contact is on a panel or its landing (x only: a wheel's own track)."""
    x = log["com_x_m"]
    mask = np.zeros(x.shape, dtype=bool)
    for w in (1, 2):
        cx = x + log[f"p{w}x_m"]
        for p in course.panels:
            mask |= (cx >= p.x) & (cx <= p.x_end + PANEL_LANDING_M)
    return mask


def _rms(values: np.ndarray) -> float | None:
    if not values.size:
        return None
    with np.errstate(over="ignore"):
        mean_square = np.mean(values * values)
    if math.isinf(mean_square) and np.all(np.isfinite(values)):  # finite values whose squares overflow
        scale = float(np.max(np.abs(values)))  # (a gain of 1e200): scaled first, no warning on stderr
        return scale * math.sqrt(np.mean((values / scale) ** 2))
    return float(math.sqrt(mean_square))


def _split(err: np.ndarray, on: np.ndarray) -> dict:
    """RMS of ``err`` over all steps, on panels and off them; ``err`` may have a trailing wheel axis."""
    return {"all": _rms(err.ravel()), "on_panels": _rms(err[on].ravel()), "off_panels": _rms(err[~on].ravel())}


def settle_times(log, course, band_deg: float = SETTLE_BAND_DEG, hold_s: float = SETTLE_HOLD_S) -> dict:
    t, x = log["t_s"], log["com_x_m"]
    out: dict = {k: None for k in ("roll", "pitch", "yaw")}
    if not course.panels:
        return out
    left = np.flatnonzero(x >= max(p.x_end for p in course.panels))
    if left.size == 0:
        return out
    i0 = int(left[0])
    for axis in out:
        inside = np.abs(np.degrees(log[f"phi_{axis}_rad"][i0:])) <= band_deg
        start = None
        for k, ok in enumerate(inside.tolist()):  # the first stretch inside the band lasting hold_s
            if not ok:
                start = None
                continue
            start = k if start is None else start
            if t[i0 + k] - t[i0 + start] >= hold_s:
                out[axis] = float(t[i0 + start] - t[i0])
                break
    return out


class SettleWatch:
    """Online, per control step: has every axis had the stretch that :func:`settle_times` looks for?

    ``update(t, com_x, phi)`` (``phi`` in rad, roll/pitch/yaw) returns True from the step at which
    the last axis completes its first ``hold_s`` stretch within ``band_deg`` after the CoM passed
    the end of the last panel; on a log that ends at that step, :func:`settle_times` finds every
    axis settled.  Without panels it never returns True (there is nothing to settle after).
    """

    def __init__(self, course, band_deg: float = SETTLE_BAND_DEG, hold_s: float = SETTLE_HOLD_S):
        self.x_leave = max(p.x_end for p in course.panels) if course.panels else math.inf
        self.band_deg, self.hold_s = band_deg, hold_s
        self.start: list[float | None] = [None, None, None]  # time the current inside stretch began
        self.done = [False, False, False]
        self.active = False

    def update(self, t: float, com_x: float, phi) -> bool:
        if not self.active:
            if com_x < self.x_leave:
                return False
            self.active = True
        for k, a in enumerate(phi):
            if self.done[k]:
                continue
            if abs(math.degrees(a)) <= self.band_deg:
                if self.start[k] is None:
                    self.start[k] = t
                if t - self.start[k] >= self.hold_s:
                    self.done[k] = True
            else:
                self.start[k] = None
        return all(self.done)


def window_speed(log, window_m: tuple[float, float] = SPEED_WINDOW_M) -> float | None:
    """Average CoM x-speed between the first steps at which CoM x reaches ``window_m[0]`` and ``window_m[1]``."""
    t, x = log["t_s"], log["com_x_m"]
    i0, i1 = np.flatnonzero(x >= window_m[0]), np.flatnonzero(x >= window_m[1])
    if i0.size == 0 or i1.size == 0 or i1[0] <= i0[0]:
        return None
    a, b = int(i0[0]), int(i1[0])
    return float((x[b] - x[a]) / (t[b] - t[a]))


def claim_metrics(log, course) -> dict:
    on = on_panel_mask(log, course)
    f_star = log["fGx_desired_n"]
    contact_err = np.stack([log["p1x_desired_m"] - log["p1x_m"], log["p2x_desired_m"] - log["p2x_m"]], axis=1)
    return {
        "settle_time_s": settle_times(log, course),
        "fGx_tracking_rmse_n": {
            "command": _split(f_star - log["fGx_command_n"], on),
            "measured": _split(f_star - log["fGx_measured_n"], on),
        },
        "contact_x_error_rms_m": _split(contact_err, on),
        "on_panel_fraction": float(np.mean(on)),
        "avg_com_speed_window_mps": window_speed(log),
        "speed_window_m": list(SPEED_WINDOW_M),
    }
