"""The back half of the control step as compositions of the stages, the entry points from Python.

Each takes the back record's storage ``w`` (:mod:`~lwhr_qp.control.stages.back_record`, a flat
float64 array: a cheap argument for numba's dispatch) and passes its record to the stages.
:func:`distribute` is the task layer and the distribution up to the QP's solver call (which stays
in Python); :func:`actuate` the forward command, (23), (32) and the maps (:func:`actuate_one_wheel` with one
wheel airborne or landing: the flight handling's one-wheel step).  The compiled step
(:mod:`lwhr_qp.control.loop`) calls those two; the Controller's Python path calls the finer
entries (:func:`task_layer`, :func:`forward`, :func:`targets`, :func:`position`), around its
strategy's distribution and the friction-aware layer's shaping.  The test of the compiled and
uncompiled compositions runs them both ways (:func:`lwhr_qp.control.stages.jit.uncompiled`).
"""

from __future__ import annotations

import math

import numpy as np

from . import distribution as SD
from . import flight as SF
from . import maps as SM
from . import shaping as SH
from . import task as ST
from .back_record import record_of
from .consts import FEASIBILITY_TOL
from .jit import stage

DONE, NEED_QP = 0, 1  # distribute's answers (>= 0); an error code is < 0


@stage
def distribute(w, ground, com, vcom, vz_d, RB, omega, contacts, normals, drop, landing, shape, spans, mode, dirs, A, G,
               Pm, qv):  # fmt: skip
    """Eqs. (29)-(31), the drop preview, (18), the friction-aware layer's shaping (``b.fa``; ``shape``:
    the step runs the contact task, ``Controller._contact_task``), (19)-(21) into ``grf``; ``mode`` 0
    closed form, 1 qp, 2 auto: the terrain frames and, for the QP (auto: outside a cone or, with ``b.tl``,
    beyond a torque limit of ``b.tmap``), its rows in ``A``, ``G``, ``P``, ``q`` (``b.ffx``, formulation
    ``free_fx``: ``x = [f; lambda]``, ``A`` its equalities, for the set wrench).  ``vz_d``: the desired
    vertical velocity of (29) (the paper's 0), plus the layer's rate on a long ramp of the map ``spans``.
    Returns DONE, NEED_QP or an error code (< 0)."""
    b = record_of(w)
    if b.fa != 0.0 and b.fa_map != 0.0:  # the friction-aware layer's rising height target (29)
        vz_d += SH.height_rate(spans, contacts, normals, vcom[0], b.fa_window)
    code = ST.task_wrench(b, ground, com, vcom, vz_d, RB, omega, contacts, drop, landing)
    if code < 0:
        return code
    code = shaped_wrench(b, shape and b.fa != 0.0, spans, contacts, normals, vcom[0])
    if code < 0:
        return code
    # free_fx: the distribution takes the set wrench, its closed form the re-set one (ForceDistributor._tracked)
    code = SD.closed_form(b.wrench if b.ffx != 0.0 else b.wshaped, b.prel, b.theta_o, b.fclosed)
    if code < 0:
        return code
    grf, fclosed = b.grf, b.fclosed
    for k in range(6):
        grf[k] = fclosed[k]
    if mode == 0:
        return DONE
    code = SD.terrain_frames(b.prel, normals, b.frames)
    if code < 0:
        return code
    if mode == 2 and SD.inside(b.fclosed, b.frames, dirs, b.cone, b.f_min, b.f_max):
        if b.tl == 0.0 or SD.within_torque(b.tmap, b.fclosed, b.tau_max):
            return DONE  # auto: the closed form lies inside every cone and bound (and the torque limits)
    if b.ffx != 0.0:  # x = [f; lambda]: A holds the equalities
        code = SD.free_fx_rows(b, b.wset, dirs, G, Pm, qv, A)
    else:
        code = SD.qp_rows(b, b.wshaped, b.prel, dirs, A, G, Pm, qv)
    return code if code < 0 else NEED_QP


