"""The control step's stages (lwhr_qp.control.stages), compiled and run as Python.

The front stages (lwhr_qp.control.stages: terrain, state, contact), compiled against the same
functions run as Python, on states recorded from closed-loop runs; and the drop-ahead test at any heading.

The compiled and the uncompiled composition (bridge, Pinocchio, state assembly, contact estimate,
landing weights) each carry their own records from step to step over the same recorded
``(qpos, qvel)`` sequence; every field of every record, ``q``, ``v`` and the return codes must agree
to 1e-10 of ``|python| + 1``.  The runs cover the paper course (its both-wheel and one-wheel panels
and their drops) and a drop onto flat ground from 5 cm with spinning wheels.

The back half of the control step: the composition compiled and the same
functions run as Python agree on recorded states of the paper course.

``compose.distribute`` (the task layer (29)-(31), the drop preview, (18), (19)-(21), the terrain frames,
the cone test and the force QP's rows), ``distribution.qp_answer`` (the QP's answer or the projected
fallback), ``compose.actuate`` (Sec. IV-B, (23), (32), (22), (26)-(27)) and ``logrow.write_row`` run on
the same sequence of recorded states (so the forward command's filter state carries over), once
compiled and once inside ``jit.uncompiled()``; every output field, the QP's arrays and the log row must
agree to 1e-10 relative, at heading 0 and at a nonzero heading, for the closed form, the QP and auto.
"""

import contextlib
import math

import numpy as np
import pinocchio as pin
import pytest

from lwhr_qp.control.contact_state import COARSE_CS, FINE_CS
from lwhr_qp.control.drop_preview import AHEAD_M, DROP_M, SAMPLE_M, drop_ahead
from lwhr_qp.control.model import LwhrModel
from lwhr_qp.control.stages import back_record as BR
from lwhr_qp.control.stages import compose as SC
from lwhr_qp.control.stages import contact as C
from lwhr_qp.control.stages import distribution as SD
from lwhr_qp.control.stages import jit
from lwhr_qp.control.stages import logrow as LR
from lwhr_qp.control.stages import maps as SM
from lwhr_qp.control.stages import state as S
from lwhr_qp.control.stages import terrain as T
from lwhr_qp.control.terrain_map import TerrainMap
from lwhr_qp.plant.mujoco_robot import MujocoRobot
from lwhr_qp.sim import RunConfig, simulate
from lwhr_qp.terrain import load_course
from tests import flight_oracle as FO

pytestmark = pytest.mark.skipif(not jit.numba_available(), reason="numba is not installed")
RTOL = 1e-10


def _recorded(monkeypatch, cfg):
    """The ``(qpos, qvel)`` the robot's ideal sensors gave at every control period of ``cfg``'s run."""
    seen, sense = [], MujocoRobot.sense

    def spy(self):
        meas = sense(self)
        seen.append((meas.qpos.copy(), meas.qvel.copy()))
        return meas

    monkeypatch.setattr(MujocoRobot, "sense", spy)
    simulate(cfg)
    monkeypatch.undo()
    assert seen
    return seen


