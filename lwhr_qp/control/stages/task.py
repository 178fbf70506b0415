"""The task layer's stages (Sec. III): eqs. (29)-(31), the set / re-set (18), the forward command
of Sec. IV-B, eq. (23) and the position task (32), for any heading ``psi`` of the local frame
``R_L = Rz(psi)`` (``b.cos_psi``, ``b.sin_psi``).

Each function takes the back record ``b`` (:mod:`~lwhr_qp.control.stages.back_record`) and plain
arrays; they run as Python or compiled (:mod:`~lwhr_qp.control.stages.jit`).  Functions that can
fail return an error code (< 0, :data:`lwhr_qp.control.stages.distribution.ERRORS`), else 0.
"""

from __future__ import annotations

import math

from ... import params as P
from .consts import EPS
from .consts import MIN_CONTACT_SEPARATION_M as MIN_SEPARATION
from .jit import stage

GRAVITY = P.GRAVITY_MPS2


@stage
def height_pd(b, ground, comz, vz, vz_d):
    """Eq. (29): ``f_G,z = K_P,z (z_d - z) + K_D,z (vz_d - vz) + m g``, ``z_d = ground + b.z_d``
    (``vz_d``: 0 for the paper, the ground's rise rate for the friction-aware layer); with ``b.ki_z``
    > 0 (not the paper's) also ``+ K_I,z s``, ``s`` the integral of ``z_d - z`` over the calls (one per
    control period, ``b.dt``), kept within ``+-b.z_int_max`` (``b.z_int``)."""
    z_d = ground + b.z_d
    b.z_target = z_d
    e = z_d - comz
    f = b.kp_z * e + b.kd_z * (vz_d - vz) + b.mass * GRAVITY
    if b.ki_z > 0.0:  # not in the paper (Gains.ki_z): + K_I,z times the error's integral, bounded (anti-windup)
        lim = b.z_int_max
        b.z_int = min(lim, max(-lim, b.z_int + b.dt * e))
        f += b.ki_z * b.z_int
    return f


@stage
def landing_support(fade, height_error, vz, kp, kd):
    """The landing support on ``f_G,z``: ``fade (K_P max(0, z_d - z) + K_D max(0, -v_z))``
    (:func:`lwhr_qp.control.flight.landing_damping_force`)."""
    return fade * (kp * max(0.0, height_error) + kd * max(0.0, -vz))


@stage
def orientation_pd(b, RB, omega):
    """Eqs. (30)-(31): ``R~_B = R_L^T R_B``, ``phi = euler_zyx(R~_B^T)`` (``R_d = I``) into ``b.phi``,
    ``mu_G = R_L (K_P,o phi - K_D,o R_L^T omega)`` into ``b.wset[3:6]``."""
    c, s = b.cos_psi, b.sin_psi
    t00 = c * RB[0, 0] + s * RB[1, 0]  # R~_B = R_L^T R_B, the entries euler_zyx reads
    t01 = c * RB[0, 1] + s * RB[1, 1]
    t02 = c * RB[0, 2] + s * RB[1, 2]
    t12 = -s * RB[0, 2] + c * RB[1, 2]
    t22 = RB[2, 2]
    p0 = math.atan2(t12, t22)  # euler_zyx(R~^T): (atan2(r21, r22), asin(-r20), atan2(r10, r00)) of R~^T
    p1 = math.asin(max(-1.0, min(1.0, -t02)))
    p2 = math.atan2(t01, t00)
    phi, kp, kd, ws = b.phi, b.kp_o, b.kd_o, b.wset  # (one view each: a field read builds an array)
    phi[0], phi[1], phi[2] = p0, p1, p2
    w0 = c * omega[0] + s * omega[1]  # R_L^T omega
    w1 = -s * omega[0] + c * omega[1]
    w2 = omega[2]
    l0 = kp[0] * p0 - kd[0] * w0
    l1 = kp[1] * p1 - kd[1] * w1
    l2 = kp[2] * p2 - kd[2] * w2
    ws[3], ws[4], ws[5] = c * l0 - s * l1, s * l0 + c * l1, l2


@stage
def preview_bias(b, drop_ahead):
    """The drop preview (docs/FLIGHT.md): with a drop ahead, the pitch bias ``R_L [0, bias, 0]`` on
    (31) in ``b.wset`` and the shift of (23) in ``b.shift_now`` (0 without)."""
    b.shift_now = 0.0
    if drop_ahead:
        b.wset[3] += -b.sin_psi * b.bias
        b.wset[4] += b.cos_psi * b.bias
        b.shift_now = b.shift


@stage
def relative_to_com(com, contacts, prel):
    """``p_i = p_GCi`` of eq. (13): the contacts ``contacts`` (6,, world) relative to the CoM, into ``prel`` (6,)."""
    for i in range(2):
        for k in range(3):
            prel[3 * i + k] = contacts[3 * i + k] - com[k]