@stage
def shaped_wrench(b, shape, spans, contacts, normals, vx):
    """The wrench the distribution receives into ``b.wshaped`` and the range of ``f*_G,x`` into ``b.fx_lo``,
    ``b.fx_hi``: with ``shape``, the friction-aware layer's (:func:`lwhr_qp.control.stages.shaping.shape_wrench`
    on the record's loads and slopes, :func:`~lwhr_qp.control.stages.shaping.forward_bounds` on the map
    ``spans`` if ``b.fa_map``), else the re-set wrench and no bounds.  Returns 0 or an error code (< 0)."""
    ws, wr = b.wshaped, b.wrench
    for k in range(6):
        ws[k] = wr[k]
    b.fx_lo, b.fx_hi = -math.inf, math.inf
    if not shape:
        return 0
    code = SH.shape_wrench(b.wset, wr, b.prel, normals, b.fa_mu_now, b.loads_slopes, ws)
    if code < 0:
        return code
    lo, hi = SH.forward_bounds(spans, b.fa_map != 0.0, contacts, vx, b.loads_slopes, b.fa_mu_now, b.fa_mu_ahead,
                               b.fa_preview_s, b.fa_preview_min)  # fmt: skip
    b.fx_lo, b.fx_hi = lo, hi
    return 0


@stage
def forward_shaped(b, vx):
    """The forward command (Sec. IV-B) clipped to ``[b.fx_lo, b.fx_hi]`` (the friction-aware layer's range,
    :func:`shaped_wrench`; unbounded without it) into ``b.fstar``."""
    f = min(max(ST.forward_command(b, vx), b.fx_lo), b.fx_hi)
    b.fstar = f
    return f


@stage
def answer(w, G, h, x, found, dirs):
    """:func:`lwhr_qp.control.stages.distribution.qp_answer` on the record of ``w``."""
    return SD.qp_answer(record_of(w), G, h, x, found, dirs)


@stage
def answer_with_equalities(w, G, h, Aeq, beq, x, found, dirs):
    """:func:`answer` for a QP with equalities ``Aeq x = beq`` (``free_fx``): found and feasible only within
    ``FEASIBILITY_TOL`` of them too; ``resid`` the largest violation of both."""
    b = record_of(w)
    r = SD.equality_residual(Aeq, beq, x)
    ok = SD.qp_answer(b, G, h, x, found and r <= FEASIBILITY_TOL * b.h_scale, dirs)
    b.resid = max(b.resid, r)
    return ok


@stage
def actuate(w, jac, v, vcom, M, v_col, lim):
    """The forward command (Sec. IV-B, clipped to the friction-aware layer's range), eq. (23) on ``grf``,
    eq. (32) and eqs. (22), (26)-(27): the clipped torques in ``tau`` (actuator order)."""
    b = record_of(w)
    f_star = forward_shaped(b, vcom[0])
    ST.contact_targets(b, b.grf, f_star)
    ST.position_task(b, jac, v, vcom)
    SM.paper_maps(b.grf, b.fp, jac, M, v_col, lim, b.tau)


@stage
def actuate_one_wheel(w, jac, v, vcom, M, v_col, lim, RB, base, contacts, normals, a, w_a, clearance):
    """:func:`actuate` with wheel ``a`` airborne or landing (weight ``w_a`` < 1), the other in contact:
    the forward command, (23) on ``grf``, (32), then :func:`lwhr_qp.control.stages.flight.one_wheel`'s
    torques in ``tau``, and wheel ``a``'s commanded force scaled by ``w_a`` in ``grf`` (zero in the air,
    ramped in after the touchdown).  Returns 0 or an error code (< 0)."""
    b = record_of(w)
    f_star = forward_shaped(b, vcom[0])
    ST.contact_targets(b, b.grf, f_star)
    ST.position_task(b, jac, v, vcom)
    code = SF.one_wheel(b, b.grf, b.fp, jac, v, M, RB, base, contacts, normals, v_col, lim, a, w_a, clearance, b.tau)
    grf = b.grf
    for r in range(3):
        grf[3 * a + r] *= w_a
    return code


@stage
def one_wheel(w, f, fp, jac, v, M, RB, base, contacts, normals, v_col, lim, a, w_a, clearance, tau):
    """:func:`lwhr_qp.control.stages.flight.one_wheel` on the record of ``w``."""
    return SF.one_wheel(record_of(w), f, fp, jac, v, M, RB, base, contacts, normals, v_col, lim, a, w_a, clearance,
                        tau)  # fmt: skip


AIRBORNE, TWO_CONTACT, SINGLE_1, SINGLE_2 = 0, 1, 2, 3  # actuate_lost_contact's answers: the largest weight's mode