class Front:
    """One composition of the front stages with its own records (the loop's order); ``python``: the
    stages run as Python, on the records' ``np.recarray`` views."""

    def __init__(self, robot, spans, python=False, sensed=False):
        self.robot, self.spans = robot, spans
        self.st = robot._new_state()
        view = (lambda a: a.view(np.recarray)) if python else (lambda a: a)
        self.ss, self.es, self.ws = view(self.st._rec), view(jit.record(C.ESTIMATE)), view(jit.record(C.WEIGHTS))
        self.fs, e, w = jit.fields(self.ss), jit.fields(self.es), jit.fields(self.ws)
        e.on[0], e.off[0], e.radius[0], e.half_width[0] = 1e-3, 2.5e-3, robot.robot.R, robot.robot.W_w / 2.0
        w.dt[0], w.ramp[0], w.landing_s[0], w.weights[:], w.was[:] = 1e-3, 0.01, 0.3, 1.0, 1.0
        if sensed:  # no map: the ground sensed from the wheels (ContactEstimator's settings)
            e.sensed[0], e.tan_up[0], e.tan_down[0], e.follow[0] = 1.0, 0.7, 0.09, 5e-5
            e.sample[0], e.window[0], e.tan_max_slope[0], e.tan_min_slope[0], e.memory[0] = 0.01, 0.03, 0.7, 0.0, 1.0
            e.still_steps[0] = 30.0
        self.in_contact = e.in_contact

    def step(self, qpos, qvel):
        r, st = self.robot, self.st
        S.bridge(qpos, qvel, st.q, st.v, r._bridge_idx)
        pin.forwardKinematics(r.model, r.data, st.q, st.v)
        pin.computeJointJacobians(r.model, r.data)
        pin.crba(r.model, r.data, st.q)
        pin.centerOfMass(r.model, r.data, pin.VELOCITY, False)
        pin.jacobianCenterOfMass(r.model, r.data, False)
        code = S.assemble(self.ss, self.es, self.spans, r._M, r._J, r._Jcom, r._com0, r._vcom0, r._oMb_R, r._wheel_t[0],
                          r._wheel_R[0], r._wheel_t[1], r._wheel_R[1], st.v)  # fmt: skip
        if code == 0:
            code = C.estimate(self.es, self.spans, self.fs.centre, self.fs.axis, COARSE_CS, FINE_CS)
        C.landing_weights(self.ws, self.in_contact)
        return code, C.landing(self.ws)

    def outputs(self):
        out = {"q": self.st.q.copy(), "v": self.st.v.copy()}
        for name, rec in (("state", self.ss), ("estimate", self.es), ("weights", self.ws)):
            for field in rec.dtype.names:
                out[f"{name}.{field}"] = np.array(rec[field][0], dtype=float)
        return out


def _agree(states, spans, every=1, start=0, sensed=False):
    robot = LwhrModel()
    jit.ensure()
    compiled = Front(robot, spans, sensed=sensed)
    with jit.uncompiled():
        python = Front(robot, spans, python=True, sensed=sensed)
        assert not hasattr(S.assemble, "py_func") and not hasattr(T.clearance, "py_func")  # Python functions
    assert hasattr(S.assemble, "py_func") and hasattr(C.estimate, "py_func")  # numba's dispatchers
    worst, counts = {}, {"airborne": 0, "landing": 0, "off_level": 0, "one_wheel_panel": 0}
    for qpos, qvel in states[start::every]:
        got = compiled.step(qpos, qvel)
        with jit.uncompiled():
            ref = python.step(qpos, qvel)
        assert got[0] == ref[0] == 0
        assert abs(got[1] - ref[1]) <= RTOL * (abs(ref[1]) + 1.0)
        a, b = compiled.outputs(), python.outputs()
        for key, x in b.items():
            worst[key] = max(worst.get(key, 0.0), float(np.max(np.abs(a[key] - x) / (np.abs(x) + 1.0))))
        counts["airborne"] += not all(python.in_contact)
        counts["landing"] += ref[1] > 0.0
        c = python.fs.centre
        level = [T.level(spans, x - 0.2, x + 0.2, y - 0.2, y + 0.2) for x, y, _ in c]
        counts["off_level"] += not all(level)
        counts["one_wheel_panel"] += level[0] != level[1]
    bad = {k: v for k, v in worst.items() if not v <= RTOL}
    assert not bad, bad
    assert len(worst) > 20  # every field of the three records, q and v
    return counts


def test_front_stages_compiled_equal_python_on_the_paper_course(monkeypatch):
    course = load_course("paper")
    states = _recorded(monkeypatch, RunConfig(course, strategy="closed-form", duration_s=2.8))
    # from 1.75 s: the first panel (both wheels, x = 2 m at 1.85 s), its drop, the second (one wheel, x = 4 m at 2.5 s)
    counts = _agree(states, course.terrain_map().spans, every=3, start=1750)
    assert counts["airborne"] > 5 and counts["landing"] > 20 and counts["off_level"] > 50, counts
    assert counts["one_wheel_panel"] > 20, counts
    # without a map (the sensed ground, lwhr_qp.control.stages.ground) on the same states: the drop reads airborne
    counts = _agree(states, TerrainMap.none().spans, every=3, start=1750, sensed=True)
    assert counts["airborne"] > 5 and counts["landing"] > 20, counts


def test_front_stages_compiled_equal_python_on_a_drop(monkeypatch):
    course = load_course("flat")
    cfg = RunConfig(course, strategy="closed-form", duration_s=0.4, spawn_height_m=0.05,
                    initial_wheel_speed_radps=20.0)  # fmt: skip
    counts = _agree(_recorded(monkeypatch, cfg), course.terrain_map().spans)
    assert counts["airborne"] > 5 and counts["landing"] > 100, counts


