"""The compiled step (lwhr_qp.control.loop) against the Python path, step by step at recorded states.

The two paths run in lockstep on one MuJoCo simulation: at every control step both read the same
``(qpos, qvel)``, each computes its step from its own controller, estimator and distributor, the
outputs are compared, and the Python path's torques drive ``mj_step``.  So every step compares the
two at a state of a real run (both wheels down, slopes, the one-wheel panels, the drops where a
wheel leaves the ground), without the divergence of two separate runs.

Stated tolerance: ``RTOL`` = 1e-10 of ``|python| + SCALE`` per quantity (``SCALE`` is each
quantity's unit: 1 N, 1 N m, 1 rad, 1 m).  The kernels reorder a few sums and products (BLAS in the
Python path, loops here) and solve ``M_bb`` by Cholesky instead of LU, so bit equality is not
expected; the measured worst case is in docs/PERFORMANCE.md ("Fourth pass").
"""

import math

import mujoco
import numpy as np
import pytest

from lwhr_qp.control import loop as FP
from lwhr_qp.control.balance import StepLog
from lwhr_qp.control.contact_state import ContactEstimator, ContactState, ContactWeights
from lwhr_qp.control.controller import Controller, gains_by_name
from lwhr_qp.control.drop_preview import drop_preview_for
from lwhr_qp.control.model import LwhrModel
from lwhr_qp.control.stages import back_record as BR
from lwhr_qp.control.stages import compose as SC
from lwhr_qp.control.stages import distribution as SD
from lwhr_qp.control.stages import logrow as LR
from lwhr_qp.control.strategies import make_actuation
from lwhr_qp.control.task_layer import FrictionAwareTaskLayer, default_gains, make_task_layer
from lwhr_qp.control.terrain_map import TerrainMap
from lwhr_qp.control.wbc.build import LANDING_SINK_M
from lwhr_qp.errors import InvalidInputError
from lwhr_qp.estimation import EstimatedState
from lwhr_qp.plant.mujoco_robot import scan_contacts as _scan_contacts
from lwhr_qp.runlog import ColumnLog
from lwhr_qp.sim import LOG_FLOATS, RunConfig, _log_python_row, simulate
from lwhr_qp.terrain import load_course

RTOL = 1e-10
# the log row's columns the two paths time themselves (solve_time_us, step_time_us)
TIMED = (LR.C_SOLVE, LR.C_STEP)

pytestmark = pytest.mark.skipif(not FP.numba_available(), reason="numba is not installed")


class Lockstep:
    """The sim loop's set-up (sim._simulate), twice: a Python-path controller and a compiled one."""

    def __init__(self, course, strategy, solver=None, flight=False, spawn_height_m=0.0, wheel_speed_radps=0.0,
                 heading_rad=0.0, task_layer="paper", formulation=None):  # fmt: skip
        self.course, self.flight = course, flight
        self.m = m = course.build_model()
        self.d = d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
        d.qpos[2] += course.height(0.0, 0.0)
        mujoco.mj_forward(m, d)
        home = d.qpos.copy()
        if spawn_height_m or wheel_speed_radps:  # a drop: sim._simulate's spawn above the ground
            d.qpos[2] += spawn_height_m
            for side in ("right", "left"):
                d.qvel[m.jnt_dofadr[m.joint(f"{side}_wheel").id]] = wheel_speed_radps
            mujoco.mj_forward(m, d)
        assert round(1e-3 / m.opt.timestep) == 1  # one MuJoCo step per control step, as sim runs it
        self.wheel_geoms = (m.geom("right_wheel_collision").id, m.geom("left_wheel_collision").id)
        sides = []
        for _ in range(2):
            robot = LwhrModel()
            distributor, wbc = make_actuation(robot, strategy, solver=solver, formulation=formulation)  # wbc: or None
            layer = make_task_layer(task_layer, terrain=course.terrain_map())  # as assemble_controller
            ctrl = Controller(robot, distributor=distributor, gains=gains_by_name(default_gains(task_layer)),
                              v_desired_mps=5.0, mu=course.friction, dt=m.opt.timestep, wbc=wbc,
                              heading_rad=heading_rad, task_layer=layer)  # fmt: skip
            q0, v0 = robot.mj_to_pin(home, np.zeros(m.nv))
            ctrl.com_height_desired_m = float(robot.state(q0, v0).com_in_world[2] - course.height(0.0, 0.0))
            q, v = robot.mj_to_pin(d.qpos, d.qvel)
            st = robot.state(q, v)
            if flight:  # the default loop's drop preview (sim._simulate, drop_preview_for)
                ctrl.drop_preview = drop_preview_for(ctrl, course)
            est = ContactEstimator(course.heights, level_height=course.level_height)
            w = ContactWeights(ctrl.dt)
            w.reset(est.update(st.wheel_centre_in_world, st.wheel_axis_in_world))
            sides.append((robot, ctrl, st, est, w))
        (self.robot, self.ctrl, self.st, self.est, self.w), (robot, ctrl, st, est, w) = sides
        # the compiled side's controller, estimator and weights (its kernels compute every step)
        self.f_robot, self.f_ctrl, self.f_est, self.f_w = robot, ctrl, est, w
        self.centres = self.st.wheel_centre_in_world.tolist()
        n = 6000
        self.log = ColumnLog(n)
        self.log.float_layout(LOG_FLOATS)
        self.f_log = ColumnLog(n)
        self.f_log.float_layout(LOG_FLOATS)
        self.rows = self.f_log.float_rows(n)
        self.vcontact, self.prel, self.axes = np.zeros((n, 6)), np.zeros((n, 6)), np.zeros((n, 6))
        self.ctrl_fast = np.zeros(8)  # its torques are compared, the Python path's drive the simulation
        self.f_state = EstimatedState(0.0, np.zeros(robot.nq), np.zeros(robot.nv))  # what the kernels read
        robot.mj_to_pin(d.qpos, d.qvel, out=(self.f_state.q, self.f_state.v))
        buffers = StepLog(self.rows, self.vcontact, self.prel, self.axes)
        fast = FP.FastStep(robot, ctrl, course.terrain_map(), self.f_state, self.ctrl_fast, est, w,
                           st.wheel_centre_in_world.tolist(), buffers, flight)  # fmt: skip
        self.fast = fast
        self.meas = np.zeros((2, 3))

    def python_step(self, k):
        """The Python path's step k, as sim._simulate runs it (with or without flight handling)."""
        robot, ctrl, course, d = self.robot, self.ctrl, self.course, self.d
        q, v = robot.mj_to_pin(d.qpos, d.qvel, out=(self.st.q, self.st.v))
        c = self.centres
        slopes = (course.slope(c[0][0], c[0][1]), course.slope(c[1][0], c[1][1]))
        st = self.st = robot.state(q, v, slopes, with_nle=False, out=self.st)
        self.centres = st.wheel_centre_in_world.tolist()
        (c1x, c1y, _), (c2x, c2y, _) = st.contact_in_world.tolist()
        h1, h2 = course.height(c1x, c1y), course.height(c2x, c2y)
        est = self.est.update(st.wheel_centre_in_world, st.wheel_axis_in_world)
        contact = ContactState(self.w.update(est), tuple(self.est.clearance_m), self.w.landing)
        sees_contact = self.flight or ctrl.wbc is not None  # as sim._simulate
        tau, diag = ctrl.step(st, 0.5 * (h1 + h2), contact if sees_contact else None, wheel_ground_heights_m=(h1, h2))
        return tau, diag, slopes, est, contact

    def run(self, steps, check, before=None):
        """``steps`` lockstep steps, ``check(self, k, ...)`` after each; ``before(self, k)`` ahead of each."""
        m, d = self.m, self.d
        for k in range(steps):
            t = d.time
            if before is not None:
                before(self, k)
            qpos0, qvel0 = d.qpos.copy(), d.qvel.copy()  # the log's pose and rates, before mj_step
            mj_state = qpos0[3:15].tolist() + qvel0[6:14].tolist()
            tau, diag, slopes, est, contact = self.python_step(k)
            self.f_robot.mj_to_pin(d.qpos, d.qvel, out=(self.f_state.q, self.f_state.v))  # the ideal estimator
            self.fast.control(k, t)
            check(self, k, tau, diag, slopes, est, contact)
            d.ctrl[:] = tau
            mujoco.mj_step(m, d)
            truth, _ = _scan_contacts(m, d, self.wheel_geoms, self.meas, None)
            _log_python_row(self.log, k, t, self.st, diag, self.meas, slopes, est, truth, contact, qpos0, qvel0)
            # the runner's columns of the row: MuJoCo's pose and rates, the GRFs, the truth
            self.rows[k, FP.ROW_POSE : FP.ROW_POSE + 20] = mj_state
            self.fast.log_measured(k, self.meas, truth)
            if self.st.com_in_world[0] > self.course.length:
                return k + 1
        return steps


