"""QP formulations as data: ``formulations/*.toml``, validated on load.

Schema (every key optional except ``formulation.name``)::

    [formulation]
    name = "wrench_tracking"
    description = "..."
    variables = "forces"          # "forces" (f, 6) or "forces_and_wrench" ([f; lambda], 12)
    solver = "proxqp"             # default solver for the qp strategy

    [cost]
    wrench_weights = [1, 1, 1, 1, 1, 1]   # W = diag(...), on G_C f - lambda
    w_int = 1.0                   # weight on the internal force along the axle, (n . f)^2
    eps = 0.0                     # optional uniform regulariser eps |f|^2

    [friction]
    mu = 1.0                      # default friction coefficient (solve(mu=...) overrides)
    facets = 4                    # friction pyramid facets, >= 3
    f_min = 0.0                   # N, bounds on each wheel's normal force
    f_max = 500.0

    [torque]
    limits = false                # add |tau| <= model limits, tau = J^_GC^T f_C

    [output_constraint]
    tolerance = 1e-6              # N m, allowed |mu^O_O,y| of the tracked wrench
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

from .errors import ConfigError
from .resources import formulations_dir

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

FORMULATION_DIR = formulations_dir()
SHIPPED_FORMULATIONS = ("wrench_tracking", "torque_limited", "free_fx")

_SCHEMA = {
    "formulation": {"name", "description", "variables", "solver"},
    "cost": {"wrench_weights", "w_int", "eps"},
    "friction": {"mu", "facets", "f_min", "f_max"},
    "torque": {"limits"},
    "output_constraint": {"tolerance"},
}


@dataclass(frozen=True)
class Formulation:
    name: str
    description: str = ""
    variables: str = "forces"
    solver: str = "proxqp"
    wrench_weights: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    w_int: float = 1.0
    eps: float = 0.0
    mu: float = 1.0
    facets: int = 4
    f_min: float = 0.0
    f_max: float = 500.0
    torque_limits: bool = False
    output_tolerance: float = 1e-6
    source: str = "<memory>"

    @property
    def free_fx(self) -> bool:
        return self.variables == "forces_and_wrench"


def _num(src, key, v, *, positive=False, nonneg=False) -> float:
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
        raise ConfigError(src, key, v, "must be a finite number")
    if positive and v <= 0:
        raise ConfigError(src, key, v, "must be > 0")
    if nonneg and v < 0:
        raise ConfigError(src, key, v, "must be >= 0 (a negative weight)")
    return float(v)


def formulation_from_dict(doc: dict, source: str = "<memory>", installed_solvers=None) -> Formulation:
    if not isinstance(doc, dict):
        raise ConfigError(source, "<top level>", doc, "must be a table")
    for table, body in doc.items():
        if table not in _SCHEMA:
            raise ConfigError(source, table, body, f"unknown table (allowed: {', '.join(_SCHEMA)})")
        if not isinstance(body, dict):
            raise ConfigError(source, table, body, "must be a table")
        for k in body:
            if k not in _SCHEMA[table]:
                raise ConfigError(
                    source, f"{table}.{k}", body[k], f"unknown key (allowed: {', '.join(sorted(_SCHEMA[table]))})"
                )
    f = doc.get("formulation", {})
    c, fr, tq, oc = (doc.get(t, {}) for t in ("cost", "friction", "torque", "output_constraint"))
    if "name" not in f or not isinstance(f["name"], str) or not f["name"]:
        raise ConfigError(source, "formulation.name", f.get("name"), "is required (a non-empty string)")
    kw: dict = {"name": f["name"], "source": source}
    if "description" in f:
        kw["description"] = str(f["description"])
    if "variables" in f:
        if f["variables"] not in ("forces", "forces_and_wrench"):
            raise ConfigError(
                source, "formulation.variables", f["variables"], 'must be "forces" or "forces_and_wrench"'
            )
        kw["variables"] = f["variables"]
    if "solver" in f:
        from .distribution.solvers import check_solver_name

        check_solver_name(f["solver"], source=source, key="formulation.solver")
        kw["solver"] = f["solver"]
    if "wrench_weights" in c:
        w = c["wrench_weights"]
        if not isinstance(w, list) or len(w) != 6:
            raise ConfigError(source, "cost.wrench_weights", w, "must be a list of 6 numbers")
        kw["wrench_weights"] = tuple(_num(source, f"cost.wrench_weights[{i}]", x, nonneg=True) for i, x in enumerate(w))
    for key in ("w_int", "eps"):
        if key in c:
            kw[key] = _num(source, f"cost.{key}", c[key], nonneg=True)
    if "mu" in fr:
        kw["mu"] = _num(source, "friction.mu", fr["mu"], positive=True)
    if "facets" in fr:
        n = fr["facets"]
        if not isinstance(n, int) or isinstance(n, bool) or n < 3:
            raise ConfigError(source, "friction.facets", n, "must be an integer >= 3")
        kw["facets"] = n
    for key in ("f_min", "f_max"):
        if key in fr:
            kw[key] = _num(source, f"friction.{key}", fr[key])
    fmin, fmax = kw.get("f_min", Formulation.f_min), kw.get("f_max", Formulation.f_max)
    if fmin > fmax:
        raise ConfigError(source, "friction.f_min", fmin, f"f_min > f_max = {fmax}")
    if "limits" in tq:
        if not isinstance(tq["limits"], bool):
            raise ConfigError(source, "torque.limits", tq["limits"], "must be true or false")
        kw["torque_limits"] = tq["limits"]
    if "tolerance" in oc:
        kw["output_tolerance"] = _num(source, "output_constraint.tolerance", oc["tolerance"], positive=True)
    return Formulation(**kw)


def load_formulation(name_or_path: str | Path | Formulation | None) -> Formulation:
    """A shipped formulation by name, a TOML path, or ``None`` for ``wrench_tracking``."""
    if isinstance(name_or_path, Formulation):
        return name_or_path
    s = "wrench_tracking" if name_or_path is None else str(name_or_path)
    path = FORMULATION_DIR / f"{s}.toml" if s in SHIPPED_FORMULATIONS else Path(s)
    if not path.is_file():
        raise ConfigError(str(path), "<file>", s, f"no such formulation (shipped: {', '.join(SHIPPED_FORMULATIONS)})")
    try:
        doc = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(str(path), "<toml>", None, f"not valid TOML: {exc}") from None
    return formulation_from_dict(doc, str(path))
