"""Hostile input for the robot, gain and run files and the API's robot=, gains=, config=: each is
refused before any run in one line naming the file and the key (CLI: exit 2, no output folder), or
with the library's error (API).  Every case fails before the simulation starts (fast)."""

import os
import re

import pytest

import lwhr_qp
from lwhr_qp.cli import main
from lwhr_qp.errors import ConfigError, InvalidInputError, LwhrError
from lwhr_qp.params import Gains
from lwhr_qp.robot import ROBOT_DIR, load_robot

LARGE = (ROBOT_DIR / "lwhr_large.toml").read_text()
HOME = "leg = [0.0, 0.5, -0.92, 0.0]"


def _robot(old, new):
    assert old in LARGE, old
    return LARGE.replace(old, new, 1)


ROBOTS = {  # case: (file content, key named)
    "duplicated key": (_robot("R = 0.225", "R = 0.225\nR = 0.3"), "<toml>"),
    "nested table for a scalar": (_robot("R = 0.225", "R = {a = 1}"), "geometry.R"),
    "list for a scalar": (_robot("R = 0.225", "R = [0.2]"), "geometry.R"),
    "bool": (_robot("R = 0.225", "R = true"), "geometry.R"),
    "inf": (_robot("R = 0.225", "R = inf"), "geometry.R"),
    "1e308 radius": (_robot("R = 0.225", "R = 1e308"), "geometry.R"),
    "1e308 length": (_robot("L = 0.75", "L = 1e308"), "geometry.L"),
    "1e308 mass": (_robot("m_B = 30.0", "m_B = 1e308"), "mass.m_B"),
    "mass below MuJoCo's minimum": (_robot("m_B = 30.0", "m_B = 1e-300"), "mass.m_B"),
    "zero link length": (_robot("L = 0.75", "L = 0.0"), "geometry.L"),
    "zero wheel radius": (_robot("R = 0.225", "R = 0"), "geometry.R"),
    "1e308 home wheel angle": (_robot(HOME, "leg = [0.0, 0.5, -0.92, 1e308]"), "home.leg[3]"),
    "joint range past pi": (_robot("hip_pitch = [-1.6, 1.6]", "hip_pitch = [-100.0, 100.0]"), "joints.hip_pitch"),
    "wheels above the hips": (_robot(HOME, "leg = [0.0, 1.6, 0.0, 0.0]"), "home.leg"),
    "knees below the ground": (_robot(HOME, "leg = [0.0, 0.0, -2.6, 0.0]"), "home.leg"),
    "triangle inequality": (_robot("I_B = [2.925, 2.25, 1.125]", "I_B = [2.925, 0.25, 0.125]"), "inertia.I_B"),
    "name with a path": (_robot('name = "lwhr_large"', 'name = "../../escape"'), "robot.name"),
    "description not a string": (_robot('description = "', 'description = ["x"]\n#'), "robot.description"),
    "hips narrower than the body box": (_robot("W_B = 0.9", "W_B = 0.08"), "geometry.W_B"),
    "wheels overlapping": (_robot("W_w = 0.06", "W_w = 1.0"), "geometry.W_w"),
    "not UTF-8": (b"\xff\xfe[robot]\n", "<toml>"),
    "nested too deeply to parse": ("a = " + "[" * 100000 + "]" * 100000 + "\n", "<toml>"),
    "empty": ("", "robot.name"),
    "integer too large for a float": (_robot("R = 0.225", "R = 1" + "0" * 400), "geometry.R"),
    "huge integer in a triple": (_robot("I_B = [2.925, 2.25, 1.125]", f"I_B = [1{'0' * 400}, 2.25, 1.125]"),
                                 "inertia.I_B[0]"),
    "huge integer home angle": (_robot(HOME, f"leg = [0.0, 0.5, -0.92, 1{'0' * 400}]"), "home.leg[3]"),
}