def _worst(errors: dict, name: str, fast, ref, scale: float = 1.0) -> None:
    fast, ref = np.asarray(fast, dtype=float).ravel(), np.asarray(ref, dtype=float).ravel()
    assert fast.shape == ref.shape, name
    e = float(np.max(np.abs(fast - ref) / (np.abs(ref) + scale)))
    errors[name] = max(errors.get(name, 0.0), e)


def _count_shaping(run, errors, counts, contact) -> None:
    """On a compiled step of a run with the friction-aware layer: the steps where its wrench was clipped
    (the shaped re-set's f_G,x differs from the re-set's) and where f*_G,x sits on a bound of its range;
    the range against the Python layer's (``last_bounds``, set by this step's Python contact task)."""
    b, layer = run.fast.back, run.ctrl.task_layer
    w1, w2 = contact.weights
    if layer is None:
        return
    if run.ctrl.wbc is None and not (contact.full or (w1 < 1.0) != (w2 < 1.0)):  # Controller._contact_task's steps
        return  # (the whole-body QP's task layer runs it on every step)
    counts["wrench_clipped"] = counts.get("wrench_clipped", 0) + int(b.wshaped[0] != b.wrench[0])
    lo, hi = float(b.fx_lo[0]), float(b.fx_hi[0])
    counts["fstar_clipped"] = counts.get("fstar_clipped", 0) + int(b.fstar[0] in (lo, hi))
    assert math.isfinite(lo) and math.isfinite(hi), (lo, hi)
    _worst(errors, "fGx range", (lo, hi), layer.last_bounds)


