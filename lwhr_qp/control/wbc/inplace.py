"""The whole-body QP of one control step, assembled in place from its named blocks (docs/WBC.md).

:class:`lwhr_qp.control.wbc.terms.StackedTerms` fills the rigid-body terms of one state into a record;
:class:`InPlaceBuilder` holds one set of preallocated arrays of fixed shapes over the layout
``x = [v_dot (14); f1 (3); f2 (3)]`` and overwrites them each step through :func:`write_problem`,
the composition of the block functions of :mod:`lwhr_qp.control.wbc.constraints` and
:mod:`lwhr_qp.control.wbc.costs` at the rows of the step's :class:`RowLayout`:

* the constraint matrix ``C = [G; A]`` with bounds ``l <= C x <= u`` (``l = u = b`` on the
  equality rows), which DAQP takes as it is; the ``qpsolvers.Problem`` holds views of it;
* the task rows ``A_t, b_t`` and their weights, and ``P``, ``q`` from them.

The block functions are stages (:mod:`lwhr_qp.control.stages.jit`): compiled where numba is installed,
as Python within :func:`~lwhr_qp.control.stages.jit.uncompiled` (the reference) or without numba;
``tests/test_wbc.py`` checks the problem against the readable matrix forms of ``tests/wbc_oracle.py``
row by row, and the compiled functions against the Python ones.
"""

from __future__ import annotations

import math

import numpy as np
import qpsolvers

from ... import params as P
from ...errors import InvalidInputError
from ..contact_map import closed_form_forces
from ..distribution.qp import _facet_dirs, _frames, pyramid_apothem
from ..stages import distribution as SD
from ..stages import jit as J
from ..stages.jit import stage
from .constraints import constraint_rows
from .costs import cost_terms
from .formulation import WbcFormulation
from .layout import MAX_JOINTS, NV, NX, PARAMS, REFS, RowLayout, Sizes, records, workspace
from .terms import StackedTerms

_BIG = 1e20  # "no lower bound" on an inequality row (the native workspaces' convention)


