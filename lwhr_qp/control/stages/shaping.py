"""The friction-aware task layer's stages (:mod:`lwhr_qp.control.task_layer`, docs/TASK_LAYER.md).

Cone geometry (world x-z plane, a slope rising at ``theta_g`` along +x, normal
``n = (-sin theta_g, 0, cos theta_g)``): a force inside the cone ``|f_t| <= mu f_n`` points within
``alpha = atan(mu)`` of the normal, so its world-x to world-z ratio lies in
``[tan(-theta_g - alpha), tan(-theta_g + alpha)]`` (C1); the largest world-x force is
``(mu cos theta_g - sin theta_g) f_n`` (C2).  On these, per step: the wheels' loads and slopes, the
cap on the total world-x force (equal split), the re-set wrench (18) with its world-x force clipped
to the cap, the cap on the forward command ``f*_G,x`` with the preview of the ramp ahead
(:func:`lwhr_qp.control.stages.terrain.steepest_ramp_ahead`) and the height PD's (29) rate on a
long ramp.  :class:`~lwhr_qp.control.task_layer.FrictionAwareTaskLayer` calls them from Python, the
compiled step (:mod:`lwhr_qp.control.loop`, through :mod:`~lwhr_qp.control.stages.compose`) on its
records.  Vectors are flat: contacts and normals ``[p1; p2]`` (6,), wrenches (6,).
"""

from __future__ import annotations

import math

from . import distribution as SD
from . import task as ST
from . import terrain as T
from .jit import stage

MIN_LOAD_N = 0.0  # a wheel's load is clipped at 0 before it scales its cone
_HALF = 0.5 * math.pi - 1e-6  # a cone that reaches the horizontal: the ratio is unbounded that side


@stage
def slope_of_normal(nx, nz):
    """``theta_g`` (rad) of a terrain normal ``(-sin theta_g, 0, cos theta_g)`` (its x and z)."""
    return math.atan2(-nx, nz)


@stage
def cone_x_ratio_bounds(theta_g, mu):
    """(C1): ``(lo, hi)``, the world ``f_x / f_z`` ratios inside the cone ``|f_t| <= mu f_n`` on a slope
    rising at ``theta_g`` (rad) along +x, ``tan(-theta_g -/+ atan(mu))`` (infinite past the horizontal)."""
    alpha = math.atan(mu)
    lo, hi = -theta_g - alpha, -theta_g + alpha
    return (math.tan(lo) if lo > -_HALF else -math.inf), (math.tan(hi) if hi < _HALF else math.inf)


@stage
def wheel_x_bounds(theta_g, load_n, mu):
    """``(lo, hi)`` (N): one wheel's world-x force range under the vertical load ``load_n`` (clipped at
    ``MIN_LOAD_N``; an unloaded wheel gives ``(0, 0)``), (C1) times the load."""
    fz = max(load_n, MIN_LOAD_N)
    if not fz > 0.0:
        return 0.0, 0.0
    r_lo, r_hi = cone_x_ratio_bounds(theta_g, mu)
    return r_lo * fz, r_hi * fz


@stage
def force_x_bounds(theta1, theta2, load1, load2, mu):
    """``(lo, hi)`` (N): the total world-x force the two cones allow when the wheels carry equal shares
    ``f_x / 2`` (the split of (19)-(21) with no yaw moment), ``2 [max_i lo_i, min_i hi_i]``; where the
    two ranges do not overlap, their crossed bounds' midpoint (both ends)."""
    lo1, hi1 = wheel_x_bounds(theta1, load1, mu)
    lo2, hi2 = wheel_x_bounds(theta2, load2, mu)
    lo, hi = 2.0 * max(lo1, lo2), 2.0 * min(hi1, hi2)
    if lo <= hi:
        return lo, hi
    mid = 0.5 * (lo + hi)
    return mid, mid


@stage
def loads_and_slopes(wrench, p, normals, out):
    """``out`` (4,): the wheels' vertical loads (N, the closed form (19)-(21) at ``theta_o`` = 90 deg on
    ``wrench``; half of ``f_G,z`` each where the geometry is degenerate) and their slopes (rad, from the
    contact normals).  Returns 0, or -5 (not finite)."""
    f = wrench.copy()
    code = SD.closed_form(wrench, p, 0.5 * math.pi, f)
    if code == -5:
        return code
    if code < 0:
        out[0] = out[1] = 0.5 * wrench[2]
    else:
        out[0], out[1] = f[2], f[5]
    out[2], out[3] = slope_of_normal(normals[0], normals[2]), slope_of_normal(normals[3], normals[5])
    return 0


