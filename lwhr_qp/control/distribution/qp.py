"""The force-distribution QP: built as a ``qpsolvers.Problem`` (inspectable), solved separately.

Variables ``x = f = [f1; f2]`` (GRFs, world frame, N), or ``x = [f; lambda]`` for
``free_fx``.  Cost (``wrench_tracking``):

    1/2 |W (G_C f - lambda)|^2 + 1/2 w_int (n . f)^2 + 1/2 eps |f|^2

with ``n = [-u; u] / sqrt(2)``, ``u = (p2 - p1)/|p2 - p1|``: the null space of
``G_C``, the internal force along the axle.  Penalising exactly that direction makes
the Hessian positive definite without biasing the tracked wrench (docs/PAPER_NOTES.md,
"Regularising the force QP").

Inequalities, per wheel i with terrain normal ``n_i``, rolling direction
``t_i = normalise(u x n_i)`` and ``s_i = n_i x t_i``: an inscribed friction pyramid of
N facets, ``(cos phi_k t_i + sin phi_k s_i) . f_i <= mu cos(pi/N) (n_i . f_i)`` with
``phi_k = (2k + 1) pi / N``, so that a vertex lies on the rolling direction t (for N = 4 the
wheel may push up to ``mu f_n`` along t, the direction it mostly uses), shrunk by
``CONE_SHRINK`` = 1e-6 relative, and
``f_min <= n_i . f_i <= f_max``.  With torque limits, ``-tau_max <= T f <= tau_max``
where ``T`` maps GRFs to joint torques (eq. 22).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import qpsolvers

from ...errors import DegenerateGeometryError, InvalidInputError
from ..contact_map import _geometry, contact_map, uncontrollable_moment
from ..formulation import Formulation
from ..stages import distribution as SD


def _frames(p1, p2, n1, n2) -> np.ndarray:
    """Per wheel ``(t, s, n)`` as rows, shape (2, 3, 3) (:func:`lwhr_qp.control.stages.distribution.terrain_frames`)."""
    p = np.concatenate([np.asarray(p1, dtype=float).reshape(-1), np.asarray(p2, dtype=float).reshape(-1)])
    normals = []
    for i, n in enumerate((n1, n2)):
        n = np.asarray(n, dtype=float)
        if n.shape != (3,):
            raise InvalidInputError(f"n{i + 1} must have shape (3,), got {n.shape}")
        normals.append(n)
    fr = np.empty((2, 3, 3))
    code = SD.terrain_frames(p, np.concatenate(normals), fr)
    if code == -13:
        raise DegenerateGeometryError(f"p2 - p1 = {(p[3:] - p[:3]).tolist()} has (near) zero length: no axle direction")
    if code < 0:
        bad = 1 + next(i for i in range(2) if SD.terrain_frames(p, np.concatenate([normals[i]] * 2), fr) < 0)
        if code == -14:
            raise InvalidInputError(f"n{bad} must be a finite non-zero 3-vector, got {normals[bad - 1]}")
        raise DegenerateGeometryError(f"terrain normal n{bad} is parallel to the axle: no rolling direction")
    return fr


def terrain_frames(p1, p2, n1, n2) -> np.ndarray:
    """Per wheel ``(t, s, n)`` as rows: rolling direction, lateral, normal.  Shape (2, 3, 3)."""
    return _frames(p1, p2, n1, n2)


# The pyramid is inscribed in the circular cone, shrunk by this relative margin so that
# solver tolerances (~1e-9) cannot put a vertex outside the true cone |f_t| <= mu f_n.
CONE_SHRINK = 1e-6


def pyramid_apothem(mu: float, facets: int) -> float:
    """Facet offset: ``d_k . f_t <= mu cos(pi/N) (1 - CONE_SHRINK) f_n``."""
    return mu * math.cos(math.pi / facets) * (1.0 - CONE_SHRINK)


@functools.lru_cache(maxsize=16)
def _facet_dirs(facets: int) -> tuple[tuple[float, float], ...]:
    # facet normals at phi_k = (2k + 1) pi / N: the pyramid's vertices lie at 2 pi k / N, one on t
    return tuple(
        (math.cos((2 * k + 1) * math.pi / facets), math.sin((2 * k + 1) * math.pi / facets)) for k in range(facets)
    )


def _cone_row_lists(frames, mu: float, facets: int) -> list[list[float]]:
    """The 2 N facet rows over ``[f1; f2]`` (:func:`lwhr_qp.control.stages.distribution.cone_rows`), as lists."""
    G = np.empty((2 * facets + 4, 6))
    fr = np.ascontiguousarray(frames, dtype=float).reshape(2, 3, 3)
    SD.cone_rows(fr, np.array(_facet_dirs(facets), dtype=float), pyramid_apothem(mu, facets), G)
    return G[: 2 * facets].tolist()


def cone_rows(frames, mu: float, facets: int) -> np.ndarray:
    """Facet rows ``C`` with ``C f <= 0`` for both wheels: shape (2*facets, 6)."""
    return np.array(_cone_row_lists(frames, mu, facets))


def cone_margins(forces, frames, mu: float, facets: int, f_min: float, f_max: float) -> np.ndarray:
    """Per wheel, the smallest slack over its facets and normal bounds (N); negative = violated
    (:func:`lwhr_qp.control.stages.distribution.cone_margin`)."""
    f = np.ascontiguousarray(forces, dtype=float).reshape(6)
    fr = np.ascontiguousarray(frames, dtype=float).reshape(2, 3, 3)
    dirs, c = np.array(_facet_dirs(facets), dtype=float), pyramid_apothem(mu, facets)
    return np.array([SD.cone_margin(f, i, fr, dirs, c, float(f_min), float(f_max)) for i in range(2)])


@functools.lru_cache(maxsize=32)
def _squared_weights(weights: tuple[float, ...]) -> np.ndarray:
    return np.square(np.asarray(weights, dtype=float))


def build(
    formulation: Formulation,
    wrench,
    p1,
    p2,
    n1,
    n2,
    mu: float | None = None,
    torque_map: np.ndarray | None = None,
    torque_limit: np.ndarray | None = None,
) -> qpsolvers.Problem:
    """The QP for one step.  ``torque_map`` T (8 x 6) gives joint torques ``T f`` (eq. 22)."""
    return build_with_frames(formulation, wrench, p1, p2, n1, n2, mu, torque_map, torque_limit)[0]


def build_with_frames(formulation, wrench, p1, p2, n1, n2, mu=None, torque_map=None, torque_limit=None):
    """:func:`build`, also returning the terrain frames it used (so callers need not recompute them)."""
    lam = np.asarray(wrench, dtype=float)
    if lam.shape != (6,) or not math.isfinite(float(lam.sum())):
        raise InvalidInputError(f"wrench must be a finite (6,) array, got {lam}")
    mu = formulation.mu if mu is None else float(mu)
    if not (math.isfinite(mu) and mu > 0):
        raise InvalidInputError(f"mu must be > 0, got {mu}")
    G = contact_map(p1, p2)
    frames = _frames(p1, p2, n1, n2)
    a = np.asarray(p1, dtype=float).tolist()
    b = np.asarray(p2, dtype=float).tolist()
    ux, uy, uz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    k = 1.0 / math.sqrt(2.0 * (ux * ux + uy * uy + uz * uz))
    n_int = np.array([-ux * k, -uy * k, -uz * k, ux * k, uy * k, uz * k])  # unit, spans null(G_C)
    N = formulation.facets

    # inequalities on f: cones, normal bounds, torque limits
    z3 = [0.0, 0.0, 0.0]
    n1f, n2f = list(frames[0][2]), list(frames[1][2])
    bound_rows = [n1f + z3, z3 + n2f, [-x for x in n1f] + z3, z3 + [-x for x in n2f]]
    rows = [np.array(_cone_row_lists(frames, mu, N) + bound_rows)]
    fmax, fmin = formulation.f_max, formulation.f_min
    h = [np.array([0.0] * (2 * N) + [fmax, fmax, -fmin, -fmin])]
    if formulation.torque_limits:
        if torque_map is None or torque_limit is None:
            raise InvalidInputError(
                f"formulation {formulation.name!r} needs torque_map and torque_limit (the robot state)"
            )
        T = np.asarray(torque_map, float)
        lim = np.asarray(torque_limit, float)
        rows += [T, -T]
        h += [lim, lim]
    Gf = rows[0] if len(rows) == 1 else np.vstack(rows)
    hf = h[0] if len(h) == 1 else np.concatenate(h)

    if not formulation.free_fx:
        m = uncontrollable_moment(lam, p1, p2)
        if abs(m) > formulation.output_tolerance * max(1.0, max(map(abs, lam.tolist()))):
            raise InvalidInputError(
                f"formulation {formulation.name!r}: tracked wrench violates the output constraint, "
                f"mu^O_O,y = {m:.3g} N m (re-set it first, eq. 18)"
            )
        GW = G.T * _squared_weights(formulation.wrench_weights)  # G^T W^2
        P = GW @ G + formulation.w_int * np.outer(n_int, n_int)
        if formulation.eps:
            P += formulation.eps * np.eye(6)
        return qpsolvers.Problem(P, -(GW @ lam), Gf, hf), frames

    # free_fx: x = [f; lambda];  G_C f - lambda = 0 and mu^O_O,y(lambda) = 0 (redundant rows)
    P, q, A = np.empty((12, 12)), np.empty(12), np.empty((7, 12))
    F = formulation
    SD.free_fx_cost(lam, np.array(a + b), float(F.w_int), float(F.eps), _squared_weights(F.wrench_weights), P, q, A)
    Gx = np.hstack([Gf, np.zeros((Gf.shape[0], 6))])
    return qpsolvers.Problem(P, q, Gx, hf, A, np.zeros(7)), frames


class QPBuilder:
    """:func:`build_with_frames` into preallocated arrays, for the per-step path.

    One ``qpsolvers.Problem`` is kept and its ``P``, ``q``, ``G`` (and ``h`` where it changes)
    are updated in place by the step's stages (:mod:`lwhr_qp.control.stages.distribution`: the
    facet and bound rows of ``G``, and ``P = A^T A`` with ``A = [W G_C; sqrt(w_int) n^T;
    sqrt(eps) I]``, the cost's three terms as a stacked least-squares matrix,
    ``q = -(W G_C)^T (W lambda)``); the compiled step writes the same arrays.  The same problem as
    :func:`build` to rounding (``tests/test_distribution.py`` checks it at 1e-12 relative).
    The returned problem is overwritten by the next :meth:`build`; copy it to keep it.
    Formulations with ``free_fx`` are built by :func:`build_with_frames`.
    """

    def __init__(self, formulation: Formulation):
        if formulation.free_fx:
            raise InvalidInputError("QPBuilder: free_fx formulations are built by build_with_frames")
        F = self.formulation = formulation
        N = F.facets
        n_in = 2 * N + 4 + (16 if F.torque_limits else 0)
        self._w = np.sqrt(_squared_weights(F.wrench_weights)).tolist()  # |w_i|: W = diag(w), W^2 as in build
        self._sqrt_w_int = math.sqrt(F.w_int)
        # A = [W G_C; sqrt(w_int) n^T; sqrt(eps) I]: rows 0-2 and 6-12 are constant but for n
        A = np.zeros((13, 6))
        A[0:6] = contact_map(np.array([0.0, -1.0, -1.0]), np.array([0.0, 1.0, -1.0])) * np.array(self._w)[:, None]
        A[7:13] = math.sqrt(F.eps) * np.eye(6)
        self._A = A  # rows 3-6 (W [p1]x [p2]x, and the n row) are written each step
        self._w_arr = np.array(self._w)
        self._frames_buf = np.empty((2, 3, 3))
        P = np.empty((6, 6))
        q = np.empty(6)
        G = np.zeros((n_in, 6))
        h = np.zeros(n_in)
        h[2 * N : 2 * N + 4] = [F.f_max, F.f_max, -F.f_min, -F.f_min]
        self.problem = qpsolvers.Problem(P, q, G, h)
        # the problem's own arrays are the buffers (whether or not Problem copied them)
        self._P, self._q, self._G, self._h = self.problem.P, self.problem.q, self.problem.G, self.problem.h
        self._lim: np.ndarray | None = None
        self.h_scale = max(1.0, float(h.max()), -float(h.min()))
        self._dirs = np.array(_facet_dirs(N), dtype=float)

    def build(self, wrench, p1, p2, n1, n2, mu=None, torque_map=None, torque_limit=None):
        """``(problem, frames)`` as :func:`build_with_frames` returns them, in the preallocated arrays."""
        F = self.formulation
        lam = np.asarray(wrench, dtype=float)
        lam_f = lam.tolist()
        if lam.shape != (6,) or not math.isfinite(sum(lam_f)):
            raise InvalidInputError(f"wrench must be a finite (6,) array, got {lam}")
        mu = F.mu if mu is None else float(mu)
        if not (math.isfinite(mu) and mu > 0):
            raise InvalidInputError(f"mu must be > 0, got {mu}")
        a, b, *_ = _geometry(p1, p2)  # the validation contact_map does
        p = np.array(a + b)
        frames = _frames(a, b, n1, n2)
        # facet rows (ck t + sk s) - c n per wheel, then n_i . f_i <= f_max and -n_i . f_i <= -f_min
        SD.cone_rows(frames, self._dirs, pyramid_apothem(mu, F.facets), self._G)
        if F.torque_limits:
            self._torque_rows(torque_map, torque_limit)
        m = float(SD.uncontrollable_moment(lam, p))
        if abs(m) > F.output_tolerance * max(1.0, max(map(abs, lam_f))):
            raise InvalidInputError(
                f"formulation {F.name!r}: tracked wrench violates the output constraint, "
                f"mu^O_O,y = {m:.3g} N m (re-set it first, eq. 18)"
            )
        # P = G_C^T W^2 G_C + w_int n n^T + eps I and q = -G_C^T W^2 lambda, as A^T A and -(W G_C)^T W lambda
        SD.qp_cost(lam, p, self._w_arr, self._sqrt_w_int, self._A, self._P, self._q)
        return self.problem, frames

    def _torque_rows(self, torque_map, torque_limit) -> None:
        """The torque-limit rows ``-tau_max <= T f <= tau_max`` of ``G`` and ``h``."""
        F = self.formulation
        N = F.facets
        G = self._G
        if torque_map is None or torque_limit is None:
            raise InvalidInputError(f"formulation {F.name!r} needs torque_map and torque_limit (the robot state)")
        SD.torque_rows(np.ascontiguousarray(torque_map, dtype=float), 2 * N + 4, G)
        if self._lim is None or not np.array_equal(self._lim, torque_limit):
            self._lim = np.array(torque_limit, dtype=float)
            self._h[2 * N + 4 : 2 * N + 12] = self._lim
            self._h[2 * N + 12 :] = self._lim
            h = self._h
            self.h_scale = max(1.0, float(h.max()), -float(h.min()))