@pytest.mark.parametrize("heading, drops", [(0.0, True), (0.6, True), (math.pi / 2, True), (math.pi, False),
                                            (-2.4, True)])  # fmt: skip
def test_drop_ahead_at_any_heading_decides_as_the_sampled_map(heading, drops):
    """The stage (level shortcut, samples along (cos, sin) of the heading) against the map sampled by
    hand along the same segment; compiled and as Python.  Looking back (pi) the panels only rise:
    their ramps climb 20 deg at most (< DROP_M per sample) and their drops face forward."""
    course = load_course("paper")
    m = course.terrain_map()
    s = np.arange(0.0, AHEAD_M + 1e-9, SAMPLE_M)
    c, si = math.cos(heading), math.sin(heading)
    seen = set()
    for x in np.linspace(0.5, course.length + 0.5, 161):
        for y in (-0.3, 0.0, 0.3):
            h = course.heights(x + c * s, y + si * s)
            expect = bool(np.any(np.diff(h) < -DROP_M))
            seen.add(expect)
            assert drop_ahead(course.heights, x, y, heading) is expect, (x, y)
            assert drop_ahead(lambda xs, ys: course.heights(xs, ys), x, y, heading) is expect  # a plain callable
            with jit.uncompiled():
                assert T.drop_ahead(m.spans, x, y, c, si, AHEAD_M, s, DROP_M) is expect
    assert seen == ({True, False} if drops else {False})


def test_vectorised_heights_equal_the_stage():
    """TerrainMap.heights (the studies' vectorised form) against the scalar stage, near every panel edge."""
    m = load_course("paper").terrain_map()
    jit.ensure()
    rng = np.random.default_rng(4)
    edges = np.concatenate([m.spans[:, 0], m.spans[:, 1], m.spans[:, 0] + m.spans[:, 4]])
    x = np.concatenate([rng.uniform(-0.5, 8.5, 300), edges, np.nextafter(edges, -np.inf)])
    y = rng.choice([-0.3, 0.0, 0.3, -0.5], x.size)
    assert np.array_equal(m.heights(x, y), [T.height(m.spans, a, b) for a, b in zip(x.tolist(), y.tolist())])


def test_python_api_runs_the_same_stages_uncompiled():
    """LwhrModel.state and mj_to_pin, ContactEstimator and ContactWeights as Python (stages.jit.uncompiled:
    their records through np.recarray views) equal their compiled selves."""
    from lwhr_qp.control.contact_state import ContactEstimator, ContactWeights

    course = load_course("paper")
    lwhr = LwhrModel()
    jit.ensure()
    rng = np.random.default_rng(2)
    qpos = lwhr.neutral_home((2.2, 0.0)) + rng.normal(0.0, 0.02, 15)
    qpos[3:7] /= np.linalg.norm(qpos[3:7])
    qvel = rng.normal(0.0, 0.5, 14)
    got = []
    for python in (False, True):
        with jit.uncompiled() if python else contextlib.nullcontext():
            q, v = lwhr.mj_to_pin(qpos, qvel)
            st = lwhr.state(q, v, slopes=(0.3, 0.0), with_nle=False)
            est, w = ContactEstimator(course.heights), ContactWeights(1e-3)
            w.reset((True, False))
            seen = est.update(st.wheel_centre_in_world, st.wheel_axis_in_world), w.update((True, True)), w.landing
            got.append((q, v, st.jacobians.copy(), st.M.copy(), st.contact_in_world.copy(), est.clearance_m, seen))
    (a, b) = got
    for x, y in zip(a[:6], b[:6]):
        np.testing.assert_allclose(x, y, rtol=RTOL, atol=RTOL)
    assert a[6] == b[6] and a[6][1] == (1.0, 0.1)


