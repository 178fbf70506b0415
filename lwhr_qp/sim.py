"""MuJoCo runner: spawn at home on a course, close the loop at the control rate, detect falls, log.

The run ends when the CoM passes the course end (``completed``), at the time limit,
or at a fall: base height above the ground below 60 % of nominal, |roll| or |pitch|
above 45 deg, or any non-wheel robot geom touching the ground.  A simulation that
becomes unstable (a MuJoCo bad-qpos/qvel/qacc warning, a non-finite state, or the
time going backwards after MuJoCo's automatic reset) ends as a fall with an
``unstable`` event; the step that blew up is not logged.  SIGINT or SIGTERM during the
run ends it after the current step with an ``interrupted`` event: what was simulated
is returned, never ``completed``.
"""

from __future__ import annotations

import contextlib
import gc
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from . import __version__
from . import params as P
from .claim_metrics import claim_metrics
from .contact_state import ContactEstimator, ContactState, ContactWeights, airborne_time, touchdowns
from .controller import Controller, euler_zyx, gains_by_name
from .distribution import make_distributor
from .errors import InvalidInputError, LwhrError
from .model import LwhrModel
from .terrain import Course

FALL_HEIGHT_FRACTION = 0.6
FALL_TILT_DEG = 45.0
FRICTION_RATIO_CAP = 1000.0
MAX_DURATION_S = 600.0  # longest --duration accepted
MAX_SPEED_MPS = 20.0
# MuJoCo warnings that mean the integration blew up (MuJoCo resets the state after BADQACC)
UNSTABLE_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                     mujoco.mjtWarning.mjWARN_BADQACC)  # fmt: skip
_UNSTABLE_IDX = tuple(int(w) for w in UNSTABLE_WARNINGS)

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
)
LANDING_WINDOW_S = 0.1  # landing_slip_mps: the worst slip within this time after a touchdown


@dataclass
class RunConfig:
    course: Course
    strategy: str = "closed-form"
    solver: str | None = None
    formulation: str | None = None
    gains: str = "tuned"
    speed_mps: float = 5.0
    duration_s: float = 10.0
    control_dt_s: float = 1e-3
    friction: float | None = None
    quiet: bool = True
    video_path: str | None = None
    viewer: bool = False
    progress: bool = False
    record_distribution: bool = False  # keep every step's distribution inputs (studies/timing.py)
    # True: the controller sees the contact estimate (lwhr_qp.contact_state) and handles flight
    # and landing (lwhr_qp.flight).  False (default): the paper's two contacts at every step; the
    # estimate is still computed, logged and scored.  See docs/REPRODUCTION.md for why it is opt-in.
    flight_handling: bool = False
    spawn_height_m: float = 0.0  # the home posture is spawned this far above the ground
    initial_wheel_speed_radps: float = 0.0  # both wheels spin at this rate at spawn (base at rest)

    def __post_init__(self):
        check_run_options(self.speed_mps, self.duration_s)
        if not (math.isfinite(self.control_dt_s) and 1e-4 <= self.control_dt_s <= 0.02):
            raise InvalidInputError(f"control period {self.control_dt_s}: must be in [1e-4, 0.02] s")
        if not (math.isfinite(self.spawn_height_m) and 0.0 <= self.spawn_height_m <= 1.0):
            raise InvalidInputError(f"spawn height {self.spawn_height_m}: must be in [0, 1] m")
        if not (math.isfinite(self.initial_wheel_speed_radps) and abs(self.initial_wheel_speed_radps) <= 200.0):
            raise InvalidInputError(
                f"initial wheel speed {self.initial_wheel_speed_radps}: must be finite with |w| <= 200 rad/s"
            )
        if self.friction is not None:
            self.course = self.course.with_friction(self.friction)


