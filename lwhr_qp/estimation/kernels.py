"""The filter estimator's numeric parts, compiled: the attitude filter's step, the Kalman filter's
prediction and update, the legs' odometry and force, the contact estimate and the measurement
updates (docs/ESTIMATION.md; the formulas are the modules' docstrings: :mod:`.attitude`,
:mod:`.linear_kf`, :mod:`.legs`, :mod:`.filter`).

Each is a stage (:func:`lwhr_qp.control.stages.jit.stage`): a plain Python function until the stages
load, then a ``numba.njit`` kernel, on the callers' preallocated arrays.  The small symmetric
positive definite systems (the innovation's covariance, at most 4 x 4; the legs' 3 x 3 normal
equations) are solved by Cholesky here (no LAPACK in the kernels); the tests check them against
``numpy.linalg.solve``.  Pinocchio's algorithms run between the kernels, from Python
(:class:`~lwhr_qp.estimation.legs.LegSensor`).
"""

from __future__ import annotations

import math

import numpy as np

from ..control.stages import jit as J
from ..control.stages import state as S
from ..control.stages import terrain as T
from ..control.stages.jit import stage

J.register_file(__file__)  # compiled into the filter's kernels: an edit recompiles them

# FilterEstimator's settings array (``prm``): its slots
(KP, KI, BAND, QA, PW2, GW2, RATE_TAU, ACCEL_TAU, VEL_R, HEIGHT_R, MAP_R, GATE, F_ON, F_OFF, CLEARANCE, RADIUS,
 HAS_MAP, G, X0, Y0, N_PRM) = range(21)  # fmt: skip
P0_DIAG = (1e-6, 1e-6, 1e-4, 1e-2, 1e-2, 1e-2, 1e-4, 1e-4)  # the first period's variances
MAX_SKIPPED = 50  # gated updates skipped in a row before one is taken anyway (linear_kf.MAX_SKIPPED)


@stage
def cholesky_solve(S_, B, m, k, L, X):
    """``X[:m, :k] = S_^-1 B[:m, :k]`` for the symmetric positive definite ``S_[:m, :m]`` (Cholesky
    ``L L^T``, ``L`` a work array at least m x m).  Returns False (``X`` unwritten) where ``S_`` is not
    positive definite."""
    for i in range(m):
        for j in range(i + 1):
            s = S_[i, j]
            for p in range(j):
                s -= L[i, p] * L[j, p]
            if i == j:
                if not s > 0.0:
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    for c in range(k):
        for i in range(m):  # L z = b
            s = B[i, c]
            for p in range(i):
                s -= L[i, p] * X[p, c]
            X[i, c] = s / L[i, i]
        for i in range(m - 1, -1, -1):  # L^T x = z
            s = X[i, c]
            for p in range(i + 1, m):
                s -= L[p, i] * X[p, c]
            X[i, c] = s / L[i, i]
    return True


@stage
def quat_rotation(quat, R):
    """``R`` (3, 3): the base-to-world rotation of the unit quaternion ``quat`` ``(w, x, y, z)``."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    R[0, 0], R[0, 1], R[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    R[1, 0], R[1, 1], R[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    R[2, 0], R[2, 1], R[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)


@stage
def mahony_step(quat, bias, rate, gyro, accel, dt, kp, ki, band, g):
    """One attitude step of ``dt`` s (:meth:`~lwhr_qp.estimation.attitude.MahonyFilter.update`):
    ``quat``, ``bias`` and ``rate`` (the bias-corrected rate before the correction) in place."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    gx, gy, gz = gyro[0] - bias[0], gyro[1] - bias[1], gyro[2] - bias[2]
    rate[0], rate[1], rate[2] = gx, gy, gz
    ax, ay, az = accel[0], accel[1], accel[2]
    norm = math.sqrt(ax * ax + ay * ay + az * az)
    gate = 1.0 - abs(norm - g) / (band * g) if band > 0 else 0.0
    if gate > 0.0 and norm > 0.0:
        ax, ay, az = ax / norm, ay / norm, az / norm
        ux, uy, uz = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)  # R^T e_z
        ex, ey, ez = ay * uz - az * uy, az * ux - ax * uz, ax * uy - ay * ux  # measured x estimated
        kb = ki * gate * dt
        bias[0], bias[1], bias[2] = bias[0] - kb * ex, bias[1] - kb * ey, bias[2] - kb * ez
        k = kp * gate
        gx, gy, gz = gx + k * ex, gy + k * ey, gz + k * ez
    angle = math.sqrt(gx * gx + gy * gy + gz * gz) * dt  # q <- q * exp(omega dt / 2)
    if angle > 0.0:
        s = math.sin(angle / 2) / (angle / dt)
        dw, dx, dy, dz = math.cos(angle / 2), gx * s, gy * s, gz * s
        w, x, y, z = (w * dw - x * dx - y * dy - z * dz, w * dx + x * dw + y * dz - z * dy,
                      w * dy - x * dz + y * dw + z * dx, w * dz + x * dy - y * dx + z * dw)  # fmt: skip
        n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
        quat[0], quat[1], quat[2], quat[3] = w * n, x * n, y * n, z * n


