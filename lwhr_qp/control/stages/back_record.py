"""The named fields of the back half of the step (the task layer, the distribution, the maps).

One numpy record (:data:`BACK`, every field float64) holds the parameters, the state between
steps and the outputs that :mod:`~lwhr_qp.control.stages.task`, :mod:`~lwhr_qp.control.stages.distribution`
and :mod:`~lwhr_qp.control.stages.maps` read and write.  Its storage is one flat float64 array ``w``
(:func:`new_back`): :func:`record_of` gives the record the stages take (compiled or not), and
:func:`views` gives Python a namespace of plain array views of the same fields (``v.phi``,
``v.accel[0]``): reading an ``np.record``'s field from Python costs about 3 us, a view's 0.05 us.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from ... import params as P
from ...errors import InvalidInputError
from .jit import record_view

_F = "f8"
# the height integral's bound, as a fraction of the model's weight: it may carry a robot up to 30 % heavier
# than its model (docs/REALISM.md), and winds up no further during a fall or a flight
HEIGHT_INTEGRAL_LIMIT = 0.3
# the forward command's velocity integral's bound, a fraction of the model's weight (N): it may hold a
# standing robot against a CoM offset or a lean, not pull a running one back along the course
FORWARD_INTEGRAL_LIMIT = 0.1
BACK = np.dtype(
    [
        # -- parameters: (29) height PD, (30)-(31) orientation PD, (32) position task, Sec. IV-B
        ("mass", _F), ("kp_z", _F), ("kd_z", _F), ("z_d", _F), ("ki_z", _F), ("z_int_max", _F),
        ("kp_o", _F, (3,)), ("kd_o", _F, (3,)), ("kp_i", _F, (3,)), ("kd_i", _F, (3,)),
        ("kd_x", _F), ("accel_fb", _F), ("alpha", _F), ("dt", _F), ("v_d", _F), ("ki_x", _F), ("x_int_max", _F),
        ("cos_psi", _F), ("sin_psi", _F),  # the local frame R_L = Rz(psi)
        ("fp_offset", _F, (6,)),  # added to (32)'s f_p, world frame (Controller.position_task_offset_n; else 0)
        ("bias", _F), ("shift", _F),  # the drop preview's pitch bias on (31) (N m) and shift of (23) (m)
        ("kp_land", _F), ("kd_land", _F),  # the landing support on f_G,z
        ("land_sink", _F),  # the whole-body QP's: the support on the sink beyond it only (< 0: the paper maps')
        # the flight handling (lwhr_qp.control.stages.flight): the spin servo, the touchdown task with the other
        # wheel down (its stiffness, damping and bound), the fore-aft hold, the press depth, the hips (base frame)
        ("k_spin", _F), ("kp_ext", _F), ("kd_ext", _F), ("ext_max", _F), ("kp_swing", _F), ("kd_swing", _F),
        ("press", _F), ("hip", _F, (2, 3)),
        ("kp_leg", _F), ("kd_leg", _F), ("leg_max", _F), ("leg_one", _F),  # ... and with both wheels below weight 1
        # the distribution: theta_o of (20), the pyramid, the normal bounds, the QP's weights
        ("theta_o", _F), ("cone", _F), ("f_min", _F), ("f_max", _F), ("sqw", _F), ("w", _F, (6,)),
        ("otol", _F), ("sqeps", _F), ("h_scale", _F),
        ("tl", _F), ("tau_max", _F, (8,)),  # the QP's torque-limit rows |T f| <= tau_max (1: the formulation's)
        # free_fx (1): f_G,x left to the QP, x = [f; lambda] (stages.distribution.free_fx_cost), its w_int, eps, W^2
        ("ffx", _F), ("w_int", _F), ("eps", _F), ("w2", _F, (6,)),
        # the friction-aware layer (lwhr_qp.control.task_layer, stages.shaping): on (1) or off, the frictions it
        # plans with now and before a panel (margin x mu, preview margin x mu), its preview (s, m), its ramp
        # window (m) and whether it reads the map (1) or only the current slopes (0)
        ("fa", _F), ("fa_mu_now", _F), ("fa_mu_ahead", _F), ("fa_preview_s", _F), ("fa_preview_min", _F),
        ("fa_window", _F), ("fa_map", _F),
        # -- the state between steps: the forward command's acceleration filter
        ("accel", _F), ("prev_vx", _F), ("has_prev", _F),
        ("z_int", _F), ("x_int", _F),  # the height error's integral (m s, ki_z), the velocity error's (m, ki_x)
        ("leg_x", _F, (2,)), ("has_leg_x", _F, (2,)),  # each airborne leg's fore-aft place at takeoff (if set: 1)
        # -- outputs (world frame unless named)
        ("z_target", _F), ("phi", _F, (3,)), ("wset", _F, (6,)), ("wrench", _F, (6,)),
        # the wrench the distribution receives (the friction-aware layer's shaped one, else the re-set), the
        # wheels' loads and slopes it shaped on, and the range of f*_G,x (unbounded without the layer)
        ("wshaped", _F, (6,)), ("loads_slopes", _F, (4,)), ("fx_lo", _F), ("fx_hi", _F),
        ("prel", _F, (6,)),  # contacts relative to the CoM, [p1; p2]
        ("qloc", _F, (6,)),  # the same in the local frame
        ("fclosed", _F, (6,)), ("grf", _F, (6,)), ("frames", _F, (2, 3, 3)), ("resid", _F),
        ("tmap", _F, (8, 6)),  # tau = T f (eq. 22), where the torque limits are on (b.tl)
        ("fstar", _F), ("shift_now", _F), ("x23", _F, (4,)), ("pxd", _F, (2,)), ("fp", _F, (6,)), ("vgeo", _F, (6,)),
        ("tau", _F, (8,)),
        # both wheels below weight 1: the blended forces, those for (23), whether there are any (stages.flight)
        ("flost", _F, (6,)), ("ftwo", _F, (6,)), ("has_two", _F),
    ]
)  # fmt: skip


N_BACK = BACK.itemsize // 8
record_of = record_view(BACK)


def views(w) -> SimpleNamespace:
    """Each field of the back record stored in ``w`` as an array view (a scalar field: shape (1,))."""
    out = {}
    for name in BACK.names:
        dt, off = BACK.fields[name][:2]
        shape = dt.shape or (1,)
        k = off // 8
        out[name] = w[k : k + int(np.prod(shape))].reshape(shape)
    return SimpleNamespace(**out)


def new_back() -> np.ndarray:
    """A zeroed back record's storage (R_L = I, theta_o = 90 deg, the paper maps' landing support), a flat
    float64 array."""
    w = np.zeros(N_BACK)
    v = views(w)
    v.cos_psi[0] = 1.0
    v.theta_o[0] = math.pi / 2
    v.fx_lo[0], v.fx_hi[0] = -math.inf, math.inf
    v.land_sink[0] = -1.0
    return w


def fill_task(b, ctrl) -> None:
    """The task layer's parameters of the :class:`~lwhr_qp.control.controller.Controller` ``ctrl``
    into ``b`` (the record, :func:`record_of`)."""
    from .. import flight as FL
    from ..wbc.build import LANDING_SINK_M

    g = ctrl.gains
    b.mass = ctrl.model.mass_kg
    b.kp_z, b.kd_z, b.ki_z = g.kp_z, g.kd_z, g.ki_z
    b.z_int_max = HEIGHT_INTEGRAL_LIMIT * b.mass * P.GRAVITY_MPS2 / g.ki_z if g.ki_z > 0.0 else 0.0
    b.z_d = math.nan if ctrl.com_height_desired_m is None else ctrl.com_height_desired_m
    b.kp_o[:], b.kd_o[:] = g.kp_o, g.kd_o
    b.kp_i[:], b.kd_i[:] = g.kp_i, g.kd_i
    b.kd_x, b.accel_fb, b.alpha, b.dt = g.kd_x, g.accel_feedback, ctrl._alpha, ctrl.dt
    b.v_d = ctrl.v_desired_mps
    b.ki_x = g.ki_x
    b.x_int_max = FORWARD_INTEGRAL_LIMIT * b.mass * P.GRAVITY_MPS2 / g.ki_x if g.ki_x > 0.0 else 0.0
    b.cos_psi, b.sin_psi = math.cos(ctrl.heading_rad), math.sin(ctrl.heading_rad)
    if ctrl.heading_rad == 0.0:
        b.cos_psi, b.sin_psi = 1.0, 0.0
    b.fp_offset[:] = offset_forces(ctrl.position_task_offset_n)
    b.tau_max[:] = ctrl.model.torque_limit
    b.kp_land, b.kd_land = FL.KP_LANDING_NPM, FL.KD_LANDING_NSPM
    b.land_sink = LANDING_SINK_M if ctrl.wbc is not None else -1.0  # (Controller.step's sink test)
    b.k_spin, b.press = FL.K_SPIN_NMS, FL.TOUCHDOWN_PRESS_M
    b.kp_ext, b.kd_ext, b.ext_max = FL.KP_EXTEND_NPM, FL.KD_EXTEND_NSPM, FL.EXTEND_FORCE_MAX_N
    b.kp_swing, b.kd_swing = FL.KP_SWING_NPM, FL.KD_SWING_NSPM
    b.kp_leg, b.kd_leg, b.leg_max, b.leg_one = FL.KP_LEG_NPM, FL.KD_LEG_NSPM, FL.LEG_FORCE_MAX_N, FL.LEG_FORCE_ONE_N
    for i, side in enumerate(P.SIDES):
        b.hip[i] = P.HIP_OFFSET_IN_BASE[side]
    preview = ctrl.drop_preview
    b.bias = b.shift = 0.0
    if preview is not None:
        b.bias, b.shift = preview.pitch_bias_nm(float(g.kp_o[1])), preview.shift_m


def offset_forces(offset) -> np.ndarray:
    """``Controller.position_task_offset_n`` as the record's six floats (N, world frame, ``[f_p1; f_p2]``):
    zeros for ``None``; anything but six finite numbers is an :class:`~lwhr_qp.errors.InvalidInputError`."""
    if offset is None:
        return np.zeros(6)
    try:
        f = np.asarray(offset, dtype=float)
    except (TypeError, ValueError):
        f = np.full(7, np.nan)
    if f.size != 6 or not np.all(np.isfinite(f)):
        raise InvalidInputError(f"position_task_offset_n must be 6 finite forces (N), got {offset!r}")
    return f.reshape(6)


def offset_key(offset) -> tuple | None:
    """What :func:`offset_forces` reads of ``offset`` (the controller refills the record when it changes)."""
    if offset is None:
        return None
    try:
        return tuple(np.asarray(offset, dtype=float).ravel().tolist())
    except (TypeError, ValueError):
        return (id(offset),)


def fill_layer(b, ctrl) -> None:
    """The friction-aware layer's parameters of ``ctrl.task_layer`` into ``b`` (the record): ``b.fa`` 1
    where the compiled step computes the layer (:func:`lwhr_qp.control.task_layer.compiles`), else 0 (the
    paper's layer, or a shaper of the user's, which the compiled step does not run)."""
    from ..task_layer import compiles

    layer = ctrl.task_layer
    b.fa = b.fa_mu_now = b.fa_mu_ahead = b.fa_preview_s = b.fa_preview_min = b.fa_window = b.fa_map = 0.0
    if layer is None or not compiles(layer):
        return
    b.fa = 1.0
    b.fa_mu_now, b.fa_mu_ahead = float(layer.margin * ctrl.mu), float(layer.preview_margin * ctrl.mu)
    b.fa_preview_s, b.fa_preview_min = layer.preview_s, layer.preview_min_m
    b.fa_window = layer.ramp_window_m
    b.fa_map = 0.0 if layer.terrain is None else 1.0


def layer_key(layer) -> tuple | None:
    """What :func:`fill_layer` reads of ``layer`` (the controller refills the record when it changes)."""
    if layer is None:
        return None
    get = getattr
    return (id(layer), get(layer, "margin", None), get(layer, "preview_margin", None), get(layer, "preview_s", None),
            get(layer, "preview_min_m", None), get(layer, "ramp_window_m", None), get(layer, "terrain", None) is None)


def fill_distribution(b, dist, mu: float) -> None:
    """The distribution's parameters of the :class:`~lwhr_qp.control.distribution.ForceDistributor` ``dist``
    into ``b`` (the record, :func:`record_of`)."""
    from ..distribution.qp import pyramid_apothem

    F = dist.formulation
    b.theta_o = dist.theta_o
    b.cone = pyramid_apothem(float(mu), F.facets)
    b.f_min, b.f_max = F.f_min, F.f_max
    b.sqw = math.sqrt(F.w_int)
    b.w[:] = np.sqrt(np.square(np.asarray(F.wrench_weights, dtype=float)))  # |w_i|, as QPBuilder
    b.otol = F.output_tolerance
    b.sqeps = math.sqrt(F.eps)
    builder = dist._builder
    b.tl = 1.0 if F.torque_limits else 0.0
    b.ffx = 1.0 if F.free_fx else 0.0
    b.w_int, b.eps = F.w_int, F.eps
    b.w2[:] = np.square(np.asarray(F.wrench_weights, dtype=float))  # W^2, as build_with_frames
    if builder is not None:
        b.h_scale = builder.h_scale
    else:  # max(1, |h|) of build_with_frames' h: the normal bounds (and the torque limits, fill_task's tau_max)
        lim = float(np.max(b.tau_max)) if F.torque_limits else 0.0
        b.h_scale = max(1.0, abs(F.f_max), abs(F.f_min), lim)
