"""MuJoCo runner: spawn at home on a course, close the loop at the control rate, detect falls, log.

The run ends when the CoM passes the course end (``completed``), at the time limit,
or at a fall: base height above the ground below 60 % of nominal, |roll| or |pitch|
above 45 deg, or any non-wheel robot geom touching the ground.  A simulation that
becomes unstable (a MuJoCo bad-qpos/qvel/qacc warning, a non-finite state, a non-finite
torque command, which is never applied, or the time going backwards after MuJoCo's automatic
reset) ends as a fall with an ``unstable`` event; the step that blew up is not logged.  SIGINT or SIGTERM during the
run ends it after the current step with an ``interrupted`` event: what was simulated
is returned, never ``completed``.

**Past the finish** (``RunConfig.settle``, on by default): a completed run on a course with
panels goes on until every orientation error has stayed within 0.5 deg for 0.5 s after the
last panel (``settle_time_s``, :mod:`lwhr_qp.claim_metrics`), at most ``SETTLE_CAP_S`` past the
finish, or a fall.  The log holds those steps; every metric except ``settle_time_s`` is computed
up to the finish, as without them (``settle_run`` says how the extension ended).
"""

from __future__ import annotations

import contextlib
import gc
import math
import numbers
import signal
import sys
import threading
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from . import __version__, jit_clock
from . import params as P
from .claim_metrics import SETTLE_CAP_S, SettleWatch, claim_metrics, settle_times
from .config import gains_record, is_gain_file, load_gains_file
from .control.balance import BalanceController, StepLog, assemble_controller
from .control.contact_state import airborne_time, touchdowns
from .control.controller import gains_by_name
from .control.model import LwhrModel
from .control.stages import logrow as LR
from .control.stages import state as SS
from .control.stages.logrow import LOG_FLOATS  # the log row's layout (re-exported)
from .control.strategies import solver_name
from .control.task_layer import check_task_layer, default_gains
from .control.terrain_map import TerrainMap
from .errors import InvalidInputError, LwhrError
from .estimation import COLUMNS as ESTIMATION_COLUMNS
from .estimation import EstimationLog, IdealEstimator, PredictingEstimator, estimation_error, make_estimator
from .friction import friction_metrics
from .params import Gains
from .plant.mj_contacts import ContactScan
from .plant.mujoco_robot import MUJOCO_STEP_S, MujocoRobot
from .plant.realistic import RealisticRobot
from .realism import TERRAIN_KNOWLEDGE, resolve_realism
from .robot import load_robot, scale_gains
from .runlog import ColumnLog
from .singular import singular_margins
from .terrain import Course

FALL_HEIGHT_FRACTION = 0.6
FALL_TILT_DEG = 45.0
MAX_DURATION_S = 600.0  # longest --duration accepted
MAX_SPEED_MPS = 20.0
MAX_CONTROL_PERIOD_S = 0.02  # the slowest control loop accepted: 50 Hz

LOG_COLUMNS = (
    ["t_s", "com_x_m", "com_y_m", "com_z_m", "com_vx_mps", "com_vy_mps", "com_vz_mps"]
    + ["phi_roll_rad", "phi_pitch_rad", "phi_yaw_rad"]
    + ["fGx_desired_n", "fGx_command_n", "fGx_measured_n"]
    + ["p1x_desired_m", "p2x_desired_m", "p1x_m", "p2x_m"]
    + [f"grf_cmd_{w}{a}_n" for w in (1, 2) for a in "xyz"]
    + [f"grf_meas_{w}{a}_n" for w in (1, 2) for a in "xyz"]
    + [f"tau_{n}_nm" for n in P.JOINT_NAMES]
    + ["slip_1_mps", "slip_2_mps", "theta_g1_rad", "theta_g2_rad"]
    + ["strategy", "solver", "status", "solve_time_us", "step_time_us"]
    + ["contact_est_1", "contact_est_2", "contact_true_1", "contact_true_2"]
    + ["clearance_1_m", "clearance_2_m", "contact_weight_1", "contact_weight_2"]
    + [f"q_{n}_rad" for n in P.JOINT_NAMES]
    + [f"qd_{n}_radps" for n in P.JOINT_NAMES]
    + ["wheel_speed_1_radps", "wheel_speed_2_radps"]
    + ["base_qw", "base_qx", "base_qy", "base_qz"]
    + list(ESTIMATION_COLUMNS)  # the estimate beside MuJoCo's truth (lwhr_qp.estimation.metrics)
)
LOG_TAGS = ("strategy", "solver", "status")  # the string columns of each row (ColumnLog.tag_layout)
METRICS_CHUNK = 4096  # steps per chunk of compute_metrics' per-step arithmetic
LANDING_WINDOW_S = 0.1  # landing_slip_mps: the worst slip within this time after a touchdown
MAX_SPAWN_HEIGHT_M = 1.0  # --spawn-height, spawn_height: at most this far above the ground
MAX_WHEEL_SPEED_RADPS = 200.0  # --wheel-speed, wheel_speed: the initial wheel rate's magnitude


@dataclass
class RunConfig:
    course: Course
    strategy: str = "closed-form"
    solver: str | None = None
    formulation: str | None = None
    # a set name, a Gains, or a gain file (a path ending in .toml, loaded here); None: the task layer's
    # default (lwhr_qp.control.task_layer.default_gains)
    gains: str | Gains | None = None
    speed_mps: float = 5.0
    duration_s: float = 10.0
    control_dt_s: float = 1e-3
    friction: float | None = None
    quiet: bool = True
    video_path: str | None = None
    viewer: bool = False
    progress: bool = False
    record_distribution: bool = False  # keep every step's distribution inputs (studies/timing.py)
    # True (default): the controller sees the contact estimate (lwhr_qp.control.contact_state) and handles
    # flight and landing (lwhr_qp.control.flight, lwhr_qp.control.drop_preview).  False: the paper's two contacts at
    # every step; the estimate is still computed, logged and scored (docs/REPRODUCTION.md, "Flight
    # and landing").
    flight_handling: bool = True
    spawn_height_m: float = 0.0  # the home posture is spawned this far above the ground
    initial_wheel_speed_radps: float = 0.0  # both wheels spin at this rate at spawn (base at rest)
    task_layer: str = "paper"  # "paper" or "friction-aware" (lwhr_qp.control.task_layer, docs/TASK_LAYER.md)
    # a shipped robot's name or a robot file (lwhr_qp.robot, docs/ROBOTS.md); None: the paper's (lwhr)
    robot: str | None = None
    # True: a completed run goes on past the finish until the errors settle (module docstring)
    settle: bool = True
    # True: the compiled step (lwhr_qp.control.loop) where it covers the run; False: the Python path (the
    # reference; wbc's rows are compiled stages on both, lwhr_qp.control.wbc.inplace, the same problem bit for bit)
    fast_path: bool = True
    # what the controller knows of the terrain (lwhr_qp.control.terrain_map): "map", the course's panels
    # (the map ahead: slope feed-forward, contact estimate, drop and ramp previews); "none", no map (flat
    # ground assumed, previews off); "noisy-map", the course's panels with the realism's offset and slope
    # error (lwhr_qp.realism); None: the realism's (``map`` unless it says otherwise)
    terrain_knowledge: str | None = None
    # the robot side's realism (lwhr_qp.realism): a preset's name, a TOML path, a Realism; None: ideal
    realism: object = None
    seed: int = 0  # the one generator of every noise of the run (numpy.random.default_rng(seed))

    def __post_init__(self):
        self.realism = resolve_realism(self.realism)
        self.seed = check_seed(self.seed)
        if self.terrain_knowledge is None:
            self.terrain_knowledge = self.realism.terrain_knowledge
        check_terrain_knowledge(self.terrain_knowledge)
        check_control_period(self.control_dt_s, "control_dt_s")
        check_run_options(self.speed_mps, self.duration_s, self.control_dt_s)
        check_run_limits(self.control_dt_s, self.spawn_height_m, self.initial_wheel_speed_radps)
        if self.friction is not None:
            self.course = self.course.with_friction(self.friction)
        check_task_layer(self.task_layer)
        if self.gains is None:
            self.gains = default_gains(self.task_layer)
        elif is_gain_file(self.gains):
            self.gains = load_gains_file(self.gains)
        if self.robot is not None:
            load_robot(self.robot)  # validated up front, naming the file and key