@stage
def kf_predict(x, P, a, dt, qa, pw2, gw2):
    """The Kalman filter's prediction (:meth:`~lwhr_qp.estimation.linear_kf.LinearKF.predict`):
    ``P <- F P F^T + Q`` with ``F = [[I, dt I], [0, I]]`` on the position and velocity, in place."""
    if dt <= 0.0:
        return
    for i in range(3):
        x[i] += dt * x[3 + i] + (0.5 * dt * dt) * a[i]
        x[3 + i] += dt * a[i]
    n = P.shape[0]
    for i in range(3):  # F P: row i += dt row 3 + i
        for j in range(n):
            P[i, j] += dt * P[3 + i, j]
    for j in range(3):  # (F P) F^T: column j += dt column 3 + j
        for i in range(n):
            P[i, j] += dt * P[i, 3 + j]
    qpp, qpv, qvv = qa * dt**3 / 3.0 + pw2 * dt, qa * dt * dt / 2.0, qa * dt
    for i in range(3):
        P[i, i] += qpp
        P[i, 3 + i] += qpv
        P[3 + i, i] += qpv
        P[3 + i, 3 + i] += qvv
    P[6, 6] += gw2 * dt
    P[7, 7] += gw2 * dt


@stage
def kf_update(x, P, skipped, H, y, Rm, gate, W):
    """The measurement ``y = H x + e``, ``e ~ N(0, Rm)`` (``H`` m x n, m <= 4, n <= 8; Joseph form), with the
    gate of :meth:`~lwhr_qp.estimation.linear_kf.LinearKF.update` (``skipped[0]`` its count); ``W``
    (7, 8, 8): the work arrays.  Returns False where it skipped the update (or ``H P H^T + Rm`` is not
    positive definite)."""
    m, n = H.shape[0], H.shape[1]
    HP, S_, L, inn, z, Kt = W[0, :m, :n], W[1, :m, :m], W[2, :m, :m], W[3, :m, 0:1], W[3, :m, 1:2], W[4, :m, :n]
    for r in range(m):
        inn[r, 0] = y[r]
        for j in range(n):
            inn[r, 0] -= H[r, j] * x[j]
        for i in range(n):
            HP[r, i] = 0.0
            for j in range(n):
                HP[r, i] += P[i, j] * H[r, j]  # (P H^T)^T
    for r in range(m):
        for c in range(m):
            S_[r, c] = Rm[r, c]
            for j in range(n):
                S_[r, c] += HP[r, j] * H[c, j]
    if not cholesky_solve(S_, inn, m, 1, L, z):
        return False
    if gate > 0.0:
        d2 = 0.0
        for r in range(m):
            d2 += inn[r, 0] * z[r, 0]
        if d2 > gate and skipped[0] < MAX_SKIPPED:
            skipped[0] += 1
            return False
        skipped[0] = 0
    cholesky_solve(S_, HP, m, n, L, Kt)  # K^T = S^-1 (P H^T)^T
    for i in range(n):
        for r in range(m):
            x[i] += Kt[r, i] * inn[r, 0]
    joseph(P, Kt, H, Rm, W[5, :n, :n], W[6, :n, :n], W[3, :n, 2 : 2 + m])
    return True


@stage
def joseph(P, Kt, H, Rm, A, AP, KR):
    """``P <- A P A^T + K Rm K^T``, ``A = I - K H`` (``Kt`` = K^T), in place; ``A``, ``AP`` (n x n), ``KR``
    (n x m): work arrays."""
    m, n = H.shape[0], H.shape[1]
    for i in range(n):
        for j in range(n):
            A[i, j] = 1.0 if i == j else 0.0
            for r in range(m):
                A[i, j] -= Kt[r, i] * H[r, j]
    for i in range(n):
        for j in range(n):
            AP[i, j] = 0.0
            for k in range(n):
                AP[i, j] += A[i, k] * P[k, j]
        for c in range(m):
            KR[i, c] = 0.0
            for r in range(m):
                KR[i, c] += Kt[r, i] * Rm[r, c]
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += AP[i, k] * A[j, k]
            for c in range(m):
                s += KR[i, c] * Kt[c, j]
            P[i, j] = s


