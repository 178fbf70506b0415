"""The base's position, velocity and the ground height under it: a linear Kalman filter
(docs/ESTIMATION.md).

State ``x = (p, v, g_1, g_2)``: the base's position and velocity in the world frame and the height
of the ground under each wheel (8 states; a one-wheel panel raises one wheel's ground only).  The
process is the IMU's acceleration in the world frame,
``a = R f + g_vec`` (``f`` the specific force), integrated over the step; its noise is white
acceleration noise of density ``accel_noise`` (m/s^2 per sqrt(Hz)), so a step adds
``q [[dt^3/3, dt^2/2], [dt^2/2, dt]]`` per axis (``q = accel_noise^2``), plus a random walk of the
ground heights.  Measurements (:meth:`update`) are linear rows ``H x = y``: the wheel odometry's base
velocity, the legs' height of the base above the contact, and, with a map, the ground height there.
Updates use the Joseph form, so the covariance stays symmetric positive definite.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InvalidInputError
from . import kernels as K

MAX_SKIPPED = K.MAX_SKIPPED  # gated updates skipped in a row before one is taken anyway
N_STATES = 8  # p (3), v (3), the ground height under each wheel (2)


class LinearKF:
    """The filter (module docstring).  ``accel_noise``: m/s^2/sqrt(Hz); ``ground_walk``: the ground
    heights' random walk, m/sqrt(s); ``position_walk``: the position's, m/sqrt(s) (keeps ``p``'s
    horizontal variance, unobservable, growing at a known rate)."""

    def __init__(self, accel_noise: float = 0.1, ground_walk: float = 0.05, position_walk: float = 1e-3):
        for name, val in (("accel_noise", accel_noise), ("ground_walk", ground_walk), ("position_walk", position_walk)):
            if not (math.isfinite(val) and val >= 0.0):
                raise InvalidInputError(f"Kalman filter: {name} = {val!r} must be a finite number >= 0")
        self.accel_noise, self.ground_walk = float(accel_noise), float(ground_walk)
        self.position_walk = float(position_walk)
        self.x = np.zeros(N_STATES)
        self.P = np.eye(N_STATES)
        self._skipped = np.zeros(1, dtype=np.int64)  # gated updates skipped in a row (update's gate)
        self.work = np.zeros((10, N_STATES, N_STATES))  # the update's work arrays (kernels.kf_update, filter_correct)

    @property
    def skipped(self) -> int:
        return int(self._skipped[0])

    def reset(self, x: np.ndarray, P_diag: np.ndarray) -> None:
        self.x[:] = x
        self.P[:] = np.diag(P_diag)

    def predict(self, accel_world: np.ndarray, dt: float) -> None:
        """The state and covariance ``dt`` seconds on, under the world acceleration ``accel_world``
        (:func:`lwhr_qp.estimation.kernels.kf_predict`, in place)."""
        a = np.ascontiguousarray(accel_world, dtype=float)
        K.kf_predict(self.x, self.P, a, float(dt), self.accel_noise**2, self.position_walk**2, self.ground_walk**2)

    def update(self, H: np.ndarray, y: np.ndarray, R: np.ndarray, gate: float = 0.0) -> bool:
        """The measurement ``y = H x + e``, ``e ~ N(0, R)`` (at most 4 rows).  ``gate`` > 0: skipped
        (returns False) while the innovation's squared Mahalanobis norm exceeds it, unless it was skipped
        for :data:`MAX_SKIPPED` consecutive calls (a diverged estimate must not lock itself out)
        (:func:`lwhr_qp.estimation.kernels.kf_update`, in place)."""
        H = np.ascontiguousarray(np.atleast_2d(H), dtype=float)
        y = np.ascontiguousarray(np.atleast_1d(y), dtype=float)
        R = np.ascontiguousarray(np.atleast_2d(R), dtype=float)
        if H.shape[0] > 4 or H.shape[1] != N_STATES or y.shape != (H.shape[0],) or R.shape != (H.shape[0],) * 2:
            raise InvalidInputError(f"Kalman filter: H {H.shape}, y {y.shape}, R {R.shape}: expected m x "
                                    f"{N_STATES}, m and m x m with m <= 4")  # fmt: skip
        return bool(K.kf_update(self.x, self.P, self._skipped, H, y, R, float(gate), self.work))
