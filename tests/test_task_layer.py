"""The friction-aware task layer (lwhr_qp.control.task_layer, docs/TASK_LAYER.md).

The caps are checked against hand computations of the cone on known slopes and against forces
sampled on the cone written from its geometry (normal and tangent, not the package's helpers);
the shaped wrench against the output constraint (17) computed from (14)-(16) by hand and the
wheels' cones built in tests/geometry.py; the option against the CLI, the API and the studies.
"""

import json
import math

import numpy as np
import pytest

import lwhr_qp
from lwhr_qp.cli import main
from lwhr_qp.control.contact_map import closed_form_forces, reset_wrench
from lwhr_qp.control.model import LwhrModel, terrain_normal
from lwhr_qp.control.task_layer import (
    CONE_MARGIN,
    PREVIEW_MARGIN,
    FrictionAwareTaskLayer,
    cone_x_ratio_bounds,
    force_x_bounds,
    steepest_ramp_ahead,
)
from lwhr_qp.errors import InvalidInputError
from lwhr_qp.sim import RunConfig
from lwhr_qp.studies import evaluate as ev
from lwhr_qp.studies.stress import build_specs, parse_task_layers, summarise
from lwhr_qp.terrain import course_from_dict, load_course

from .geometry import frames_from_geometry

D20 = math.radians(20.0)


# ---------------------------------------------------------------- the cone, by hand
def test_cap_on_a_20_deg_ramp_is_the_hand_computation():
    """(mu cos 20 - sin 20) f_n = -0.013 f_n at mu = 0.35: no forward force at all on the ramp."""
    mu = 0.35
    lo, hi = cone_x_ratio_bounds(D20, mu)
    c, s = math.cos(D20), math.sin(D20)
    # at the uphill edge f = f_n n + mu f_n t, t = (cos, 0, sin): world x = (mu c - s) f_n, z = (c + mu s) f_n
    assert hi == pytest.approx((mu * c - s) / (c + mu * s), rel=1e-12)
    assert hi * (c + mu * s) == pytest.approx(-0.0131, abs=5e-5)  # per newton of normal force
    assert lo == pytest.approx(-(mu * c + s) / (c - mu * s), rel=1e-12)
    assert cone_x_ratio_bounds(0.0, mu) == pytest.approx((-mu, mu), rel=1e-12)  # flat ground: +-mu
    lo_d, hi_d = cone_x_ratio_bounds(-D20, mu)  # downhill: the mirror image
    assert (lo_d, hi_d) == pytest.approx((-hi, -lo), rel=1e-12)


def test_ratio_bounds_against_forces_sampled_on_the_cone():
    """Random slopes and frictions: the extreme x/z ratios of forces on the cone's x-z edge."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        theta, mu = rng.uniform(-0.7, 0.7), rng.uniform(0.1, 1.2)
        if abs(theta) + math.atan(mu) > math.radians(85):
            continue
        n = terrain_normal(theta)
        t = np.array([math.cos(theta), 0.0, math.sin(theta)])  # uphill tangent, n . t = 0
        k = np.linspace(-1.0, 1.0, 4001)
        f = n[None, :] + (mu * k)[:, None] * t[None, :]  # |f_t| <= mu f_n, f_n = 1
        ratios = f[:, 0] / f[:, 2]
        lo, hi = cone_x_ratio_bounds(theta, mu)
        assert lo == pytest.approx(ratios.min(), abs=1e-9) and hi == pytest.approx(ratios.max(), abs=1e-9)


def test_total_force_bounds_by_hand():
    mu, c, s = 0.35, math.cos(D20), math.sin(D20)
    up = (mu * c - s) / (c + mu * s)  # right wheel on 20 deg, left wheel on flat ground
    down = -(mu * c + s) / (c - mu * s)
    loads = (100.0, 140.0)
    free = force_x_bounds((D20, 0.0), loads, mu, split="free")
    assert free == pytest.approx((100 * down - 140 * mu, 100 * up + 140 * mu), rel=1e-12)
    equal = force_x_bounds((D20, 0.0), loads, mu)  # equal shares: the ramp wheel's cap, twice
    assert equal == pytest.approx((2 * max(100 * down, -140 * mu), 2 * 100 * up), rel=1e-12)
    assert equal[1] < 0 < free[1]  # only the free split could push forward
    # a wheel without load (airborne) contributes nothing
    assert force_x_bounds((D20, 0.0), (0.0, -5.0), mu, split="free") == (0.0, 0.0)
    with pytest.raises(InvalidInputError, match="split"):
        force_x_bounds((0, 0), loads, mu, split="half")


# ---------------------------------------------------------------- the shaped wrench
@pytest.fixture(scope="module")
def ramp_state():
    robot = LwhrModel()
    q, v = robot.mj_to_pin(robot.neutral_home(), np.zeros(robot.nv))
    return robot.state(q, v, (D20, D20))


def _output_constraint(wrench, p1, p2) -> float:
    """mu^O_O,y of eq. (17) written from (14)-(16): the moment about the axle's midpoint, along the axle."""
    p_go = 0.5 * (p1 + p2)
    mu_o = wrench[3:] - np.cross(p_go, wrench[:3])
    o_y = (p2 - p1) / np.linalg.norm(p2 - p1)
    return float(mu_o @ o_y)


