"""QP force distribution against the closed form, cones, torque limits, failures, bad files."""

import numpy as np
import pytest

from lwhr_qp.control.contact_map import closed_form_forces, contact_map, reset_wrench, uncontrollable_moment
from lwhr_qp.control.distribution import build, installed_solvers, make_distributor
from lwhr_qp.control.distribution.qp import CONE_SHRINK, cone_rows, terrain_frames
from lwhr_qp.control.formulation import Formulation, formulation_from_dict, load_formulation
from lwhr_qp.control.model import terrain_normal
from lwhr_qp.errors import ConfigError, InvalidInputError, UnknownSolverError

from .conftest import reachable_qpos
from .geometry import circular_cone_slack, frames_from_geometry, pyramid4_slack

SOLVERS = installed_solvers()
# per-solver tolerance (relative) against the closed form when no cone binds
TOL = {"clarabel": 1e-6, "piqp": 1e-6}


def random_case(rng, lateral=0.0):
    p1 = rng.normal(size=3) * [0.1, 0.05, 0.05] + [0, -0.3, -0.9]
    p2 = rng.normal(size=3) * [0.1, 0.05, 0.05] + [0, 0.3, -0.9]
    w = rng.normal(size=6) * [5, 5, 20, 5, 5, 5] + [0, lateral, 235, 0, 0, 0]
    n1, n2 = terrain_normal(rng.uniform(-0.3, 0.3)), terrain_normal(rng.uniform(-0.3, 0.3))
    return reset_wrench(w, p1, p2), p1, p2, n1, n2


@pytest.mark.parametrize("solver", SOLVERS)
def test_qp_equals_closed_form_when_cones_inactive(solver):
    rng = np.random.default_rng(0)
    d = make_distributor("qp", solver=solver)
    worst = 0.0
    for _ in range(200):
        w, p1, p2, n1, n2 = random_case(rng)
        f = d.solve(w, p1, p2, n1, n2, mu=10.0)
        assert d.last.found and d.last.fallback is None
        cf = closed_form_forces(w, p1, p2)
        worst = max(worst, np.abs(f - cf).max() / np.abs(cf).max())
    assert worst < TOL.get(solver, 1e-6)


def sideways_case(rng):
    """Small mu and a large sideways force: the closed form leaves the cones."""
    p1 = np.array([0.0, -0.3, -0.9]) + rng.normal(size=3) * 0.01
    p2 = np.array([0.0, 0.3, -0.9]) + rng.normal(size=3) * 0.01
    w = reset_wrench(np.array([0, 0, 235.0, 0, 0, 0]) + rng.normal(size=6) * [0, 0, 5, 2, 2, 2], p1, p2)
    w[1] = rng.choice([-1, 1]) * rng.uniform(60, 90)  # f_G,y: sideways, inside the range of G_C
    w = contact_map(p1, p2) @ closed_form_forces(w, p1, p2)
    n = np.array([0, 0, 1.0])
    return w, p1, p2, n, n


@pytest.mark.parametrize(
    "solver", ["proxqp", "osqp", "proxqp-native", "osqp-native"] + [s for s in ("daqp", "quadprog") if s in SOLVERS]
)
def test_cones_active(solver):
    rng = np.random.default_rng(1)
    d = make_distributor("qp", solver=solver)
    auto = make_distributor("auto", solver=solver)
    mu = 0.2
    for _ in range(50):
        w, p1, p2, n1, n2 = sideways_case(rng)
        cf = closed_form_forces(w, p1, p2)
        frames = frames_from_geometry(p1, p2, n1, n2)
        assert pyramid4_slack(cf, frames, mu).min() < -1e-3  # the closed form violates a cone
        f = d.solve(w, p1, p2, n1, n2, mu)
        assert d.last.found
        assert pyramid4_slack(f, frames, mu).min() >= -1e-6
        assert np.linalg.norm(d.last.wrench_residual) > 1.0  # reported: the wrench cannot be met
        np.testing.assert_allclose(d.last.wrench_residual, contact_map(p1, p2) @ f - w, atol=1e-9)
        auto.solve(w, p1, p2, n1, n2, mu)
        assert auto.last.strategy == "qp"
    # and auto keeps the closed form when it is inside
    w, p1, p2, n1, n2 = random_case(rng)
    f = auto.solve(w, p1, p2, n1, n2, mu=2.0)
    assert auto.last.strategy == "closed-form"
    np.testing.assert_array_equal(f, closed_form_forces(w, p1, p2))