def check_run_options(speed_mps: float, duration_s: float) -> None:
    """The limits on ``--speed`` and ``--duration`` (also checked up front by ``stress``)."""
    if not (math.isfinite(speed_mps) and abs(speed_mps) <= MAX_SPEED_MPS):
        raise InvalidInputError(f"--speed {speed_mps}: must be a finite speed with |v| <= {MAX_SPEED_MPS:g} m/s")
    if not (math.isfinite(duration_s) and 0 < duration_s <= MAX_DURATION_S):
        raise InvalidInputError(f"--duration {duration_s}: must be in (0, {MAX_DURATION_S:g}] s")


class SimulationError(LwhrError, RuntimeError):
    """The simulation ended before producing a single control step (unstable or interrupted)."""


@dataclass
class RunResult:
    metrics: dict
    log: dict[str, np.ndarray]
    events: list[str] = field(default_factory=list)
    distribution_inputs: list | None = None  # (wrench, p1, p2, n1, n2, mu) per step, if recorded


def wheel_grfs_measured(m, d, wheel_geoms: tuple[int, int]) -> np.ndarray:
    """GRFs on each wheel from MuJoCo's contact solver (``mj_contactForce``), world frame, (2, 3)."""
    out = np.zeros((2, 3))
    ncon = d.ncon
    if ncon == 0:
        return out
    g1, g2 = d.contact.geom1, d.contact.geom2
    res = np.empty(6)
    w0, w1 = wheel_geoms
    for k in np.flatnonzero((g1 == w0) | (g2 == w0) | (g1 == w1) | (g2 == w1)).tolist():
        mujoco.mj_contactForce(m, d, k, res)
        f = res[:3] @ d.contact.frame[k].reshape(3, 3)  # frame^T res: force of geom1 on geom2, world frame
        a, b = int(g1[k]), int(g2[k])
        i = 0 if w0 in (a, b) else 1
        if b == wheel_geoms[i]:
            out[i] += f
        else:
            out[i] -= f
    return out


def wheel_contacts_true(m, d, wheel_geoms: tuple[int, int]) -> tuple[bool, bool]:
    """Ground truth for the contact estimate: does MuJoCo's contact list hold a penetrating
    contact (``dist < 0``) of each wheel geom?  Scoring only; never a controller input."""
    out = [False, False]
    if d.ncon:
        g1, g2, dist = d.contact.geom1, d.contact.geom2, d.contact.dist
        for i, g in enumerate(wheel_geoms):
            out[i] = bool(np.any(((g1 == g) | (g2 == g)) & (dist < 0.0)))
    return out[0], out[1]


def _tilt_deg(R: np.ndarray) -> tuple[float, float]:
    phi = euler_zyx(R)
    return math.degrees(phi[0]), math.degrees(phi[1])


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


def _unstable(m, d, t_before: float) -> str:
    """Why the state is no longer a valid simulation ('' if it is)."""
    counts = d.warning.number.tolist()  # one array read: this runs every control step
    for w in _UNSTABLE_IDX:
        if counts[w]:
            return f"MuJoCo warning {mujoco.mjtWarning(w).name} (the simulation blew up and MuJoCo reset it)"
    if d.time < t_before:
        return f"simulation time went back from {t_before:.4f} s to {d.time:.4f} s (MuJoCo reset the state)"
    if not math.isfinite(d.qpos.sum() + d.qvel.sum()):
        return "non-finite qpos/qvel"
    return ""