def _compare(errors, counts):
    def check(run, k, tau, diag, slopes, est, contact):
        st, ctrl = run.st, run.ctrl
        # the estimate, and the state the next step reads
        fs, es, ws = run.fast.fs, run.fast.fe, run.fast.fw  # the named records' fields (lwhr_qp.control.stages)
        _worst(errors, "clearance", es.clearance, contact.clearance_m)
        _worst(errors, "weights", ws.weights, contact.weights)
        _worst(errors, "estimate", es.in_contact, est)
        _worst(errors, "landing", ws.landing_left, run.w.landing_left_s)
        _worst(errors, "accel filter", run.fast.back.accel, ctrl._accel)
        _worst(errors, "previous v_x", run.fast.back.prev_vx, ctrl._prev_vx)
        _worst(errors, "centres", fs.prev_centre, st.wheel_centre_in_world)
        f_legs, legs = run.f_ctrl._airborne_legs.targets, ctrl._airborne_legs.targets  # the take-off places
        assert [x is None for x in f_legs] == [x is None for x in legs], k
        for a, b in zip(f_legs, legs):
            if b is not None:
                _worst(errors, "takeoff targets", a, b)
        counts["landing_steps"] = counts.get("landing_steps", 0) + (contact.landing > 0.0)
        counts["est_changes"] = counts.get("est_changes", 0) + (est != counts.get("last_est", est))
        counts["last_est"] = est
        counts["one_wheel_steps"] = counts.get("one_wheel_steps", 0) + (not all(est))
        counts["no_wheel_steps"] = counts.get("no_wheel_steps", 0) + (not any(est))
        counts["slope_steps"] = counts.get("slope_steps", 0) + (slopes[0] != 0.0 or slopes[1] != 0.0)
        counts["compiled_steps"] = counts.get("compiled_steps", 0) + 1
        counts["preview_steps"] = counts.get("preview_steps", 0) + (run.fast.back.shift_now != 0.0)
        counts["compiled_landing_steps"] = counts.get("compiled_landing_steps", 0) + (contact.landing > 0.0)
        one = min(contact.weights) < 1.0  # one wheel airborne or landing (the kernels' one-wheel step)
        counts["compiled_one_wheel_steps"] = counts.get("compiled_one_wheel_steps", 0) + one
        _worst(errors, "tau", run.fast.back.tau, tau)
        _worst(errors, "ctrl", run.ctrl_fast, tau)
        _worst(errors, "grf", run.fast.back.grf, diag.grf)
        _worst(errors, "phi", run.fast.back.phi, diag.phi)
        _worst(errors, "wrench_set", run.fast.back.wset, diag.wrench_set)
        _worst(errors, "wrench", run.fast.back.wshaped, diag.wrench)  # the distribution's (the layer's shaped)
        _worst(errors, "fGx_desired", run.fast.back.fstar, diag.fGx_desired)
        _count_shaping(run, errors, counts, contact)
        _worst(errors, "p_x_desired", run.fast.back.pxd, diag.p_x_desired)
        _worst(errors, "p_rel", run.fast.back.qloc, diag.p_rel)
        _worst(errors, "contacts", fs.contact, st.contact_in_world)
        _worst(errors, "normals", fs.normal, st.contact_normal_in_world)
        _worst(errors, "slopes", fs.slope, slopes)
        _worst(errors, "jacobians", fs.jac, st.jacobians)
        _worst(errors, "M", fs.M, st.M)
        _worst(errors, "q", run.fast.q, st.q)
        _worst(errors, "v", run.fast.v, st.v)
        v_contact = st.J_contact_material.reshape(6, -1) @ st.v  # the slip columns' input
        _worst(errors, "v_contact", run.vcontact[k], v_contact)
        _worst(errors, "p_rel row", run.prel[k], diag.p_rel)  # singular_margins' inputs
        _worst(errors, "axis row", run.axes[k], st.wheel_axis_in_world)
        res = ctrl.distributor.last
        strings = run.fast.strings  # (a lost-contact step's: the largest weight's solve's, the diagnostics')
        got = (strings["strategy"], strings["solver"], strings["status"])
        assert got == (diag.strategy, diag.solver, diag.status), k
        counts[diag.strategy] = counts.get(diag.strategy, 0) + 1
        # the force QP built in the kernel: QPBuilder's problem (both below 1: maybe a single-contact one's)
        if diag.strategy == "qp" and max(contact.weights) >= 1.0:
            pr = res.problem
            _worst(errors, "qp P", run.fast.Pm, pr.P)
            _worst(errors, "qp q", run.fast.qv, pr.q)
            _worst(errors, "qp G", run.fast.G, pr.G)

    return check


def _assert_agree(run, n, errors, counts, label, rtol=RTOL) -> None:
    """Every compared quantity within ``rtol``, and the log rows (but for the two times each path measures itself)."""
    RTOL = rtol  # noqa: N806
    worst = max(errors, key=errors.get)
    print(f"\n{label}: {n} steps, worst {worst} {errors[worst]:.1e}, {counts}")  # -s shows it
    bad = {k: v for k, v in errors.items() if not v <= RTOL}
    assert not bad, f"fast path differs from the Python path beyond {RTOL}: {bad}"
    ref = run.log._floats[:n]
    cols = [c for c in range(ref.shape[1]) if c not in TIMED]
    e = np.abs(run.rows[:n, cols] - ref[:, cols]) / (np.abs(ref[:, cols]) + 1.0)
    print(f"log rows: worst {float(e.max()):.1e} (row, column) {np.unravel_index(int(e.argmax()), e.shape)}")
    assert float(e.max()) <= RTOL, (float(e.max()), np.unravel_index(int(e.argmax()), e.shape))
    for name, rows in (("v_contact", run.vcontact), ("p_rel", run.prel), ("axes", run.axes)):
        assert np.any(rows[:n] != 0.0), name


# the whole-body QP's stated tolerance, RTOL's: the kernels' task layer and the Python one call the same
# stages, and the QP's solution moves with its data by up to its condition (measured: DAQP bit for bit,
# ProxSuite 3e-13 on the drop; tests/test_loop.py -k wbc -s)
RTOL_WBC = RTOL
DROP_SPAWN_M = 0.3  # the wbc drop's spawn height above the ground (m)


def _compare_wbc(errors, counts):
    """Per step of a wbc lockstep: the compiled step's task layer (the kernels) and its whole-body
    QP's solution, torques and log row against the Python path's ``Controller.step``."""

    def check(run, k, tau, diag, slopes, est, contact):
        _worst(errors, "weights", run.fast.fw.weights, contact.weights)
        _worst(errors, "clearance", run.fast.fe.clearance, contact.clearance_m)
        _worst(errors, "landing", run.fast.fw.landing_left, run.w.landing_left_s)
        _worst(errors, "accel filter", run.fast.back.accel, run.ctrl._accel)
        mine, ref = run.f_ctrl.wbc.last, run.ctrl.wbc.last
        _worst(errors, "tau", run.ctrl_fast, tau)
        _worst(errors, "v_dot", mine.v_dot, ref.v_dot)
        _worst(errors, "forces", mine.forces, ref.forces)
        assert mine.found == ref.found, k
        # the steps covered (every one compiled): a wheel below weight 1, no wheel down, a landing, and a landing
        # whose sink passes LANDING_SINK_M (Controller.step's support on f_G,z), by the Python side's numbers
        below = min(contact.weights) < 1.0
        sunk = run.ctrl._v.z_target[0] - run.st.com_in_world[2] - LANDING_SINK_M
        for name, seen in (("compiled_steps", True), ("below_one_steps", below), ("no_wheel_steps", not any(est)),
                           ("landing_steps", contact.landing > 0.0), ("landing_below_one_steps", below and
                           contact.landing > 0.0), ("sink_steps", contact.landing > 0.0 and sunk > 0.0)):  # fmt: skip
            counts[name] = counts.get(name, 0) + bool(seen)
        _count_shaping(run, errors, counts, contact)
        for name, a, b in (
            ("wrench", run.fast.back.wshaped, diag.wrench),
            ("wrench_set", run.fast.back.wset, diag.wrench_set),
            ("phi", run.fast.back.phi, diag.phi),
            ("fGx_desired", run.fast.back.fstar, diag.fGx_desired),
            ("p_x_desired", run.fast.back.pxd, diag.p_x_desired),
            ("grf row", run.rows[k, 16:22], diag.grf),
            ("M", run.fast.fs.M, run.st.M),
            ("jacobians", run.fast.fs.jac, run.st.jacobians),
        ):
            _worst(errors, name, a, b)
        strings = run.fast.strings
        assert (strings["strategy"], strings["solver"], strings["status"]) == (diag.strategy, diag.solver, diag.status)

    return check


