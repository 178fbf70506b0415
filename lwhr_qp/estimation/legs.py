"""The legs as sensors: each wheel's contact point and its velocity relative to the base, and the
contact force the leg carries, from the joint encoders, the gyro and the joint torques
(docs/ESTIMATION.md).

Kinematics run on the controller's Pinocchio model with the base at the origin, in the estimated
orientation: a point's position is then its offset from the base in world axes.  The base's linear
velocity enters no joint's dynamics (nor any relative velocity), so it is set to zero.

- Odometry.  A rolling wheel's material point at the contact does not move, so the base's velocity is
  minus that point's velocity relative to the base: ``v_B = -(v_c + omega x (p - c))`` with ``c`` the
  wheel centre, ``v_c`` and ``omega`` its velocity and the wheel's angular velocity (joint rates,
  spin and base rate included).
- Force.  The leg's joint rows of ``M(q) a + h(q, v) = tau + J_c^T f`` give
  ``J_leg^T f = rnea(q, v, a) - tau`` over that leg's four joints; with the base acceleration from the
  IMU and the joints' (and the base rate's) from differenced, low-passed encoder and gyro rates, ``f``
  is their least-squares solution (3 unknowns, 4 rows).

Pinocchio's algorithms run here, once each per period on one configuration (the joint Jacobians,
whose forward pass places the wheels, then ``rnea``); the arithmetic on their results is
:mod:`lwhr_qp.estimation.kernels`' (the wheel's velocity is its joint Jacobian times ``v``).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .. import params as P
from ..control.model import _PARALLEL
from ..control.stages import jit as J
from ..errors import DegenerateGeometryError
from . import kernels as K

_SINGULAR = "leg force: the contact Jacobian's normal equations are singular"


class LegSensor:
    """Per-period leg kinematics and force on a copy of ``model``'s Pinocchio data (module docstring)."""

    def __init__(self, model):
        self.model = model
        self.pin_model = model.model
        self.data = self.pin_model.createData()  # its own: the controller's data stays the controller's
        self.q = np.zeros(model.nq)
        self.v = np.zeros(model.nv)
        self.a = np.zeros(model.nv)
        self.leg_cols = np.array([[int(model.v_index[k]) for k, n in enumerate(P.JOINT_NAMES) if n.startswith(s + "_")]
                                  for s in P.SIDES])  # fmt: skip
        self.leg_joints = np.array([[k for k, n in enumerate(P.JOINT_NAMES) if n.startswith(s + "_")] for s in P.SIDES])
        self.contact_rel = np.zeros((2, 3))  # each wheel's contact point minus the base, world axes (m)
        self.centre_rel = np.zeros((2, 3))  # each wheel's centre minus the base, world axes (m)
        self.base_velocity = np.zeros((2, 3))  # the base's world velocity each wheel's rolling implies (m/s)
        self.force = np.zeros((2, 3))  # the force on each wheel from the ground, world axes (N)
        # set_state's scatter: q[_q_rev] = angles[_k_rev]; the wheels' (cos, sin) at _q_cont, _q_cont + 1
        rev = [k for k in range(8) if model.q_nq[k] == 1]
        cont = [k for k in range(8) if model.q_nq[k] == 2]
        self._k_rev, self._q_rev = np.array(rev), np.array([model.q_index[k] for k in rev])
        self._k_cont, self._q_cont = np.array(cont), np.array([model.q_index[k] for k in cont])
        self._v_joint = np.ascontiguousarray(model.v_index, dtype=np.int64)
        # the same scatter for the kernels: k_rev, q_rev, k_cont, q_cont (-1 past their ends), v_index
        self.index = np.full((5, 8), -1, dtype=np.int64)
        for row, idx in enumerate((self._k_rev, self._q_rev, self._k_cont, self._q_cont, self._v_joint)):
            self.index[row, : len(idx)] = idx
        self._J = self.data.J  # (6, nv) world frame, every joint's column (Pinocchio's own array)
        self._oMi = [self.data.oMi[j] for j in model.wheel_joint_id]  # Pinocchio's placements, by reference
        self._oM = np.zeros((2, 4, 4))
        self._Jl = np.zeros((2, 6, model.nv))  # each wheel joint's local world-aligned Jacobian
        self._cols = np.ascontiguousarray(model._supporting_cols)
        self._jp, self._jv = np.zeros(8), np.zeros(8)
        self._call = J.Entries()

    def set_state(self, quat_wxyz, rate, joint_pos, joint_vel) -> None:
        """The configuration and velocity (base at the origin, linear velocity zero) from the
        estimated attitude ``(w, x, y, z)``, the base rate (base frame) and the joints' encoders
        (``params.JOINT_NAMES`` order)."""
        self._jp[:], self._jv[:] = joint_pos, joint_vel
        quat, rate = np.ascontiguousarray(quat_wxyz, dtype=float), np.ascontiguousarray(rate, dtype=float)
        self._call("leg_state", K, quat, rate, self._jp, self._jv, self._k_rev, self._q_rev, self._k_cont,
                   self._q_cont, self._v_joint, self.q, self.v)  # fmt: skip

    def kinematics(self, normals: np.ndarray) -> None:
        """Contact points and the odometry's base velocity (module docstring); ``normals`` (2, 3):
        the ground's normal at each wheel (world)."""
        pin.computeJointJacobians(self.pin_model, self.data, self.q)  # its forward pass places the wheels
        self._oM[0], self._oM[1] = self._oMi[0].homogeneous, self._oMi[1].homogeneous
        normals = np.ascontiguousarray(normals, dtype=float)
        if not self._call("leg_kinematics", K, self._J, self._oM, self.v, normals, self.model._radius, self._cols,
                          self.contact_rel, self.centre_rel, self.base_velocity, self._Jl):  # fmt: skip
            raise DegenerateGeometryError(_PARALLEL)

    def contact_forces(self, base_accel_body, joint_torque, joint_acc=None, base_ang_acc=None) -> np.ndarray:
        """Each wheel's ground force (module docstring); call after :meth:`kinematics`.
        ``base_accel_body``: the base's acceleration in its own frame (m/s^2); ``joint_torque``:
        the joints' torques (N m, ``params.JOINT_NAMES`` order); ``joint_acc`` (8,), ``base_ang_acc`` (3,
        base frame): accelerations (zero if ``None``)."""
        self.a[0:3] = base_accel_body
        if base_ang_acc is not None:
            self.a[3:6] = base_ang_acc
        if joint_acc is not None:
            self.a[self._v_joint] = joint_acc
        return self.forces(np.ascontiguousarray(joint_torque, dtype=float))

    def forces(self, tau: np.ndarray) -> np.ndarray:
        """:meth:`contact_forces` on the accelerations :attr:`a` holds; ``tau`` (8,) float64."""
        tau_full = pin.rnea(self.pin_model, self.data, self.q, self.v, self.a)  # the Jacobians stay kinematics'
        if not self._call("leg_forces", K, self._Jl, self.contact_rel, self.centre_rel, tau_full, tau, self.leg_cols,
                          self.leg_joints, self.force):  # fmt: skip
            raise DegenerateGeometryError(_SINGULAR)
        return self.force

    def pinocchio_passes(self) -> np.ndarray:
        """:meth:`kinematics`' and :meth:`forces`' Pinocchio passes at once, for a caller that runs their
        kernels itself (the filter, :func:`lwhr_qp.estimation.kernels.filter_legs_back`): the joint
        Jacobians and the wheels' placements (:attr:`_J`, :attr:`_oM`), then ``rnea`` on :attr:`a`
        (which leaves the Jacobians as they are), its torques returned."""
        pin.computeJointJacobians(self.pin_model, self.data, self.q)
        self._oM[0], self._oM[1] = self._oMi[0].homogeneous, self._oMi[1].homogeneous
        return pin.rnea(self.pin_model, self.data, self.q, self.v, self.a)

    @staticmethod
    def raise_failure(code: int) -> None:
        """:func:`~lwhr_qp.estimation.kernels.filter_legs_back`'s failure ``code`` (1, 2) as the error
        :meth:`kinematics` (1) or :meth:`forces` (2) raises."""
        raise DegenerateGeometryError(_PARALLEL if code == 1 else _SINGULAR)
