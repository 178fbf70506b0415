"""The public figures (lwhr_qp.plots, RunResult.plot), RunResult's repr, and compare's per-run outputs."""

import csv
import json
import re

import numpy as np
import pytest

import lwhr_qp
from lwhr_qp.cli import main
from lwhr_qp.plots import MAX_LINE_POINTS, airborne_intervals, plot_contacts, plot_grf, plot_orientation


@pytest.fixture(scope="module")
def short_run():
    return lwhr_qp.run(course="flat", duration=0.08, speed=1.0)


def _airborne_log(log: dict, wheel: int, steps: slice) -> dict:
    """A copy of ``log`` with wheel ``wheel`` off the ground (MuJoCo's truth) during ``steps``."""
    out = {k: np.array(v, copy=True) for k, v in log.items()}
    out[f"contact_true_{wheel}"][steps] = 0
    return out


def test_figure_lines_are_the_logs_columns(short_run):
    log = short_run.log
    assert len(log["t_s"]) < MAX_LINE_POINTS  # drawn sample by sample
    fig = short_run.plot()
    for ax, name in zip(fig.axes[:3], ("roll", "pitch", "yaw")):
        (line,) = ax.lines
        np.testing.assert_array_equal(line.get_xdata(), log["t_s"])
        np.testing.assert_array_equal(line.get_ydata(), np.degrees(log[f"phi_{name}_rad"]))
    grf = plot_grf(short_run).axes  # [0, 0], [0, 1], [1, 0], [1, 1] in reading order
    for ax, col in zip(grf, ("grf_cmd_1z_n", "grf_cmd_2z_n", "grf_cmd_1x_n", "grf_cmd_2x_n")):
        np.testing.assert_array_equal(ax.lines[0].get_ydata(), log[col])
    contacts = plot_contacts(short_run).axes
    for ax, i in zip(contacts[:2], (1, 2)):
        desired, actual = ax.lines
        np.testing.assert_array_equal(desired.get_ydata(), log[f"p{i}x_desired_m"])
        np.testing.assert_array_equal(actual.get_ydata(), log[f"p{i}x_m"])
    labels = [ln.get_label() for ln in contacts[2].lines]
    assert labels == ["desired f*_G,x", "re-set f_G,x (18)", "MuJoCo-measured f_G,x"]
    np.testing.assert_array_equal(contacts[2].lines[2].get_ydata(), log["fGx_measured_n"])


def test_identical_runs_overlaid_stay_distinguishable(short_run):
    """Two runs with the very same log (as qp and auto where no cone binds): two lines, each labelled,
    told apart by style and width, the later one on top of the wider first."""
    for fig in (short_run.plot(short_run), plot_grf(short_run, short_run)):
        a, b = fig.axes[0].lines
        np.testing.assert_array_equal(a.get_ydata(), b.get_ydata())
        assert a.get_label() == "closed-form" and b.get_label() == "closed-form #2"
        assert (a.get_linestyle(), a.get_linewidth()) != (b.get_linestyle(), b.get_linewidth())
        assert a.get_linewidth() > b.get_linewidth() and b.get_zorder() > a.get_zorder()
    fig = plot_orientation(short_run.log, short_run.log, labels=["qp", "auto"])
    assert [ln.get_label() for ln in fig.axes[0].lines] == ["qp", "auto"]
    with pytest.raises(ValueError, match="2 labels for 1 runs"):
        plot_orientation(short_run, labels=["a", "b"])


def test_overlaid_runs_each_draw_their_own_data(short_run):
    """Two different logs overlaid: each line is its own run's column (not the first run's twice)."""
    log = short_run.log
    other = {k: np.array(v, copy=True) for k, v in log.items()}
    for col in ("phi_roll_rad", "phi_pitch_rad", "phi_yaw_rad", "grf_cmd_1z_n", "grf_cmd_2x_n", "p1x_m", "p2x_m"):
        other[col] = other[col] + 0.01 * np.arange(len(other[col]))
    runs, labels = (log, other), ["a", "b"]
    fig = plot_orientation(*runs, labels=labels)
    for ax, n in zip(fig.axes[:3], ("roll", "pitch", "yaw")):
        for line, run in zip(ax.lines, runs):
            np.testing.assert_array_equal(line.get_ydata(), np.degrees(run[f"phi_{n}_rad"]), err_msg=n)
    grf = plot_grf(*runs, labels=labels).axes
    for ax, col in ((grf[0], "grf_cmd_1z_n"), (grf[3], "grf_cmd_2x_n")):
        for line, run in zip(ax.lines, runs):
            np.testing.assert_array_equal(line.get_ydata(), run[col], err_msg=col)
    contacts = plot_contacts(*runs, labels=labels).axes
    for ax, i in zip(contacts[:2], (1, 2)):
        ydata = [ln.get_ydata() for ln in ax.lines]
        for run in runs:  # each run's actual contact x is drawn
            assert any(np.array_equal(y, run[f"p{i}x_m"]) for y in ydata), i