@stage
def leg_kinematics(Jw, oM, v, normals, radius, cols, contact_rel, centre_rel, base_velocity, Jl):
    """Each wheel's contact point, centre and odometry velocity (:meth:`~lwhr_qp.estimation.legs.LegSensor.kinematics`)
    from Pinocchio's world-frame joint Jacobians ``Jw`` (6, nv) and the wheels' placements ``oM``
    (2, 4, 4), on the configuration the legs' Pinocchio data holds (base at the origin).  ``Jl``
    (2, 6, nv): each wheel joint's Jacobian in its local world-aligned frame (Pinocchio's
    ``getJointJacobian``: the columns ``cols[i]`` of the joints that support it, the linear part at
    the wheel centre).  Returns False where a wheel's axis is parallel to its ground's normal."""
    nv = v.shape[0]
    for i in range(2):
        c, axis = oM[i, 0:3, 3], oM[i, 0:3, 1]
        for k in range(nv):
            for r in range(6):
                Jl[i, r, k] = 0.0
            if cols[i, k]:
                ax, ay, az = Jw[3, k], Jw[4, k], Jw[5, k]
                Jl[i, 0, k] = Jw[0, k] - (c[1] * az - c[2] * ay)  # v_c = v_O + omega x c
                Jl[i, 1, k] = Jw[1, k] - (c[2] * ax - c[0] * az)
                Jl[i, 2, k] = Jw[2, k] - (c[0] * ay - c[1] * ax)
                Jl[i, 3, k], Jl[i, 4, k], Jl[i, 5, k] = ax, ay, az
        p = contact_rel[i]
        if not S.contact_point(c, axis, normals[i], radius, p):
            return False
        centre_rel[i, 0], centre_rel[i, 1], centre_rel[i, 2] = c[0], c[1], c[2]
        vel = np.zeros(6)
        for r in range(6):
            for k in range(nv):
                vel[r] += Jl[i, r, k] * v[k]
        vx, vy, vz, wx, wy, wz = vel[0], vel[1], vel[2], vel[3], vel[4], vel[5]
        rx, ry, rz = p[0] - c[0], p[1] - c[1], p[2] - c[2]
        base_velocity[i, 0] = -(vx + wy * rz - wz * ry)
        base_velocity[i, 1] = -(vy + wz * rx - wx * rz)
        base_velocity[i, 2] = -(vz + wx * ry - wy * rx)
    return True


@stage
def leg_forces(Jl, contact_rel, centre_rel, tau_full, joint_torque, leg_cols, leg_joints, force):
    """Each wheel's ground force (:meth:`~lwhr_qp.estimation.legs.LegSensor.contact_forces`): the
    least-squares ``f`` of ``Jp^T f = tau_full[leg] - joint_torque[leg]`` with ``Jp`` the contact
    point's linear Jacobian on the leg's columns, ``J_lin - [r]x J_ang`` (``r`` contact less centre),
    by its normal equations ``Jp Jp^T f = Jp resid``.  Returns False where they are singular."""
    nl = leg_cols.shape[1]
    Jp, resid = np.empty((3, nl)), np.empty(nl)
    A, b, L, f = np.zeros((3, 3)), np.zeros((3, 1)), np.empty((3, 3)), np.empty((3, 1))
    for i in range(2):
        rx, ry, rz = (contact_rel[i, 0] - centre_rel[i, 0], contact_rel[i, 1] - centre_rel[i, 1],
                      contact_rel[i, 2] - centre_rel[i, 2])  # fmt: skip
        for k in range(nl):
            col = leg_cols[i, k]
            ax, ay, az = Jl[i, 3, col], Jl[i, 4, col], Jl[i, 5, col]
            Jp[0, k] = Jl[i, 0, col] - (ry * az - rz * ay)
            Jp[1, k] = Jl[i, 1, col] - (rz * ax - rx * az)
            Jp[2, k] = Jl[i, 2, col] - (rx * ay - ry * ax)
            resid[k] = tau_full[col] - joint_torque[leg_joints[i, k]]
        for r in range(3):
            b[r, 0] = 0.0
            for k in range(nl):
                b[r, 0] += Jp[r, k] * resid[k]
            for c in range(3):
                A[r, c] = 0.0
                for k in range(nl):
                    A[r, c] += Jp[r, k] * Jp[c, k]
        if not cholesky_solve(A, b, 3, 1, L, f):
            return False
        force[i, 0], force[i, 1], force[i, 2] = f[0, 0], f[1, 0], f[2, 0]
    return True


