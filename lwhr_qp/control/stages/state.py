"""State assembly: MuJoCo ``(qpos, qvel)`` -> Pinocchio ``(q, v)``, and the step's state from
Pinocchio's results (the symmetrised M, the CoM and J_com, the base angular velocity in the
world, the wheels, the contact points on the slope and the material and geometric contact
Jacobians).

Pinocchio's algorithms (forward kinematics, joint Jacobians, CRBA, CoM) run before, called from
Python (:meth:`lwhr_qp.control.model.LwhrModel.state`); these stages read their arrays.  The state
is one length-1 record array (:func:`state_dtype`), whose fields
:class:`~lwhr_qp.control.model.RobotState`'s arrays view.  The contact point is eq. (5) / Table I's
last row: ``R`` from the wheel centre along ``-n`` projected into the wheel plane.  The material
point's Jacobian is ``[I  -[p]x] J`` on the columns of the joints that support the wheel (``cols``);
the geometric point's is the same without the wheel's spin column (``wheel_v``).
"""

from __future__ import annotations

import math

import numpy as np

from . import ground as G
from . import terrain as T
from .jit import stage

PARALLEL_AXIS = -1  # the error code of a wheel axis parallel to the terrain normal (stages.distribution.ERRORS)


def state_dtype(nv: int) -> np.dtype:
    """The state record for a model with ``nv`` velocities (the robot's constants, then the state)."""
    return np.dtype([
        ("radius", "f8"), ("cols", "i8", (2, nv)), ("wheel_v", "i8", (2,)),
        ("com", "f8", (3,)), ("vcom", "f8", (3,)), ("omega", "f8", (3,)),
        ("centre", "f8", (2, 3)), ("axis", "f8", (2, 3)), ("normal", "f8", (2, 3)), ("contact", "f8", (2, 3)),
        ("slope", "f8", (2,)), ("height", "f8", (2,)), ("prev_centre", "f8", (2, 3)),
        ("M", "f8", (nv, nv)), ("jac", "f8", (15, nv)),
    ])  # fmt: skip


@stage(inline=False)
def bridge(qpos, qvel, q, v, idx):
    """MuJoCo ``(qpos, qvel)`` -> Pinocchio ``(q, v)``: ``q[j] = src[idx[j]]`` with ``src`` = qpos, then the
    cos and sin of the continuous wheels' angles (the base quaternion normalised, wxyz -> xyzw by
    ``idx``); ``v[j] = vel[idx[nq + j]]`` with the base's linear velocity rotated into the base frame
    (``R^T v_world``), the rates as they are.  ``idx``: the gathers of q, of v and the wheels' qpos
    indices, end to end."""
    nq, nv = q.shape[0], v.shape[0]
    nc = idx.shape[0] - nq - nv
    src = np.empty(15 + 2 * nc)
    for i in range(15):
        src[i] = qpos[i]
    w, x, y, z = qpos[3], qpos[4], qpos[5], qpos[6]
    n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w * n, x * n, y * n, z * n
    for j in range(nc):
        a = qpos[idx[nq + nv + j]]
        src[15 + j] = math.cos(a)
        src[15 + nc + j] = math.sin(a)
    vel = np.empty(14)
    for i in range(14):
        vel[i] = qvel[i]
    vx, vy, vz = qvel[0], qvel[1], qvel[2]
    vel[0] = (1 - 2 * (y * y + z * z)) * vx + 2 * (x * y + w * z) * vy + 2 * (x * z - w * y) * vz
    vel[1] = 2 * (x * y - w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z + w * x) * vz
    vel[2] = 2 * (x * z + w * y) * vx + 2 * (y * z - w * x) * vy + (1 - 2 * (x * x + y * y)) * vz
    for i in range(nq):
        q[i] = src[idx[i]]
    for i in range(nv):
        v[i] = vel[idx[nq + i]]


@stage(inline=False)
def dynamics(ss, Mp, Jcom, com0, vcom0, RB, v):
    """M (symmetrised when Pinocchio filled the upper triangle only), the CoM, its velocity and
    Jacobian, and the base angular velocity in the world ``R_B v[3:6]``."""
    s = ss[0]
    nv = v.shape[0]
    M, jac = s.M, s.jac
    upper = Mp[6, 0] == 0.0 and Mp[0, 6] != 0.0
    for i in range(nv):
        for j in range(nv):
            M[i, j] = Mp[min(i, j), max(i, j)] if upper else Mp[i, j]
    for k in range(3):
        s.com[k] = com0[k]
        s.vcom[k] = vcom0[k]
        for j in range(nv):
            jac[k, j] = Jcom[k, j]
        s.omega[k] = RB[k, 0] * v[3] + RB[k, 1] * v[4] + RB[k, 2] * v[5]


