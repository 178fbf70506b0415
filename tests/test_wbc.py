"""The whole-body QP: rigid-body terms against finite differences and RNEA, the rolling
constraint against a rolling wheel, the static limit against the closed form, one step
against MuJoCo, and the formulation file's validation."""

import contextlib

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from lwhr_qp import params as P
from lwhr_qp.control.contact_map import closed_form_forces, reset_wrench
from lwhr_qp.control.stages import jit
from lwhr_qp.control.wbc import LAYOUT, TaskReferences, WholeBodyQP, dynamics_terms, wbc_formulation_from_dict
from lwhr_qp.control.wbc.inplace import StackedTerms
from lwhr_qp.errors import ConfigError
from lwhr_qp.plant.mujoco_robot import wheel_grfs_measured
from lwhr_qp.terrain import load_course


def _trajectory(robot, q0, v0, a0, T, n=400):
    """(q, v) at time T under constant v_dot = a0 in Pinocchio's v (midpoint steps on the manifold)."""
    q, v, dt = q0.copy(), v0.copy(), T / n
    for _ in range(n):
        q = pin.integrate(robot.model, q, (v + 0.5 * dt * a0) * dt)
        v = v + a0 * dt
    return q, v


def _point_velocities(robot, q, v, points_in_wheel):
    """World velocity of points fixed to each wheel body, from Pinocchio's joint velocities."""
    pin.forwardKinematics(robot.model, robot.data, q, v)
    out = []
    for i, jid in enumerate(robot.wheel_joint_id):
        oMi = robot.data.oMi[jid]
        vj = robot.data.v[jid]  # local spatial velocity
        r_local = points_in_wheel[i]
        out.append(oMi.rotation @ (vj.linear + np.cross(vj.angular, r_local)))
    return np.array(out)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_drift_terms_match_finite_differences(lwhr, seed):
    """J v_dot + drift is each point's acceleration: material contact point, wheel centre, CoM."""
    rng = np.random.default_rng(seed)
    q0, _ = lwhr.mj_to_pin(lwhr.neutral_home(), np.zeros(14))
    q0 = pin.integrate(lwhr.model, q0, rng.normal(size=14) * 0.3)
    v0, a0 = rng.normal(size=14) * 2.0, rng.normal(size=14)
    st = lwhr.state(q0, v0)
    terms = dynamics_terms(lwhr, st)
    fast = StackedTerms(lwhr).update(st)  # the control loop's in-place terms, checked the same way
    material = lwhr.points_in_wheel_frame(q0, st.contact_in_world)
    centres = np.zeros((2, 3))
    h = 1e-4
    qp, vp = _trajectory(lwhr, q0, v0, a0, h)
    qm, vm = _trajectory(lwhr, q0, v0, a0, -h)
    for pts, name in ((material, "material"), (centres, "centre")):
        fd = (_point_velocities(lwhr, qp, vp, pts) - _point_velocities(lwhr, qm, vm, pts)) / (2 * h)
        for i, c in enumerate(terms.contacts):
            J, drift = (c.J_material, c.drift_material) if name == "material" else (c.J_centre, c.drift_centre)
            an = J @ a0 + drift
            assert np.abs(an - fd[i]).max() <= 1e-6 * np.abs(an).max(), (name, i, an, fd[i])
            if name == "material":
                an_fast = st.J_contact_material[i] @ a0 + fast.drift_material[i]
            else:
                an_fast = fast.J_centre[i] @ a0 + fast.drift_centre[i]
            assert np.abs(an_fast - fd[i]).max() <= 1e-6 * np.abs(an).max(), (name, i, an_fast, fd[i])

    def vcom(q, v):
        pin.centerOfMass(lwhr.model, lwhr.data, q, v, False)
        return lwhr.data.vcom[0].copy()

    fd = (vcom(qp, vp) - vcom(qm, vm)) / (2 * h)
    an = terms.J_com @ a0 + terms.drift_com
    assert np.abs(an - fd).max() <= 1e-6 * np.abs(an).max()
    assert np.abs(st.J_com @ a0 + fast.drift_com - fd).max() <= 1e-6 * np.abs(an).max()


@pytest.mark.parametrize("speed", [1.0, 3.0])
def test_rolling_acceleration_is_centripetal(lwhr, speed):
    """A robot rolling straight at constant speed on flat ground: the material point in contact
    accelerates at omega^2 R towards the wheel centre, and the constraint's target says so."""
    qpos = lwhr.neutral_home()
    qvel = np.zeros(14)
    qvel[0] = speed  # world-frame base velocity
    omega = speed / P.R
    for k, name in enumerate(P.JOINT_NAMES):
        if name.endswith("wheel"):
            qvel[6 + k] = omega  # about +y: rolling towards +x
    q, v = lwhr.mj_to_pin(qpos, qvel)
    st = lwhr.state(q, v)
    terms = dynamics_terms(lwhr, st)
    fast = StackedTerms(lwhr).update(st)
    for i, c in enumerate(terms.contacts):
        np.testing.assert_allclose(fast.rolling_acceleration[i], omega**2 * P.R * np.array([0.0, 0.0, 1.0]), atol=1e-9)
        np.testing.assert_allclose(c.J_material @ v, 0.0, atol=1e-12)  # rolls: no slip velocity
        expected = omega**2 * P.R * np.array([0.0, 0.0, 1.0])  # up, towards the centre
        np.testing.assert_allclose(c.drift_material, expected, rtol=1e-9, atol=1e-12)  # v_dot = 0 keeps rolling
        np.testing.assert_allclose(c.rolling_acceleration, expected, rtol=1e-9, atol=1e-12)
        assert abs(np.linalg.norm(expected) - 6.6667 * (speed**2)) < 1e-3 * speed**2  # 6.7 m/s^2 at 1 m/s


def _home(course_name="flat"):
    course = load_course(course_name)
    m = course.build_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    mujoco.mj_forward(m, d)
    return m, d


def _standing_refs(st):
    p1, p2 = st.contact_relative_to_com
    wrench = reset_wrench(np.array([0.0, 0.0, st.mass_kg * P.GRAVITY_MPS2, 0.0, 0.0, 0.0]), p1, p2)
    return wrench, TaskReferences(wrench=wrench, contact_force_task_in_world=np.zeros((2, 3)))


