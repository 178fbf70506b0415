"""Bad input and faults that once gave silently wrong results or a traceback: each ends in one line
naming the option, file or key (CLI, exit 2) or in the library's own error naming the argument (API)."""

import json
import math

import mujoco
import numpy as np
import pytest

import lwhr_qp
from lwhr_qp.cli import main
from lwhr_qp.control import loop
from lwhr_qp.control.controller import Controller
from lwhr_qp.control.formulation import MAX_WEIGHT, ROBOT_WEIGHT_N, formulation_from_dict
from lwhr_qp.control.wbc.formulation import wbc_formulation_from_dict
from lwhr_qp.errors import ConfigError, LwhrError
from lwhr_qp.sim import RunConfig, check_control_rate, simulate
from lwhr_qp.terrain import load_course

from .test_hardening import one_line_error


def _cli_refuses(capsys, argv, *needles) -> str:
    """``main(argv)`` exits 2 with one error line (at most 4 lines, no traceback) holding every needle."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    one_line_error(err)
    line = err.strip().splitlines()[-1]
    for n in needles:
        assert n in line, line
    return line


# ---------------------------------------------------------------- formulations: one rule for both QPs
WBC_BASE = {"formulation": {"name": "w"}}
QP_BASE = {"formulation": {"name": "q"}}


@pytest.mark.parametrize(
    "bounds, key",
    [
        ({"f_max": 1.0}, "friction.f_max"),  # two wheels carry 2 N: the robot falls (0.28 s, once)
        ({"f_min": 400.0}, "friction.f_min"),  # 800 N pushed into the ground whatever the task
        ({"f_min": -1.0}, "friction.f_min"),
        ({"f_min": 300.0, "f_max": 200.0}, "friction.f_min"),
    ],
)
def test_normal_force_bounds_follow_the_weight_for_both_qps(tmp_path, capsys, bounds, key):
    for base, load in ((WBC_BASE, wbc_formulation_from_dict), (QP_BASE, formulation_from_dict)):
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            load({**base, "friction": bounds}, "f.toml")
    # bounds just around half the robot's weight per wheel are accepted
    near = {"f_min": 0.49 * ROBOT_WEIGHT_N, "f_max": 0.51 * ROBOT_WEIGHT_N}
    assert wbc_formulation_from_dict({**WBC_BASE, "friction": near}).f_max == near["f_max"]
    path = tmp_path / "wbc_bad.toml"
    lines = [f"{k} = {v}" for k, v in bounds.items()]
    path.write_text('[formulation]\nname = "w"\n[friction]\n' + "\n".join(lines) + "\n")
    _cli_refuses(capsys, ["run", "--quiet", "--strategy", "wbc", "--formulation", str(path), "--duration", "0.01",
                          "--out", str(tmp_path / "o")], str(path), key)  # fmt: skip
    assert not (tmp_path / "o" / "metrics.json").exists()


@pytest.mark.parametrize("weight", [1e300, MAX_WEIGHT * 1.5, 10**400])
def test_huge_weights_are_refused_naming_the_key(tmp_path, capsys, weight):
    """``wrench_weights[0] = 1e300`` once raised OverflowError (its square); both QPs cap a weight at MAX_WEIGHT."""
    with pytest.raises(ConfigError, match=r"cost\.wrench_weights\[0\]"):
        formulation_from_dict({**QP_BASE, "cost": {"wrench_weights": [weight, 1, 1, 1, 1, 1]}})
    with pytest.raises(ConfigError, match=r"cost\.wrench_weights\[2\]"):
        formulation_from_dict({**QP_BASE, "cost": {"wrench_weights": [1, 1, weight, 1, 1, 1]}})
    for key in ("w_int", "eps"):
        with pytest.raises(ConfigError, match=rf"cost\.{key}"):
            formulation_from_dict({**QP_BASE, "cost": {key: weight}})
    with pytest.raises(ConfigError, match=r"cost\.wrench_force"):
        wbc_formulation_from_dict({**WBC_BASE, "cost": {"wrench_force": weight}})
    assert formulation_from_dict({**QP_BASE, "cost": {"wrench_weights": [MAX_WEIGHT] * 6}}).wrench_weights[2] == 1e9
    path = tmp_path / "qp_bad.toml"
    path.write_text(f'[formulation]\nname = "q"\n[cost]\nwrench_weights = [{weight!r}, 1, 1, 1, 1, 1]\n')
    _cli_refuses(capsys, ["run", "--quiet", "--strategy", "qp", "--formulation", str(path), "--duration", "0.01",
                          "--out", str(tmp_path / "o")], str(path), "cost.wrench_weights[0]")  # fmt: skip


# ---------------------------------------------------------------- control rate and duration
@pytest.mark.parametrize("rate", ["700", "1500", "333", "40", "0.5"])
def test_control_rate_the_mujoco_step_does_not_divide_is_refused(tmp_path, capsys, rate):
    """700 Hz once ran at 1 kHz (the nearest whole number of 1 ms steps) with every row weighted by
    1/700 s: airborne_time_s came out 43 % high."""
    out = tmp_path / "o"
    out.mkdir()
    (out / "metrics.json").write_text('{"earlier": true}')
    _cli_refuses(capsys, ["run", "--quiet", "--course", "flat", "--duration", "0.05", "--control-rate", rate,
                          "--out", str(out)], "--control-rate", rate)  # fmt: skip
    assert [p.name for p in out.iterdir()] == ["metrics.json"]  # an earlier run's outputs are untouched
    assert (out / "metrics.json").read_text() == '{"earlier": true}'
    with pytest.raises(LwhrError, match="control_rate"):
        lwhr_qp.run(course="flat", duration=0.05, control_rate=float(rate))


def test_a_divisible_control_rate_weights_rows_by_its_period():
    """500 Hz: two MuJoCo steps per row; airborne_time_s counts the airborne rows of the log at 2 ms each."""
    r = simulate(RunConfig(load_course("flat"), control_dt_s=check_control_rate(500.0), duration_s=0.2,
                           spawn_height_m=0.03))  # fmt: skip
    t = r.log["t_s"]
    assert np.allclose(np.diff(t), 0.002, rtol=0, atol=1e-12) and t.size == 100
    for w in ("1", "2"):
        airborne_rows = int(np.sum(r.log[f"contact_true_{w}"] == 0))
        assert airborne_rows > 0  # dropped from 3 cm: some rows in the air
        assert r.metrics["airborne_time_s"][w] == pytest.approx(0.002 * airborne_rows, abs=1e-12)
    assert [1 / check_control_rate(f) for f in (1000, 500, 1000 / 3, 50)] == pytest.approx([1000, 500, 1000 / 3, 50])


@pytest.mark.parametrize("cmd", ["run", "compare", "stress", "evaluate", "bench"])
def test_a_duration_shorter_than_one_control_period_is_refused(tmp_path, capsys, cmd):
    """1e-12 s gave no control step: an AssertionError in run and compare, every record failed (exit 0) in
    stress and evaluate.  The minimum is one control period (1 ms at the default 1 kHz)."""
    out = tmp_path / "o"
    extra = {"stress": ["--friction", "1.0", "--strategies", "closed-form"], "evaluate": ["--random", "1"],
             "compare": ["--strategies", "closed-form"], "bench": ["--repeats", "1"]}.get(cmd, [])  # fmt: skip
    out.mkdir()
    (out / "records.jsonl").write_text("earlier\n")
    _cli_refuses(capsys, [cmd, "--quiet", "--duration", "1e-12", *extra, "--out", str(out)], "--duration", "1e-12")
    assert [p.name for p in out.iterdir()] == ["records.jsonl"]  # an earlier sweep's journal is untouched
    assert (out / "records.jsonl").read_text() == "earlier\n"
    with pytest.raises(LwhrError, match="duration"):
        lwhr_qp.run(course="flat", duration=1e-12)
    assert lwhr_qp.run(course="flat", duration=0.001).log["t_s"].size == 1  # exactly one period: one row


# ---------------------------------------------------------------- the Python API names the argument
@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"duration": None}, "duration"),
        ({"duration": "abc"}, "duration"),
        ({"duration": 1e-12}, "duration"),
        ({"duration": True}, "duration"),
        ({"speed": None}, "speed"),
        ({"control_rate": 0}, "control_rate"),
        ({"control_rate": "fast"}, "control_rate"),
        ({"control_rate": 700}, "control_rate"),
        ({"out": 3.5}, "out"),
        ({"gains": {"accel_filter_hz": 0}}, "accel_filter_hz"),
        ({"gains": {"accel_filter_hz": -5.0}}, "accel_filter_hz"),
        ({"friction": 20}, r"^friction 20"),  # once blamed the course file's key (course.friction)
        ({"friction": "abc"}, r"^friction"),
        ({"strategy": "closed-form", "solver": "osqp"}, r"^solver 'osqp'"),  # once silently unused, as --solver
    ],
)
def test_run_arguments_are_refused_naming_the_argument(tmp_path, monkeypatch, kwargs, name):
    monkeypatch.chdir(tmp_path)  # out = 3.5 once failed after simulating, when writing
    with pytest.raises(LwhrError, match=name):
        lwhr_qp.run(course="flat", **{"duration": 0.01, **kwargs})
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"speed": math.nan}, "speed"),
        ({"speed": 1e9}, "speed"),
        ({"friction": 11}, "friction"),
        ({"friction": "high"}, "friction"),
        ({"com_height": math.nan}, "com_height"),
        ({"com_height": -5}, "com_height"),
        ({"control_rate": 0}, "control_rate"),
    ],
)
def test_make_controller_arguments_are_refused_naming_the_argument(kwargs, name):
    with pytest.raises(LwhrError, match=name):
        lwhr_qp.make_controller(**kwargs)


def test_controller_step_and_state_refuse_what_is_not_a_state(lwhr):
    ctrl = lwhr_qp.make_controller(model=lwhr)
    q, v = lwhr.mj_to_pin(lwhr.neutral_home(), np.zeros(lwhr.nv))
    tau, _ = ctrl.step(lwhr.state(q, v), 0.0)  # the good case: finite torques
    assert np.all(np.isfinite(tau))
    with pytest.raises(LwhrError, match="state"):
        ctrl.step(None)
    bad_quat = q.copy()
    bad_quat[3:7] = 0.0  # a zero quaternion once gave finite torques, silently
    with pytest.raises(LwhrError, match=r"q\[3:7\]"):
        lwhr.state(bad_quat, v)
    with pytest.raises(LwhrError, match="q must be"):
        lwhr.state(q[:10], v)
    qpos = lwhr.neutral_home().copy()
    qpos[3:7] = 0.0  # the same through MuJoCo's coordinates (state_from_mujoco): once a ZeroDivisionError
    with pytest.raises(LwhrError, match=r"qpos\[3:7\]"):
        lwhr_qp.state_from_mujoco(ctrl, qpos, np.zeros(lwhr.nv))
    with pytest.raises(LwhrError, match="v must be"):
        lwhr.state(q, v[:3])
    with pytest.raises(LwhrError, match="v has non-finite"):
        lwhr.state(q, np.full(lwhr.nv, np.nan))


W = np.array([0.0, 0.0, 250.0, 0.0, 0.0, 0.0])
P1, P2, N = np.array([0.0, -0.3, -0.9]), np.array([0.0, 0.3, -0.9]), np.array([0.0, 0.0, 1.0])


@pytest.mark.parametrize("strategy", ["closed-form", "qp", "auto"])
@pytest.mark.parametrize(
    "index, value, name",
    [(0, "abc", "wrench"), (0, ["1"] * 6, "wrench"), (0, W.astype(complex), "wrench"), (1, P1 + 1j, "p1"),
     (2, ["a", "b", "c"], "p2"), (3, "xyz", "n1"), (1, P1[:2], "p1")],
)  # fmt: skip
def test_distributor_refuses_strings_and_complex_numbers(strategy, index, value, name):
    d = lwhr_qp.make_distributor(strategy)
    args = [W, P1, P2, N, N]
    args[index] = value
    for call in (lambda: d.solve(*args, mu=0.8), lambda: d.solve_single(*args, mu=0.8, wheel=0)):
        with pytest.raises(LwhrError, match=name):
            call()
    # the good case: the closed form's vertical share, 125 N a wheel (eqs. 19-21, contacts symmetric)
    assert d.solve(W, P1, P2, N, N, mu=0.8)[[2, 5]] == pytest.approx([125.0, 125.0], abs=1e-6)


@pytest.mark.parametrize("mu", [math.nan, math.inf, -1.0, 0.0, "0.8", 1j])
def test_solve_single_refuses_a_bad_mu(mu):
    d = lwhr_qp.make_distributor("closed-form")
    for call in (d.solve, lambda *a, mu: d.solve_single(*a, mu=mu, wheel=1)):
        with pytest.raises(LwhrError, match="mu"):
            call(W, P1, P2, N, N, mu=mu)


# ---------------------------------------------------------------- non-finite torques: an instability, never applied
def _inject_nan_torque(monkeypatch, fast: bool, at_step: int = 20) -> dict:
    """From control step ``at_step`` on, one joint's torque command is NaN, on the compiled step
    (lwhr_qp.control.loop writes d.ctrl) or on the Python path (Controller.step's torques)."""
    seen = {"injected": 0}
    if fast:
        orig = loop.FastStep.control

        def control(self, k, t):
            orig(self, k, t)
            if k >= at_step:
                self.ctrl_v[3] = np.nan
                seen["injected"] += 1

        monkeypatch.setattr(loop.FastStep, "control", control)
    else:
        orig_step = Controller.step
        calls = {"n": 0}

        def step(self, *a, **kw):
            tau, diag = orig_step(self, *a, **kw)
            calls["n"] += 1
            if calls["n"] > at_step:
                tau = tau.copy()
                tau[3] = np.nan
                seen["injected"] += 1
            return tau, diag

        monkeypatch.setattr(Controller, "step", step)
    return seen


@pytest.mark.parametrize("strategy", ["closed-form", "wbc"])
@pytest.mark.parametrize("fast", [True, False])
def test_a_non_finite_torque_midway_is_an_unstable_fall_and_never_reaches_mujoco(tmp_path, monkeypatch, strategy,
                                                                                 fast):  # fmt: skip
    seen = _inject_nan_torque(monkeypatch, fast)
    applied = []
    orig_mj_step = mujoco.mj_step
    monkeypatch.setattr(mujoco, "mj_step", lambda m, d: (applied.append(np.isfinite(d.ctrl).all()),
                                                         orig_mj_step(m, d))[1])  # fmt: skip
    r = simulate(RunConfig(load_course("flat"), strategy=strategy, duration_s=0.1, fast_path=fast))
    m = r.metrics
    assert seen["injected"] == 1  # the run stopped at the first bad command
    assert all(applied) and len(applied) == 20  # 20 good steps of 1 ms reached MuJoCo, the bad one did not
    assert m["unstable"] and m["fell"] and not m["completed"]
    assert "non-finite torque command on 1 of 8 joints" in m["events"][-1] and "reported as a fall" in m["events"][-1]
    assert r.log["t_s"].size == 20  # the step that blew up is not logged
    for name, col in r.log.items():
        if col.dtype.kind == "f":
            assert np.all(np.isfinite(col)), name
    from lwhr_qp.outputs import write_run

    write_run(tmp_path / "o", r, load_course("flat"))  # the figures draw (a NaN once raised in matplotlib)
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["unstable"] is True


@pytest.mark.parametrize("strategy, fast", [("closed-form", True), ("closed-form", False), ("wbc", True)])
def test_a_gain_that_overflows_on_the_first_step_is_one_error_and_writes_nothing(tmp_path, strategy, fast):
    """``kd_x = 1e308`` gives NaN torques from the first step (Sec. IV-B's k_D,x (v_d - v) overflows):
    once applied silently with fell and unstable false.  Nothing was simulated, so nothing is written."""
    import dataclasses

    from lwhr_qp.params import Gains

    # a Gains built in Python skips the API's gain bounds and reaches the loop: its NaN torques are never applied
    with pytest.raises(LwhrError, match="non-finite torque command"):
        simulate(RunConfig(load_course("flat"), strategy=strategy, gains=dataclasses.replace(Gains.tuned(), kd_x=1e308),
                           duration_s=0.05, fast_path=fast))  # fmt: skip
    # through the API the gain is refused before the run, naming it (docs/OUTPUTS.md, gain bounds)
    with pytest.raises(LwhrError, match="kd_x"):
        lwhr_qp.run(course="flat", strategy=strategy, gains={"kd_x": 1e308}, duration=0.05, out=tmp_path / "o")
    assert not (tmp_path / "o" / "metrics.json").exists()


# ---------------------------------------------------------------- stress: strategies and frictions, each once
@pytest.mark.parametrize(
    "option, value, needle",
    [
        ("--strategies", "closed-form:nosuch", "closed-form:nosuch"),  # a solver on the closed form was ignored
        ("--strategies", "closed-form,qp,closed-form", "'closed-form' is listed twice"),
        ("--strategies", "qp,qp:proxqp-native", "'qp:proxqp-native' is listed twice"),  # qp alone is proxqp-native
        ("--strategies", "wbc:nosuch", "nosuch"),
        ("--friction", "0.8,1.0,0.80", "'0.80' is listed twice"),
    ],
)
def test_stress_refuses_a_solver_on_the_closed_form_and_duplicates(tmp_path, capsys, option, value, needle):
    out = tmp_path / "o"
    args = {"--strategies": "closed-form", "--friction": "1.0", option: value}
    _cli_refuses(capsys, ["stress", "--quiet", "--duration", "0.01", "--strategies", args["--strategies"],
                          "--friction", args["--friction"], "--out", str(out)], option, needle)  # fmt: skip
    assert not (out / "records.jsonl").exists()
    from lwhr_qp.studies.stress import parse_frictions, parse_strategies

    assert parse_strategies("closed-form,qp,qp:osqp,wbc") == [("closed-form", None), ("qp", "proxqp-native"),
                                                              ("qp", "osqp"), ("wbc", None)]  # fmt: skip
    assert parse_frictions("0.3,0.5,1") == [0.3, 0.5, 1.0]
