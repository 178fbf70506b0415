"""The estimate beside the truth: the log's columns and ``metrics.json``'s ``estimation_error``
(docs/ESTIMATION.md, docs/OUTPUTS.md).

:class:`EstimationLog` keeps one row of raw floats per control period (the estimate, and MuJoCo's
state at the same instant); :meth:`EstimationLog.columns` turns them into the log's named columns
once, at the finish; :func:`estimation_error` scores those columns.
"""

from __future__ import annotations

import math

import numpy as np

from ..control.stages import jit as J
from . import kernels as K

# the log's columns, estimate beside truth (docs/OUTPUTS.md)
COLUMNS = (
    [f"{w}_{a}_rad" for a in ("roll", "pitch", "yaw") for w in ("est", "true")]
    + [f"{w}_v{a}_mps" for a in "xyz" for w in ("est", "true")]
    + ["est_height_m", "true_height_m", "contact_prop_1", "contact_prop_2"]
)
ERROR_KEYS = ("orientation_rms_deg", "velocity_rms_mps", "height_rms_m", "contact_accuracy")
# one raw row: est quaternion (w, x, y, z) 4, est position 3, est base-frame velocity 3, est height 1,
# est contacts 2, true qpos[0:7] 7, true world velocity 3
_ROW = 23


def rpy(quat_wxyz: np.ndarray) -> np.ndarray:
    """ZYX Euler angles (roll, pitch, yaw) of rows of unit quaternions ``(w, x, y, z)``, (n, 3)."""
    w, x, y, z = np.asarray(quat_wxyz, dtype=float).T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=1)


