"""Test oracle: the filter estimator's period in plain numpy and Pinocchio (the readable form of
lwhr_qp.estimation.kernels, which the tests compare with it): np.linalg.solve for the Kalman gain and
the legs' normal equations, Pinocchio's forwardKinematics / getVelocity / getJointJacobian for the
legs, the terrain map's Python methods.  The settings are the estimator's own (``est.settings``)."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from lwhr_qp import params as P
from lwhr_qp.control.model import terrain_normal
from lwhr_qp.estimation.attitude import quat_from_gravity

G = P.GRAVITY_MPS2
MAX_SKIPPED = 50


def quat_to_matrix(w, x, y, z):
    """Pinocchio's rotation of the unit quaternion ``(w, x, y, z)``."""
    return pin.Quaternion(w, x, y, z).toRotationMatrix()


def mahony(quat, bias, gyro, accel, dt, kp, ki, band):
    """The attitude step: returns (quat, bias)."""
    w, x, y, z = quat.tolist()
    gx, gy, gz = (gyro - bias).tolist()
    ax, ay, az = accel.tolist()
    norm = math.sqrt(ax * ax + ay * ay + az * az)
    gate = 1.0 - abs(norm - G) / (band * G) if band > 0 else 0.0
    bias = bias.copy()
    if gate > 0.0 and norm > 0.0:
        a = np.array([ax, ay, az]) / norm
        up = quat_to_matrix(w, x, y, z)[2]
        e = np.cross(a, up)
        bias -= ki * gate * dt * e
        gx, gy, gz = np.array([gx, gy, gz]) + kp * gate * e
    angle = math.sqrt(gx * gx + gy * gy + gz * gz) * dt
    if angle > 0.0:
        s = math.sin(angle / 2) / (angle / dt)
        dw, dx, dy, dz = math.cos(angle / 2), gx * s, gy * s, gz * s
        q = np.array([w * dw - x * dx - y * dy - z * dz, w * dx + x * dw + y * dz - z * dy,
                      w * dy - x * dz + y * dw + z * dx, w * dz + x * dy - y * dx + z * dw])  # fmt: skip
        quat = q / np.linalg.norm(q)
    return quat, bias


def kf_predict(x, P_, a, dt, qa, pw2, gw2):
    F, Q = np.eye(8), np.zeros((8, 8))
    F[0:3, 3:6] = dt * np.eye(3)
    x = x.copy()
    x[0:3] += dt * x[3:6] + 0.5 * dt * dt * a
    x[3:6] += dt * a
    for i in range(3):
        Q[i, i], Q[i, 3 + i], Q[3 + i, i] = qa * dt**3 / 3 + pw2 * dt, qa * dt * dt / 2, qa * dt * dt / 2
        Q[3 + i, 3 + i] = qa * dt
    Q[6, 6] = Q[7, 7] = gw2 * dt
    return x, F @ P_ @ F.T + Q


def kf_update(x, P_, skipped, H, y, R, gate=0.0):
    """Returns (x, P, skipped, taken)."""
    inn = y - H @ x
    S = H @ P_ @ H.T + R
    if gate > 0.0:
        if float(inn @ np.linalg.solve(S, inn)) > gate and skipped < MAX_SKIPPED:
            return x, P_, skipped + 1, False
        skipped = 0
    K = np.linalg.solve(S, (P_ @ H.T).T).T
    A = np.eye(8) - K @ H
    return x + K @ inn, A @ P_ @ A.T + K @ R @ K.T, skipped, True