def realism_record(cfg: RunConfig) -> dict:
    """The run file's ``terrain_knowledge``, ``realism`` and ``seed`` of ``cfg`` (``metrics["config"]``):
    the last two only when the realism is not ``ideal`` (the seed drives its noise only)."""
    ideal = cfg.realism.name == "ideal"
    return {"terrain_knowledge": cfg.terrain_knowledge, "realism": None if ideal else cfg.realism.name,
            "seed": None if ideal else cfg.seed}  # fmt: skip


def check_seed(seed, name: str = "seed") -> int:
    """``seed`` as a whole number >= 0, else an error naming ``name``."""
    ok = isinstance(seed, numbers.Integral) or (isinstance(seed, float) and seed.is_integer())
    if isinstance(seed, bool) or not ok or seed < 0:
        raise InvalidInputError(f"{name} {seed!r}: must be a whole number >= 0")
    return int(seed)


def check_terrain_knowledge(name, option: str = "terrain_knowledge") -> str:
    """``name`` if it is one of :data:`TERRAIN_KNOWLEDGE`, else an error naming them."""
    if name not in TERRAIN_KNOWLEDGE:
        raise InvalidInputError(f"{option} {name!r}: choose one of {', '.join(TERRAIN_KNOWLEDGE)}")
    return name


def check_run_options(speed_mps, duration_s, control_dt_s: float = 1e-3, names=("--speed", "--duration")) -> None:
    """The limits on ``--speed`` and ``--duration`` (also checked up front by ``stress``): the run
    lasts at least one control period (``control_dt_s``), so that it logs a step.  ``names``: how the
    messages call the two (the CLI's options, the API's arguments)."""
    check_speed(speed_mps, names[0])
    duration_s = check_number(names[1], duration_s)
    if not (math.isfinite(duration_s) and control_dt_s * (1 - 1e-9) <= duration_s <= MAX_DURATION_S):
        raise InvalidInputError(f"{names[1]} {duration_s}: must be in [{control_dt_s:g}, {MAX_DURATION_S:g}] s "
                                "(at least one control period)")  # fmt: skip


def check_speed(speed_mps, name: str = "--speed") -> float:
    """A desired speed (m/s): finite, ``|v| <= MAX_SPEED_MPS``."""
    v = check_number(name, speed_mps)
    if not (math.isfinite(v) and abs(v) <= MAX_SPEED_MPS):
        raise InvalidInputError(f"{name} {speed_mps}: must be a finite speed with |v| <= {MAX_SPEED_MPS:g} m/s")
    return v


def check_number(name: str, value) -> float:
    """``value`` as a float if it is a real number (Python's or numpy's, not a bool), else the error naming it."""
    if not isinstance(value, numbers.Real) or isinstance(value, (bool, np.bool_)):
        raise InvalidInputError(f"{name} = {value!r}: must be a number")
    return float(value)


def control_substeps(control_dt_s: float) -> int | None:
    """MuJoCo steps per control period when the MuJoCo step (``MUJOCO_STEP_S``) divides it exactly, else ``None``."""
    ratio = control_dt_s / MUJOCO_STEP_S
    k = round(ratio)
    return k if k >= 1 and abs(ratio - k) <= 1e-9 * k else None


def check_control_period(control_dt_s, name: str = "control_dt_s") -> float:
    """A control period the simulator can keep: in [MUJOCO_STEP_S, 0.02] s and a whole number of MuJoCo steps
    (a 700 Hz loop would run at 1 kHz with every per-step metric weighted by 1/700 s)."""
    dt = check_number(name, control_dt_s)
    if not (math.isfinite(dt) and MUJOCO_STEP_S * (1 - 1e-9) <= dt <= MAX_CONTROL_PERIOD_S):
        raise InvalidInputError(f"{name} {control_dt_s}: the control period must be in "
                                f"[{MUJOCO_STEP_S:g}, {MAX_CONTROL_PERIOD_S:g}] s")  # fmt: skip
    if control_substeps(dt) is None:
        raise InvalidInputError(f"{name} {control_dt_s}: the control period must be a whole number of MuJoCo "
                                f"steps ({MUJOCO_STEP_S:g} s)")  # fmt: skip
    return dt


def check_control_rate(rate_hz, name: str = "--control-rate") -> float:
    """The control period (s) of a control rate (Hz) the simulator can keep: ``1 / (k MUJOCO_STEP_S)``
    for a whole k from 1 to 20 (1000, 500, 333.33..., 250, 200, ... 50 Hz)."""
    rate = check_number(name, rate_hz)
    rates = ", ".join(f"{1 / (k * MUJOCO_STEP_S):g}" for k in (1, 2, 3, 4, 5))
    if not (math.isfinite(rate) and rate > 0):
        raise InvalidInputError(f"{name} {rate_hz}: must be a positive rate (Hz)")
    dt = 1.0 / rate
    if not MUJOCO_STEP_S * (1 - 1e-9) <= dt <= MAX_CONTROL_PERIOD_S or control_substeps(dt) is None:
        raise InvalidInputError(f"{name} {rate_hz}: the MuJoCo step ({MUJOCO_STEP_S:g} s) must divide the control "
                                f"period exactly, at most {MAX_CONTROL_PERIOD_S:g} s: {rates}, ... "
                                f"{1 / MAX_CONTROL_PERIOD_S:g} Hz")  # fmt: skip
    return dt


