"""The CLI: bad input is one clear line on stderr and exit code 2; nothing half-written."""

import os
import statistics
import subprocess
import sys

import pytest

from lwhr_qp.cli import main

BAD_RUN_ARGS = {
    "unknown strategy": (["--strategy", "magic"], "strategy"),
    "unknown solver": (["--strategy", "qp", "--solver", "gurobo"], "installed"),
    "missing course": (["--course", "nowhere.toml"], "nowhere.toml"),
    "bad duration": (["--duration", "-3"], "duration"),
    "speed not a number": (["--speed", "fast"], "speed"),
    "friction zero": (["--friction", "0"], "friction"),
    "unknown flag": (["--colour", "red"], "colour"),
    "bad formulation": (["--strategy", "qp", "--formulation", "nope.toml"], "nope.toml"),
}


@pytest.mark.parametrize("case", sorted(BAD_RUN_ARGS))
def test_bad_run_arguments(case, tmp_path, capsys):
    args, needle = BAD_RUN_ARGS[case]
    out = tmp_path / "out"
    code = main(["run", "--quiet", "--out", str(out), "--duration", "0.01", *args])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith("error:"), err
    assert needle in err
    assert "Traceback" not in err
    assert not (out / "metrics.json").exists()


def test_bad_course_file(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(
        "[course]\nfriction = 1.0\nlength = 5.0\n"
        '[[course.panel]]\nx = 1.0\nslope_deg = 20\nlength = 0.5\nwheels = "middle"\n'
    )
    code = main(["run", "--quiet", "--course", str(bad), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "wheels" in err and "middle" in err and str(bad) in err
    assert not (tmp_path / "o" / "metrics.json").exists()


def test_existing_metrics_survive_a_failed_run(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "metrics.json").write_text('{"completed": true}\n')
    code = main(["run", "--quiet", "--out", str(out), "--strategy", "qp", "--solver", "nosuch"])
    assert code == 2
    assert (out / "metrics.json").read_text() == '{"completed": true}\n'


def test_short_run_writes_outputs(tmp_path, capsys):
    out = tmp_path / "o"
    code = main(["run", "--course", "flat", "--duration", "0.2", "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0
    assert "avg CoM speed" in printed and str(out) in printed
    for name in ("log.csv", "metrics.json", "fig_orientation.png", "fig_contacts.png"):
        assert (out / name).is_file()
    assert len((out / "log.csv").read_text().splitlines()) == 201  # header + 200 control steps at 1 kHz


def test_console_script_exit_code(tmp_path):
    """Through a real process: argparse errors are one line and code 2."""
    r = subprocess.run(
        [sys.executable, "-m", "lwhr_qp.cli", "run", "--strategy", "nope"], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_video_is_written_or_the_missing_gl_is_one_clear_line(tmp_path):
    """--video renders offscreen (EGL on a headless machine); without GL it is one line and exit 2."""
    out = tmp_path / "v"
    r = subprocess.run(
        [sys.executable, "-m", "lwhr_qp.cli", "run", "--quiet", "--course", "flat", "--duration", "0.3", "--video",
         "--out", str(out)],  # fmt: skip
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    if r.returncode == 2 and "OpenGL" in r.stderr:
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
        pytest.skip(f"no OpenGL on this machine: {r.stderr.strip()}")
    assert r.returncode == 0, r.stderr
    import imageio.v2 as imageio

    frames = imageio.get_reader(out / "video.mp4").count_frames()
    assert frames >= 8  # 30 fps over 0.3 s
    assert (out / "metrics.json").is_file()


def test_missing_gl_backend_is_one_clear_line(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "lwhr_qp.cli", "run", "--quiet", "--course", "flat", "--duration", "0.1", "--video",
         "--out", str(tmp_path / "g")],  # fmt: skip
        capture_output=True, text=True, timeout=120, env={**os.environ, "MUJOCO_GL": "glfw", "DISPLAY": ""},
    )  # fmt: skip
    if r.returncode == 0:
        pytest.skip("a display was available to GLFW")
    assert r.returncode == 2 and "OpenGL" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "g" / "metrics.json").exists()


def test_bench_writes_bench_json(tmp_path, capsys):
    """A tiny `lwhr-qp bench`: every strategy, the ratio to mj_step and its parts, machine info."""
    import json

    code = main(["bench", "--duration", "0.2", "--repeats", "1", "--out", str(tmp_path)])
    assert code == 0
    report = json.loads((tmp_path / "bench.json").read_text())
    assert set(report["loop"]) == {
        "closed-form",
        "qp daqp-native",
        "qp proxqp-native",
        "auto proxqp-native",
        "wbc",
        "wbc proxqp-native",
    }
    for row in report["loop"].values():
        assert row["steps"] == 200
        # the ratio is the loop's median over mj_step's, measured on the same steps
        assert row["loop_per_mj_step"] == pytest.approx(row["loop_us"] / row["mj_step_us"], rel=1e-12)
        assert row["loop_per_mj_step"] > 1.0 and row["mj_step_us"] > 0
        assert row["parts_us"]["mj_step"] == row["mj_step_us"]
        parts = {"state", "task", "distribution_build", "solve", "contacts", "logging", "mj_step", "other"}
        assert set(row["parts_us"]) == set(row["parts_mean_us"]) == parts
        # the mean over every step beside the median: the mean loop over the mean mj_step, each run's
        assert row["loop_mean_per_mj_step"] == pytest.approx(row["loop_mean_us"] / row["mj_step_mean_us"], rel=1e-12)
        assert row["loop_mean_per_mj_step_runs"] == [round(row["loop_mean_per_mj_step"], 3)]
        assert row["loop_mean_us"] >= row["parts_mean_us"]["mj_step"] == row["mj_step_mean_us"] > 0
        assert row["mean_target_met"] == (None if row["mean_target"] is None
                                          else row["loop_mean_per_mj_step"] <= row["mean_target"])  # fmt: skip
        # the controller step lies inside the loop's step and contains the solver call, step by step
        assert row["parts_us"]["solve"] <= row["controller_step_us"] < row["loop_us"]
        assert row["controller_step_us_runs"] == [round(row["controller_step_us"], 1)]
    # the compiled step (lwhr_qp.control.loop) fuses the closed form into its kernel: its solve part is 0 and
    # the kernel is the task part; the native QP calls stay apart
    assert report["loop"]["closed-form"]["parts_us"]["solve"] == 0 < report["loop"]["closed-form"]["parts_us"]["task"]
    assert report["loop"]["qp daqp-native"]["parts_us"]["solve"] > 0
    assert report["loop"]["qp proxqp-native"]["parts_us"]["solve"] > 0
    assert report["loop"]["wbc"]["strategy"] == "wbc" and report["loop"]["wbc"]["parts_us"]["solve"] > 0
    assert "packages" in report["machine"]
    assert {k for k, r in report["loop"].items() if r["mean_target"]} == set(report["mean_targets"])
    assert report["logging"]["total_us"] > 0 and report["logging"]["target_us"] == 5.0
    s = report["startup"]  # a fresh process: its imports, then a 1-step run of each strategy with a target, twice
    assert list(s["runs"]) == ["closed-form", "qp daqp-native", "qp proxqp-native", "wbc"]
    first = s["runs"]["closed-form"]["first_run_s"]
    assert s["fresh_run_s"] == pytest.approx(s["import_s"] + s["numba_import_s"] + first, rel=1e-12)
    assert 0 < s["import_s"] < s["process_s"] and all(r["first_run_s"] >= r["kernels_s"] for r in s["runs"].values())
    layers = report["task_layer"]  # the controller step per task layer, against the closed form's
    assert set(layers) == {"closed-form", "closed-form friction-aware", "qp proxqp-native",
                           "qp proxqp-native friction-aware", "wbc", "wbc friction-aware"}  # fmt: skip
    assert layers["closed-form"]["step_per_closed_form"] == 1.0
    for row in layers.values():
        assert row["step_us"] > 0 and row["step_per_closed_form"] > 0
        runs = row["step_per_closed_form_runs"]
        assert row["step_per_closed_form"] == pytest.approx(statistics.median(runs), abs=1e-3)
    assert layers["wbc friction-aware"]["task_layer"] == "friction-aware"
    out = capsys.readouterr().out
    assert "loop/mj_step" in out and "step / closed-form step" in out
    assert "mean/mj_step" in out and "logging per step" in out and "start-up in a fresh process" in out


def test_bench_bad_arguments(tmp_path, capsys):
    assert main(["bench", "--repeats", "0", "--out", str(tmp_path)]) == 2
    assert main(["bench", "--course", "nowhere.toml", "--out", str(tmp_path / "x")]) == 2
    assert main(["bench", "--realism", "nowhere", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(e.startswith("error:") for e in err)
    assert not (tmp_path / "x").exists()


def test_flight_handling_flag_defaults_on_and_can_be_turned_off():
    from lwhr_qp.cli import build_parser
    from lwhr_qp.sim import RunConfig
    from lwhr_qp.terrain import load_course

    p = build_parser()
    assert RunConfig(load_course("flat")).flight_handling is True
    for cmd in (["run"], ["stress"], ["evaluate"], ["scan"]):
        assert p.parse_args(cmd).flight_handling is True, cmd
        assert p.parse_args([*cmd, "--flight-handling"]).flight_handling is True, cmd
        assert p.parse_args([*cmd, "--no-flight-handling"]).flight_handling is False, cmd