def leg_forces(model, data, q, v, a, contact_rel, joint_torque):
    """Each wheel's ground force: the least squares of J_leg^T f = rnea(q, v, a) - tau."""
    cols = [[int(model.v_index[k]) for k, n in enumerate(P.JOINT_NAMES) if n.startswith(s + "_")] for s in P.SIDES]
    joints = [[k for k, n in enumerate(P.JOINT_NAMES) if n.startswith(s + "_")] for s in P.SIDES]
    tau_full = pin.rnea(model.model, data, q, v, a)
    pin.computeJointJacobians(model.model, data, q)
    force = np.zeros((2, 3))
    for i, j in enumerate(model.wheel_joint_id):
        Jj = pin.getJointJacobian(model.model, data, j, pin.LOCAL_WORLD_ALIGNED)
        r = contact_rel[i] - data.oMi[j].translation
        Jp = Jj[0:3, cols[i]] - np.cross(r, Jj[3:6, cols[i]].T).T
        resid = tau_full[cols[i]] - joint_torque[joints[i]]
        force[i] = np.linalg.solve(Jp @ Jp.T, Jp @ resid)
    return force


def leg_kinematics(model, data, q, v, normals):
    """Each wheel's contact point, centre and odometry base velocity (Pinocchio's getVelocity)."""
    pin.forwardKinematics(model.model, data, q, v)
    out = np.zeros((3, 2, 3))
    for i, j in enumerate(model.wheel_joint_id):
        c, axis = data.oMi[j].translation, data.oMi[j].rotation[:, 1]
        p = model.contact_point(c, axis, normals[i])
        vel = pin.getVelocity(model.model, data, j, pin.LOCAL_WORLD_ALIGNED)
        out[:, i] = p, c, -(vel.linear + np.cross(vel.angular, p - c))
    return out