def check_run_limits(control_dt_s: float = 1e-3, spawn_height_m: float = 0.0, wheel_speed_radps: float = 0.0) -> None:
    """The limits on the control period, the spawn height and the initial wheel speed (a run file's
    ``control_rate``, ``spawn_height`` and ``wheel_speed`` are checked against them on load)."""
    check_control_period(control_dt_s, "control period")
    if not (math.isfinite(spawn_height_m) and 0.0 <= spawn_height_m <= MAX_SPAWN_HEIGHT_M):
        raise InvalidInputError(f"spawn height {spawn_height_m}: must be in [0, {MAX_SPAWN_HEIGHT_M:g}] m")
    if not (math.isfinite(wheel_speed_radps) and abs(wheel_speed_radps) <= MAX_WHEEL_SPEED_RADPS):
        raise InvalidInputError(
            f"initial wheel speed {wheel_speed_radps}: must be finite with |w| <= {MAX_WHEEL_SPEED_RADPS:g} rad/s"
        )


class SimulationError(LwhrError, RuntimeError):
    """The simulation ended before producing a single control step (unstable or interrupted)."""


@dataclass
class RunResult:
    metrics: dict
    log: dict[str, np.ndarray]
    events: list[str] = field(default_factory=list)
    distribution_inputs: list | None = None  # (wrench, p1, p2, n1, n2, mu) per step, if recorded
    # per-step wall time of each part of the loop (us): see TIMING_PARTS
    timings: dict[str, np.ndarray] | None = None
    wbc_problems: list | None = None  # the whole-body QPs of every step, if recorded (strategy wbc)


# the parts of one loop step that ``RunResult.timings`` reports (us per step)
TIMING_PARTS = ("state", "task", "distribution_build", "solve", "mj_step", "contacts", "logging", "other", "loop")


class _StopRequest:
    """SIGINT/SIGTERM during a run: set a flag the loop checks once per control step."""

    def __init__(self):
        self.signal: str | None = None

    def __call__(self, signum, frame):
        self.signal = signal.Signals(signum).name


@contextlib.contextmanager
def _stop_on_signals():
    stop = _StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield stop  # signal handlers can only be installed in the main thread
        return
    old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextlib.contextmanager
def _mujoco_warnings():
    """Collect MuJoCo's warnings instead of letting it print them and write ``MUJOCO_LOG.TXT`` in the cwd."""
    seen: list[str] = []
    old = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(seen.append)
    try:
        yield seen
    finally:
        mujoco.set_mju_user_warning(old)


def simulate(cfg: RunConfig) -> RunResult:
    """Run ``cfg``; SIGINT/SIGTERM end the run early with what was simulated (``interrupted``).

    MuJoCo's own warnings during the run are kept as ``MuJoCo: ...`` events.
    """
    with _stop_on_signals() as stop, _mujoco_warnings() as seen:
        result = _simulate(cfg, stop)
    result.events.extend(f"MuJoCo: {w}" for w in dict.fromkeys(seen))  # the same list as metrics["events"]
    return result


def simulate_whole(cfg: RunConfig) -> RunResult:
    """:func:`simulate` for a study that needs whole runs: SIGINT/SIGTERM during the run raise
    ``KeyboardInterrupt`` instead of returning what was simulated (nothing partial is published)."""
    result = simulate(cfg)
    if result.metrics["interrupted"]:
        raise KeyboardInterrupt(result.events[-1] if result.events else "interrupted")
    return result


@dataclass
class _Run:
    """One run's objects and buffers, between spawn, the loop and the finish (:func:`_simulate`)."""

    cfg: RunConfig
    course: Course
    plant: MujocoRobot
    estimator: object  # lwhr_qp.estimation.make_estimator's
    controller: BalanceController
    terrain: TerrainMap
    log: ColumnLog
    buffers: StepLog
    times: np.ndarray
    n_steps: int
    cap_steps: int
    nominal_base_height: float
    watch: SettleWatch | None
    scan: ContactScan
    est_log: EstimationLog | None = None
    events: list = field(default_factory=list)
    finish_step: int | None = None  # the number of steps logged up to the finish
    finish_time: float = 0.0
    finish_fallbacks: int = 0
    settle_end: str = "not completed"
    fell: bool = False
    completed: bool = False
    unstable: bool = False
    interrupted: bool = False
    toucher: int = 0  # the last scan's first non-wheel robot body on the ground (0: none)
    wall_end: float = 0.0
    renderer: object = None
    frames: list | None = None
    viewer: object = None


def _simulate(cfg: RunConfig, stop: _StopRequest) -> RunResult:
    """Spawn, loop, finish."""
    run = _spawn(cfg)
    wall, startup_s, compile_s = _loop(run, stop)
    return _finish(run, wall, startup_s, compile_s)


def _spawn(cfg: RunConfig) -> _Run:
    """The robot at home on the course, the estimator, the controller and the log's buffers."""
    robot = LwhrModel(robot=cfg.robot)  # the controller's model (the scene is built from the same files)
    course = cfg.course.for_robot(robot.robot)  # the one-wheel panels on this robot's wheel tracks
    terrain = controller_terrain(course, cfg.terrain_knowledge, cfg.realism.noisy_map)  # what the controller knows
    plant, estimator = _robot_side(cfg, course, robot, terrain)
    plant.reset_home()
    home = estimator.update(plant.sense())
    com_height_home = float(robot.state(home.q, home.v).com_in_world[2] - course.height(0.0, 0.0))  # before any lift
    plant.lift(cfg.spawn_height_m, cfg.initial_wheel_speed_radps)
    ctrl = assemble_controller(
        robot, strategy=cfg.strategy, solver=cfg.solver, formulation=cfg.formulation,
        gains=scale_gains(gains_by_name(cfg.gains), robot),  # stated for the paper's robot (docs/ROBOTS.md)
        speed_mps=cfg.speed_mps, mu=course.friction, dt=plant.dt, task_layer=cfg.task_layer, terrain=terrain,
        flight_handling=cfg.flight_handling, com_height_m=com_height_home,
    )  # fmt: skip
    if cfg.record_distribution:
        ctrl.distributor.record = []
        if ctrl.wbc is not None:
            ctrl.wbc.record = []
    n_steps = int(math.ceil(cfg.duration_s / plant.dt - 1e-9))
    watch = SettleWatch(course) if cfg.settle and course.panels else None
    cap_steps = int(math.ceil(SETTLE_CAP_S / plant.dt - 1e-9)) if watch is not None else 0
    log = ColumnLog(n_steps)  # one preallocated row per control step
    log.float_layout(LOG_FLOATS)
    log.tag_layout(LOG_TAGS)  # interned: one small integer per row (ColumnLog.tags)
    # the velocity of each wheel's material point at the contact, per step: only the slip columns use
    # it, so it is kept apart from the log's float rows and freed once they are computed (_columns);
    # the CoM-relative contacts and the axles likewise, for singular_margins only
    n_rows = max(1, n_steps + cap_steps)
    buffers = StepLog(log.float_rows(n_rows), np.zeros((n_rows, 6)), np.zeros((n_rows, 6)), np.zeros((n_rows, 6)))
    state = estimator.update(plant.sense())
    controller = BalanceController(ctrl, terrain, state, buffers, flight_handling=cfg.flight_handling,
                                   fast_path=cfg.fast_path, record=cfg.record_distribution)  # fmt: skip
    # the measured GRFs and the contact truth straight into the log's float rows, in one compiled pass
    scan = ContactScan(plant.m, plant.wheel_geoms, plant.touchers, buffers.rows, log.column_of("grf_meas"),
                       log.column_of("contact_true"))  # fmt: skip
    exact = estimator.name == "ideal" and not cfg.realism.latency["sensor_ms"]  # MuJoCo's state itself
    run = _Run(cfg, course, plant, estimator, controller, terrain, log, buffers, np.zeros((n_steps + cap_steps, 10)),
               n_steps, cap_steps, robot.robot.home_base_height, watch, scan,
               EstimationLog(n_rows, exact=exact))  # fmt: skip
    if cfg.video_path:
        run.renderer, run.frames = _open_video(plant.m)
    if cfg.viewer:
        run.viewer = _open_viewer(plant.m, plant.d)
    return run


