"""The whole-body QP's constraint rows, one function per block (docs/WBC.md).

Each function writes its block of ``C = [G; A]`` and of its upper bounds ``u`` at the first row
the :class:`lwhr_qp.control.wbc.layout.RowLayout` gives it (``G x <= u`` on the inequality
rows, ``A x = u`` on the equality rows).  ``T``, ``R``, ``Pa`` are the records of the terms, the
references and the parameters (:mod:`lwhr_qp.control.wbc.layout`).  The functions are stages
(:mod:`lwhr_qp.control.stages.jit`: plain Python that numba compiles); each writes all of its rows,
so a row left over from another contact pattern cannot survive.
"""

from __future__ import annotations

from ..stages.distribution import wheel_cone
from ..stages.jit import stage
from .layout import NV, Block


def _cone_labels(i, active, capped, s):
    if not active[i]:
        return [f"airborne_{i + 1}"] * (s.facets + 2)  # inert rows (0 <= 1): the shapes stay fixed
    upper = "support_cap" if capped else "f_max"  # one wheel down: its bound is the two-contact share
    return [f"cone_{i + 1}"] * s.facets + [f"{upper}_{i + 1}", f"f_min_{i + 1}"]


# the blocks of C, in their order; each block's function is below, called by constraint_rows
INEQUALITY_BLOCKS = (
    Block("cone", lambda s: s.facets + 2, per_wheel=True, label=_cone_labels),
    Block("tau_max", lambda s: s.n_tau),
    Block("tau_min", lambda s: s.n_tau),
    Block("q_limit", lambda s: s.n_lim),
)
EQUALITY_BLOCKS = (
    Block("dynamics", lambda s: 6),
    Block("rolling", lambda s: 3, per_wheel=True,
          label=lambda i, active, capped, s: [f"rolling_{i + 1}" if active[i] else f"no_force_{i + 1}"] * 3),
)  # fmt: skip


@stage
def dynamics_rows(T, C, u, r, D, h_a):
    """The rows ``[M | -J_m^T]`` of ``M v_dot + h = S^T tau + J_m^T f`` (eq. 14 with the GRFs of
    eq. 13) into ``D``: the 6 unactuated ones are equalities at row ``r`` (``= -h[:6]``), the
    actuated ones give the torques ``tau = D[6:] x + h_a`` (eliminated, Pinocchio's joint order)."""
    D[:, :NV] = T.M
    Jm = T.Jm
    for w in range(2):
        for k in range(3):
            D[:, NV + 3 * w + k] = -Jm[w, k]
    C[r : r + 6, :] = D[:6]
    for k in range(6):
        u[r + k] = -T.h[k]
    h_a[:] = T.h[6:]


@stage
def rolling_rows(T, C, u, r, i):
    """Wheel ``i`` rolls without slip: ``J_m v_dot + J_m_dot v = -w x g_dot`` (3 equalities at ``r``)."""
    C[r : r + 3, :] = 0.0
    C[r : r + 3, :NV] = T.Jm[i]
    for k in range(3):
        u[r + k] = T.rolling[i, k] - T.drift_material[i, k]


@stage
def no_force_rows(C, u, r, i):
    """An airborne wheel carries no force: ``f_i = 0`` (3 equalities at ``r``)."""
    C[r : r + 3, :] = 0.0
    for k in range(3):
        C[r + k, NV + 3 * i + k] = 1.0
        u[r + k] = 0.0


@stage
def support_cap(T, R, Pa, i):
    """With one wheel airborne, the grounded wheel's normal force at most its two-contact share.

    The share is the closed form's (19)-(21) normal force for the re-set wrench (``R.share``),
    times ``one_wheel_support``.  Carrying the whole weight on one wheel holds the body up on that
    side, and the airborne leg, already at full stretch, cannot reach the ground: the flight
    lasted 0.5 s and the robot rolled over.  With the cap the body descends on the airborne side
    as it does under the paper's map, and the wheel lands within about 0.1 s (docs/WBC.md)."""
    n, f = T.normals[i], R.share[3 * i : 3 * i + 3]
    fn = n[0] * f[0] + n[1] * f[1] + n[2] * f[2]
    return Pa.one_wheel_support * max(0.0, fn)


