"""Force distribution: the strategy that turns a desired CoM wrench into two wheel GRFs.

Strategies (switchable by name at construction and between steps):

* ``closed-form``: the paper's reformed map, eqs. (19)-(21).  Knows nothing of friction.
* ``qp``: a formulation (``formulations/*.toml``) solved by any installed qpsolvers
  backend or by a native persistent workspace (``proxqp-native``, ``osqp-native``,
  ``daqp-native``).
* ``auto``: the closed form when its forces lie inside every cone and bound (and
  torque limit, if the formulation has them), the QP otherwise; ``last.strategy``
  records which of the two answered.

Failure policy: a solver exception, an infeasible or inaccurate answer never
reaches the caller as NaN.  It is reported in ``last`` (``found = False``, the
status, and ``last.error`` holding a :class:`~lwhr_qp.errors.SolverError` with the
failed problem), ``fallbacks`` is incremented, and the *closed form projected into
the cones* is returned: each wheel's normal force is clamped to ``[f_min, f_max]``
and its tangential force scaled down until every facet holds.
"""

from __future__ import annotations

import math
import time

import numpy as np
import qpsolvers

from ...errors import InvalidInputError, SolverError
from ..contact_map import closed_form_forces, reset_wrench
from ..formulation import Formulation, load_formulation
from ..stages import distribution as SD
from .qp import QPBuilder, _facet_dirs, _frames, build, build_with_frames, cone_margins, pyramid_apothem
from .result import DistributionResult
from .single import build_single, qpsolvers_name, single_contact_forces
from .solvers import NATIVE_SOLVERS, SOLVER_OPTIONS, check_solver_name, installed_solvers
from .workspaces import NATIVE

STRATEGIES = ("closed-form", "qp", "auto")
FEASIBILITY_TOL = 1e-6

__all__ = [
    "STRATEGIES",
    "DistributionResult",
    "ForceDistributor",
    "build",
    "installed_solvers",
    "make_distributor",
    "project_into_cones",
]


def check_strategy(name) -> str:
    if name not in STRATEGIES:
        raise InvalidInputError(f"unknown strategy {name!r}; choose one of: {', '.join(STRATEGIES)}")
    return name


def project_into_cones(forces, frames, mu, facets, f_min, f_max) -> np.ndarray:
    """Clamp each normal force into [f_min, f_max] and scale the tangential part into the pyramid
    (:func:`lwhr_qp.control.stages.distribution.project_into_cones`, the QP's facets)."""
    out = np.empty(6)
    f = np.ascontiguousarray(forces, dtype=float).reshape(6)
    fr = np.ascontiguousarray(frames, dtype=float).reshape(2, 3, 3)
    dirs = np.array(_facet_dirs(facets), dtype=float)
    SD.project_into_cones(f, fr, dirs, pyramid_apothem(mu, facets), float(f_min), float(f_max), out)
    return out