def _robot_side(cfg: RunConfig, course: Course, robot: LwhrModel, terrain: TerrainMap):
    """The plant and the estimator of ``cfg.realism``: the ideal sensors and estimator
    (:class:`MujocoRobot`, :class:`IdealEstimator`: the exact loop) unless it asks for more
    (:class:`lwhr_qp.plant.realistic.RealisticRobot`, its noise from ``default_rng(cfg.seed)``;
    :func:`lwhr_qp.estimation.make_estimator`, given the controller's ``terrain`` map), wrapped in a
    :class:`lwhr_qp.estimation.PredictingEstimator` over the latencies where ``run.predict`` asks."""
    rz = cfg.realism
    if rz.is_ideal:
        return MujocoRobot(course, robot.mjcf_path, cfg.control_dt_s), IdealEstimator(robot)
    plant = RealisticRobot(course, robot.mjcf_path, cfg.control_dt_s, rz, np.random.default_rng(cfg.seed))
    if rz.estimator == "ideal":
        estimator = IdealEstimator(robot)  # fed the delayed exact state (Measurements.qpos/qvel)
    else:
        estimator = make_estimator(rz.estimator, robot, plant.dt, terrain=terrain, initial_xy=(0.0, 0.0))
    if rz.predicts:  # run.predict: carried over the known latencies (docs/ESTIMATION.md)
        step_s = MUJOCO_STEP_S
        latency = (rz.latency_steps("sensor") * step_s, rz.latency_steps("actuator") * step_s)
        estimator = PredictingEstimator(estimator, robot, *latency, terrain=terrain)
    return plant, estimator


def controller_terrain(course: Course, knowledge: str, noisy_map: dict) -> TerrainMap:
    """What the controller is told of the terrain: the course's map, that map with every panel moved
    by ``noisy_map["offset_m"]`` along x and its slope off by ``noisy_map["slope_error_deg"]``
    (``noisy-map``), or no map."""
    if knowledge == "none":
        return TerrainMap.none()
    exact = course.terrain_map()
    if knowledge == "map":
        return exact
    dx, dth = float(noisy_map["offset_m"]), math.radians(noisy_map["slope_error_deg"])
    spans = [(x0 + dx, x1 + dx, y0, y1, run, math.tan(th + dth), th + dth)
             for x0, x1, y0, y1, run, _, th in exact.spans.tolist()]  # fmt: skip
    return TerrainMap(spans)


def _loop(run: _Run, stop: _StopRequest) -> tuple[float, float, float]:
    """The control periods until the finish, a fall, the time limit or a signal.

    Returns the loop's wall time without the kernels' one-off compile or load, and those two (s)."""
    cfg, plant, estimator, controller, terrain = run.cfg, run.plant, run.estimator, run.controller, run.terrain
    perf = time.perf_counter
    bar = _progress(run.n_steps, cfg.progress and not cfg.quiet)
    commanded = getattr(estimator, "commanded", None)  # an estimator that predicts takes the commands sent
    gc_was_enabled = gc.isenabled()
    gc.disable()  # the loop allocates many small arrays and frees them by refcount; no cycles to collect
    jit_clock.watch()  # numba's kernels compile or load on their first call, in the loop: timed apart
    jit0 = jit_clock.totals()
    wall0 = perf()
    try:
        for k in range(run.n_steps + run.cap_steps):
            if run.finish_step is None and k >= run.n_steps:  # the time limit (the extension has its own cap)
                break
            t_start = perf()
            t = plant.d.time
            if stop.signal:
                run.interrupted = True
                run.events.append(f"interrupted by {stop.signal} at t = {t:.3f} s: the log holds the steps "
                                  "simulated so far")  # fmt: skip
                run.settle_end = "interrupted" if run.finish_step is not None else run.settle_end
                break
            meas = plant.sense()  # one control period: sense, estimate, control, actuate
            state = estimator.update(meas)
            run.est_log.record(k, estimator, meas.truth_qpos, meas.truth_qvel)  # the truth at the same instant
            tau = controller.step(state, terrain)
            t_state, t_control = controller.t_state, perf()
            if commanded is not None:
                commanded(tau)
            why = plant.actuate(tau)
            t_mj = perf()
            why = why or plant.check(t)  # the simulation still valid after mj_step
            if why:
                _blew_up(run, t, why)
                break
            _record(run, k, t, meas, (t_start, t_state, t_control, t_mj, perf()))
            if bar is not None and k % 100 == 99:
                bar.update(100)
            if _show(run) or _ended(run, k, t):
                break
    finally:
        wall_end = perf()
        if gc_was_enabled:
            gc.enable()
        if bar is not None:
            bar.close()
        if run.viewer is not None:
            run.viewer.close()
    startup_s, compile_s = (b - a for a, b in zip(jit0, jit_clock.totals()))
    run.wall_end = wall_end
    return wall_end - wall0 - startup_s, startup_s, compile_s


def _blew_up(run: _Run, t: float, why: str) -> None:
    run.unstable = True
    if run.finish_step is None:
        run.fell = True
        run.events.append(f"unstable at t = {t:.3f} s: {why}; reported as a fall")
    else:
        run.settle_end = "unstable"
        run.events.append(f"unstable at t = {t:.3f} s, after the finish: {why}")


def _record(run: _Run, k: int, t: float, meas, stamps) -> None:
    """Step ``k``'s log row: the controller's outputs, the measured GRFs and contact truth, MuJoCo's pose."""
    controller, log, perf = run.controller, run.log, time.perf_counter
    run.toucher = run.scan(run.plant.d, k)  # GRFs and truth into the row (lwhr_qp.plant.mj_contacts.ContactScan)
    t_scan = perf()
    if controller.compiled:  # the rest of the row (loop.FastStep wrote its floats)
        row = run.buffers.rows[k]
        LR.write_mujoco(row, meas.truth_qpos, meas.truth_qvel)  # MuJoCo's base quaternion, joints, joint rates
        log.tags(k, controller.fast.strings)
        run.times[k] = (*stamps, t_scan, perf(), *controller.fast.times)
        return
    st, diag = controller.st, controller.diag
    _log_python_row(log, k, t, st, diag, run.scan.grf(k), controller.slopes, controller.estimate, run.scan.truth(k),
                    controller.contact, meas.truth_qpos, meas.truth_qvel)  # fmt: skip
    SS.contact_velocities(st.J_contact_material.reshape(6, -1), st.v, run.buffers.v_contact[k])  # the slip's
    run.buffers.p_rel[k] = diag.p_rel.reshape(-1)
    run.buffers.axes[k] = st.wheel_axis_in_world.reshape(-1)
    ctrl = controller.ctrl
    run.times[k] = (*stamps, t_scan, perf(), *_solver_times(ctrl.distributor, ctrl.wbc))