def _simulate(cfg: RunConfig, stop: _StopRequest) -> RunResult:
    course = cfg.course
    robot = LwhrModel()
    m = course.build_model()
    if cfg.control_dt_s < m.opt.timestep - 1e-12:
        raise InvalidInputError(
            f"control period {cfg.control_dt_s} s is shorter than the MuJoCo step {m.opt.timestep} s"
        )
    substeps = max(1, int(round(cfg.control_dt_s / m.opt.timestep)))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    d.qpos[2] += course.height(0.0, 0.0)
    mujoco.mj_forward(m, d)
    q, v = robot.mj_to_pin(d.qpos, d.qvel)
    com_height_home = float(robot.state(q, v).com_in_world[2] - course.height(0.0, 0.0))  # before any lift
    if cfg.spawn_height_m or cfg.initial_wheel_speed_radps:
        d.qpos[2] += cfg.spawn_height_m
        for side in P.SIDES:
            d.qvel[m.jnt_dofadr[m.joint(f"{side}_wheel").id]] = cfg.initial_wheel_speed_radps
        mujoco.mj_forward(m, d)

    wheel_geoms = (m.geom("right_wheel_collision").id, m.geom("left_wheel_collision").id)
    wheel_body_ids = (m.body("right_wheel").id, m.body("left_wheel").id)
    geom_body = m.geom_bodyid
    base_id = m.body("base").id

    distributor = make_distributor(cfg.strategy, solver=cfg.solver, formulation=cfg.formulation)
    if cfg.record_distribution:
        distributor.record = []
    ctrl = Controller(
        robot,
        distributor=distributor,
        gains=gains_by_name(cfg.gains),
        v_desired_mps=cfg.speed_mps,
        mu=course.friction,
        dt=substeps * m.opt.timestep,
    )
    q, v = robot.mj_to_pin(d.qpos, d.qvel)
    st = robot.state(q, v)
    ctrl.com_height_desired_m = com_height_home
    estimator = ContactEstimator(course.heights, level_height=course.level_height)
    weights = ContactWeights(ctrl.dt)
    weights.reset(estimator.update(st.wheel_centre_in_world, st.wheel_axis_in_world))
    nominal_base_height = P.HOME_BASE_HEIGHT

    renderer = frames = None
    if cfg.video_path:
        renderer, frames = _open_video(m)
    viewer = None
    if cfg.viewer:
        viewer = _open_viewer(m, d)

    rows: list[list] = []
    events: list[str] = []
    centres = st.wheel_centre_in_world.tolist()
    fell = completed = unstable = interrupted = False
    fall_reason = ""
    n_steps = int(math.ceil(cfg.duration_s / (substeps * m.opt.timestep) - 1e-9))
    bar = _progress(n_steps, cfg.progress and not cfg.quiet)
    gc_was_enabled = gc.isenabled()
    gc.disable()  # the loop allocates many small arrays and frees them by refcount; no cycles to collect
    wall0 = time.perf_counter()
    for _step in range(n_steps):
        t = d.time
        if stop.signal:
            interrupted = True
            events.append(f"interrupted by {stop.signal} at t = {t:.3f} s: the log holds the steps simulated so far")
            break
        q, v = robot.mj_to_pin(d.qpos, d.qvel)
        # slope feed-forward under each wheel centre (Sec. IV: theta_g given by feedforward),
        # looked up at the centres of the previous control step (one step old, <= 5 mm at 5 m/s)
        slopes = (course.slope(centres[0][0], centres[0][1]), course.slope(centres[1][0], centres[1][1]))
        st = robot.state(q, v, slopes, with_nle=False)
        centres = st.wheel_centre_in_world.tolist()
        (c1x, c1y, _), (c2x, c2y, _) = st.contact_in_world.tolist()
        ground = 0.5 * (course.height(c1x, c1y) + course.height(c2x, c2y))
        est = estimator.update(st.wheel_centre_in_world, st.wheel_axis_in_world)
        contact = ContactState(weights.update(est), tuple(estimator.clearance_m), weights.landing)
        tau, diag = ctrl.step(st, ground, contact if cfg.flight_handling else None)
        d.ctrl[:] = tau
        if course.pushes:
            d.xfrc_applied[base_id, :3] = _push_force(course, t)
        for _ in range(substeps):
            mujoco.mj_step(m, d)
        why = _unstable(m, d, t)
        if why:
            fell = unstable = True
            events.append(f"unstable at t = {t:.3f} s: {why}; reported as a fall")
            break
        grf_meas = wheel_grfs_measured(m, d, wheel_geoms)
        truth = wheel_contacts_true(m, d, wheel_geoms)  # contacts of the state the step saw
        # references only (no copies): the columns are built after the run
        rows.append(
            (
                t,
                st.com_in_world,
                st.com_velocity_in_world,
                st.J_contact_material,
                st.v,
                st.contact_normal_in_world,
                diag,
                grf_meas,
                slopes,
                est,
                truth,
                contact,
            )
        )
        if renderer is not None and len(frames) < int(d.time * 30):
            renderer.update_scene(d, camera=_track_camera(m, d))
            frames.append(renderer.render())
        if viewer is not None:
            if not viewer.is_running():
                break
            viewer.sync()
        if bar is not None and _step % 100 == 99:
            bar.update(100)
        # termination
        com_x = float(st.com_in_world[0])
        if com_x > course.length:
            completed = True
            events.append(f"completed: CoM passed x = {course.length} m at t = {d.time:.3f} s")
            break
        R_B = d.xmat[base_id].reshape(3, 3)
        roll, pitch = _tilt_deg(R_B)
        base_h = d.qpos[2] - course.height(d.qpos[0], d.qpos[1])
        if base_h < FALL_HEIGHT_FRACTION * nominal_base_height:
            fell, fall_reason = True, f"base height {base_h:.3f} m < 60% of nominal"
        elif abs(roll) > FALL_TILT_DEG or abs(pitch) > FALL_TILT_DEG:
            fell, fall_reason = True, f"tilt roll {roll:.1f} deg, pitch {pitch:.1f} deg > 45 deg"
        elif d.ncon:
            for b1, b2 in zip(geom_body[d.contact.geom1].tolist(), geom_body[d.contact.geom2].tolist()):
                other = b2 if b1 == 0 else b1 if b2 == 0 else -1  # the robot body touching the world
                if other > 0 and other not in wheel_body_ids:
                    fell, fall_reason = True, f"non-wheel geom of body '{m.body(other).name}' touched the ground"
                    break
        if fell:
            events.append(f"fell at t = {d.time:.3f} s: {fall_reason}")
            break
    wall = time.perf_counter() - wall0
    if gc_was_enabled:
        gc.enable()
    if bar is not None:
        bar.close()
    if viewer is not None:
        viewer.close()
    if not rows and events:  # unstable or interrupted before the first control step completed
        raise SimulationError(f"{events[-1]}; no control step completed, nothing to write")
    log = _columns(rows)
    metrics = compute_metrics(log, cfg, completed, fell, d.time, wall, distributor.fallbacks, course)
    metrics["unstable"] = unstable
    metrics["interrupted"] = interrupted
    metrics["fallback_fraction"] = distributor.fallbacks / max(1, len(rows))
    metrics["events"] = events
    if renderer is not None:
        _write_video(cfg.video_path, frames)
        renderer.close()
    return RunResult(metrics=metrics, log=log, events=events, distribution_inputs=distributor.record)


