"""Terrain look-ups on a map's spans: height, slope, the steepest ramp ahead, the level test, the rim
clearance, the drop ahead.

``spans``: the rows ``(x, x_end, y0, y1, run, tan_slope, slope_rad)`` of a
:class:`~lwhr_qp.control.terrain_map.TerrainMap` (a (k, 7) array; as Python, any sequence of rows).
The rim clearance is :mod:`lwhr_qp.control.contact_state`'s (the module docstring there: the two
rim circles sampled over the lower half of the wheel plane, a coarse grid refined around its
minimum, or the exact formula where the map is level under the wheel).  The drop ahead is
:mod:`lwhr_qp.control.drop_preview`'s: a height decrease of more than ``drop`` between map
samples along the heading.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import stage


@stage(inline=False)
def height(spans, x, y):
    """Terrain height (m) at world (x, y): the first covering panel's ``min(x - x0, run) tan(slope)``, else 0."""
    for i in range(len(spans)):
        r = spans[i]
        if r[0] <= x <= r[1] and r[2] <= y <= r[3]:
            return min(x - r[0], r[4]) * r[5]
    return 0.0


@stage(inline=False)
def slope(spans, x, y):
    """Slope theta_g (rad) at (x, y): the covering panel's slope on its ramp face, else 0."""
    for i in range(len(spans)):
        r = spans[i]
        if r[0] <= x <= r[1] and r[2] <= y <= r[3] and x < r[0] + r[4]:
            return r[6]
    return 0.0


@stage(inline=False)
def steepest_ramp_ahead(spans, x, y, dist):
    """The steepest ramp face (rad) of the panels that cover the track ``y`` and whose ramp face overlaps
    ``(x, x + dist]`` along +x (the friction-aware layer's preview); 0 when there is none."""
    worst = 0.0
    for i in range(len(spans)):
        r = spans[i]
        if r[2] <= y <= r[3] and r[0] <= x + dist and x < r[0] + r[4]:
            worst = max(worst, r[6])
    return worst


@stage(inline=False)
def level(spans, x_lo, x_hi, y_lo, y_hi):
    """True where no panel touches the box: the map is level there, at height 0."""
    for i in range(len(spans)):
        r = spans[i]
        if not (x_hi < r[0] or x_lo > r[1] or y_hi < r[2] or y_lo > r[3]):
            return False
    return True


@stage(inline=False)
def level_clearance(cz, ax, ay, az, h, R, hw):
    """Exact rim clearance over level ground at height ``h``: ``c_z - (w/2)|a_z| - R sqrt(1 - a_z^2) - h``
    (``a`` the wheel axis, normalised here; ``hw`` = w / 2)."""
    azn = az / math.sqrt(ax * ax + ay * ay + az * az)
    return cz - hw * abs(azn) - R * math.sqrt(max(0.0, 1.0 - azn * azn)) - h


@stage(inline=False)
def rim_gap(spans, c, s, ox, oy, oz, b):
    """The gap z - h(x, y) at the rim point ``c (R down) + s (R forward) + origin``; ``b`` = (R down, R forward)."""
    px = c * b[0] + s * b[3] + ox
    py = c * b[1] + s * b[4] + oy
    pz = c * b[2] + s * b[5] + oz
    return pz - height(spans, px, py)


@stage(inline=False)
def rim_basis(ax, ay, az, R, b):
    """``b`` = (R down, R forward): world -z projected into the wheel plane (unit), and ``axis x down``,
    both times ``R``.  Returns False (``b`` unwritten) where the axis is vertical."""
    na = math.sqrt(ax * ax + ay * ay + az * az)
    ux, uy, uz = ax / na, ay / na, az / na
    dx, dy, dz = uz * ux, uz * uy, uz * uz - 1.0  # -z minus its component along the axis
    nd = math.sqrt(dx * dx + dy * dy + dz * dz)
    if nd < 1e-9:
        return False
    dx, dy, dz = dx / nd, dy / nd, dz / nd
    fx, fy, fz = uy * dz - uz * dy, uz * dx - ux * dz, ux * dy - uy * dx
    b[0], b[1], b[2], b[3], b[4], b[5] = R * dx, R * dy, R * dz, R * fx, R * fy, R * fz
    return True


@stage(inline=False)
def clearance(spans, cx, cy, cz, ax, ay, az, R, hw, coarse, fine):
    """Rim clearance (m) of one wheel (centre ``c``, axis ``a``, radius ``R``, half width ``hw``):
    exact where the map is level under it, else the smallest rim gap of the coarse search
    (``coarse``: (k, 2) cos/sin of the sample angles, both edge circles) refined around its
    minimum (``fine``: (m, 2) cos/sin of the offsets).  nan where the axis is vertical off level ground."""
    r = R + hw
    if level(spans, cx - r, cx + r, cy - r, cy + r):
        return level_clearance(cz, ax, ay, az, 0.0, R, hw)
    b = np.empty(6)
    if not rim_basis(ax, ay, az, R, b):
        return math.nan
    na = math.sqrt(ax * ax + ay * ay + az * az)
    best, best_e, best_k = math.inf, 0, 0
    for e in range(2):  # the edge circles at -w/2, +w/2 along the axis
        k = (-hw if e == 0 else hw) / na
        ox, oy, oz = cx + k * ax, cy + k * ay, cz + k * az
        for j in range(len(coarse)):
            g = rim_gap(spans, coarse[j][0], coarse[j][1], ox, oy, oz, b)
            if g < best:
                best, best_e, best_k = g, e, j
    k = (-hw if best_e == 0 else hw) / na
    ox, oy, oz = cx + k * ax, cy + k * ay, cz + k * az
    c0, s0 = coarse[best_k][0], coarse[best_k][1]
    fbest = math.inf
    for j in range(len(fine)):  # cos(a + b), sin(a + b) without trigonometry
        c = c0 * fine[j][0] - s0 * fine[j][1]
        s = s0 * fine[j][0] + c0 * fine[j][1]
        g = rim_gap(spans, c, s, ox, oy, oz, b)
        if g < fbest:
            fbest = g
    return min(best, fbest)


@stage(inline=False)
def drops(h_prev, h, drop):
    """Whether the map drops between two consecutive samples: a decrease of more than ``drop``."""
    return h - h_prev < -drop


@stage(inline=False)
def drop_ahead(spans, x, y, c, s, ahead, samples, drop):
    """A drop (:func:`drops`) between the map samples ``(x, y) + samples (c, s)`` (``samples``: m, from 0
    to ``ahead``; ``(c, s)``: the heading's cos and sin); none where the map is level over the segment."""
    xe, ye = x + c * ahead, y + s * ahead
    if level(spans, min(x, xe), max(x, xe), min(y, ye), max(y, ye)):
        return False
    prev = height(spans, x + c * samples[0], y + s * samples[0])
    for j in range(1, len(samples)):
        h = height(spans, x + c * samples[j], y + s * samples[j])
        if drops(prev, h, drop):
            return True
        prev = h
    return False