def test_auto_switches_exactly_when_closed_form_leaves_cones():
    rng = np.random.default_rng(2)
    auto = make_distributor("auto", solver="proxqp-native")
    switched = 0
    for _ in range(300):
        w, p1, p2, n1, n2 = random_case(rng, lateral=rng.uniform(-80, 80))
        w = contact_map(p1, p2) @ closed_form_forces(reset_wrench(w, p1, p2), p1, p2)
        mu = rng.uniform(0.2, 1.0)
        cf = closed_form_forces(w, p1, p2)
        # inside the shipped pyramid (shrunk by CONE_SHRINK) and the normal-force bounds [0, 500]
        frames = frames_from_geometry(p1, p2, n1, n2)
        normals = [n1 @ cf[:3], n2 @ cf[3:]]
        inside = pyramid4_slack(cf, frames, mu * (1 - CONE_SHRINK)).min() >= -1e-6
        inside = inside and min(normals) >= 0.0 and max(normals) <= 500.0
        auto.solve(w, p1, p2, n1, n2, mu)
        assert auto.last.strategy == ("closed-form" if inside else "qp")
        switched += not inside
    assert 20 < switched < 280


def test_strategy_switch_between_steps():
    rng = np.random.default_rng(3)
    d = make_distributor("closed-form", solver="proxqp")
    w, p1, p2, n1, n2 = random_case(rng)
    d.solve(w, p1, p2, n1, n2, 1.0)
    assert d.last.strategy == "closed-form" and d.last.solver is None
    d.set_strategy("qp")
    d.solve(w, p1, p2, n1, n2, 1.0)
    assert d.last.strategy == "qp" and d.last.solver == "proxqp"
    with pytest.raises(InvalidInputError, match="unknown strategy"):
        d.set_strategy("magic")


def test_torque_limited_keeps_torques_within_limits(lwhr):
    rng = np.random.default_rng(4)
    d = make_distributor("qp", solver="proxqp", formulation="torque_limited")
    free = make_distributor("qp", solver="proxqp")
    exceeded = 0
    for _ in range(60):
        st, T = _torque_map(lwhr, reachable_qpos(rng))
        limit = lwhr.torque_limit * 0.3  # tight, so that limits bind
        d.set_torque_map(T, limit)
        p1, p2 = st.contact_relative_to_com
        n = np.array([0, 0, 1.0])
        w = reset_wrench(np.r_[0, 0, 235.0, rng.normal(size=3) * 20], p1, p2)
        f = d.solve(w, p1, p2, n, n, 1.0)
        assert d.last.found
        assert np.all(np.abs(T @ f) <= limit + 1e-6)
        exceeded += np.any(np.abs(T @ free.solve(w, p1, p2, n, n, 1.0)) > limit + 1e-6)
    assert exceeded > 5  # the limits did bind somewhere


def _torque_map(lwhr, qpos):
    """tau = J^_GC^T f_C = -(J^_BC - J^_BG)^T f, eq. (22); rows in actuator order."""
    q, _ = lwhr.mj_to_pin(qpos, np.zeros(14))
    st = lwhr.state(q, np.zeros(14))
    T = np.zeros((8, 6))
    for i in range(2):
        J_rel = st.J_contact_material[i][:, 6:] - st.J_com[:, 6:]
        T[:, 3 * i : 3 * i + 3] = -J_rel[:, lwhr.v_index - 6].T
    return st, T


@pytest.mark.parametrize("solver", ["proxqp", "osqp", "proxqp-native", "osqp-native", "daqp-native"])
def test_infeasible_f_min_too_high_falls_back(lwhr, solver):
    """Cones and bounds alone are always feasible (f = f_min n); with torque limits a high f_min is not."""
    rng = np.random.default_rng(5)
    base = load_formulation("torque_limited")
    form = Formulation(**{**base.__dict__, "f_min": 2000.0, "f_max": 2500.0})
    d = make_distributor("qp", solver=solver, formulation=form)
    for k in range(3):
        st, T = _torque_map(lwhr, reachable_qpos(rng, rotate_base=False))
        d.set_torque_map(T, lwhr.torque_limit)
        p1, p2 = st.contact_relative_to_com
        n = np.array([0, 0, 1.0])
        w = reset_wrench(np.array([0, 0, 235.0, 1, 2, 3]), p1, p2)
        f = d.solve(w, p1, p2, n, n, 1.0)
        assert np.all(np.isfinite(f))
        assert not d.last.found and "fallback" in d.last.status
        assert d.last.fallback == "projected-closed-form"
        assert d.last.error is not None and d.last.error.problem is d.last.problem
        assert d.fallbacks == k + 1
        # the fallback honours the cones and bounds it can: normal force clamped to f_min
        assert pyramid4_slack(f, frames_from_geometry(p1, p2, n, n), 1.0).min() >= -1e-6
        assert f[2] == pytest.approx(2000.0) and f[5] == pytest.approx(2000.0)


