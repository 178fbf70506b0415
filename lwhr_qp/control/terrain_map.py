"""What the controller knows of the terrain: a height map of ramp panels, or nothing.

The controller never reads the course (:mod:`lwhr_qp.terrain`, the simulated world): the runner
hands it a :class:`TerrainMap`, built from the course's panels (:meth:`lwhr_qp.terrain.Course.terrain_map`,
the map ahead, today's default) or :meth:`TerrainMap.none` (no map: the previews that read the map
ahead are off, and the contact estimate senses the ground under each wheel from the wheel's own
contact, :mod:`lwhr_qp.control.stages.ground`, for the slope feed-forward and the ground heights).
Its four readers are the slope feed-forward, the contact estimate, the drop preview and the
friction-aware layer's ramp preview (docs/ARCHITECTURE.md).

A panel is one row of ``spans``: ``(x, x_end, y0, y1, run, tan_slope, slope_rad)``: it covers
``x0 <= x <= x_end``, ``y0 <= y <= y1``; its height is ``min(x - x0, run) tan(slope)`` (a ramp
face of horizontal run ``run``, then a flat top); the first covering panel wins.
"""

from __future__ import annotations

import numpy as np

from .stages import jit as J
from .stages import terrain as T

SPAN_FIELDS = ("x", "x_end", "y0", "y1", "run", "tan_slope", "slope_rad")


class TerrainMap:
    """A height map of ramp panels (module docstring); ``known`` is False for :meth:`none`."""

    __slots__ = ("_spans", "spans", "known")

    def __init__(self, spans=(), known: bool = True):
        self._spans = tuple(tuple(float(v) for v in row) for row in spans)  # plain floats: per-step queries
        if any(len(row) != len(SPAN_FIELDS) for row in self._spans):
            raise ValueError(f"a terrain span has the fields {SPAN_FIELDS}")
        self.spans = np.array(self._spans, dtype=float).reshape(-1, len(SPAN_FIELDS))  # the kernels' form
        self.known = bool(known)

    @classmethod
    def none(cls) -> TerrainMap:
        """No map (no panels; its height reads 0): the previews of the map ahead are off and the controller
        senses the ground under its wheels (:class:`~lwhr_qp.control.contact_state.SensedGround`)."""
        return cls((), known=False)

    def __repr__(self) -> str:
        return f"TerrainMap({len(self._spans)} panels{'' if self.known else ', unknown'})"

    def _rows(self):
        """The spans as the stages take them: the array once they are compiled, else the float rows."""
        return self.spans if J.loaded() else self._spans

    def height(self, x: float, y: float) -> float:
        """Terrain height (m) at world (x, y) (:func:`lwhr_qp.control.stages.terrain.height`)."""
        return float(T.height(self._rows(), float(x), float(y)))

    def heights(self, x, y) -> np.ndarray:
        """:meth:`height` over arrays of points (same shape as ``x``): the map, vectorised for the studies
        (checked against :func:`lwhr_qp.control.stages.terrain.height` in the tests)."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        h = np.zeros(np.broadcast(x, y).shape)
        if not self._spans or h.size == 0:
            return h
        x_lo, x_hi, y_lo, y_hi = float(x.min()), float(x.max()), float(y.min()), float(y.max())
        for x0, x1, y0, y1, run, tan, _ in reversed(self._spans):  # reversed: the first covering panel wins
            if x_hi < x0 or x_lo > x1 or y_hi < y0 or y_lo > y1:
                continue  # no point near this panel
            covers = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
            h = np.where(covers, np.minimum(x - x0, run) * tan, h)
        return h

    def level_height(self, x_lo: float, x_hi: float, y_lo: float, y_hi: float) -> float | None:
        """The ground height if the map is level (no panel) over the box, else ``None`` (a fast path)."""
        return 0.0 if T.level(self._rows(), float(x_lo), float(x_hi), float(y_lo), float(y_hi)) else None

    def slope(self, x: float, y: float) -> float:
        """Slope theta_g (rad) of the surface at (x, y): the panel's slope on a ramp face, else 0."""
        return float(T.slope(self._rows(), float(x), float(y)))

    def steepest_ramp_ahead(self, x: float, y: float, dist_m: float) -> float:
        """The steepest ramp face (rad) of the panels that cover the track ``y`` and overlap
        ``(x, x + dist_m]`` along +x; 0 when there is none (the friction-aware layer's preview,
        :func:`lwhr_qp.control.stages.terrain.steepest_ramp_ahead`)."""
        return float(T.steepest_ramp_ahead(self._rows(), float(x), float(y), float(dist_m)))


def as_terrain_map(terrain) -> TerrainMap | None:
    """The :class:`TerrainMap` behind ``terrain``: a map, an object with a ``terrain_map()`` method (a
    course), or a bound method of either (``course.heights``); ``None`` for anything else."""
    if isinstance(terrain, TerrainMap):
        return terrain
    owner = getattr(terrain, "__self__", terrain)
    if isinstance(owner, TerrainMap):
        return owner
    get = getattr(owner, "terrain_map", None)
    found = get() if callable(get) else None
    return found if isinstance(found, TerrainMap) else None