@stage
def friction_and_normal_bounds(T, R, Pa, dirs, C, u, o, i, capped):
    """Wheel ``i`` in contact: the inscribed friction pyramid ``(c_k t + s_k s - a n) . f_i <= 0``
    (``dirs`` the facets' ``(c_k, s_k)``, ``a`` the apothem, ``t, s, n`` the terrain frame) and
    ``f_min <= n . f_i <= f_max`` (``f_max`` lowered to :func:`support_cap` when ``capped``), at row ``o``."""
    N = dirs.shape[0]
    C[o : o + N + 2, :] = 0.0
    wheel_cone(T.frames, i, dirs, R.apothem, C, o, o + N, o + N + 1, NV + 3 * i)  # the force QP's rows
    u[o : o + N] = 0.0
    upper = Pa.f_max
    if capped:
        upper = max(Pa.f_min, min(Pa.f_max, support_cap(T, R, Pa, i)))
    u[o + N] = upper
    u[o + N + 1] = -Pa.f_min


@stage
def airborne_cone_rows(C, u, o, n):
    """An airborne wheel's cone block: ``0 <= 1``, never active (its force is zero through the equalities)."""
    C[o : o + n, :] = 0.0
    u[o : o + n] = 1.0


@stage
def torque_limits(C, u, o_max, o_min, n, D, h_a, Pa):
    """``-tau_max <= D[6:] x + h_a <= tau_max``: ``n`` rows at ``o_max`` and ``n`` at ``o_min`` (0 without limits)."""
    if n:
        C[o_max : o_max + n, :] = D[6:]
        C[o_min : o_min + n, :] = -D[6:]
        u[o_max : o_max + n] = Pa.tau_limit - h_a
        u[o_min : o_min + n] = Pa.tau_limit + h_a


@stage
def joint_position_limits(T, Pa, C, u, o):
    """``lo <= q + v T_h + a T_h^2 / 2 <= hi`` for each limited joint: 2 rows each at ``o``, ``T_h`` the horizon."""
    T_h = Pa.joint_horizon_s
    k = 2.0 / T_h**2
    q, v, ivs, iqs, lo, hi = T.q, T.v, Pa.lim_iv, Pa.lim_iq, Pa.lim_lo, Pa.lim_hi
    for r in range(Pa.n_lim):
        iv = ivs[r]
        C[o + 2 * r : o + 2 * r + 2, :] = 0.0
        C[o + 2 * r, iv] = 1.0
        C[o + 2 * r + 1, iv] = -1.0
        pred = q[iqs[r]] + v[iv] * T_h
        u[o + 2 * r] = (hi[r] - pred) * k
        u[o + 2 * r + 1] = (pred - lo[r]) * k


@stage
def constraint_rows(T, R, Pa, L, dirs, C, u, D, h_a):
    """Every constraint block of one step, each at its layout row (``L``, :class:`RowLayout`)."""
    dynamics_rows(T, C, u, L.dynamics, D, h_a)
    n_cone = dirs.shape[0] + 2
    for i in range(2):
        if L.active[i]:
            rolling_rows(T, C, u, L.rolling[i], i)
            friction_and_normal_bounds(T, R, Pa, dirs, C, u, L.cone[i], i, L.capped)
        else:
            no_force_rows(C, u, L.rolling[i], i)
            airborne_cone_rows(C, u, L.cone[i], n_cone)
    torque_limits(C, u, L.tau_max, L.tau_min, L.tau_min - L.tau_max, D, h_a, Pa)
    joint_position_limits(T, Pa, C, u, L.q_limit)