def test_tiny_mu_never_nan_and_failures_are_counted():
    rng = np.random.default_rng(8)
    for solver in ("proxqp", "osqp", "proxqp-native", "osqp-native", "quadprog"):
        d = make_distributor("qp", solver=solver)
        failures = 0
        for _ in range(10):
            w, p1, p2, n1, n2 = random_case(rng)
            f = d.solve(w, p1, p2, n1, n2, mu=1e-9)
            assert np.all(np.isfinite(f))
            frames = frames_from_geometry(p1, p2, n1, n2)
            assert pyramid4_slack(f, frames, 1e-9).min() >= -1e-5  # forces along the normals only
            assert np.linalg.norm(d.last.wrench_residual) > 1.0
            failures += not d.last.found
        assert d.fallbacks == failures


def test_build_is_inspectable():
    rng = np.random.default_rng(6)
    w, p1, p2, n1, n2 = random_case(rng)
    form = load_formulation("wrench_tracking")
    prob = build(form, w, p1, p2, n1, n2, mu=0.7)
    assert prob.P.shape == (6, 6) and prob.G.shape == (2 * 4 + 4, 6)
    G = contact_map(p1, p2)
    assert np.linalg.eigvalsh(G.T @ G).min() < 1e-10  # singular along the internal axle force
    assert np.linalg.cond(prob.P) < 1e3  # the internal-force penalty makes it well conditioned
    # a pyramid facet row for wheel 1: tangential direction minus mu cos(pi/N) n
    # a force on wheel 1 exactly at the pyramid's vertex on t: tangential 1 N along t,
    # normal 1 / (mu (1 - shrink)); it lies on the two facets that meet there
    f_on_facet = np.r_[n1 / (0.7 * (1 - CONE_SHRINK)) + terrain_frames(p1, p2, n1, n2)[0, 0], np.zeros(3)]
    assert (prob.G[:8] @ f_on_facet).max() == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(InvalidInputError, match="output constraint"):
        build(form, np.r_[0, 0, 235.0, 0, 30, 0], p1, p2, n1, n2)


def _free_fx_oracle(F, lam, p1, p2):
    """The ``free_fx`` QP's ``P``, ``q``, ``A`` written out in numpy (x = [f; lambda]): the cost
    1/2 w_int (n . f)^2 + 1/2 |W lambda|^2 - (W^2 lambda_set) . lambda + 1/2 eps |x|^2, n = [-u; u]/sqrt(2),
    and the equalities G_C f - lambda = 0 (13), [p_GO x u; u] . lambda = 0 (17)."""
    r = p2 - p1
    u = r / np.linalg.norm(r)
    n = np.r_[-u, u] / np.sqrt(2.0)
    W2 = np.diag(np.square(F.wrench_weights))
    P = np.zeros((12, 12))
    P[:6, :6] = F.w_int * np.outer(n, n) + F.eps * np.eye(6)
    P[6:, 6:] = W2 + F.eps * np.eye(6)
    q = np.r_[np.zeros(6), -W2 @ lam]
    A = np.zeros((7, 12))
    A[:6, :6], A[:6, 6:] = contact_map(p1, p2), -np.eye(6)
    A[6, 6:9], A[6, 9:] = np.cross((p1 + p2) / 2.0, u), u
    return P, q, A


