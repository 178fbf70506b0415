"""Robot description files (models/robots/*.toml): validation, the generated models, the gain rule,
and the shipped second robot on the paper course through the CLI and the API."""

import json
import math
import re

import mujoco
import numpy as np
import pytest

import lwhr_qp
from lwhr_qp import params as P
from lwhr_qp.cli import main
from lwhr_qp.controller import GAIN_SETS
from lwhr_qp.errors import ConfigError
from lwhr_qp.model import LwhrModel
from lwhr_qp.robot import ROBOT_DIR, gain_ratios, load_robot, robot_model_dir, scale_gains
from lwhr_qp.terrain import load_course

LARGE = ROBOT_DIR / "lwhr_large.toml"


@pytest.fixture(scope="module")
def large():
    return LwhrModel(robot=LARGE)


def test_params_are_the_shipped_file():
    rb = load_robot("lwhr")
    assert (P.H_B, P.W_B, P.L, P.R, P.BODY_DEPTH, P.WHEEL_WIDTH) == (0.4, 0.6, 0.5, 0.15, 0.3, 0.04)
    assert (P.M_B, P.M_L, P.M_W) == (15.0, 1.5, 1.5) and P.I_B == (0.65, 0.5, 0.25)
    assert P.I_W_TRANSVERSE == pytest.approx(1.5 * 0.15**2 / 2 + 1.5 * 0.04**2 / 12, abs=1e-15)  # the ring's
    assert rb == P.ROBOT and P.HOME_LEG_Q == (0.0, 0.5, -0.92, 0.0)
    depth = 0.2 + 0.5 * math.cos(0.5) + 0.5 * math.cos(0.5 - 0.92)
    assert P.HOME_BASE_HEIGHT == pytest.approx(depth + 0.15, abs=1e-12)
    assert robot_model_dir(rb) == LwhrModel().mjcf_path.parent  # the shipped models/lwhr/


def _lines_without(path, key):
    return "".join(line for line in path.read_text().splitlines(keepends=True) if not line.startswith(f"{key} ="))


