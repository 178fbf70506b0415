"""The whole-body QP as an actuation layer: state and task references in, joint torques out."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import qpsolvers

from .. import params as P
from ..distribution import _primal_residual, solve_with
from ..distribution.solvers import NATIVE_SOLVERS, check_solver_name
from ..distribution.workspaces import NATIVE
from ..errors import SolverError
from ..model import LwhrModel, RobotState
from .build import FORCES, NV, V_DOT, TaskReferences, build_wbc, torque_rows
from .formulation import WbcFormulation, load_wbc_formulation
from .terms import DynamicsTerms, dynamics_terms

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
    problem: qpsolvers.Problem
    labels: list[str]
    terms: DynamicsTerms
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

    def reset(self) -> None:
        """Forget the solver workspace (a new run starts from the same state as the first)."""
        self._workspace = NATIVE[self.solver]() if self.solver in NATIVE_SOLVERS else None
        self.fallbacks = 0
        self.last = None

    def build(self, st: RobotState, refs: TaskReferences, mu: float):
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
        terms, problem, labels = self.build(st, refs, mu)
        t1 = time.perf_counter()
        x, status, iters, found, error = None, "exception", 0, False, None
        try:
            x, status, iters, found = solve_with(self._workspace, self.solver, problem)
        except Exception as exc:  # noqa: BLE001 - wrapped with the failed problem, never lost
            error = SolverError(f"{self.solver} raised {type(exc).__name__}: {exc}", problem=problem)
        t2 = time.perf_counter()
        residual = math.inf
        if x is not None and np.all(np.isfinite(x)):
            residual = _primal_residual(problem, x)
        scale = max(1.0, float(np.abs(problem.b).max()), float(np.abs(problem.h).max()))
        ok = bool(found) and residual <= FEASIBILITY_TOL * scale
        tau = forces = v_dot = None
        if ok:
            T, h_a = torque_rows(terms)
            tau_v = T @ x + h_a
            tau = tau_v[self.robot.v_index - 6]
            forces, v_dot = np.array(x[FORCES]), np.array(x[V_DOT])
        else:
            self.fallbacks += 1
            if error is None:
                error = SolverError(f"{self.solver}: status {status}, primal residual {residual:.3g}", problem=problem)
        if self.record is not None:
            self.record.append((problem, labels, np.array(x) if ok else None))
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
