"""The simulated robot: MuJoCo's scene of one course, its sensors and its actuators.

This is the robot side of one control period (docs/ARCHITECTURE.md)::

    measurements = robot.sense()               # here
    state = estimator.update(measurements)     # lwhr_qp.estimation
    command = controller.step(state, terrain)  # lwhr_qp.control.balance
    robot.actuate(command)                     # here

:class:`MujocoRobot` owns ``MjModel``/``MjData``: the spawn at home, the ideal sensors (MuJoCo's
``qpos``/``qvel`` copied into the measurement buffers), the actuators (the command into
``d.ctrl``, the course's pushes, ``mj_step`` at the scene's step), and the ground truth the runner
scores with: the measured GRFs, the wheels' contact truth, the robot bodies touching the ground,
the base's tilt and height.  Nothing of it reaches the controller except through ``sense``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from .. import params as P
from ..control.stages import jit as J
from ..errors import InvalidInputError
from . import checks as CK
from .mj_contacts import scan_once

MUJOCO_STEP_S = 0.001  # the MuJoCo step of every scene (models/lwhr/lwhr.xml, <option timestep>)
# MuJoCo warnings that mean the integration blew up (MuJoCo resets the state after BADQACC)
UNSTABLE_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                     mujoco.mjtWarning.mjWARN_BADQACC)  # fmt: skip
_UNSTABLE_IDX = np.array([int(w) for w in UNSTABLE_WARNINGS], dtype=np.int64)


@dataclass
class Measurements:
    """What the robot's sensors report at one control period (docs/REALISM.md).

    ``t``: the time (s) the controller receives them (a realistic run's signals are the sensor
    latency older, docs/REALISM.md).  ``qpos``, ``qvel``: MuJoCo's generalized position and velocity (free
    joint, then the 8 hinges in the scene's order): the ideal sensors' only output; a realistic run
    fills them with the exact state as delayed by the sensor latency while its estimator is the ideal
    one, else ``None``.  The sensors' signals (``None`` with the ideal sensors): ``gyro`` (3,) rad/s
    and ``accel`` (3,) m/s^2 specific force, in the base (IMU) frame; ``joint_pos`` (8,) rad and
    ``joint_vel`` (8,) rad/s in ``params.JOINT_NAMES`` order, the wheels' encoders included;
    ``joint_torque`` (8,) N m, the measured motor torque.  The truth, for logging and scoring only
    (never read by an estimator): ``truth_quat`` (4,) the base orientation w, x, y, z, and
    ``truth_qpos``, ``truth_qvel``, MuJoCo's state now (undelayed)."""

    t: float
    qpos: np.ndarray | None
    qvel: np.ndarray | None
    gyro: np.ndarray | None = None
    accel: np.ndarray | None = None
    joint_pos: np.ndarray | None = None
    joint_vel: np.ndarray | None = None
    joint_torque: np.ndarray | None = None
    truth_quat: np.ndarray | None = None
    truth_qpos: np.ndarray | None = None
    truth_qvel: np.ndarray | None = None

    @classmethod
    def ideal(cls, nq: int, nv: int) -> Measurements:
        """The ideal sensors' buffers: the truth fields are the same arrays as ``qpos``/``qvel``."""
        qpos, qvel = np.zeros(nq), np.zeros(nv)
        return cls(0.0, qpos, qvel, truth_quat=qpos[3:7], truth_qpos=qpos, truth_qvel=qvel)


