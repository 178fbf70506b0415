"""Solver names: the qpsolvers backends that are installed, plus our native workspaces."""

from __future__ import annotations

import os

# OSQP retries backend imports on every OSQP() unless told which one (NOTES, Solvers).
os.environ.setdefault("OSQP_ALGEBRA_BACKEND", "builtin")

import qpsolvers  # noqa: E402

from ..errors import ConfigError, UnknownSolverError  # noqa: E402

NATIVE_SOLVERS = ("proxqp-native", "osqp-native", "daqp-native")


def qpsolvers_installed() -> list[str]:
    return sorted(qpsolvers.available_solvers)


def installed_solvers() -> list[str]:
    names = qpsolvers_installed()
    native = [n for n in NATIVE_SOLVERS if n.split("-")[0] in names]
    return names + native


def check_solver_name(name, source: str | None = None, key: str = "solver") -> str:
    if isinstance(name, str) and name in installed_solvers():
        return name
    why = f"unknown solver; installed: {', '.join(installed_solvers())}"
    if source is not None:
        raise ConfigError(source, key, name, why)
    raise UnknownSolverError(f"{name!r}: {why}")


# Tolerances per solver (qpsolvers keyword arguments).  OSQP's default eps = 1e-3
# gave force errors up to 9 N (NOTES): use eps_abs = 1e-6, eps_rel = 0.
SOLVER_OPTIONS: dict[str, dict] = {
    "osqp": {"eps_abs": 1e-7, "eps_rel": 0.0, "polishing": False, "max_iter": 20000, "verbose": False},
    "proxqp": {"eps_abs": 1e-9, "eps_rel": 0.0},
    "daqp": {},
    "quadprog": {},
    "clarabel": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10},
    "piqp": {"eps_abs": 1e-9, "eps_rel": 0.0},
}
