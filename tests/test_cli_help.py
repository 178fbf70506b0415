"""The CLI's help (every option described, its default shown), its one-line errors naming the option
typed, and its printed numbers (rounded, with units)."""

import argparse
import json
import re

import pytest

from lwhr_qp.benchmarks import TIMING_PARTS_REPORTED, loop_table, task_layer_table
from lwhr_qp.cli import build_parser, evaluate_line, main, stress_line


def _subparsers():
    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return sub.choices


def _squash(text: str) -> str:
    return "".join(text.split())  # argparse wraps long help lines, also at hyphens


@pytest.mark.parametrize("command", sorted(_subparsers()))
def test_every_option_has_help_and_shows_its_default(command):
    sp = _subparsers()[command]
    text = _squash(sp.format_help())
    assert sp.description and _squash(sp.description) in text  # what the command does, first
    for action in sp._actions:
        name = "/".join(action.option_strings) or action.dest
        assert action.help and action.help.strip(), f"{command} {name}: no help text"
        if action.default is None or action.default is argparse.SUPPRESS:
            continue
        assert _squash(f"(default: {action.default})") in text, f"{command} {name}: default {action.default!r}"


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error:") and "Traceback" not in err, err
    return err


@pytest.mark.parametrize("command", ["run", "compare"])
def test_friction_out_of_range_names_the_option(command, tmp_path, capsys):
    assert main([command, "--friction", "20", "--duration", "0.01", "--out", str(tmp_path / "o")]) == 2
    err = _one_line(capsys)
    assert "--friction" in err and "'20'" in err and "(0, 10]" in err
    assert ".toml" not in err  # not the course file: the user typed no file
    assert not (tmp_path / "o").exists()


def test_a_solver_for_the_closed_form_is_refused(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["run", "--strategy", "closed-form", "--solver", "osqp", "--duration", "0.01", "--out", str(out)]) == 2
    err = _one_line(capsys)
    assert "--solver osqp" in err and "closed-form" in err and not out.exists()
    assert main(["stress", "--strategies", "qp,closed-form:osqp", "--out", str(out)]) == 2
    assert "'closed-form:osqp'" in _one_line(capsys) and not out.exists()
    # a solver with a strategy that solves a QP is still taken
    qp = ["run", "--quiet", "--strategy", "qp", "--solver", "osqp", "--duration", "0.003"]
    assert main([*qp, "--out", str(out)]) == 0
    assert json.loads((out / "metrics.json").read_text())["solver"] == "osqp"


def test_evaluate_and_stress_lines_round_with_units():
    s = {"completed": 49, "total": 50, "completion_rate": 0.98, "median_avg_speed_mps": 2.3578267078238877,
         "worst_pitch_deg": 12.649, "completed_within_bounds": 47, "within_bounds_rate": 0.94,
         "landing_slip_within_0_5_rate": 0.9166}  # fmt: skip
    line = evaluate_line("tuned", "closed-form", s)
    assert line.endswith("completed 49/50 (98%)  within bounds 47/50 (94%)  median speed 2.36 m/s  "
                         "worst pitch 12.6 deg  landing slip <= 0.5 m/s 92%"), line  # fmt: skip
    none = evaluate_line("paper", "wbc", {**s, "completed": 0, "completion_rate": 0.0, "median_avg_speed_mps": None,
                                          "worst_pitch_deg": None, "completed_within_bounds": 0,
                                          "within_bounds_rate": 0.0, "landing_slip_within_0_5_rate": None})  # fmt: skip
    assert none.endswith("completed 0/50 (0%)  within bounds 0/50 (0%)  median speed none  worst pitch none  "
                         "landing slip <= 0.5 m/s none"), none  # fmt: skip
    row = {"lowest_friction_completed": 0.4, "max_friction_ratio_commanded_where_completed": 62.85983986133389,
           "max_friction_ratio_realized_where_completed": 0.9349}  # fmt: skip
    line = stress_line("qp", row)
    assert line.endswith("lowest friction completed: 0.4  (max friction ratio where completed: commanded 62.86, "
                         "realized 0.93)"), line  # fmt: skip
    none = {"lowest_friction_completed": None, "max_friction_ratio_commanded_where_completed": None,
            "max_friction_ratio_realized_where_completed": None}  # fmt: skip
    assert "completed: none  (max friction ratio where completed: commanded none, realized none)" in stress_line(
        "qp", none
    )


