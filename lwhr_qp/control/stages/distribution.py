"""The force distribution's stages (Sec. III-A): the closed form (19)-(21), the terrain frames,
the cone test, the force QP's rows ``P``, ``q``, ``G`` written in place, its answer and the
projection into the cones (docs/PAPER_NOTES.md, "Regularising the force QP").

Vectors are flat: forces ``f = [f1; f2]`` (6,), contacts relative to the CoM ``p = [p1; p2]``
(6,), normals ``n = [n1; n2]`` (6,); terrain frames ``fr`` (2, 3, 3), per wheel the rows
``t, s, n``.  Functions that can fail return an error code (< 0, :data:`ERRORS`), else >= 0.
"""

from __future__ import annotations

import math

from .consts import CONE_TOL, EPS, FEASIBILITY_TOL
from .consts import MIN_CONTACT_SEPARATION_M as MIN_SEPARATION
from .jit import stage
from .task import half_axle

# error codes -> (kind, message); "degenerate" raises DegenerateGeometryError, "input" InvalidInputError
ERRORS = {
    -1: ("degenerate", "wheel axis is parallel to the terrain normal: no rim contact point"),
    -2: ("degenerate", f"contacts are < {MIN_SEPARATION} m apart: the axle line is undefined"),
    -3: ("degenerate", "the axle line is vertical: o_x = o_y x e_z is undefined (eq. 16)"),
    -4: ("degenerate", "p^O_GO,z ~ 0: the CoM lies in the plane of the axle and o_x; the re-set (18) is undefined"),
    -5: ("input", "the wrench or the contacts are not finite (reset_wrench / closed_form_forces)"),
    -6: ("input", "tracked wrench violates the output constraint (re-set it first, eq. 18)"),
    -7: ("degenerate", "wheel axis is vertical: the wheel plane has no downward direction"),
    -8: ("degenerate", "a terrain normal is parallel to the axle: no rolling direction"),
    -9: ("degenerate", "f1z + f2z ~ 0: no vertical load, eq. (23) is singular"),
    -10: ("degenerate", "p1y = p2y: the contacts are not apart sideways, eq. (23) is singular"),
    -11: ("degenerate", "det(A) ~ 0: eq. (23) is singular for this geometry and load"),
    -12: ("degenerate", "sin(theta_o) ~ 0: the reformed map (20) is singular"),
    -13: ("degenerate", "p2 - p1 has zero length: no axle direction"),
    -14: ("input", "a terrain normal is not a finite non-zero 3-vector"),
    -15: ("degenerate", "contact at the CoM's height: f_z cannot be set along p (one contact)"),
    -16: ("degenerate", "contact point at the CoM: no realisable moment (one contact)"),
    -17: ("input", "the single-contact forces are not finite"),
}  # fmt: skip


def raise_for(code: int, where: str = "") -> None:
    """Raise the library's error for a stage's error ``code`` (< 0); ``where`` is added to the message."""
    from ...errors import DegenerateGeometryError, InvalidInputError

    kind, msg = ERRORS[code]
    raise (DegenerateGeometryError if kind == "degenerate" else InvalidInputError)(msg + where)