@pytest.mark.parametrize("solver", ["daqp-native", "proxqp-native"])
def test_fast_wbc_step_equals_python_step(solver):
    """strategy wbc: the compiled step (the state assembly and the paper's task layer in the kernels,
    the whole-body QP on their outputs, its constraint rows compiled) against the Python path's
    Controller.step, step by step over the first panel and its drop (one wheel down, both airborne,
    the landings: every step compiled), within RTOL_WBC."""
    pytest.importorskip("daqp" if solver == "daqp-native" else "proxsuite")
    errors, counts = {}, {}
    run = Lockstep(load_course("paper"), "wbc", solver, flight=True)
    n = run.run(3000, _compare_wbc(errors, counts))
    assert n == 3000
    _assert_agree(run, n, errors, counts, f"paper wbc {solver}", rtol=RTOL_WBC)
    assert counts["compiled_steps"] == n, counts
    assert counts["below_one_steps"] > 10 and counts["landing_below_one_steps"] > 5, counts


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["daqp-native", "proxqp-native"])
def test_fast_wbc_step_equals_python_step_on_a_drop(solver):
    """strategy wbc spawned SPAWN above the flat course with spinning wheels: both wheels airborne, the
    touchdown with the weights ramping in and the landing window, where the CoM sinks past
    LANDING_SINK_M and Controller.step's landing support acts (the kernels' task layer, the back
    record's land_sink): every step compiled, against the Python path, within RTOL_WBC."""
    pytest.importorskip("daqp" if solver == "daqp-native" else "proxsuite")
    errors, counts = {}, {}
    run = Lockstep(load_course("flat"), "wbc", solver, flight=True, spawn_height_m=DROP_SPAWN_M,
                   wheel_speed_radps=20.0)  # fmt: skip
    n = run.run(800, _compare_wbc(errors, counts))
    assert n == 800
    _assert_agree(run, n, errors, counts, f"flat drop wbc {solver}", rtol=RTOL_WBC)
    assert counts["compiled_steps"] == n and counts["no_wheel_steps"] > 5, counts
    assert counts["landing_below_one_steps"] > 5 and counts["sink_steps"] > 5, counts


CASES = [  # course, friction (None: the course's), strategy, solver, steps
    ("paper", None, "closed-form", None, 4600),
    ("paper", 0.4, "auto", "proxqp-native", 2600),  # at friction 0.4 the closed form leaves the cones
    ("paper", None, "qp", "daqp-native", 2600),
    ("paper", None, "qp", "proxqp-native", 2600),
    ("slope", None, "closed-form", None, 3000),
]


@pytest.mark.slow
@pytest.mark.parametrize("course, friction, strategy, solver, steps", CASES)
def test_fast_step_equals_python_step(course, friction, strategy, solver, steps):
    if solver == "daqp-native":
        pytest.importorskip("daqp")
    errors, counts = {}, {}
    c = load_course(course)
    run = Lockstep(c if friction is None else c.with_friction(friction), strategy, solver)
    n = run.run(steps, _compare(errors, counts))
    assert n > 1000
    _assert_agree(run, n, errors, counts, f"{course} {strategy} {solver}")
    # the states covered: slopes on the paper and slope courses, and on the paper course the
    # one-wheel panels' drops, where the estimate loses and regains a wheel
    assert counts["slope_steps"] > 100, counts
    if course == "paper":
        assert counts["est_changes"] >= 2 and counts["one_wheel_steps"] > 10, counts
    if strategy != "closed-form":
        assert counts.get("qp", 0) > 100, counts
    if strategy == "auto":  # and the switch both ways
        assert counts.get("closed-form", 0) > 100, counts


FLIGHT_CASES = [  # the default loop (flight handling) on the paper course: strategy, solver, steps
    ("closed-form", None, 4600),
    ("qp", "proxqp-native", 4600),
    ("auto", "proxqp-native", 4600),
]


@pytest.mark.slow
@pytest.mark.parametrize("strategy, solver, steps", FLIGHT_CASES)
def test_fast_step_equals_python_step_with_flight_handling(strategy, solver, steps):
    """The default loop: the kernel's two-contact steps (with the drop preview's lean and shift), its
    one-wheel steps (one wheel airborne or landing, the other down: stages.flight.one_wheel) and its
    lost-contact steps (both wheels below weight 1: stages.compose.actuate_lost_contact, a QP strategy's
    two- and single-contact solves in Python), in the same run."""
    errors, counts = {}, {}
    run = Lockstep(load_course("paper"), strategy, solver, flight=True)
    n = run.run(steps, _compare(errors, counts))
    assert n > 2000
    _assert_agree(run, n, errors, counts, f"paper {strategy} {solver} flight handling")
    # every step compiled, the drop with both wheels airborne too (a QP strategy's solves in Python)
    assert counts["compiled_steps"] == n, counts
    assert counts["est_changes"] >= 2 and counts["one_wheel_steps"] > 10, counts  # ... over the drops,
    assert counts["landing_steps"] > 50 and counts["preview_steps"] > 50, counts  # landings and previews
    assert counts["compiled_landing_steps"] > 50, counts  # the landing support at weights 1 in the kernel
    if n > 4000:  # the one-wheel panel and its landings (measured: 352 of 4362 steps, closed form)
        assert counts["compiled_one_wheel_steps"] > 200, counts


@pytest.mark.slow
@pytest.mark.parametrize("strategy, solver", [("closed-form", None), ("qp", "proxqp-native")])
def test_fast_step_equals_python_step_at_a_heading(strategy, solver):
    """The paper's task layer at heading 0.3 rad (R_L = Rz(0.3): the robot turns towards it), which the
    compiled step takes too, against the Python path in lockstep."""
    errors, counts = {}, {}
    run = Lockstep(load_course("paper"), strategy, solver, heading_rad=0.3)
    assert FP.eligible(True, run.f_ctrl)
    n = run.run(1500, _compare(errors, counts))
    assert n == 1500
    _assert_agree(run, n, errors, counts, f"paper {strategy} heading 0.3")
    assert counts["compiled_steps"] == 1500, counts
    assert abs(run.fast.back.phi[2]) < 0.25  # turned towards the heading (yaw error below its 0.3 rad start)