@stage
def relative_contacts(b, com, contacts):
    """``p_i = p_GCi`` (world, ``b.prel``: :func:`relative_to_com`) and in the local frame (``b.qloc``);
    ``contacts`` (6,)."""
    c, s = b.cos_psi, b.sin_psi
    prel, qloc = b.prel, b.qloc
    relative_to_com(com, contacts, prel)
    for i in range(2):
        x, y, z = prel[3 * i], prel[3 * i + 1], prel[3 * i + 2]
        qloc[3 * i], qloc[3 * i + 1], qloc[3 * i + 2] = c * x + s * y, -s * x + c * y, z


@stage
def half_axle(p):
    """``delta_p / 2 = (p_2 - p_1) / 2`` of the contacts ``p`` (6,: ``[p_1; p_2]`` relative to the CoM) and
    its norm, after the checks (18) and (19)-(21) share: ``(code, dx, dy, dz, |d|)`` with code 0, -5 (not
    finite) or -2 (the contacts closer than ``MIN_CONTACT_SEPARATION_M``: no axle line)."""
    ax, ay, az, bx, by, bz = p[0], p[1], p[2], p[3], p[4], p[5]
    if not math.isfinite(ax + ay + az + bx + by + bz):
        return -5, 0.0, 0.0, 0.0, 0.0
    dx, dy, dz = (bx - ax) * 0.5, (by - ay) * 0.5, (bz - az) * 0.5
    nd = math.hypot(math.hypot(dx, dy), dz)
    if 2.0 * nd < MIN_SEPARATION:
        return -2, dx, dy, dz, nd
    return 0, dx, dy, dz, nd


@stage
def reset_wrench(w, p, out):
    """Eq. (18), set and re-set, corrected (docs/PAPER_NOTES.md, erratum 1): ``out`` = the set
    wrench ``w`` with ``f^O_G,x = (mu^O_G,y + p^O_GO,x f^O_G,z) / p^O_GO,z`` along ``o_x``
    (``f_G,z`` and ``mu_G`` kept).  ``p`` (6,): the contacts relative to the CoM.  Returns 0, or
    -5 (not finite), -2 (contacts together), -3 (vertical axle), -4 (``p^O_GO,z`` ~ 0)."""
    code, dx, dy, dz, nd = half_axle(p)
    if code != 0:
        return code
    ax, ay, az, bx, by, bz = p[0], p[1], p[2], p[3], p[4], p[5]
    fz, mx, my, mz = w[2], w[3], w[4], w[5]
    if not math.isfinite(w[0] + w[1] + fz + mx + my + mz):
        return -5
    oy0, oy1, oy2 = dx / nd, dy / nd, dz / nd
    nx = math.hypot(oy0, oy1)
    if nx < EPS:
        return -3
    ox0, ox1 = oy1 / nx, -oy0 / nx  # o_x = o_y x e_z, normalised; o_x,z = 0
    oz0, oz1, oz2 = ox1 * oy2, -ox0 * oy2, ox0 * oy1 - ox1 * oy0  # o_z = o_x x o_y
    gx, gy, gz = (ax + bx) * 0.5, (ay + by) * 0.5, (az + bz) * 0.5
    p_o_x = ox0 * gx + ox1 * gy  # p^O_GO = R_O^T p_GO
    p_o_z = oz0 * gx + oz1 * gy + oz2 * gz
    if abs(p_o_z) < EPS:
        return -4
    mu_o_y = oy0 * mx + oy1 * my + oy2 * mz  # mu^O_G,y
    f_o_x = (mu_o_y + p_o_x * (oz2 * fz)) / p_o_z  # eq. (18), corrected; f^O_G,z = o_z,z f_G,z
    if not math.isfinite(f_o_x):
        return -5
    out[0], out[1], out[2], out[3], out[4], out[5] = f_o_x * ox0, f_o_x * ox1, fz, mx, my, mz
    return 0


@stage
def task_wrench(b, ground, com, vcom, vz_d, RB, omega, contacts, drop_ahead, landing):
    """Eqs. (29)-(31), the drop preview and (18): ``b.wset``, ``b.wrench``, ``b.phi``, ``b.prel``.

    ``landing``: the landing support's fade (0: none), added to ``f_G,z`` on the height error
    ``z_d - z``; with ``b.land_sink`` >= 0 (the whole-body QP's ``LANDING_SINK_M``) only once the CoM
    has sunk more than that below ``z_d``, on the sink beyond it (``Controller.step``).  Returns
    :func:`reset_wrench`'s code."""
    f_gz = height_pd(b, ground, com[2], vcom[2], vz_d)
    if landing > 0.0:
        e, sink = b.z_target - com[2], b.land_sink
        if sink >= 0.0:
            e -= sink
        if sink < 0.0 or e > 0.0:
            f_gz += landing_support(landing, e, vcom[2], b.kp_land, b.kd_land)
    orientation_pd(b, RB, omega)
    preview_bias(b, drop_ahead)
    ws = b.wset
    ws[0], ws[1], ws[2] = 0.0, 0.0, f_gz
    relative_contacts(b, com, contacts)
    return reset_wrench(b.wset, b.prel, b.wrench)