@stage
def closed_form(w, p, theta_o, out):
    """Eqs. (19)-(21): ``f_O = f_G``, ``mu_O = mu_G - p_GO x f_G`` without its axle component,
    ``delta_f`` at ``theta_o`` from ``delta_p`` in the plane normal to ``mu_O`` (90 deg: the
    minimum-norm ``(mu_O x delta_p) / |delta_p|^2``), ``f_1,2 = (f_O -+ delta_f) / 2`` into ``out``."""
    code, dx, dy, dz, nd = half_axle(p)
    if code != 0:
        return code
    ax, ay, az, bx, by, bz = p[0], p[1], p[2], p[3], p[4], p[5]
    fx, fy, fz, mx, my, mz = w[0], w[1], w[2], w[3], w[4], w[5]
    if not math.isfinite(fx + fy + fz + mx + my + mz):
        return -5
    s = math.sin(theta_o)
    if abs(s) < EPS:
        return -12
    gx, gy, gz = (ax + bx) * 0.5, (ay + by) * 0.5, (az + bz) * 0.5
    mox = mx - (gy * fz - gz * fy)  # mu_O = mu_G - p_GO x f_G   (L^-1 of eq. 14)
    moy = my - (gz * fx - gx * fz)
    moz = mz - (gx * fy - gy * fx)
    px, py, pz = dx / nd, dy / nd, dz / nd
    along = mox * px + moy * py + moz * pz  # mu^O_O,y: not controllable, dropped
    mox, moy, moz = mox - along * px, moy - along * py, moz - along * pz
    # (mu_O x p_hat) / |delta_p|: no 1/|delta_p|^2, which underflows to 0 for huge contacts
    qx, qy, qz = (moy * pz - moz * py) / nd, (moz * px - mox * pz) / nd, (mox * py - moy * px) / nd
    if s != 1.0:  # general theta_o: delta_f = |mu_O|/(|dp| sin) (sin (mu_hat x p_hat) + cos p_hat)
        c = math.cos(theta_o) * math.sqrt(mox * mox + moy * moy + moz * moz) / (nd * s)
        qx, qy, qz = qx + c * px, qy + c * py, qz + c * pz
    out[0], out[1], out[2] = (fx - qx) * 0.5, (fy - qy) * 0.5, (fz - qz) * 0.5  # eq. (21)
    out[3], out[4], out[5] = (fx + qx) * 0.5, (fy + qy) * 0.5, (fz + qz) * 0.5
    if not math.isfinite(out[0] + out[1] + out[2] + out[3] + out[4] + out[5]):
        return -5
    return 0


@stage
def uncontrollable_moment(w, p):
    """``mu^O_O,y`` of (15)-(17): the moment of the wrench ``w`` about the axle line through O."""
    ax, ay, az, bx, by, bz = p[0], p[1], p[2], p[3], p[4], p[5]
    dx, dy, dz = (bx - ax) * 0.5, (by - ay) * 0.5, (bz - az) * 0.5
    nd = math.hypot(math.hypot(dx, dy), dz)
    gx, gy, gz = (ax + bx) * 0.5, (ay + by) * 0.5, (az + bz) * 0.5
    fx, fy, fz, mx, my, mz = w[0], w[1], w[2], w[3], w[4], w[5]
    ux, uy, uz = dx / nd, dy / nd, dz / nd  # o_y first: |mu_O| |delta_p| may overflow where mu_O . o_y does not
    return (mx - (gy * fz - gz * fy)) * ux + (my - (gz * fx - gx * fz)) * uy + (mz - (gx * fy - gy * fx)) * uz


@stage
def terrain_frames(p, n, fr):
    """Per wheel ``(t, s, n)`` into ``fr`` (2, 3, 3): ``u = (p2 - p1) / |p2 - p1|``, ``t = u x n``
    normalised (the rolling direction), ``s = n x t``.  Returns 0, -13, -14 or -8."""
    rx, ry, rz = p[3] - p[0], p[4] - p[1], p[5] - p[2]
    nu = math.sqrt(rx * rx + ry * ry + rz * rz)
    if not math.isfinite(nu) or nu < 1e-9:
        return -13
    ux, uy, uz = rx / nu, ry / nu, rz / nu
    for i in range(2):
        nx, ny, nz = n[3 * i], n[3 * i + 1], n[3 * i + 2]
        nn = math.sqrt(nx * nx + ny * ny + nz * nz)
        if not math.isfinite(nn) or nn < 1e-9:
            return -14
        nx, ny, nz = nx / nn, ny / nn, nz / nn
        tx, ty, tz = uy * nz - uz * ny, uz * nx - ux * nz, ux * ny - uy * nx
        nt = math.sqrt(tx * tx + ty * ty + tz * tz)
        if nt < 1e-6:
            return -8
        tx, ty, tz = tx / nt, ty / nt, tz / nt
        fr[i, 0, 0], fr[i, 0, 1], fr[i, 0, 2] = tx, ty, tz
        fr[i, 1, 0], fr[i, 1, 1], fr[i, 1, 2] = ny * tz - nz * ty, nz * tx - nx * tz, nx * ty - ny * tx
        fr[i, 2, 0], fr[i, 2, 1], fr[i, 2, 2] = nx, ny, nz
    return 0