def test_static_limit_is_the_closed_form(lwhr):
    """At home, at rest, the whole-body QP's GRFs are the closed form's (within 0.5 N)."""
    m, d = _home()
    q, v = lwhr.mj_to_pin(d.qpos, d.qvel)
    st = lwhr.state(q, v)
    wrench, refs = _standing_refs(st)
    res = WholeBodyQP(lwhr).solve(st, refs, 1.0)
    assert res.found, res.status
    p1, p2 = st.contact_relative_to_com
    np.testing.assert_allclose(res.forces, closed_form_forces(wrench, p1, p2), atol=0.5)
    assert abs(res.forces[2] + res.forces[5] - st.mass_kg * P.GRAVITY_MPS2) < 0.5


def test_solution_satisfies_rnea_and_rolling(lwhr):
    """tau, f and v_dot from the QP satisfy the full dynamics computed by RNEA, independently of M and h."""
    rng = np.random.default_rng(3)
    m, d = _home()
    qvel = np.zeros(14)
    qvel[0] = 1.5
    for k, name in enumerate(P.JOINT_NAMES):
        qvel[6 + k] = 1.5 / P.R if name.endswith("wheel") else rng.normal() * 0.3
    q, v = lwhr.mj_to_pin(d.qpos, qvel)
    st = lwhr.state(q, v)
    _, refs = _standing_refs(st)
    refs = TaskReferences(wrench=refs.wrench, contact_force_task_in_world=np.array([[20.0, 0, 0], [-10.0, 0, 0]]))
    res = WholeBodyQP(lwhr).solve(st, refs, 1.0)
    assert res.found, res.status
    tau_full = pin.rnea(lwhr.model, lwhr.data, q, v, res.v_dot)
    Jf = sum(c.J_material.T @ res.forces[3 * i : 3 * i + 3] for i, c in enumerate(res.terms.contacts))
    gen = tau_full - Jf  # = S^T tau: zero on the base rows, the torques on the joints
    np.testing.assert_allclose(gen[:6], 0.0, atol=1e-6)
    np.testing.assert_allclose(gen[lwhr.v_index], res.tau, atol=1e-6)
    for c in res.terms.contacts:  # rolling rows hold
        np.testing.assert_allclose(c.J_material @ res.v_dot + c.drift_material, c.rolling_acceleration, atol=1e-6)


def _oracle(wbc, st, refs, mu):
    """The readable matrix form (tests/wbc_oracle.py): fresh arrays from the per-task functions."""
    from .wbc_oracle import build_wbc

    terms = dynamics_terms(wbc.robot, st)
    problem, labels = build_wbc(terms, refs, wbc.formulation, mu, inertia_diag=wbc.inertia_diag,
                                posture_joints=wbc._posture, limited_joints=wbc._limited,
                                torque_limit_in_v_order=wbc._tau_limit_v, wheel_radius=wbc.robot.robot.R)  # fmt: skip
    return terms, problem, labels


@pytest.mark.parametrize("compiled", [False, True], ids=["python", "compiled"])
@pytest.mark.parametrize("active", [(True, True), (True, False), (False, True), (False, False)])
def test_in_place_problem_is_the_slow_matrix_form(lwhr, active, compiled):
    """The control loop's in-place problem against the oracle (tests/wbc_oracle.py, fresh arrays
    from the per-task functions): P, q, A, b equal, G and h equal on every row the oracle has (the
    in-place airborne blocks are zero rows with h = 1), and both solve to the same x.  Random states,
    references, contact patterns and friction; the same builder is reused across them, so a row left
    over from the previous pattern fails.  ``compiled``: the row functions compiled by numba
    (stages, lwhr_qp.control.stages.jit), the loop's; else the same functions as Python."""
    import daqp

    rng = np.random.default_rng(11)
    wbc = WholeBodyQP(lwhr)
    q_home, _ = lwhr.mj_to_pin(lwhr.neutral_home(), np.zeros(14))
    patterns = [active, (True, True), active, (not active[0], active[1]), active]
    for k, act in enumerate(patterns):
        q = pin.integrate(lwhr.model, q_home, rng.normal(size=14) * 0.2)
        v = rng.normal(size=14) * 1.5
        th = tuple(rng.uniform(-0.3, 0.3, size=2))
        st = lwhr.state(q, v, th)
        refs = TaskReferences(
            wrench=np.array([5.0, -3.0, 230.0, 2.0, -4.0, 1.0]) + rng.normal(size=6),
            contact_force_task_in_world=rng.normal(size=(2, 3)) * 20,
            contact_active=act,
            ground_height_m=tuple(rng.uniform(-0.1, 0.1, size=2)),
            heading_in_world=(np.cos(0.2 * k), np.sin(0.2 * k), 0.0),
            clearance_m=tuple(rng.uniform(0.0, 0.08, size=2)),
        )
        mu = float(rng.uniform(0.3, 1.2))
        terms, ref, ref_labels = _oracle(wbc, st, refs, mu)
        labels = _build(wbc.builder, wbc._terms.update(st), refs, mu, compiled)
        fast = wbc.builder.problem
        for name in ("P", "q", "A", "b"):
            np.testing.assert_allclose(getattr(fast, name), getattr(ref, name), rtol=1e-12, atol=1e-9, err_msg=name)
        assert labels[:12] == ref_labels[:12]
        keep = [j for j, lab in enumerate(labels[12:]) if not lab.startswith("airborne")]
        assert [labels[12 + j] for j in keep] == ref_labels[12:]
        np.testing.assert_allclose(fast.G[keep], ref.G, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(fast.h[keep], ref.h, rtol=1e-12, atol=1e-9)
        inert = [j for j in range(fast.G.shape[0]) if j not in keep]
        assert len(inert) == 6 * (2 - sum(act))
        assert not np.any(fast.G[inert]) and np.all(fast.h[inert] == 1.0)
        x_ref = _daqp_solve(daqp, ref)
        x_fast = _daqp_solve(daqp, fast)
        np.testing.assert_allclose(x_fast, x_ref, atol=1e-7)
        # the torques the loop applies: T x + h_a against RNEA's, independent of the rows above
        tau_rnea = pin.rnea(lwhr.model, lwhr.data, q, v, x_fast[:14])
        for i in range(2):
            tau_rnea = tau_rnea - st.J_contact_material[i].T @ x_fast[14 + 3 * i : 17 + 3 * i]
        np.testing.assert_allclose(wbc.builder.tau(x_fast), tau_rnea[6:], atol=1e-6)


def _build(builder, terms, refs, mu, compiled):
    """``builder.build`` with the row functions compiled (the loop's), or as Python (stages.jit.uncompiled)."""
    if compiled:
        assert jit.ensure()
        return builder.build(terms, refs, mu)
    with jit.uncompiled():
        return builder.build(terms, refs, mu)


def _close(got, want, what):
    """Equal to 1e-12 of the larger entry (and of 1)."""
    scale = max(1.0, float(np.abs(want).max(initial=0.0)))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * scale, err_msg=what)