@pytest.mark.slow
def test_fast_step_equals_python_step_with_the_drop_preview_at_a_heading():
    """The default loop (flight handling, the drop preview) at heading 0.3 rad: the preview's look-ahead along
    the heading is the front stages' drop-ahead test on both paths, so the compiled step takes it too."""
    errors, counts = {}, {}
    run = Lockstep(load_course("paper"), "closed-form", flight=True, heading_rad=0.3)
    assert FP.eligible(True, run.f_ctrl) and run.f_ctrl.drop_preview.heading_rad == 0.3
    n = run.run(4000, _compare(errors, counts))
    assert n == 4000
    _assert_agree(run, n, errors, counts, "paper flight heading 0.3")
    assert counts["preview_steps"] > 50, counts  # measured: 130
    # the one-wheel panel's steps, compiled too (measured: all 4000 steps compiled, 156 of them one-wheel)
    assert counts["compiled_one_wheel_steps"] > 100 and counts["compiled_steps"] == 4000, counts


# the decoupling study's extra force on (32)'s f_p (N, world, [f_p1; f_p2]), set within the run at step OFFSET_ON
# and cleared at OFFSET_OFF (Controller.position_task_offset_n: the back record's fp_offset follows it)
OFFSET_N = np.array([15.0, 0.0, 0.0, -10.0, 5.0, 0.0])
OFFSET_ON, OFFSET_OFF = 300, 2700


def _offset_window(run, k):
    for ctrl in (run.ctrl, run.f_ctrl):
        ctrl.position_task_offset_n = OFFSET_N.copy() if OFFSET_ON <= k < OFFSET_OFF else None


@pytest.mark.slow
@pytest.mark.parametrize("strategy, solver, steps", [("closed-form", None, 3000), ("wbc", "daqp-native", 1200)])
def test_fast_step_equals_python_step_with_a_position_task_offset(strategy, solver, steps):
    """Controller.position_task_offset_n set on both controllers after construction (from step OFFSET_ON to
    OFFSET_OFF): the compiled step against the Python path in lockstep on the paper course (the default loop:
    the two-contact, one-wheel and lost-contact steps; wbc: its references' f_p), within RTOL; against the same
    run without the offset the torques are bit for bit the same before OFFSET_ON and differ at it."""
    if solver == "daqp-native":
        pytest.importorskip("daqp")
    errors, counts, taus = {}, {}, {}
    compare = _compare_wbc if strategy == "wbc" else _compare

    def keep(check, name):
        def kept(run, k, tau, *rest):
            check(run, k, tau, *rest)
            taus.setdefault(name, []).append(run.ctrl_fast.copy())

        return kept

    run = Lockstep(load_course("paper"), strategy, solver, flight=True)
    assert FP.eligible(True, run.f_ctrl)
    n = run.run(steps, keep(compare(errors, counts), "offset"), before=_offset_window)
    assert n == steps
    _assert_agree(run, n, errors, counts, f"paper {strategy} position-task offset")
    assert counts["compiled_steps"] == n, counts
    if strategy == "closed-form":  # the offset's window holds the one-wheel and both-airborne steps too
        assert counts["one_wheel_steps"] > 10 and counts["no_wheel_steps"] > 5, counts
    plain = Lockstep(load_course("paper"), strategy, solver, flight=True)
    plain.run(OFFSET_ON + 1, keep(compare({}, {}), "plain"))
    with_offset, without = np.array(taus["offset"][: OFFSET_ON + 1]), np.array(taus["plain"])
    assert np.array_equal(with_offset[:OFFSET_ON], without[:OFFSET_ON])
    assert np.abs(with_offset[OFFSET_ON] - without[OFFSET_ON]).max() > 1.0  # N m: the offset's torques


def _count_formulation(check):
    """``check``, and per step: with torque-limit rows, whether the closed form exceeds a limit and whether
    a limit binds on the compiled step's QP answer (its ``T x`` within 1e-6 N m of it); with ``f_G,x``
    free, whether the QP's ``f_1x + f_2x`` leaves the re-set's ``f_G,x`` (18) by more than 1 N."""

    def counted(run, k, tau, diag, slopes, est, contact):
        check(run, k, tau, diag, slopes, est, contact)
        b, counts = run.fast.back, run.counts
        T, lim = b.tmap, b.tau_max
        counts["closed_form_beyond"] = counts.get("closed_form_beyond", 0) + bool(np.any(np.abs(T @ b.fclosed) > lim))
        if diag.strategy == "qp" and max(contact.weights) >= 1.0:
            counts["qp_binding"] = counts.get("qp_binding", 0) + bool(np.any(np.abs(T @ b.grf) > lim - 1e-6))
            freed = abs(b.grf[0] + b.grf[3] - b.wrench[0]) > 1.0
            counts["fx_freed"] = counts.get("fx_freed", 0) + bool(freed)

    return counted


FORMULATION_CASES = [("torque_limited", "qp", 4600), ("torque_limited", "auto", 4600), ("free_fx", "qp", 4600),
                     ("free_fx", "auto", 4600)]  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("formulation, strategy, steps", FORMULATION_CASES)
def test_fast_step_equals_python_step_with_a_formulation(formulation, strategy, steps):
    """The default loop on the paper course with the force QP's torque-limit rows (``torque_limited``: the map
    ``tau = T f`` of eq. (22) in the kernels, stages.distribution.torque_map; auto's switch tests it too) or
    ``f_G,x`` free (``free_fx``: ``x = [f; lambda]`` with its equalities, stages.distribution.free_fx_cost)
    against the Python path in lockstep, DAQP, within RTOL, every step compiled."""
    pytest.importorskip("daqp")
    errors, counts = {}, {}
    run = Lockstep(load_course("paper"), strategy, "daqp-native", flight=True, formulation=formulation)
    run.counts = counts
    assert FP.eligible(True, run.f_ctrl)
    n = run.run(steps, _count_formulation(_compare(errors, counts)))
    assert n > 2000
    _assert_agree(run, n, errors, counts, f"paper {strategy} {formulation}")
    assert counts["compiled_steps"] == n and counts.get("qp", 0) > 50, counts  # (measured: auto free_fx 66)
    assert counts["one_wheel_steps"] > 10 and counts["no_wheel_steps"] > 5, counts
    if formulation == "torque_limited":  # the limits bind (measured: 53 QP steps)
        assert counts["qp_binding"] > 10 and counts["closed_form_beyond"] > 10, counts
    else:  # the QP moves f_G,x off the re-set's (measured: auto 61 steps)
        assert counts["fx_freed"] > 40, counts