def _circular_cone_slack(f, frames, mu):
    """Per wheel, mu f.n - |f_t| (N) with f_t the force's part in the tangent plane."""
    out = []
    for i, (t, s, n) in enumerate(frames):
        fi = f[3 * i : 3 * i + 3]
        out.append(mu * (fi @ n) - math.hypot(fi @ t, fi @ s))
    return np.array(out)


@pytest.mark.parametrize("pitch_moment", [-40.0, -10.0, 10.0, 40.0])
def test_shaped_wrench_keeps_the_re_set_and_lies_in_the_cones(ramp_state, pitch_moment):
    st, mu = ramp_state, 0.35
    p1, p2 = st.contact_relative_to_com
    wrench_set = np.array([0.0, 0.0, 240.0, 0.0, pitch_moment, 0.0])
    wrench = reset_wrench(wrench_set, p1, p2)
    layer = FrictionAwareTaskLayer()
    shaped = layer.shape_wrench(st, wrench_set, wrench, mu)
    assert abs(_output_constraint(wrench, p1, p2)) < 1e-9
    assert abs(_output_constraint(shaped, p1, p2)) < 1e-9  # (17) still holds: the QPs accept it
    assert shaped[2] == wrench[2]  # f_G,z untouched
    d_mu = shaped[3:] - wrench[3:]  # only the moment about the axle gives way
    o_y = (p2 - p1) / np.linalg.norm(p2 - p1)
    assert np.linalg.norm(d_mu - (d_mu @ o_y) * o_y) < 1e-9
    frames = frames_from_geometry(p1, p2, *st.contact_normal_in_world)
    f_shaped = closed_form_forces(shaped, p1, p2)  # eqs. (19)-(21) on the shaped wrench
    slack = _circular_cone_slack(f_shaped, frames, CONE_MARGIN * mu)
    assert np.all(slack > -1e-9), slack  # inside the margin cone, so inside mu's
    f_paper = closed_form_forces(wrench, p1, p2)
    if wrench[0] > 0:  # forward force on this ramp: more than any cone at mu = 0.35 holds
        assert np.any(_circular_cone_slack(f_paper, frames, mu) < -1.0)
    if np.all(_circular_cone_slack(f_paper, frames, CONE_MARGIN * mu) >= 0):
        assert np.array_equal(shaped, wrench)  # feasible already: returned as it came


