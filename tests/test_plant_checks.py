"""The runner's compiled checks after each period (lwhr_qp/plant/checks.py) against independent
computations: Pinocchio's roll-pitch-yaw, MuJoCo's warning counters set by hand, a panel's height
from its slope and length, compiled and as Python (stages.jit.uncompiled)."""

import math

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from lwhr_qp.control.stages import jit as J
from lwhr_qp.plant import checks as CK
from lwhr_qp.plant.mujoco_robot import UNSTABLE_WARNINGS, MujocoRobot
from lwhr_qp.terrain import Course, Panel

IDX = np.array([int(w) for w in UNSTABLE_WARNINGS], dtype=np.int64)


@pytest.fixture(params=["compiled", "python"])
def mode(request):
    if request.param == "python":
        with J.uncompiled():
            yield request.param
    else:
        J.ensure()
        yield request.param


def test_roll_pitch_are_pinocchios_rpy(mode):
    rng = np.random.default_rng(4)
    for _ in range(50):
        r, p, y = rng.uniform(-3.0, 3.0), rng.uniform(-1.5, 1.5), rng.uniform(-3.0, 3.0)
        R = pin.rpy.rpyToMatrix(r, p, y)
        roll, pitch = CK.roll_pitch_deg(np.ascontiguousarray(R))
        ref = np.degrees(pin.rpy.matrixToRpy(R))
        assert (roll, pitch) == pytest.approx((ref[0], ref[1]), abs=1e-9)


def test_invalid_names_the_first_warning_then_the_non_finite_state(mode):
    counts = np.zeros(8, dtype=np.int32)
    qpos, qvel = np.ones(15), np.ones(14)
    assert CK.invalid(counts, IDX, qpos, qvel) == 0
    qvel[13] = math.inf
    assert CK.invalid(counts, IDX, qpos, qvel) == CK.NON_FINITE
    counts[int(mujoco.mjtWarning.mjWARN_BADQACC)] = 1  # a warning is named before the non-finite state
    assert CK.invalid(counts, IDX, qpos, qvel) == int(mujoco.mjtWarning.mjWARN_BADQACC) + 1
    counts[int(mujoco.mjtWarning.mjWARN_BADQPOS)] = 3
    assert CK.invalid(counts, IDX, qpos, qvel) == int(mujoco.mjtWarning.mjWARN_BADQPOS) + 1
    qvel[13], counts[:] = math.nan, 0
    assert CK.invalid(counts, IDX, qpos, qvel) == CK.NON_FINITE


def test_check_measures_tilt_and_height_over_a_panel(mode):
    slope, length, x0 = 12.0, 2.0, 0.5
    course = Course(friction=0.8, length=5.0, panels=(Panel(x=x0, slope_deg=slope, length=length, wheels="both"),))
    robot = MujocoRobot(course)
    robot.reset_home()
    d = robot.d
    x = x0 + 0.7  # on the ramp face: the ground is (x - x0) tan(slope) high under the base
    d.qpos[0], d.qpos[2] = x, 1.1
    q = pin.Quaternion(pin.rpy.rpyToMatrix(0.1, -0.2, 0.3))
    d.qpos[3:7] = (q.w, q.x, q.y, q.z)
    mujoco.mj_forward(robot.m, d)
    assert robot.check(0.0) == ""
    roll, pitch, height = robot.fall_terms()
    assert (roll, pitch) == pytest.approx((math.degrees(0.1), math.degrees(-0.2)), abs=1e-9)
    assert height == pytest.approx(1.1 - 0.7 * math.tan(math.radians(slope)), abs=1e-12)
    d.qvel[0] = math.nan
    assert robot.check(0.0) == "non-finite qpos/qvel"
    d.qvel[0] = 0.0
    d.time = 0.5
    assert robot.check(1.0).startswith("simulation time went back from 1.0000 s to 0.5000 s")