def test_free_fx_problem_is_the_written_out_qp():
    """build (stages.distribution.free_fx_cost, the compiled step's too) against the free_fx QP written out
    here, at random geometries; the inequalities act on f only."""
    rng = np.random.default_rng(3)
    F = load_formulation("free_fx")
    for _ in range(20):
        w, p1, p2, n1, n2 = random_case(rng)
        set_w = np.r_[0.0, 0.0, w[2:]]
        prob = build(F, set_w, p1, p2, n1, n2, mu=1.0)
        P, q, A = _free_fx_oracle(F, set_w, p1, p2)
        np.testing.assert_allclose(prob.P, P, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(prob.q, q, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(prob.A, A, rtol=1e-13, atol=1e-15)
        assert np.array_equal(prob.b, np.zeros(7)) and np.all(prob.G[:, 6:] == 0.0)


def test_free_fx_redundant_equalities():
    """free_fx: which solvers cope with the rank-deficient equality rows."""
    rng = np.random.default_rng(7)
    w, p1, p2, n1, n2 = random_case(rng)
    set_w = np.r_[0.0, 0.0, w[2:]]
    prob = build(load_formulation("free_fx"), set_w, p1, p2, n1, n2, mu=2.0)
    assert prob.A.shape == (7, 12) and np.linalg.matrix_rank(prob.A) == 6
    coped = {}
    for s in SOLVERS:
        d = make_distributor("qp", solver=s, formulation="free_fx")
        f = d.solve(set_w, p1, p2, n1, n2, 2.0)
        coped[s] = d.last.found
        if d.last.found:
            # with cones inactive the optimiser tracks f_G,y, f_G,z, mu_G exactly and picks the one
            # f_G,x that zeroes the axle moment: u . (mu - p_GO x [fx, 0, fz]) = 0, linear in fx
            u = (p2 - p1) / np.linalg.norm(p2 - p1)
            p_GO = (p1 + p2) / 2
            m0 = uncontrollable_moment(set_w, p1, p2)
            m1 = uncontrollable_moment(set_w + [1, 0, 0, 0, 0, 0], p1, p2) - m0
            lam = set_w + [-m0 / m1, 0, 0, 0, 0, 0]
            assert abs(u @ (lam[3:] - np.cross(p_GO, lam[:3]))) < 1e-9
            # (to the bias of the eps = 1e-6 regulariser: ~1e-6 |lambda|)
            np.testing.assert_allclose(f, closed_form_forces(lam, p1, p2), rtol=1e-5, atol=1e-3)
    # measured: every installed solver copes except (sometimes) quadprog, whose Goldfarb-Idnani
    # active set needs linearly independent equality rows (see make bench / docs for its rate)
    assert {s for s, ok in coped.items() if not ok} <= {"quadprog"}


BAD_FORMULATIONS = {
    "unknown key": ({"formulation": {"name": "x"}, "cost": {"colour": 1}}, "cost.colour"),
    "unknown table": ({"formulation": {"name": "x"}, "extra": {}}, "extra"),
    "negative weight": ({"formulation": {"name": "x"}, "cost": {"w_int": -1.0}}, "cost.w_int"),
    "negative W": (
        {"formulation": {"name": "x"}, "cost": {"wrench_weights": [1, 1, -1, 1, 1, 1]}},
        "cost.wrench_weights[2]",
    ),
    "mu zero": ({"formulation": {"name": "x"}, "friction": {"mu": 0.0}}, "friction.mu"),
    "mu negative": ({"formulation": {"name": "x"}, "friction": {"mu": -0.5}}, "friction.mu"),
    "f_min > f_max": ({"formulation": {"name": "x"}, "friction": {"f_min": 10.0, "f_max": 5.0}}, "friction.f_min"),
    "two facets": ({"formulation": {"name": "x"}, "friction": {"facets": 2}}, "friction.facets"),
    "unknown solver": ({"formulation": {"name": "x", "solver": "gurobo"}}, "formulation.solver"),
}


@pytest.mark.parametrize("case", sorted(BAD_FORMULATIONS))
def test_bad_formulation_files(tmp_path, case):
    import json

    doc, key = BAD_FORMULATIONS[case]
    path = tmp_path / "bad.toml"
    lines = []
    for table, body in doc.items():
        lines.append(f"[{table}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in body.items()]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError) as err:
        load_formulation(path)
    assert str(path) in str(err.value) and key in str(err.value)
    if case == "unknown solver":
        for s in SOLVERS:
            assert s in str(err.value)


def test_unknown_solver_lists_installed():
    with pytest.raises(UnknownSolverError) as err:
        make_distributor("qp", solver="nosuch")
    for s in SOLVERS:
        assert s in str(err.value)


def test_shipped_formulations_load():
    for name in ("wrench_tracking", "torque_limited", "free_fx"):
        f = load_formulation(name)
        assert f.name == name
    assert formulation_from_dict({"formulation": {"name": "x"}}).facets == 4


def test_projection_into_cones_matches_qp_facets():
    """The fallback's projection lands inside the very pyramid the QP uses, keeping the normal force."""
    from lwhr_qp.control.distribution import project_into_cones

    rng = np.random.default_rng(9)
    for _ in range(200):
        w, p1, p2, n1, n2 = random_case(rng, lateral=rng.uniform(-100, 100))
        frames = terrain_frames(p1, p2, n1, n2)
        f = rng.normal(size=6) * 80 + [0, 0, 120, 0, 0, 120]
        mu, facets = rng.uniform(0.05, 1.0), int(rng.integers(3, 9))
        g = project_into_cones(f, frames, mu, facets, 0.0, 500.0)
        assert (cone_rows(frames, mu, facets) @ g).max() <= 1e-9
        # and inside the true, circular cone (every inscribed pyramid is), judged from the geometry
        assert circular_cone_slack(g, frames_from_geometry(p1, p2, n1, n2), mu).min() >= -1e-9
        for i in range(2):
            fn = frames[i, 2] @ f[3 * i : 3 * i + 3]
            assert frames[i, 2] @ g[3 * i : 3 * i + 3] == pytest.approx(min(max(fn, 0.0), 500.0))


@pytest.mark.parametrize("name", ["wrench_tracking", "torque_limited"])
def test_in_place_builder_matches_build(lwhr, name):
    """QPBuilder (preallocated, updated in place, P as one product A^T A) gives the arrays of build()
    to rounding, step after step (G and h exactly: the same float operations)."""
    from lwhr_qp.control.distribution.qp import QPBuilder

    rng = np.random.default_rng(11)
    form = load_formulation(name)
    builder = QPBuilder(form)
    for _ in range(20):
        w, p1, p2, n1, n2 = random_case(rng)
        mu = float(rng.uniform(0.2, 1.5))
        T = lim = None
        if form.torque_limits:
            _, T = _torque_map(lwhr, reachable_qpos(rng, rotate_base=False))
            lim = lwhr.torque_limit
        ref = build(form, w, p1, p2, n1, n2, mu, T, lim)
        got, frames = builder.build(w, p1, p2, n1, n2, mu, T, lim)
        for key in ("G", "h"):
            a, b = getattr(ref, key), getattr(got, key)
            assert a.shape == b.shape and np.array_equal(a, b), key  # exact, not approximately
        for key in ("P", "q"):
            a, b = getattr(ref, key), getattr(got, key)
            assert a.shape == b.shape, key
            np.testing.assert_allclose(b, a, rtol=0, atol=1e-12 * np.abs(a).max(), err_msg=key)
        np.testing.assert_array_equal(np.array(frames), terrain_frames(p1, p2, n1, n2))


def test_quadprog_iterations_read_without_a_spurious_error():
    """quadprog reports ``iterations`` as an array ``[iterations, ...]``: a successful solve carries
    its count and no error (reading it as a scalar raised, and the error was attached to a good answer)."""
    if "quadprog" not in installed_solvers():
        pytest.skip("quadprog not installed")
    d = make_distributor("qp", solver="quadprog")
    p1, p2 = np.array([0.0, -0.3, -0.9]), np.array([0.0, 0.3, -0.9])
    n = np.array([0.0, 0.0, 1.0])
    d.solve(np.array([0.0, 0.0, 235.0, 0.0, 0.0, 0.0]), p1, p2, n, n, 1.0)
    assert d.last.found and d.last.error is None and d.last.iterations >= 1


def test_in_place_builder_with_weights_and_regularisation():
    """Non-unit wrench weights, w_int != 1 and eps > 0 enter A = [W G_C; sqrt(w_int) n; sqrt(eps) I]
    as their square roots: P and q still equal build()'s to rounding (a missing sqrt is O(1) off)."""
    from lwhr_qp.control.distribution.qp import QPBuilder
    from lwhr_qp.control.formulation import Formulation

    base = load_formulation("wrench_tracking")
    form = Formulation(**{**base.__dict__, "wrench_weights": (1.0, 2.0, 0.5, 3.0, 0.1, 1.5), "w_int": 0.3, "eps": 1e-2})
    builder = QPBuilder(form)
    rng = np.random.default_rng(12)
    for _ in range(20):
        w, p1, p2, n1, n2 = random_case(rng)
        ref = build(form, w, p1, p2, n1, n2, 0.7)
        got, _ = builder.build(w, p1, p2, n1, n2, 0.7)
        for key in ("P", "q", "G", "h"):
            a, b = getattr(ref, key), getattr(got, key)
            np.testing.assert_allclose(b, a, rtol=0, atol=1e-12 * np.abs(a).max(), err_msg=key)
