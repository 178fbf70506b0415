"""The whole-body QP as an actuation layer: state and task references in, joint torques out."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np
import qpsolvers

from ... import params as P
from ...errors import SolverError
from ...robot import scale_formulation
from ..distribution import solve_with
from ..distribution.solvers import NATIVE_SOLVERS, check_solver_name
from ..distribution.workspaces import NATIVE
from ..model import LwhrModel, RobotState
from ..stages import jit as J
from ..stages.jit import stage
from .build import FORCES, NV, V_DOT, TaskReferences
from .formulation import WbcFormulation, load_wbc_formulation
from .inplace import InPlaceBuilder, StackedTerms, copy_problem

FEASIBILITY_TOL = 1e-6


@dataclass
class WbcResult:
    """One whole-body solve: torques (actuator order, before clipping), GRFs, accelerations."""

    tau: np.ndarray | None  # (8,) actuator order
    forces: np.ndarray | None  # (6,) GRFs [f1; f2], world frame
    v_dot: np.ndarray | None  # (14,) Pinocchio order
    found: bool
    status: str
    solver: str
    iterations: int
    build_time_us: float
    solve_time_us: float
    primal_residual: float
    problem: qpsolvers.Problem  # the builder's live arrays: valid until the next solve (copy_problem keeps one)
    labels: list[str]
    terms: StackedTerms  # live, like ``problem``; ``terms.records()`` copies them as DynamicsTerms
    error: SolverError | None = None


class WarmProxQP:
    """A native ProxSuite dense workspace for the whole-body QP's fixed shapes: set up once, then
    updated in place and warm-started from the previous step's primal and dual solution.

    ProxSuite's warm start reported a false "primal infeasible" on 5 of 4401 paper-course
    problems (the steps after a wheel's contact state changes): a step that is not solved is
    solved again at once from ProxSuite's equality-constrained initial guess (the force QP's
    setting, ``lwhr_qp.control.distribution.workspaces``), and counts as solved only then (docs/WBC.md).
    """

    name = "proxqp-native"

    def __init__(self, builder: InPlaceBuilder, eps_abs: float = 1e-9):
        from proxsuite import proxqp

        self._proxqp = proxqp
        self.builder = builder
        self.eps_abs = eps_abs
        self._qp = None
        self._l_in = builder.l[: builder.n_in]  # a view: the builder overwrites its arrays in place
        self._warm = False  # whether the workspace's initial guess is set to the warm start
        self._solved = proxqp.QPSolverOutput.PROXQP_SOLVED
        self.cold_retries = 0

    def solve(self, problem):
        proxqp, B, l_in = self._proxqp, self.builder, self._l_in
        if self._qp is None:
            self._qp = proxqp.dense.QP(B.P.shape[0], B.n_eq, B.n_in)
            s = self._qp.settings
            s.eps_abs, s.eps_rel, s.verbose = self.eps_abs, 0.0, False
            s.initial_guess = proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
            self._qp.init(B.P, B.q, B.A, B.b, B.G, l_in, B.h)
            self._qp.solve()
            self._warm = False
        else:
            if not self._warm:  # the setting is kept between steps; written only when it changes
                self._qp.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
                self._warm = True
            self._qp.update(B.P, B.q, B.A, B.b, B.G, l_in, B.h)
            self._qp.solve()
            if self._qp.results.info.status != self._solved:
                self.cold_retries += 1
                self._qp.settings.initial_guess = proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
                self._warm = False
                self._qp.solve()
        r = self._qp.results
        info = r.info
        found = info.status == self._solved
        status = "solved" if found else str(info.status).split(".")[-1]
        return r.x.copy(), status, info.iter, found


class WholeBodyQP:
    """One QP per control step on ``M v_dot + h = S^T tau + J_m^T f`` (docs/WBC.md).

    ``solve(state, refs, mu)`` returns a :class:`WbcResult`; a failed solve never returns NaN:
    ``found`` is ``False``, ``error`` carries the problem and ``fallbacks`` counts it.  The
    caller (the controller) then falls back to the paper's maps.
    """

    def __init__(self, robot: LwhrModel, formulation=None, solver: str | None = None):
        self.robot = robot
        # task_mass_kg (a_x* = f_p,x / task_mass) follows the robot's mass as the gains do (docs/ROBOTS.md)
        self.formulation: WbcFormulation = scale_formulation(load_wbc_formulation(formulation), robot)
        self.solver = check_solver_name(solver if solver is not None else self.formulation.solver)
        self._workspace = NATIVE[self.solver]() if self.solver in NATIVE_SOLVERS else None
        self.fallbacks = 0
        self.last: WbcResult | None = None
        self._takeoff = [math.nan, math.nan]  # airborne wheels' fore-aft places at takeoff (m)
        # set to [] to keep every step's (problem, row labels, solution or None): studies/timing.py, compare.py
        self.record: list | None = None
        model = robot.model
        # posture: roll, pitch and knee of both legs towards home; their position limits
        rb = robot.robot  # the robot's description (lwhr_qp.robot.Robot)
        home = dict(zip(P.JOINT_KINDS, rb.home_leg_q))
        self._posture, self._limited = [], []
        for k, name in enumerate(P.JOINT_NAMES):
            kind = name.split("_", 1)[1]
            j = model.joints[robot.joint_id[name]]
            if kind == "wheel":
                continue
            self._posture.append((j.idx_v, j.idx_q, home[kind], k // 4, kind))
            lo, hi = rb.joint_range_rad[kind]
            self._limited.append((j.idx_v, j.idx_q, lo, hi))
        self._tau_limit_v = np.zeros(NV - 6)
        self._tau_limit_v[robot.v_index - 6] = robot.torque_limit
        # centroidal inertia at home (world axes), for the orientation task's mu_G / diag(I_G)
        self.inertia_diag = robot.home_centroidal_inertia()
        self.builder = InPlaceBuilder(
            self.formulation,
            inertia_diag=self.inertia_diag,
            posture_joints=self._posture,
            limited_joints=self._limited,
            torque_limit_in_v_order=self._tau_limit_v,
            wheel_radius=robot.robot.R,
        )
        self._terms = StackedTerms(robot)
        self._r = np.zeros(self.builder.C.shape[0])  # the solution's constraint residuals, per step
        self._residual = None  # primal_residual's entry point (solve)
        self._tau_index = robot.v_index - 6  # Pinocchio's joint order -> actuator order
        if self.solver == "proxqp-native":  # fixed shapes: one workspace, warm-started
            self._workspace = WarmProxQP(self.builder)
        self._daqp = None
        if self.solver == "daqp-native":  # DAQP takes the builder's stacked l <= [G; A] x <= u as it is
            import daqp

            self._daqp = daqp.solve

    def reset(self) -> None:
        """Forget the solver workspace (a new run starts from the same state as the first)."""
        self._workspace = NATIVE[self.solver]() if self.solver in NATIVE_SOLVERS else None
        if self.solver == "proxqp-native":
            self._workspace = WarmProxQP(self.builder)
        self.fallbacks = 0
        self.last = None
        self._takeoff = [math.nan, math.nan]

    def build(self, st: RobotState, refs: TaskReferences, mu: float):
        """The problem of one step, kept: ``(terms, problem, labels)``, the terms a
        :class:`DynamicsTerms` and the problem a ``qpsolvers.Problem`` owning its arrays (a copy of
        what :meth:`solve` would build; the live ones, and ``last``, stay as they were)."""
        twin = self.__dict__.get("_twin")
        if twin is None:
            twin = self._twin = (StackedTerms(self.robot), InPlaceBuilder(
                self.formulation, inertia_diag=self.inertia_diag, posture_joints=self._posture,
                limited_joints=self._limited, torque_limit_in_v_order=self._tau_limit_v,
                wheel_radius=self.robot.robot.R))  # fmt: skip
        terms, builder = twin
        labels = builder.build(terms.update(st), refs, mu)
        return terms.records(), copy_problem(builder.problem), list(labels)

    def _hold_takeoff_places(self, st: RobotState, refs: TaskReferences) -> TaskReferences:
        """Fill ``refs.takeoff_x_m``: each airborne wheel centre's fore-aft place relative to the CoM
        at the step it left the ground (unless the caller gave one)."""
        if refs.contact_active[0] and refs.contact_active[1]:  # both wheels down: nothing to hold
            self._takeoff[0] = self._takeoff[1] = math.nan
            return refs
        d = refs.heading_in_world
        for i in range(2):
            if refs.contact_active[i]:
                self._takeoff[i] = math.nan
            elif not math.isfinite(self._takeoff[i]):
                c, com = st.wheel_centre_in_world[i], st.com_in_world
                self._takeoff[i] = sum(d[k] * float(c[k] - com[k]) for k in range(3))
        if all(refs.contact_active) or any(math.isfinite(x) for x in refs.takeoff_x_m):
            return refs
        return replace(refs, takeoff_x_m=(self._takeoff[0], self._takeoff[1]))

    def solve(self, st: RobotState, refs: TaskReferences, mu: float) -> WbcResult:
        t0 = time.perf_counter()
        refs = self._hold_takeoff_places(st, refs)
        terms = self._terms.update(st)
        B = self.builder
        labels = B.build(terms, refs, mu)
        problem = B.problem
        t1 = time.perf_counter()
        x, status, iters, found, error = None, "exception", 0, False, None
        try:
            if self._daqp is not None:
                x, _, exitflag, info = self._daqp(B.P, B.q, B.C, B.u, B.l, B.sense)
                found = exitflag >= 1
                status = "solved" if found else f"exitflag {exitflag}"
                iters = info.get("iterations", 0)
            else:
                x, status, iters, found = solve_with(self._workspace, self.solver, problem)
        except Exception as exc:  # noqa: BLE001 - wrapped with the failed problem, never lost
            error = SolverError(f"{self.solver} raised {type(exc).__name__}: {exc}", problem=copy_problem(problem))
        t2 = time.perf_counter()
        residual, scale = math.inf, 1.0
        if x is not None:
            x = np.ascontiguousarray(x, dtype=float)
            args = (B.C, x, B.u, B.n_in, self._r)
            if J.ensure():  # compiled: the entry point for these arrays' types, bound once
                if self._residual is None:
                    self._residual = J.entry(primal_residual, *args)
                residual, scale = self._residual(*args)
            else:
                residual, scale = primal_residual(*args)
        ok = bool(found) and residual <= FEASIBILITY_TOL * scale
        tau = forces = v_dot = None
        if ok:
            tau = B.tau(x)[self._tau_index]
            forces, v_dot = x[FORCES], x[V_DOT]  # views of the solver's fresh x
        else:
            self.fallbacks += 1
            if error is None:
                error = SolverError(
                    f"{self.solver}: status {status}, primal residual {residual:.3g}", problem=copy_problem(problem)
                )
        if self.record is not None:
            self.record.append((copy_problem(problem), labels, x.copy() if ok else None))
        res = WbcResult(
            tau=tau,
            forces=forces,
            v_dot=v_dot,
            found=ok,
            status=status if ok else f"{status} (fallback)",
            solver=self.solver,
            iterations=int(iters),
            build_time_us=(t1 - t0) * 1e6,
            solve_time_us=(t2 - t1) * 1e6,
            primal_residual=residual,
            problem=problem,
            labels=labels,
            terms=terms,
            error=error,
        )
        self.last = res
        return res


@stage
def primal_residual(C, x, u, n_in, r):
    """``(residual, scale)`` of a solution ``x`` of ``l <= C x <= u`` with ``C = [G; A]`` (``n_in``
    inequality rows, then equalities ``l = u = b``): ``residual = max(0, G x - h, |A x - b|)`` (``inf``
    where ``x . x`` is not finite: NaN, inf or an overflow), ``scale = max(1, max |u|)``; ``r``: the rows'
    residuals ``C x - u`` (``|A x - b|`` on the equalities)."""
    s = 0.0
    for j in range(x.shape[0]):
        s += x[j] * x[j]
    scale = 1.0
    for i in range(u.shape[0]):
        scale = max(scale, abs(u[i]))
    if not math.isfinite(s):
        return math.inf, scale
    residual = 0.0
    for i in range(C.shape[0]):
        ri = 0.0
        for j in range(C.shape[1]):
            ri += C[i, j] * x[j]
        ri -= u[i]
        r[i] = abs(ri) if i >= n_in else ri
        if not r[i] <= residual:  # (a NaN row: NaN)
            residual = r[i]
    return residual, scale