@stage
def forward_command(b, vx):
    """Sec. IV-B: ``f*_G,x = k_D,x (v_d - v_x) - a`` with ``a`` the low-pass CoM x-acceleration
    (the state ``b.accel``, ``b.prev_vx``); the paper's "- a" has ``accel_fb`` = 1 N s^2/m.  With
    ``b.ki_x`` > 0 (not the paper's) also ``+ K_I,x s``, ``s`` the integral of ``v_d - v_x`` (the
    position error of a standing robot), kept within ``+-b.x_int_max`` (``b.x_int``)."""
    if b.has_prev != 0.0:
        a_raw = (vx - b.prev_vx) / b.dt
        b.accel += b.alpha * (a_raw - b.accel)
    b.prev_vx, b.has_prev = vx, 1.0
    f = b.kd_x * (b.v_d - vx) - b.accel_fb * b.accel
    if b.ki_x > 0.0:  # not in the paper (Gains.ki_x): + K_I,x times the velocity error's integral, bounded
        lim = b.x_int_max
        b.x_int = min(lim, max(-lim, b.x_int + b.dt * (b.v_d - vx)))
        f += b.ki_x * b.x_int
    b.fstar = f
    return f


@stage
def eq23(F, D, My, Mz, mf1z, mf2z, f1y, f2y, p1z, p2z, p1y, p2y, out):
    """Eq. (23) for ``(f*_1x, f*_2x, p*_1x, p*_2x)`` into ``out`` (4,); ``mf_iz = -f_iz``.  Returns 0,
    or -9 (no vertical load), -10 (contacts not apart sideways), -11 (singular determinant)."""
    fz_sum = -(mf1z + mf2z)
    if abs(fz_sum) < EPS:
        return -9
    if abs(p1y - p2y) < EPS:
        return -10
    # eliminate f*_2x = F - f*_1x and p*_2x = p*_1x + D: a 2x2 system in (f*_1x, p*_1x)
    a11, a12, a21, a22 = p1z - p2z, mf1z + mf2z, p2y - p1y, f1y + f2y
    det = a11 * a22 - a12 * a21
    if abs(det) < EPS * max(1.0, abs(a12 * a21)):
        return -11
    r1 = My - p2z * F - mf2z * D
    r2 = Mz + p2y * F - f2y * D
    f1x = (r1 * a22 - a12 * r2) / det
    p1x = (a11 * r2 - a21 * r1) / det
    out[0], out[1], out[2], out[3] = f1x, F - f1x, p1x, p1x + D
    return 0


@stage
def contact_targets(b, f, f_star):
    """Eq. (23) in the local frame with ``delta*_x = 0`` on the forces ``f`` (6, world): ``b.pxd``,
    shifted by ``b.shift_now``; where (23) is singular the positions are held."""
    c, s = b.cos_psi, b.sin_psi
    q, lam, pxd = b.qloc, b.wrench, b.pxd
    f1y, f2y = -s * f[0] + c * f[1], -s * f[3] + c * f[4]  # R_L^T f_i, y
    my, mz = -s * lam[3] + c * lam[4], lam[5]  # R_L^T mu_G, y and z
    x = b.x23
    code = eq23(f_star, 0.0, my, mz, -f[2], -f[5], f1y, f2y, q[2], q[5], q[1], q[4], x)
    if code == 0:
        pxd[0], pxd[1] = x[2] + b.shift_now, x[3] + b.shift_now
    else:
        pxd[0], pxd[1] = q[0], q[3]


@stage
def position_task(b, jac, v, vcom):
    """Eq. (32) in the local frame on the geometric contacts (``jac`` rows 9-14, velocities
    relative to the CoM): ``f_p = R_L (K_P,i (p* - p) - K_D,i R_L^T v_rel)`` into ``b.fp`` (world), plus
    ``b.fp_offset`` (``Controller.position_task_offset_n``, the decoupling study's extra force; else 0)."""
    c, s = b.cos_psi, b.sin_psi
    vg, kp, kd, pxd, q, fp, off = b.vgeo, b.kp_i, b.kd_i, b.pxd, b.qloc, b.fp, b.fp_offset
    nv = v.shape[0]
    for r in range(6):
        acc = 0.0
        for j in range(nv):
            acc += jac[9 + r, j] * v[j]
        vg[r] = acc
    for i in range(2):
        ux = vg[3 * i] - vcom[0]
        uy = vg[3 * i + 1] - vcom[1]
        uz = vg[3 * i + 2] - vcom[2]
        lx, ly = c * ux + s * uy, -s * ux + c * uy
        e = pxd[i] - q[3 * i]
        fx = kp[0] * e - kd[0] * lx
        fy = kp[1] * 0.0 - kd[1] * ly
        fz = kp[2] * 0.0 - kd[2] * uz
        j = 3 * i
        fp[j], fp[j + 1], fp[j + 2] = c * fx - s * fy + off[j], s * fx + c * fy + off[j + 1], fz + off[j + 2]