@stage
def cone_margin(f, i, fr, dirs, cone, f_min, f_max):
    """Wheel ``i``'s smallest slack over its pyramid facets and normal bounds (N); negative: violated."""
    fx, fy, fz = f[3 * i], f[3 * i + 1], f[3 * i + 2]
    ft = fr[i, 0, 0] * fx + fr[i, 0, 1] * fy + fr[i, 0, 2] * fz
    fs = fr[i, 1, 0] * fx + fr[i, 1, 1] * fy + fr[i, 1, 2] * fz
    fn = fr[i, 2, 0] * fx + fr[i, 2, 1] * fy + fr[i, 2, 2] * fz
    worst = -math.inf
    for k in range(dirs.shape[0]):
        worst = max(worst, dirs[k, 0] * ft + dirs[k, 1] * fs)
    return min(cone * fn - worst, fn - f_min, f_max - fn)


@stage
def inside(f, fr, dirs, cone, f_min, f_max):
    """Whether the forces ``f`` lie in every cone and bound (margins >= -CONE_TOL)."""
    for i in range(2):
        if cone_margin(f, i, fr, dirs, cone, f_min, f_max) < -CONE_TOL:
            return False
    return True


@stage
def project_into_cones(f, fr, dirs, cone, f_min, f_max, out):
    """Each normal force clamped into ``[f_min, f_max]``, the tangential part scaled into the pyramid."""
    for i in range(2):
        t0, t1, t2 = fr[i, 0, 0], fr[i, 0, 1], fr[i, 0, 2]
        s0, s1, s2 = fr[i, 1, 0], fr[i, 1, 1], fr[i, 1, 2]
        n0, n1, n2 = fr[i, 2, 0], fr[i, 2, 1], fr[i, 2, 2]
        f0, f1, f2 = f[3 * i], f[3 * i + 1], f[3 * i + 2]
        fn = min(max(n0 * f0 + n1 * f1 + n2 * f2, f_min), f_max)
        ft, fs = t0 * f0 + t1 * f1 + t2 * f2, s0 * f0 + s1 * f1 + s2 * f2
        worst = -math.inf
        for k in range(dirs.shape[0]):
            worst = max(worst, dirs[k, 0] * ft + dirs[k, 1] * fs)
        scale = 1.0 if worst <= cone * fn else max(0.0, cone * fn / worst)
        out[3 * i] = fn * n0 + scale * (ft * t0 + fs * s0)
        out[3 * i + 1] = fn * n1 + scale * (ft * t1 + fs * s1)
        out[3 * i + 2] = fn * n2 + scale * (ft * t2 + fs * s2)


@stage
def wheel_cone(fr, i, dirs, cone, G, r_facet, r_max, r_min, col):
    """Wheel ``i``'s linearised pyramid over its force's columns ``col .. col + 2`` of ``G``: the
    facet rows ``(c_k t + s_k s) - c n`` from row ``r_facet`` (``dirs`` the facets' ``(c_k, s_k)``,
    ``c`` = ``cone`` the apothem, ``t, s, n`` = ``fr[i]``), ``n`` at row ``r_max`` (``n . f_i <= f_max``)
    and ``-n`` at ``r_min`` (``-n . f_i <= -f_min``).  The force QP's and the whole-body QP's cone rows."""
    for kf in range(dirs.shape[0]):
        ck, sk = dirs[kf, 0], dirs[kf, 1]
        for k in range(3):
            G[r_facet + kf, col + k] = ck * fr[i, 0, k] + sk * fr[i, 1, k] - cone * fr[i, 2, k]
    for k in range(3):
        G[r_max, col + k] = fr[i, 2, k]
        G[r_min, col + k] = -fr[i, 2, k]