def test_forward_command_previews_the_panel_ahead(ramp_state):
    """On flat ground, 0.2 m before a 20 deg panel: f*_G,x is capped at the panel's (braking) cap."""
    robot = LwhrModel()
    q, v = robot.mj_to_pin(robot.neutral_home(), np.zeros(robot.nv))
    st = robot.state(q, v, (0.0, 0.0))
    x_contact = float(st.contact_in_world[0, 0])
    mu = 0.35

    def course(x0, wheels="both"):
        panel = {"x": x0, "slope_deg": 20.0, "length": 0.5, "wheels": wheels}
        return course_from_dict({"course": {"friction": mu, "length": 5.0, "panel": [panel]}})

    wrench_set = np.array([0.0, 0.0, 235.0, 0.0, 0.0, 0.0])
    p1, p2 = st.contact_relative_to_com
    wrench = reset_wrench(wrench_set, p1, p2)
    loads = closed_form_forces(wrench, p1, p2)[[2, 5]]
    a = math.atan(PREVIEW_MARGIN * mu)
    r = math.tan(-D20 + a)  # hand: the ramp's x/z cap at the preview margin, < 0
    braking = 2.0 * r * max(loads)  # both wheels on the ramp: the heavier wheel's (negative) cap binds
    # only one wheel before its ramp: its share must brake harder than the flat wheel's cone
    # (-0.175 f_z at the preview margin) allows, so no equal split exists; the cap is the midpoint
    # of the crossed bounds, 2 r f_ramp and -2 (0.5 mu) f_flat
    braking_right = 0.5 * (2.0 * r * loads[0] - 2.0 * PREVIEW_MARGIN * mu * loads[1])
    braking_left = 0.5 * (2.0 * r * loads[1] - 2.0 * PREVIEW_MARGIN * mu * loads[0])
    flat_cap = 2.0 * min(loads) * CONE_MARGIN * mu
    for terrain, want in ((course(x_contact + 0.2), braking), (course(x_contact + 2.0), min(50.0, flat_cap)),
                          (course(x_contact + 0.2, "right"), braking_right),
                          (course(x_contact + 0.2, "left"), braking_left),
                          (None, min(50.0, flat_cap))):  # fmt: skip
        layer = FrictionAwareTaskLayer(terrain=None if terrain is None else terrain.terrain_map())
        layer.shape_wrench(st, wrench_set, wrench, mu)
        assert layer.shape_forward_command(st, 50.0, mu) == pytest.approx(want, rel=1e-9), terrain
    assert braking < -40.0  # lean back and slow down before the ramp
    # an airborne, unloaded robot: nothing to push with, f* = 0
    layer = FrictionAwareTaskLayer()
    layer.shape_wrench(st, wrench_set * 0.0, wrench * 0.0, mu)
    assert layer.shape_forward_command(st, 50.0, mu) == 0.0


def test_steepest_ramp_ahead_against_the_terrain_map():
    course = load_course("paper")
    rng = np.random.default_rng(5)
    checked = 0
    for _ in range(150):
        x, y, dist = rng.uniform(0.0, 8.0), rng.choice([-0.3, 0.3, 0.0]), rng.uniform(0.05, 1.5)
        xs = x + np.linspace(1e-9, dist, 2001)
        sampled = max(course.slope(float(xi), float(y)) for xi in xs)
        edges = [e for p in course.panels for e in (p.x, p.x + p.run)]
        if min(abs(x - e) for e in edges) < 1e-3 or min(abs(x + dist - e) for e in edges) < 1e-3:
            continue  # within a sample of a ramp's edge: the sampling cannot decide
        assert steepest_ramp_ahead(course.terrain_map(), x, y, dist) == pytest.approx(sampled, abs=1e-12), (x, y, dist)
        checked += 1
    assert checked > 120


# ---------------------------------------------------------------- the option, through the layers above
@pytest.fixture(scope="module")
def ramp_runs():
    """The paper course at mu = 0.35 up to the first ramp's top, both task layers (closed form)."""
    kw = dict(course="paper", strategy="closed-form", friction=0.35, duration=2.05)
    return {layer: lwhr_qp.run(task_layer=layer, **kw) for layer in ("paper", "friction-aware")}


def test_friction_aware_layer_stays_in_the_cones_on_the_ramp(ramp_runs):
    """Logged f*_G,x and re-set f_G,x on the ramp within the equal-split cap from the logged loads.

    Only the steps with both wheels on the ramp (contact estimate): off the ramp's top the robot
    takes off (the flight path, which the layer does not shape, docs/TASK_LAYER.md) while the log
    still carries the ramp's slope, and an airborne wheel has no cone."""
    caps = {}
    for layer, r in ramp_runs.items():
        log = r.log
        on_ramp = (np.abs(log["theta_g1_rad"] - D20) < 1e-9) & (np.abs(log["theta_g2_rad"] - D20) < 1e-9)
        on_ramp &= (np.asarray(log["contact_est_1"]) > 0) & (np.asarray(log["contact_est_2"]) > 0)
        assert on_ramp.sum() > 50, layer
        up = math.tan(-D20 + math.atan(CONE_MARGIN * 0.35))  # the ratio cap of the margin cone, by hand
        loads = np.minimum(log["grf_cmd_1z_n"], log["grf_cmd_2z_n"])[on_ramp]
        caps[layer] = (log["fGx_desired_n"][on_ramp] - 2 * up * loads, log["fGx_command_n"][on_ramp] - 2 * up * loads)
        assert r.metrics["task_layer"] == layer
    assert caps["friction-aware"][0].max() < 1e-6 and caps["friction-aware"][1].max() < 1e-6
    assert caps["paper"][0].max() > 20.0 and caps["paper"][1].max() > 20.0  # the paper asks for forward force
    assert ramp_runs["friction-aware"].metrics["max_friction_ratio"] <= 1.0
    assert ramp_runs["paper"].metrics["max_friction_ratio"] > 1.0