def rotate(quat_wxyz: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """Rows of ``vec`` rotated by rows of unit quaternions ``(w, x, y, z)`` (base to world), (n, 3)."""
    q = np.asarray(quat_wxyz, dtype=float)
    w, u = q[:, :1], q[:, 1:]
    t = 2.0 * np.cross(u, vec)
    return vec + w * t + np.cross(u, t)


class EstimationLog:
    """Preallocated raw rows (module docstring); ``n_rows``: the most periods the run logs.

    ``exact``: the estimator hands the controller MuJoCo's state itself (the ideal estimator): only the
    truth is recorded (two slice copies a period, the default loop's cost), and the estimate's columns
    are the truth's."""

    def __init__(self, n_rows: int, exact: bool = False):
        self.rows = np.full((max(1, n_rows), _ROW), np.nan)
        self.exact = bool(exact)
        self.record = self._record_truth if exact else self._record
        self._no_contact = np.full(2, math.nan)
        self._call = J.Entries()

    def _record_truth(self, k: int, estimator, qpos_true: np.ndarray, qvel_true: np.ndarray) -> None:
        row = self.rows[k]
        row[13:20] = qpos_true[0:7]
        row[20:23] = qvel_true[0:3]

    def _record(self, k: int, estimator, qpos_true: np.ndarray, qvel_true: np.ndarray) -> None:
        """Period ``k``: ``estimator``'s last state (its ``contact`` and ``height_m`` where it has them)
        and MuJoCo's ``qpos``, ``qvel`` at the same instant."""
        st = estimator.state
        contact = getattr(estimator, "contact", None)
        if contact is None:
            contact = self._no_contact
        elif not (isinstance(contact, np.ndarray) and contact.dtype == np.float64):
            contact = np.asarray(contact, dtype=float)  # the compiled row takes float64 arrays
        height = float(getattr(estimator, "height_m", math.nan))
        self._call("estimation_row", K, st.q, st.v, contact, height, qpos_true, qvel_true, self.rows[k])

    def columns(self, n: int, ground_height) -> dict[str, np.ndarray]:
        """The first ``n`` rows as the log's :data:`COLUMNS`; ``ground_height(x, y)``: the course's
        ground height over arrays (the true height's ground; an estimate without a height of its own,
        the ideal estimator's, is measured over the same ground under its own position)."""
        r = self.rows[:n]
        if self.exact:  # the estimate is the truth: its quaternion, position, velocity (in the base frame)
            r[:, 0:4], r[:, 4:7] = r[:, 16:20], r[:, 13:16]
            q = r[:, 16:20] * np.array([1.0, -1.0, -1.0, -1.0])  # the inverse rotation
            r[:, 7:10] = rotate(q, r[:, 20:23])
        q_est, p_est, v_body, h_est, c = r[:, 0:4], r[:, 4:7], r[:, 7:10], r[:, 10], r[:, 11:13]
        p_true, q_true, v_true = r[:, 13:16], r[:, 16:20], r[:, 20:23]
        out = {}
        for j, name in enumerate(("roll", "pitch", "yaw")):
            out[f"est_{name}_rad"], out[f"true_{name}_rad"] = rpy(q_est)[:, j], rpy(q_true)[:, j]
        v_est = rotate(q_est, v_body)
        for j, a in enumerate("xyz"):
            out[f"est_v{a}_mps"], out[f"true_v{a}_mps"] = v_est[:, j], v_true[:, j]
        ground_est = np.asarray(ground_height(p_est[:, 0], p_est[:, 1]), dtype=float)
        out["est_height_m"] = np.where(np.isnan(h_est), p_est[:, 2] - ground_est, h_est)
        out["true_height_m"] = p_true[:, 2] - np.asarray(ground_height(p_true[:, 0], p_true[:, 1]), dtype=float)
        out["contact_prop_1"], out["contact_prop_2"] = c[:, 0], c[:, 1]
        return out

    def fill_contact(self, cols: dict, contact_true=("contact_true_1", "contact_true_2")) -> None:
        """An estimator without a proprioceptive contact (the ideal one): its ``contact_prop_*`` columns
        are MuJoCo's contact (its estimate is the truth), never NaN; ``estimation_error`` still scores
        it ``None`` (``proprioceptive=False``)."""
        for i, name in enumerate(contact_true):
            col = cols[f"contact_prop_{i + 1}"]
            if np.isnan(col).all():
                cols[f"contact_prop_{i + 1}"] = np.asarray(cols[name], dtype=float)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def estimation_error(log: dict, contact_true=("contact_true_1", "contact_true_2"), proprioceptive: bool = True) -> dict:
    """``metrics.json``'s ``estimation_error`` from a log's :data:`COLUMNS` and its contact truth.

    ``orientation_rms_deg``: the RMS over the periods of ``sqrt(d_roll^2 + d_pitch^2 + d_yaw^2)``
    (each error wrapped to [-pi, pi); for small errors the angle of the attitude error, yaw's drift
    included); ``velocity_rms_mps``: the RMS of the world velocity error's
    norm; ``height_rms_m``: of the base height's; ``contact_accuracy``: the fraction of wheel-periods
    where the proprioceptive contact agrees with MuJoCo's (``None`` for an estimator without one:
    ``proprioceptive`` False, or its columns NaN)."""
    n = len(log["est_roll_rad"])
    if n == 0:
        return {k: None for k in ERROR_KEYS}
    dphi2 = sum(_wrap(log[f"est_{a}_rad"] - log[f"true_{a}_rad"]) ** 2 for a in ("roll", "pitch", "yaw"))
    dv2 = sum((log[f"est_v{a}_mps"] - log[f"true_v{a}_mps"]) ** 2 for a in "xyz")
    dh = log["est_height_m"] - log["true_height_m"]
    est_c = np.stack([log["contact_prop_1"], log["contact_prop_2"]])
    if not proprioceptive or np.isnan(est_c).all():
        accuracy = None
    else:
        true_c = np.stack([np.asarray(log[c], dtype=float) for c in contact_true])
        accuracy = float(np.mean((est_c > 0.5) == (true_c > 0.5)))
    return {"orientation_rms_deg": math.degrees(math.sqrt(float(np.mean(dphi2)))),
            "velocity_rms_mps": math.sqrt(float(np.mean(dv2))), "height_rms_m": math.sqrt(float(np.mean(dh**2))),
            "contact_accuracy": accuracy}  # fmt: skip