@stage
def cone_rows(fr, dirs, cone, G):
    """Per wheel its facet rows (:func:`wheel_cone`), then ``n_i . f_i <= f_max`` and
    ``-n_i . f_i <= -f_min``: ``G``'s first ``2 N + 4`` rows over ``[f1; f2]``."""
    nf = dirs.shape[0]
    b0 = 2 * nf
    for i in range(2):
        wheel_cone(fr, i, dirs, cone, G, i * nf, b0 + i, b0 + 2 + i, 3 * i)
        other = 3 * (1 - i)  # the other wheel's columns of wheel i's rows
        for row in range(i * nf, (i + 1) * nf):
            G[row, other], G[row, other + 1], G[row, other + 2] = 0.0, 0.0, 0.0
        for row in (b0 + i, b0 + 2 + i):
            G[row, other], G[row, other + 1], G[row, other + 2] = 0.0, 0.0, 0.0


@stage
def qp_cost(lam, p, w, sqw, A, Pm, qv):
    """The force QP's cost ``1/2 |W (G_C f - lambda)|^2 + 1/2 w_int (n . f)^2 + 1/2 eps |f|^2`` as
    ``P = A^T A``, ``q = -(W G_C)^T W lambda`` with ``A = [W G_C; sqrt(w_int) n^T; sqrt(eps) I]``
    (rows 0-12 of ``A``; rows 0-2 and 7-12 are constant, rows 3-6 written here)."""
    ax, ay, az, bx, by, bz = p[0], p[1], p[2], p[3], p[4], p[5]
    rx, ry, rz = bx - ax, by - ay, bz - az
    w3, w4, w5 = w[3], w[4], w[5]
    k = sqw / math.sqrt(2.0 * (rx * rx + ry * ry + rz * rz))  # sqrt(w_int) n, n unit in null(G_C)
    A[3, 0], A[3, 1], A[3, 2], A[3, 3], A[3, 4], A[3, 5] = 0.0, -az * w3, ay * w3, 0.0, -bz * w3, by * w3
    A[4, 0], A[4, 1], A[4, 2], A[4, 3], A[4, 4], A[4, 5] = az * w4, 0.0, -ax * w4, bz * w4, 0.0, -bx * w4
    A[5, 0], A[5, 1], A[5, 2], A[5, 3], A[5, 4], A[5, 5] = -ay * w5, ax * w5, 0.0, -by * w5, bx * w5, 0.0
    A[6, 0], A[6, 1], A[6, 2] = -rx * k, -ry * k, -rz * k
    A[6, 3], A[6, 4], A[6, 5] = rx * k, ry * k, rz * k
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for r in range(13):
                acc += A[r, i] * A[r, j]
            Pm[i, j] = acc
    for j in range(6):
        acc = 0.0
        for r in range(6):
            acc += A[r, j] * (-w[r] * lam[r])
        qv[j] = acc


@stage
def torque_map(jac, v_col, T):
    """``T`` (actuators x 6) with ``tau = T f``: eq. (22) with ``f_C = -f``, ``tau = -(J_BC,i - J_G)^T f_i``
    per wheel on the material contacts' Jacobians (``jac`` rows 3-8) and the CoM's (rows 0-2), at the
    actuators' columns ``v_col`` of Pinocchio's ``v``."""
    for a in range(v_col.shape[0]):
        c = v_col[a]
        for i in range(2):
            for k in range(3):
                T[a, 3 * i + k] = -(jac[3 + 3 * i + k, c] - jac[k, c])