@stage
def leg_state(quat, rate, joint_pos, joint_vel, k_rev, q_rev, k_cont, q_cont, v_joint, q, v):
    """The legs' configuration and velocity (:meth:`~lwhr_qp.estimation.legs.LegSensor.set_state`):
    the base at the origin in the attitude ``quat`` ``(w, x, y, z)`` with the rate ``rate``, the
    revolute joints' angles at ``q[q_rev] = joint_pos[k_rev]``, the wheels' ``(cos, sin)`` at
    ``q_cont``, ``q_cont + 1``, ``v[v_joint] = joint_vel``."""
    q[3], q[4], q[5], q[6] = quat[1], quat[2], quat[3], quat[0]
    v[3], v[4], v[5] = rate[0], rate[1], rate[2]
    for k in range(k_rev.shape[0]):
        q[q_rev[k]] = joint_pos[k_rev[k]]
    for k in range(k_cont.shape[0]):
        q[q_cont[k]], q[q_cont[k] + 1] = math.cos(joint_pos[k_cont[k]]), math.sin(joint_pos[k_cont[k]])
    for k in range(v_joint.shape[0]):
        v[v_joint[k]] = joint_vel[k]


@stage
def filter_front(first, dt, prm, signals, meas, quat, bias, rate, R, accel_est, x, P, a_body):
    """A period's attitude and prediction (:class:`~lwhr_qp.estimation.filter.FilterEstimator`, steps 1
    and 2).  ``signals``: the gyro, the accelerometer, the joints' positions, velocities and torques,
    copied first into ``meas`` (5, 8: the gyro and the accelerometer its rows 0 and 1, first 3).  "Up" is
    the specific force less the base's acceleration estimated last period; ``R`` the new rotation,
    ``a_body`` the base's acceleration in its own frame."""
    for r in range(5):
        meas[r, 0 : signals[r].shape[0]] = signals[r]
    gyro, accel = meas[0], meas[1]
    if not first and dt > 0.0:
        up = np.empty(3)
        for i in range(3):
            up[i] = accel[i] - (R[0, i] * accel_est[0] + R[1, i] * accel_est[1] + R[2, i] * accel_est[2])
        mahony_step(quat, bias, rate, gyro, up, dt, prm[KP], prm[KI], prm[BAND], prm[G])
    for i in range(3):
        rate[i] = gyro[i] - bias[i]
    quat_rotation(quat, R)
    a_world = np.empty(3)
    for i in range(3):
        a_world[i] = R[i, 0] * accel[0] + R[i, 1] * accel[1] + R[i, 2] * accel[2]
    a_world[2] -= prm[G]
    kf_predict(x, P, a_world, dt, prm[QA], prm[PW2], prm[GW2])
    for i in range(3):
        a_body[i] = R[0, i] * a_world[0] + R[1, i] * a_world[1] + R[2, i] * a_world[2]


@stage
def filter_rates(first, dt, prm, spans, x, centre_rel, normals, joint_vel, rate, joint_acc, ang_acc, jv_prev, w_prev):
    """The map's normal under each wheel's last centre (with a map), and the joints' and the base
    rate's accelerations, differenced and low-passed over ``rate_tau_s`` where ``dt`` > 0."""
    if prm[HAS_MAP] != 0.0 and not first:
        for i in range(2):
            th = T.slope(spans, x[0] + centre_rel[i, 0], x[1] + centre_rel[i, 1])
            normals[i, 0], normals[i, 1], normals[i, 2] = -math.sin(th), 0.0, math.cos(th)
    alpha = dt / (dt + prm[RATE_TAU]) if dt > 0.0 and not first else 0.0
    for k in range(joint_vel.shape[0]):
        if alpha > 0.0:
            joint_acc[k] += alpha * ((joint_vel[k] - jv_prev[k]) / dt - joint_acc[k])
        jv_prev[k] = joint_vel[k]
    for k in range(3):
        if alpha > 0.0:
            ang_acc[k] += alpha * ((rate[k] - w_prev[k]) / dt - ang_acc[k])
        w_prev[k] = rate[k]