DROP_CASES = [("closed-form", None), ("qp", "proxqp-native"), ("auto", "proxqp-native")]


@pytest.mark.slow
@pytest.mark.parametrize("strategy, solver", DROP_CASES)
def test_fast_step_equals_python_step_on_a_drop(strategy, solver):
    """Spawned 5 cm above the flat course with spinning wheels: both wheels airborne, then the
    landing ramp, then the two-contact steps, all compiled (stages.compose.actuate_lost_contact),
    against the Python path."""
    errors, counts = {}, {}
    run = Lockstep(load_course("flat"), strategy, solver, flight=True, spawn_height_m=0.05,
                   wheel_speed_radps=20.0)  # fmt: skip
    n = run.run(800, _compare(errors, counts))
    assert n == 800
    _assert_agree(run, n, errors, counts, f"flat drop {strategy}")
    assert counts["no_wheel_steps"] > 5 and counts["landing_steps"] > 50, counts
    assert counts["compiled_steps"] == 800, counts  # the drop compiled too
    assert counts["compiled_landing_steps"] > 50 and counts["none"] > 5, counts  # (measured: 290 and 66)


FRICTION_AWARE_CASES = [  # the default loop on the paper course at mu = 0.35, the friction-aware layer
    ("closed-form", None, 4600),
    ("qp", "daqp-native", 4600),
    ("wbc", "daqp-native", 4600),
]


@pytest.mark.slow
@pytest.mark.parametrize("strategy, solver, steps", FRICTION_AWARE_CASES)
def test_fast_step_equals_python_step_with_the_friction_aware_layer(strategy, solver, steps):
    """task_layer="friction-aware" at mu = 0.35, where its caps bind: the kernels' shaping
    (stages.shaping, through stages.compose) against the Python path's FrictionAwareTaskLayer, step by
    step over the paper course's ramps, one-wheel panels and drops; the shaping clipped the wrench and
    f*_G,x on some compiled steps, and the kernels' range of f*_G,x is the Python layer's."""
    pytest.importorskip("daqp")
    errors, counts = {}, {}
    run = Lockstep(load_course("paper").with_friction(0.35), strategy, solver, flight=True,
                   task_layer="friction-aware")  # fmt: skip
    assert FP.eligible(True, run.f_ctrl)
    n = run.run(steps, (_compare_wbc if strategy == "wbc" else _compare)(errors, counts))
    assert n > 2000
    _assert_agree(run, n, errors, counts, f"paper mu 0.35 friction-aware {strategy}")
    assert counts["wrench_clipped"] > 50 and counts["fstar_clipped"] > 50, counts  # not vacuous
    if strategy != "wbc":  # every step compiled (wbc: a wheel below weight 1 is Controller.step's)
        assert counts["compiled_steps"] == n and "python_steps" not in counts, counts


def test_only_the_shipped_friction_aware_layer_is_compiled():
    """The compiled step runs the shipped FrictionAwareTaskLayer (its stages); a subclass or a TaskShaper of
    one's own takes the Python path; the layer must read the loop's own map."""
    run = Lockstep(load_course("paper"), "closed-form", task_layer="friction-aware")
    ctrl = run.f_ctrl
    assert isinstance(ctrl.task_layer, FrictionAwareTaskLayer) and FP.eligible(True, ctrl)
    with pytest.raises(InvalidInputError, match="terrain map"):
        run.fast.use_map(TerrainMap.none(), None)  # the layer still holds the course's map

    class Gentler(FrictionAwareTaskLayer):  # a variant: its methods may differ from the stages
        pass

    class Passthrough:  # a TaskShaper of one's own
        name = "passthrough"

        def shape_wrench(self, st, wrench_set, wrench, mu):
            return wrench

        def shape_forward_command(self, st, f_star, mu):
            return f_star

        def height_rate(self, st):
            return 0.0

    for layer in (Gentler(terrain=ctrl.task_layer.terrain), Passthrough()):
        ctrl.task_layer = layer
        assert not FP.eligible(True, ctrl), layer


def test_log_layout_matches_the_kernel():
    """The kernel writes the log row by fixed offsets: they are sim.LOG_FLOATS' columns."""
    cols, c = {}, 0
    for name, shape in LOG_FLOATS:
        cols[name] = c
        c += int(np.prod(shape, dtype=int))
    assert c == 68
    expected = {"t_s": 0, "com": 1, "com_v": 4, "phi": 7, "fGx_desired_n": 10, "fGx_command_n": 11,
                "p_x_desired": 12, "p_x": 14, "grf_cmd": 16, "grf_meas": 22, "tau": 28, "theta_g": 36,
                "solve_time_us": 38, "step_time_us": 39, "contact_est": 40, "contact_true": 42,
                "clearance": 44, "contact_weight": 46, "mj_pose": FP.ROW_POSE, "mj_rates": FP.ROW_RATES}  # fmt: skip
    assert cols == expected and (FP.ROW_POSE, FP.ROW_RATES) == (48, 60)


def _step_count(monkeypatch):
    calls = {"fast": 0}
    control = FP.FastStep.control

    def counted(self, k, t):
        calls["fast"] += 1
        return control(self, k, t)

    monkeypatch.setattr(FP.FastStep, "control", counted)
    return calls