class ForceDistributor:
    """Holds the strategy, the solver workspace and the last result.

    ``last.error`` is the wrapped :class:`SolverError` of a failed QP (``None`` otherwise).
    """

    def __init__(
        self,
        strategy: str = "closed-form",
        solver: str | None = None,
        formulation=None,
        theta_o: float = math.pi / 2,
        strict: bool = False,
    ):
        self.formulation: Formulation = load_formulation(formulation)
        self.solver = check_solver_name(solver if solver is not None else self.formulation.solver)
        self.strategy = check_strategy(strategy)
        self.theta_o = theta_o
        self.strict = strict
        self.fallbacks = 0
        self.last: DistributionResult | None = None
        self.torque_map: np.ndarray | None = None
        self.torque_limit: np.ndarray | None = None
        self._workspace = NATIVE[self.solver]() if self.solver in NATIVE_SOLVERS else None
        # the QP in preallocated arrays, updated in place each step (free_fx: built anew)
        self._builder = None if self.formulation.free_fx else QPBuilder(self.formulation)
        self.record: list | None = None  # set to [] to record every solve's inputs (studies/timing.py)

    # -------------------------------------------------------------- switching
    def set_strategy(self, strategy: str) -> None:
        self.strategy = check_strategy(strategy)

    def set_torque_map(self, torque_map: np.ndarray, torque_limit: np.ndarray) -> None:
        """``tau = torque_map @ f`` (8 x 6, eq. 22 with ``f_C = -f``) for torque-limited formulations."""
        self.torque_map = np.asarray(torque_map, float)
        self.torque_limit = np.asarray(torque_limit, float)

    # -------------------------------------------------------------- solving
    def solve(self, wrench, p1, p2, n1, n2, mu: float | None = None) -> np.ndarray:
        """GRFs ``[f1; f2]`` (world frame, N) for the desired wrench ``[f_G; mu_G]``."""
        t0 = time.perf_counter()
        _check_inputs(wrench, p1, p2, n1, n2)
        mu = self.formulation.mu if mu is None else _check_mu(mu)
        if self.record is not None:
            self.record.append(tuple(np.array(a, dtype=float) for a in (wrench, p1, p2, n1, n2)) + (mu,))
        if self.strategy == "closed-form":
            res = self._closed_form(wrench, p1, p2, n1, n2, mu)
        elif self.strategy == "qp":
            res = self._qp(wrench, p1, p2, n1, n2, mu)
        else:
            res = self._closed_form(wrench, p1, p2, n1, n2, mu)
            if not (res.inside_cones and self._within_torque(res.forces)):
                res = self._qp(wrench, p1, p2, n1, n2, mu)
        res.distribution_time_us = (time.perf_counter() - t0) * 1e6
        self.last = res
        return res.forces

    def solve_single(self, wrench, p1, p2, n1, n2, mu: float | None, wheel: int) -> np.ndarray:
        """GRFs ``[f1; f2]`` with ``wheel`` (0 or 1) the only contact, for the *set* wrench.

        The other wheel is airborne and gets zero force; see :mod:`.single` for what one
        contact can realise.  ``last`` and ``fallbacks`` behave as in :meth:`solve`.
        """
        _check_inputs(wrench, p1, p2, n1, n2)
        mu = self.formulation.mu if mu is None else _check_mu(mu)
        F = self.formulation
        t0 = time.perf_counter()
        f = single_contact_forces(wrench, p1 if wheel == 0 else p2, wheel)
        frames = _frames(p1, p2, n1, n2)
        margins = cone_margins(f, frames, mu, F.facets, F.f_min, F.f_max)
        res = DistributionResult(
            forces=f,
            strategy="closed-form",
            solver=None,
            status=f"single contact (wheel {wheel + 1})",
            found=True,
            solve_time_us=(time.perf_counter() - t0) * 1e6,
        )
        if self.strategy == "qp" or (
            self.strategy == "auto" and not (margins[wheel] >= -1e-6 and self._within_torque(f))
        ):
            res = self._qp_single(wrench, p1, p2, n1, n2, mu, wheel, f, frames)
        self.last = res
        return res.forces

    def _qp_single(self, wrench, p1, p2, n1, n2, mu, wheel, f_closed, frames) -> DistributionResult:
        F = self.formulation
        problem = build_single(F, wrench, p1, p2, n1, n2, wheel, mu, self.torque_map, self.torque_limit)
        solver = qpsolvers_name(self.solver)
        t0 = time.perf_counter()
        x, found, error = None, False, None
        try:
            sol = qpsolvers.solve_problem(problem, solver=solver, **SOLVER_OPTIONS.get(solver, {}))
            x, found = sol.x, bool(sol.found)
        except Exception as exc:  # noqa: BLE001 - wrapped with the failed problem, never lost
            error = SolverError(f"{solver} raised {type(exc).__name__}: {exc}", problem=problem)
        dt = (time.perf_counter() - t0) * 1e6
        residual = _primal_residual(problem, x) if x is not None and math.isfinite(float(np.sum(x))) else math.inf
        ok = found and residual <= FEASIBILITY_TOL * max(1.0, float(np.abs(problem.h).max()), abs(float(problem.b[0])))
        f = np.zeros(6)
        if ok:
            f[3 * wheel : 3 * wheel + 3] = x
        else:
            if error is None:
                error = SolverError(f"{solver}: single-contact QP not solved, residual {residual:.3g}", problem=problem)
            if self.strict:
                raise error
            self.fallbacks += 1
            f[3 * wheel : 3 * wheel + 3] = project_into_cones(f_closed, frames, mu, F.facets, F.f_min, F.f_max)[
                3 * wheel : 3 * wheel + 3
            ]
        res = DistributionResult(
            forces=f,
            strategy="qp",
            solver=self.solver,
            status=f"single contact (wheel {wheel + 1})" + ("" if ok else " (fallback)"),
            found=ok,
            primal_residual=residual if math.isfinite(residual) else float("inf"),
            solve_time_us=dt,
            fallback=None if ok else "projected-closed-form",
            problem=problem,
        )
        res.error = error
        return res

    def _tracked(self, wrench, p1, p2):
        return reset_wrench(wrench, p1, p2) if self.formulation.free_fx else wrench

    def _within_torque(self, forces) -> bool:
        if not self.formulation.torque_limits or self.torque_map is None:
            return True
        c = np.ascontiguousarray  # |T f| <= tau_max + FEASIBILITY_TOL (stages.distribution.within_torque)
        return bool(SD.within_torque(c(self.torque_map, dtype=float), c(forces, dtype=float).reshape(6),
                                     c(self.torque_limit, dtype=float)))  # fmt: skip

    def _closed_form(self, wrench, p1, p2, n1, n2, mu) -> DistributionResult:
        t0 = time.perf_counter()
        lam = self._tracked(wrench, p1, p2)
        f = closed_form_forces(lam, p1, p2, self.theta_o)
        dt = (time.perf_counter() - t0) * 1e6
        _check_normal(n1, "n1")  # the normals' validation of the QP path; the terrain frames (and
        _check_normal(n2, "n2")  # their degenerate cases) only when the cone margins are read
        F = self.formulation
        return DistributionResult(
            forces=f,
            strategy="closed-form",
            solver=None,
            status="closed-form",
            found=True,
            solve_time_us=dt,
            _wrench_residual=lambda: wrench_residual(f, lam, p1, p2),
            _cone_margins=lambda: cone_margins(f, _frames(p1, p2, n1, n2), mu, F.facets, F.f_min, F.f_max),
        )

    def _qp(self, wrench, p1, p2, n1, n2, mu) -> DistributionResult:
        F = self.formulation
        t_build = time.perf_counter()
        if self._builder is not None:  # in place: the problem is overwritten by the next step's
            problem, frames = self._builder.build(wrench, p1, p2, n1, n2, mu, self.torque_map, self.torque_limit)
            h_scale = self._builder.h_scale
        else:
            problem, frames = build_with_frames(F, wrench, p1, p2, n1, n2, mu, self.torque_map, self.torque_limit)
            h_scale = max(1.0, float(problem.h.max()), -float(problem.h.min()))
        t0 = time.perf_counter()
        build_us = (t0 - t_build) * 1e6
        error = None
        x, status, iters, found = None, "exception", 0, False
        try:
            x, status, iters, found = solve_with(self._workspace, self.solver, problem)
        except Exception as exc:  # noqa: BLE001 - wrapped with the failed problem, never lost
            problem = _snapshot(problem) if self._builder is not None else problem
            error = SolverError(f"{self.solver} raised {type(exc).__name__}: {exc}", problem=problem)
        dt = (time.perf_counter() - t0) * 1e6
        residual = math.inf
        if x is not None and math.isfinite(sum(x.tolist())):
            residual = _primal_residual(problem, x)
        ok = found and residual <= FEASIBILITY_TOL * h_scale
        lam = self._tracked(wrench, p1, p2)
        fallback = None
        if ok:
            f = np.array(x[:6], dtype=float)
        else:
            if error is None:
                problem = _snapshot(problem) if self._builder is not None else problem
                error = SolverError(f"{self.solver}: status {status}, primal residual {residual:.3g}", problem=problem)
            if self.strict:
                raise error
            self.fallbacks += 1
            fallback = "projected-closed-form"
            f = project_into_cones(
                closed_form_forces(lam, p1, p2, self.theta_o), frames, mu, F.facets, F.f_min, F.f_max
            )
            if not found and status in ("solved", "exception"):
                status = "failed"
        res = DistributionResult(
            forces=f,
            strategy="qp",
            solver=self.solver,
            status=status if ok else f"{status} (fallback)",
            found=ok,
            iterations=iters,
            primal_residual=residual if math.isfinite(residual) else float("inf"),
            solve_time_us=dt,
            build_time_us=build_us,
            _wrench_residual=lambda: wrench_residual(f, lam, p1, p2),
            _cone_margins=lambda: cone_margins(f, frames, mu, F.facets, F.f_min, F.f_max),
            fallback=fallback,
            problem=problem,
        )
        res.error = error
        return res


