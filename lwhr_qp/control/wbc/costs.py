"""The whole-body QP's cost: least-squares task rows ``w |A_t x - b_t|^2``, one function per block.

Each function writes its rows of ``At``, ``bt`` and their weights ``wt`` at the first row the
:class:`lwhr_qp.control.wbc.layout.RowLayout` gives it; :func:`normal_equations` turns the
rows into the QP's ``P = A_t^T W A_t + reg I`` and ``q = -A_t^T W b_t``.  ``T``, ``R``, ``Pa``
are the records of the terms, the references and the parameters.  Stages: plain Python that
numba compiles (:mod:`lwhr_qp.control.stages.jit`).  A new cost term is a function here, one entry in
:data:`TASK_BLOCKS` and one call in :func:`cost_terms` (its weights: ``formulations/wbc.toml``).
"""

from __future__ import annotations

import math

import numpy as np

from ..stages.jit import stage
from .layout import NV, Block

LATERAL_SERVO_CLEARANCE_M = 0.05  # CHOICE: an airborne rim's sideways servo fades in below 5 cm
_SQRT_HALF = math.sqrt(0.5)

# the task rows, in their order; each block's function is below, called by cost_terms
TASK_BLOCKS = (
    Block("wrench", lambda s: 6),
    Block("internal", lambda s: 1),
    Block("orientation", lambda s: 3),
    Block("posture", lambda s: s.n_post),
    Block("wheel", lambda s: 4, per_wheel=True),  # eq. (32) in contact; the airborne wheel's rows
)