class MujocoRobot:
    """One course's MuJoCo scene with the robot spawned at home (module docstring).

    ``course``: a :class:`lwhr_qp.terrain.Course` already on the robot's wheel tracks;
    ``mjcf_path``: the robot's MJCF (``None``: the paper's robot); ``control_dt_s``: the control
    period (a multiple of the scene's step, checked by :func:`lwhr_qp.sim.check_control_period`)."""

    def __init__(self, course, mjcf_path=None, control_dt_s: float = 1e-3, model=None):
        m = course.build_model(mjcf_path) if model is None else model
        if m.opt.timestep != MUJOCO_STEP_S:  # check_control_period's premise
            raise InvalidInputError(f"the scene's MuJoCo step {m.opt.timestep} s is not {MUJOCO_STEP_S} s")
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_SENSOR)  # the ideal sensors read qpos/qvel
        self.m, self.d, self.course = m, mujoco.MjData(m), course
        self.substeps = max(1, int(round(control_dt_s / m.opt.timestep)))
        self.dt = self.substeps * m.opt.timestep
        self.wheel_geoms = (m.geom("right_wheel_collision").id, m.geom("left_wheel_collision").id)
        self.touchers = ground_touchers(m, (m.body("right_wheel").id, m.body("left_wheel").id))
        self.base_id = m.body("base").id
        self.joint_order = self._joint_order()
        d = self.d  # views into d fetched once (each attribute access builds a new array object)
        self._views = (d.warning.number, d.qpos, d.qvel)
        self._ctrl, self._R_base = d.ctrl, d.xmat[self.base_id].reshape(3, 3)
        self._ground = course.terrain_map().spans  # the course's own (the truth), for the fall check's height
        self._fall = np.full(3, np.nan)  # roll, pitch (deg) and base height (m) after the last check
        self._check = None  # checks.after_step's entry point, bound on the first check
        self.measurements = Measurements.ideal(m.nq, m.nv)
        self.grf_measured = np.zeros((2, 3))  # the last actuate's MuJoCo GRFs, world frame

    def _joint_order(self) -> list[int]:
        """The log's joint columns: each of ``params.JOINT_NAMES``' index among the scene's hinges."""
        m = self.m
        order = [int(m.jnt_qposadr[m.joint(n).id]) - 7 for n in P.JOINT_NAMES]
        if sorted(order) != list(range(8)) or any(m.jnt_dofadr[m.joint(n).id] - 6 != i
                                                  for n, i in zip(P.JOINT_NAMES, order)):  # fmt: skip
            raise InvalidInputError("the MuJoCo model's joints are not the free joint then the 8 hinges")
        return order

    # ------------------------------------------------------------------ spawn
    def reset_home(self) -> None:
        """The home keyframe, on the ground under the origin (the course's height there)."""
        m, d = self.m, self.d
        mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
        d.qpos[2] += self.course.height(0.0, 0.0)
        mujoco.mj_forward(m, d)

    def lift(self, height_m: float, wheel_speed_radps: float) -> None:
        """Raise the home posture by ``height_m`` and spin both wheels at ``wheel_speed_radps``."""
        m, d = self.m, self.d
        if height_m or wheel_speed_radps:
            d.qpos[2] += height_m
            for side in P.SIDES:
                d.qvel[m.jnt_dofadr[m.joint(f"{side}_wheel").id]] = wheel_speed_radps
            mujoco.mj_forward(m, d)

    # ------------------------------------------------------------------ the control period
    def sense(self) -> Measurements:
        """The ideal sensors: MuJoCo's ``qpos``, ``qvel`` and time, copied into the measurement buffers."""
        meas, (_, qpos, qvel) = self.measurements, self._views
        np.copyto(meas.qpos, qpos)
        np.copyto(meas.qvel, qvel)
        meas.t = self.d.time
        return meas

    def actuate(self, tau: np.ndarray) -> str:
        """Apply ``tau`` (N m, actuator order) and the course's pushes for one control period.

        Returns '' or, for a non-finite command (never applied), why it is no simulation input;
        :meth:`check` then says whether the state after ``mj_step`` is still valid."""
        d, ctrl = self.d, self._ctrl
        t = d.time
        ctrl[:] = tau
        if self.course.pushes:
            d.xfrc_applied[self.base_id, :3] = push_force(self.course, t)
        # NaN or inf in a torque makes the sum so (the torques are clipped to the motor limits: a finite
        # command sums finite); such a command never reaches MuJoCo, which would zero it and go on
        if not math.isfinite(sum(ctrl.tolist())):
            return bad_torques(ctrl)
        for _ in range(self.substeps):
            mujoco.mj_step(self.m, d)
        return ""

    def check(self, t_before: float) -> str:
        """Why the simulation is no longer valid after the period begun at ``t_before`` ('' while it is);
        while it is, also the fall check's terms (:meth:`fall_terms`), in one compiled call
        (:func:`lwhr_qp.plant.checks.after_step`)."""
        counts, qpos, qvel = self._views
        a = (counts, _UNSTABLE_IDX, qpos, qvel, self._R_base, self._ground, self._fall)
        if self._check is None:
            self._check = J.entry(CK.after_step, *a) if J.ensure() else CK.after_step
        return _why(self._check(*a), self.d, t_before)

    def fall_terms(self) -> tuple[float, float, float]:
        """The base's roll and pitch (deg) and its height above the ground under it (m), as the last
        :meth:`check` that found the state valid measured them."""
        roll, pitch, height = self._fall.tolist()
        return roll, pitch, height

    # ------------------------------------------------------------------ ground truth (scoring only)
    def scan_contacts(self) -> tuple[tuple[bool, bool], int]:
        """The measured GRFs into :attr:`grf_measured`; returns the contact truth and the first
        non-wheel robot body touching the ground (:func:`scan_contacts`)."""
        return scan_contacts(self.m, self.d, self.wheel_geoms, self.grf_measured, self.touchers)

    def tilt_deg(self) -> tuple[float, float]:
        """The base's roll and pitch (deg)."""
        return tilt_deg(self._R_base)

    def base_height_m(self) -> float:
        """The base's height above the ground under it (m)."""
        bx, by, bz = self._views[1][0:3].tolist()
        return bz - self.course.height(bx, by)