def _check_normal(n, name: str) -> None:
    """A terrain normal must be a finite, non-zero (3,) vector (the checks of ``qp._frames``)."""
    if type(n) is not np.ndarray or n.dtype != np.float64:
        n = np.asarray(n, dtype=float)
    if n.shape != (3,):
        raise InvalidInputError(f"{name} must have shape (3,), got {n.shape}")
    x, y, z = n.tolist()
    nn = math.sqrt(x * x + y * y + z * z)
    if not math.isfinite(nn) or nn < 1e-9:
        raise InvalidInputError(f"{name} must be a finite non-zero 3-vector, got {n}")


_INPUT_SHAPES = (("wrench", (6,)), ("p1", (3,)), ("p2", (3,)), ("n1", (3,)), ("n2", (3,)))


def _check_inputs(*arrays) -> None:
    """``solve``'s arrays are real numbers of their shapes (strings, complex numbers and objects are
    refused, not cast); finiteness is checked where each is used."""
    for (name, shape), a in zip(_INPUT_SHAPES, arrays):
        if type(a) is np.ndarray and a.dtype == np.float64 and a.shape == shape:
            continue  # the control loop's case, at no cost
        arr = np.asarray(a)
        if arr.dtype.kind not in "iuf" or arr.shape != shape:
            raise InvalidInputError(f"{name} must be {shape[0]} real numbers, got {a!r}")