@stage
def torque_rows(T, r0, G):
    """The torque-limit rows ``-tau_max <= T f <= tau_max`` of ``G``: ``T`` from row ``r0``, then ``-T``."""
    na = T.shape[0]
    for a in range(na):
        for k in range(6):
            G[r0 + a, k] = T[a, k]
            G[r0 + na + a, k] = -T[a, k]


@stage
def within_torque(T, f, lim):
    """Whether the forces ``f`` need no torque beyond the limits: ``|T f| <= lim + FEASIBILITY_TOL``."""
    for a in range(T.shape[0]):
        tau = 0.0
        for k in range(6):
            tau += T[a, k] * f[k]
        if not abs(tau) <= lim[a] + FEASIBILITY_TOL:
            return False
    return True


@stage
def qp_rows(b, lam, p, dirs, A, G, Pm, qv):
    """The force QP for the tracked wrench ``lam`` on the terrain frames ``b.frames``
    (:func:`terrain_frames`): ``G``'s cone and bound rows (and with ``b.tl`` the torque-limit rows of
    ``b.tmap``), the output constraint's check (17), ``P`` and ``q``.  Returns 0, or -6 (the wrench
    violates the output constraint)."""
    cone_rows(b.frames, dirs, b.cone, G)
    if b.tl != 0.0:
        torque_rows(b.tmap, 2 * dirs.shape[0] + 4, G)
    big = 1.0
    for k in range(6):
        big = max(big, abs(lam[k]))
    if abs(uncontrollable_moment(lam, p)) > b.otol * big:
        return -6
    qp_cost(lam, p, b.w, b.sqw, A, Pm, qv)
    return 0


@stage
def free_fx_cost(lam, p, w_int, eps, w2, Pm, qv, Aeq):
    """The force QP with ``f_G,x`` free (formulation ``free_fx``), ``x = [f; lambda]`` (12): ``P`` =
    blockdiag(``w_int n n^T + eps I``, ``W^2 + eps I``) with ``n = [-u; u] / sqrt(2)`` (null(G_C)), ``q = [0;
    -W^2 lam]`` (``lam``: the set wrench, ``w2``: ``W^2``'s diagonal), and the equalities ``Aeq x = 0``:
    ``G_C f - lambda = 0`` (13) and ``y . lambda = mu^O_O,y(lambda) = 0`` (17), ``y = [p_GO x u; u]``
    (redundant with the first: rank 6 of 7)."""
    ax, ay, az, bx, by, bz = p[0], p[1], p[2], p[3], p[4], p[5]
    ux, uy, uz = bx - ax, by - ay, bz - az
    k = 1.0 / math.sqrt(2.0 * (ux * ux + uy * uy + uz * uz))
    n = (-ux * k, -uy * k, -uz * k, ux * k, uy * k, uz * k)
    for i in range(12):
        qv[i] = 0.0
        for j in range(12):
            Pm[i, j] = 0.0
    for i in range(6):
        for j in range(6):
            Pm[i, j] = w_int * (n[i] * n[j])
        Pm[i, i] += eps
        Pm[6 + i, 6 + i] = w2[i] + eps
        qv[6 + i] = -(w2[i] * lam[i])
    for r in range(7):
        for j in range(12):
            Aeq[r, j] = 0.0
    for r in range(3):  # G_C = [I I; [p1]x [p2]x], then -I
        Aeq[r, r], Aeq[r, 3 + r] = 1.0, 1.0
    Aeq[3, 1], Aeq[3, 2], Aeq[3, 4], Aeq[3, 5] = -az, ay, -bz, by
    Aeq[4, 0], Aeq[4, 2], Aeq[4, 3], Aeq[4, 5] = az, -ax, bz, -bx
    Aeq[5, 0], Aeq[5, 1], Aeq[5, 3], Aeq[5, 4] = -ay, ax, -by, bx
    for r in range(6):
        Aeq[r, 6 + r] = -1.0
    nu = math.sqrt(ux * ux + uy * uy + uz * uz)
    vx, vy, vz = ux / nu, uy / nu, uz / nu
    gx, gy, gz = (ax + bx) / 2.0, (ay + by) / 2.0, (az + bz) / 2.0
    Aeq[6, 6], Aeq[6, 7], Aeq[6, 8] = gy * vz - gz * vy, gz * vx - gx * vz, gx * vy - gy * vx
    Aeq[6, 9], Aeq[6, 10], Aeq[6, 11] = vx, vy, vz