@pytest.mark.parametrize("compiled", [False, True], ids=["python", "compiled"])
def test_each_block_is_its_oracle(lwhr, compiled):
    """Block by block, at the rows the layout names: each constraint block's rows and bounds equal
    the oracle's (tests/wbc_oracle.py) to 1e-12, and each task block's share of the cost,
    ``A^T W A`` and ``A^T W b``, equals the oracle task's (its rows may be inert or reordered, its
    cost may not).  Every contact pattern, an airborne wheel held at its takeoff place, random
    states and headings; a block written at another block's rows, or a wrong block, fails here."""
    from . import wbc_oracle as O

    rng = np.random.default_rng(4)
    wbc = WholeBodyQP(lwhr)
    F, B = wbc.formulation, wbc.builder
    q_home, _ = lwhr.mj_to_pin(lwhr.neutral_home(), np.zeros(14))
    for k, act in enumerate([(True, True), (True, False), (False, True), (False, False)] * 2):
        st = lwhr.state(pin.integrate(lwhr.model, q_home, rng.normal(size=14) * 0.2), rng.normal(size=14),
                        tuple(rng.uniform(-0.3, 0.3, size=2)))  # fmt: skip
        refs = TaskReferences(
            wrench=np.array([5.0, -3.0, 230.0, 2.0, -4.0, 1.0]) + rng.normal(size=6),
            contact_force_task_in_world=rng.normal(size=(2, 3)) * 20, contact_active=act,
            ground_height_m=tuple(rng.uniform(-0.1, 0.1, size=2)), heading_in_world=(np.cos(k), np.sin(k), 0.0),
            clearance_m=tuple(rng.uniform(0.0, 0.08, size=2)), takeoff_x_m=tuple(rng.uniform(-0.1, 0.1, size=2)),
        )  # fmt: skip
        mu = float(rng.uniform(0.3, 1.2))
        labels = _build(B, wbc._terms.update(st), refs, mu, compiled)
        t = dynamics_terms(lwhr, st)
        cap = O.one_wheel_cap(t, refs, F, act)
        L = B.layout(act, cap is not None).offsets
        assert labels == B.labels(act, cap is not None)

        def rows(o, n):
            return B.C[o : o + n], B.u[o : o + n]

        constraints = [(L["dynamics"], O.floating_base_dynamics(t), "dynamics")]
        for i in range(2):
            constraints.append((L["rolling"][i], O.rolling(t, i) if act[i] else O.no_force(i), f"wheel {i}"))
        G, h = O.friction_and_normal_bounds(t, F, mu, act, cap)
        down = [i for i in range(2) if act[i]]
        for r, i in enumerate(down):  # the oracle stacks the wheels in contact only
            n = F.facets + 2
            constraints.append((L["cone"][i], (G[r * n : (r + 1) * n], h[r * n : (r + 1) * n]), f"cone {i}"))
        Gt, ht = O.torque_limits(t, wbc._tau_limit_v)
        limits = O.joint_position_limits(t, wbc._limited, F.joint_horizon_s)
        constraints += [(L["tau_max"], (Gt[:8], ht[:8]), "tau_max"), (L["tau_min"], (Gt[8:], ht[8:]), "tau_min"),
                        (L["q_limit"], limits, "q_limit")]  # fmt: skip
        for o, (A_ref, b_ref), what in constraints:
            A_got, b_got = rows(o, len(b_ref))
            _close(A_got, A_ref, what)
            _close(b_got, b_ref, what)
        tasks = list(zip(("wrench", "internal"), O.wrench_tracking(t, refs, F)))
        tasks += [("orientation", O.base_orientation(t, refs, F, wbc.inertia_diag)),
                  ("posture", O.leg_posture(t, F, wbc._posture, act))]  # fmt: skip
        for i in range(2):
            oracle = O.contact_x_acceleration(t, refs, F, i) if act[i] else O.airborne_wheel(t, refs, F, i, P.R)
            tasks.append((("wheel", i), oracle))
        sizes = {"wrench": 6, "internal": 1, "orientation": 3, "posture": 6, "wheel": 4}
        for key, (A_ref, b_ref, w_ref) in tasks:
            name = key if isinstance(key, str) else key[0]
            o = L[name] if isinstance(key, str) else L[name][key[1]]
            n = sizes[name]
            A, b, w = B.At[o : o + n], B.bt[o : o + n], B.wt[o : o + n]
            _close((A.T * w) @ A, (A_ref.T * w_ref) @ A_ref, f"{key}: A^T W A")
            _close((A.T * w) @ b, (A_ref.T * w_ref) @ b_ref, f"{key}: A^T W b")
        n_rows = sum(2 * n if name == "wheel" else n for name, n in sizes.items())
        assert B.At.shape[0] == n_rows  # no task rows outside the blocks checked