def _push_force(course: Course, t: float) -> np.ndarray:
    f = np.zeros(3)
    for p in course.pushes:
        if p.t <= t < p.t + p.duration:
            f += p.force
    return f


def _columns(rows: list[tuple]) -> dict[str, np.ndarray]:
    """Vectorised log columns from the per-step records of :func:`simulate`."""
    if not rows:
        return {c: np.zeros(0) for c in LOG_COLUMNS}
    t = np.array([r[0] for r in rows])
    com = np.array([r[1] for r in rows])
    vcom = np.array([r[2] for r in rows])
    dg = [r[6] for r in rows]
    meas = np.array([r[7] for r in rows])  # (n, 2, 3)
    phi = np.array([d.phi for d in dg])
    grf = np.array([d.grf for d in dg])
    p_rel = np.array([d.p_rel for d in dg])
    p_des = np.array([d.p_x_desired for d in dg])
    tau = np.array([d.tau for d in dg])
    slopes = np.array([r[8] for r in rows])
    # slip: tangential velocity of the wheel's material point at the contact, while it carries load
    J = np.array([r[3] for r in rows])  # (n, 2, 3, 14)
    v = np.array([r[4] for r in rows])
    vel = np.einsum("nwij,nj->nwi", J, v)
    normals = np.array([r[5] for r in rows])
    vn = np.einsum("nwi,nwi->nw", vel, normals)
    vt = np.linalg.norm(vel - vn[..., None] * normals, axis=2)
    loaded = np.einsum("nwi,nwi->nw", meas, normals) > 1.0
    slip = np.where(loaded, vt, 0.0)
    out = {"t_s": t}
    for k, a in enumerate("xyz"):
        out[f"com_{a}_m"] = com[:, k]
    for k, a in enumerate("xyz"):
        out[f"com_v{a}_mps"] = vcom[:, k]
    for k, a in enumerate(("roll", "pitch", "yaw")):
        out[f"phi_{a}_rad"] = phi[:, k]
    out["fGx_desired_n"] = np.array([d.fGx_desired for d in dg])
    out["fGx_command_n"] = np.array([d.wrench[0] for d in dg])
    out["fGx_measured_n"] = meas[:, 0, 0] + meas[:, 1, 0]
    out["p1x_desired_m"], out["p2x_desired_m"] = p_des[:, 0], p_des[:, 1]
    out["p1x_m"], out["p2x_m"] = p_rel[:, 0, 0], p_rel[:, 1, 0]
    for w in range(2):
        for k, a in enumerate("xyz"):
            out[f"grf_cmd_{w + 1}{a}_n"] = grf[:, 3 * w + k]
    for w in range(2):
        for k, a in enumerate("xyz"):
            out[f"grf_meas_{w + 1}{a}_n"] = meas[:, w, k]
    for k, n in enumerate(P.JOINT_NAMES):
        out[f"tau_{n}_nm"] = tau[:, k]
    out["slip_1_mps"], out["slip_2_mps"] = slip[:, 0], slip[:, 1]
    out["theta_g1_rad"], out["theta_g2_rad"] = slopes[:, 0], slopes[:, 1]
    out["strategy"] = np.array([d.strategy for d in dg], dtype=object)
    out["solver"] = np.array([d.solver or "" for d in dg], dtype=object)
    out["status"] = np.array([d.status for d in dg], dtype=object)
    out["solve_time_us"] = np.array([d.solve_time_us for d in dg])
    out["step_time_us"] = np.array([d.step_time_us for d in dg])
    est = np.array([r[9] for r in rows], dtype=int)
    truth = np.array([r[10] for r in rows], dtype=int)
    cs = [r[11] for r in rows]
    clear = np.array([c.clearance_m for c in cs])
    w = np.array([c.weights for c in cs])
    for i in range(2):
        out[f"contact_est_{i + 1}"] = est[:, i]
    for i in range(2):
        out[f"contact_true_{i + 1}"] = truth[:, i]
    for i in range(2):
        out[f"clearance_{i + 1}_m"] = clear[:, i]
    for i in range(2):
        out[f"contact_weight_{i + 1}"] = w[:, i]
    assert list(out) == LOG_COLUMNS, "log columns out of sync with LOG_COLUMNS"
    return out


