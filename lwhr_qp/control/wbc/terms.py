"""Rigid-body terms of the whole-body QP, from Pinocchio, for one ``(q, v)``.

Everything here is a map of Pinocchio's generalized velocity ``v`` (14) or of its
derivative ``v_dot``; points and vectors are in the world frame, Jacobians are
``LOCAL_WORLD_ALIGNED`` (they give world-frame velocities of world-frame points).

Three families of points, kept apart (docs/WBC.md, "Points and Jacobians"):

* the wheel's **material point** at the contact: the body-fixed point that is in
  touch with the ground right now.  Its Jacobian ``J_m`` has a wheel-joint column;
  the GRF acts on it (``M v_dot + h = S^T tau + J_m^T f``) and it carries the
  rolling constraint.
* the **wheel centre**: its velocity is the velocity of the *geometric* contact
  point on a plane of constant slope (``g = c - R n_perp``), and its Jacobian ``J_c``
  gives the contact-x task of eq. (32).
* the **CoM**: ``J_com`` and its drift.

Each "drift" is the point's classical acceleration at ``v_dot = 0``, i.e. ``J_dot v``:
the point's acceleration is ``J v_dot + drift``.  They are computed in one place, the stage
:func:`wheel_drifts` that :meth:`StackedTerms.update` calls, into the record the row functions read;
:func:`dynamics_terms` returns a copy as a :class:`DynamicsTerms` (``tests/test_wbc.py`` checks them
against finite differences and Pinocchio's classical accelerations).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..model import LwhrModel, RobotState
from ..stages import jit as J
from ..stages.jit import stage
from .layout import TERMS, records, workspace


@dataclass(frozen=True)
class ContactRecord:
    """One wheel's contact quantities (world frame)."""

    point_in_world: np.ndarray  # geometric contact point (3,)
    centre_in_world: np.ndarray  # wheel centre (3,)
    normal_in_world: np.ndarray  # terrain normal (3,)
    J_material: np.ndarray  # (3, 14) material point at the contact
    drift_material: np.ndarray  # (3,) J_dot v of that material point
    J_centre: np.ndarray  # (3, 14) wheel centre
    drift_centre: np.ndarray  # (3,)
    wheel_angular_velocity_in_world: np.ndarray  # (3,)
    centre_velocity_in_world: np.ndarray  # (3,)

    # the material point's acceleration under rolling without slip (StackedTerms.update): the velocity
    # of the material point in contact is zero at every instant, ``c_dot + w x (g - c) = 0``;
    # differentiating, with ``p = g`` and ``w x (p - c) = -c_dot`` at this instant, ``a_m = -w x g_dot``,
    # ``g_dot`` the geometric contact point's velocity (the wheel centre's, on a plane): ``omega^2 R``
    # towards the centre when rolling at constant speed
    rolling_acceleration: np.ndarray  # (3,)


@dataclass(frozen=True)
class DynamicsTerms:
    """``M``, ``h`` and the contact, CoM and base quantities a whole-body QP needs."""

    M: np.ndarray  # (14, 14)
    h: np.ndarray  # (14,) nonlinear effects (Coriolis, centrifugal, gravity)
    J_com: np.ndarray  # (3, 14)
    drift_com: np.ndarray  # (3,)
    com_in_world: np.ndarray
    com_velocity_in_world: np.ndarray
    base_rotation: np.ndarray  # R_B
    contacts: tuple[ContactRecord, ContactRecord]
    q: np.ndarray
    v: np.ndarray