@stage
def _dot3(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@stage
def _dot3v(row, v):
    """``row . v`` over the generalized velocity, summed in index order."""
    s = 0.0
    for j in range(v.shape[0]):
        s += row[j] * v[j]
    return s


@stage
def wrench_tracking(T, R, Pa, At, bt, wt, r):
    """``G_C f = lambda`` (eq. 13) with the re-set wrench (18), weighted per force and moment (6 rows)."""
    At[r : r + 6, :] = 0.0
    for k in range(3):
        At[r + k, NV + k] = 1.0
        At[r + k, NV + 3 + k] = 1.0
    pts, com = T.points, T.com
    for i in range(2):  # the moment rows [p_i]x, p_i the contact relative to the CoM
        x, y, z = (pts[i, 0] - com[0], pts[i, 1] - com[1], pts[i, 2] - com[2])
        c = NV + 3 * i
        At[r + 3, c + 1], At[r + 3, c + 2] = -z, y
        At[r + 4, c], At[r + 4, c + 2] = z, -x
        At[r + 5, c], At[r + 5, c + 1] = -y, x
    bt[r : r + 6] = R.wrench
    wt[r : r + 3] = Pa.wrench_force
    wt[r + 3 : r + 6] = Pa.wrench_moment


@stage
def internal_force(T, Pa, At, bt, wt, r):
    """The internal force along the axle spans null(G_C): regularised on its own (docs/WBC.md), 1 row."""
    pts, com = T.points, T.com
    p1 = (pts[0, 0] - com[0], pts[0, 1] - com[1], pts[0, 2] - com[2])
    p2 = (pts[1, 0] - com[0], pts[1, 1] - com[1], pts[1, 2] - com[2])
    ux, uy, uz = p2[0] - p1[0], p2[1] - p1[1], p2[2] - p1[2]
    nu = math.sqrt(ux * ux + uy * uy + uz * uz) / _SQRT_HALF  # u / |u| / sqrt(2)
    At[r, :] = 0.0
    At[r, NV], At[r, NV + 1], At[r, NV + 2] = -ux / nu, -uy / nu, -uz / nu
    At[r, NV + 3], At[r, NV + 4], At[r, NV + 5] = ux / nu, uy / nu, uz / nu
    bt[r] = 0.0
    wt[r] = Pa.w_int


@stage
def base_orientation(T, R, Pa, both_down, At, bt, wt, r):
    """Base angular acceleration ``R_B v_dot[3:6] = mu_G / diag(I_G)`` (eqs. 30-31), as rows along
    the heading frame ``E``: the heading ``d``, its left ``(-d_y, d_x, 0)`` and world z (3 rows).

    The target is a free rigid body's response to the set moment.  With both wheels down the body
    cannot roll as one rigid body about the heading (one wheel would leave the ground), and the roll
    row's target contradicts the wrench rows, which carry the same PD as the moment (18) through the
    whole dynamics: it weighs ``orientation_roll_two_wheels`` then.  That ships equal to
    ``orientation``: at 0 the paper course's roll fell but held-out courses were lost (docs/WBC.md,
    "Roll with both wheels down")."""
    d = R.heading
    E = ((d[0], d[1], d[2]), (-d[1], d[0], 0.0), (0.0, 0.0, 1.0))
    RB, mu, inertia = T.R_B, R.wrench[3:], Pa.inertia
    a = (mu[0] / inertia[0], mu[1] / inertia[1], mu[2] / inertia[2])  # the free body's response
    At[r : r + 3, :] = 0.0
    for k in range(3):
        e = E[k]
        At[r + k, 3:6] = e[0] * RB[0] + e[1] * RB[1] + e[2] * RB[2]  # d/dt (R_B w_local) = R_B w_dot_local
        bt[r + k] = e[0] * a[0] + e[1] * a[1] + e[2] * a[2]
    wt[r : r + 3] = Pa.orientation
    if both_down:
        wt[r] = Pa.orientation_roll_two_wheels


@stage
def posture_weight(Pa, a0, a1, leg, roll):
    """The posture row's weight for a joint of ``leg`` (``roll``: its hip roll; docs/WBC.md).

    An airborne leg's hip roll weighs ``airborne_hip_roll``: at the posture weight the QP swung the
    free leg out to its roll limit (0.5 rad) and it landed there, unable to take load; its pitch and
    knee have none (they belong to the touchdown task, which the posture's damping would hold back).
    With both wheels down the pitch and knee rows weigh ``posture_pitch_knee_two_wheels``: a grounded
    leg's three joints place its wheel centre relative to the base one-to-one (no null space), and at
    the posture weight these rows outweighed every task and held the body at a roll after a landing.
    It ships equal to ``posture``: at 0 the paper course's roll fell, but the friction-aware layer's
    landing slip at mu = 0.35 rose past its 0.5 m/s aim (docs/WBC.md, "Roll with both wheels down")."""
    down = a0 if leg == 0 else a1
    if not down:
        return Pa.airborne_hip_roll if roll else 0.0
    if a0 and a1 and not roll:
        return Pa.posture_pitch_knee_two_wheels
    return Pa.posture


@stage
def leg_posture(T, Pa, a0, a1, At, bt, wt, r):
    """Each leg joint PD towards home (one row per joint), weighted by :func:`posture_weight`."""
    kp, kd, q, v = Pa.posture_kp, Pa.posture_kd, T.q, T.v
    ivs, iqs, home, legs, rolls = Pa.post_iv, Pa.post_iq, Pa.post_home, Pa.post_leg, Pa.post_roll
    for k in range(Pa.n_post):
        iv = ivs[k]
        At[r + k, :] = 0.0
        At[r + k, iv] = 1.0
        bt[r + k] = kp * (home[k] - q[iqs[k]]) - kd * v[iv]
        wt[r + k] = posture_weight(Pa, a0, a1, legs[k], rolls[k])


@stage
def _relative_row(T, At, r, i, e):
    """``At[r] = e . (J_c,i - J_com)``: wheel ``i``'s centre relative to the CoM along ``e``; returns its drift."""
    Jc, Jcom, dc, dcom = T.J_centre[i], T.J_com, T.drift_centre[i], T.drift_com
    At[r, NV:] = 0.0
    At[r, :NV] = e[0] * (Jc[0] - Jcom[0]) + e[1] * (Jc[1] - Jcom[1]) + e[2] * (Jc[2] - Jcom[2])
    return e[0] * (dc[0] - dcom[0]) + e[1] * (dc[1] - dcom[1]) + e[2] * (dc[2] - dcom[2])


@stage
def contact_x_acceleration(T, R, Pa, At, bt, wt, r, i):
    """Eq. (32) as an acceleration: ``d . (a_c,i - a_com) = d . f_p,i / m_task`` along the heading
    ``d`` (row ``r``; the block's airborne rows ``r + 1 .. r + 3`` at weight 0)."""
    h = R.heading
    drift = _relative_row(T, At, r, i, (h[0], h[1], h[2]))
    bt[r] = _dot3(R.fp[i], h) / Pa.task_mass_kg - drift
    wt[r] = Pa.contact_x
    At[r + 1 : r + 4, :] = 0.0
    for k in range(1, 4):
        bt[r + k] = 0.0
        wt[r + k] = 0.0


@stage
def airborne_wheel(T, R, Pa, At, bt, wt, r, i):
    """An airborne wheel: rim speed servo to the ground it lands on, and a touchdown PD on its height.

    Rim (rows ``r + 1``, ``r + 2``): the material point under the centre should move like the ground
    (at rest): ``e . (J_m v_dot + drift) = -k e . (J_m v)``, along the heading ``e = d`` at full
    weight, and sideways with a weight that grows from 0 at ``LATERAL_SERVO_CLEARANCE_M`` of
    clearance to full at touchdown.  Without the heading row the QP uses the free wheel as a
    reaction wheel and it lands slipping.  Sideways, the free leg's swing (hip roll) is what
    balances the body on one wheel: servoing it all the way rolled the robot over (37 deg), and not
    at all let the wheel land with 1.6 m/s of lateral slip (docs/WBC.md).

    Touchdown (row ``r + 3``): the wheel centre's height *relative to the CoM* is driven towards the
    height that puts the wheel on the ground, and (row ``r``) its fore-aft place relative to the CoM
    is held where it was at takeoff (``R.takeoff``; NaN: not held, weight 0): with nothing holding
    it, the legs of a robot in flight swung back by up to 0.5 m and the robot landed ahead of its
    wheels and fell.  A PD on the absolute height would damp the robot's ballistic fall by folding
    the leg up, and the body lands on the ground (docs/WBC.md)."""
    h = R.heading
    d = (h[0], h[1], h[2])
    lateral = (-d[1], d[0], 0.0)
    near = max(0.0, 1.0 - R.clearance[i] / LATERAL_SERVO_CLEARANCE_M)
    Jm, v, dm = T.Jm[i], T.v, T.drift_material[i]
    vm = (_dot3v(Jm[0], v), _dot3v(Jm[1], v), _dot3v(Jm[2], v))  # the material point's velocity
    for k in range(2):
        e = d if k == 0 else lateral
        At[r + 1 + k, NV:] = 0.0
        At[r + 1 + k, :NV] = e[0] * Jm[0] + e[1] * Jm[1] + e[2] * Jm[2]
        bt[r + 1 + k] = -Pa.wheel_spin_k * _dot3(e, vm) - _dot3(e, dm)
    up = (0.0, 0.0, 1.0)
    drift_z = _relative_row(T, At, r + 3, i, up)
    com, vcom = T.com, T.com_velocity
    rel = T.centres[i, 2] - com[2]
    rel_target = R.ground[i] + Pa.radius - com[2]
    rel_rate = T.centre_velocity[i, 2] - vcom[2]
    bt[r + 3] = Pa.touchdown_kp * (rel_target - rel) - Pa.touchdown_kd * rel_rate - drift_z
    drift_x = _relative_row(T, At, r, i, d)
    hold = R.takeoff[i]
    if math.isfinite(hold):  # the same PD holds the centre where it was at takeoff, relative to the CoM
        x_rel = (d[0] * (T.centres[i, 0] - com[0]) + d[1] * (T.centres[i, 1] - com[1])
                 + d[2] * (T.centres[i, 2] - com[2]))  # fmt: skip
        cv = T.centre_velocity[i]
        v_rel = d[0] * (cv[0] - vcom[0]) + d[1] * (cv[1] - vcom[1]) + d[2] * (cv[2] - vcom[2])
        bt[r] = Pa.touchdown_kp * (hold - x_rel) - Pa.touchdown_kd * v_rel - drift_x
        wt[r] = Pa.touchdown
    else:
        bt[r], wt[r] = 0.0, 0.0
    wt[r + 1], wt[r + 2], wt[r + 3] = Pa.wheel_spin, Pa.wheel_spin * near, Pa.touchdown


@stage
def normal_equations(At, bt, wt, reg, P, q):
    """``P = A_t^T W A_t + reg I`` and ``q = -A_t^T W b_t``, summed over the rows in order (each
    row's non-zero entries only: the same sums), ``P`` mirrored from its upper triangle."""
    n, nx = At.shape
    P[:, :] = 0.0
    q[:] = 0.0
    nz = np.empty(nx, np.int64)
    for r in range(n):
        row, w, m = At[r], wt[r], 0
        for j in range(nx):
            if row[j] != 0.0:
                nz[m] = j
                m += 1
        b_r = bt[r]
        for a in range(m):
            i = nz[a]
            wa = row[i] * w
            q[i] += wa * b_r
            for c in range(a, m):
                j = nz[c]
                P[i, j] += wa * row[j]
    for i in range(nx):
        q[i] = -q[i]
        P[i, i] += reg
        for j in range(i + 1, nx):
            P[j, i] = P[i, j]


@stage
def cost_terms(T, R, Pa, L, At, bt, wt, P, q):
    """Every task block of one step, each at its layout row (``L``), then ``P`` and ``q``."""
    a0, a1 = L.active[0] != 0, L.active[1] != 0
    wrench_tracking(T, R, Pa, At, bt, wt, L.wrench)
    internal_force(T, Pa, At, bt, wt, L.internal)
    base_orientation(T, R, Pa, a0 and a1, At, bt, wt, L.orientation)
    leg_posture(T, Pa, a0, a1, At, bt, wt, L.posture)
    for i in range(2):
        if L.active[i]:
            contact_x_acceleration(T, R, Pa, At, bt, wt, L.wheel[i], i)
        else:
            airborne_wheel(T, R, Pa, At, bt, wt, L.wheel[i], i)
    normal_equations(At, bt, wt, Pa.regularisation, P, q)