@pytest.mark.parametrize(
    "options, fast",
    [
        ({"strategy": "closed-form"}, True),
        ({"strategy": "qp", "solver": "daqp-native"}, True),
        ({"strategy": "qp", "solver": "proxqp-native"}, True),
        ({"strategy": "auto"}, True),
        ({"strategy": "closed-form", "fast_path": False}, False),
        ({"strategy": "closed-form", "flight_handling": False}, True),  # the two-contact loop too
        ({"strategy": "closed-form", "task_layer": "friction-aware"}, True),  # the shipped layer compiled
        ({"strategy": "qp", "formulation": "torque_limited"}, True),
        ({"strategy": "auto", "formulation": "torque_limited"}, True),
        ({"strategy": "qp", "formulation": "free_fx"}, True),
        ({"strategy": "closed-form", "formulation": "free_fx"}, True),
        ({"strategy": "wbc"}, True),  # the kernels' state and task layer, the whole-body QP on them
        ({"strategy": "wbc", "solver": "proxqp-native"}, True),
        ({"strategy": "wbc", "fast_path": False}, False),
        ({"strategy": "wbc", "record_distribution": True}, False),  # the compare study's recording
        ({"strategy": "wbc", "task_layer": "friction-aware"}, True),
    ],
)
def test_dispatch(monkeypatch, options, fast):
    """The default loop for closed form, qp, auto and wbc takes the compiled step; the rest the Python path."""
    if options.get("solver") == "daqp-native":
        pytest.importorskip("daqp")
    calls = _step_count(monkeypatch)
    r = simulate(RunConfig(load_course("flat"), duration_s=0.02, **options))
    n = len(r.log["t_s"])
    assert n == 20
    assert calls["fast"] == (n if fast else 0)


def test_fast_and_python_runs_agree_on_a_short_run():
    """Two whole runs (1 s, paper course, closed form): the same log to 1e-9 and the same strings."""
    course = load_course("paper")
    a = simulate(RunConfig(course, duration_s=1.0))
    b = simulate(RunConfig(course, duration_s=1.0, fast_path=False))
    for c, col in b.log.items():
        if c in ("solve_time_us", "step_time_us"):
            continue
        if col.dtype.kind == "f":  # NaN where both have none (the ideal estimator's contact estimate)
            assert np.array_equal(np.isnan(a.log[c]), np.isnan(col)), c
            e = np.abs(a.log[c] - col) / (np.abs(col) + 1.0)
            assert float(np.nanmax(e, initial=0.0)) <= 1e-9, c
        else:
            assert np.array_equal(a.log[c], col), c
    assert math.isclose(a.metrics["grf_tracking_rmse_n"], b.metrics["grf_tracking_rmse_n"], rel_tol=1e-9)


