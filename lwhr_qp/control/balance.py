"""One control period on the controller's side: the estimator's state and a terrain map in, torques out.

The loop of one control period (docs/ARCHITECTURE.md)::

    measurements = robot.sense()                     # lwhr_qp.plant
    state = estimator.update(measurements)           # lwhr_qp.estimation
    tau = controller.step(state, terrain_map)        # here: BalanceController.step
    robot.actuate(tau)                               # lwhr_qp.plant

:class:`BalanceController` owns everything the controller keeps between periods: its model
(:class:`LwhrModel`, the Pinocchio kinematics and dynamics it computes the state's terms with),
the Sec. III :class:`Controller` (task layer and actuation layer), the contact estimate on the
map (:mod:`lwhr_qp.control.contact_state`) and the compiled step (:mod:`lwhr_qp.control.loop`)
where it covers the run.  What it knows of the terrain is the :class:`TerrainMap` passed to
:meth:`BalanceController.step`: the map ahead, or :meth:`TerrainMap.none` (previews off; the slope
feed-forward, the ground heights and the contact estimate on the ground sensed under the wheels,
:class:`~lwhr_qp.control.contact_state.SensedGround`).  It imports neither MuJoCo nor the course module.

:func:`assemble_controller` is the one place a :class:`Controller` is put together from run
options (the simulator and :func:`lwhr_qp.make_controller` both call it).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from . import loop
from .contact_state import ContactEstimator, ContactState, ContactWeights, ground_for
from .controller import Controller, StepDiagnostics
from .drop_preview import drop_preview_for
from .model import LwhrModel, RobotState
from .strategies import make_actuation
from .task_layer import make_task_layer
from .terrain_map import TerrainMap


def assemble_controller(robot: LwhrModel, *, strategy: str, solver=None, formulation=None, gains, speed_mps: float,
                        mu: float, dt: float, task_layer: str = "paper", terrain: TerrainMap | None = None,
                        flight_handling: bool = True, com_height_m: float | None = None) -> Controller:  # fmt: skip
    """The Sec. III controller for these options (``gains``: a :class:`Gains`, already scaled to
    ``robot``).  ``terrain``: the map ahead the previews read (the friction-aware layer's ramp
    preview, the drop preview); ``None`` or an unknown map: no preview of either kind."""
    distributor, wbc = make_actuation(robot, strategy, solver=solver, formulation=formulation)
    known = terrain if terrain is not None and terrain.known else None
    ctrl = Controller(robot, distributor=distributor, gains=gains, v_desired_mps=float(speed_mps), mu=mu, dt=dt,
                      wbc=wbc, task_layer=make_task_layer(task_layer, terrain=known))  # fmt: skip
    ctrl.drop_preview = drop_preview_for(ctrl, known, flight_handling=flight_handling)
    ctrl.com_height_desired_m = com_height_m
    return ctrl


@dataclass
class StepLog:
    """The run's per-step buffers the compiled step writes into (rows of the log's floats, the
    contacts' velocities, the CoM-relative contacts and the wheel axles, one row per step)."""

    rows: np.ndarray
    v_contact: np.ndarray
    p_rel: np.ndarray
    axes: np.ndarray