class OracleFilter:
    """The filter estimator's period (lwhr_qp.estimation.filter's module docstring, steps 1 to 5) in
    numpy; ``settings``, ``terrain`` (a map or None), ``initial_xy`` as the estimator's."""

    def __init__(self, model, settings, terrain=None, initial_xy=(0.0, 0.0), position_walk=1e-3):
        self.m, self.s, self.map, self.xy0, self.pw = model, settings, terrain, initial_xy, position_walk
        self.data = model.model.createData()
        self.quat, self.bias = np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3)
        self.x, self.P, self.skipped = np.zeros(8), np.eye(8), 0
        self.contact, self.normal_force, self.height_m = np.ones(2), np.zeros(2), 0.0
        self.normals, self.centre_rel = np.tile((0.0, 0.0, 1.0), (2, 1)), np.zeros((2, 3))
        self.accel_est, self.v_prev = np.zeros(3), np.zeros(3)
        self.joint_acc, self.ang_acc, self.jv_prev, self.w_prev = np.zeros(8), np.zeros(3), None, None
        half_weight = 0.5 * model.mass_kg * G
        self.on, self.off, self.t = settings["force_on"] * half_weight, settings["force_off"] * half_weight, None

    def update(self, meas):
        """One period: returns (q, v) in Pinocchio's convention."""
        s, m = self.s, self.m
        gyro, accel, jv = (np.asarray(getattr(meas, k), dtype=float) for k in ("gyro", "accel", "joint_vel"))
        first = self.t is None
        dt = 0.0 if first else meas.t - self.t
        self.t = meas.t
        if first:
            at_rest = abs(np.linalg.norm(accel) - G) < 0.05 * G
            self.quat = quat_from_gravity(accel) if at_rest else np.array([1.0, 0.0, 0.0, 0.0])
        elif dt > 0.0:
            up = accel - quat_to_matrix(*self.quat).T @ self.accel_est
            self.quat, self.bias = mahony(self.quat, self.bias, gyro, up, dt, s["kp"], s["ki"], s["accel_band"])
        rate = gyro - self.bias
        R = quat_to_matrix(*self.quat)
        a_world = R @ accel + np.array([0.0, 0.0, -G])
        if dt > 0.0:
            self.x, self.P = kf_predict(self.x, self.P, a_world, dt, s["accel_noise"] ** 2, self.pw**2,
                                        s["ground_walk"] ** 2)  # fmt: skip
        q, v = self._configuration(rate, meas)
        if self.map is not None and not first:
            for i in range(2):
                self.normals[i] = terrain_normal(self.map.slope(*(self.x[0:2] + self.centre_rel[i, 0:2])))
        contact_rel, self.centre_rel, base_velocity = leg_kinematics(m, self.data, q, v, self.normals)
        if dt > 0.0 and self.jv_prev is not None:
            alpha = dt / (dt + s["rate_tau_s"])
            self.joint_acc += alpha * ((jv - self.jv_prev) / dt - self.joint_acc)
            self.ang_acc += alpha * ((rate - self.w_prev) / dt - self.ang_acc)
        self.jv_prev, self.w_prev = jv.copy(), rate.copy()
        a = np.zeros(m.nv)
        a[0:3], a[3:6], a[m.v_index] = R.T @ a_world, self.ang_acc, self.joint_acc
        force = leg_forces(m, self.data, q, v, a, contact_rel, np.asarray(meas.joint_torque, dtype=float))
        if first:
            g = [self.map.height(*(np.array(self.xy0) + contact_rel[i, 0:2])) if self.map else 0.0 for i in range(2)]
            self.x = np.array([*self.xy0, np.mean([g[i] - contact_rel[i, 2] for i in range(2)]), 0, 0, 0, *g])
            self.P = np.diag([1e-6, 1e-6, 1e-4, 1e-2, 1e-2, 1e-2, 1e-4, 1e-4])
        self._contact(force, contact_rel)
        self._correct(contact_rel, base_velocity)
        if dt > 0.0:
            self.accel_est += dt / (dt + s["accel_tau_s"]) * ((self.x[3:6] - self.v_prev) / dt - self.accel_est)
        self.v_prev = self.x[3:6].copy()
        q, v = q.copy(), v.copy()
        q[0:3], v[0:3] = self.x[0:3], R.T @ self.x[3:6]
        ground = self.map.height(self.x[0], self.x[1]) if self.map is not None else min(self.x[6], self.x[7])
        self.height_m = self.x[2] - ground
        return q, v

    def _configuration(self, rate, meas):
        m = self.m
        q, v = pin.neutral(m.model), np.zeros(m.nv)
        q[0:3] = 0.0
        q[3:7] = [*self.quat[1:4], self.quat[0]]
        v[3:6] = rate
        jp = np.asarray(meas.joint_pos, dtype=float)
        for k in range(8):
            if m.q_nq[k] == 1:
                q[m.q_index[k]] = jp[k]
            else:
                q[m.q_index[k]], q[m.q_index[k] + 1] = math.cos(jp[k]), math.sin(jp[k])
        v[m.v_index] = meas.joint_vel
        return q, v

    def _contact(self, force, contact_rel):
        for i in range(2):
            fn = self.normal_force[i] = force[i] @ self.normals[i]
            on = fn > (self.off if self.contact[i] else self.on)
            if on and self.map is not None:
                ground = self.map.height(*(self.x[0:2] + contact_rel[i, 0:2]))
                on = self.x[2] + contact_rel[i, 2] - ground < self.s["clearance_m"]
            self.contact[i] = float(on)

    def _correct(self, contact_rel, base_velocity):
        s = self.s
        for i in range(2):
            if not self.contact[i]:
                continue
            H = np.zeros((4, 8))
            H[0:3, 3:6], H[3, 2], H[3, 6 + i] = np.eye(3), 1.0, -1.0
            y = np.array([*base_velocity[i], -contact_rel[i, 2]])
            Rm = np.diag([s["velocity_noise"] ** 2] * 3 + [s["height_noise"] ** 2])
            self.x, self.P, self.skipped, taken = kf_update(self.x, self.P, self.skipped, H, y, Rm, s["gate"])
            if taken and self.map is not None:
                Hg = np.zeros((1, 8))
                Hg[0, 6 + i] = 1.0
                y = np.array([self.map.height(*(self.x[0:2] + contact_rel[i, 0:2]))])
                self.x, self.P, self.skipped, _ = kf_update(self.x, self.P, self.skipped, Hg, y,
                                                            np.array([[s["map_noise"] ** 2]]))  # fmt: skip