def test_warm_proxqp_workspace_matches_daqp(lwhr):
    """proxqp-native (one fixed-shape workspace, warm-started, a cold retry when the warm start fails)
    answers every step of a sequence with contact changes as DAQP does."""
    pytest.importorskip("proxsuite")
    rng = np.random.default_rng(5)
    daqp_qp, prox_qp = WholeBodyQP(lwhr, solver="daqp-native"), WholeBodyQP(lwhr, solver="proxqp-native")
    q_home, _ = lwhr.mj_to_pin(lwhr.neutral_home(), np.zeros(14))
    q, v = q_home, np.zeros(14)
    for k in range(40):  # a slowly moving state, as in the loop, with the contact pattern switching
        q = pin.integrate(lwhr.model, q, rng.normal(size=14) * 0.01)
        v = 0.9 * v + rng.normal(size=14) * 0.1
        st = lwhr.state(q, v)
        act = ((True, True), (True, False), (False, False), (False, True))[(k // 10) % 4]
        refs = TaskReferences(
            wrench=np.array([0.0, 0.0, 235.0, 1.0, -2.0, 0.5]) + rng.normal(size=6),
            contact_force_task_in_world=rng.normal(size=(2, 3)) * 10,
            contact_active=act,
        )
        a, b = daqp_qp.solve(st, refs, 1.0), prox_qp.solve(st, refs, 1.0)
        assert a.found and b.found, (k, b.status)
        np.testing.assert_allclose(b.forces, a.forces, atol=1e-5)
        np.testing.assert_allclose(b.tau, a.tau, atol=1e-5)
    assert prox_qp.fallbacks == 0


def _daqp_solve(daqp, prob):
    C = np.vstack([prob.G, prob.A])
    u = np.concatenate([prob.h, prob.b])
    lo = np.concatenate([np.full(len(prob.h), -1e20), prob.b])
    sense = np.zeros(len(u), dtype=np.int32)
    sense[len(prob.h) :] = 5
    x, _, exitflag, _ = daqp.solve(prob.P, prob.q, C, u, lo, sense)
    assert exitflag >= 1
    return np.asarray(x)


def test_airborne_wheel_has_no_force_and_no_rolling_row(lwhr):
    m, d = _home()
    q, v = lwhr.mj_to_pin(d.qpos, d.qvel)
    st = lwhr.state(q, v)
    wrench, _ = _standing_refs(st)
    refs = TaskReferences(wrench=wrench, contact_force_task_in_world=np.zeros((2, 3)), contact_active=(True, False))
    wbc = WholeBodyQP(lwhr)
    res = wbc.solve(st, refs, 1.0)
    assert res.found
    np.testing.assert_allclose(res.forces[3:], 0.0, atol=1e-9)
    assert "rolling_2" not in res.labels and "no_force_2" in res.labels and "rolling_1" in res.labels
    assert "cone_2" not in res.labels and res.labels.count("airborne_2") == 6  # inert rows, fixed shapes
    # the grounded wheel carries what the dynamics needs; it stays inside its cone (geometry: |f_t| <= mu f_n)
    f1 = res.forces[:3]
    assert f1[2] > 0 and np.hypot(f1[0], f1[1]) <= f1[2] + 1e-6


def test_standing_forces_match_mujoco(lwhr):
    """Closed loop at rest for 0.5 s: the QP's GRFs equal MuJoCo's measured contact forces within 2 N."""
    m, d = _home()
    wbc = WholeBodyQP(lwhr)
    wheel_geoms = (m.geom("right_wheel_collision").id, m.geom("left_wheel_collision").id)
    errs = []
    for k in range(500):
        q, v = lwhr.mj_to_pin(d.qpos, d.qvel)
        st = lwhr.state(q, v)
        _, refs = _standing_refs(st)
        res = wbc.solve(st, refs, 1.0)
        assert res.found
        d.ctrl[:] = res.tau
        mujoco.mj_step(m, d)
        if k >= 100:
            errs.append(np.abs(wheel_grfs_measured(m, d, wheel_geoms).ravel() - res.forces).max())
    assert max(errs) < 2.0, max(errs)


def _pin_vdot_from_mujoco(lwhr, d):
    """MuJoCo qacc -> Pinocchio v_dot (the base linear part is the derivative of the *local* velocity)."""
    R = d.xmat[1].reshape(3, 3)  # base body
    w_local = d.qvel[3:6]
    v_local = R.T @ d.qvel[0:3]
    vd = np.zeros(14)
    vd[0:3] = R.T @ d.qacc[0:3] - np.cross(w_local, v_local)
    vd[3:6] = d.qacc[3:6]
    vd[lwhr.v_index] = d.qacc[6:14]
    return vd


def test_one_step_against_mujoco(lwhr):
    """Rolling at 2 m/s after 0.3 s of closed loop, apply the QP's torques: MuJoCo's accelerations and
    contact forces match the QP's.  Tolerance: MuJoCo's soft contact (solref 0.02 s) lets the wheel
    sink and spring by millimetres, which the rigid rolling rows ignore.  Measured here: 0.16 N,
    0.015 m/s^2 on the base, 0.23 rad/s^2 on the joints; 7 N and 10 rad/s^2 on the first step,
    before the contact has settled from the spawn."""
    m, d = _home()
    for k, name in enumerate(P.JOINT_NAMES):
        if name.endswith("wheel"):
            d.qvel[6 + k] = 2.0 / P.R
    d.qvel[0] = 2.0
    mujoco.mj_forward(m, d)
    wbc = WholeBodyQP(lwhr)
    wheel_geoms = (m.geom("right_wheel_collision").id, m.geom("left_wheel_collision").id)
    for _ in range(300):
        q, v = lwhr.mj_to_pin(d.qpos, d.qvel)
        st = lwhr.state(q, v)
        _, refs = _standing_refs(st)
        res = wbc.solve(st, refs, 1.0)
        d.ctrl[:] = res.tau
        mujoco.mj_step(m, d)
    q, v = lwhr.mj_to_pin(d.qpos, d.qvel)
    st = lwhr.state(q, v)
    _, refs = _standing_refs(st)
    res = wbc.solve(st, refs, 1.0)
    d.ctrl[:] = res.tau
    mujoco.mj_forward(m, d)  # accelerations and contact forces for this state and these torques
    vd = _pin_vdot_from_mujoco(lwhr, d)
    f_mj = wheel_grfs_measured(m, d, wheel_geoms).ravel()
    assert d.qvel[0] > 1.0  # still rolling
    np.testing.assert_allclose(f_mj, res.forces, atol=1.0)  # N, against ~118 N per wheel
    np.testing.assert_allclose(vd[:6], res.v_dot[:6], atol=0.05)  # base, m/s^2 and rad/s^2
    np.testing.assert_allclose(vd[6:], res.v_dot[6:], atol=1.0)  # joints, rad/s^2


@pytest.mark.parametrize(
    "doc, key",
    [
        ({"cost": {"contact_x": -1.0}}, "cost.contact_x"),
        ({"cost": {"orientation": float("nan")}}, "cost.orientation"),
        ({"cost": {"regularisation": 0.0}}, "cost.regularisation"),
        ({"cost": {"wrench_force": 0.0, "wrench_moment": 0.0}}, "cost.wrench_force"),
        ({"cost": {"posture": 1e300}}, "cost.posture"),
        ({"cost": {"posture_pitch_knee_two_wheels": -1.0}}, "cost.posture_pitch_knee_two_wheels"),
        ({"cost": {"orientation_roll_two_wheels": float("inf")}}, "cost.orientation_roll_two_wheels"),
        ({"cost": {"nope": 1.0}}, "cost.nope"),
        ({"friction": {"facets": 20000}}, "friction.facets"),
        ({"friction": {"f_max": -1.0}}, "friction.f_max"),
        ({"limits": {"torque": "yes"}}, "limits.torque"),
        ({"limits": {"joint_horizon_s": 0.0}}, "limits.joint_horizon_s"),
        ({"formulation": {"name": "x", "solver": "no-such-solver"}}, "formulation.solver"),
        ({"extra": {}}, "extra"),
    ],
)
def test_bad_wbc_formulation_names_the_key(doc, key):
    doc = {"formulation": {"name": "bad"}, **doc}
    with pytest.raises(ConfigError) as e:
        wbc_formulation_from_dict(doc, "bad.toml")
    assert e.value.key == key and "bad.toml" in str(e.value)


def test_layout_names_the_variables():
    assert (LAYOUT.v_dot, LAYOUT.f1, LAYOUT.f2, LAYOUT.n) == (slice(0, 14), slice(14, 17), slice(17, 20), 20)


def test_one_wheel_support_is_capped_at_the_closed_form_share(lwhr):
    """Wheel 2 airborne at home: wheel 1 carries at most ``one_wheel_support`` times its closed-form
    normal force (19)-(21), not the whole weight: 0.5 as shipped (docs/WBC.md, "Roll on one wheel"),
    the whole share at 1.0."""
    import dataclasses

    from lwhr_qp.control.wbc.formulation import WbcFormulation, load_wbc_formulation

    m, d = _home()
    q, v = lwhr.mj_to_pin(d.qpos, d.qvel)
    st = lwhr.state(q, v)
    wrench, _ = _standing_refs(st)
    refs = TaskReferences(wrench=wrench, contact_force_task_in_world=np.zeros((2, 3)), contact_active=(True, False))
    p1, p2 = st.contact_relative_to_com
    share = closed_form_forces(wrench, p1, p2)[2]  # flat ground: the normal is +z
    assert 100.0 < share < 130.0  # about half of the 235 N weight
    shipped = load_wbc_formulation()
    assert shipped.one_wheel_support == WbcFormulation.one_wheel_support == 0.5  # the file's and the dataclass's
    for F, k in ((shipped, 0.5), (dataclasses.replace(shipped, one_wheel_support=1.0), 1.0)):
        res = WholeBodyQP(lwhr, formulation=F).solve(st, refs, 1.0)
        assert res.forces[2] == pytest.approx(k * share, abs=1e-3)  # the cap binds: the weight alone would ask 235 N
        i = res.labels.index("support_cap_1") - 12  # inequality rows follow the 12 equality labels
        assert res.problem.h[i] == pytest.approx(k * share, abs=1e-9)


def test_airborne_leg_extends_towards_the_ground(lwhr):
    """A leg 10 cm short of the ground: the touchdown row asks for a downward relative acceleration, and
    the airborne leg's pitch and knee are left out of the posture task."""
    from .wbc_oracle import airborne_wheel, leg_posture

    m, d = _home()
    q, v = lwhr.mj_to_pin(d.qpos, d.qvel)
    st = lwhr.state(q, v)
    wrench, _ = _standing_refs(st)
    wbc = WholeBodyQP(lwhr)
    terms = dynamics_terms(lwhr, st)
    refs = TaskReferences(
        wrench=wrench,
        contact_force_task_in_world=np.zeros((2, 3)),
        contact_active=(False, True),
        ground_height_m=(-0.10, 0.0),
    )
    A, b, w = airborne_wheel(terms, refs, wbc.formulation, 0)
    F = wbc.formulation
    assert b[2] == pytest.approx(F.touchdown_kp * -0.10, rel=1e-6)  # at rest: kp times the 10 cm gap
    A_post, _, _ = leg_posture(terms, F, wbc._posture, (False, True))
    right = [lwhr.model.joints[lwhr.joint_id[f"right_{k}"]].idx_v for k in ("hip_pitch", "knee")]
    assert not np.any(A_post[:, right])  # the right (airborne) leg's pitch and knee are free
    assert A_post.shape[0] == 4  # right hip roll + the left leg's three joints
    res = wbc.solve(st, refs, 1.0)
    x = np.concatenate([res.v_dot, res.forces])
    assert (A @ x)[2] < 0.5 * b[2]  # the QP moves the wheel down relative to the CoM, most of the way


# ---------------------------------------------------------------- the strategy in the closed loop
def _metrics_without_timing(m):
    return {k: v for k, v in m.items() if k not in ("controller_step_us", "real_time_factor", "startup_s", "compile_s")}


def test_wbc_strategy_runs_deterministically():
    """strategy="wbc" through the simulator: torques come from the whole-body QP (its forces are
    logged, not the closed form's), no fallback, and two identical runs give identical metrics."""
    from lwhr_qp.sim import RunConfig, simulate

    # three runs: with ProxSuite 0.8.0 as the solver, 4 of 11 such runs differed in the last bits
    runs = [simulate(RunConfig(load_course("paper"), strategy="wbc", duration_s=0.4)) for _ in range(3)]
    a, b, c = (_metrics_without_timing(r.metrics) for r in runs)
    assert a == b == c
    log = runs[0].log
    assert set(log["strategy"]) == {"wbc"} and set(log["solver"]) == {"daqp-native"}
    assert a["fallbacks"] == 0 and a["solver"] == "daqp-native" and not a["fell"]
    # standing-start: the QP's vertical forces carry the weight and match MuJoCo's within 2 N after 0.1 s
    k = log["t_s"] > 0.1
    for w in (1, 2):
        assert np.abs(log[f"grf_cmd_{w}z_n"][k] - log[f"grf_meas_{w}z_n"][k]).max() < 2.0


def test_wbc_strategy_from_the_cli_and_the_api(tmp_path):
    import json

    from lwhr_qp.cli import main
    from lwhr_qp.control.strategies import STRATEGIES, check_strategy

    assert "wbc" in STRATEGIES and check_strategy("wbc") == "wbc"
    out = tmp_path / "run"
    assert main(["run", "--strategy", "wbc", "--duration", "0.05", "--quiet", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["strategy"] == "wbc" and m["solver"] == "daqp-native"
    bad = tmp_path / "bad.toml"
    bad.write_text('[formulation]\nname = "x"\n[cost]\ncontact_x = -1\n')
    assert main(["run", "--strategy", "wbc", "--formulation", str(bad), "--duration", "0.05", "--quiet",
                 "--out", str(tmp_path / "bad")]) == 2  # fmt: skip
    from lwhr_qp import make_controller

    ctrl = make_controller(strategy="wbc")
    assert ctrl.wbc is not None and ctrl.wbc.formulation.name == "wbc"


@pytest.mark.parametrize("sunk_m, vz", [(0.20, 0.0), (0.25, -0.8), (0.10, -0.8)])
def test_wbc_landing_support_acts_beyond_the_sink_allowance(lwhr, sunk_m, vz):
    """A landing with the CoM ``sunk_m`` below its height target and falling at ``vz``: the wbc step adds
    landing * (K_P max(0, sunk - LANDING_SINK_M) + K_D max(0, -vz)) to f_G,z once the sink exceeds the
    allowance, and nothing before; written from lwhr_qp.control.flight's gains, not its function."""
    from lwhr_qp import make_controller
    from lwhr_qp.control.contact_state import ContactState
    from lwhr_qp.control.flight import KD_LANDING_NSPM, KP_LANDING_NPM
    from lwhr_qp.control.wbc.build import LANDING_SINK_M

    qvel = np.zeros(14)
    qvel[2] = vz  # base (and, with the legs at rest, CoM) vertical velocity
    q, v = lwhr.mj_to_pin(lwhr.neutral_home(), qvel)
    st = lwhr.state(q, v)
    z_com = float(st.com_in_world[2])
    f_z = {}
    for landing in (0.0, 0.5):
        ctrl = make_controller(strategy="wbc", com_height=z_com + sunk_m, model=lwhr)
        contact = ContactState(weights=(1.0, 1.0), clearance_m=(0.0, 0.0), landing=landing)
        _, diag = ctrl.step(st, 0.0, contact)
        f_z[landing] = float(diag.wrench_set[2])
    excess = sunk_m - LANDING_SINK_M
    vz_com = float(st.com_velocity_in_world[2])
    expected = 0.5 * (KP_LANDING_NPM * excess + KD_LANDING_NSPM * max(0.0, -vz_com)) if excess > 0 else 0.0
    assert f_z[0.5] - f_z[0.0] == pytest.approx(expected, abs=1e-6)
    if excess > 0:
        assert expected > 10.0  # the support is a real force here, not a rounding


def test_wbc_task_layer_closed_form_fast_path_equals_the_distributor(lwhr):
    """With ``wbc``, the task layer's closed form (19)-(21) for eq. (23) runs on floats instead of
    through the distributor: its forces, eq. (23)'s targets and the position task equal the
    distributor path's exactly, on moving, tilted states (a recording distributor takes that path)."""
    from lwhr_qp.control.controller import Controller
    from lwhr_qp.control.distribution import make_distributor

    rng = np.random.default_rng(2)
    q_home, _ = lwhr.mj_to_pin(lwhr.neutral_home(), np.zeros(14))
    for _ in range(5):
        q = pin.integrate(lwhr.model, q_home, rng.normal(size=14) * 0.05)
        st = lwhr.state(q, rng.normal(size=14) * 0.5, tuple(rng.uniform(-0.2, 0.2, size=2)))
        out, dists = [], []
        for record in (None, []):
            dist = make_distributor("closed-form")
            dist.record = record
            ctrl = Controller(lwhr, distributor=dist, wbc=WholeBodyQP(lwhr), com_height_desired_m=0.9)
            phi, wrench_set, wrench, _ = ctrl._wrench_task(st, 0.0)
            out.append(ctrl._contact_task(st, phi, wrench_set, wrench))
            dists.append(dist)
        fast, slow = out
        assert dists[0].last is None  # the first took the fast path
        assert dist.last is not None and dist.last.strategy == "closed-form"  # the second took the distributor
        np.testing.assert_array_equal(fast.grf, slow.grf)
        np.testing.assert_array_equal(fast.grf, dist.last.forces)
        np.testing.assert_array_equal(fast.p_x_desired, slow.p_x_desired)
        np.testing.assert_array_equal(fast.position_task_force, slow.position_task_force)
        # and both are the closed form of the re-set wrench at the CoM-relative contacts
        p1, p2 = st.contact_relative_to_com
        np.testing.assert_allclose(fast.grf, closed_form_forces(reset_wrench(wrench_set, p1, p2), p1, p2), atol=1e-9)


@pytest.mark.parametrize("edge_m, ahead", [(0.2, True), (0.6, False)])
def test_wbc_drop_preview_leans_and_steps_forward_before_a_drop(lwhr, edge_m, ahead):
    """The drop preview with ``wbc``: a drop ``edge_m`` ahead of the front contact (a map written here)
    adds ``K_P,o,y * radians(-16)`` to the set pitch moment (31), the QP gets its re-set (18) and
    pitches the base back (nose up: negative about world y), and both targets of (23) move 0.15 m
    forward (the position task (32) by ``K_P,i,x * 0.15``); a drop beyond the 0.4 m preview changes
    nothing."""
    import math

    from lwhr_qp import make_controller
    from lwhr_qp.control.controller import GAIN_SETS
    from lwhr_qp.control.drop_preview import DropPreview

    q, v = lwhr.mj_to_pin(lwhr.neutral_home(), np.zeros(14))
    st = lwhr.state(q, v)
    x_edge = float(st.contact_in_world[:, 0].max()) + edge_m

    def heights(xs, ys):  # level, then 0.2 m down at x_edge
        return np.where(np.asarray(xs, float) < x_edge, 0.0, -0.2)

    out = {}
    for name, preview in (("none", None), ("lean", DropPreview(heights, shift_m=0.0)), ("full", DropPreview(heights))):
        ctrl = make_controller(strategy="wbc", model=lwhr, speed=3.0)
        ctrl.drop_preview = preview
        seen, solve = [], ctrl.wbc.solve
        ctrl.wbc.solve = lambda s, refs, mu, _solve=solve, _seen=seen: (_seen.append(refs), _solve(s, refs, mu))[1]
        _, diag = ctrl.step(st, 0.0)
        res = ctrl.wbc.last
        assert res.found, res.status
        out[name] = (diag, seen[0], st.base_rotation @ res.v_dot[3:6])
    none, lean, full = out["none"], out["lean"], out["full"]
    bias = GAIN_SETS["tuned"].kp_o[1] * math.radians(-16.0) if ahead else 0.0
    np.testing.assert_allclose(lean[0].wrench_set - none[0].wrench_set, [0, 0, 0, 0, bias, 0], atol=1e-9)
    p1, p2 = st.contact_relative_to_com
    for diag, refs, _ in out.values():  # the QP tracks the re-set of the (biased) set wrench
        np.testing.assert_allclose(refs.wrench, reset_wrench(diag.wrench_set, p1, p2), atol=1e-9)
    shift = 0.15 if ahead else 0.0
    np.testing.assert_allclose(full[0].p_x_desired - lean[0].p_x_desired, [shift, shift], atol=1e-12)
    df = full[1].contact_force_task_in_world - lean[1].contact_force_task_in_world
    np.testing.assert_allclose(df[:, 0], GAIN_SETS["tuned"].kp_i[0] * shift, atol=1e-9)
    if ahead:  # nose up (a negative angular acceleration about world y), by a real amount
        assert lean[2][1] - none[2][1] < -1.0
    else:
        np.testing.assert_array_equal(lean[2], none[2])


@pytest.mark.parametrize(
    "flight_handling, task_layer, expect", [(True, "paper", 1), (False, "paper", 0), (True, "friction-aware", 0)]
)
def test_wbc_runs_with_the_drop_preview_of_the_flight_handling(monkeypatch, flight_handling, task_layer, expect):
    """The simulator gives a wbc controller the course's drop preview with the flight handling and the
    paper's task layer; not without the flight handling, nor with the friction-aware layer (which
    previews the map itself; docs/WBC.md, "Landings")."""
    from lwhr_qp import sim
    from lwhr_qp.control import drop_preview
    from lwhr_qp.control.drop_preview import DropPreview

    made = []

    class Spy(DropPreview):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

    monkeypatch.setattr(drop_preview, "DropPreview", Spy)  # drop_preview_for builds it
    cfg = sim.RunConfig(load_course("paper"), strategy="wbc", duration_s=0.01, flight_handling=flight_handling,
                        task_layer=task_layer)  # fmt: skip
    sim.simulate(cfg)
    assert len(made) == expect


def test_compiled_rows_in_lockstep_with_python(lwhr, monkeypatch):
    """A paper-course run on the loop's path (the row functions compiled): at every 8th step the same
    functions run again as Python (lwhr_qp.control.stages.jit.uncompiled) on the same terms and references into a
    second builder: every row, bound, P and q bit for bit (the same operations in the same order),
    so DAQP's solutions of the two problems and the torques are equal too.  The run covers both
    wheels down, each wheel alone down and both airborne (the first panel and its drop)."""
    import daqp

    from lwhr_qp.control.wbc import inplace
    from lwhr_qp.control.wbc.inplace import InPlaceBuilder
    from lwhr_qp.sim import RunConfig, simulate

    twin = WholeBodyQP(lwhr).builder
    orig = InPlaceBuilder.build
    seen, steps = set(), [0, 0]

    def lockstep(self, t, refs, mu):
        labels = orig(self, t, refs, mu)
        steps[0] += 1
        if self is twin or steps[0] % 8:
            return labels
        assert jit.loaded() and hasattr(inplace.write_problem, "py_func")  # the run's rows are compiled
        with jit.uncompiled():
            assert orig(twin, t, refs, mu) == labels
        seen.add(tuple(bool(a) for a in refs.contact_active))
        for name in ("P", "q", "C", "u", "l", "D", "h_a", "At", "bt", "wt"):
            assert np.array_equal(getattr(self, name), getattr(twin, name)), name
        xs = []
        for B in (self, twin):
            x, _, exitflag, _ = daqp.solve(B.P, B.q, B.C, B.u, B.l, B.sense)
            assert exitflag >= 1
            xs.append(np.asarray(x))
        assert np.array_equal(xs[0], xs[1]) and np.array_equal(self.tau(xs[0]), twin.tau(xs[1]))
        steps[1] += 1
        return labels

    monkeypatch.setattr(InPlaceBuilder, "build", lockstep)
    r = simulate(RunConfig(load_course("paper"), strategy="wbc", duration_s=3.9))
    assert not r.metrics["fell"]
    assert seen == {(True, True), (True, False), (False, True), (False, False)}
    assert steps[0] > 3000 and steps[1] > 3000 // 8  # every step built the whole-body QP


@pytest.mark.parametrize("fault", ["axle", "normal_along_axle", "normal_nan"])
def test_compiled_rows_raise_as_the_python_ones(lwhr, fault):
    """A degenerate terrain frame (contacts on one point, a normal along the axle, a NaN normal)
    raises the same error class with the compiled row functions as with the Python ones, never NaN rows."""
    from lwhr_qp.errors import DegenerateGeometryError, InvalidInputError

    q, v = lwhr.mj_to_pin(lwhr.neutral_home(), np.zeros(14))
    refs = TaskReferences(wrench=np.array([0.0, 0.0, 235.0, 0.0, 0.0, 0.0]),
                          contact_force_task_in_world=np.zeros((2, 3)))  # fmt: skip
    raised = []
    for compiled in (False, True):
        wbc = WholeBodyQP(lwhr)
        st = lwhr.state(q, v)
        if fault == "axle":
            st.contact_in_world[1] = st.contact_in_world[0]
        else:
            axle = st.contact_in_world[1] - st.contact_in_world[0]
            st.contact_normal_in_world[0] = axle / np.linalg.norm(axle) if fault == "normal_along_axle" else np.nan
        with pytest.raises((DegenerateGeometryError, InvalidInputError)) as e:
            _build(wbc.builder, wbc._terms.update(st), refs, 1.0, compiled)
        raised.append(type(e.value))
    assert raised[0] is raised[1]
    assert raised[0] is (InvalidInputError if fault == "normal_nan" else DegenerateGeometryError)


def test_an_edit_of_a_row_file_recompiles_the_rows(monkeypatch):
    """numba checks a cached function against its own file only, and a compiled caller holds its
    callees' code (write_problem holds every block's, the cone rows hold the force QP's wheel_cone):
    the stages' one cache stamp (lwhr_qp.control.stages.jit) covers the whole-body QP's row files,
    so an edit of any of them, or of a stage they call, gives every row function a new stamp."""
    from pathlib import Path

    from lwhr_qp.control.stages import distribution
    from lwhr_qp.control.wbc import constraints, costs, inplace

    read = Path.read_bytes
    stamps = []
    for edited in (None, constraints, costs, inplace, distribution):
        target = None if edited is None else Path(edited.__file__).resolve()
        monkeypatch.setattr(Path, "read_bytes", lambda p, t=target: read(p) + (b"#" if p == t else b""))
        monkeypatch.setattr(jit, "_stamp", None)
        stamps.append(jit._source_stamp())
    assert len(set(stamps)) == 5


def test_terms_from_the_state_record_equal_the_copied_ones(lwhr):
    """``StackedTerms.update`` on a state whose arrays view its record (``copy_state``, compiled and as Python)
    and on a copy of it whose arrays do not (the field-by-field copies): the same record bit for bit; the
    drifts (``wheel_drifts``) compiled and as Python too; and each drift against Pinocchio's own
    classical acceleration of the wheel joint and ``w x (w x r) + alpha x r`` written out here."""
    import copy

    rng = np.random.default_rng(11)
    q_home, _ = lwhr.mj_to_pin(lwhr.neutral_home(), np.zeros(14))
    for _ in range(3):
        q, v = pin.integrate(lwhr.model, q_home, rng.normal(size=14) * 0.2), rng.normal(size=14)
        st = lwhr.state(q, v, tuple(rng.uniform(-0.3, 0.3, size=2)))
        loose = copy.copy(st)  # the same values in arrays of their own: no record views
        for name in ("M", "J_com", "J_contact_material", "com_in_world", "contact_in_world", "base_rotation"):
            setattr(loose, name, getattr(st, name).copy())
        recs = []
        for state, compiled in ((st, True), (st, False), (loose, True), (loose, False)):
            terms = StackedTerms(lwhr)
            if compiled:
                assert jit.ensure()
                terms.update(state)
            else:
                with jit.uncompiled():
                    terms.update(state)
            assert (terms._viewed is state) == (state is st)
            recs.append(terms.ws.copy())
        for r in recs[1:]:
            assert np.array_equal(r.view(np.ndarray).view(np.uint8), recs[0].view(np.ndarray).view(np.uint8))
        T = recs[0][0]
        for i, jid in enumerate(lwhr.wheel_joint_id):
            pin.centerOfMass(lwhr.model, lwhr.data, q, v, np.zeros(14), False)
            acc = pin.getClassicalAcceleration(lwhr.model, lwhr.data, jid, pin.LOCAL_WORLD_ALIGNED)
            vel = pin.getVelocity(lwhr.model, lwhr.data, jid, pin.LOCAL_WORLD_ALIGNED)
            w, r = vel.angular, st.contact_in_world[i] - st.wheel_centre_in_world[i]
            want = acc.linear + np.cross(acc.angular, r) + np.cross(w, np.cross(w, r))
            np.testing.assert_allclose(T.drift_material[i], want, rtol=0, atol=1e-12 * max(1.0, np.abs(want).max()))
            np.testing.assert_allclose(T.rolling[i], -np.cross(w, vel.linear), rtol=0, atol=1e-12)


def test_primal_residual_is_the_worst_row(lwhr):
    """``primal_residual`` (compiled and as Python): ``max(0, G x - h, |A x - b|)`` and ``max(1, |u|)``
    computed here with numpy on random rows; a NaN or infinite ``x`` gives an infinite residual."""
    from lwhr_qp.control.wbc import solve as S  # the module's name: uncompiled() rebinds it

    rng = np.random.default_rng(5)
    assert jit.ensure()
    for n_in in (0, 7, 12):
        C, x, u = rng.normal(size=(12, 5)), rng.normal(size=5), rng.normal(size=12) * 3
        r = C @ x - u
        want = max(0.0, float(np.max(np.concatenate([r[:n_in], np.abs(r[n_in:])]))))
        for compiled in (True, False):
            with contextlib.ExitStack() as stack:
                if not compiled:
                    stack.enter_context(jit.uncompiled())
                assert hasattr(S.primal_residual, "py_func") == compiled
                got, scale = S.primal_residual(C, x, u, n_in, np.zeros(12))
                bad, _ = S.primal_residual(C, np.full(5, np.nan), u, n_in, np.zeros(12))
            assert got == pytest.approx(want, abs=1e-12) and scale == max(1.0, float(np.abs(u).max()))
            assert bad == np.inf