# ------------------------------------------------------------------ the back stages
@pytest.fixture(scope="module")
def recorded():
    """Every 25th state of 1500 steps of the paper course (the Python path's), and the run."""
    from tests.test_loop import Lockstep

    run = Lockstep(load_course("paper").with_friction(0.4), "auto", "proxqp-native")
    states = []

    def keep(run, k, tau, diag, slopes, est, contact, handed=None):
        if k % 25 == 0:
            st = run.st
            (c1x, c1y, _), (c2x, c2y, _) = st.contact_in_world.tolist()
            ground = 0.5 * (run.course.height(c1x, c1y) + run.course.height(c2x, c2y))
            states.append({
                "ground": ground, "com": st.com_in_world.copy(), "vcom": st.com_velocity_in_world.copy(),
                "RB": st.base_rotation.copy(), "omega": st.base_angular_velocity_in_world.copy(),
                "contacts": st.contact_in_world.reshape(-1).copy(),
                "normals": st.contact_normal_in_world.reshape(-1).copy(), "jac": st.jacobians.copy(),
                "v": st.v.copy(), "M": st.M.copy(), "drop": k % 200 == 0, "slopes": np.array(slopes, dtype=float),
                "base": st.base_position_in_world.copy(),
            })  # fmt: skip

    run.run(1500, keep)
    assert len(states) == 60
    return run, states


ONE_WHEEL = {3: (0, 0.3, 0.02), 4: (1, 0.0, 0.05)}  # state index mod 5 -> a one-wheel step's (a, w_a, clearance)
LOST_CONTACT = {  # state index mod 7 -> a lost-contact step's (weights, clearances): blends, one contact, none
    k: (np.array(w), np.array([0.03, -0.002]))
    for k, w in ((2, (0.4, 0.7)), (5, (0.0, 0.6)), (6, (0.0, 0.0)))
}


def _run(run, states, heading, mode, compiled, layer=False):
    """The composition over ``states``; returns every step's outputs as flat arrays.  ``layer``: with the
    friction-aware layer's shaping (its parameters at mu = 0.1, where it clips, on the course's map)."""
    fast = run.fast
    w = fast.bk.copy()
    b = BR.views(w)
    if layer:
        b.fa[0], b.fa_map[0], b.fa_mu_now[0], b.fa_mu_ahead[0] = 1.0, 1.0, 0.75 * 0.1, 0.5 * 0.1
        b.fa_preview_s[0], b.fa_preview_min[0], b.fa_window[0] = 0.4, 0.3, 1.0
    b.cos_psi[0], b.sin_psi[0] = math.cos(heading), math.sin(heading)
    b.accel[0] = b.prev_vx[0] = b.has_prev[0] = 0.0
    b.bias[0], b.shift[0] = 2.0, 0.05  # the drop preview's lean and shift, on the steps flagged
    if mode == 2:
        b.cone[0] *= 0.3  # auto at friction 0.12: the closed form leaves a cone on some states, not on all
    A, G, Pm, qv, h = fast.A.copy(), fast.G.copy(), fast.Pm.copy(), fast.qv.copy(), fast.h.copy()
    v_col, lim = fast.v_idx.copy(), fast.lim.copy()
    row = np.zeros(LR.WIDTH)
    outputs, codes = [], []
    with contextlib.nullcontext() if compiled else jit.uncompiled():
        assert hasattr(SC.distribute, "py_func") == compiled and hasattr(SD.qp_answer, "py_func") == compiled
        assert hasattr(BR.record_of(w), "phi")
        for i, s in enumerate(states):
            landing = 0.3 if i % 4 == 1 else 0.0
            one = ONE_WHEEL.get(i % 5)  # (airborne wheel, its weight, clearance): the flight stages' one-wheel step
            lost = LOST_CONTACT.get(i % 7)  # (weights, clearances): both wheels below weight 1
            code = SC.distribute(w, s["ground"], s["com"], s["vcom"], 0.0, s["RB"], s["omega"], s["contacts"],
                                 s["normals"], s["drop"], landing, lost is None, fast.spans, mode, fast.dirs, A, G, Pm,
                                 qv)  # fmt: skip
            assert code >= 0, code
            if code == SC.NEED_QP:  # an answer inside the cones, one outside, and a failed solve
                x = b.fclosed * (1.0 + 0.01 * (i % 3))
                SC.answer(w, G, h, x, i % 3 != 2, fast.dirs)
                outputs.append(np.concatenate([A.ravel(), G.ravel(), Pm.ravel(), qv]))
            if lost is not None:
                mode_l = SC.actuate_lost_contact(w, s["jac"], s["v"], s["vcom"], s["M"], v_col, lim, s["RB"], s["base"],
                                                 s["contacts"], s["normals"], *lost, False)  # fmt: skip
                assert mode_l >= 0, mode_l
            elif one is None:
                SC.actuate(w, s["jac"], s["v"], s["vcom"], s["M"], v_col, lim)
            else:
                if i % 10 == 2:
                    b.has_leg_x[:] = 0.0  # a touchdown: the next one-wheel step takes its leg's place anew
                code_a = SC.actuate_one_wheel(w, s["jac"], s["v"], s["vcom"], s["M"], v_col, lim, s["RB"], s["base"],
                                              s["contacts"], s["normals"], *one)  # fmt: skip
                assert code_a == 0, code_a
            ones = np.ones(2)
            LR.write_row(row, 0.001 * i, BR.record_of(w), s["com"], s["vcom"], s["slopes"], ones, 0.0 * ones, ones)
            outputs.append(np.concatenate([w, row]))  # every field of the record, and the log row
            codes.append(code)
    return outputs, codes


