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

from . import params as P
from .errors import DegenerateGeometryError, InvalidInputError
from .resources import models_dir

MODEL_DIR = models_dir() / "lwhr"
URDF_PATH = MODEL_DIR / "lwhr.urdf"
MJCF_PATH = MODEL_DIR / "lwhr.xml"
SCENE_PATH = MODEL_DIR / "scene.xml"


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
        """``p_i = p_GCi`` of eq. (13), shape (2, 3)."""
        return self.contact_in_world - self.com_in_world


class LwhrModel:
    """The Pinocchio model plus the name-based maps to MuJoCo and to the fixed joint order."""

    def __init__(self, urdf_path: Path | str = URDF_PATH):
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
        self.mass_kg = float(sum(inertia.mass for inertia in self.model.inertias))
        self.torque_limit = np.array([P.TORQUE_LIMIT_NM[n.split("_", 1)[1]] for n in P.JOINT_NAMES])
        # views into self.data that every Pinocchio call below updates in place (fetched once:
        # each element access through the bindings costs about a microsecond)
        self._oMb = self.data.oMi[1]
        self._oMw = [self.data.oMi[j] for j in self.wheel_joint_id]
        self._com0 = self.data.com[0]
        self._vcom0 = self.data.vcom[0]

    # ------------------------------------------------------------------ bridge
    def mj_to_pin(
        self, qpos: np.ndarray, qvel: np.ndarray, out: tuple[np.ndarray, np.ndarray] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo ``(qpos, qvel)`` in the fixed joint order -> Pinocchio ``(q, v)``.

        ``out``: arrays ``(q, v)`` of shapes (17,) and (14,) to write into and return.
        """
        qpos = np.asarray(qpos, dtype=float)
        qvel = np.asarray(qvel, dtype=float)
        if qpos.shape != (15,) or qvel.shape != (14,):
            raise InvalidInputError(f"expected qpos (15,), qvel (14,); got {qpos.shape}, {qvel.shape}")
        q, v = (np.empty(self.nq), np.empty(self.nv)) if out is None else out
        src = qpos.tolist()  # then cos and sin of the wheel angles: the sources of q, by self._q_src
        w, x, y, z = src[3:7]
        n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w * n, x * n, y * n, z * n
        vel = qvel.tolist()
        vx, vy, vz = vel[0:3]
        # v_local = R^T v_world, R from the unit quaternion (w, x, y, z); then the rates as they are
        vel[0] = (1 - 2 * (y * y + z * z)) * vx + 2 * (x * y + w * z) * vy + 2 * (x * z - w * y) * vz
        vel[1] = 2 * (x * y - w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z + w * x) * vz
        vel[2] = 2 * (x * z + w * y) * vx + 2 * (y * z - w * x) * vy + (1 - 2 * (x * x + y * y)) * vz
        angles = qpos[self._cont_mj]
        src += np.cos(angles).tolist()
        src += np.sin(angles).tolist()
        q[:] = [src[i] for i in self._q_src]  # xyz, quaternion wxyz -> xyzw, joints
        v[:] = [vel[i] for i in self._v_src]  # both engines: local angular velocity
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
        """The ``home`` keyframe as a MuJoCo qpos."""
        return np.array([base_xy[0], base_xy[1], P.HOME_BASE_HEIGHT, 1, 0, 0, 0] + list(P.HOME_LEG_Q) * 2, float)

    # ---------------------------------------------------------------- geometry
    def contact_point(self, wheel_centre: np.ndarray, wheel_axis: np.ndarray, normal: np.ndarray) -> np.ndarray:
        """Geometric contact: the rim point below the wheel centre along the terrain normal.

        Eq. (5) and Table I's last row place the contact R from the wheel centre, in
        the wheel plane, rotated by theta_A - theta_g from the leg's last link: that is
        the direction of -n projected into the wheel plane (normal to the axis).
        """
        c, a, n = (np.asarray(x, dtype=float).tolist() for x in (wheel_centre, wheel_axis, normal))
        return np.array(self._contact_point_floats(c, a, n))

    @staticmethod
    def _contact_point_floats(wheel_centre, wheel_axis, normal) -> tuple[float, float, float]:
        """:meth:`contact_point` on float triples (the per-step path)."""
        nx, ny, nz = normal
        ax, ay, az = wheel_axis
        k = nx * ax + ny * ay + nz * az
        dx, dy, dz = k * ax - nx, k * ay - ny, k * az - nz
        nd = math.sqrt(dx * dx + dy * dy + dz * dz)
        if nd < 1e-9:
            raise DegenerateGeometryError("wheel axis is parallel to the terrain normal: no rim contact point")
        s = P.R / nd
        cx, cy, cz = wheel_centre
        return (cx + s * dx, cy + s * dy, cz + s * dz)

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
        joint Jacobians and the CoM and its Jacobian from those placements, and CRBA.
        """
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, q, v)
        pin.computeJointJacobians(model, data)  # from the placements just computed
        pin.crba(model, data, q)
        st = self._new_state() if out is None else out
        if q is not st.q:  # mj_to_pin(..., out=(st.q, st.v)) wrote them in place already
            np.copyto(st.q, q)
        if v is not st.v:
            np.copyto(st.v, v)
        M = st.M
        np.copyto(M, data.M)
        if M[6, 0] == 0.0 and M[0, 6] != 0.0:  # Pinocchio < 4 fills only the upper triangle
            M[:] = np.triu(M) + np.triu(M, 1).T
        pin.centerOfMass(model, data, pin.VELOCITY, False)  # from the placements and velocities above
        np.copyto(st.com_in_world, self._com0)
        np.copyto(st.com_velocity_in_world, self._vcom0)
        np.copyto(st.J_com, pin.jacobianCenterOfMass(model, data, False))  # from the joint Jacobians
        oMb = self._oMb
        R_B = st.base_rotation
        np.copyto(st.base_position_in_world, oMb.translation)
        np.copyto(R_B, oMb.rotation)
        st.base_angular_velocity_in_world[:] = R_B @ st.v[3:6]
        J_mat, J_geo = st.J_contact_material, st.J_contact_geometric
        wheels = []
        for i, jid in enumerate(self.wheel_joint_id):
            oMw = self._oMw[i]
            c = oMw.translation.tolist()
            a = oMw.rotation[:, 1].tolist()  # the wheel axis: the joint frame's y
            th = slopes[i]
            n = (-math.sin(th), 0.0, math.cos(th))  # terrain_normal(th)
            p = self._contact_point_floats(c, a, n)
            wheels.append((c, a, n, p))
            J = pin.getJointJacobian(model, data, jid, pin.LOCAL_WORLD_ALIGNED)
            # material point at the contact: v_p = v_c + w x (p - c) = (J_v - [p - c]x J_w) v
            r = np.array((p[0] - c[0], p[1] - c[1], p[2] - c[2]))
            np.subtract(J[:3], pin.skew(r) @ J[3:], out=J_mat[i])
        (c1, a1, n1, p1), (c2, a2, n2, p2) = wheels
        st.wheel_centre_in_world[:] = (c1, c2)
        st.wheel_axis_in_world[:] = (a1, a2)
        st.contact_normal_in_world[:] = (n1, n2)
        st.contact_in_world[:] = (p1, p2)
        J_geo[:] = J_mat
        w1, w2 = self.wheel_v_index
        J_geo[0, :, w1] = 0.0  # moves with the centre, not with spin
        J_geo[1, :, w2] = 0.0
        st.nle = pin.nonLinearEffects(model, data, q, v).copy() if with_nle else None
        return st

    def _new_state(self) -> RobotState:
        nv = self.nv
        return RobotState(
            q=np.empty(self.nq),
            v=np.empty(nv),
            mass_kg=self.mass_kg,
            base_position_in_world=np.empty(3),
            base_rotation=np.empty((3, 3)),
            base_angular_velocity_in_world=np.empty(3),
            com_in_world=np.empty(3),
            com_velocity_in_world=np.empty(3),
            J_com=np.empty((3, nv)),
            M=np.empty((nv, nv)),
            nle=None,
            wheel_centre_in_world=np.empty((2, 3)),
            wheel_axis_in_world=np.empty((2, 3)),
            contact_in_world=np.empty((2, 3)),
            contact_normal_in_world=np.empty((2, 3)),
            J_contact_material=np.empty((2, 3, nv)),
            J_contact_geometric=np.empty((2, 3, nv)),
        )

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
