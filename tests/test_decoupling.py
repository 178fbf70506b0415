"""The decoupling study of eq. (28) (lwhr_qp/studies/decoupling.py): its inputs and a short measurement."""

import numpy as np
import pytest

from lwhr_qp.control.controller import Controller
from lwhr_qp.control.model import LwhrModel
from lwhr_qp.errors import InvalidInputError
from lwhr_qp.studies import decoupling as dc


@pytest.fixture(scope="module")
def robot():
    return LwhrModel()


def _home_state(robot):
    q, v = robot.mj_to_pin(dc._qpos(0.5, dc.balanced_knee(robot, 0.5)), np.zeros(14))
    return robot.state(q, v, (0.0, 0.0))


def test_balanced_knee_puts_the_com_above_the_wheels(robot):
    for hip in dc.HIP_PITCHES:
        knee = dc.balanced_knee(robot, hip)
        q, v = robot.mj_to_pin(dc._qpos(hip, knee), np.zeros(14))
        st = robot.state(q, v)
        assert abs(st.com_in_world[0] - st.wheel_centre_in_world[:, 0].mean()) < 1e-9
        # the spawn height puts the wheels' lowest points on the ground
        assert st.wheel_centre_in_world[:, 2] == pytest.approx([0.15, 0.15], abs=1e-9)
    assert dc.balanced_knee(robot, 0.5) == pytest.approx(-0.92, abs=0.01)  # the shipped home posture


def test_offset_adds_the_generalized_jacobian_torques(robot):
    """The study's extra force enters as eq. (27): delta tau = J_C,g^T f_p, J_C,g from (26) written here."""
    st = _home_state(robot)
    f_p = np.array([10.0, 0.0, 0.0, -4.0, 0.0, 0.0])
    taus = []
    for offset in (None, f_p):
        ctrl = Controller(robot, v_desired_mps=0.0)
        ctrl.com_height_desired_m = float(st.com_in_world[2])
        ctrl.position_task_offset_n = offset
        taus.append(ctrl.step(st, 0.0)[0])
    J = st.J_contact_geometric.reshape(6, -1)
    M = st.M
    J_Cg = J[:, 6:] - J[:, :6] @ np.linalg.solve(M[:6, :6], M[:6, 6:])  # eq. (26)
    expected = (J_Cg.T @ f_p)[robot.v_index - 6]
    np.testing.assert_allclose(taus[1] - taus[0], expected, atol=1e-9)
    assert np.abs(expected).max() > 1.0  # a real torque change, not a vacuous zero


def test_com_wrench_by_hand():
    grf = np.array([[1.0, 0.0, 100.0, -2.0, 1.0, 120.0]])
    p = np.array([[[0.1, -0.3, -0.9], [-0.1, 0.3, -0.9]]])
    # p1 x f1 = (-0.3*100 - (-0.9*0), -0.9*1 - 0.1*100, 0.1*0 - (-0.3)*1) = (-30, -10.9, 0.3)
    # p2 x f2 = (0.3*120 - (-0.9)*1, -0.9*(-2) - (-0.1)*120, -0.1*1 - 0.3*(-2)) = (36.9, 13.8, 0.5)
    np.testing.assert_allclose(dc.com_wrench(grf, p)[0], [-1.0, 1.0, 220.0, 6.9, 2.9, 0.8], atol=1e-12)


@pytest.mark.slow
def test_short_measurement_departs_from_eq28(monkeypatch):
    """Half a second of standing, then 20 ms of the extra 10 N: the paper's maps leave their GRF command
    unchanged (f_p does not enter (19)-(22)), yet MuJoCo's measured vertical GRFs drop on both wheels:
    (28) holds for the quasi-static map, not for the dynamics."""
    monkeypatch.setattr(dc, "T_PERTURB_S", 0.5)
    monkeypatch.setattr(dc, "HOLD_S", 0.02)
    r = dc.measure(dc.Case("closed-form", "tuned", 0.5))
    first = r["first"]
    assert all(v == 0.0 for v in first["grf_commanded"].values())
    g = first["grf_measured"]
    assert g["f1z"] == pytest.approx(g["f2z"], abs=1e-6)  # a symmetric posture and force
    assert -10.0 < g["f1z"] < -4.0  # measured at home: about -7 N per 10 N
    assert r["hold_mean"]["grf_commanded"]["f1z"] != 0.0  # ... until the loop reacts to the motion
    assert r["both_wheels_in_contact"]


@pytest.mark.parametrize("bad", [np.zeros(5), np.array([1.0, np.nan, 0.0, 0.0, 0.0, 0.0]), "ten newtons"])
def test_a_bad_offset_is_a_one_line_error_naming_it(robot, bad):
    st = _home_state(robot)
    ctrl = Controller(robot, v_desired_mps=0.0)
    ctrl.com_height_desired_m = float(st.com_in_world[2])
    ctrl.position_task_offset_n = bad
    with pytest.raises(InvalidInputError, match="position_task_offset_n must be 6 finite forces") as e:
        ctrl.step(st, 0.0)
    assert "\n" not in str(e.value)