def compute_metrics(log, cfg: RunConfig, completed, fell, sim_time, wall, fallbacks, course) -> dict:
    """The fixed keys of ``metrics.json`` (docs/OUTPUTS.md) plus a few of our own."""
    t = log["t_s"]
    if t.size == 0:
        raise InvalidInputError("the run produced no control steps")
    deg = {k: np.degrees(log[f"phi_{k}_rad"]) for k in ("roll", "pitch", "yaw")}
    grf_cmd = np.stack([log[f"grf_cmd_{w}{a}_n"] for w in (1, 2) for a in "xyz"], axis=1)
    grf_meas = np.stack([log[f"grf_meas_{w}{a}_n"] for w in (1, 2) for a in "xyz"], axis=1)
    ratios, nonpositive = [], []
    for w in range(2):
        f = grf_cmd[:, 3 * w : 3 * w + 3]
        th = log[f"theta_g{w + 1}_rad"]
        n = np.stack([-np.sin(th), np.zeros_like(th), np.cos(th)], axis=1)
        fn = np.einsum("ij,ij->i", f, n)
        ft = np.linalg.norm(f - fn[:, None] * n, axis=1)
        # a non-positive commanded normal force (pulling on the ground) is outside every cone:
        # its ratio is reported as FRICTION_RATIO_CAP, and such steps are counted
        ratio = np.where(fn > 1e-6, ft / (course.friction * np.maximum(fn, 1e-6)), np.where(ft > 1e-6, np.inf, 0.0))
        ratios.append(np.minimum(ratio, FRICTION_RATIO_CAP))
        nonpositive.append(int(np.sum(fn <= 1e-6)))
    step_us = log["step_time_us"]
    distance = float(log["com_x_m"][-1] - log["com_x_m"][0])
    recovery = panel_recovery(log, course)
    return {
        "completed": bool(completed),
        "fell": bool(fell),
        "sim_time_s": float(sim_time),
        "distance_m": distance,
        "avg_com_speed_mps": distance / max(float(sim_time), 1e-9),
        "max_abs_orientation_error_deg": {k: float(np.abs(v).max()) for k, v in deg.items()},
        "rms_orientation_error_deg": {k: float(np.sqrt(np.mean(v**2))) for k, v in deg.items()},
        "com_height_range_m": float(log["com_z_m"].max() - log["com_z_m"].min()),
        "max_friction_ratio": float(np.max(np.concatenate(ratios))),
        "max_slip_speed_mps": float(max(log["slip_1_mps"].max(), log["slip_2_mps"].max())),
        "grf_tracking_rmse_n": float(np.sqrt(np.mean((grf_cmd - grf_meas) ** 2))),
        "controller_step_us": {"median": float(np.median(step_us)), "p99": float(np.percentile(step_us, 99))},
        "strategy": cfg.strategy,
        "solver": distributor_solver_name(cfg),
        "fallbacks": int(fallbacks),
        # our additions
        "course": course.name,
        "friction": course.friction,
        "speed_desired_mps": cfg.speed_mps,
        "gains": cfg.gains,
        "real_time_factor": float(sim_time) / max(wall, 1e-9),
        "qp_answered_fraction": float(np.mean(log["strategy"] == "qp")),
        "nonpositive_normal_command_steps": int(sum(nonpositive)),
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
    starts = [p.x for p in course.panels] + [math.inf]
    for k, p in enumerate(course.panels):
        entry: dict = {"panel": k + 1, "wheels": p.wheels}
        left = np.flatnonzero(x >= p.x_end)
        on = np.flatnonzero(x >= p.x)
        nxt = np.flatnonzero(x >= starts[k + 1])
        i1 = int(nxt[0]) if nxt.size else len(t)
        for axis in ("pitch", "yaw"):
            entry[f"{axis}_return_s"] = entry[f"{axis}_settle_s"] = entry[f"peak_{axis}_deg"] = None
            if left.size == 0:
                continue
            i0 = int(left[0])
            err = np.abs(np.degrees(log[f"phi_{axis}_rad"]))
            entry[f"peak_{axis}_deg"] = float(err[int(on[0]) : i1].max())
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
    if cfg.strategy == "closed-form":
        return None
    if cfg.solver:
        return cfg.solver
    from .formulation import load_formulation

    return load_formulation(cfg.formulation).solver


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