@stage
def actuate_lost_contact(w, jac, v, vcom, M, v_col, lim, RB, base, contacts, normals, weights, clearance, given):
    """Both wheels below weight 1 (:func:`lwhr_qp.control.flight.lost_contact_torques`): the forward command;
    the blended forces into ``grf``; then :func:`lwhr_qp.control.stages.flight.lost_contact`'s torques in
    ``tau``.  ``given``: the blended forces, the two-contact ones for (23) and whether there are any are the
    record's ``flost``, ``ftwo``, ``has_two`` (a QP strategy's, solved in Python); else the closed form's
    (:func:`lost_contact_forces`).  Returns the largest weight's mode (AIRBORNE, TWO_CONTACT, SINGLE_1,
    SINGLE_2; AIRBORNE when ``given``) or an error code (< 0)."""
    b = record_of(w)
    f_star = ST.forward_command(b, vcom[0])
    kind = AIRBORNE
    if not given:
        kind = lost_contact_forces(b, normals, weights)
        if kind < 0:
            return kind
    f = b.flost
    code = SF.lost_contact(b, f, b.has_two != 0.0, b.ftwo, f_star, jac, v, vcom, M, RB, base, contacts, normals,
                           weights, clearance, v_col, lim, b.tau)  # fmt: skip
    for r in range(6):
        b.grf[r] = f[r]
    return code if code < 0 else kind


@stage
def lost_contact_forces(b, normals, weights):
    """The closed form's blended forces into ``b.flost``: ``w_1 w_2`` times the two-contact closed form
    (``fclosed``, from :func:`distribute`) and ``w_j (1 - w_k)`` times the single-contact forces on wheel
    ``j`` for the set wrench with ``f_G,z`` capped at its two-contact share (19)-(21) at
    ``theta_o = 90 deg``; the forces for (23) into ``b.ftwo`` (the two-contact ones, or with one contact
    the share), ``b.has_two``.  Returns the largest weight's mode or an error code (< 0)."""
    w1, w2 = weights[0], weights[1]
    both, only = w1 * w2, np.array([w1 * (1.0 - w2), (1.0 - w1) * w2])
    f, f_two, fj, lam = b.flost, b.ftwo, np.empty(6), np.empty(6)
    for r in range(6):
        f[r] = 0.0
    b.has_two, best, kind = 0.0, 0.0, AIRBORNE
    if both > 0.0:
        for r in range(6):
            f[r] += both * b.fclosed[r]
            f_two[r] = b.fclosed[r]
        b.has_two, best, kind = 1.0, both, TWO_CONTACT
    if only[0] > 0.0 or only[1] > 0.0:
        share = np.empty(6)
        code = SD.closed_form(b.wrench, b.prel, math.pi / 2, share)
        if code == 0:
            code = SD.terrain_frames(b.prel, normals, b.frames)
        if code < 0:
            return code
        for j in range(2):
            if only[j] <= 0.0:
                continue
            SF.one_wheel_wrench(b.wset, share, j, lam)
            code = SD.single_contact(lam, b.prel, j, fj)
            if code < 0:
                return code
            for r in range(6):
                f[r] += only[j] * fj[r]
            if only[j] > best:
                best, kind = only[j], SINGLE_1 + j
        if b.has_two == 0.0:  # one contact: the grounded wheel's x target from its two-contact share
            for r in range(6):
                f_two[r] = share[r]
            b.has_two = 1.0
    return kind


@stage
def lost_contact(w, f, has_two, f_two, f_star, jac, v, vcom, M, RB, base, contacts, normals, weights, clearance, v_col,
                 lim, tau):  # fmt: skip
    """:func:`lwhr_qp.control.stages.flight.lost_contact` on the record of ``w``."""
    return SF.lost_contact(record_of(w), f, has_two, f_two, f_star, jac, v, vcom, M, RB, base, contacts, normals,
                           weights, clearance, v_col, lim, tau)  # fmt: skip


@stage
def takeoff(w, i, RB, base, contacts):
    """:func:`lwhr_qp.control.stages.flight.takeoff_place` on the record of ``w``."""
    return SF.takeoff_place(record_of(w), i, RB, base, contacts)


@stage
def task_layer(w, ground, com, vcom, vz_d, RB, omega, contacts, drop, landing):
    """:func:`lwhr_qp.control.stages.task.task_wrench` on the record of ``w``."""
    return ST.task_wrench(record_of(w), ground, com, vcom, vz_d, RB, omega, contacts, drop, landing)


@stage
def forward(w, vx):
    """:func:`lwhr_qp.control.stages.task.forward_command` on the record of ``w``."""
    return ST.forward_command(record_of(w), vx)


@stage
def targets(w, f, f_star):
    """:func:`lwhr_qp.control.stages.task.contact_targets` on the record of ``w``."""
    ST.contact_targets(record_of(w), f, f_star)


@stage
def position(w, jac, v, vcom):
    """:func:`lwhr_qp.control.stages.task.position_task` on the record of ``w``."""
    ST.position_task(record_of(w), jac, v, vcom)
