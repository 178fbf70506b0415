"""The failure and switching policy of ``ForceDistributor``, judged from the geometry.

Cone and bound checks use ``tests/geometry.py`` (written from the contact geometry), and
torques eq. (22) written out on the Pinocchio Jacobians; the package's cone rows, margins
and torque maps are not used.
"""

import numpy as np
import pytest
import qpsolvers

from lwhr_qp.control.contact_map import reset_wrench
from lwhr_qp.control.distribution import make_distributor, project_into_cones
from lwhr_qp.control.formulation import Formulation, load_formulation

from .conftest import reachable_qpos
from .geometry import frames_from_geometry as _frames_from_geometry
from .geometry import normal_forces as _normals
from .geometry import pyramid4_slack as _pyramid4_slack
from .geometry import unit as _unit


def _state_and_torque_map(lwhr, qpos):
    """``tau = T f``: eq. (22), ``tau_G = J^_GC^T f_C`` with ``f_C = -f`` and ``J^_GC = J^_BC - J^_BG``."""
    q, _ = lwhr.mj_to_pin(qpos, np.zeros(14))
    st = lwhr.state(q, np.zeros(14))
    pm = lwhr.model
    cols = [pm.joints[pm.getJointId(n)].idx_v for n in ("right_hip_roll", "right_hip_pitch", "right_knee",
            "right_wheel", "left_hip_roll", "left_hip_pitch", "left_knee", "left_wheel")]  # fmt: skip
    T = np.zeros((8, 6))
    for i in range(2):
        J_GC = st.J_contact_material[i] - st.J_com
        T[:, 3 * i : 3 * i + 3] = -J_GC[:, cols].T
    return st, T


def test_auto_hands_torque_violations_to_the_qp(lwhr):
    """``auto`` with a torque-limited formulation: a closed form inside every cone but over a torque
    limit is not accepted; the QP answers, within the limits."""
    rng = np.random.default_rng(11)
    auto = make_distributor("auto", solver="proxqp", formulation="torque_limited")
    mu = 1.0
    cf_inside_but_over = 0
    for _ in range(40):
        st, T = _state_and_torque_map(lwhr, reachable_qpos(rng))
        limit = lwhr.torque_limit * 0.3
        auto.set_torque_map(T, limit)
        p1, p2 = st.contact_relative_to_com
        n = np.array([0.0, 0.0, 1.0])
        frames = _frames_from_geometry(p1, p2, n, n)
        w = reset_wrench(np.r_[0, 0, 235.0, rng.normal(size=3) * 20], p1, p2)
        f = auto.solve(w, p1, p2, n, n, mu)
        assert np.all(np.abs(T @ f) <= limit + 1e-6), (auto.last.strategy, T @ f, limit)
        assert np.all(_pyramid4_slack(f, frames, mu) >= -1e-6)
        # what the closed form alone would have given
        cf = make_distributor("closed-form").solve(w, p1, p2, n, n, mu)
        if np.all(_pyramid4_slack(cf, frames, mu) > 1e-6) and np.any(np.abs(T @ cf) > limit + 1e-6):
            cf_inside_but_over += 1
            assert auto.last.strategy == "qp"
    assert cf_inside_but_over >= 5  # the case under test did occur


def test_projection_clamps_normal_force_to_both_bounds():
    """The fallback projection: normal force into [f_min, f_max], tangential force scaled into the pyramid."""
    p1, p2 = np.array([0.02, -0.3, -0.9]), np.array([-0.01, 0.3, -0.88])
    n1, n2 = _unit([-0.2, 0.0, 1.0]), np.array([0.0, 0.0, 1.0])
    frames = _frames_from_geometry(p1, p2, n1, n2)
    mu, f_min, f_max = 0.6, 10.0, 500.0
    # wheel 1: 800 N normal (above f_max), 600 N along t (outside the pyramid); wheel 2: 2 N normal (below f_min)
    f = np.r_[800.0 * n1 + 600.0 * frames[0][0], 2.0 * n2 + 5.0 * frames[1][1]]
    out = project_into_cones(f, np.array(frames), mu, 4, f_min, f_max)
    fn = _normals(out, frames)
    assert fn[0] == pytest.approx(f_max) and fn[1] == pytest.approx(f_min)
    assert np.all(_pyramid4_slack(out, frames, mu) >= -1e-6)
    # the tangential part keeps its direction
    t1 = out[:3] - fn[0] * frames[0][2]
    assert t1 @ frames[0][0] > 0 and abs(t1 @ frames[0][1]) < 1e-9