def _show(run: _Run) -> bool:
    """The video frame and the viewer's sync; True when the viewer was closed (the run ends)."""
    d = run.plant.d
    if run.renderer is not None and len(run.frames) < int(d.time * 30):
        run.renderer.update_scene(d, camera=_track_camera(run.plant.m, d))
        run.frames.append(run.renderer.render())
    if run.viewer is not None:
        if not run.viewer.is_running():
            run.settle_end = "viewer closed" if run.finish_step is not None else run.settle_end
            return True
        run.viewer.sync()
    return False


def _ended(run: _Run, k: int, t: float) -> bool:
    """The termination checks after step ``k`` (begun at ``t``): the finish and its settling extension, or a fall."""
    d = run.plant.d
    com_x, phi_now = run.controller.com_x_phi()
    settled = run.watch is not None and run.watch.update(t, com_x, phi_now.tolist())
    if run.finish_step is None:
        if com_x > run.course.length:
            run.completed = True
            run.events.append(f"completed: CoM passed x = {run.course.length} m at t = {d.time:.3f} s")
            run.finish_step, run.finish_time, run.finish_fallbacks = k + 1, d.time, run.controller.fallbacks
            run.settle_end = "settled" if settled else "not extended" if run.watch is None else run.settle_end
            return settled or run.watch is None
    elif settled:
        run.settle_end = "settled"
        return True
    elif k + 1 - run.finish_step >= run.cap_steps:
        run.settle_end = "cap"
        return True
    return _fell(run)


def _fell(run: _Run) -> bool:
    """The fall checks (module docstring); after the finish a fall ends the extension only."""
    plant, d = run.plant, run.plant.d
    roll, pitch, base_h = plant.fall_terms()  # as the period's check measured them (MujocoRobot.check)
    if base_h < FALL_HEIGHT_FRACTION * run.nominal_base_height:
        reason = f"base height {base_h:.3f} m < 60% of nominal"
    elif abs(roll) > FALL_TILT_DEG or abs(pitch) > FALL_TILT_DEG:
        reason = f"tilt roll {roll:.1f} deg, pitch {pitch:.1f} deg > 45 deg"
    elif run.toucher > 0:  # the first contact of a non-wheel robot body with the world (scan_contacts)
        reason = f"non-wheel geom of body '{plant.m.body(run.toucher).name}' touched the ground"
    else:
        return False
    if run.finish_step is not None:  # after the finish: ends the extension, not a fall of the run
        run.settle_end = "fell"
        run.events.append(f"fell at t = {d.time:.3f} s, after the finish: {reason}")
        return True
    run.fell = True
    run.events.append(f"fell at t = {d.time:.3f} s: {reason}")
    return True


def _finish(run: _Run, wall: float, startup_s: float, compile_s: float) -> RunResult:
    """The log's columns, the metrics and the result."""
    cfg, d, log, buffers = run.cfg, run.plant.d, run.log, run.buffers
    n_logged = len(log)
    if not n_logged and run.events:  # unstable or interrupted before the first control step completed
        raise SimulationError(f"{run.events[-1]}; no control step completed, nothing to write")
    cols = log.columns()
    cols["v_contact"] = buffers.v_contact[:n_logged].reshape(-1, 2, 3)
    cols.update(run.est_log.columns(n_logged, run.course.heights))  # the estimate beside the truth
    timings = _timings(run.times[:n_logged], run.wall_end) if n_logged else None
    p_rel, axes = buffers.p_rel[:n_logged].reshape(-1, 2, 3), buffers.axes[:n_logged].reshape(-1, 2, 3)
    run.times = run.buffers = None  # not needed past here: keep them out of the peak below
    log = _columns(cols, run.plant.joint_order)
    proprioceptive = not np.isnan(np.asarray(log["contact_prop_1"], dtype=float)).all()
    run.est_log.fill_contact(log)  # an estimator without a contact of its own: its columns are MuJoCo's, not NaN
    stood = len(log["t_s"]) == run.n_steps and not (run.fell or run.interrupted or run.completed)
    standing = standing_outcome(log, cfg, stood, float(d.time))
    if standing is not None and standing["stood"]:  # a standing run's goal is the duration, not the finish
        run.completed, run.settle_end = True, "not extended"
        run.events.append(f"stood for {standing['stood_s']:.3f} s (a standing run, speed 0): CoM drift "
                          f"{standing['drift_m']:.3f} m (at most {standing['max_drift_m']:.3f} m), peak orientation "
                          f"error {standing['peak_orientation_error_deg']:.2f} deg")  # fmt: skip
    # every metric but settle_time_s up to the finish: the steps after it only measure the settling
    n_fin = n_logged if run.finish_step is None else run.finish_step
    done = run.finish_step is not None
    sim_time = run.finish_time if done else d.time
    fallbacks = run.finish_fallbacks if done else run.controller.fallbacks
    upto = {k: v[:n_fin] for k, v in log.items()}
    metrics = compute_metrics(upto, cfg, run.completed, run.fell, sim_time, wall, fallbacks, run.course)
    metrics["settle_time_s"] = settle_times(log, run.course)
    metrics["settle_run"] = {"steps_to_finish": n_fin, "past_finish_s": float(d.time - sim_time) if done else 0.0,
                             "ended": run.settle_end, "cap_s": SETTLE_CAP_S}  # fmt: skip
    metrics["real_time_factor"] = float(d.time) / max(wall, 1e-9)  # every simulated step
    metrics["startup_s"], metrics["compile_s"] = startup_s, compile_s  # kept out of real_time_factor
    metrics["singular_margins"] = _singular_margins_chunked(upto, p_rel[:n_fin], axes[:n_fin])
    del p_rel, axes  # not log columns: out of the peak of the figures that follow
    metrics["standing"] = standing
    metrics["unstable"] = run.unstable
    metrics["interrupted"] = run.interrupted
    metrics["fallback_fraction"] = fallbacks / max(1, n_fin)
    metrics["terrain_knowledge"] = cfg.terrain_knowledge
    metrics["realism"] = {**cfg.realism.record(), "seed": cfg.seed,
                          "plant": getattr(run.plant, "plant_report", None)}  # fmt: skip
    metrics["estimation_error"] = estimation_error(upto, proprioceptive=proprioceptive)  # up to the finish
    metrics["events"] = run.events
    if run.renderer is not None:
        _write_video(cfg.video_path, run.frames)
        run.renderer.close()
    ctrl = run.controller.ctrl
    return RunResult(metrics=metrics, log=log, events=run.events, distribution_inputs=ctrl.distributor.record,
                     timings=timings, wbc_problems=ctrl.wbc.record if ctrl.wbc is not None else None)  # fmt: skip