def test_each_run_has_its_own_airborne_artist(short_run):
    one = _airborne_log(short_run.log, 1, slice(10, 20))
    other = _airborne_log(short_run.log, 2, slice(40, 45))
    t = short_run.log["t_s"]
    for fig in (plot_orientation(one, other, labels=["qp", "auto"]), plot_contacts(one, other, labels=["qp", "auto"]),
                plot_grf(one, other, labels=["qp", "auto"])):  # fmt: skip
        for ax in fig.axes:
            strips = {c.get_gid(): c for c in ax.collections if (c.get_gid() or "").startswith("airborne")}
            assert sorted(strips) == ["airborne: auto", "airborne: qp"]
            (qp_box,) = [p.get_extents() for p in strips["airborne: qp"].get_paths()]
            (auto_box,) = [p.get_extents() for p in strips["airborne: auto"].get_paths()]
            # in data x: the intervals airborne_intervals finds, from the log's own time column
            assert (qp_box.x0, qp_box.x1) == pytest.approx((t[10], t[19] + (t[1] - t[0])))
            assert (auto_box.x0, auto_box.x1) == pytest.approx(airborne_intervals(other, 2)[0])
            assert qp_box.y1 <= auto_box.y0 + 1e-12  # strips apart: the first run's below the second's
        labels = fig.axes[0].get_legend_handles_labels()[1]
        assert "qp: airborne (strips: wheel 1 lower half, 2 upper)" in labels and "auto: airborne" in labels
    # a run that never leaves the ground still has its (empty) strip, and its legend entry says so
    fig = plot_orientation(one, short_run.log, labels=["qp", "wbc"])
    strips = [c for c in fig.axes[0].collections if (c.get_gid() or "").startswith("airborne")]
    assert [len(c.get_paths()) for c in strips] == [1, 0]
    key = " (strips: wheel 1 lower half, 2 upper)"
    assert [c.get_label() for c in strips] == [f"qp: airborne{key}", "wbc: airborne (never)"]


@pytest.mark.parametrize("plot", [plot_orientation, plot_contacts, plot_grf])
def test_figures_refuse_what_is_not_a_run(plot, short_run):
    """The library's error naming the argument: no run, a number, a string, a log missing a column."""
    for runs, needle in (((), "at least one"), ((3,), "runs[0]"), ((short_run, "x"), "runs[1]"),
                         (({"t_s": [0.0, 0.001]},), "no column")):  # fmt: skip
        with pytest.raises(lwhr_qp.LwhrError, match=re.escape(needle)):
            plot(*runs)
    with pytest.raises(lwhr_qp.LwhrError, match="labels: 2 labels for 1 runs"):
        plot(short_run, labels=["a", "b"])


def test_repr_is_one_short_line(short_run):
    text = repr(short_run)
    assert "\n" not in text and len(text) < 200, text
    m = short_run.metrics
    assert text == (f"RunResult(course='flat', strategy='closed-form', completed={m['completed']}, "
                    f"distance_m={m['distance_m']:.2f}, duration_s={m['sim_time_s']:.3f})")  # fmt: skip
    assert "duration_s=0.080" in text


def test_repr_reads_each_number_from_its_own_key(short_run):
    """Every metric the repr shows set to a distinct value: each appears where its name says."""
    import dataclasses

    m = {**short_run.metrics, "completed": True, "distance_m": 12.345, "sim_time_s": 7.5, "avg_com_speed_mps": 3.21,
         "strategy": "qp", "solver": "osqp"}  # fmt: skip
    text = repr(dataclasses.replace(short_run, metrics=m))
    assert text == "RunResult(course='flat', strategy='qp/osqp', completed=True, distance_m=12.35, duration_s=7.500)"


def test_compare_writes_each_runs_log(tmp_path, capsys):
    out = tmp_path / "c"
    args = ["compare", "--course", "flat", "--strategies", "closed-form,qp,auto", "--duration", "0.05"]
    assert main([*args, "--out", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()[-1]
    logs = json.loads((out / "compare.json").read_text())["logs"]
    assert logs == {"closed-form": "closed-form/log.csv", "qp (proxqp-native)": "qp-proxqp-native/log.csv",
                    "auto (proxqp-native)": "auto-proxqp-native/log.csv"}  # fmt: skip
    # what answered each step (the log's strategy column): auto keeps the closed form where no cone binds
    answered = {"closed-form": {"closed-form"}, "qp (proxqp-native)": {"qp"}, "auto (proxqp-native)": {"closed-form"}}
    for label, rel in logs.items():
        assert rel in printed
        with open(out / rel, newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) == 50 and {r["strategy"] for r in rows} == answered[label]
        assert {r["solver"] for r in rows} == ({"proxqp-native"} if label.startswith("qp") else {""})
    # the closed-form run's file is that run's log: the same simulation, run again here
    ref = lwhr_qp.run(course="flat", strategy="closed-form", duration=0.05)
    with open(out / logs["closed-form"], newline="") as fh:
        x = [float(r["com_x_m"]) for r in csv.DictReader(fh)]
    np.testing.assert_allclose(x, ref.log["com_x_m"], rtol=1e-5, atol=0)