def _rel_error(a, c) -> float:
    """The largest ``|a - c| / (|c| + 1)``; equal entries (the unbounded range of f*_G,x without the layer) 0."""
    same = a == c
    a, c = np.where(same, 0.0, a), np.where(same, 0.0, c)
    return float(np.max(np.abs(a - c) / (np.abs(c) + 1.0)))


@pytest.mark.parametrize("heading, layer", [(0.0, False), (0.4, False), (0.0, True), (0.4, True)])
@pytest.mark.parametrize("mode", [0, 1, 2])  # closed form, qp, auto
def test_compiled_and_uncompiled_compositions_agree(recorded, heading, mode, layer):
    """... with the paper's task layer and the friction-aware one (stages.shaping, ``layer``)."""
    run, states = recorded
    fast_out, fast_codes = _run(run, states, heading, mode, compiled=True, layer=layer)
    py_out, py_codes = _run(run, states, heading, mode, compiled=False, layer=layer)
    assert fast_codes == py_codes
    if mode == 1:
        assert set(fast_codes) == {SC.NEED_QP}
    if mode == 2:  # (at heading 0.4 the states' yaw error of 0.4 rad leaves the cones on every state)
        assert set(fast_codes) == ({SC.DONE, SC.NEED_QP} if heading == 0.0 else {SC.NEED_QP}), fast_codes
    assert len(fast_out) == len(py_out)
    worst = max(_rel_error(a, c) for a, c in zip(fast_out, py_out))
    assert worst <= RTOL, worst
    if layer:  # the shaping ran and clipped: the shaped wrench's f_G,x is not the re-set's on some states
        k = BR.BACK.fields["wshaped"][1] // 8, BR.BACK.fields["wrench"][1] // 8
        assert sum(o[k[0]] != o[k[1]] for o in py_out if o.size == BR.N_BACK + LR.WIDTH) > 3
    c = BR.N_BACK + LR.C_TAU
    taus = np.array([o[c : c + 8] for o in py_out if o.size == BR.N_BACK + LR.WIDTH])
    assert np.abs(taus).max() > 1.0  # the maps ran: torques, not zeros


def _closed_form_distributed(fast, s):
    """A copy of the loop's back record with the closed form's task layer and (19)-(21) at recorded state ``s``
    (no drop, no landing), and its views."""
    w = fast.bk.copy()
    code = SC.distribute(w, s["ground"], s["com"], s["vcom"], 0.0, s["RB"], s["omega"], s["contacts"], s["normals"],
                         False, 0.0, True, fast.spans, 0, fast.dirs, fast.A.copy(), fast.G.copy(), fast.Pm.copy(),
                         fast.qv.copy())  # fmt: skip
    assert code == SC.DONE
    return w, BR.views(w)


