"""Task layers: the paper's (Sec. III, eqs. (18), (23), Sec. IV-B) and a friction-aware one.

The task layer turns the state into the references of the actuation layer (the desired CoM
wrench (18), the forward command ``f*_G,x`` of Sec. IV-B and the contact x-positions (23)).
The paper's layer ignores the friction cones: on a 20 deg ramp at mu = 0.35 it still asks for
forward force, which no cone allows.  The ``friction-aware`` layer keeps the paper's structure
and shapes two of its quantities so that they lie inside each wheel's cone
(derivation and measurements: docs/TASK_LAYER.md):

* the horizontal force of the re-set wrench (18) that goes to the force distribution
  (19)-(21) / the QPs is clipped to the range of world-x forces the cones allow under the
  wheels' current loads and slopes;
* the forward command ``f*_G,x`` is clipped to the same range, and, with the terrain map ahead
  (:class:`lwhr_qp.terrain.Course`), to the range of the next panel once a wheel is within the
  preview distance of it.  Eq. (23) then places the contacts where the re-set asks for a force
  the cone holds: ahead of the CoM before an uphill that forbids forward force, so the robot
  leans back and slows down before the ramp and coasts up it.

Cone geometry (world x-z plane, a slope rising at ``theta_g`` along +x, normal
``n = (-sin theta_g, 0, cos theta_g)``): a force inside the cone ``|f_t| <= mu f_n`` points
within ``alpha = atan(mu)`` of the normal, so its world-x to world-z ratio lies in
``[tan(-theta_g - alpha), tan(-theta_g + alpha)]``.  With ``f_n`` the normal component the
largest world-x force is ``(mu cos theta_g - sin theta_g) f_n``: on 20 deg at mu = 0.35,
``-0.013 f_n``.

Each per-step formula is a stage of :mod:`lwhr_qp.control.stages.shaping` (one home): the functions
and :class:`FrictionAwareTaskLayer`'s methods here call them, and the compiled loop
(:mod:`lwhr_qp.control.loop`) applies them for a run with this layer (:func:`compiles`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..errors import InvalidInputError
from .stages import distribution as SD
from .stages import shaping as SH
from .terrain_map import TerrainMap, as_terrain_map

PAPER, FRICTION_AWARE = "paper", "friction-aware"
TASK_LAYERS = (PAPER, FRICTION_AWARE)
# The gain set (lwhr_qp.control.controller.GAIN_SETS) each layer runs with when none is named.  The
# friction-aware layer's margins and preview were chosen with "hand-tuned"; with "tuned"'s stiffer
# orientation loop wbc slips 0.525 m/s at mu = 0.35 on the paper course (aim 0.5) at every cone
# margin from 0.65 to 0.85 (docs/design/001-gains-from-the-scan.md).
DEFAULT_GAINS = {PAPER: "tuned", FRICTION_AWARE: "hand-tuned"}
CONE_MARGIN = 0.75  # CHOICE: the layer plans with 0.75 mu, inside the QP's pyramid (docs/TASK_LAYER.md)
PREVIEW_S = 0.4  # CHOICE: look this far ahead in time (at the current speed) for the next panel
PREVIEW_MIN_M = 0.3  # CHOICE: and at least this far (m), so a slow robot still leans before a ramp
PREVIEW_MARGIN = 0.5  # CHOICE: before a panel, plan with 0.5 mu: lean back further than the cone's edge
RAMP_WINDOW_M = 1.0  # CHOICE: a ramp that rises over the next 1 m is followed by the height PD (29)
MIN_LOAD_N = SH.MIN_LOAD_N  # a wheel's load is clipped at 0 before it scales its cone


def check_task_layer(name: str) -> str:
    """The name, or :class:`InvalidInputError` naming the bad value and the choices."""
    if name not in TASK_LAYERS:
        raise InvalidInputError(f"unknown task layer {name!r}; choose one of: {', '.join(TASK_LAYERS)}")
    return name


def slope_of_normal(n) -> float:
    """``theta_g`` (rad) of a terrain normal ``(-sin theta_g, 0, cos theta_g)`` (the inverse of
    :func:`lwhr_qp.control.model.terrain_normal`; :func:`lwhr_qp.control.stages.shaping.slope_of_normal`)."""
    return float(SH.slope_of_normal(float(n[0]), float(n[2])))


def _check_mu(mu: float) -> float:
    if not (mu > 0.0 and math.isfinite(mu)):
        raise InvalidInputError(f"friction coefficient {mu}: must be > 0")
    return float(mu)


def cone_x_ratio_bounds(theta_g: float, mu: float) -> tuple[float, float]:
    """``(lo, hi)``: the world ``f_x / f_z`` ratios a force inside the cone ``|f_t| <= mu f_n`` can
    have on a slope rising at ``theta_g`` (rad) along +x: ``tan(-theta_g -/+ atan(mu))``
    (:func:`lwhr_qp.control.stages.shaping.cone_x_ratio_bounds`)."""
    lo, hi = SH.cone_x_ratio_bounds(float(theta_g), _check_mu(mu))
    return float(lo), float(hi)


def force_x_bounds(slopes, loads_n, mu: float, split: str = "equal") -> tuple[float, float]:
    """``(lo, hi)`` (N): the total world-x force the two cones allow with the wheels' vertical loads
    ``loads_n`` (N, world z; negative loads count as 0) on ``slopes`` (rad).

    ``split="free"``: any split between the wheels, ``sum_i [r_lo,i f_iz, r_hi,i f_iz]``.
    ``split="equal"``: the two wheels carry equal shares ``f_x / 2`` (the split of eqs. (19)-(21)
    with no yaw moment, and of the QPs when the yaw moment is tracked), ``2 [max_i r_lo,i f_iz,
    min_i r_hi,i f_iz]``: one wheel on an uphill caps the total at twice its own share
    (:func:`lwhr_qp.control.stages.shaping.force_x_bounds`, the layer's).
    """
    (t1, t2), (f1, f2), mu = (float(t) for t in slopes), (float(f) for f in loads_n), _check_mu(mu)
    if split == "free":
        (a1, b1), (a2, b2) = SH.wheel_x_bounds(t1, f1, mu), SH.wheel_x_bounds(t2, f2, mu)
        return float(a1 + a2), float(b1 + b2)
    if split != "equal":
        raise InvalidInputError(f"split {split!r}: choose 'equal' or 'free'")
    lo, hi = SH.force_x_bounds(t1, t2, f1, f2, mu)
    return float(lo), float(hi)


def steepest_ramp_ahead(terrain, x: float, y: float, dist_m: float) -> float:
    """The steepest ramp face (rad) of the map's panels that covers the track ``y`` and overlaps
    ``(x, x + dist_m]`` along +x; 0 when there is none (:meth:`TerrainMap.steepest_ramp_ahead`)."""
    return terrain.steepest_ramp_ahead(x, y, dist_m)


def compiles(layer) -> bool:
    """Whether the compiled step (:mod:`lwhr_qp.control.loop`) computes a run with task layer ``layer``:
    the paper's (``None``) or exactly the shipped :class:`FrictionAwareTaskLayer` on a
    :class:`TerrainMap` or none, whose formulas are the stages of :mod:`lwhr_qp.control.stages.shaping`.
    Any other :class:`TaskShaper` (a user's object, a subclass) runs on the Python path."""
    if layer is None:
        return True
    return type(layer) is FrictionAwareTaskLayer and (layer.terrain is None or isinstance(layer.terrain, TerrainMap))


class TaskShaper(Protocol):
    """The hook of :class:`lwhr_qp.control.controller.Controller` into its task layer."""

    name: str

    def shape_wrench(self, st, wrench_set: np.ndarray, wrench: np.ndarray, mu: float) -> np.ndarray:
        """The re-set wrench (18) the actuation layer receives (it must keep the output constraint (17))."""
        ...

    def shape_forward_command(self, st, f_star: float, mu: float) -> float:
        """``f*_G,x`` (Sec. IV-B) that eq. (23) places the contacts for."""
        ...

    def height_rate(self, st) -> float:
        """The desired vertical CoM velocity (m/s) of the height PD (29); the paper's is 0."""
        ...


@dataclass
class FrictionAwareTaskLayer:
    """The friction-aware task layer (module docstring; docs/TASK_LAYER.md).

    ``terrain``: the map ahead, a :class:`~lwhr_qp.control.terrain_map.TerrainMap`; ``None``: no
    preview, the current slopes only (from the state's contact normals).
    """

    terrain: object | None = None
    margin: float = CONE_MARGIN
    preview_s: float = PREVIEW_S
    preview_min_m: float = PREVIEW_MIN_M
    preview_margin: float = PREVIEW_MARGIN
    ramp_window_m: float = RAMP_WINDOW_M
    name: str = FRICTION_AWARE

    def __post_init__(self):
        if not (0.0 < self.margin <= 1.0):
            raise InvalidInputError(f"cone margin {self.margin}: must be in (0, 1]")
        self._loads, self._slopes, self._ls = (0.0, 0.0), (0.0, 0.0), np.zeros(4)
        # the f*_G,x range of the last step (N) on the Python path, for logs and tests (the compiled step's:
        # its back record's fx_lo, fx_hi)
        self.last_bounds = (-math.inf, math.inf)

    def shape_wrench(self, st, wrench_set: np.ndarray, wrench: np.ndarray, mu: float) -> np.ndarray:
        """The re-set wrench (18) with its horizontal force (world x) clipped to what the cones allow now.

        The re-set ties ``f^O_G,x`` to the moment about the axle, ``mu^O_G,y`` (the output constraint
        (17), ``mu^O_O,y = 0``), so the clip is made on that moment: the set wrench's moment along
        ``o_y`` changes by ``delta`` and the re-set is linear in it, ``wrench(delta) = wrench +
        delta (probe - wrench)`` with ``probe`` the re-set of the set wrench plus a unit moment on ``o_y``
        (:func:`lwhr_qp.control.stages.shaping.shape_wrench`).  The wheels' loads are the closed form
        (19)-(21) on the wrench, their slopes the state's contact normals.
        """
        c, mu = np.ascontiguousarray, _check_mu(mu)
        wrench = c(wrench, dtype=float)
        p = c(st.contact_relative_to_com, dtype=float).reshape(-1)
        normals = c(st.contact_normal_in_world, dtype=float).reshape(-1)
        ls, out = np.zeros(4), np.empty(6)
        code = SH.shape_wrench(c(wrench_set, dtype=float), wrench, p, normals, float(self.margin * mu), ls, out)
        if code < 0:
            SD.raise_for(code, " (the friction-aware layer's wrench)")
        self._ls = ls
        self._loads, self._slopes = (float(ls[0]), float(ls[1])), (float(ls[2]), float(ls[3]))
        return out if code == 1 else wrench

    def _rows(self):
        """The map's spans as the stages take them (:meth:`TerrainMap._rows`)."""
        return as_terrain_map(self.terrain)._rows()

    def height_rate(self, st) -> float:
        """The desired vertical CoM velocity (m/s) of the height PD (29) on a long ramp.

        ``z_d`` is the mean ground height under the contacts plus the nominal height, so on a ramp
        it rises at ``v_x tan theta_g``.  The paper's (29) asks for ``v_z = 0``; its damping then
        pulls against the climb, and the height lags the rising target by ``K_D,z / K_P,z v_x tan
        theta_g`` (0.3 m at 3.4 m/s on 10 deg with the default gains: the robot crouches until it
        trips the fall limit; docs/TASK_LAYER.md).  Per wheel the rate is ``v_x min(tan theta_g,
        max(0, (h(x + L) - h(x)) / L))`` with ``h`` the course's height on the wheel's track and
        ``L = RAMP_WINDOW_M``: the rise of a ramp that goes on at least ``L`` ahead, tapering to 0
        towards its top, and 0 on a short ramp that ends in a drop within ``L`` (the paper's panels),
        where the target's rise is not followed (:func:`lwhr_qp.control.stages.shaping.height_rate`).
        0 without a terrain map."""
        if self.terrain is None:
            return 0.0
        c = np.ascontiguousarray
        return float(SH.height_rate(self._rows(), c(st.contact_in_world, dtype=float).reshape(-1),
                                    c(st.contact_normal_in_world, dtype=float).reshape(-1),
                                    float(st.com_velocity_in_world[0]), float(self.ramp_window_m)))  # fmt: skip

    def preview_slopes(self, st) -> tuple[float, float]:
        """The steepest slope under each wheel's track within the preview distance ahead (rad)
        (:func:`lwhr_qp.control.stages.shaping.preview_slopes`; after :meth:`shape_wrench`)."""
        if self.terrain is None:
            return self._slopes
        a1, a2 = SH.preview_slopes(self._rows(), np.ascontiguousarray(st.contact_in_world, dtype=float).reshape(-1),
                                   float(st.com_velocity_in_world[0]), self._slopes[0], self._slopes[1],
                                   float(self.preview_s), float(self.preview_min_m))  # fmt: skip
        return float(a1), float(a2)

    def shape_forward_command(self, st, f_star: float, mu: float) -> float:
        """Clip ``f*_G,x`` to the cones now and, ahead of a steeper panel, to that panel's cone
        (:func:`lwhr_qp.control.stages.shaping.forward_bounds`; after :meth:`shape_wrench`)."""
        has_map = self.terrain is not None
        rows = self._rows() if has_map else _NO_SPANS
        contacts = np.ascontiguousarray(st.contact_in_world, dtype=float).reshape(-1)
        lo, hi = SH.forward_bounds(rows, has_map, contacts, float(st.com_velocity_in_world[0]), self._ls,
                                   float(self.margin * mu), float(self.preview_margin * mu), float(self.preview_s),
                                   float(self.preview_min_m))  # fmt: skip
        self.last_bounds = (float(lo), float(hi))
        return min(max(f_star, lo), hi)


_NO_SPANS = np.zeros((0, 7))


def default_gains(name: str) -> str:
    """The gain-set name a run with task layer ``name`` uses when it names none (:data:`DEFAULT_GAINS`)."""
    return DEFAULT_GAINS[check_task_layer(name)]


def make_task_layer(name: str, terrain=None) -> FrictionAwareTaskLayer | None:
    """``None`` for the paper's layer (the controller's own code path), else the friction-aware one."""
    check_task_layer(name)
    return None if name == PAPER else FrictionAwareTaskLayer(terrain=terrain)
