"""Pinocchio model of the LWHR, the MuJoCo <-> Pinocchio state bridge, and contact geometry.

Conventions
-----------
* Pinocchio coordinates ``(q, v)`` are used for all dynamics.  ``q`` has 17 entries
  (free flyer 7 = xyz + quaternion xyzw, hip/knee 1 each, each continuous wheel 2 =
  cos, sin); ``v`` has 14 (base linear and angular velocity *in the base frame*, then
  one rate per joint).  Pinocchio orders the legs as its URDF parser meets them
  (left first for our file), so every mapping goes through joint *names*.
* MuJoCo coordinates ``(qpos, qvel)``: free joint xyz + quaternion wxyz, linear
  velocity *in the world frame*, angular velocity in the base frame.
* Leg index 0 is the right leg (the paper's leg 1, y < 0), index 1 the left leg.
* ``JOINT_NAMES`` (a fixed, public order) is the order of torques and actuators.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from .. import params as P
from ..errors import DegenerateGeometryError, InvalidInputError
from ..resources import models_dir
from ..robot import Robot, load_robot, robot_model_dir
from .stages import jit as J
from .stages import state as S
from .stages import task as TK

MODEL_DIR = models_dir() / "lwhr"
URDF_PATH = MODEL_DIR / "lwhr.urdf"
MJCF_PATH = MODEL_DIR / "lwhr.xml"
SCENE_PATH = MODEL_DIR / "scene.xml"  # the robot on flat ground (friction 1), with the ``home`` keyframe


def home_qpos(base_xy: tuple[float, float] = (0.0, 0.0), robot=None) -> np.ndarray:
    """The ``home`` keyframe (the posture every run starts from) as a MuJoCo ``qpos`` (15,).

    Base position (m; its height puts both wheels on flat ground at z = 0), base quaternion
    (w, x, y, z), then the joint angles (rad) in ``JOINT_NAMES`` order.  ``robot``: a robot name,
    file or :class:`lwhr_qp.robot.Robot` (default: the paper's, ``models/robots/lwhr.toml``).
    """
    rb = P.ROBOT if robot is None else load_robot(robot)
    return np.array([base_xy[0], base_xy[1], rb.home_base_height, 1, 0, 0, 0] + list(rb.home_leg_q) * 2, float)


_PARALLEL = "wheel axis is parallel to the terrain normal: no rim contact point"


def terrain_normal(theta_g: float) -> np.ndarray:
    """Unit terrain normal in the world frame for a slope rising at ``theta_g`` (rad) along +x."""
    return np.array([-math.sin(theta_g), 0.0, math.cos(theta_g)])


@dataclass
class RobotState:
    """Kinematic and dynamic quantities at one instant; computed by :meth:`LwhrModel.state`.

    Its existence promises that Pinocchio's forward kinematics, CRBA and nonlinear
    effects have run for ``(q, v)``.  Jacobians are 3x14 maps of Pinocchio's ``v``.
    """

    q: np.ndarray
    v: np.ndarray
    mass_kg: float
    base_position_in_world: np.ndarray
    base_rotation: np.ndarray  # R_B, base frame -> world
    base_angular_velocity_in_world: np.ndarray
    com_in_world: np.ndarray
    com_velocity_in_world: np.ndarray
    J_com: np.ndarray  # (3, 14)
    M: np.ndarray  # (14, 14), symmetric
    nle: np.ndarray | None  # (14,), or None when state() was asked to skip it
    wheel_centre_in_world: np.ndarray  # (2, 3)
    wheel_axis_in_world: np.ndarray  # (2, 3)
    contact_in_world: np.ndarray  # (2, 3) geometric contact points (eq. 5, Table I last row)
    contact_normal_in_world: np.ndarray  # (2, 3)
    J_contact_material: np.ndarray  # (2, 3, 14) wheel material point at the contact
    J_contact_geometric: np.ndarray  # (2, 3, 14) geometric contact point (wheel column zero)
    # (15, 14): J_com, J_contact_material, J_contact_geometric stacked, when those three are views into it
    jacobians: np.ndarray | None = None

    @property
    def M_bb(self) -> np.ndarray:
        return self.M[:6, :6]

    @property
    def M_bq(self) -> np.ndarray:
        return self.M[:6, 6:]

    @property
    def M_qq(self) -> np.ndarray:
        return self.M[6:, 6:]

    @property
    def contact_relative_to_com(self) -> np.ndarray:
        """``p_i = p_GCi`` of eq. (13), shape (2, 3) (:func:`lwhr_qp.control.stages.task.relative_to_com`)."""
        out = np.empty((2, 3))
        contacts = np.ascontiguousarray(self.contact_in_world, dtype=float).reshape(6)
        TK.relative_to_com(np.ascontiguousarray(self.com_in_world, dtype=float), contacts, out.reshape(6))
        return out


class LwhrModel:
    """The Pinocchio model plus the name-based maps to MuJoCo and to the fixed joint order."""

    def __init__(self, urdf_path: Path | str = URDF_PATH, robot: str | Path | Robot | None = None):
        """``robot``: a shipped robot's name, a robot file or a :class:`~lwhr_qp.robot.Robot` (default: the
        paper's, ``models/robots/lwhr.toml``); its URDF and MJCF are generated (:func:`robot_model_dir`)
        unless ``urdf_path`` names one."""
        self.robot = P.ROBOT if robot is None else load_robot(robot)
        model_dir = MODEL_DIR if robot is None else robot_model_dir(self.robot)
        if Path(urdf_path) == URDF_PATH:
            urdf_path = model_dir / "lwhr.urdf"
        self.mjcf_path = model_dir / "lwhr.xml"  # the robot's MJCF (Course.build_spec places it on a course)
        self.model = pin.buildModelFromUrdf(str(urdf_path), pin.JointModelFreeFlyer())
        self.model.gravity.linear = np.array([0.0, 0.0, -P.GRAVITY_MPS2])
        self.data = self.model.createData()
        self.nv = self.model.nv
        self.nq = self.model.nq
        missing = [n for n in P.JOINT_NAMES if not self.model.existJointName(n)]
        if missing:
            raise InvalidInputError(f"{urdf_path}: joints {missing} not found")
        self.joint_id = {n: self.model.getJointId(n) for n in P.JOINT_NAMES}
        # Index of each fixed-order joint in Pinocchio's v (and q).
        self.v_index = np.array([self.model.joints[self.joint_id[n]].idx_v for n in P.JOINT_NAMES])
        self.q_index = np.array([self.model.joints[self.joint_id[n]].idx_q for n in P.JOINT_NAMES])
        self.q_nq = np.array([self.model.joints[self.joint_id[n]].nq for n in P.JOINT_NAMES])
        self.wheel_joint_id = [self.joint_id[f"{s}_wheel"] for s in P.SIDES]
        self.wheel_v_index = [self.model.joints[j].idx_v for j in self.wheel_joint_id]
        # index arrays for the vectorised bridge
        rev = [k for k in range(8) if self.q_nq[k] == 1]
        cont = [k for k in range(8) if self.q_nq[k] == 2]
        self._cont_mj = np.array(cont) + 7  # qpos index of each continuous wheel's angle
        self._cont_mj_list = self._cont_mj.tolist()
        # mj_to_pin's gathers: q[j] = src[_q_src[j]] with src = qpos, cos(wheel angles), sin(wheel angles)
        q_src = [0, 1, 2, 4, 5, 6, 3] + [0] * (self.nq - 7)
        for k in rev:
            q_src[self.q_index[k]] = 7 + k
        for j, k in enumerate(cont):
            q_src[self.q_index[k]] = 15 + j
            q_src[self.q_index[k] + 1] = 15 + len(cont) + j
        self._q_src = q_src
        v_src = list(range(6)) + [0] * (self.nv - 6)  # v[j] = vel[_v_src[j]]
        for k in range(8):
            v_src[self.v_index[k]] = 6 + k
        self._v_src = v_src
        self._bridge_idx = np.array([*q_src, *v_src, *self._cont_mj_list], dtype=np.int64)  # stages.state.bridge
        self.mass_kg = float(sum(inertia.mass for inertia in self.model.inertias))
        self.torque_limit = np.array([self.robot.torque_limit_nm[n.split("_", 1)[1]] for n in P.JOINT_NAMES])
        self._radius = self.robot.R
        # views into self.data that every Pinocchio call below updates in place (fetched once:
        # each element access through the bindings costs about a microsecond)
        self._oMb = self.data.oMi[1]
        self._oMw = [self.data.oMi[j] for j in self.wheel_joint_id]
        self._com0 = self.data.com[0]
        self._vcom0 = self.data.vcom[0]
        self._M, self._Jcom = self.data.M, self.data.Jcom
        self._oMb_t, self._oMb_R = self._oMb.translation, self._oMb.rotation
        self._wheel_t = [p.translation for p in self._oMw]
        self._wheel_R = [p.rotation for p in self._oMw]
        self._J = self.data.J  # (6, nv) world frame, every joint's column
        # per wheel, 1 on the columns of v whose joints support that wheel, else 0 (its contact Jacobian's columns)
        self._supporting_cols = np.zeros((2, self.nv), dtype=np.int64)
        for i, jid in enumerate(self.wheel_joint_id):
            for j in list(self.model.supports[jid])[1:]:
                jm = self.model.joints[j]
                self._supporting_cols[i, jm.idx_v : jm.idx_v + jm.nv] = 1

    # ------------------------------------------------------------------ bridge
    def mj_to_pin(
        self, qpos: np.ndarray, qvel: np.ndarray, out: tuple[np.ndarray, np.ndarray] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo ``(qpos, qvel)`` in the fixed joint order -> Pinocchio ``(q, v)``.

        ``out``: arrays ``(q, v)`` of shapes (17,) and (14,) to write into and return.
        """
        if type(qpos) is not np.ndarray or qpos.dtype != np.float64:
            qpos = np.asarray(qpos, dtype=float)
        if type(qvel) is not np.ndarray or qvel.dtype != np.float64:
            qvel = np.asarray(qvel, dtype=float)
        if qpos.shape != (15,) or qvel.shape != (14,):
            raise InvalidInputError(f"expected qpos (15,), qvel (14,); got {qpos.shape}, {qvel.shape}")
        q, v = (np.empty(self.nq), np.empty(self.nv)) if out is None else out
        w, x, y, z = qpos[3:7].tolist()
        if w * w + x * x + y * y + z * z == 0.0:  # NaN passes on: a diverged run is reported as unstable downstream
            raise InvalidInputError(f"qpos[3:7] = {[w, x, y, z]}: the base quaternion (w, x, y, z) must not be zero")
        S.bridge(qpos, qvel, q, v, self._bridge_idx)
        return q, v

    def pin_to_mj(
        self, q: np.ndarray, v: np.ndarray, qpos_reference: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pinocchio ``(q, v)`` -> MuJoCo ``(qpos, qvel)``.

        A continuous wheel's angle is only known modulo 2 pi in Pinocchio; with
        ``qpos_reference`` it is unwrapped to the branch nearest the reference.
        """
        qpos = np.zeros(15)
        qvel = np.zeros(14)
        qpos[0:3] = q[0:3]
        x, y, z, w = q[3:7]
        qpos[3:7] = (w, x, y, z)
        R = pin.Quaternion(w, x, y, z).normalized().toRotationMatrix()
        qvel[0:3] = R @ v[0:3]
        qvel[3:6] = v[3:6]
        for k in range(8):
            iq = self.q_index[k]
            if self.q_nq[k] == 2:
                angle = math.atan2(q[iq + 1], q[iq])
                if qpos_reference is not None:
                    ref = qpos_reference[7 + k]
                    angle += 2.0 * math.pi * round((ref - angle) / (2.0 * math.pi))
            else:
                angle = q[iq]
            qpos[7 + k] = angle
            qvel[6 + k] = v[self.v_index[k]]
        return qpos, qvel

    def torques_to_actuators(self, tau_v: np.ndarray) -> np.ndarray:
        """Joint part of a Pinocchio generalized force (14,) -> actuator order (8,)."""
        return np.asarray(tau_v)[self.v_index]

    def velocity_map_mj_to_pin(self, qpos: np.ndarray) -> np.ndarray:
        """T with ``v = T qvel``; so ``M_mj = T^T M_pin T``."""
        w, x, y, z = qpos[3:7]
        R = pin.Quaternion(w, x, y, z).normalized().toRotationMatrix()
        T = np.zeros((14, 14))
        T[0:3, 0:3] = R.T
        T[3:6, 3:6] = np.eye(3)
        for k in range(8):
            T[self.v_index[k], 6 + k] = 1.0
        return T

    def neutral_home(self, base_xy: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        """The ``home`` keyframe as a MuJoCo qpos (:func:`home_qpos`, for this model's robot)."""
        return home_qpos(base_xy, self.robot)

    def home_centroidal_inertia(self) -> np.ndarray:
        """The diagonal (3,) of the robot's centroidal inertia at the home posture (kg m^2, world axes):
        the orientation loop's (30) plant (docs/ROBOTS.md, "Gains follow the robot")."""
        q_home, v0 = self.mj_to_pin(self.neutral_home(), np.zeros(self.nv))
        pin.ccrba(self.model, self.data, q_home, v0)
        return np.diag(self.data.Ig.inertia).copy()

    # ---------------------------------------------------------------- geometry
    def contact_point(self, wheel_centre: np.ndarray, wheel_axis: np.ndarray, normal: np.ndarray) -> np.ndarray:
        """Geometric contact: the rim point below the wheel centre along the terrain normal.

        Eq. (5) and Table I's last row place the contact R from the wheel centre, in
        the wheel plane, rotated by theta_A - theta_g from the leg's last link: that is
        the direction of -n projected into the wheel plane (normal to the axis).
        """
        c, a, n = (np.asarray(x, dtype=float).reshape(3) for x in (wheel_centre, wheel_axis, normal))
        p = np.empty(3)
        if not S.contact_point(c, a, n, self._radius, p):
            raise DegenerateGeometryError(_PARALLEL)
        return p

    def _check_configuration(self, q, v) -> tuple[np.ndarray, np.ndarray]:
        """``(q, v)`` as float arrays of Pinocchio's sizes, finite, with a unit base quaternion."""
        out = []
        for name, a, n in (("q", q, self.model.nq), ("v", v, self.model.nv)):
            arr = np.asarray(a)
            if arr.dtype.kind not in "iuf" or arr.shape != (n,):
                raise InvalidInputError(f"state: {name} must be {n} real numbers (Pinocchio coordinates), "
                                        f"got shape {arr.shape} of {arr.dtype}")  # fmt: skip
            arr = arr.astype(float)
            if not np.all(np.isfinite(arr)):
                raise InvalidInputError(f"state: {name} has non-finite entries: {arr}")
            out.append(arr)
        quat = out[0][3:7]
        if abs(float(quat @ quat) - 1.0) > 1e-6:
            raise InvalidInputError(f"state: q[3:7], the base quaternion, must have unit norm, got {quat}")
        return out[0], out[1]

    def state(
        self,
        q: np.ndarray,
        v: np.ndarray,
        slopes: tuple[float, float] = (0.0, 0.0),
        with_nle: bool = True,
        out: RobotState | None = None,
    ) -> RobotState:
        """All Pinocchio quantities for one control step. ``slopes`` are theta_g per wheel (rad).

        ``with_nle=False`` skips the nonlinear effects (``nle`` is then ``None``): the paper's
        controller does not use them.  ``out``: a state returned by an earlier call, whose arrays
        are overwritten in place and which is returned (the control loop's allocation-free path);
        by default every call returns fresh arrays.

        Pinocchio runs each algorithm once: forward kinematics (placements and velocities), the
        joint Jacobians (world frame, ``data.J``), CRBA, and the CoM, its velocity and its
        Jacobian from those.  Both wheels' contact Jacobians come from ``data.J`` in one batch:
        for a point ``p`` fixed to the wheel, ``J_p = (J_lin - [p]x J_ang) S_i`` where ``J_lin``,
        ``J_ang`` are the world-frame rows and ``S_i`` keeps the columns of the joints that support
        wheel ``i`` (what ``getJointJacobian`` selects; checked against it in the tests).
        """
        model, data = self.model, self.data
        if out is None:  # a caller's (q, v); the control loop's own, with ``out``, are MuJoCo's and checked there
            q, v = self._check_configuration(q, v)
        pin.forwardKinematics(model, data, q, v)
        pin.computeJointJacobians(model, data)  # from the placements just computed
        pin.crba(model, data, q)
        pin.centerOfMass(model, data, pin.VELOCITY, False)  # from the placements and velocities above
        pin.jacobianCenterOfMass(model, data, False)  # from the joint Jacobians, into data.Jcom
        st = self._new_state() if out is None else out
        if q is not st.q:  # mj_to_pin(..., out=(st.q, st.v)) wrote them in place already
            np.copyto(st.q, q)
        if v is not st.v:
            np.copyto(st.v, v)
        ss = st._rec  # the stages' record, which the state's arrays view (_new_state)
        np.copyto(st.base_position_in_world, self._oMb_t)
        np.copyto(st.base_rotation, self._oMb_R)
        call = st._calls  # the stages on this state's own arrays (stages.jit.Entries)
        call("dynamics", S, ss, self._M, self._Jcom, self._com0, self._vcom0, self._oMb_R, st.v)
        call("wheels", S, ss, self._wheel_t[0], self._wheel_R[0], self._wheel_t[1], self._wheel_R[1])
        st._slope[:] = slopes
        if call("contacts", S, ss, self._J) != 0:
            raise DegenerateGeometryError(_PARALLEL)
        st.nle = pin.nonLinearEffects(model, data, q, v).copy() if with_nle else None
        return st

    def _new_state(self) -> RobotState:
        """A state whose arrays view one record of :func:`lwhr_qp.control.stages.state.state_dtype`."""
        J.ensure()
        nv = self.nv
        ss = np.zeros(1, dtype=S.state_dtype(nv))
        r = J.fields(ss)
        r.radius[0], r.cols[:], r.wheel_v[:] = self._radius, self._supporting_cols, self.wheel_v_index
        jac = r.jac  # J_com, J_contact_material, J_contact_geometric stacked (st.jacobians)
        st = RobotState(
            q=np.empty(self.nq),
            v=np.empty(nv),
            mass_kg=self.mass_kg,
            base_position_in_world=np.empty(3),
            base_rotation=np.empty((3, 3)),
            base_angular_velocity_in_world=r.omega,
            com_in_world=r.com,
            com_velocity_in_world=r.vcom,
            J_com=jac[0:3],
            M=r.M,
            nle=None,
            wheel_centre_in_world=r.centre,
            wheel_axis_in_world=r.axis,
            contact_normal_in_world=r.normal,
            contact_in_world=r.contact,
            J_contact_material=jac[3:9].reshape(2, 3, nv),
            J_contact_geometric=jac[9:15].reshape(2, 3, nv),
            jacobians=jac,
        )
        st._rec, st._calls, st._slope = ss, J.Entries(), r.slope
        return st

    def material_point_positions(self, q: np.ndarray, points_in_wheel: np.ndarray) -> np.ndarray:
        """World positions of points fixed to each wheel body (for finite differences)."""
        pin.forwardKinematics(self.model, self.data, q)
        return np.array([self.data.oMi[j].act(points_in_wheel[i]) for i, j in enumerate(self.wheel_joint_id)])

    def points_in_wheel_frame(self, q: np.ndarray, points_in_world: np.ndarray) -> np.ndarray:
        pin.forwardKinematics(self.model, self.data, q)
        return np.array([self.data.oMi[j].actInv(points_in_world[i]) for i, j in enumerate(self.wheel_joint_id)])

    def joint_placements(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """World position of every named joint's origin."""
        pin.forwardKinematics(self.model, self.data, q)
        return {n: self.data.oMi[self.joint_id[n]].translation.copy() for n in P.JOINT_NAMES}