def standing_outcome(log, cfg: RunConfig, stood: bool, sim_time_s: float) -> dict | None:
    """What a standing run (``speed_mps == 0``) measured; ``None`` for a run that moves.

    ``stood``: it ran its whole duration without a fall or an interruption (``completed`` then means
    that); ``stood_s``: the time simulated (``sim_time_s``); ``drift_m`` and ``max_drift_m``: the CoM's horizontal
    distance from where it started, at the end and at most; ``peak_orientation_error_deg``: the
    largest ``|roll|``, ``|pitch|`` or ``|yaw|`` error over the run."""
    if cfg.speed_mps != 0.0:
        return None
    x, y = log["com_x_m"], log["com_y_m"]
    drift = np.hypot(x - x[0], y - y[0])
    peak = max(float(np.abs(log[f"phi_{a}_rad"]).max()) for a in ("roll", "pitch", "yaw"))
    return {"stood": bool(stood), "stood_s": sim_time_s, "drift_m": float(drift[-1]),
            "max_drift_m": float(drift.max()), "peak_orientation_error_deg": math.degrees(peak)}  # fmt: skip


def _singular_margins_chunked(log, p_rel, wheel_axis, chunk: int = METRICS_CHUNK) -> dict:
    """:func:`singular_margins` of the run, computed over chunks of steps and merged, so that its
    full-length temporaries (a few hundred bytes a step) stay one chunk long.  Each minimum is the
    smallest of the chunks' (the earliest chunk on a tie, as one ``argmin`` over all steps gives)."""
    t = log["t_s"]
    out = None
    for i in range(0, max(1, t.size), chunk):
        rows = slice(i, i + chunk)
        part = singular_margins(
            t[rows], p_rel[rows], wheel_axis[rows],
            _normals(np.stack([log["theta_g1_rad"][rows], log["theta_g2_rad"][rows]], axis=1)),
            np.stack([log[f"grf_cmd_{w}{a}_n"][rows] for w in (1, 2) for a in "xyz"], axis=1),
            (log["contact_true_1"][rows] == 1) & (log["contact_true_2"][rows] == 1),  # MuJoCo's truth: both down
        )  # fmt: skip
        if out is None:
            out = part
            continue
        for name, e in part.items():
            o = out[name]
            for key, when in (("min", "t_s"), ("min_in_contact", "t_s_in_contact")):
                if e[key] is not None and (o[key] is None or e[key] < o[key]):
                    o[key], o[when] = e[key], e[when]
    return out


def _log_python_row(log, k, t, st, diag, grf_meas, slopes, est, truth, contact, qpos, qvel) -> None:
    """One row of the log on the Python path, by named column (the compiled step's functions,
    :mod:`lwhr_qp.control.stages.logrow`, as Python), then the strings.

    ``qpos``, ``qvel``: MuJoCo's state before the step (the row keeps ``qpos[3:15]`` and ``qvel[6:14]``)."""
    row = [0.0] * LR.WIDTH  # Python floats in a list: the stage's Python function, no numba dispatch
    # (slopes: also the contact normals, terrain_normal(theta_g))
    write = getattr(LR.write_floats, "py_func", LR.write_floats)
    write(row, t, st.com_in_world.tolist(), st.com_velocity_in_world.tolist(), diag.phi.tolist(), diag.fGx_desired,
          float(diag.wrench[0]), diag.p_x_desired.tolist(), diag.p_rel.reshape(-1).tolist(), diag.grf.tolist(),
          diag.tau.tolist(), slopes, est, contact.clearance_m, contact.weights)  # fmt: skip
    LR.write_measured(row, grf_meas.reshape(-1).tolist(), truth)
    LR.write_times(row, diag.solve_time_us, diag.step_time_us)
    LR.write_mujoco(row, qpos.tolist(), qvel.tolist())
    log.floats(k, row)
    log.tags(k, {"strategy": diag.strategy, "solver": diag.solver, "status": diag.status})


def _solver_times(distributor, wbc) -> tuple[float, float, float]:
    """(build, solve, whole distribution) time of this step's solver, us: the whole-body QP's for
    ``wbc`` (its build is the problem assembly), else the force distribution's (0 when a step
    with a wheel in the air did not call it)."""
    if wbc is not None and wbc.last is not None:
        r = wbc.last
        return r.build_time_us, r.solve_time_us, r.build_time_us + r.solve_time_us
    r = distributor.last
    if r is None:
        return 0.0, 0.0, 0.0
    return r.build_time_us, r.solve_time_us, r.distribution_time_us


def _timings(times: np.ndarray, wall_end: float) -> dict[str, np.ndarray]:
    """Per-step wall time of each part of the loop (us, float32), from the stamps :func:`simulate` logs.

    ``task`` is the controller step without the force distribution; ``distribution_build`` is
    the distribution without the solver call (the QP build and the result's bookkeeping; for
    the closed form, its bookkeeping only; 0 on the compiled step, whose kernel builds the QP and
    computes the closed form inside ``task``, and whose ``state`` is the bridge and Pinocchio's
    algorithms, the state assembly being in the kernel: lwhr_qp.control.loop); ``contacts`` is the pass
    over MuJoCo's contacts after ``mj_step`` (the measured GRFs, the contact truth, the fall check's
    body: lwhr_qp.plant.mj_contacts), ``logging`` the rest of the log row (its interned strings); ``other``
    is the rest of the loop (the stamps, the stability and termination checks, progress); ``loop`` is
    the whole step.
    """
    start, state, control, mj, checked, scanned, logged = (times[:, k] for k in range(7))
    solve, dist = times[:, 8], times[:, 9]  # times[:, 7], the QP build, is part of distribution_build
    nxt = np.append(start[1:], wall_end)
    us = 1e6
    loop = (nxt - start) * us
    # each part stored as float32 (us to 7 digits: half the memory) as soon as it is computed, and
    # "other" accumulated in place, so that few float64 temporaries of the run's length coexist
    other = loop.copy()
    out = {}
    for name, part in (
        ("state", lambda: (state - start) * us),
        ("task", lambda: (control - state) * us - dist),
        ("distribution_build", lambda: dist - solve),
        ("solve", lambda: solve),
        ("mj_step", lambda: (mj - control) * us),
        ("contacts", lambda: (scanned - checked) * us),
        ("logging", lambda: (logged - scanned) * us),
    ):
        v = part()
        other -= v
        out[name] = v.astype(np.float32)
    out["other"] = other.astype(np.float32)
    out["loop"] = loop.astype(np.float32)
    return out


def _normals(theta_g: np.ndarray) -> np.ndarray:
    """(n, 2) slopes -> (n, 2, 3) terrain normals, with the float operations of ``LwhrModel.state``."""
    flat = theta_g.ravel().tolist()
    out = np.zeros((len(flat), 3))
    out[:, 0] = np.fromiter((-math.sin(a) for a in flat), float, len(flat))
    out[:, 2] = np.fromiter((math.cos(a) for a in flat), float, len(flat))
    return out.reshape(-1, 2, 3)