def _check_mu(mu) -> float:
    if isinstance(mu, (bool, np.bool_, complex, np.complexfloating, str, bytes)):
        raise InvalidInputError(f"mu must be a number, got {mu!r}")
    try:
        mu = float(mu)
    except (TypeError, ValueError):
        raise InvalidInputError(f"mu must be a number, got {mu!r}") from None
    if not (math.isfinite(mu) and mu > 0):
        raise InvalidInputError(f"mu must be > 0, got {mu}")
    return mu


def wrench_residual(forces, wrench, p1, p2) -> np.ndarray:
    """``G_C f - lambda`` (eq. 13) in plain floats: f_1 + f_2 - f_G and p_1 x f_1 + p_2 x f_2 - mu_G."""
    f = np.asarray(forces, dtype=float).tolist()
    w = np.asarray(wrench, dtype=float).tolist()
    a = np.asarray(p1, dtype=float).tolist()
    b = np.asarray(p2, dtype=float).tolist()
    m = [
        a[1] * f[2] - a[2] * f[1] + b[1] * f[5] - b[2] * f[4],
        a[2] * f[0] - a[0] * f[2] + b[2] * f[3] - b[0] * f[5],
        a[0] * f[1] - a[1] * f[0] + b[0] * f[4] - b[1] * f[3],
    ]
    return np.array([f[0] + f[3] - w[0], f[1] + f[4] - w[1], f[2] + f[5] - w[2], m[0] - w[3], m[1] - w[4], m[2] - w[5]])


def _iterations(sol) -> int:
    """The solver's iteration count from qpsolvers' ``extras`` (quadprog reports ``[iterations, ...]``)."""
    extras = getattr(sol, "extras", {}) or {}
    for key in ("iter", "iterations", "iter_ext"):
        if key in extras:
            return int(np.ravel(extras[key])[0])
    info = extras.get("info")
    return getattr(info, "iter", 0) if info is not None else 0


def _snapshot(problem) -> qpsolvers.Problem:
    """A copy of a problem whose arrays the next step overwrites (kept with a failure)."""
    P, q, G, h, A, b = (None if a is None else np.array(a) for a in (problem.P, problem.q, problem.G, problem.h,
                                                                       problem.A, problem.b))  # fmt: skip
    return qpsolvers.Problem(P, q, G, h, A, b)


def solve_with(workspace, solver: str, problem) -> tuple:
    """``(x, status, iterations, found)`` of ``problem`` from a native ``workspace``, or, when it is
    ``None``, from qpsolvers' ``solver`` with the project's tolerances (``SOLVER_OPTIONS``).
    Solver exceptions propagate: each caller wraps them with its own problem."""
    if workspace is not None:
        return workspace.solve(problem)
    sol = qpsolvers.solve_problem(problem, solver=solver, **SOLVER_OPTIONS.get(solver, {}))
    found = bool(sol.found)
    return sol.x, "solved" if found else "not found", int(_iterations(sol)), found


def _primal_residual(problem, x) -> float:
    """The largest violation of ``G x <= h`` and ``A x = b`` (0 when both hold)."""
    r = 0.0
    if problem.G is not None:
        r = max(r, float((problem.G @ x - problem.h).max(initial=0.0)))
    if problem.A is not None:
        r = max(r, float(np.abs(problem.A @ x - problem.b).max()))
    return r


def make_distributor(strategy: str, solver: str | None = None, formulation=None) -> ForceDistributor:
    """The fixed entry point: ``.solve(wrench, p1, p2, n1, n2, mu)`` -> (6,) GRFs; ``.last``."""
    return ForceDistributor(strategy, solver=solver, formulation=formulation)
