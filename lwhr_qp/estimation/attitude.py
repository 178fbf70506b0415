"""The base's attitude from the IMU: a Mahony filter with gyro-bias estimation (docs/ESTIMATION.md).

The gyro's rate, less the estimated bias, is integrated on the unit quaternion; the accelerometer's
specific force, where its magnitude is near ``g`` (the base is then not accelerating much), gives the
direction of "up" in the base frame, and the cross product of the measured and the estimated "up"
corrects the rate proportionally (``kp``) and feeds the bias integrator (``ki``).  Yaw is not
observable from gravity: it follows the gyro only.

Conventions: the quaternion ``(w, x, y, z)`` rotates base vectors into the world frame; the gyro
(rad/s) and the specific force (m/s^2) are in the base (IMU) frame.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InvalidInputError
from ..params import GRAVITY_MPS2
from . import kernels as K


def quat_to_matrix(w: float, x: float, y: float, z: float) -> np.ndarray:
    """The rotation matrix (base to world) of the unit quaternion ``(w, x, y, z)``
    (:func:`lwhr_qp.estimation.kernels.quat_rotation`)."""
    R = np.empty((3, 3))
    K.quat_rotation(np.array([w, x, y, z], dtype=float), R)
    return R


def quat_from_gravity(accel: np.ndarray, yaw: float = 0.0) -> np.ndarray:
    """The attitude ``(w, x, y, z)`` whose "up", seen in the base frame, is the specific force
    ``accel`` (a base at rest), with the given yaw (ZYX Euler: roll and pitch from ``accel``)."""
    ax, ay, az = (float(a) for a in accel)
    roll, pitch = math.atan2(ay, az), math.atan2(-ax, math.hypot(ay, az))
    cr, sr, cp, sp = math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])  # fmt: skip


class MahonyFilter:
    """The attitude filter (module docstring).

    ``kp`` (1/s): the accelerometer's correction gain (its time constant is ``1/kp``); ``ki`` (1/s^2):
    the bias integrator's; ``accel_band``: the accelerometer corrects fully when ``| |f| - g |`` is 0
    and not at all beyond ``accel_band * g`` (linearly between)."""

    def __init__(self, kp: float = 1.0, ki: float = 0.05, accel_band: float = 0.25):
        for name, val in (("kp", kp), ("ki", ki), ("accel_band", accel_band)):
            if not (math.isfinite(val) and val >= 0.0):
                raise InvalidInputError(f"attitude filter: {name} = {val!r} must be a finite number >= 0")
        self.kp, self.ki, self.accel_band = float(kp), float(ki), float(accel_band)
        self.quat = np.array([1.0, 0.0, 0.0, 0.0])
        self.bias = np.zeros(3)
        self.rate = np.zeros(3)  # the last update's bias-corrected angular velocity (base frame, rad/s)

    def reset(self, quat: np.ndarray, bias: np.ndarray | None = None) -> None:
        q = np.asarray(quat, dtype=float)
        self.quat[:] = q / np.linalg.norm(q)
        self.bias[:] = 0.0 if bias is None else np.asarray(bias, dtype=float)

    def rotation(self) -> np.ndarray:
        """The current base-to-world rotation matrix."""
        return quat_to_matrix(*self.quat.tolist())

    def update(self, gyro: np.ndarray, accel: np.ndarray, dt: float) -> np.ndarray:
        """One step of ``dt`` seconds with a gyro and an accelerometer sample; returns the quaternion
        (the step: :func:`lwhr_qp.estimation.kernels.mahony_step`)."""
        gyro, accel = np.ascontiguousarray(gyro, dtype=float), np.ascontiguousarray(accel, dtype=float)
        K.mahony_step(self.quat, self.bias, self.rate, gyro, accel, float(dt), self.kp, self.ki, self.accel_band,
                      GRAVITY_MPS2)  # fmt: skip
        return self.quat