def test_evaluate_prints_its_summary_rounded(tmp_path, capsys):
    out = tmp_path / "e"
    args = ["evaluate", "--random", "1", "--strategies", "closed-form", "--duration", "0.05", "--workers", "1"]
    assert main([*args, "--out", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    summary = json.loads((out / "evaluate.json").read_text())["strategies"]["closed-form"]
    assert printed[0] == evaluate_line("tuned", "closed-form", summary)


def _bench_rows():
    parts = {p: 10.0 + k for k, p in enumerate(TIMING_PARTS_REPORTED)}
    row = {"loop_per_mj_step": 3.38, "loop_us": 40.1, "mj_step_us": 11.9, "real_time_factor": 10.7,
           "controller_step_us": 9.2, "parts_us": parts}  # fmt: skip
    return {"closed-form": row}, {"closed-form": {"step_us": 78.1, "step_per_closed_form": 1.0}}


def test_bench_tables_name_every_column_whole():
    loop, layers = _bench_rows()
    text = loop_table(loop)
    head, rule, line = text.splitlines()[:3]
    for p in TIMING_PARTS_REPORTED:  # every part's whole name (distribution_build was cut to 'distributi')
        assert re.search(rf"(^| ){p}( |$)", head), p
    assert len(head) == len(rule) == len(line)  # the row under the header, column for column
    cols = head.split()
    assert cols[-len(TIMING_PARTS_REPORTED):] == list(TIMING_PARTS_REPORTED)
    assert "ctrl step us" in head and "9.2" in line.split()
    # the two controller-step figures carry different names, each explained under its table
    assert "compiled" in text.splitlines()[-1]
    lt = task_layer_table(layers)
    assert "Python step us" in lt.splitlines()[0] and "78.1" in lt.splitlines()[2].split()
    assert "fast_path=False" in lt.splitlines()[-1]


@pytest.mark.parametrize(
    "argv, line",
    [
        (["run", "--course", "nosuch"], "error: --course nosuch: no such course file"),
        (["run", "--strategy", "qp", "--formulation", "nosuch"], "error: --formulation nosuch: no such formulation"),
        (["run", "--strategy", "qp", "--solver", "nosuch"], "error: --solver: 'nosuch': unknown solver; installed: "),
        (["stress", "--strategies", "qp:nosuch"], "error: --strategies: key 'qp:nosuch' = 'nosuch': unknown solver"),
        (["stress", "--course", "nosuch"], "error: --course nosuch: no such course file"),
        (["evaluate", "--strategies", "closed-form,qp:nosuch"],
         "error: --strategies: key 'qp:nosuch' = 'nosuch': unknown solver"),
        (["compare", "--course", "nosuch"], "error: --course nosuch: no such course file"),
        (["timing", "--course", "nosuch"], "error: --course nosuch: no such course file"),
        (["bench", "--course", "nosuch"], "error: --course nosuch: no such course file"),
        # the three below once answered in other words: "spawn height", "initial wheel speed", "unknown task layer"
        (["run", "--spawn-height", "-1"], "error: lwhr-qp run: argument --spawn-height: '-1' must be in [0, 1] m"),
        (["run", "--wheel-speed", "300"], "error: lwhr-qp run: argument --wheel-speed: '300' must be within"),
        (["stress", "--task-layer", "paper,nosuch"], "error: --task-layer 'paper,nosuch': unknown task layer"),
    ],
    ids=lambda v: " ".join(v) if isinstance(v, list) else None,
)
def test_a_value_that_names_nothing_names_its_option(argv, line, tmp_path, capsys):
    out = tmp_path / "o"
    assert main([*argv, "--out", str(out)]) == 2
    assert _one_line(capsys).startswith(line)
    assert not out.exists()


def test_an_error_inside_a_course_file_still_names_the_file(tmp_path, capsys):
    bad = tmp_path / "mine.toml"
    bad.write_text('[course]\nfriction = -1.0\nlength = 5.0\n')
    assert main(["run", "--course", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = _one_line(capsys)
    assert str(bad) in err and "course.friction" in err
    assert main(["demo", "--course", "nosuch"]) == 2
    assert _one_line(capsys).startswith("error: --course nosuch: no such course file")