def push_force(course, t: float) -> np.ndarray:
    """The sum of the course's pushes acting at time ``t`` (N, world frame)."""
    f = np.zeros(3)
    for p in course.pushes:
        if p.t <= t < p.t + p.duration:
            f += p.force
    return f


def unstable(m, d, t_before: float, views=None) -> str:
    """Why the state is no longer a valid simulation ('' if it is): :func:`lwhr_qp.plant.checks.invalid`.

    ``views``: ``(d.warning.number, d.qpos, d.qvel)`` fetched once (views into ``d``; each attribute
    access builds a new array object).
    """
    counts, qpos, qvel = views if views is not None else (d.warning.number, d.qpos, d.qvel)
    return _why(CK.invalid(counts, _UNSTABLE_IDX, qpos, qvel), d, t_before)


def _why(code: int, d, t_before: float) -> str:
    """The message of :func:`lwhr_qp.plant.checks.invalid`'s ``code``, the time going back checked between
    the warnings and the finite test."""
    if code > 0:
        return f"MuJoCo warning {mujoco.mjtWarning(code - 1).name} (the simulation blew up and MuJoCo reset it)"
    if d.time < t_before:
        return f"simulation time went back from {t_before:.4f} s to {d.time:.4f} s (MuJoCo reset the state)"
    if code == CK.NON_FINITE:
        return "non-finite qpos/qvel"
    return ""


def bad_torques(tau: np.ndarray) -> str:
    """Why a torque command is not a simulation input (it holds NaN or inf): the joints named."""
    bad = [n for n, x in zip(P.JOINT_NAMES, tau.tolist()) if not math.isfinite(x)]
    return f"non-finite torque command on {len(bad)} of {len(tau)} joints ({', '.join(bad[:2])}, ...), not applied"


def wheel_grfs_measured(m, d, wheel_geoms: tuple[int, int], out: np.ndarray | None = None) -> np.ndarray:
    """GRFs on each wheel from MuJoCo's contact solver (``mj_contactForce``), world frame, (2, 3).

    ``out``: a (2, 3) array to write into and return.
    """
    if out is None:
        out = np.zeros((2, 3))
    scan_contacts(m, d, wheel_geoms, out)
    return out


def wheel_contacts_true(m, d, wheel_geoms: tuple[int, int]) -> tuple[bool, bool]:
    """Ground truth for the contact estimate: does MuJoCo's contact list hold a penetrating
    contact (``dist < 0``) of each wheel geom?  Scoring only; never a controller input."""
    out = [False, False]
    if d.ncon:
        g1, g2, dist = d.contact.geom1, d.contact.geom2, d.contact.dist
        for i, g in enumerate(wheel_geoms):
            out[i] = bool(np.any(((g1 == g) | (g2 == g)) & (dist < 0.0)))
    return out[0], out[1]


def scan_contacts(m, d, wheel_geoms: tuple[int, int], out: np.ndarray, ground_toucher=None):
    """One pass over MuJoCo's contacts: the measured GRFs into ``out`` (:func:`wheel_grfs_measured`),
    and ``(truth, body)``: :func:`wheel_contacts_true`, and the first robot body other than a
    wheel that touches the world (``ground_toucher[geom1][geom2]``, a body id or 0; -1: not checked).
    The pass is :func:`lwhr_qp.plant.mj_contacts.contact_pass`; the runner calls it through a
    :class:`~lwhr_qp.plant.mj_contacts.ContactScan` that writes into the log row.
    """
    return scan_once(m, d, wheel_geoms, out, ground_toucher)


def ground_touchers(m, wheel_body_ids) -> list[list[int]]:
    """``[g1][g2]``: the robot body (other than a wheel) that a contact of geoms g1, g2 puts on the
    world (body 0), else 0 -- the fall check's table, built once per model."""
    body = m.geom_bodyid.tolist()
    table = []
    for b1 in body:
        row = []
        for b2 in body:
            other = b2 if b1 == 0 else b1 if b2 == 0 else -1  # the robot body touching the world
            row.append(other if other > 0 and other not in wheel_body_ids else 0)
        table.append(row)
    return table


def tilt_deg(R: np.ndarray) -> tuple[float, float]:
    """Roll and pitch (deg) of ``R``: the first two ZYX Euler angles (:func:`lwhr_qp.plant.checks.roll_pitch_deg`)."""
    roll, pitch = CK.roll_pitch_deg(np.asarray(R, dtype=float))
    return float(roll), float(pitch)