def _slip(vel: np.ndarray, theta_g: np.ndarray, meas: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """Tangential speed of each wheel's material point at the contact while it carries load, (n, 2).

    Computed in chunks of steps, so that the temporaries stay small on long runs (each row's
    arithmetic does not depend on the chunking).
    """
    out = np.empty(theta_g.shape)
    for i in range(0, len(out), chunk):
        v, n, f = vel[i : i + chunk], _normals(theta_g[i : i + chunk]), meas[i : i + chunk]
        vn = np.einsum("nwi,nwi->nw", v, n)
        vt = np.linalg.norm(v - vn[..., None] * n, axis=2)
        loaded = np.einsum("nwi,nwi->nw", f, n) > 1.0
        out[i : i + chunk] = np.where(loaded, vt, 0.0)
    return out


def _columns(cols: dict[str, np.ndarray], joint_order=tuple(range(8))) -> dict[str, np.ndarray]:
    """The named log columns (LOG_COLUMNS) from the per-step blocks that :func:`simulate` logs.

    Blocks (``com``, ``grf_cmd``, ...) are split into their named columns here; a column that
    ``log.row`` writes under its LOG_COLUMNS name passes through as it is, so adding a scalar
    column is its name in LOG_COLUMNS and one keyword of ``log.row``.  ``joint_order[j]``: the
    MuJoCo joint (0-7, in qpos order after the free joint) of ``P.JOINT_NAMES[j]``.
    """
    if not cols:
        return {c: np.zeros(0) for c in LOG_COLUMNS}
    meas = cols["grf_meas"]  # (n, 2, 3)
    # slip: tangential velocity of the wheel's material point at the contact, while it carries load
    slip = _slip(cols["v_contact"], cols["theta_g"], meas)
    out = {"t_s": cols["t_s"]}
    for k, a in enumerate("xyz"):
        out[f"com_{a}_m"] = cols["com"][:, k]
    for k, a in enumerate("xyz"):
        out[f"com_v{a}_mps"] = cols["com_v"][:, k]
    for k, a in enumerate(("roll", "pitch", "yaw")):
        out[f"phi_{a}_rad"] = cols["phi"][:, k]
    out["fGx_desired_n"] = cols["fGx_desired_n"]
    out["fGx_command_n"] = cols["fGx_command_n"]
    out["fGx_measured_n"] = meas[:, 0, 0] + meas[:, 1, 0]
    out["p1x_desired_m"], out["p2x_desired_m"] = cols["p_x_desired"][:, 0], cols["p_x_desired"][:, 1]
    out["p1x_m"], out["p2x_m"] = cols["p_x"][:, 0], cols["p_x"][:, 1]
    for w in range(2):
        for k, a in enumerate("xyz"):
            out[f"grf_cmd_{w + 1}{a}_n"] = cols["grf_cmd"][:, 3 * w + k]
    for w in range(2):
        for k, a in enumerate("xyz"):
            out[f"grf_meas_{w + 1}{a}_n"] = meas[:, w, k]
    for k, n in enumerate(P.JOINT_NAMES):
        out[f"tau_{n}_nm"] = cols["tau"][:, k]
    out["slip_1_mps"], out["slip_2_mps"] = slip[:, 0], slip[:, 1]
    out["theta_g1_rad"], out["theta_g2_rad"] = cols["theta_g"][:, 0], cols["theta_g"][:, 1]
    for name, block_ in (("contact_est_{}", "contact_est"), ("contact_true_{}", "contact_true")):
        for i in range(2):
            out[name.format(i + 1)] = cols[block_][:, i].astype(int)
    for i in range(2):
        out[f"clearance_{i + 1}_m"] = cols["clearance"][:, i]
    for i in range(2):
        out[f"contact_weight_{i + 1}"] = cols["contact_weight"][:, i]
    pose, rates = cols["mj_pose"], cols["mj_rates"]
    for name, i in zip(P.JOINT_NAMES, joint_order):  # MuJoCo's joint i: qpos[7 + i], qvel[6 + i]
        out[f"q_{name}_rad"], out[f"qd_{name}_radps"] = pose[:, 4 + i], rates[:, i]
    out["wheel_speed_1_radps"] = out[f"qd_{P.SIDES[0]}_wheel_radps"]  # wheel 1 is the right wheel
    out["wheel_speed_2_radps"] = out[f"qd_{P.SIDES[1]}_wheel_radps"]
    for k, a in enumerate("wxyz"):
        out[f"base_q{a}"] = pose[:, k]
    # every other column of LOG_COLUMNS is logged by log.row under its own name
    # (strategy, solver, status, solve_time_us, step_time_us, ...)
    missing = [c for c in LOG_COLUMNS if c not in out and c not in cols]
    assert not missing, f"log columns {missing} of LOG_COLUMNS are not logged"
    return {c: out[c] if c in out else cols[c] for c in LOG_COLUMNS}


def compute_metrics(log, cfg: RunConfig, completed, fell, sim_time, wall, fallbacks, course) -> dict:
    """The fixed keys of ``metrics.json`` (docs/OUTPUTS.md) plus a few of our own."""
    t = log["t_s"]
    if t.size == 0:
        raise InvalidInputError("the run produced no control steps")
    # computed in chunks of steps, one wheel at a time, so that the temporaries stay small on long
    # runs (a 60 s run has 60000 steps; each row's arithmetic does not depend on the chunking)
    max_abs, rms = {}, {}
    for k in ("roll", "pitch", "yaw"):
        peak, squares_deg = 0.0, 0.0
        for i in range(0, t.size, METRICS_CHUNK):
            v = np.degrees(log[f"phi_{k}_rad"][i : i + METRICS_CHUNK])
            peak, squares_deg = max(peak, float(np.abs(v).max())), squares_deg + float(np.sum(v**2))
        max_abs[k], rms[k] = peak, math.sqrt(squares_deg / t.size)
    squares = 0.0
    for i in range(0, t.size, METRICS_CHUNK):
        rows = slice(i, i + METRICS_CHUNK)
        for w in range(2):
            f = np.stack([log[f"grf_cmd_{w + 1}{a}_n"][rows] for a in "xyz"], axis=1)
            meas = np.stack([log[f"grf_meas_{w + 1}{a}_n"][rows] for a in "xyz"], axis=1)
            squares += float(np.sum((f - meas) ** 2))
    friction = friction_metrics(log, course.friction, METRICS_CHUNK)
    step_us = log["step_time_us"]
    distance = float(log["com_x_m"][-1] - log["com_x_m"][0])
    recovery = panel_recovery(log, course)
    return {
        "completed": bool(completed),
        "fell": bool(fell),
        "sim_time_s": float(sim_time),
        "distance_m": distance,
        "avg_com_speed_mps": distance / max(float(sim_time), 1e-9),
        "max_abs_orientation_error_deg": max_abs,
        "rms_orientation_error_deg": rms,
        "com_height_range_m": float(log["com_z_m"].max() - log["com_z_m"].min()),
        "max_friction_ratio": friction.pop("max_friction_ratio"),  # the commanded ratio's alias (lwhr_qp.friction)
        "max_slip_speed_mps": float(max(log["slip_1_mps"].max(), log["slip_2_mps"].max())),
        "grf_tracking_rmse_n": math.sqrt(squares / (6 * t.size)),
        "controller_step_us": {"median": float(np.median(step_us)), "p99": float(np.percentile(step_us, 99))},
        "strategy": cfg.strategy,
        "solver": distributor_solver_name(cfg),
        "fallbacks": int(fallbacks),
        # our additions
        "course": course.name,
        "friction": course.friction,
        "speed_desired_mps": cfg.speed_mps,
        "gains": gains_record(cfg.gains),
        "task_layer": cfg.task_layer,
        "flight_handling": bool(cfg.flight_handling),
        "real_time_factor": float(sim_time) / max(wall, 1e-9),
        "qp_answered_fraction": float(np.mean(log["strategy"] == "qp")),
        **friction,  # max_friction_ratio_commanded, _realized, tension_steps, nonpositive_normal_command_steps
        "panel_recovery_s": recovery,
        **claim_metrics(log, course),  # settle_time_s, fGx_tracking_rmse_n, contact_x_error_rms_m
        "version": __version__,
        **contact_metrics(log, cfg.control_dt_s),
    }


def contact_metrics(log, dt: float) -> dict:
    """``airborne_time_s`` (per wheel, from MuJoCo's truth), ``landing_slip_mps`` (the worst slip
    within ``LANDING_WINDOW_S`` after a true touchdown; ``None`` without touchdowns) and
    ``contact_estimate_accuracy`` (fraction of steps where both wheels' estimates equal the truth)."""
    t = log["t_s"]
    est = np.stack([log["contact_est_1"], log["contact_est_2"]], axis=1).astype(bool)
    truth = np.stack([log["contact_true_1"], log["contact_true_2"]], axis=1).astype(bool)
    worst = None
    for i in range(2):
        slip = log[f"slip_{i + 1}_mps"]
        for k in touchdowns(truth[:, i]):
            s = float(slip[(t >= t[k]) & (t <= t[k] + LANDING_WINDOW_S)].max())
            worst = s if worst is None else max(worst, s)
    return {
        "airborne_time_s": {str(i + 1): airborne_time(truth[:, i], dt) for i in range(2)},
        "landing_slip_mps": worst,
        "contact_estimate_accuracy": float(np.mean(np.all(est == truth, axis=1))),
    }


RECOVERY_BAND_DEG = 2.0


def panel_recovery(log, course, band_deg: float = RECOVERY_BAND_DEG) -> list[dict]:
    """Per panel and for pitch and yaw: how fast the error recovers after the CoM leaves the panel.

    ``{axis}_return_s``: from leaving the panel to the first time, after the error's peak, that
    ``|error| <= band_deg``.  ``{axis}_settle_s``: until it stays within the band up to the next
    panel (or the end of the log).  ``None`` where that does not happen.
    """
    t, x = log["t_s"], log["com_x_m"]
    out = []
    starts = np.sort([p.x for p in course.panels])  # the next panel: the first to start once this one is left
    for k, p in enumerate(course.panels):
        entry: dict = {"panel": k + 1, "wheels": p.wheels}
        left = np.flatnonzero(x >= p.x_end)
        on = np.flatnonzero(x >= p.x)
        j = int(np.searchsorted(starts, p.x_end))  # a panel beside this one (the other track) is not next
        nxt = np.flatnonzero(x >= starts[j]) if j < starts.size else left[:0]
        i1 = int(nxt[0]) if nxt.size else len(t)
        for axis in ("pitch", "yaw"):
            entry[f"{axis}_return_s"] = entry[f"{axis}_settle_s"] = entry[f"peak_{axis}_deg"] = None
            if left.size == 0:
                continue
            i0 = int(left[0])
            err = np.abs(np.degrees(log[f"phi_{axis}_rad"]))
            on_seg = err[int(on[0]) : i1]
            entry[f"peak_{axis}_deg"] = float(on_seg.max()) if on_seg.size else None
            seg = err[i0:i1]
            if seg.size == 0:
                continue
            after_peak = int(np.argmax(seg))
            back = np.flatnonzero(seg[after_peak:] <= band_deg)
            if back.size:
                entry[f"{axis}_return_s"] = float(t[i0 + after_peak + back[0]] - t[i0])
            outside = np.flatnonzero(seg > band_deg)
            if outside.size == 0:
                entry[f"{axis}_settle_s"] = 0.0
            elif outside[-1] < seg.size - 1:
                entry[f"{axis}_settle_s"] = float(t[i0 + outside[-1] + 1] - t[i0])
        out.append(entry)
    return out


def distributor_solver_name(cfg: RunConfig) -> str | None:
    return solver_name(cfg.strategy, cfg.solver, cfg.formulation)


def _progress(total: int, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, unit="step", file=sys.stderr, leave=False)


# ---------------------------------------------------------------- rendering
def _track_camera(m, d):
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = d.qpos[0:3] - [0, 0, 0.5]
    cam.distance, cam.azimuth, cam.elevation = 4.0, 135.0, -20.0
    return cam


def _open_video(m):
    import os

    from . import UNUSABLE_MUJOCO_GL

    if UNUSABLE_MUJOCO_GL is not None:
        from .errors import LwhrError

        raise LwhrError(
            f"--video: MUJOCO_GL={UNUSABLE_MUJOCO_GL!r} is not a usable OpenGL backend here "
            "(try MUJOCO_GL=egl or osmesa)"
        )
    try:
        renderer = mujoco.Renderer(m, height=480, width=640)
    except Exception as exc:  # noqa: BLE001 - no GL context on this machine
        from .errors import LwhrError

        backend = os.environ.get("MUJOCO_GL", "MuJoCo's default (glfw)")
        raise LwhrError(
            f"--video: no OpenGL available for offscreen rendering with MUJOCO_GL={backend} "
            f"(try MUJOCO_GL=egl or osmesa): {str(exc).splitlines()[0]}"
        ) from None
    return renderer, []


def _write_video(path, frames) -> None:
    import imageio.v2 as imageio

    with imageio.get_writer(path, fps=30, codec="libx264", quality=7) as w:
        for fr in frames:
            w.append_data(fr)


def _open_viewer(m, d):
    try:
        import glfw

        # MuJoCo's viewer initialises GLFW in a thread and aborts the process when that fails
        if not glfw.init():
            raise RuntimeError("GLFW cannot initialise (no display?)")
        import mujoco.viewer

        return mujoco.viewer.launch_passive(m, d)
    except Exception as exc:  # noqa: BLE001
        from .errors import LwhrError

        raise LwhrError(f"--viewer: cannot open MuJoCo's viewer here (needs a display): {exc}") from None