@stage
def free_fx_rows(b, lam, dirs, G, Pm, qv, Aeq):
    """The ``free_fx`` QP for the set wrench ``lam`` on the terrain frames ``b.frames``: ``G``'s cone and bound
    rows over ``f`` (its columns 6-11 stay 0; with ``b.tl`` the torque-limit rows), :func:`free_fx_cost`."""
    cone_rows(b.frames, dirs, b.cone, G)
    if b.tl != 0.0:
        torque_rows(b.tmap, 2 * dirs.shape[0] + 4, G)
    free_fx_cost(lam, b.prel, b.w_int, b.eps, b.w2, Pm, qv, Aeq)
    return 0


@stage
def equality_residual(Aeq, beq, x):
    """``max |Aeq x - beq|`` (inf where ``x`` is not finite)."""
    r = 0.0
    for i in range(Aeq.shape[0]):
        acc = 0.0
        for j in range(Aeq.shape[1]):
            acc += Aeq[i, j] * x[j]
        e = abs(acc - beq[i])
        if not math.isfinite(e):
            return math.inf
        r = max(r, e)
    return r


@stage
def qp_answer(b, G, h, x, found, dirs):
    """The force QP's answer: ``x`` into ``b.grf`` if found and feasible (``b.resid``: its largest
    ``G x - h``), else ``b.fclosed`` projected into the cones.  Returns 1 if the QP answered, 0 on a
    fallback."""
    resid = math.inf
    s = 0.0
    for k in range(x.shape[0]):
        s += x[k]
    if x.shape[0] >= 6 and math.isfinite(s):
        resid = 0.0
        for r in range(G.shape[0]):
            g = 0.0
            for k in range(6):
                g += G[r, k] * x[k]
            resid = max(resid, g - h[r])
    b.resid = resid
    if found and resid <= FEASIBILITY_TOL * b.h_scale:
        for k in range(6):
            b.grf[k] = x[k]
        return 1
    project_into_cones(b.fclosed, b.frames, dirs, b.cone, b.f_min, b.f_max, b.grf)
    return 0


@stage
def single_contact(lam, p, j, out):
    """The GRFs ``[f1; f2]`` (into ``out``) with all the load on wheel ``j`` at ``p_j`` (``p``: both
    contacts relative to the CoM, (6,)): ``f = (mu_perp x p_j) / |p_j|^2 + alpha p_j`` with ``mu_perp``
    the wrench's moment without its component along ``p_j`` and ``alpha`` such that ``f_z = f_G,z``
    (:mod:`lwhr_qp.control.distribution.single`); the other wheel's force is zero.  Returns 0, -15,
    -16 or -17."""
    px, py, pz = p[3 * j], p[3 * j + 1], p[3 * j + 2]
    if abs(pz) < 1e-6:
        return -15
    pp = px * px + py * py + pz * pz
    if not (math.isfinite(pp) and pp > 1e-12):
        return -16
    k = (lam[3] * px + lam[4] * py + lam[5] * pz) / pp
    mx, my, mz = lam[3] - k * px, lam[4] - k * py, lam[5] - k * pz
    f0x, f0y, f0z = (my * pz - mz * py) / pp, (mz * px - mx * pz) / pp, (mx * py - my * px) / pp
    a = (lam[2] - f0z) / pz
    for r in range(6):
        out[r] = 0.0
    out[3 * j], out[3 * j + 1], out[3 * j + 2] = f0x + a * px, f0y + a * py, f0z + a * pz
    if not math.isfinite(out[3 * j] + out[3 * j + 1] + out[3 * j + 2]):
        return -17
    return 0