@stage
def shape_wrench(wset, wrench, p, normals, mu, ls, out):
    """The re-set wrench (18) ``wrench`` with its world-x force clipped to :func:`force_x_bounds` at
    ``mu`` (the margin's) into ``out``; the loads and slopes (:func:`loads_and_slopes`) into ``ls``.

    The re-set ties ``f^O_G,x`` to the moment about the axle (the output constraint (17)), so the clip
    is made on the set wrench ``wset``'s moment along ``o_y``: the re-set is linear in it, ``wrench +
    delta (probe - wrench)`` with ``probe`` the re-set of ``wset`` plus a unit moment on ``o_y``.
    Returns 1 where it clipped, 0 where the wrench lies inside the cap (``out`` = ``wrench``), or an
    error code (< 0) of the re-set."""
    for k in range(6):
        out[k] = wrench[k]
    code = loads_and_slopes(wrench, p, normals, ls)
    if code < 0:
        return code
    lo, hi = force_x_bounds(ls[2], ls[3], ls[0], ls[1], mu)
    fx = wrench[0]
    if lo <= fx <= hi:
        return 0
    dx, dy, dz = p[3] - p[0], p[4] - p[1], p[5] - p[2]
    nd = math.sqrt(dx * dx + dy * dy + dz * dz)
    probe = wset.copy()
    probe[3] += dx / nd
    probe[4] += dy / nd
    probe[5] += dz / nd
    d = wset.copy()
    code = ST.reset_wrench(probe, p, d)
    if code < 0:
        return code
    for k in range(6):
        d[k] -= wrench[k]  # the change of the re-set wrench per N m on o_y
    if abs(d[0]) < 1e-12:
        return 0
    s = (min(max(fx, lo), hi) - fx) / d[0]
    for k in range(6):
        out[k] = wrench[k] + s * d[k]
    return 1


@stage
def height_rate(spans, contacts, normals, vx, window):
    """The height PD's (29) desired vertical CoM velocity (m/s) on a long ramp: ``v_x mean_i
    min(tan theta_g,i, max(0, (h(x_i + L) - h(x_i)) / L))`` over the wheels on a rising slope, ``h``
    the map's height on the wheel's track and ``L`` = ``window`` (m); 0 on a ramp that ends within ``L``."""
    rise = 0.0
    for i in range(2):
        tan_now = math.tan(slope_of_normal(normals[3 * i], normals[3 * i + 2]))
        if tan_now > 0.0:
            x, y = contacts[3 * i], contacts[3 * i + 1]
            ahead = (T.height(spans, x + window, y) - T.height(spans, x, y)) / window
            rise += min(tan_now, max(0.0, ahead))
    return vx * 0.5 * rise


@stage
def preview_slopes(spans, contacts, vx, slope1, slope2, preview_s, preview_min):
    """The steepest slope (rad) under each wheel's track within ``max(preview_min, preview_s max(0, v_x))``
    (m) ahead of its contact, or its current slope if steeper."""
    dist = max(preview_min, max(0.0, vx) * preview_s)
    a1 = max(slope1, T.steepest_ramp_ahead(spans, contacts[0], contacts[1], dist))
    a2 = max(slope2, T.steepest_ramp_ahead(spans, contacts[3], contacts[4], dist))
    return a1, a2


@stage
def forward_bounds(spans, has_map, contacts, vx, ls, mu_now, mu_ahead, preview_s, preview_min):
    """``(lo, hi)`` (N): the range of ``f*_G,x``: :func:`force_x_bounds` on the loads and slopes ``ls``
    at ``mu_now``, and, with a map (``has_map``) and a steeper slope ahead (:func:`preview_slopes`), ``hi``
    at most that slope's cap at ``mu_ahead``; ``lo <= hi``."""
    lo, hi = force_x_bounds(ls[2], ls[3], ls[0], ls[1], mu_now)
    if has_map:
        a1, a2 = preview_slopes(spans, contacts, vx, ls[2], ls[3], preview_s, preview_min)
        if a1 != ls[2] or a2 != ls[3]:
            _, hi_ahead = force_x_bounds(a1, a2, ls[0], ls[1], mu_ahead)
            hi = min(hi, hi_ahead)
    return min(lo, hi), hi