@stage(inline=False)
def wheels(ss, t1, R1, t2, R2):
    """The wheel centres (the joints' placements) and axes (the joint frames' y) in the world."""
    s = ss[0]
    for k in range(3):
        s.centre[0, k], s.centre[1, k] = t1[k], t2[k]
        s.axis[0, k], s.axis[1, k] = R1[k, 1], R2[k, 1]


@stage(inline=False)
def contact_point(c, a, n, R, p):
    """The geometric contact ``p`` (3,): ``c + R d / |d|`` with ``d = (n.a) a - n`` (-n in the wheel plane).
    Returns False (``p`` unwritten) where the axis is parallel to the normal."""
    k = n[0] * a[0] + n[1] * a[1] + n[2] * a[2]
    dx, dy, dz = k * a[0] - n[0], k * a[1] - n[1], k * a[2] - n[2]
    nd = math.sqrt(dx * dx + dy * dy + dz * dz)
    if nd < 1e-9:
        return False
    s = R / nd
    p[0], p[1], p[2] = c[0] + s * dx, c[1] + s * dy, c[2] + s * dz
    return True


@stage(inline=False)
def contacts(ss, J):
    """Per wheel, the terrain normal of ``slope`` (theta_g along +x), the contact point on it, and the
    material and geometric contact Jacobians from Pinocchio's world-frame joint Jacobians ``J`` (6, nv).
    Returns 0, or ``PARALLEL_AXIS``."""
    s = ss[0]
    nv = J.shape[1]
    jac = s.jac
    for i in range(2):
        th = s.slope[i]
        s.normal[i, 0], s.normal[i, 1], s.normal[i, 2] = -math.sin(th), 0.0, math.cos(th)
        if not contact_point(s.centre[i], s.axis[i], s.normal[i], s.radius, s.contact[i]):
            return PARALLEL_AXIS
        px, py, pz = s.contact[i, 0], s.contact[i, 1], s.contact[i, 2]
        r = 3 + 3 * i
        for j in range(nv):  # [I  -[p]x] J on the supporting joints' columns
            a0, a1, a2, b0, b1, b2 = J[0, j], J[1, j], J[2, j], J[3, j], J[4, j], J[5, j]
            keep = s.cols[i, j] != 0
            jac[r, j] = a0 + pz * b1 - py * b2 if keep else 0.0
            jac[r + 1, j] = a1 - pz * b0 + px * b2 if keep else 0.0
            jac[r + 2, j] = a2 + py * b0 - px * b1 if keep else 0.0
            for k in range(3):  # the geometric point's: the same without the wheel's spin column
                jac[r + 6 + k, j] = 0.0 if j == s.wheel_v[i] else jac[r + k, j]
    return 0


@stage(inline=False)
def slopes_under(ss, es, spans):
    """The slope feed-forward (Sec. IV: theta_g given by feedforward): the map's slope under the
    previous step's wheel centres (one step old); without a map (the contact estimate's record ``es``
    ``sensed``), the slope sensed under each wheel up to the previous step (:mod:`.ground`)."""
    s = ss[0]
    sensed = es[0].sensed != 0.0
    for i in range(2):
        s.slope[i] = G.slope(es, i) if sensed else T.slope(spans, s.prev_centre[i, 0], s.prev_centre[i, 1])


@stage(inline=False)
def ground(ss, es, spans):
    """The map's height (without one, the sensed ground's) at each contact point; this step's centres
    kept for the next slope look-up."""
    s = ss[0]
    sensed = es[0].sensed != 0.0
    for i in range(2):
        x = s.contact[i, 0]
        s.height[i] = G.height(es, i, x) if sensed else T.height(spans, x, s.contact[i, 1])
        for k in range(3):
            s.prev_centre[i, k] = s.centre[i, k]


@stage(inline=False)
def assemble(ss, es, spans, Mp, J, Jcom, com0, vcom0, RB, t1, R1, t2, R2, v):
    """The compiled step's state: :func:`dynamics`, :func:`wheels`, :func:`slopes_under`, :func:`contacts`,
    :func:`ground` (the terrain from the map's ``spans``, or without one from the contact estimate's
    record ``es``).  Returns 0 or an error code."""
    dynamics(ss, Mp, Jcom, com0, vcom0, RB, v)
    wheels(ss, t1, R1, t2, R2)
    slopes_under(ss, es, spans)
    code = contacts(ss, J)
    if code != 0:
        return code
    ground(ss, es, spans)
    return 0


@stage
def contact_velocities(Jm, v, out):
    """The wheels' material points' velocities at the contacts, ``J_m v`` (the slip, :mod:`lwhr_qp.friction`):
    ``Jm`` the material contact Jacobians stacked (6, nv), into ``out`` (6,); the compiled step's and the
    Python path's."""
    nv = v.shape[0]
    for r in range(6):
        s = 0.0
        for j in range(nv):
            s += Jm[r, j] * v[j]
        out[r] = s
