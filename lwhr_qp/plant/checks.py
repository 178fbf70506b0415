"""The runner's checks after each control period, on MuJoCo's state: is the simulation still valid,
and the fall check's terms (the base's roll, pitch and height above the ground under it).

Each is a stage (:func:`lwhr_qp.control.stages.jit.stage`): a plain Python function until the
stages load, then a ``numba.njit`` kernel; :meth:`lwhr_qp.plant.mujoco_robot.MujocoRobot.check` runs
:func:`after_step` once per period (one call from Python for what was three), and the readable
callers (:func:`lwhr_qp.plant.mujoco_robot.unstable`, ``tilt_deg``) call the same functions.
Ground truth for scoring only: nothing here reaches the controller.
"""

from __future__ import annotations

import math

from ..control.stages import jit as J
from ..control.stages import terrain as T
from ..control.stages.jit import stage

J.register_file(__file__)  # compiled with the stages: an edit recompiles them

NON_FINITE = -1  # invalid's code: a NaN or an inf in qpos or qvel


@stage
def invalid(counts, unstable_idx, qpos, qvel):
    """0 while the state is a valid simulation; ``w + 1`` for the first warning ``w`` of ``unstable_idx``
    whose count in ``counts`` (``d.warning.number``) is nonzero; :data:`NON_FINITE` where ``qpos`` or
    ``qvel`` holds a NaN or an inf (their sum is then not finite)."""
    for i in range(unstable_idx.shape[0]):
        if counts[unstable_idx[i]] != 0:
            return unstable_idx[i] + 1
    s = 0.0
    for i in range(qpos.shape[0]):
        s += qpos[i]
    for i in range(qvel.shape[0]):
        s += qvel[i]
    return 0 if math.isfinite(s) else NON_FINITE


@stage
def roll_pitch_deg(R):
    """Roll and pitch (deg) of the rotation ``R`` (3, 3): its first two ZYX Euler angles."""
    roll = math.degrees(math.atan2(R[2, 1], R[2, 2]))
    return roll, math.degrees(math.asin(max(-1.0, min(1.0, -R[2, 0]))))


@stage
def after_step(counts, unstable_idx, qpos, qvel, R, spans, out):
    """:func:`invalid`'s code; where it is 0 also ``out`` = the base's roll and pitch (deg, of its
    rotation ``R``) and its height above the ground under it (m: ``qpos[2]`` less the course's height
    at ``qpos[0:2]``, :func:`lwhr_qp.control.stages.terrain.height` on the course's ``spans``)."""
    code = invalid(counts, unstable_idx, qpos, qvel)
    if code == 0:
        out[0], out[1] = roll_pitch_deg(R)
        out[2] = qpos[2] - T.height(spans, qpos[0], qpos[1])
    return code