@stage
def filter_legs_in(first, dt, prm, spans, x, meas, quat, rate, a_body, legs_i, legs_q, legs_v, legs_a, centre_rel,
                   normals, rates):  # fmt: skip
    """The legs' inputs (steps 3's): their configuration and velocity (:func:`leg_state`; ``legs_i`` (5, 8):
    ``k_rev``, ``q_rev``, ``k_cont``, ``q_cont`` (-1 past their ends) and ``v_index``), the map's normal
    under each wheel's last centre, and their accelerations (``legs_a``): the base's ``a_body``, its
    rate's and the joints', differenced and low-passed over ``rate_tau_s`` (``rates`` (4, 8): the
    joints' accelerations, the rate's (first 3), the last joint velocities and rate)."""
    n_rev, n_cont = 0, 0
    while n_rev < 8 and legs_i[0, n_rev] >= 0:
        n_rev += 1
    while n_cont < 8 and legs_i[2, n_cont] >= 0:
        n_cont += 1
    leg_state(quat, rate, meas[2], meas[3], legs_i[0, :n_rev], legs_i[1, :n_rev], legs_i[2, :n_cont],
              legs_i[3, :n_cont], legs_i[4], legs_q, legs_v)  # fmt: skip
    filter_rates(first, dt, prm, spans, x, centre_rel, normals, meas[3], rate, rates[0], rates[1, 0:3], rates[2],
                 rates[3, 0:3])  # fmt: skip
    for k in range(3):
        legs_a[k], legs_a[3 + k] = a_body[k], rates[1, k]
    for k in range(8):
        legs_a[legs_i[4, k]] = rates[0, k]


@stage
def filter_initialise(prm, spans, contact_rel, x, P):
    """The first period: at rest at ``(X0, Y0)``, on the map's ground (or at height 0)."""
    g = np.zeros(2)
    for i in range(2):
        if prm[HAS_MAP] != 0.0:
            g[i] = T.height(spans, prm[X0] + contact_rel[i, 0], prm[Y0] + contact_rel[i, 1])
    x[0], x[1], x[2] = prm[X0], prm[Y0], ((g[0] - contact_rel[0, 2]) + (g[1] - contact_rel[1, 2])) / 2.0
    x[3], x[4], x[5], x[6], x[7] = 0.0, 0.0, 0.0, g[0], g[1]
    P[:, :] = 0.0
    for k in range(8):
        P[k, k] = P0_DIAG[k]


@stage
def filter_contact(prm, spans, x, force, normals, contact_rel, contact, normal_force):
    """The hysteresis on each leg's normal force, and the map's clearance where there is a map."""
    for i in range(2):
        fn = force[i, 0] * normals[i, 0] + force[i, 1] * normals[i, 1] + force[i, 2] * normals[i, 2]
        normal_force[i] = fn
        on = fn > (prm[F_OFF] if contact[i] != 0.0 else prm[F_ON])
        if on and prm[HAS_MAP] != 0.0:
            ground = T.height(spans, x[0] + contact_rel[i, 0], x[1] + contact_rel[i, 1])
            on = x[2] + contact_rel[i, 2] - ground < prm[CLEARANCE]
        contact[i] = 1.0 if on else 0.0


@stage
def filter_correct(prm, spans, x, P, skipped, contact, base_velocity, contact_rel, W):
    """The Kalman filter's updates from the wheels in contact: the odometry velocity and the base's
    height above the wheel's ground (gated), then, with a map, that ground's height from the map.
    ``W`` (10, 8, 8): the work arrays (:func:`kf_update`'s, then the rows' here)."""
    n = x.shape[0]
    H, Rm, y, Hg, Rg, yg = W[7, 0:4, :n], W[8, 0:4, 0:4], W[9, 0, 0:4], W[7, 4:5, :n], W[8, 4:5, 4:5], W[9, 1, 0:1]
    Rg[0, 0] = prm[MAP_R]
    for i in range(2):
        if contact[i] == 0.0:
            continue
        H[:, :] = 0.0
        Rm[:, :] = 0.0
        for k in range(3):
            H[k, 3 + k], y[k], Rm[k, k] = 1.0, base_velocity[i, k], prm[VEL_R]
        H[3, 2], H[3, 6 + i], y[3], Rm[3, 3] = 1.0, -1.0, -contact_rel[i, 2], prm[HEIGHT_R]
        if not kf_update(x, P, skipped, H, y, Rm, prm[GATE], W):
            continue  # an outlier (a wheel slipping, or on an edge): nor its map height
        if prm[HAS_MAP] != 0.0:
            Hg[0, :] = 0.0
            Hg[0, 6 + i] = 1.0
            yg[0] = T.height(spans, x[0] + contact_rel[i, 0], x[1] + contact_rel[i, 1])
            kf_update(x, P, skipped, Hg, yg, Rg, 0.0, W)


