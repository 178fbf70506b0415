"""The filter estimator's compiled kernels (lwhr_qp.estimation.kernels) against the numpy oracle
(tests/filter_oracle.py: np.linalg.solve, Pinocchio's forwardKinematics / getVelocity /
getJointJacobian): the small solves on random systems, each step on random inputs, and whole periods
on 500 recorded measurements of a ``robot``-realism run on the paper course (tests/data)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from lwhr_qp.control.model import LwhrModel
from lwhr_qp.control.stages import jit as J
from lwhr_qp.estimation import FilterEstimator
from lwhr_qp.estimation import kernels as K
from lwhr_qp.estimation.attitude import MahonyFilter
from lwhr_qp.estimation.legs import LegSensor
from lwhr_qp.estimation.linear_kf import LinearKF
from lwhr_qp.sim import RunConfig, controller_terrain
from lwhr_qp.terrain import load_course

from . import filter_oracle as O

DATA = Path(__file__).parent / "data" / "filter_inputs.npz"
FIELDS = ("gyro", "accel", "joint_pos", "joint_vel", "joint_torque")
TOL = 1e-9


@pytest.fixture(scope="module", autouse=True)
def compiled():
    if not J.ensure():
        pytest.skip("numba is not available: the kernels run as Python")


@pytest.fixture(scope="module")
def model():
    return LwhrModel()


@pytest.fixture(scope="module")
def recorded():
    z = np.load(DATA)
    rows = range(len(z["t"]))
    return [SimpleNamespace(t=float(z["t"][k]), **{f: z[f][k].astype(float) for f in FIELDS}) for k in rows]


def _spd(rng, m):
    A = rng.normal(size=(m, m))
    return A @ A.T + m * np.eye(m)


def test_cholesky_solve_equals_numpy():
    rng = np.random.default_rng(0)
    for m in (1, 2, 3, 4):
        for k in (1, 3, 8):
            S, B = _spd(rng, m), rng.normal(size=(m, k))
            X = np.zeros((m, k))
            assert K.cholesky_solve(S, B, m, k, np.zeros((m, m)), X)
            np.testing.assert_allclose(X, np.linalg.solve(S, B), rtol=1e-12, atol=1e-12)
    assert not K.cholesky_solve(-np.eye(2), np.ones((2, 1)), 2, 1, np.zeros((2, 2)), np.zeros((2, 1)))


def test_kf_steps_equal_numpy():
    """Prediction, then gated 4-row and ungated 1-row updates, taken and skipped, on random states."""
    rng = np.random.default_rng(1)
    for trial in range(20):
        kf = LinearKF(accel_noise=0.3, ground_walk=1.0)
        x, P = rng.normal(size=8), _spd(rng, 8) * 1e-2
        kf.x[:], kf.P[:] = x, P
        a, dt = rng.normal(size=3), 1e-3 * (1 + trial % 3)
        kf.predict(a, dt)
        x, P = O.kf_predict(x, P, a, dt, 0.09, 1e-6, 1.0)
        np.testing.assert_allclose(kf.P, P, rtol=TOL, atol=1e-15)
        H = np.zeros((4, 8))
        H[0:3, 3:6], H[3, 2], H[3, 6 + trial % 2] = np.eye(3), 1.0, -1.0
        y = H @ x + rng.normal(size=4) * (0.01 if trial % 4 else 3.0)  # every 4th an outlier
        Rm = np.diag([0.05**2] * 3 + [0.005**2])
        taken = kf.update(H, y, Rm, gate=25.0)
        x, P, skipped, taken_o = O.kf_update(x, P, 0, H, y, Rm, 25.0)
        assert taken == taken_o and kf.skipped == skipped
        Hg = np.zeros((1, 8))
        Hg[0, 6] = 1.0
        assert kf.update(Hg, np.array([0.1]), np.array([[0.005**2]]))
        x, P, _, _ = O.kf_update(x, P, 0, Hg, np.array([0.1]), np.array([[0.005**2]]))
        np.testing.assert_allclose(kf.x, x, rtol=TOL, atol=TOL)
        np.testing.assert_allclose(kf.P, P, rtol=TOL, atol=1e-15)


def test_mahony_step_equals_numpy():
    rng = np.random.default_rng(2)
    for _ in range(20):
        f = MahonyFilter(kp=0.5, ki=0.05, accel_band=0.25)
        q0 = rng.normal(size=4)
        f.reset(q0, rng.normal(size=3) * 0.01)
        quat, bias = f.quat.copy(), f.bias.copy()
        gyro, accel = rng.normal(size=3), np.array([0.0, 0.0, 9.81]) + rng.normal(size=3)
        f.update(gyro, accel, 1e-3)
        quat, bias = O.mahony(quat, bias, gyro, accel, 1e-3, 0.5, 0.05, 0.25)
        np.testing.assert_allclose(f.quat, quat, rtol=0, atol=1e-14)
        np.testing.assert_allclose(f.bias, bias, rtol=0, atol=1e-15)


def test_legs_equal_pinocchio_on_recorded_inputs(model, recorded):
    """Contact points, odometry and leg forces from the compiled legs against Pinocchio's
    getVelocity and getJointJacobian with np.linalg.solve, on the recorded encoders and torques."""
    legs, data = LegSensor(model), model.model.createData()
    rng = np.random.default_rng(3)
    for meas in recorded[::25]:
        quat = rng.normal(size=4) * [1.0, 0.05, 0.05, 0.3]
        quat /= np.linalg.norm(quat)
        rate, normals = rng.normal(size=3), np.tile((0.0, 0.0, 1.0), (2, 1))
        normals[0] = (-np.sin(0.2), 0.0, np.cos(0.2))
        legs.set_state(quat, rate, meas.joint_pos, meas.joint_vel)
        legs.kinematics(normals)
        p, c, vb = O.leg_kinematics(model, data, legs.q, legs.v, normals)
        np.testing.assert_allclose(legs.contact_rel, p, atol=1e-13)
        np.testing.assert_allclose(legs.centre_rel, c, atol=1e-13)
        np.testing.assert_allclose(legs.base_velocity, vb, atol=1e-12)
        acc, jacc, wacc = rng.normal(size=3), rng.normal(size=8), rng.normal(size=3)
        legs.contact_forces(acc, meas.joint_torque, jacc, wacc)
        a = np.zeros(model.nv)
        a[0:3], a[3:6], a[model.v_index] = acc, wacc, jacc
        f = O.leg_forces(model, data, legs.q, legs.v, a, p, meas.joint_torque)
        np.testing.assert_allclose(legs.force, f, rtol=1e-10, atol=1e-9)


def _replay(est, recorded):
    out = []
    for meas in recorded:
        st = est.update(meas)
        out.append(np.concatenate([st.q, st.v, est.contact, est.normal_force, [est.height_m]]))
    return np.array(out)


def _oracle(model, est, recorded):
    o, out = O.OracleFilter(model, est.settings, est.map), []
    for meas in recorded:
        q, v = o.update(meas)
        out.append(np.concatenate([q, v, o.contact, o.normal_force, [o.height_m]]))
    return np.array(out)


@pytest.mark.parametrize("knowledge", ["noisy-map", "none"])
def test_filter_periods_equal_the_oracle_on_recorded_inputs(model, recorded, knowledge):
    """500 periods of the robot preset's measurements: the estimate (q, v), the contact, the normal
    forces and the height agree with the numpy oracle within 1e-9 (forces: relative)."""
    realism = RunConfig(load_course("paper"), realism="robot", duration_s=0.1).realism
    terrain = controller_terrain(load_course("paper").for_robot(model.robot), knowledge, realism.noisy_map)
    est = FilterEstimator(model, 1e-3, terrain=terrain)
    got = _replay(est, recorded)
    want = _oracle(model, est, recorded)
    n = model.nq + model.nv
    np.testing.assert_allclose(got[:, :n], want[:, :n], rtol=0, atol=TOL)
    np.testing.assert_array_equal(got[:, n : n + 2], want[:, n : n + 2])
    np.testing.assert_allclose(got[:, n + 2 : n + 4], want[:, n + 2 : n + 4], rtol=TOL, atol=TOL)
    np.testing.assert_allclose(got[:, -1], want[:, -1], rtol=0, atol=TOL)
    assert 0.0 < want[:, n : n + 2].mean() < 1.0  # the contact changes in the window


def test_uncompiled_filter_equals_compiled(model, recorded):
    """The kernels as Python (the stages' uncompiled form) give the compiled estimate."""
    terrain = load_course("paper").for_robot(model.robot).terrain_map()
    got = _replay(FilterEstimator(model, 1e-3, terrain=terrain), recorded[:40])
    with J.uncompiled():
        want = _replay(FilterEstimator(model, 1e-3, terrain=terrain), recorded[:40])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