def test_plot_envelope_keeps_every_buckets_extremes():
    """plots.envelope: long lines become each bucket's min and max, in time order; short ones are untouched."""
    from lwhr_qp.plots import envelope

    rng = np.random.default_rng(3)
    t = np.arange(60001) * 1e-3
    y = np.cumsum(rng.normal(size=t.size))
    te, ye = envelope(t, y, max_points=8000)
    assert te.size <= 8000 and np.all(np.diff(te) >= 0)
    width = -(-t.size // 4000)  # the buckets, from the definition
    for b in range(0, t.size, width):
        seg = y[b : b + width]
        inside = (te >= t[b]) & (te <= t[min(b + width, t.size) - 1])
        assert seg.min() in ye[inside] and seg.max() in ye[inside]
    assert ye.max() == y.max() and ye.min() == y.min()
    short_t, short_y = envelope(t[:5000], y[:5000], max_points=8000)
    assert np.array_equal(short_y, y[:5000]) and short_t.size == 5000


def test_qp_answer_checks_the_residual_and_falls_back_to_the_projected_closed_form():
    """stages.distribution.qp_answer: a feasible x is taken; a failed or infeasible one gives the closed
    form projected into the cones, as distribution.project_into_cones computes it on qp._frames' terrain frames."""
    from lwhr_qp.control.distribution import project_into_cones
    from lwhr_qp.control.distribution.qp import _frames

    course = load_course("paper").with_friction(0.3)
    run = Lockstep(course, "auto", "proxqp-native")

    class Found(Exception):
        pass

    def stop_at_qp(run, *_):  # the first state of the run where the closed form leaves a cone
        if run.fast.strings["strategy"] == "qp":
            raise Found

    with pytest.raises(Found):
        run.run(3000, stop_at_qp)
    fast = run.fast
    p, n = fast.back.prel.copy(), fast.fs.normal.reshape(-1).copy()
    frames = _frames(p[:3], p[3:], n[:3], n[3:])
    np.testing.assert_allclose(fast.back.frames, np.array(frames), rtol=0, atol=1e-15)
    F = run.ctrl.distributor.formulation
    closed = fast.back.fclosed.copy()
    expected = project_into_cones(closed, frames, course.friction, F.facets, F.f_min, F.f_max)
    assert np.abs(expected - closed).max() > 1.0  # at friction 0.3 the closed form is outside a cone here
    for x, found in ((np.full(6, np.nan), False), (closed + 1e3, True), (closed, False)):
        res = fast.bk.copy()
        assert SC.answer(res, fast.G, fast.h, x, found, fast.dirs) == 0
        np.testing.assert_allclose(BR.views(res).grf, expected, rtol=1e-13, atol=1e-12)
    # a point inside every cone and bound is taken as it is, with its residual G x - h <= 0
    inside = expected.copy()
    res = fast.bk.copy()
    assert SC.answer(res, fast.G, fast.h, inside, True, fast.dirs) == 1
    assert np.array_equal(BR.views(res).grf, inside)
    resid = BR.views(res).resid[0]
    assert resid == pytest.approx(max(0.0, float((fast.G @ inside - fast.h).max())), abs=1e-12)


@pytest.mark.slow
def test_default_loop_metrics_equal_the_python_paths_on_the_paper_course():
    """The whole paper course in the default loop (flight handling, closed form): the compiled
    run against the Python path's, at the reference tolerance (lwhr_qp.reference), and the same
    flight events (airborne time per wheel, counted from MuJoCo's truth).  With the default gains,
    ``tuned``: there the closed form's commanded friction ratio peaks at 22.6 on a step of almost no
    normal load, where the two paths differ by 0.26 %, inside the ratio's own tolerance
    (``lwhr_qp.reference.friction_ratio_condition``; docs/design/001-gains-from-the-scan.md)."""
    from lwhr_qp.reference import compare_run_within_tolerance, reference_record

    course = load_course("paper")
    fast = simulate(RunConfig(course, duration_s=12.0))
    python = simulate(RunConfig(course, duration_s=12.0, fast_path=False))
    assert fast.metrics["completed"] and fast.metrics["flight_handling"] and fast.metrics["gains"] == "tuned"
    assert python.metrics["max_friction_ratio"] > 10.0  # the near-zero-load step this run is here for
    assert compare_run_within_tolerance(reference_record(python), fast) == []
    for wheel, t in python.metrics["airborne_time_s"].items():
        assert t > 0.05 and math.isclose(fast.metrics["airborne_time_s"][wheel], t, abs_tol=2e-3), wheel


def _frames_from_geometry(slopes=(0.25, 0.10)):
    """Terrain frames (t, s, n) per wheel, written from the slopes and an axle line: n = (-sin th, 0,
    cos th), t = u x n (u along the axle, from contact 1 to contact 2), s = n x t."""
    p1, p2 = np.array([0.03, 0.26, -0.47]), np.array([-0.02, -0.24, -0.41])
    u = (p2 - p1) / np.linalg.norm(p2 - p1)
    frames = []
    for th in slopes:  # by default wheel 1 on a 14 deg ramp, wheel 2 on a 6 deg one
        n = np.array([-math.sin(th), 0.0, math.cos(th)])
        t = np.cross(u, n) / np.linalg.norm(np.cross(u, n))
        frames.append((t, np.cross(n, t), n))
    return frames


def test_auto_switch_checks_both_normal_force_bounds_and_the_pyramid():
    """stages.distribution.inside (auto's switch to the QP): True only where each wheel's force lies in
    the 4-facet pyramid |f.t| + |f.s| <= mu f.n and f_min <= f.n <= f_max, the bounds of the formulation
    file; frames from the geometry."""
    from pathlib import Path

    import tomllib

    toml = (Path(__file__).parent.parent / "formulations" / "wrench_tracking.toml").read_text()
    bounds = tomllib.loads(toml)["friction"]
    course = load_course("paper")
    run = Lockstep(course, "auto", "proxqp-native")
    fast, mu = run.fast, course.friction
    f_min, f_max = float(bounds["f_min"]), float(bounds["f_max"])
    frames = _frames_from_geometry()
    fr = np.array(frames)
    # (n, t, s) components of wheel 1 (wheel 2 stays at a safe (200, 10, -10) N); the expected answer by hand
    cases = [((250.0, 60.0, -40.0), True), ((1.2 * f_max, 0.0, 0.0), False), ((0.9 * f_max, 0.0, 0.0), True),
             ((200.0, 0.8 * mu * 200.0, 0.3 * mu * 200.0), False), ((200.0, 0.5 * mu * 200.0, -0.4 * mu * 200.0), True),
             ((f_min - 20.0, 0.0, 0.0), False)]  # fmt: skip
    for (cn, ct, cs), inside in cases:
        forces = [(cn, ct, cs), (200.0, 10.0, -10.0)]
        by_hand = all(abs(b) + abs(c) <= mu * a and f_min <= a <= f_max for a, b, c in forces)
        assert by_hand == inside
        f = np.concatenate([a * f[2] + b * f[0] + c * f[1] for (a, b, c), f in zip(forces, frames)])
        b = fast.back
        got = SD.inside(f, fr, fast.dirs, b.cone[0], b.f_min[0], b.f_max[0])
        assert bool(got) == inside, (cn, ct, cs)


def test_qp_answer_fallback_clamps_the_normal_force_to_both_bounds():
    """qp_answer's fallback on a failed solve: each wheel's normal force clamped into [f_min, f_max]
    of the formulation file, the tangential part scaled onto the 4-facet pyramid |f.t| + |f.s| <=
    mu (1 - CONE_SHRINK) f.n, in terrain frames written here from the slopes and the axle line."""
    from pathlib import Path

    import tomllib

    from lwhr_qp.control.distribution.qp import CONE_SHRINK

    toml = (Path(__file__).parent.parent / "formulations" / "wrench_tracking.toml").read_text()
    bounds = tomllib.loads(toml)["friction"]  # the default formulation's cone and bounds
    course = load_course("paper")
    run = Lockstep(course, "qp", "proxqp-native")  # the shipped par and facet directions, before any step
    fast, mu = run.fast, course.friction
    f_min, f_max = float(bounds["f_min"]), float(bounds["f_max"])
    assert bounds["facets"] == 4 and (fast.back.f_min[0], fast.back.f_max[0]) == (f_min, f_max)
    frames = _frames_from_geometry()
    res = fast.bk.copy()
    b = BR.views(res)
    b.frames[:] = np.array(frames)
    # wheel 1: 3 f_max into the ground and far outside its cone; wheel 2: pulled off the ground (below f_min)
    comps = ((3.0 * f_max, 0.9 * f_max, -0.7 * f_max), (f_min - 40.0, 5.0, -3.0))  # (n, t, s) components
    closed = np.concatenate([cn * fr[2] + ct * fr[0] + cs * fr[1] for (cn, ct, cs), fr in zip(comps, frames)])
    b.fclosed[:] = closed
    G, h = np.zeros((1, 6)), np.zeros(1)
    assert SC.answer(res, G, h, np.full(6, np.nan), False, fast.dirs) == 0
    got = b.grf
    for i, ((cn, ct, cs), (t, s, n)) in enumerate(zip(comps, frames)):
        fn = min(max(cn, f_min), f_max)
        scale = min(1.0, mu * (1.0 - CONE_SHRINK) * fn / (abs(ct) + abs(cs))) if fn > 0 else 0.0
        expected = fn * n + scale * (ct * t + cs * s)
        np.testing.assert_allclose(got[3 * i : 3 * i + 3], expected, rtol=0, atol=1e-9 * f_max)
    assert float(frames[0][2] @ got[:3]) == pytest.approx(f_max, abs=1e-9)  # the upper bound ...
    assert float(frames[1][2] @ got[3:]) == pytest.approx(f_min, abs=1e-9)  # ... and the lower one
    t1, s1, _ = frames[0]
    assert abs(t1 @ got[:3]) + abs(s1 @ got[:3]) == pytest.approx(mu * (1 - CONE_SHRINK) * f_max, rel=1e-12)