def test_one_wheel_stage_equals_the_matrix_form(recorded):
    """stages.flight.one_wheel (compiled) against tests/flight_oracle.py's numpy matrix form, at the
    recorded states, both wheels airborne in turn, with the take-off place taken on the first step."""
    run, states = recorded
    fast = run.fast
    v_col, lim = fast.v_idx.copy(), fast.lim.copy()
    worst, moved = 0.0, 0.0
    for i, s in enumerate(states[::3]):
        w, b = _closed_form_distributed(fast, s)
        SC.actuate(w, s["jac"], s["v"], s["vcom"], s["M"], v_col, lim)  # (23), (32) and the maps on grf
        a, w_a, clearance = i % 2, (0.0, 0.4, 0.9)[i % 3], 0.03 * (i % 4) - 0.01
        fp = b.fp.copy()
        maps = np.empty(8)
        fpw = fp.copy()
        fpw[3 * a : 3 * a + 3] *= w_a
        SM.paper_maps(b.grf.copy(), fpw, s["jac"], s["M"], v_col, lim, maps)
        b.has_leg_x[:] = 0.0
        contacts = s["contacts"].reshape(2, 3)
        target = s["RB"][:, 0] @ (contacts[a] - s["base"]) + 0.02 * (i % 2)  # the place at takeoff (+ 2 cm later)
        tau = np.empty(8)
        assert SC.one_wheel(w, b.grf.copy(), fp, s["jac"], s["v"], s["M"], s["RB"], s["base"], s["contacts"],
                            s["normals"], v_col, lim, a, w_a, clearance, tau) == 0  # fmt: skip
        assert b.has_leg_x[a] == 1.0 and abs(b.leg_x[a] - (target - 0.02 * (i % 2))) < 1e-12
        if i % 2:  # a later step of the same flight: the hold towards the place taken, 2 cm away
            b.leg_x[a] = target
            assert SC.one_wheel(w, b.grf.copy(), fp, s["jac"], s["v"], s["M"], s["RB"], s["base"], s["contacts"],
                                s["normals"], v_col, lim, a, w_a, clearance, tau) == 0  # fmt: skip
        ref = FO.one_wheel(maps, s["jac"], s["v"], s["RB"], s["base"], contacts, s["normals"].reshape(2, 3),
                           b.prel.reshape(2, 3), v_col, lim, a, w_a, clearance, target, b)  # fmt: skip
        worst = max(worst, float(np.max(np.abs(tau - ref) / (np.abs(ref) + 1.0))))
        moved = max(moved, float(np.max(np.abs(tau - maps))))
    assert worst <= 1e-12, worst
    assert moved > 1.0  # the airborne leg's and wheel's tasks changed the maps' torques