GAINS = {
    "duplicated key": ("kp_z = 1\nkp_z = 2\n", "<toml>"),
    "table for a scalar": ("[kp_z]\nx = 1\n", "kp_z"),
    "1e308": ("kp_z = 1e308\n", "kp_z"),
    "1e308 in a vector": ("kd_o = [1, 1e308, 1]\n", "kd_o[1]"),
    "list of lists": ("kp_o = [[1], [2], [3]]\n", "kp_o[0]"),
    "base a list": ("base = ['tuned']\n", "base"),
    "base a number": ("base = 3\n", "base"),
    "filter 1e300 Hz": ("accel_filter_hz = 1e300\n", "accel_filter_hz"),
    "not UTF-8": (b"kp_z = \xff\n", "<toml>"),
    "nested too deeply to parse": ("a = " + "[" * 100000 + "]" * 100000 + "\n", "<toml>"),
}

CONFIGS = {  # the key is the run file's
    "duplicated key": ("speed = 1\nspeed = 2\n", "<toml>"),
    "speed 1e308": ("speed = 1e308\n", "speed"),
    "duration 1e308": ("duration = 1e308\n", "duration"),
    "control rate 1e308": ("control_rate = 1e308\n", "control_rate"),
    "control rate tiny": ("control_rate = 1e-300\n", "control_rate"),
    "friction 20": ("friction = 20\n", "friction"),
    "spawn height negative": ("spawn_height = -5\n", "spawn_height"),
    "wheel speed 1e308": ("wheel_speed = 1e308\n", "wheel_speed"),
    "course no such name": ('course = "nosuch"\n', "course"),
    "course no such file": ('course = "nosuch.toml"\n', "course"),
    "course a directory": ('course = "."\n', "course"),
    "robot no such file": ('robot = "nosuch.toml"\n', "robot"),
    "robot no such name": ('robot = "lwhr_xl"\n', "robot"),
    "gains no such file (relative)": ('gains = "sub/nosuch.toml"\n', "gains"),
    "formulation no such file": ('formulation = "nosuch.toml"\n', "formulation"),
    "unknown solver": ('strategy = "qp"\nsolver = "nosuch"\n', "solver"),
    "closed form with a solver": ('strategy = "closed-form"\nsolver = "osqp"\n', "solver"),
    "nested table for a number": ("[speed]\na = 1\n", "speed"),
    "not UTF-8": (b"speed = \xff\n", "<toml>"),
    "nested too deeply to parse": ("a = " + "[" * 100000 + "]" * 100000 + "\n", "<toml>"),
    "integer too large for a float": ("speed = 1" + "0" * 400 + "\n", "speed"),
}


def _write(tmp_path, name, content):
    f = tmp_path / name
    f.write_bytes(content) if isinstance(content, bytes) else f.write_text(content)
    return f


