"""One result type for every force-distribution strategy."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class DistributionResult:
    """What one ``ForceDistributor.solve`` call produced.

    ``forces`` are the GRFs ``[f1; f2]`` in the world frame (N).  ``strategy`` is
    the strategy that *answered* (for ``auto``: ``closed-form`` or ``qp``).
    ``cone_margins`` has, per wheel, the smallest slack over its friction facets
    and normal-force bounds (N, >= 0 inside).  ``problem`` is the QP, when one was
    built.
    """

    forces: np.ndarray
    strategy: str
    solver: str | None
    status: str
    found: bool
    iterations: int = 0
    primal_residual: float = 0.0
    wrench_residual: np.ndarray = field(default_factory=lambda: np.zeros(6))
    solve_time_us: float = 0.0
    cone_margins: np.ndarray = field(default_factory=lambda: np.zeros(2))
    fallback: str | None = None
    problem: object | None = None
    error: Exception | None = None

    @property
    def inside_cones(self) -> bool:
        return bool(np.all(self.cone_margins >= -1e-6))