class InPlaceBuilder:
    """Preallocated ``P, q, C = [G; A], l, u`` of the whole-body QP, overwritten by :meth:`build`.

    ``problem`` is one ``qpsolvers.Problem`` whose arrays are views of the buffers: it is valid
    until the next :meth:`build` (copy it to keep it, :func:`copy_problem`).  ``At``, ``bt``,
    ``wt`` are the task rows and their weights, ``D`` the dynamics' rows ``[M | -J_m^T]`` and
    ``h_a`` the torques' offset (:meth:`tau`).
    """

    def __init__(
        self,
        F: WbcFormulation,
        *,
        inertia_diag: np.ndarray,
        posture_joints,
        limited_joints,
        torque_limit_in_v_order: np.ndarray,
        wheel_radius: float = P.R,
    ):
        if len(posture_joints) > MAX_JOINTS or len(limited_joints) > MAX_JOINTS:
            raise InvalidInputError(f"at most {MAX_JOINTS} posture and limited joints, got "
                                    f"{len(posture_joints)} and {len(limited_joints)}")  # fmt: skip
        self.F = F
        self.sizes = Sizes(F.facets, (NV - 6) if F.torque_limits else 0, 2 * len(limited_joints), len(posture_joints))
        self.n_cone, self.n_tau, self.n_lim = F.facets + 2, self.sizes.n_tau, self.sizes.n_lim
        probe = self.layout((True, True), False)
        self.n_in, self.n_eq = probe.n_in, probe.n_eq
        n_c = self.n_in + self.n_eq
        self.C = np.zeros((n_c, NX))
        self.u = np.zeros(n_c)
        self.l = np.full(n_c, -_BIG)
        self.sense = np.zeros(n_c, dtype=np.int32)
        self.sense[self.n_in :] = 5  # DAQP: equality rows
        self.G, self.h = self.C[: self.n_in], self.u[: self.n_in]
        self.A, self.b = self.C[self.n_in :], self.u[self.n_in :]
        self.P = np.zeros((NX, NX))
        self.q = np.zeros(NX)
        self.problem = qpsolvers.Problem(self.P, self.q, self.G, self.h, self.A, self.b)
        self.D = np.zeros((NV, NX))
        self._D_act = self.D[6:]  # the actuated rows (a view)
        self.h_a = np.zeros(NV - 6)
        self.At = np.zeros((probe.n_task, NX))
        self.bt = np.zeros(probe.n_task)
        self.wt = np.zeros(probe.n_task)
        self.params = _params(F, inertia_diag, posture_joints, limited_joints, torque_limit_in_v_order, wheel_radius)
        self.refs = workspace(REFS)
        self._records = {c: (records(self.refs, c), records(self.params, c)) for c in (False, True)}
        R = self.refs[0]  # the references' fields, fetched once (a record's attribute costs a microsecond)
        self._wrench, self._fp, self._heading, self._share = R.wrench, R.fp, R.heading, R.share
        self._ground, self._clearance, self._takeoff = R.ground, R.clearance, R.takeoff
        self._dirs = np.array(_facet_dirs(F.facets))
        self._mu = None
        self._write = self._frames = None  # the compiled write_problem's and record_frames' entry points (build)

    def layout(self, active, capped: bool) -> RowLayout:
        """The named rows of contact pattern ``active`` (made once per pattern)."""
        key = (bool(active[0]), bool(active[1]), bool(capped))
        cache = self.__dict__.setdefault("_layouts", {})
        if key not in cache:
            cache[key] = RowLayout(self.sizes, key[:2], key[2])
        return cache[key]

    def labels(self, active, capped: bool) -> list[str]:
        """One label per equality row, then per inequality row (the oracle's, plus ``airborne_i``)."""
        return self.layout(active, capped).labels

    def build(self, t: StackedTerms, refs, mu: float) -> list[str]:
        """Overwrite the problem with step ``t``'s; returns the row labels (:meth:`labels`).  The row
        functions run compiled where the stages do (:func:`lwhr_qp.control.stages.jit.ensure`)."""
        if not (math.isfinite(mu) and mu > 0):
            raise InvalidInputError(f"mu must be > 0, got {mu}")
        active = (bool(refs.contact_active[0]), bool(refs.contact_active[1]))
        c = J.ensure()  # the records as the functions take them (lwhr_qp.control.wbc.layout.records)
        # the terrain frames (distribution.qp's, raising on a degenerate geometry), then the references
        ts = t.as_records[c]
        if c:
            if self._frames is None:
                self._frames = J.entry(record_frames, ts)
            code = self._frames(ts)
        else:
            code = record_frames(ts)
        if code < 0:
            _terrain_frames(t.st.contact_in_world, t.st.contact_normal_in_world, t.frames)  # raises its error
        capped = self._fill_refs(t, refs, mu, active)
        layout = self.layout(active, capped)
        args = (ts, *self._records[c], layout.as_records[c], self._dirs, self.C, self.u, self.D,
                self.h_a, self.At, self.bt, self.wt, self.P, self.q)  # fmt: skip
        if c:  # compiled: the entry point for these arrays' types, bound once (no per-call type dispatch)
            if self._write is None:
                self._write = J.entry(write_problem, *args)
            self._write(*args)
        else:
            write_problem(*args)
        return layout.labels

    def _fill_refs(self, t: StackedTerms, refs, mu: float, active) -> bool:
        """This step's references into the record; returns whether the one-wheel cap applies."""
        F = self.F
        if self._mu != mu:
            self.refs[0].apothem = pyramid_apothem(mu, F.facets)
            self._mu = mu
        self._wrench[:] = refs.wrench
        self._fp[:] = refs.contact_force_task_in_world
        self._heading[:] = refs.heading_in_world
        if active[0] and active[1]:
            return False
        self._ground[:] = refs.ground_height_m
        self._clearance[:] = refs.clearance_m
        self._takeoff[:] = refs.takeoff_x_m
        if active[0] == active[1] or F.one_wheel_support <= 0:
            return False
        # the closed form's (19)-(21) forces for the re-set wrench: the grounded wheel's share
        com = t.st.com_in_world
        p1, p2 = t.st.contact_in_world - com
        self._share[:] = closed_form_forces(np.asarray(refs.wrench, float), p1, p2)
        return True

    def tau(self, x: np.ndarray) -> np.ndarray:
        """Joint torques ``T x + h_a`` (Pinocchio's joint order) of a solution of the current problem."""
        return self._D_act @ x + self.h_a