class BalanceController:
    """The controller's side of the loop (module docstring).

    ``initial``: the estimator's state at spawn (``q``, ``v`` buffers the estimator rewrites in
    place each period: the compiled step reads them); ``log``: the run's per-step buffers (the
    runner's; ``None`` for a loop of one's own: the step's row is kept for one period);
    ``flight_handling``: the paper's maps see the contact estimate and handle flight and landing
    (the whole-body QP always sees it);
    ``fast_path``: use the compiled step where it covers the run.  After :meth:`step`,
    :attr:`compiled` says which path computed it, and on the Python path :attr:`st`,
    :attr:`diag`, :attr:`slopes`, :attr:`estimate`, :attr:`contact` hold what it computed."""

    def __init__(self, ctrl: Controller, terrain: TerrainMap, initial, log: StepLog | None = None, *,
                 flight_handling: bool = True, fast_path: bool = True, record: bool = False):  # fmt: skip
        self.ctrl, self.model = ctrl, ctrl.model
        self.flight_handling = flight_handling
        self.sees_contact = flight_handling or ctrl.wbc is not None
        self.terrain = terrain
        robot = self.model.robot
        self.estimator = ContactEstimator(terrain.heights, level_height=terrain.level_height, radius_m=robot.R,
                                          half_width_m=robot.W_w / 2.0)  # fmt: skip
        self.ground = ground_for(self.estimator)  # the map's slope and heights, or the sensed ground's
        self.weights = ContactWeights(ctrl.dt)
        self._given = False  # the last state carried the estimator's own contact
        self.st: RobotState = self.model.state(initial.q, initial.v)
        self.weights.reset(self.estimator.update(self.st.wheel_centre_in_world, self.st.wheel_axis_in_world))
        self._centres = self.st.wheel_centre_in_world.tolist()
        self.tau = np.zeros(len(self.model.torque_limit))
        self._one_row = log is None  # no run log: the compiled step writes its row into one row, each period
        if log is None:
            log = StepLog(np.zeros((1, loop.ROW_RATES + 8)), np.zeros((1, 6)), np.zeros((1, 6)), np.zeros((1, 6)))
        self.fast = None
        if loop.eligible(fast_path and not record, ctrl):
            self.fast = loop.FastStep(self.model, ctrl, terrain, initial, self.tau, self.estimator, self.weights,
                                          self._centres, log, flight_handling)  # fmt: skip
        self.compiled = False
        self.t_state = 0.0
        self.diag: StepDiagnostics | None = None
        self.slopes = (0.0, 0.0)
        self.estimate = (True, True)
        self.contact: ContactState | None = None
        self._k = 0

    def step(self, state, terrain: TerrainMap) -> np.ndarray:
        """One control period: torques (N m, actuator order, clipped to the motor limits)."""
        if terrain is not self.terrain:
            self._use_map(terrain)
        k, self._k = (0, 0) if self._one_row else (self._k, self._k + 1)
        given = getattr(state, "contact", None)  # the state estimator's own contact, if it has one
        if given is not None or self._given:
            self.estimator.give(given)
            self._given = given is not None
        fast = self.fast
        self.compiled = fast is not None
        if fast is not None:  # every step of the run compiled (lwhr_qp.control.loop)
            fast.control(k, state.t)
            self.t_state = fast.t_state
            return self.tau
        self._python_step(state)
        return self.tau

    def _python_step(self, state) -> None:
        """The Python path's period: the state's terms, the contact estimate, :meth:`Controller.step`."""
        # slope feed-forward under each wheel centre (Sec. IV: theta_g given by feedforward), looked up
        # at the centres of the previous control step (one step old, <= 5 mm at 5 m/s)
        # (without a map: the ground sensed under each wheel up to the previous step)
        self.slopes = self.ground.slopes(self._centres)
        st = self.model.state(state.q, state.v, self.slopes, with_nle=False, out=self.st)
        self._centres = st.wheel_centre_in_world.tolist()
        h1, h2 = self.ground.heights(st.contact_in_world.tolist())
        est = self.estimator.update(st.wheel_centre_in_world, st.wheel_axis_in_world)
        contact = ContactState(self.weights.update(est), tuple(self.estimator.clearance_m), self.weights.landing)
        self.estimate, self.contact = est, contact
        self.t_state = time.perf_counter()
        tau, self.diag = self.ctrl.step(st, 0.5 * (h1 + h2), contact if self.sees_contact else None,
                                        wheel_ground_heights_m=(h1, h2))  # fmt: skip
        self.tau[:] = tau

    def _use_map(self, terrain: TerrainMap) -> None:
        """A new map: the contact estimate, the previews and the compiled step read it from now on."""
        self.terrain = terrain
        self.estimator.use_map(terrain)
        self.ground = ground_for(self.estimator)
        known = terrain if terrain.known else None
        ctrl = self.ctrl
        if ctrl.task_layer is not None:
            ctrl.task_layer.terrain = known
        ctrl.drop_preview = drop_preview_for(ctrl, known, flight_handling=self.flight_handling)
        if self.fast is not None:
            self.fast.use_map(terrain, ctrl.drop_preview)

    def com_x_phi(self) -> tuple[float, np.ndarray]:
        """This period's CoM x (m) and orientation error (rad), for the runner's termination checks."""
        if self.compiled:
            return self.fast.com_x_phi()
        return float(self.st.com_in_world[0]), self.diag.phi

    @property
    def fallbacks(self) -> int:
        return self.ctrl.fallbacks