def test_heading_rotates_the_task_layer(recorded):
    """At heading psi the same world state, rotated by Rz(psi) with the local frame, gives the rotated
    wrench, forces and position-task force, and the same local targets and orientation error (the
    stages written for any heading, not only at 0)."""
    run, states = recorded
    s = states[10]
    psi = 0.7
    c, si = math.cos(psi), math.sin(psi)
    Rz = np.array([[c, -si, 0.0], [si, c, 0.0], [0.0, 0.0, 1.0]])
    rot = dict(s)
    rot["com"], rot["vcom"], rot["omega"] = Rz @ s["com"], Rz @ s["vcom"], Rz @ s["omega"]
    rot["RB"] = Rz @ s["RB"]
    rot["contacts"] = (Rz @ s["contacts"].reshape(2, 3).T).T.ravel()
    rot["normals"] = (Rz @ s["normals"].reshape(2, 3).T).T.ravel()
    outs = []
    for state, heading in ((s, 0.0), (rot, psi)):
        w = run.fast.bk.copy()
        b = BR.views(w)
        b.cos_psi[0], b.sin_psi[0] = math.cos(heading), math.sin(heading)
        code = SC.distribute(w, state["ground"], state["com"], state["vcom"], 0.0, state["RB"], state["omega"],
                             state["contacts"], state["normals"], False, 0.0, True, run.fast.spans, 0, run.fast.dirs,
                             run.fast.A.copy(), run.fast.G.copy(), run.fast.Pm.copy(), run.fast.qv.copy())  # fmt: skip
        assert code == SC.DONE
        outs.append(b)
    b0, b1 = outs
    r6 = np.kron(np.eye(2), Rz)
    np.testing.assert_allclose(b1.phi, b0.phi, atol=1e-12)
    np.testing.assert_allclose(b1.qloc, b0.qloc, atol=1e-12)
    np.testing.assert_allclose(b1.wrench, r6 @ b0.wrench, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(b1.grf, r6 @ b0.grf, rtol=1e-10, atol=1e-9)


@pytest.mark.parametrize("weights", [(0.4, 0.7), (0.0, 0.6), (0.5, 0.0), (0.0, 0.0)])
def test_lost_contact_stage_equals_the_matrix_form(recorded, weights):
    """stages.compose.actuate_lost_contact (compiled): its blended forces against the closed form (19)-(21)
    and distribution.single's forces (the Python path's), and its torques against tests/flight_oracle.py's
    numpy form at the recorded states."""
    from lwhr_qp.control.contact_map import closed_form_forces
    from lwhr_qp.control.distribution.single import single_contact_forces
    from lwhr_qp.control.flight import one_wheel_wrench

    run, states = recorded
    fast = run.fast
    v_col, lim = fast.v_idx.copy(), fast.lim.copy()
    w1, w2 = weights
    wts, clearance = np.array(weights), np.array([0.04, 0.01])
    worst_f, worst_tau, moved = 0.0, 0.0, 0.0
    expected, best = SC.AIRBORNE, 0.0  # the largest weight's mode, the first of equals
    for weight, m in ((w1 * w2, SC.TWO_CONTACT), (w1 * (1.0 - w2), SC.SINGLE_1), ((1.0 - w1) * w2, SC.SINGLE_2)):
        if weight > best:
            expected, best = m, weight
    for s in states[::4]:
        w, b = _closed_form_distributed(fast, s)
        b.has_leg_x[:] = 0.0
        p = b.prel.reshape(2, 3)
        share = closed_form_forces(b.wrench, p[0], p[1])
        f = w1 * w2 * b.fclosed
        for j, o in enumerate((w1 * (1.0 - w2), (1.0 - w1) * w2)):
            if o > 0.0:
                f = f + o * single_contact_forces(one_wheel_wrench(b.wset, share, j), p[j], j)
        mode = SC.actuate_lost_contact(w, s["jac"], s["v"], s["vcom"], s["M"], v_col, lim, s["RB"], s["base"],
                                       s["contacts"], s["normals"], wts, clearance, False)  # fmt: skip
        assert mode == expected
        worst_f = max(worst_f, float(np.max(np.abs(b.grf - f) / (np.abs(f) + 1.0))))
        fp = b.fp * np.repeat(wts, 3)  # eq. (32) as the stage wrote it, weighted
        maps = np.empty(s["v"].shape[0] - 6)
        SM.joint_forces(b.grf.copy(), fp, s["jac"], s["M"], maps)
        contacts = s["contacts"].reshape(2, 3)
        targets = [s["RB"][:, 0] @ (contacts[i] - s["base"]) for i in (0, 1)]  # the places at takeoff
        ref = FO.lost_contact(maps, s["jac"], s["v"], s["RB"], s["base"], contacts, s["normals"].reshape(2, 3), p,
                              b.wset, v_col, lim, weights, clearance, targets, b)  # fmt: skip
        worst_tau = max(worst_tau, float(np.max(np.abs(b.tau - ref) / (np.abs(ref) + 1.0))))
        moved = max(moved, float(np.max(np.abs(b.tau - np.clip(maps[v_col - 6], -lim, lim)))))
    assert worst_f <= 1e-12 and worst_tau <= 1e-12, (worst_f, worst_tau)
    assert moved > 1.0  # the airborne parts (and with no contact the hips) changed the maps' torques


def test_flight_functions_equal_the_matrix_form(recorded):
    """lwhr_qp.control.flight's per-wheel tasks (the stages on a RobotState) against tests/flight_oracle.py."""
    from lwhr_qp.control import flight as FL
    from lwhr_qp.params import HIP_OFFSET_IN_BASE, SIDES

    run, _ = recorded
    st, model = run.st, run.ctrl.model
    jac, contacts = SM.stacked_jacobians(st), st.contact_in_world
    for i in (0, 1):
        cols = model.v_index[4 * i : 4 * i + 3]
        hip = np.array(HIP_OFFSET_IN_BASE[SIDES[i]])
        got = FL.leg_length_torque(st, i, cols, 0.02, 300.0)
        ref = FO.leg_length(jac, st.v, i, cols, st.base_rotation, st.base_position_in_world, contacts, hip, 0.02,
                            FL.TOUCHDOWN_PRESS_M, FL.KP_LEG_NPM, FL.KD_LEG_NSPM, 300.0)  # fmt: skip
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
        assert np.abs(got).max() > 1.0
        got = FL.leg_swing_torque(st, i, cols, 0.05)
        ref = FO.leg_swing(jac, st.v, i, cols, st.base_rotation, st.base_position_in_world, contacts, 0.05,
                           FL.KP_SWING_NPM, FL.KD_SWING_NSPM)  # fmt: skip
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
        t = FO.rolling_direction(st.contact_relative_to_com, st.contact_normal_in_world[i])
        col = int(model.wheel_v_index[i])
        got = FL.spin_servo_torque(st, i, col, t)
        assert abs(got - FO.spin_servo(jac, st.v, i, col, t, FL.K_SPIN_NMS)) <= 1e-12 * (abs(got) + 1.0)