def test_task_layer_cli_flag_reaches_the_run(tmp_path, capsys):
    out = tmp_path / "fa"
    assert main(["run", "--course", "flat", "--duration", "0.05", "--task-layer", "friction-aware",
                 "--out", str(out), "--quiet"]) == 0  # fmt: skip
    assert json.loads((out / "metrics.json").read_text())["task_layer"] == "friction-aware"
    assert RunConfig(load_course("flat")).task_layer == "paper"  # the default
    capsys.readouterr()
    assert main(["run", "--task-layer", "slippery", "--out", str(tmp_path / "bad"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "slippery" in err and "Traceback" not in err
    assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize("command", ["stress", "evaluate", "compare"])
def test_bad_task_layer_in_the_studies_exits_2(command, tmp_path, capsys):
    assert main([command, "--task-layer", "paper,grippy" if command == "stress" else "grippy",
                 "--out", str(tmp_path / "o"), "--quiet"]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "grippy" in err and "Traceback" not in err


def test_task_layer_in_the_api():
    ctrl = lwhr_qp.make_controller(strategy="qp", task_layer="friction-aware", course="paper")
    assert isinstance(ctrl.task_layer, FrictionAwareTaskLayer)  # the paper course's panels as its map:
    assert np.array_equal(ctrl.task_layer.terrain.spans, load_course("paper").terrain_map().spans)
    assert lwhr_qp.make_controller().task_layer is None  # the paper's layer: the controller's own path
    for bad in (lambda: lwhr_qp.make_controller(task_layer="sticky"),
                lambda: lwhr_qp.run(course="flat", duration=0.01, task_layer="sticky"),
                lambda: RunConfig(load_course("flat"), task_layer="sticky")):  # fmt: skip
        with pytest.raises(InvalidInputError, match="sticky"):
            bad()


def test_stress_sweeps_both_task_layers(tmp_path):
    assert parse_task_layers("paper, friction-aware,paper") == ["paper", "friction-aware"]
    code = main(["stress", "--friction", "1.0", "--strategies", "closed-form", "--course", "flat",
                 "--duration", "0.3", "--task-layers", "paper,friction-aware", "--workers", "1",
                 "--out", str(tmp_path), "--quiet"])  # fmt: skip
    assert code == 0
    data = json.loads((tmp_path / "stress.json").read_text())
    assert sorted(r["task_layer"] for r in data["runs"]) == ["friction-aware", "paper"]
    assert set(data["summary"]) == {"closed-form", "closed-form [friction-aware]"}
    assert data["summary"]["closed-form [friction-aware]"]["task_layer"] == "friction-aware"
    assert data["task_layers"] == ["paper", "friction-aware"]
    # the journal keys on the layer too: a resumed sweep does not mix the layers' records
    specs = build_specs("flat", [1.0], [("closed-form", None)], [None], task_layers=["paper", "friction-aware"])
    assert [s.task_layer for s in specs] == ["paper", "friction-aware"]
    specs = ev.build_specs([{"course": {"friction": 1.0, "length": 1.0}}], [("cf", "closed-form", None)], ["tuned"],
                           task_layer="friction-aware")  # fmt: skip
    assert specs[0].task_layer == "friction-aware"
    rec = dict(data["runs"][0], task_layer="paper", completed=True, landing_slip_mps=0.2)
    assert summarise([rec])["closed-form"]["landing_slip_mps_where_completed"] == 0.2


# ---------------------------------------------------------------- the height target on a long ramp
D10 = math.radians(10.0)


@pytest.fixture(scope="module")
def moving_state():
    """The home posture 5 m along x, moving at 2 m/s along +x, both wheels read on a 10 deg slope."""
    robot = LwhrModel()
    q, v = robot.mj_to_pin(robot.neutral_home(), np.zeros(robot.nv))
    q[0] += 5.0  # the free flyer's position
    v[0] = 2.0  # the free flyer's linear velocity (base frame = world frame at the home posture)
    return robot, robot.state(q, v, (D10, D10))


def _ramp(x0, slope_deg, length, top, wheels="both"):
    panel = {"x": x0, "slope_deg": slope_deg, "length": length, "wheels": wheels, "top_length": top}
    return course_from_dict({"course": {"friction": 1.0, "length": 12.0, "panel": [panel]}})


def test_height_rate_follows_long_ramps_only(moving_state):
    """dz_d/dt of (29), by hand from the ramp's geometry: v_x tan 10 deg on a long ramp, the
    remaining rise over the 1 m window near its top, 0 on a short ramp that ends in a drop."""
    _, st = moving_state
    vx = float(st.com_velocity_in_world[0])
    assert vx == pytest.approx(2.0, abs=1e-6)
    xc = float(st.contact_in_world[:, 0].mean())
    run10 = 4.0 * math.cos(D10)
    cases = (
        (_ramp(xc - 0.5, 10.0, 4.0, 6.0), vx * math.tan(D10)),  # 0.5 m up a 4 m ramp
        (_ramp(xc - run10 + 0.4, 10.0, 4.0, 6.0), vx * 0.4 * math.tan(D10) / 1.0),  # 0.4 m below the top
        (_ramp(xc - 0.1, 10.0, 0.5, 0.0), 0.0),  # a short ramp with a drop 0.39 m ahead
        (_ramp(xc - 0.5, 10.0, 4.0, 6.0, "right"), 0.5 * vx * math.tan(D10)),  # one wheel on it
        (None, 0.0),  # no map: the paper's v_z = 0
    )
    for terrain, want in cases:
        layer = FrictionAwareTaskLayer(terrain=terrain and terrain.terrain_map())
        assert layer.height_rate(st) == pytest.approx(want, rel=1e-9, abs=1e-12)


def test_height_rate_enters_the_height_pd(moving_state):
    """f_G,z of the set wrench (29): the two layers differ by exactly K_D,z times the rise rate."""
    robot, st = moving_state
    xc = float(st.contact_in_world[:, 0].mean())
    course = _ramp(xc - 0.5, 10.0, 4.0, 6.0)
    f_gz = {}
    for layer in ("paper", "friction-aware"):
        ctrl = lwhr_qp.make_controller(task_layer=layer, course=course, model=robot)
        _, diag = ctrl.step(st, 0.0)
        f_gz[layer] = float(diag.wrench_set[2])
    kd_z = lwhr_qp.make_controller().gains.kd_z
    assert f_gz["friction-aware"] - f_gz["paper"] == pytest.approx(kd_z * 2.0 * math.tan(D10), rel=1e-6)


@pytest.mark.slow
def test_slope_course_completes_with_the_default_gains():
    """slope.toml (10 deg over 4 m) with each layer's default gains (``tuned``, ``hand-tuned``): the
    paper's layer crouches into the base-height limit, the friction-aware layer's rising height
    target climbs it (closed form)."""
    layers = ("paper", "friction-aware")
    runs = {layer: lwhr_qp.run(course="slope", strategy="closed-form", task_layer=layer) for layer in layers}
    assert not runs["paper"].metrics["completed"]
    assert any("base height" in e for e in runs["paper"].metrics["events"])
    fa = runs["friction-aware"].metrics
    assert fa["completed"] and not fa["fell"]
    assert fa["avg_com_speed_mps"] > 2.1


@pytest.mark.slow
def test_wbc_friction_aware_meets_the_aim_at_mu_035():
    """The aim of docs/TASK_LAYER.md: wbc with the friction-aware layer completes the paper course at
    mu = 0.35 inside the cones and without slip above 0.5 m/s (0.474 m/s measured)."""
    m = lwhr_qp.run(course="paper", strategy="wbc", friction=0.35, task_layer="friction-aware").metrics
    assert m["completed"] and not m["fell"]
    assert m["max_friction_ratio"] <= 1.0 + 1e-6
    assert m["max_slip_speed_mps"] <= 0.5
    assert m["landing_slip_mps"] <= 0.5


def test_each_task_layer_runs_its_own_default_gains(tmp_path, capsys):
    """No gains named: the paper's layer runs ``tuned``, the friction-aware one ``hand-tuned``
    (its margins were chosen with it, docs/design/001-gains-from-the-scan.md); a named
    set is kept with either layer."""
    from lwhr_qp.control.controller import GAIN_SETS

    flat = load_course("flat")
    assert RunConfig(flat).gains == "tuned" and RunConfig(flat, task_layer="friction-aware").gains == "hand-tuned"
    assert RunConfig(flat, task_layer="friction-aware", gains="tuned").gains == "tuned"
    assert GAIN_SETS["hand-tuned"].kp_o != GAIN_SETS["tuned"].kp_o  # the two defaults differ
    assert lwhr_qp.make_controller(task_layer="friction-aware", course="paper").gains == GAIN_SETS["hand-tuned"]
    assert lwhr_qp.make_controller(task_layer="paper").gains == GAIN_SETS["tuned"]
    named = lwhr_qp.make_controller(task_layer="friction-aware", course="paper", gains="tuned")
    assert named.gains == GAIN_SETS["tuned"]
    for layer, want in (("friction-aware", "hand-tuned"), ("paper", "tuned")):
        out = tmp_path / layer
        assert main(["run", "--course", "flat", "--duration", "0.02", "--task-layer", layer, "--out", str(out),
                     "--quiet"]) == 0  # fmt: skip
        assert json.loads((out / "metrics.json").read_text())["gains"] == want
    assert lwhr_qp.run(course="flat", duration=0.02, task_layer="friction-aware").metrics["gains"] == "hand-tuned"
    spec = build_specs("flat", [1.0], [("closed-form", None)], [None], task_layers=["friction-aware"])[0]
    assert spec.gains is None  # the sweep leaves the choice to the layer
    capsys.readouterr()


# ---------------------------------------------------------------- the stages (lwhr_qp.control.stages.shaping)
@pytest.fixture(params=["compiled", "python"])
def stages(request):
    """The shaping stages compiled (where numba is installed) and as Python (jit.uncompiled)."""
    from lwhr_qp.control.stages import jit
    from lwhr_qp.control.stages import shaping as SH
    from lwhr_qp.control.stages import terrain as T

    if request.param == "compiled":
        if not jit.ensure():
            pytest.skip("numba is not installed")
        yield SH, T
    else:
        with jit.uncompiled():
            yield SH, T


def test_shaping_stages_are_the_hand_computation_of_the_cone(stages):
    """(C2): per wheel the largest world-x force is (mu cos t - sin t) f_n, with f_n from the wheel's
    vertical load at the cone's uphill edge, f_z = (cos t + mu sin t) f_n; the equal split doubles the
    smaller wheel cap; the shaped wrench's f_G,x sits on that cap and keeps the output constraint (17)."""
    SH, _ = stages
    mu, c, s = 0.35, math.cos(D20), math.sin(D20)
    f_n = 100.0 / (c + mu * s)  # a 100 N vertical load at the uphill edge of the cone
    lo, hi = SH.wheel_x_bounds(D20, 100.0, mu)
    assert hi == pytest.approx((mu * c - s) * f_n, rel=1e-12)
    assert hi / f_n == pytest.approx(-0.0131, abs=5e-5)  # the module docstring's -0.013 f_n
    assert lo == pytest.approx(-(mu * c + s) * 100.0 / (c - mu * s), rel=1e-12)
    assert SH.wheel_x_bounds(D20, -3.0, mu) == (0.0, 0.0)  # no load, no force
    # equal split, ramp wheel 100 N and flat wheel 140 N: twice the ramp wheel's (negative) cap
    assert SH.force_x_bounds(D20, 0.0, 100.0, 140.0, mu)[1] == pytest.approx(2 * (mu * c - s) * f_n, rel=1e-12)
    assert SH.slope_of_normal(*terrain_normal(D20)[[0, 2]]) == pytest.approx(D20, rel=1e-14)
    # the shaped wrench, on the 20 deg ramp: contacts 0.25 m to either side, 0.05 m behind and 0.8 m below the CoM
    p = np.array([-0.05, -0.25, -0.8, -0.05, 0.25, -0.8])
    normals = np.concatenate([terrain_normal(D20), terrain_normal(D20)])
    wset = np.array([0.0, 0.0, 240.0, 0.0, -30.0, 0.0])
    wrench = reset_wrench(wset, p[:3], p[3:])
    assert wrench[0] > 0.0  # the re-set asks for forward force, which no cone at 0.35 holds
    ls, out = np.zeros(4), np.zeros(6)
    assert SH.shape_wrench(wset, wrench, p, normals, mu, ls, out) == 1
    loads = closed_form_forces(wrench, p[:3], p[3:])[[2, 5]]
    assert ls == pytest.approx([loads[0], loads[1], D20, D20], rel=1e-12)
    cap = 2.0 * min(loads) * (mu * c - s) / (c + mu * s)
    assert out[0] == pytest.approx(cap, rel=1e-12) and out[2] == wrench[2]
    assert abs(_output_constraint(out, p[:3], p[3:])) < 1e-9
    inside = np.array([0.0, 0.0, 240.0, 0.0, 60.0, 0.0])  # braking: inside the cap, returned as it came
    w_in = reset_wrench(inside, p[:3], p[3:])
    assert SH.shape_wrench(inside, w_in, p, normals, mu, ls, out) == 0 and np.array_equal(out, w_in)


def test_shaping_stages_read_the_map_by_hand(stages):
    """The ramp preview, the forward command's range and the height rate on a hand-made map: a 10 deg
    ramp of 5 m run from x = 1 (a long ramp), and a 20 deg one from x = 12 on the left track only."""
    SH, T = stages
    t10, t20 = math.radians(10.0), D20
    spans = np.array([[1.0, 8.0, -1.0, 1.0, 5.0, math.tan(t10), t10], [12.0, 13.0, 0.0, 1.0, 0.5, math.tan(t20), t20]])
    assert T.steepest_ramp_ahead(spans, 0.5, 0.0, 0.4) == 0.0  # the ramp starts beyond x + 0.4
    assert T.steepest_ramp_ahead(spans, 0.7, 0.0, 0.4) == t10
    assert T.steepest_ramp_ahead(spans, 6.1, 0.0, 0.4) == 0.0  # on its top: not a ramp face
    assert T.steepest_ramp_ahead(spans, 11.8, 0.3, 0.4) == t20 and T.steepest_ramp_ahead(spans, 11.8, -0.3, 0.4) == 0.0
    n10, flat = terrain_normal(t10), np.array([0.0, 0.0, 1.0])
    on_ramp = np.array([2.0, -0.25, 0.0, 2.0, 0.25, 0.0])
    assert SH.height_rate(spans, on_ramp, np.concatenate([n10, n10]), 3.0, 1.0) == pytest.approx(3.0 * math.tan(t10))
    near_top = np.array([5.5, -0.25, 0.0, 5.5, 0.25, 0.0])  # 0.5 m of rise left in the 1 m window
    assert SH.height_rate(spans, near_top, np.concatenate([n10, n10]), 3.0, 1.0) == pytest.approx(1.5 * math.tan(t10))
    assert SH.height_rate(spans, on_ramp, np.concatenate([flat, n10]), 3.0, 1.0) == pytest.approx(1.5 * math.tan(t10))
    # f*_G,x: the flat cones now (0.26), the ramp's cone ahead (0.175) within max(0.3, 0.4 v_x) = 0.4 m
    ls = np.array([100.0, 120.0, 0.0, 0.0])
    before = np.array([0.65, -0.25, 0.0, 0.65, 0.25, 0.0])
    lo, hi = SH.forward_bounds(spans, True, before, 1.0, ls, 0.26, 0.175, 0.4, 0.3)
    r = math.tan(-t10 + math.atan(0.175))  # < 0: the heavier wheel's share binds
    assert (lo, hi) == pytest.approx((-2 * 100.0 * 0.26, 2 * 120.0 * r), rel=1e-12)
    assert SH.forward_bounds(spans, False, before, 1.0, ls, 0.26, 0.175, 0.4, 0.3) == pytest.approx((-52.0, 52.0))
    # standing: the preview's 0.3 m from x = 0.65 ends before the ramp
    assert SH.forward_bounds(spans, True, before, 0.0, ls, 0.26, 0.175, 0.4, 0.3) == pytest.approx((-52.0, 52.0))