@stage
def filter_back(first, dt, prm, spans, x, P, skipped, force, normals, contact_rel, base_velocity, contact,
                normal_force, accel_est, v_prev, R, q_leg, v_leg, q_out, v_out, W):  # fmt: skip
    """A period's contact estimate, updates and output (:class:`~lwhr_qp.estimation.filter.FilterEstimator`,
    steps 4 and 5): ``q_out``, ``v_out`` in Pinocchio's convention; returns the base's height above
    the ground under it (the map's, else the lower wheel ground's); ``W``: :func:`filter_correct`'s."""
    if first:
        filter_initialise(prm, spans, contact_rel, x, P)
    filter_contact(prm, spans, x, force, normals, contact_rel, contact, normal_force)
    filter_correct(prm, spans, x, P, skipped, contact, base_velocity, contact_rel, W)
    if dt > 0.0:  # the base's acceleration: the filtered velocity's rate, low-passed
        alpha = dt / (dt + prm[ACCEL_TAU])
        for k in range(3):
            accel_est[k] += alpha * ((x[3 + k] - v_prev[k]) / dt - accel_est[k])
    for k in range(3):
        v_prev[k] = x[3 + k]
    q_out[:] = q_leg
    v_out[:] = v_leg
    for k in range(3):
        q_out[k] = x[k]
        v_out[k] = R[0, k] * x[3] + R[1, k] * x[4] + R[2, k] * x[5]
    ground = T.height(spans, x[0], x[1]) if prm[HAS_MAP] != 0.0 else min(x[6], x[7])
    return x[2] - ground


@stage
def estimation_row(q, v, contact, height, qpos_true, qvel_true, row):
    """One raw row of :class:`~lwhr_qp.estimation.metrics.EstimationLog`: the estimate's quaternion
    ``(w, x, y, z)`` (Pinocchio's ``q[3:7]`` is ``(x, y, z, w)``), position, base-frame velocity, height,
    the two contacts, then MuJoCo's ``qpos[0:7]`` and ``qvel[0:3]``."""
    row[0] = q[6]
    for i in range(3):
        row[1 + i], row[4 + i], row[7 + i] = q[3 + i], q[i], v[i]
        row[20 + i] = qvel_true[i]
    row[10], row[11], row[12] = height, contact[0], contact[1]
    for i in range(7):
        row[13 + i] = qpos_true[i]


@stage
def filter_legs_back(first, dt, prm, spans, Jw, oM, legs_v, normals, cols, contact_rel, centre_rel, base_velocity, Jl,
                     tau_full, meas, leg_cols, leg_joints, force, x, P, skipped, contact, normal_force, accel_est,
                     v_prev, R, legs_q, q_out, v_out, W, height):  # fmt: skip
    """:func:`leg_kinematics`, :func:`leg_forces` (on the measured torques, ``meas[4]``) and
    :func:`filter_back` in one pass (:class:`~lwhr_qp.estimation.filter.FilterEstimator`, steps 3 to 5),
    after the legs' Pinocchio passes (``Jw``, ``oM``, ``tau_full``).  Returns 0, 1 where
    :func:`leg_kinematics` fails, 2 where :func:`leg_forces` does (nothing after it run); ``height[0]``:
    :func:`filter_back`'s height."""
    if not leg_kinematics(Jw, oM, legs_v, normals, prm[RADIUS], cols, contact_rel, centre_rel, base_velocity, Jl):
        return 1
    if not leg_forces(Jl, contact_rel, centre_rel, tau_full, meas[4], leg_cols, leg_joints, force):
        return 2
    height[0] = filter_back(first, dt, prm, spans, x, P, skipped, force, normals, contact_rel, base_velocity, contact,
                            normal_force, accel_est, v_prev, R, legs_q, legs_v, q_out, v_out, W)  # fmt: skip
    return 0