class StackedTerms:
    """The rigid-body terms of one state for both wheels, in a record (:data:`lwhr_qp.control.wbc.layout.TERMS`).

    The quantities of docs/WBC.md, "Points and Jacobians", stacked per wheel: ``J_material``
    (2, 3, 14) is the state's; ``J_centre`` (2, 3, 14), the drifts (2, 3), the wheel's angular
    velocity ``w`` and centre velocity ``centre_velocity`` (2, 3, world) come from Pinocchio's
    joint Jacobians, ``getClassicalAcceleration`` and ``getVelocity`` after one second-order
    forward pass at ``v_dot = 0`` (``centerOfMass(q, v, 0)``, which also gives the CoM's drift).
    ``rolling_acceleration = -w x centre_velocity`` (the rolling constraint's target).
    ``update`` needs the state the control step made (:meth:`LwhrModel.state`).
    """

    def __init__(self, robot):
        self.robot = robot
        self.ws = workspace(TERMS)  # the record the row functions read
        self.as_records = {c: records(self.ws, c) for c in (False, True)}
        T = self.record = self.ws[0]
        self.h, self.J_centre, self.drift_com = T.h, T.J_centre, T.drift_com  # views of the record's fields
        self.drift_centre, self.drift_material, self.w = T.drift_centre, T.drift_material, T.w
        self.centre_velocity, self.rolling_acceleration = T.centre_velocity, T.rolling
        self.frames = T.frames  # (2, 3, 3), a view: InPlaceBuilder.build writes the terrain frames
        assert np.shares_memory(self.frames, self.ws) and self.frames.flags.c_contiguous
        self._state = [(T.M, "M"), (T.Jm, "J_contact_material"), (T.J_com, "J_com"), (T.com, "com_in_world"),
                       (T.com_velocity, "com_velocity_in_world"), (T.R_B, "base_rotation"), (T.q, "q"), (T.v, "v"),
                       (T.points, "contact_in_world"), (T.centres, "wheel_centre_in_world"),
                       (T.normals, "contact_normal_in_world")]  # fmt: skip
        self._zero = np.zeros(robot.nv)
        self._acom0 = robot.data.acom[0]  # a view of Pinocchio's CoM acceleration, fetched once
        self._acc, self._vel = np.zeros((2, 6)), np.zeros((2, 6))  # per wheel, Pinocchio's [linear; angular]
        self._drifts = self._copy = None  # wheel_drifts' and copy_state's entry points (update)
        self._viewed = None  # the last state whose arrays were found to view its record
        self.st = None

    def update(self, st) -> StackedTerms:
        robot = self.robot
        model, data = robot.model, robot.data
        q, v = st.q, st.v
        self.st = st
        c = J.ensure()  # compiled where the stages are (their entry points bound once: no per-call dispatch)
        if st is not self._viewed:  # a new state: do its arrays view its own record (LwhrModel._new_state)?
            self._viewed, self._copy = (st if _views_record(st) else None), None
        if self._viewed is None:  # the state's own terms, copied into the record
            for field, name in self._state:
                field[...] = getattr(st, name)
        else:  # the same copies, from the state's record in one call
            args = (st._rec if c else st._rec.view(np.recarray), self.as_records[c], q, v, st.base_rotation)
            if not c:
                copy_state(*args)
            else:  # the entry point for this state's arrays' types (bound once per state: its own arrays)
                if self._copy is None:
                    self._copy = J.entry(copy_state, *args)
                self._copy(*args)
        self.h[:] = st.nle if st.nle is not None else pin.nonLinearEffects(model, data, q, v)
        # second-order kinematics at v_dot = 0 (data.a: bias accelerations; acom: the CoM's), and the
        # joint Jacobians recomputed, so nothing depends on what last used ``data``
        pin.centerOfMass(model, data, q, v, self._zero, False)
        pin.computeJointJacobians(model, data, q)
        lwa, acc, vel = pin.LOCAL_WORLD_ALIGNED, self._acc, self._vel
        for i, jid in enumerate(robot.wheel_joint_id):
            self.J_centre[i] = pin.getJointJacobian(model, data, jid, lwa)[:3]
            acc[i] = pin.getClassicalAcceleration(model, data, jid, lwa).vector  # [linear; angular]
            vel[i] = pin.getVelocity(model, data, jid, lwa).vector
        args = (self.as_records[c], acc, vel, self._acom0)
        if c:
            if self._drifts is None:
                self._drifts = J.entry(wheel_drifts, *args)
            self._drifts(*args)
        else:
            wheel_drifts(*args)
        return self

    def records(self) -> DynamicsTerms:
        """The same terms as a :class:`DynamicsTerms` (copies): for tests and inspection."""
        st = self.st
        recs = tuple(
            ContactRecord(
                point_in_world=st.contact_in_world[i].copy(),
                centre_in_world=st.wheel_centre_in_world[i].copy(),
                normal_in_world=st.contact_normal_in_world[i].copy(),
                J_material=st.J_contact_material[i].copy(),
                drift_material=self.drift_material[i].copy(),
                J_centre=self.J_centre[i].copy(),
                drift_centre=self.drift_centre[i].copy(),
                wheel_angular_velocity_in_world=self.w[i].copy(),
                centre_velocity_in_world=self.centre_velocity[i].copy(),
                rolling_acceleration=self.rolling_acceleration[i].copy(),
            )
            for i in range(2)
        )
        return DynamicsTerms(
            M=st.M.copy(), h=self.h.copy(), J_com=st.J_com.copy(), drift_com=self.drift_com.copy(),
            com_in_world=st.com_in_world.copy(), com_velocity_in_world=st.com_velocity_in_world.copy(),
            base_rotation=st.base_rotation.copy(), contacts=recs, q=st.q.copy(), v=st.v.copy(),
        )  # fmt: skip

    @property
    def contacts(self):
        return self.records().contacts


_VIEWS = (("M", "M", None), ("J_com", "jac", slice(0, 3)), ("J_contact_material", "jac", slice(3, 9)),
          ("com_in_world", "com", None), ("com_velocity_in_world", "vcom", None),
          ("contact_in_world", "contact", None), ("wheel_centre_in_world", "centre", None),
          ("contact_normal_in_world", "normal", None))  # fmt: skip