@pytest.mark.parametrize("solver", ["proxqp", "proxqp-native"])
def test_infeasible_qp_falls_back_below_f_max(lwhr, solver):
    """Infeasible (torque limits near zero with f_min > 0): the fallback's normal forces lie in [f_min, f_max]
    even where the closed form asks for more than f_max = 50 N."""
    rng = np.random.default_rng(12)
    base = load_formulation("torque_limited")
    form = Formulation(**{**base.__dict__, "f_min": 40.0, "f_max": 50.0})
    d = make_distributor("qp", solver=solver, formulation=form)
    for _ in range(3):
        st, T = _state_and_torque_map(lwhr, reachable_qpos(rng, rotate_base=False))
        d.set_torque_map(T, lwhr.torque_limit * 1e-3)
        p1, p2 = st.contact_relative_to_com
        n = np.array([0.0, 0.0, 1.0])
        frames = _frames_from_geometry(p1, p2, n, n)
        w = reset_wrench(np.array([0, 0, 235.0, 1.0, 2.0, 3.0]), p1, p2)
        cf = make_distributor("closed-form").solve(w, p1, p2, n, n, 1.0)
        assert _normals(cf, frames).max() > 60.0  # the clamp to f_max has work to do
        f = d.solve(w, p1, p2, n, n, 1.0)
        assert not d.last.found and d.last.fallback == "projected-closed-form"
        fn = _normals(f, frames)
        assert np.all(fn <= 50.0 + 1e-9) and np.all(fn >= 40.0 - 1e-9), fn
        assert np.all(_pyramid4_slack(f, frames, 1.0) >= -1e-9)


def _case():
    p1, p2 = np.array([0.01, -0.3, -0.9]), np.array([0.0, 0.3, -0.9])
    w = reset_wrench(np.array([0.0, 0.0, 235.0, 2.0, -3.0, 1.0]), p1, p2)
    n = np.array([0.0, 0.0, 1.0])
    return w, p1, p2, n, n


def test_solver_claiming_success_with_an_infeasible_answer_is_rejected(monkeypatch):
    """``found`` alone is not enough: an answer that breaks the constraints falls back and is counted."""
    w, p1, p2, n1, n2 = _case()
    frames = _frames_from_geometry(p1, p2, n1, n2)
    bad = np.array([300.0, 0.0, 100.0, 0.0, 0.0, 135.0])  # wheel 1: |f_t| = 3 f_n, far outside mu = 1

    def lying_solver(problem, solver=None, **kwargs):
        return qpsolvers.Solution(problem, x=bad.copy(), found=True)

    monkeypatch.setattr(qpsolvers, "solve_problem", lying_solver)
    d = make_distributor("qp", solver="proxqp")
    f = d.solve(w, p1, p2, n1, n2, 1.0)
    assert not d.last.found and d.fallbacks == 1 and "fallback" in d.last.status
    assert d.last.primal_residual > 1.0
    assert np.all(_pyramid4_slack(f, frames, 1.0) >= -1e-9)
    assert not np.allclose(f, bad)


def test_solver_reporting_failure_is_not_trusted_even_if_its_x_is_feasible(monkeypatch):
    """A solver that says "not found" is a failure, even when its x happens to satisfy the constraints."""
    w, p1, p2, n1, n2 = _case()
    good = make_distributor("closed-form").solve(w, p1, p2, n1, n2, 1.0)  # inside every cone here

    def unsure_solver(problem, solver=None, **kwargs):
        return qpsolvers.Solution(problem, x=good.copy(), found=False)

    monkeypatch.setattr(qpsolvers, "solve_problem", unsure_solver)
    d = make_distributor("qp", solver="proxqp")
    d.solve(w, p1, p2, n1, n2, 1.0)
    assert d.last.primal_residual <= 1e-9  # its x is feasible ...
    assert not d.last.found and d.fallbacks == 1  # ... and still counted as a failure
    assert d.last.error is not None and d.last.error.problem is d.last.problem