def _cli_refuses(capsys, tmp_path, argv, source, key):
    out = tmp_path / "out"
    assert main(["run", "--quiet", "--duration", "0.01", *argv, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in captured.err, err
    assert str(source) in err and f"'{key}'" in err, err
    assert not out.exists()  # refused before the output folder
    return err


@pytest.mark.parametrize("case", sorted(ROBOTS))
def test_hostile_robot_file(case, tmp_path, capsys):
    content, key = ROBOTS[case]
    f = _write(tmp_path, "robot.toml", content)
    with pytest.raises(ConfigError) as exc:
        load_robot(f)
    assert (exc.value.source, exc.value.key) == (str(f), key)
    _cli_refuses(capsys, tmp_path, ["--robot", str(f)], f, key)
    with pytest.raises(ConfigError):
        lwhr_qp.make_controller(robot=f)


@pytest.mark.parametrize("case", sorted(GAINS))
def test_hostile_gain_file(case, tmp_path, capsys):
    content, key = GAINS[case]
    f = _write(tmp_path, "gains.toml", content)
    _cli_refuses(capsys, tmp_path, ["--gains", str(f)], f, key)
    with pytest.raises(ConfigError) as exc:
        lwhr_qp.run(course="flat", duration=0.01, gains=f)
    assert (exc.value.source, exc.value.key) == (str(f), key)


@pytest.mark.parametrize("case", sorted(CONFIGS))
def test_hostile_run_file(case, tmp_path, capsys):
    content, key = CONFIGS[case]
    f = _write(tmp_path, "run.toml", content)
    _cli_refuses(capsys, tmp_path, ["--config", str(f)], f, key)
    with pytest.raises(ConfigError) as exc:
        lwhr_qp.run(config=f)
    assert (exc.value.source, exc.value.key) == (str(f), key)


def test_run_file_naming_a_bad_robot_file_names_that_file(tmp_path, capsys):
    bad = _write(tmp_path, "r.toml", _robot("R = 0.225", "R = 0.0"))
    f = _write(tmp_path, "run.toml", 'robot = "r.toml"\n')  # relative to the run file's folder
    _cli_refuses(capsys, tmp_path, ["--config", str(f)], bad, "geometry.R")


@pytest.mark.parametrize("what", ["robot", "gains", "config"])
def test_directory_and_missing_file(what, tmp_path, capsys):
    d = tmp_path / "d.toml"
    d.mkdir()
    for path in (d, tmp_path / "nosuch.toml"):
        _cli_refuses(capsys, tmp_path, [f"--{what}", str(path)], path, "<file>")


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads a file of mode 000")
@pytest.mark.parametrize("what", ["robot", "gains", "config"])
def test_unreadable_file(what, tmp_path, capsys):
    f = _write(tmp_path, "x.toml", "")
    f.chmod(0)
    _cli_refuses(capsys, tmp_path, [f"--{what}", str(f)], f, "<file>")


def test_robot_name_cannot_leave_the_model_cache(tmp_path, monkeypatch):
    """The name is the generated models' folder name: a name with a path is refused (no folder outside)."""
    monkeypatch.setenv("LWHR_QP_CACHE", str(tmp_path / "cache"))
    f = _write(tmp_path, "r.toml", _robot('name = "lwhr_large"', 'name = "../escape"'))
    with pytest.raises(ConfigError, match="robot.name"):
        lwhr_qp.make_controller(robot=f)
    assert not any(p.name.startswith("escape") for p in tmp_path.iterdir())


@pytest.mark.parametrize(
    "gains, name",
    [({"kp_z": -5.0}, "kp_z"), ({"kd_o": [1.0, -1.0, 1.0]}, "kd_o[1]"), ({"kp_i": [1e308, 0, 0]}, "kp_i[0]"),
     (Gains(kp_z=-1.0), "kp_z"), (Gains(kd_x=float("nan")), "kd_x"), (["tuned"], None), (3, None)],
)  # fmt: skip
def test_api_gains_checked_like_a_gain_file(gains, name):
    with pytest.raises(InvalidInputError) as exc:
        lwhr_qp.make_controller(gains=gains)
    if name is not None:
        assert f"'{name}'" in str(exc.value)


@pytest.mark.parametrize("config", [3, ["speed"], {"speed": "fast"}, {"strategy": "closed-form", "solver": "osqp"}])
def test_api_config_of_the_wrong_kind(config):
    with pytest.raises(LwhrError, match=re.escape("config")):
        lwhr_qp.run(config=config)


@pytest.mark.parametrize(
    "typed, text, named",
    [(["--strategy", "closed-form"], 'solver = "osqp"\n', "key 'solver' = 'osqp'"),
     (["--solver", "osqp"], 'strategy = "closed-form"\n', "key 'strategy' = 'closed-form'")],
)  # fmt: skip
def test_closed_form_and_solver_split_between_file_and_command_line(typed, text, named, tmp_path, capsys):
    f = _write(tmp_path, "run.toml", text)
    err = _cli_refuses(capsys, tmp_path, [*typed, "--config", str(f)], f, named.split("'")[1])
    assert f"{f}: {named}" in err and "solves no QP" in err and typed[0] in err, err


def test_a_huge_integer_is_shortened_in_the_message(tmp_path, capsys):
    f = _write(tmp_path, "robot.toml", ROBOTS["integer too large for a float"][0])
    err = _cli_refuses(capsys, tmp_path, ["--robot", str(f)], f, "geometry.R")
    assert "<integer with 401 digits>" in err and len(err) < 300, err
