"""The whole-body QP as an actuation layer: state and task references in, joint torques out."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import qpsolvers

from .. import params as P
from ..distribution import solve_with
from ..distribution.solvers import NATIVE_SOLVERS, check_solver_name
from ..distribution.workspaces import NATIVE
from ..errors import SolverError
from ..model import LwhrModel, RobotState
from .build import FORCES, NV, V_DOT, TaskReferences, build_wbc
from .formulation import WbcFormulation, load_wbc_formulation
from .inplace import InPlaceBuilder, StackedTerms, copy_problem
from .terms import dynamics_terms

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


class WholeBodyQP:
    """One QP per control step on ``M v_dot + h = S^T tau + J_m^T f`` (docs/WBC.md).

    ``solve(state, refs, mu)`` returns a :class:`WbcResult`; a failed solve never returns NaN:
    ``found`` is ``False``, ``error`` carries the problem and ``fallbacks`` counts it.  The
    caller (the controller) then falls back to the paper's maps.
    """

    def __init__(self, robot: LwhrModel, formulation=None, solver: str | None = None):
        self.robot = robot
        self.formulation: WbcFormulation = load_wbc_formulation(formulation)
        self.solver = check_solver_name(solver if solver is not None else self.formulation.solver)
        self._workspace = NATIVE[self.solver]() if self.solver in NATIVE_SOLVERS else None
        self.fallbacks = 0
        self.last: WbcResult | None = None
        # set to [] to keep every step's (problem, row labels, solution or None): studies/timing.py, compare.py
        self.record: list | None = None
        model = robot.model
        # posture: roll, pitch and knee of both legs towards home; their position limits
        home = dict(zip(P.JOINT_KINDS, P.HOME_LEG_Q))
        self._posture, self._limited = [], []
        for k, name in enumerate(P.JOINT_NAMES):
            kind = name.split("_", 1)[1]
            j = model.joints[robot.joint_id[name]]
            if kind == "wheel":
                continue
            self._posture.append((j.idx_v, j.idx_q, home[kind], k // 4, kind))
            lo, hi = P.JOINT_RANGE_RAD[kind]
            self._limited.append((j.idx_v, j.idx_q, lo, hi))
        self._tau_limit_v = np.zeros(NV - 6)
        self._tau_limit_v[robot.v_index - 6] = robot.torque_limit
        # centroidal inertia at home (world axes), for the orientation task's mu_G / diag(I_G)
        q_home, v0 = robot.mj_to_pin(robot.neutral_home(), np.zeros(14))
        pin.ccrba(model, robot.data, q_home, v0)
        self.inertia_diag = np.diag(robot.data.Ig.inertia).copy()
        self.builder = InPlaceBuilder(
            self.formulation,
            inertia_diag=self.inertia_diag,
            posture_joints=self._posture,
            limited_joints=self._limited,
            torque_limit_in_v_order=self._tau_limit_v,
        )
        self._terms = StackedTerms(robot)
        self._daqp = None
        if self.solver == "daqp-native":  # DAQP takes the builder's stacked l <= [G; A] x <= u as it is
            import daqp

            self._daqp = daqp.solve

    def reset(self) -> None:
        """Forget the solver workspace (a new run starts from the same state as the first)."""
        self._workspace = NATIVE[self.solver]() if self.solver in NATIVE_SOLVERS else None
        self.fallbacks = 0
        self.last = None

    def build(self, st: RobotState, refs: TaskReferences, mu: float):
        """The slow matrix form (:func:`build_wbc`, fresh arrays): ``(terms, problem, labels)``."""
        t = dynamics_terms(self.robot, st)
        problem, labels = build_wbc(
            t,
            refs,
            self.formulation,
            mu,
            inertia_diag=self.inertia_diag,
            posture_joints=self._posture,
            limited_joints=self._limited,
            torque_limit_in_v_order=self._tau_limit_v,
        )
        return t, problem, labels

    def solve(self, st: RobotState, refs: TaskReferences, mu: float) -> WbcResult:
        t0 = time.perf_counter()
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
        residual = math.inf
        x = None if x is None else np.asarray(x, float)
        if x is not None and np.all(np.isfinite(x)):
            r = B.C @ x - B.u  # [G x - h; A x - b]
            n_in = B.n_in
            residual = max(float(r[:n_in].max(initial=0.0)), float(np.abs(r[n_in:]).max()))
        scale = max(1.0, float(np.abs(B.u).max()))
        ok = bool(found) and residual <= FEASIBILITY_TOL * scale
        tau = forces = v_dot = None
        if ok:
            tau = B.tau(x)[self.robot.v_index - 6]
            forces, v_dot = x[FORCES].copy(), x[V_DOT].copy()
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
