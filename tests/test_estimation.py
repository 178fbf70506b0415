"""The estimators (lwhr_qp.estimation) against independent computations: the Kalman filter on
trajectories with known truth and its covariance in closed form, the attitude filter's convergence
from a known tilt, the wheel odometry against finite differences of a MuJoCo run, and
estimation_error recomputed here."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from lwhr_qp import params as P
from lwhr_qp.control.model import LwhrModel
from lwhr_qp.errors import InvalidInputError
from lwhr_qp.estimation import ERROR_KEYS, EstimationLog, estimation_error, make_estimator
from lwhr_qp.estimation.attitude import MahonyFilter, quat_from_gravity, quat_to_matrix
from lwhr_qp.estimation.legs import LegSensor
from lwhr_qp.estimation.linear_kf import LinearKF
from lwhr_qp.plant.mujoco_robot import MujocoRobot
from lwhr_qp.sim import RunConfig, simulate
from lwhr_qp.terrain import load_course

from .estimation_sensors import MujocoSensors

G = P.GRAVITY_MPS2


# ---------------------------------------------------------------- the Kalman filter
def test_kf_covariance_is_the_double_integrators_closed_form():
    """No measurement: white acceleration noise of density q gives P(t) = q [[t^3/3, t^2/2], [t^2/2, t]]
    per axis (the exact discretisation sums to the continuous solution), and the ground heights'
    variance grows as walk^2 t."""
    kf = LinearKF(accel_noise=0.3, ground_walk=0.2, position_walk=0.0)
    kf.reset(np.zeros(8), np.zeros(8))
    dt, n = 0.002, 500
    for _ in range(n):
        kf.predict(np.zeros(3), dt)
    t, q = n * dt, 0.3**2
    for i in range(3):
        assert kf.P[i, i] == pytest.approx(q * t**3 / 3, rel=1e-9)
        assert kf.P[i, 3 + i] == pytest.approx(q * t**2 / 2, rel=1e-9)
        assert kf.P[3 + i, 3 + i] == pytest.approx(q * t, rel=1e-9)
    assert kf.P[6, 6] == pytest.approx(0.2**2 * t, rel=1e-9)
    assert kf.P[0, 1] == 0.0


def test_kf_follows_constant_acceleration_exactly_without_noise():
    """The prediction integrates a constant acceleration exactly: p0 + v0 t + a t^2 / 2."""
    kf = LinearKF()
    p0, v0, a = np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.1, -0.2]), np.array([1.5, -0.5, 0.25])
    kf.reset(np.r_[p0, v0, 0.0, 0.0], np.full(8, 1e-6))
    dt, n = 0.001, 1000
    for _ in range(n):
        kf.predict(a, dt)
    t = n * dt
    np.testing.assert_allclose(kf.x[0:3], p0 + v0 * t + 0.5 * a * t * t, atol=1e-12)
    np.testing.assert_allclose(kf.x[3:6], v0 + a * t, atol=1e-12)


def test_kf_errors_are_consistent_with_its_covariance():
    """Monte Carlo on a constant-acceleration trajectory: the IMU's acceleration carries white noise,
    the odometry velocity and the legs' height noise of known sigma.  The normalised estimation
    error squared of (p_z, v) averages its dimension (4) within the chi-square band of the runs,
    and the velocity error's RMS is below the odometry's own sigma (the filter averages)."""
    rng = np.random.default_rng(3)
    dt, steps, runs, s_a, s_v, s_h = 0.002, 150, 60, 0.5, 0.05, 0.005
    a_true = np.array([1.0, 0.0, -0.3])
    nees, verr = [], []
    for _ in range(runs):
        kf = LinearKF(accel_noise=s_a * math.sqrt(dt), ground_walk=0.0, position_walk=0.0)  # density of the samples
        p, v, g = np.array([0.0, 0.0, 1.0]), np.zeros(3), 0.0
        kf.reset(np.r_[p, v, g, g], np.array([1e-9, 1e-9, 1e-4, 1e-2, 1e-2, 1e-2, 1e-12, 1e-12]))
        kf.x[2] += rng.normal(0, 1e-2)
        kf.x[3:6] += rng.normal(0, 0.1, 3)
        H = np.zeros((4, 8))
        H[0:3, 3:6], H[3, 2], H[3, 6] = np.eye(3), 1.0, -1.0
        Rm = np.diag([s_v**2] * 3 + [s_h**2])
        for _ in range(steps):
            p = p + v * dt + 0.5 * a_true * dt * dt
            v = v + a_true * dt
            kf.predict(a_true + rng.normal(0, s_a, 3), dt)
            kf.update(H, np.r_[v + rng.normal(0, s_v, 3), p[2] - g + rng.normal(0, s_h)], Rm)
        e = np.r_[kf.x[2] - p[2], kf.x[3:6] - v]
        idx = [2, 3, 4, 5]
        nees.append(float(e @ np.linalg.solve(kf.P[np.ix_(idx, idx)], e)))
        verr.append(float(np.sum((kf.x[3:6] - v) ** 2)))
    mean = float(np.mean(nees))
    band = 3.0 * math.sqrt(2 * 4 / runs)  # chi-square(4) mean 4, variance 8: three sigmas of the mean
    assert abs(mean - 4.0) < 4.0 * band, mean
    assert math.sqrt(np.mean(verr) / 3) < s_v


def test_kf_covariance_stays_symmetric_positive_definite():
    kf = LinearKF()
    H = np.zeros((4, 8))
    H[0:3, 3:6], H[3, 2], H[3, 7] = np.eye(3), 1.0, -1.0
    for _ in range(2000):
        kf.predict(np.zeros(3), 0.001)
        kf.update(H, np.zeros(4), np.diag([1e-6] * 3 + [1e-8]))
    assert np.allclose(kf.P, kf.P.T, atol=1e-15)
    assert np.linalg.eigvalsh(kf.P).min() > 0.0


# ---------------------------------------------------------------- the attitude filter
def _tilt_deg(q_est, R_true):
    """The angle between the estimated and the true "up" seen in the base frame (deg)."""
    u_est, u_true = quat_to_matrix(*q_est)[2], R_true[2]
    return math.degrees(math.acos(min(1.0, float(u_est @ u_true))))


def test_attitude_converges_from_a_known_tilt_at_the_rate_kp():
    """At rest, level, started 10 deg off in roll: the tilt error decays as 10 e^{-kp t} (the
    linearised filter, kp e the only correction; ki = 0)."""
    f = MahonyFilter(kp=2.0, ki=0.0)
    f.reset(quat_from_gravity(np.array([0.0, math.sin(math.radians(10)), math.cos(math.radians(10))]) * G))
    assert _tilt_deg(f.quat, np.eye(3)) == pytest.approx(10.0, abs=1e-9)
    dt = 0.001
    for k in range(1, 1501):
        f.update(np.zeros(3), np.array([0.0, 0.0, G]), dt)
        if k in (500, 1500):
            assert _tilt_deg(f.quat, np.eye(3)) == pytest.approx(10.0 * math.exp(-2.0 * k * dt), rel=0.05)


def test_attitude_estimates_a_constant_gyro_bias():
    """A gyro reading a constant bias on a base at rest, tilted 5 deg in pitch: the bias estimate
    converges to it, and the attitude to the true tilt (not to the bias's integral)."""
    pitch = math.radians(5.0)
    R_true = quat_to_matrix(math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0)
    f_body = R_true.T @ np.array([0.0, 0.0, G])
    bias = np.array([0.01, -0.02, 0.0])
    f = MahonyFilter(kp=2.0, ki=1.0)
    for _ in range(20000):
        f.update(bias, f_body, 0.001)
    np.testing.assert_allclose(f.bias[0:2], bias[0:2], atol=1e-4)
    assert _tilt_deg(f.quat, R_true) < 0.01


# ---------------------------------------------------------------- the legs: odometry against MuJoCo
def _drive(robot, n_steps, kp=2000.0, kd=50.0, wheel_nm=1.0):
    """MuJoCo steps of a PD hold of the legs' home angles and a constant wheel torque; yields after
    each step (the robot rolls forward on both wheels)."""
    m, d = robot.m, robot.d
    home = np.array(P.HOME_LEG_Q * 2)
    qadr = [int(m.jnt_qposadr[m.joint(n).id]) for n in P.JOINT_NAMES]
    dadr = [int(m.jnt_dofadr[m.joint(n).id]) for n in P.JOINT_NAMES]
    act = [int(np.where(m.actuator_trnid[:, 0] == m.joint(n).id)[0][0]) for n in P.JOINT_NAMES]
    for _ in range(n_steps):
        for k, n in enumerate(P.JOINT_NAMES):
            if n.endswith("wheel"):
                d.ctrl[act[k]] = wheel_nm
            else:
                d.ctrl[act[k]] = kp * (home[k] - d.qpos[qadr[k]]) - kd * d.qvel[dadr[k]]
        mujoco.mj_step(m, d)
        yield qadr, dadr


@pytest.fixture(scope="module")
def rolling():
    """A MuJoCo run of 0.3 s on flat ground (_drive: it rolls backward and pitches by some degrees):
    per step, the base position, its quaternion,
    the base rate, the joints, the contact truth and the joint torques."""
    model = LwhrModel()
    robot = MujocoRobot(load_course("flat"), model.mjcf_path, 1e-3)
    robot.reset_home()
    rows = []
    for qadr, dadr in _drive(robot, 300):
        d = robot.d
        mujoco.mj_forward(robot.m, d)
        rows.append((d.qpos[0:3].copy(), d.qpos[3:7].copy(), d.qvel[3:6].copy(), d.qpos[qadr].copy(),
                     d.qvel[dadr].copy(), robot.scan_contacts()[0], d.qfrc_actuator[dadr].copy(),
                     d.qvel[0:3].copy()))  # fmt: skip
    return model, rows


def test_odometry_velocity_matches_finite_differences_of_the_base_position(rolling):
    """The base velocity each rolling wheel implies (LegSensor.kinematics, from the true attitude,
    rate and joints only) against the central difference of MuJoCo's base position."""
    model, rows = rolling
    legs = LegSensor(model)
    flat = np.tile((0.0, 0.0, 1.0), (2, 1))
    errs, speeds = [], []
    for k in range(150, len(rows) - 1):
        _, quat, rate, jp, jv, truth, _, _ = rows[k]
        if truth != (True, True):
            continue
        legs.set_state(quat, rate, jp, jv)
        legs.kinematics(flat)
        fd = (rows[k + 1][0] - rows[k - 1][0]) / 0.002
        errs.append(np.abs(legs.base_velocity - fd).max())
        speeds.append(abs(fd[0]))
    assert len(errs) > 0.9 * (len(rows) - 151) and max(speeds) > 0.1  # in contact, and it does roll
    assert max(errs) < 0.01  # MuJoCo's soft contacts slip a little (2.5 mm/s seen)


def test_leg_force_estimate_carries_the_weight(rolling):
    """The legs' normal forces (LegSensor.contact_forces, from the joint torques) sum to the weight
    less the body's vertical acceleration times the mass, within 10 %, in stance."""
    model, rows = rolling
    legs = LegSensor(model)
    flat = np.tile((0.0, 0.0, 1.0), (2, 1))
    for k in (100, 200, 298):
        _, quat, rate, jp, jv, _, tau, _ = rows[k]
        legs.set_state(quat, rate, jp, jv)
        legs.kinematics(flat)
        a_world = (rows[k + 1][7] - rows[k - 1][7]) / 0.002
        R = quat_to_matrix(*quat)
        legs.contact_forces(R.T @ a_world, tau)
        total = legs.force[:, 2].sum()
        assert total == pytest.approx(model.mass_kg * (G + a_world[2]), rel=0.1)


# ---------------------------------------------------------------- the log's columns and the metrics
def test_estimation_log_angles_and_velocity_agree_with_pinocchio():
    """EstimationLog.columns' roll, pitch, yaw against pinocchio's matrixToRpy, and its world velocity
    against R v."""
    rng = np.random.default_rng(0)
    log = EstimationLog(5)

    class Est:
        pass

    model = LwhrModel()
    est = Est()
    est.state = type("S", (), {})()
    quats, vels = [], []
    for k in range(5):
        qwxyz = rng.normal(size=4)
        qwxyz /= np.linalg.norm(qwxyz)
        q = np.zeros(model.nq)
        q[0:3], q[3:7] = rng.normal(size=3), (*qwxyz[1:], qwxyz[0])
        v = rng.normal(size=model.nv)
        est.state.q, est.state.v = q, v
        est.contact, est.height_m = (1.0, 0.0), 0.7
        log.record(k, est, np.r_[q[0:3], qwxyz], np.r_[rng.normal(size=3), np.zeros(3)])
        quats.append(qwxyz)
        vels.append(v[0:3])
    cols = log.columns(5, lambda x, y: np.zeros_like(x))
    for k in range(5):
        R = pin.Quaternion(*quats[k]).toRotationMatrix()
        rpy = pin.rpy.matrixToRpy(R)
        assert [cols[f"est_{a}_rad"][k] for a in ("roll", "pitch", "yaw")] == pytest.approx(rpy, abs=1e-12)
        assert [cols[f"true_{a}_rad"][k] for a in ("roll", "pitch", "yaw")] == pytest.approx(rpy, abs=1e-12)
        assert [cols[f"est_v{a}_mps"][k] for a in "xyz"] == pytest.approx(R @ vels[k], abs=1e-12)
    assert (cols["est_height_m"] == 0.7).all() and (cols["contact_prop_1"] == 1.0).all()


def test_estimation_error_recomputed_by_hand():
    """Errors chosen so that each key's value is known: roll off 0.01 rad and yaw 0.02 rad on half of
    the periods, the velocity off by (0.03, 0.04, 0), the height off 0.002 m on a quarter, and 3 of 8
    wheel-periods' contact wrong."""
    n = 4
    z = np.zeros(n)
    log = {f"{w}_{a}_rad": z.copy() for a in ("roll", "pitch", "yaw") for w in ("est", "true")}
    log["est_roll_rad"][:2] = 0.01
    log["est_yaw_rad"][:2] = 2 * math.pi + 0.02  # wrapped
    for a, dv in zip("xyz", (0.03, 0.04, 0.0)):
        log[f"est_v{a}_mps"], log[f"true_v{a}_mps"] = z + 1.0 + dv, z + 1.0
    log["est_height_m"], log["true_height_m"] = np.array([1.002, 1.0, 1.0, 1.0]), np.ones(n)
    log["contact_prop_1"], log["contact_prop_2"] = np.array([1.0, 1, 0, 0]), np.array([1.0, 1, 1, 1])
    log["contact_true_1"], log["contact_true_2"] = np.array([1, 1, 1, 1]), np.array([1, 0, 0, 1])
    err = estimation_error(log)
    assert tuple(err) == ERROR_KEYS
    assert err["orientation_rms_deg"] == pytest.approx(math.degrees(math.sqrt(2 * (0.01**2 + 0.02**2) / 4)))
    assert err["velocity_rms_mps"] == pytest.approx(0.05)
    assert err["height_rms_m"] == pytest.approx(math.sqrt(0.002**2 / 4))
    assert err["contact_accuracy"] == pytest.approx(4 / 8)


def test_make_estimator_refuses_bad_names_and_settings():
    model = LwhrModel()
    with pytest.raises(InvalidInputError, match="estimator = 'kalman'"):
        make_estimator("kalman", model, 1e-3)
    with pytest.raises(InvalidInputError, match="kp"):
        make_estimator("filter", model, 1e-3, kp=-1.0)
    with pytest.raises(InvalidInputError, match="unknown settings"):
        make_estimator("filter", model, 1e-3, gain=1.0)
    assert make_estimator("ideal", model, 1e-3, terrain=None).name == "ideal"


def test_filter_tracks_a_mujoco_roll_from_noisy_sensors():
    """The whole filter (attitude, Kalman filter, contact) on a MuJoCo roll (_drive, 0.3 s, flat, no
    map), its sensors read from MuJoCo with white noise (tests/estimation_sensors.py): the estimate
    stays within a few hundredths of a degree, cm/s and mm of MuJoCo's state, and both wheels in
    contact throughout."""
    model = LwhrModel()
    robot = MujocoRobot(load_course("flat"), model.mjcf_path, 1e-3)
    robot.reset_home()
    sensors = MujocoSensors(robot.m, noise={"gyro": 0.005, "accel": 0.05, "joint_pos": 1e-4, "joint_vel": 0.05,
                                            "joint_torque": 0.2}, seed=1)  # fmt: skip
    est = make_estimator("filter", model, 1e-3, terrain=None)
    log = EstimationLog(300)
    truth = []
    for k, _ in enumerate(_drive(robot, 300)):
        est.update(sensors.read(robot.m, robot.d))
        log.record(k, est, robot.d.qpos, robot.d.qvel)
        truth.append(robot.scan_contacts()[0])
    cols = log.columns(300, lambda x, y: np.zeros_like(x))
    cols["contact_true_1"], cols["contact_true_2"] = (np.array([t[i] for t in truth], float) for i in range(2))
    err = estimation_error(cols)
    assert err["orientation_rms_deg"] < 0.2
    assert err["velocity_rms_mps"] < 0.03
    assert err["height_rms_m"] < 0.005
    assert err["contact_accuracy"] > 0.98
    assert abs(cols["true_vx_mps"]).max() > 0.1  # it did move


def test_an_ideal_run_scores_zero_error():
    """The default (ideal) run logs the estimate beside the truth; they agree, so estimation_error's
    first three keys are 0 (to rounding) and contact_accuracy is None (no proprioceptive estimate)."""
    r = simulate(RunConfig(course=load_course("flat"), duration_s=0.05, speed_mps=1.0, settle=False))
    err = r.metrics["estimation_error"]
    assert tuple(err) == ERROR_KEYS
    assert err["orientation_rms_deg"] < 1e-9 and err["velocity_rms_mps"] < 1e-9 and err["height_rms_m"] < 1e-9
    assert err["contact_accuracy"] is None
    np.testing.assert_allclose(r.log["true_height_m"], r.log["est_height_m"], atol=1e-12)
    for i in (1, 2):  # no NaN: the ideal estimator has no contact estimate of its own, its columns are the truth
        np.testing.assert_array_equal(r.log[f"contact_prop_{i}"], r.log[f"contact_true_{i}"].astype(float))


def test_the_figure_draws_each_estimate_beside_its_truth():
    """plot_estimation: four axes; the angle axis's lines are the roll and pitch columns in degrees,
    truth then estimate."""
    from lwhr_qp.estimation.figure import plot_estimation

    n = 50
    t = np.arange(n) * 1e-3
    log = {"t_s": t, "contact_true_1": np.ones(n), "contact_true_2": np.zeros(n)}
    for i, c in enumerate(("roll_rad", "pitch_rad", "yaw_rad", "vx_mps", "vy_mps", "vz_mps", "height_m")):
        log[f"true_{c}"], log[f"est_{c}"] = np.sin(t + i), np.sin(t + i) + 0.01 * (i + 1)
    log["contact_prop_1"], log["contact_prop_2"] = np.ones(n), np.full(n, np.nan)
    fig = plot_estimation(log)
    axes = fig.get_axes()
    assert len(axes) == 4
    lines = axes[0].get_lines()
    np.testing.assert_allclose(lines[0].get_ydata(), np.degrees(log["true_roll_rad"]))
    np.testing.assert_allclose(lines[1].get_ydata(), np.degrees(log["est_roll_rad"]))
    np.testing.assert_allclose(lines[3].get_ydata(), np.degrees(log["est_pitch_rad"]))
    np.testing.assert_allclose(axes[2].get_lines()[1].get_ydata(), log["est_height_m"])


def test_exact_log_equals_the_full_record_of_the_ideal_estimator():
    """EstimationLog(exact=True) records only the truth and rebuilds the estimate from it; the ideal
    estimator's state recorded in full gives the same columns (the base-frame velocity's inverse
    rotation, the quaternion's order)."""
    from types import SimpleNamespace

    rng = np.random.default_rng(5)
    model = LwhrModel()
    est = make_estimator("ideal", model, 1e-3)
    full, exact = EstimationLog(6), EstimationLog(6, exact=True)
    for k in range(6):
        qpos, qvel = model.neutral_home(), rng.normal(size=14)
        quat = rng.normal(size=4)
        qpos[0:3], qpos[3:7] = rng.normal(size=3), quat / np.linalg.norm(quat)
        est.update(SimpleNamespace(t=k * 1e-3, qpos=qpos, qvel=qvel))
        full.record(k, est, qpos, qvel)
        exact.record(k, est, qpos, qvel)
    a, b = full.columns(6, lambda x, y: 0.1 * x), exact.columns(6, lambda x, y: 0.1 * x)
    for c in a:
        np.testing.assert_allclose(b[c], a[c], atol=1e-12, err_msg=c)


def test_kf_gate_skips_an_outlier_but_never_locks_itself_out():
    """A velocity 1 m/s off a prediction known to 1 cm/s is skipped (state unchanged) while its
    squared Mahalanobis norm (1 / 2e-4 = 5000) exceeds the gate; after MAX_SKIPPED skips in
    a row it is taken."""
    from lwhr_qp.estimation.linear_kf import MAX_SKIPPED

    kf = LinearKF()
    kf.reset(np.zeros(8), np.full(8, 1e-4))
    H = np.zeros((1, 8))
    H[0, 3] = 1.0
    R = np.array([[1e-4]])
    for _ in range(MAX_SKIPPED):
        assert not kf.update(H, np.array([1.0]), R, gate=25.0)
        assert kf.x[3] == 0.0
    assert kf.update(H, np.array([1.0]), R, gate=25.0)
    assert kf.x[3] == pytest.approx(0.5)  # equal variances: halfway
    assert kf.update(H, np.array([0.5 + 0.01]), R, gate=25.0)  # an inlier is taken at once


def test_a_delayed_exact_state_is_scored_against_the_truth_now():
    """The ideal estimator behind 20 ms of sensor latency hands the controller a 20 ms old state: its
    estimation_error is that state's error against MuJoCo's truth at the same instant (not the 0 of an
    undelayed ideal run), its contact_accuracy None (no contact estimate of its own), its log finite."""
    r = simulate(RunConfig(course=load_course("paper"), duration_s=1.0, realism={"latency_ms": 20.0}))
    err = r.metrics["estimation_error"]
    assert err["contact_accuracy"] is None
    # accelerating at ~2-3 m/s^2 for 1 s: a 20 ms old velocity is some 4-6 cm/s behind
    assert 0.01 < err["velocity_rms_mps"] < 0.2
    lag = np.asarray(r.log["true_vx_mps"][100:]) - np.asarray(r.log["est_vx_mps"][100:])
    assert np.mean(lag) > 0.0  # the estimate trails the accelerating truth
    for i in (1, 2):
        np.testing.assert_array_equal(r.log[f"contact_prop_{i}"], r.log[f"contact_true_{i}"].astype(float))


def test_ideal_estimator_follows_the_plants_buffers_and_checks_new_ones():
    """The ideal estimator converts the plant's measurement buffers each period (after the first, by the
    bridge alone: they are rewritten in place); a new pair of arrays is checked again (a zero quaternion
    refused). The conversion is checked against Pinocchio's own frame for the base: R(q) = R(qpos)."""
    from lwhr_qp.control.stages import jit as J
    from lwhr_qp.estimation.ideal import IdealEstimator
    from lwhr_qp.plant.mujoco_robot import Measurements

    J.ensure()
    model = LwhrModel()
    est = IdealEstimator(model)
    meas = Measurements.ideal(15, 14)
    rng = np.random.default_rng(3)
    for _ in range(3):  # the same buffers, rewritten: each period's values come through
        quat = rng.normal(size=4)
        meas.qpos[:] = rng.normal(size=15)
        meas.qpos[3:7] = quat / np.linalg.norm(quat)
        meas.qvel[:] = rng.normal(size=14)
        st = est.update(meas)
        w, x, y, z = meas.qpos[3:7]
        R_mj = pin.Quaternion(w, x, y, z).toRotationMatrix()
        assert np.allclose(pin.Quaternion(st.q[3:7]).toRotationMatrix(), R_mj, atol=1e-12)
        assert np.array_equal(st.q[0:3], meas.qpos[0:3])
        assert np.allclose(R_mj @ st.v[0:3], meas.qvel[0:3], atol=1e-12)  # v: the base frame's
    bad = Measurements.ideal(15, 14)  # new arrays with a zero quaternion: refused, naming it
    with pytest.raises(InvalidInputError, match="quaternion"):
        est.update(bad)