def _views_record(st) -> bool:
    """Whether ``st``'s arrays that :func:`copy_state` reads are the views of its record ``st._rec`` that
    :meth:`LwhrModel._new_state` made (same memory, shape and strides; ``q``, ``v``, ``base_rotation`` are
    passed as they are)."""
    rec = getattr(st, "_rec", None)
    if not isinstance(rec, np.ndarray) or rec.dtype.names is None or rec.shape != (1,):
        return False
    for name, field, rows in _VIEWS:
        a = getattr(st, name)
        if field not in rec.dtype.names or not isinstance(a, np.ndarray):
            return False
        f = rec[field][0] if rows is None else rec[field][0][rows]
        f = f.reshape(a.shape) if f.size == a.size and f.shape != a.shape else f
        same = a.shape == f.shape and a.strides == f.strides and a.dtype == f.dtype
        if not same or a.__array_interface__["data"][0] != f.__array_interface__["data"][0]:
            return False
    return True


@stage
def copy_state(ss, ts, q, v, R_B):
    """The state's terms into the TERMS record ``ts``: from the state record ``ss`` (stages.state's) its
    ``M``, ``J_com``, the material contact Jacobians, the CoM and its velocity, the contact points, wheel
    centres and normals; ``q``, ``v`` and ``R_B`` as given (:meth:`StackedTerms.update`)."""
    S, T = ss[0], ts[0]
    nv = v.shape[0]
    for i in range(nv):
        T.v[i] = v[i]
        for j in range(nv):
            T.M[i, j] = S.M[i, j]
        for k in range(3):
            T.J_com[k, i] = S.jac[k, i]
            T.Jm[0, k, i], T.Jm[1, k, i] = S.jac[3 + k, i], S.jac[6 + k, i]
    for i in range(q.shape[0]):
        T.q[i] = q[i]
    for k in range(3):
        T.com[k], T.com_velocity[k] = S.com[k], S.vcom[k]
        for j in range(3):
            T.R_B[k, j] = R_B[k, j]
        for w in range(2):
            T.points[w, k], T.centres[w, k], T.normals[w, k] = S.contact[w, k], S.centre[w, k], S.normal[w, k]


@stage
def wheel_drifts(ts, acc, vel, acom):
    """Per wheel ``i``, from Pinocchio's classical acceleration ``acc[i]`` (at ``v_dot = 0``) and velocity
    ``vel[i]`` of the wheel joint (``[linear; angular]``, LOCAL_WORLD_ALIGNED) and the record's contact point
    and centre: ``drift_centre``, ``drift_material``, ``w``, ``centre_velocity``, ``rolling``; and ``drift_com``
    from ``acom`` (the CoM's acceleration at ``v_dot = 0``).  Record ``ts`` (TERMS, length 1)."""
    T = ts[0]
    for i in range(2):
        a0, a1, a2, l0, l1, l2 = acc[i, 0], acc[i, 1], acc[i, 2], acc[i, 3], acc[i, 4], acc[i, 5]
        c0, c1, c2, w0, w1, w2 = vel[i, 0], vel[i, 1], vel[i, 2], vel[i, 3], vel[i, 4], vel[i, 5]
        p, o = T.points[i], T.centres[i]
        r0, r1, r2 = p[0] - o[0], p[1] - o[1], p[2] - o[2]
        wr0, wr1, wr2 = w1 * r2 - w2 * r1, w2 * r0 - w0 * r2, w0 * r1 - w1 * r0  # w x r
        T.drift_centre[i, 0], T.drift_centre[i, 1], T.drift_centre[i, 2] = a0, a1, a2
        # a_c + alpha x r + w x (w x r): the material point at the contact; a_c = R (a_lin + w_l x v_lin),
        # Pinocchio's classical acceleration of the joint origin at v_dot = 0
        T.drift_material[i, 0] = a0 + (l1 * r2 - l2 * r1) + (w1 * wr2 - w2 * wr1)
        T.drift_material[i, 1] = a1 + (l2 * r0 - l0 * r2) + (w2 * wr0 - w0 * wr2)
        T.drift_material[i, 2] = a2 + (l0 * r1 - l1 * r0) + (w0 * wr1 - w1 * wr0)
        T.w[i, 0], T.w[i, 1], T.w[i, 2] = w0, w1, w2
        T.centre_velocity[i, 0], T.centre_velocity[i, 1], T.centre_velocity[i, 2] = c0, c1, c2
        # -w x g_dot (the rolling acceleration, ContactRecord.rolling_acceleration)
        T.rolling[i, 0] = -(w1 * c2 - w2 * c1)
        T.rolling[i, 1] = -(w2 * c0 - w0 * c2)
        T.rolling[i, 2] = -(w0 * c1 - w1 * c0)
    for k in range(3):
        T.drift_com[k] = acom[k]


def dynamics_terms(robot: LwhrModel, st: RobotState) -> DynamicsTerms:
    """The whole-body QP's terms for the state ``st`` (made by :meth:`LwhrModel.state`), as copies."""
    return StackedTerms(robot).update(st).records()
