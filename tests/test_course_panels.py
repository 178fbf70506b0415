"""Course panels: side by side at one x, listed in any order, overlapping only when contradictory.

The loader sorts the panels by x and refuses two that share a wheel's track over an x interval
(lwhr_qp.terrain); every per-panel metric of a run must hold for any course it accepts.
"""

import math

import numpy as np
import pytest

import lwhr_qp
from lwhr_qp.cli import main
from lwhr_qp.errors import ConfigError
from lwhr_qp.terrain import MAX_PANELS, course_from_dict, load_course

from .test_hardening import one_line_error


def _course(*panels, length=6.0):
    return {"course": {"friction": 1.0, "length": length, "panel": [dict(p) for p in panels]}}


def _panel(x, wheels="both", slope=20.0, length=0.5, **extra):
    return {"x": x, "slope_deg": slope, "length": length, "wheels": wheels, **extra}


def _toml(doc) -> str:
    c = doc["course"]
    out = ["[course]", f"friction = {c['friction']}", f"length = {c['length']}"]
    for p in c["panel"]:
        out.append("[[course.panel]]")
        out += [f'{k} = "{v}"' if isinstance(v, str) else f"{k} = {v}" for k, v in p.items()]
    return "\n".join(out) + "\n"


def _finite_everywhere(obj, where="metrics"):
    """Every number in a metrics tree is finite (None marks 'does not apply' and is allowed)."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            _finite_everywhere(v, f"{where}.{k}")
    elif isinstance(obj, (list, tuple)):
        for k, v in enumerate(obj):
            _finite_everywhere(v, f"{where}[{k}]")
    elif isinstance(obj, (float, np.floating)):
        assert math.isfinite(obj), where


@pytest.mark.parametrize(
    "panels, later, earlier, track",
    [
        ((_panel(2.0, "right"), _panel(2.3, "right")), 1, 0, "right"),  # one track, 0.47 m ramp: overlap at 2.3
        ((_panel(2.0, "both"), _panel(2.0, "left")), 1, 0, "left"),  # a both-wheel panel is on the left track too
        ((_panel(3.0, "left"), _panel(1.0, "right"), _panel(2.8, "left", top_length=0.1)), 0, 2, "left"),  # listed late
    ],
)
def test_panels_overlapping_on_one_track_are_refused_naming_both(tmp_path, capsys, panels, later, earlier, track):
    doc = _course(*panels)
    with pytest.raises(ConfigError) as err:
        course_from_dict(doc, "c.toml")
    msg = str(err.value)
    a, b = doc["course"]["panel"][later], doc["course"]["panel"][earlier]
    assert f"course.panel[{later}].x" in msg and f"= {float(a['x'])!r}" in msg, msg
    assert f"course.panel[{earlier}] (x {float(b['x'])}.." in msg and track in msg, msg
    # through the CLI: one line naming the file and both panels, exit 2, nothing simulated
    path = tmp_path / "overlap.toml"
    path.write_text(_toml(doc))
    assert main(["run", "--quiet", "--course", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    one_line_error(err)
    for needle in (str(path), f"course.panel[{later}].x", f"course.panel[{earlier}] (x "):
        assert needle in err.strip().splitlines()[-1], err
    assert not (tmp_path / "o" / "metrics.json").exists()


def test_panels_touching_end_to_start_on_one_track_are_accepted():
    run = 0.5 * math.cos(math.radians(20.0))  # the first ramp's x extent: the second starts where it ends
    c = course_from_dict(_course(_panel(2.0, "right"), _panel(2.0 + run, "right")))
    assert [p.x for p in c.panels] == [2.0, 2.0 + run]


def test_side_by_side_at_equal_x_runs_with_every_metric_finite():
    """A right and a left panel at one x with different slopes: accepted, and a run over them ends with
    every metric computed (panel_recovery_s once raised on a zero-size slice after the simulation)."""
    doc = _course(_panel(0.1, "right", slope=15.0, length=0.15), _panel(0.1, "left", slope=8.0, length=0.2), length=1.5)
    c = load_course(doc)
    assert [(p.wheels, p.slope_deg) for p in c.panels] == [("right", 15.0), ("left", 8.0)]
    # the two tracks see their own panel: heights from the wedge geometry, 0.1 m past the start
    assert c.height(0.2, -0.3) == pytest.approx(0.1 * math.tan(math.radians(15.0)))
    assert c.height(0.2, 0.3) == pytest.approx(0.1 * math.tan(math.radians(8.0)))
    r = lwhr_qp.run(course=c, duration=1.0)
    m = r.metrics
    _finite_everywhere(m)
    rec = m["panel_recovery_s"]
    assert [e["panel"] for e in rec] == [1, 2]
    # the CoM left both panels (x_end <= 0.3 m) within the run: each recovery is measured, not None
    assert float(r.log["com_x_m"].max()) > max(p.x_end for p in c.panels)
    # the peak over each panel is the largest |pitch| from reaching it to the end (no panel follows)
    pitch = np.abs(np.degrees(r.log["phi_pitch_rad"]))
    x = r.log["com_x_m"]
    for e, p in zip(rec, c.panels):
        assert e["peak_pitch_deg"] == pytest.approx(float(pitch[np.flatnonzero(x >= p.x)[0] :].max()))


def test_panels_out_of_order_equal_the_sorted_course():
    listed = [_panel(6.0, "left"), _panel(2.0, "both"), _panel(4.0, "right", top_length=0.2)]
    shuffled = course_from_dict(_course(*listed, length=12.0), "x")
    ordered = course_from_dict(_course(*sorted(listed, key=lambda p: p["x"]), length=12.0), "x")
    assert shuffled == ordered
    assert [p.x for p in shuffled.panels] == [2.0, 4.0, 6.0]
    assert shuffled.panels == load_course("paper").panels[:1] + ordered.panels[1:]  # the first is the paper's
    xs = np.linspace(0, 12, 241)
    for y in (-0.3, 0.0, 0.3):
        assert np.array_equal(shuffled.heights(xs, np.full_like(xs, y)), ordered.heights(xs, np.full_like(xs, y)))


def test_numpy_numbers_are_numbers_and_bools_are_not():
    panel = {"x": np.float64(2.0), "slope_deg": np.int32(20), "length": np.float32(0.5)}
    doc = {"course": {"friction": np.float32(0.8), "length": np.int64(9), "panel": [panel]}}
    c = load_course(doc)
    assert (c.friction, c.length, c.panels[0].slope_deg) == (pytest.approx(0.8), 9.0, 20.0)
    assert all(type(v) is float for v in (c.friction, c.length, c.panels[0].x, c.panels[0].length))
    for bad in (True, np.bool_(True)):
        with pytest.raises(ConfigError, match="course.length"):
            load_course({"course": {"friction": 1.0, "length": bad}})


def test_panel_count_is_capped():
    many = [_panel(0.5 + 0.01 * i, "both", slope=10.0, length=0.005) for i in range(MAX_PANELS + 1)]
    with pytest.raises(ConfigError, match=rf"course\.panel.*at most {MAX_PANELS} panels"):
        course_from_dict(_course(*many, length=50.0))
    assert len(course_from_dict(_course(*many[:MAX_PANELS], length=50.0)).panels) == MAX_PANELS