def _params(F, inertia_diag, posture_joints, limited_joints, tau_limit, radius) -> np.recarray:
    """The parameter record: the formulation's numbers, the robot's limits and joints (docs/WBC.md)."""
    ws = workspace(PARAMS)
    Pa = ws[0]
    for name in PARAMS.names:
        if hasattr(F, name):
            setattr(Pa, name, getattr(F, name))
    Pa.inertia[:] = inertia_diag
    Pa.tau_limit[:] = tau_limit
    Pa.radius = radius
    Pa.n_post = len(posture_joints)
    for k, (iv, iq, home, leg, kind) in enumerate(posture_joints):
        Pa.post_iv[k], Pa.post_iq[k], Pa.post_home[k], Pa.post_leg[k] = iv, iq, home, leg
        Pa.post_roll[k] = int(kind == "hip_roll")
    Pa.n_lim = len(limited_joints)
    for k, (iv, iq, lo, hi) in enumerate(limited_joints):
        Pa.lim_iv[k], Pa.lim_iq[k], Pa.lim_lo[k], Pa.lim_hi[k] = iv, iq, lo, hi
    return ws


@stage
def write_problem(ts, rs, ps, ls, dirs, C, u, D, h_a, At, bt, wt, P, q):
    """One step's whole-body QP: the constraint blocks, then the task blocks and ``P``, ``q``
    (records ``ts``, ``rs``, ``ps``, ``ls``: terms, references, parameters, layout; length 1)."""
    T, R, Pa, L = ts[0], rs[0], ps[0], ls[0]
    constraint_rows(T, R, Pa, L, dirs, C, u, D, h_a)
    cost_terms(T, R, Pa, L, At, bt, wt, P, q)


@stage
def record_frames(ts):
    """:func:`lwhr_qp.control.stages.distribution.terrain_frames` of the TERMS record's contact points and
    normals into its ``frames`` (:func:`_terrain_frames` on the record); returns its code (0: written)."""
    T = ts[0]
    p, n = np.empty(6), np.empty(6)
    for w in range(2):
        for k in range(3):
            p[3 * w + k], n[3 * w + k] = T.points[w, k], T.normals[w, k]
    return SD.terrain_frames(p, n, T.frames)


def _terrain_frames(points, normals, out: np.ndarray) -> None:
    """The terrain frames of the contacts ``points`` (2, 3) on the normals ``normals`` (2, 3) into ``out``
    (2, 3, 3): :func:`lwhr_qp.control.stages.distribution.terrain_frames` (per wheel the rows ``t, s, n``:
    rolling direction ``u x n`` with ``u`` the axle ``p2 - p1``, lateral ``n x t``, normal), the stage
    :func:`lwhr_qp.control.distribution.qp._frames` calls; on a degenerate geometry ``_frames`` raises
    its error."""
    p = np.ascontiguousarray(points, dtype=float).reshape(-1)
    n = np.ascontiguousarray(normals, dtype=float).reshape(-1)
    if SD.terrain_frames(p, n, out) < 0:
        _frames(p[:3], p[3:], n[:3], n[3:])  # raises (distribution.qp's messages)


def copy_problem(problem: qpsolvers.Problem) -> qpsolvers.Problem:
    """A ``qpsolvers.Problem`` that owns its arrays (the builder's views change every step)."""
    return qpsolvers.Problem(
        problem.P.copy(), problem.q.copy(), problem.G.copy(), problem.h.copy(), problem.A.copy(), problem.b.copy()
    )