BAD_ROBOTS = {
    "missing key": (lambda t: _lines_without(LARGE, "R"), "geometry.R", "required"),
    "negative mass": (lambda t: t.replace("m_l = 3.0", "m_l = -3.0"), "mass.m_l", "> 0"),
    "zero radius": (lambda t: t.replace("R = 0.225", "R = 0.0"), "geometry.R", "> 0"),
    "triangle inequality": (lambda t: t.replace("I_w = [0.0768375, 0.0768375, 0.151875]",
                                                "I_w = [0.0004, 0.0004, 0.03375]"), "inertia.I_w", "triangle"),
    "unknown key": (lambda t: t.replace("m_w = 3.0", "m_w = 3.0\nm_x = 1.0"), "mass.m_x", "unknown"),
    "not a number": (lambda t: t.replace("L = 0.75", 'L = "long"'), "geometry.L", "finite"),
    "home outside range": (lambda t: t.replace("leg = [0.0, 0.5, -0.92, 0.0]", "leg = [0.0, 0.5, 0.3, 0.0]"),
                           "home.leg[2]", "joints.knee"),
    "empty range": (lambda t: t.replace("knee = [-2.6, 0.0]", "knee = [0.0, -2.6]"), "joints.knee", "below"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(BAD_ROBOTS))
def test_bad_robot_file_names_the_key(case, tmp_path, capsys):
    edit, key, why = BAD_ROBOTS[case]
    f = tmp_path / "bad.toml"
    f.write_text(edit(LARGE.read_text()))
    with pytest.raises(ConfigError) as exc:
        load_robot(f)
    assert exc.value.key == key and why in exc.value.why and exc.value.source == str(f)
    out = tmp_path / "o"
    assert main(["run", "--quiet", "--duration", "0.01", "--robot", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(f) in err and f"'{key}'" in err, err
    assert not (out / "metrics.json").exists()
    with pytest.raises(ConfigError):
        lwhr_qp.run(course="flat", duration=0.01, robot=f)


def test_second_robot_models_scale_as_described(large):
    """1.5x lengths, 2x masses, 4.5x inertias: the generated URDF and MJCF agree with that by hand."""
    paper = LwhrModel()
    assert large.mass_kg == pytest.approx(2 * paper.mass_kg, rel=1e-12)
    assert large.robot.home_base_height == pytest.approx(1.5 * P.HOME_BASE_HEIGHT, rel=1e-12)
    m = mujoco.MjModel.from_xml_path(str(large.mjcf_path))
    wheel = m.geom("right_wheel_collision")
    assert wheel.size[0] == pytest.approx(0.225) and m.body_subtreemass[1] == pytest.approx(48.000004)
    assert m.actuator("right_knee").ctrlrange.tolist() == [-360.0, 360.0]
    # the same posture, every length 1.5x: each joint placement in the base frame scales by 1.5
    q0, v0 = paper.mj_to_pin(paper.neutral_home(), np.zeros(14))
    q1, v1 = large.mj_to_pin(large.neutral_home(), np.zeros(14))
    p0, p1 = paper.joint_placements(q0), large.joint_placements(q1)
    for name in p0:
        np.testing.assert_allclose(p1[name] - q1[:3], 1.5 * (p0[name] - q0[:3]), atol=1e-12, err_msg=name)
    # centroidal inertia about the CoM: every mass 2x, every distance 1.5x, every body inertia 4.5x
    np.testing.assert_allclose(large.home_centroidal_inertia(), 4.5 * paper.home_centroidal_inertia(), rtol=1e-12)


def test_gain_rule_by_hand(large, tmp_path):
    tuned = GAIN_SETS["tuned"]
    assert scale_gains(tuned, LwhrModel()) is tuned  # the paper's robot: its gains as they are
    g = scale_gains(tuned, large)
    r_m, r_i = gain_ratios(large)
    assert r_m == pytest.approx(2.0, rel=1e-12) and r_i == pytest.approx((4.5, 4.5, 4.5), rel=1e-12)
    assert g.kp_z == pytest.approx(2 * tuned.kp_z) and g.kd_z == pytest.approx(2 * tuned.kd_z)  # (29), 2x mass
    assert g.kp_o == pytest.approx(tuple(4.5 * k for k in tuned.kp_o))  # (30), 4.5x inertia
    assert g.kd_i == pytest.approx(tuple(2 * k for k in tuned.kd_i)) and g.kd_x == pytest.approx(2 * tuned.kd_x)
    assert g.accel_filter_hz == tuned.accel_filter_hz
    m0, m1 = LwhrModel().mass_kg, large.mass_kg  # the height loop's omega_n and zeta are the paper robot's
    assert math.sqrt(g.kp_z / m1) == pytest.approx(math.sqrt(tuned.kp_z / m0), rel=1e-9)
    assert g.kd_z / (2 * math.sqrt(g.kp_z * m1)) == pytest.approx(tuned.kd_z / (2 * math.sqrt(tuned.kp_z * m0)))
    # a heavier body alone: only the mass ratio moves, (15 + 15 + 2 (3 + 1e-6)) / (24 + 2e-6)
    f = tmp_path / "heavy.toml"
    f.write_text((ROBOT_DIR / "lwhr.toml").read_text().replace("m_B = 15.0", "m_B = 30.0"))
    heavy = LwhrModel(robot=f)
    assert gain_ratios(heavy)[0] == pytest.approx(39.000002 / 24.000002, rel=1e-12)
    assert scale_gains(tuned, heavy).kp_z == pytest.approx(100.0 * 39.000002 / 24.000002)


def test_second_robot_compiled_step_is_the_python_step():
    """R and W_w / 2 reach the compiled kernels as inputs: the compiled run equals the Python path on a
    one-wheel panel of the second robot's track (a compile-time 0.15 m would move the contact 7.5 cm)."""
    course = {"course": {"name": "one-wheel", "friction": 1.0, "length": 3.0,
                         "panel": [{"x": 0.1, "slope_deg": 10.0, "length": 0.4, "wheels": "right"}]}}  # fmt: skip
    logs = [lwhr_qp.run(course=course, strategy="qp", duration=1.5, robot=LARGE, speed=2.0).log]
    from lwhr_qp.sim import RunConfig, simulate

    logs.append(simulate(RunConfig(load_course(course), strategy="qp", duration_s=1.5, speed_mps=2.0,
                                   robot=str(LARGE), fast_path=False)).log)  # fmt: skip
    a, b = logs
    assert len(a["t_s"]) == len(b["t_s"])
    assert max(abs(a["clearance_1_m"][0]), abs(a["clearance_2_m"][0])) < 2e-3  # spawned on its wheels (R = 0.225)
    # the right wheel met the panel (its slope fed forward), the left one did not
    assert np.max(a["theta_g1_rad"]) == pytest.approx(math.radians(10.0))
    assert np.max(np.abs(a["theta_g2_rad"])) == 0
    for k in ("com_x_m", "com_z_m", "phi_roll_rad", "grf_cmd_1z_n", "tau_right_knee_nm", "clearance_1_m"):
        np.testing.assert_allclose(np.asarray(a[k], float), np.asarray(b[k], float), atol=1e-8, err_msg=k)


def test_course_panels_follow_the_track():
    c = load_course("paper").for_robot(load_robot(LARGE))
    right = [p for p in c.panels if p.wheels == "right"][0]
    both = [p for p in c.panels if p.wheels == "both"]
    assert sum(right.y_range) / 2 == pytest.approx(-0.45)
    assert all(p.y_range[1] == pytest.approx(0.45 + 0.2) for p in both)
    assert load_course("paper").for_robot(P.ROBOT) == load_course("paper")


def test_second_robot_stands_and_completes_the_paper_course(tmp_path, capsys):
    """Acceptance: through the CLI it stands 10 s and completes the paper course with the closed form;
    through the API it completes it with wbc."""
    out = tmp_path / "stand"
    assert main(["run", "--quiet", "--course", "flat", "--speed", "0", "--duration", "10", "--robot", str(LARGE),
                 "--out", str(out)]) == 0  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    assert not m["fell"] and m["sim_time_s"] == pytest.approx(10.0, abs=1e-6)
    assert max(m["max_abs_orientation_error_deg"].values()) < 1.0 and m["config"]["robot"] == str(LARGE)
    out = tmp_path / "paper"
    assert main(["run", "--quiet", "--robot", str(LARGE), "--strategy", "closed-form", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["completed"] and not m["fell"], m["events"]
    assert re.match(r"completed: CoM passed x = 12\.0 m", m["events"][0])
    r = lwhr_qp.run(course="paper", strategy="wbc", robot="lwhr_large")
    assert r.metrics["completed"] and not r.metrics["fell"], r.metrics["events"]
    assert r.metrics["config"]["robot"] == "lwhr_large"


def test_make_controller_takes_the_robot(large):
    ctrl = lwhr_qp.make_controller(robot="lwhr_large", gains="tuned")
    assert ctrl.model.robot.name == "lwhr_large" and ctrl.gains == scale_gains(GAIN_SETS["tuned"], large)
    paper = lwhr_qp.make_controller(gains="tuned")
    assert ctrl.com_height_desired_m == pytest.approx(1.5 * paper.com_height_desired_m, rel=1e-9)  # CoM at home
    with pytest.raises(lwhr_qp.LwhrError, match="another robot"):
        lwhr_qp.make_controller(robot="lwhr_large", model=LwhrModel())


@pytest.mark.parametrize("command", ["run", "stress", "evaluate", "scan", "compare", "bench", "timing", "demo", "rank"])
def test_every_simulating_command_takes_robot(command, tmp_path, capsys):
    """``--robot`` on every command that simulates; a bad file is one line naming it and its key, before
    any run or output."""
    f = tmp_path / "bad.toml"
    f.write_text(LARGE.read_text().replace("m_B = 30.0", "m_B = -30.0"))
    out = tmp_path / "o"
    extra = [] if command == "demo" else ["--out", str(out)]
    assert main([command, "--robot", str(f), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(f) in err and "'mass.m_B'" in err, err
    assert not out.exists() or not any(out.iterdir())


def test_rank_samples_the_robot_it_is_given(tmp_path):
    """``rank --robot``: the sampled configurations are the given robot's (its home height, its legs), so
    the wheel spacing scales with its body (1.5 x W_B for lwhr_large); the paper robot's samples are
    those of the defaults, number for number."""
    from lwhr_qp.studies.rank import rank_study, sample_configuration

    rng_a, rng_b = np.random.default_rng(4), np.random.default_rng(4)
    qa, sa = sample_configuration(rng_a)
    qb, sb = sample_configuration(rng_b, P.ROBOT)
    assert np.array_equal(qa, qb) and sa == sb and qa[2] == P.HOME_BASE_HEIGHT
    assert main(["rank", "--quiet", "--samples", "20", "--robot", "lwhr_large", "--out", str(tmp_path / "l")]) == 0
    assert main(["rank", "--quiet", "--samples", "20", "--out", str(tmp_path / "p")]) == 0
    large, paper = (json.loads((tmp_path / f / "rank.json").read_text()) for f in ("l", "p"))
    assert large["robot"] == "lwhr_large" and paper["robot"] == "lwhr"
    assert large["min_rank"] == large["max_rank"] == 5  # the axle's deficiency is the kind's, not the size's
    for k in ("min", "max"):
        assert large["wheel_spacing_m"][k] > 1.2 * paper["wheel_spacing_m"][k]
    report, _ = rank_study(20, seed=0)
    assert report["wheel_spacing_m"] == paper["wheel_spacing_m"]
