"""``metrics.json`` recomputed from ``log.csv`` by independent code, on a course where it matters.

The run goes over ``tests/mixed_course.py`` (one ramp and level top per wheel, two
slopes).  Every value below is recomputed from the CSV text with plain numpy, from
the definitions in ``docs/OUTPUTS.md``; the friction ratio uses each wheel's own
slope and the course's mu as written in the TOML.
"""

import csv
import json
import math

import numpy as np
import pytest

from lwhr_qp.outputs import write_run
from lwhr_qp.sim import RunConfig, simulate
from lwhr_qp.terrain import load_course

from .mixed_course import write_course

MU = 0.8  # course.friction in the TOML
DT = 1e-3


def read_log_csv(path):
    """log.csv -> {column: array}; numeric columns as floats, the rest as strings."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    out = {}
    for k, name in enumerate(header):
        col = [r[k] for r in body]
        try:
            out[name] = np.array([float(x) for x in col])
        except ValueError:
            out[name] = np.array(col, dtype=object)
    return header, out


@pytest.fixture(scope="module")
def mixed_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mixed")
    course = load_course(write_course(tmp))
    # the paper's two-contact loop: the checks below use its invariants (two loaded contacts at
    # every step, the slip and settling of that loop on this course)
    result = simulate(RunConfig(course, strategy="closed-form", duration_s=5.0, flight_handling=False))
    write_run(tmp / "out", result, course)
    header, full = read_log_csv(tmp / "out" / "log.csv")
    metrics = json.loads((tmp / "out" / "metrics.json").read_text())
    # docs/OUTPUTS.md: the metrics but settle_time_s cover the rows before sim_time_s (the finish);
    # the rows after it are the settling extension
    pre = full["t_s"] < metrics["sim_time_s"] - 0.5 * DT
    log = {k: v[pre] for k, v in full.items()}
    return log, metrics, full


def _friction_ratio(log, wheel, slope_column):
    f = np.stack([log[f"grf_cmd_{wheel}{a}_n"] for a in "xyz"], axis=1)
    th = log[slope_column]
    n = np.stack([-np.sin(th), np.zeros_like(th), np.cos(th)], axis=1)  # the ramp rises along +x
    fn = np.sum(f * n, axis=1)
    ft = np.linalg.norm(f - fn[:, None] * n, axis=1)
    assert np.all(fn > 1e-6)  # no pulling command on this course: no capped ratios
    return ft / (MU * fn)


def test_course_exercises_both_wheels_slopes_and_tops(mixed_run):
    log, m, _ = mixed_run
    assert m["completed"] and not m["fell"]
    for w, deg in ((1, 12.0), (2, 22.0)):
        th = log[f"theta_g{w}_rad"]
        assert np.abs(th - math.radians(deg)).min() < 1e-5  # the wheel met its ramp ...
        other = {1: 22.0, 2: 12.0}[w]
        assert np.abs(th - math.radians(other)).min() > 0.1  # ... and not the other one
    # the distinctions the metrics must keep
    assert log["slip_2_mps"].max() > 1.1 * log["slip_1_mps"].max()
    own = max(_friction_ratio(log, 1, "theta_g1_rad").max(), _friction_ratio(log, 2, "theta_g2_rad").max())
    wrong = max(_friction_ratio(log, 1, "theta_g1_rad").max(), _friction_ratio(log, 2, "theta_g1_rad").max())
    assert abs(own - wrong) > 0.05


def test_metrics_recomputed_from_log_csv(mixed_run):
    log, m, _ = mixed_run
    t, x = log["t_s"], log["com_x_m"]
    rel = 1e-4  # log.csv keeps 6 significant digits
    assert m["sim_time_s"] == pytest.approx(t[-1] + DT, abs=1e-6)
    assert m["distance_m"] == pytest.approx(x[-1] - x[0], rel=rel)
    assert m["avg_com_speed_mps"] == pytest.approx((x[-1] - x[0]) / (t[-1] + DT), rel=rel)
    for axis in ("roll", "pitch", "yaw"):
        deg = log[f"phi_{axis}_rad"] * 180.0 / math.pi
        assert m["max_abs_orientation_error_deg"][axis] == pytest.approx(np.abs(deg).max(), rel=rel)
        assert m["rms_orientation_error_deg"][axis] == pytest.approx(math.sqrt(np.mean(deg * deg)), rel=rel)
    assert m["com_height_range_m"] == pytest.approx(np.ptp(log["com_z_m"]), rel=rel)
    ratio = max(_friction_ratio(log, w, f"theta_g{w}_rad").max() for w in (1, 2))
    assert m["max_friction_ratio"] == pytest.approx(ratio, rel=rel)
    assert m["nonpositive_normal_command_steps"] == 0
    assert m["max_slip_speed_mps"] == pytest.approx(max(log["slip_1_mps"].max(), log["slip_2_mps"].max()), rel=rel)
    sq = [(log[f"grf_cmd_{w}{a}_n"] - log[f"grf_meas_{w}{a}_n"]) ** 2 for w in (1, 2) for a in "xyz"]
    assert m["grf_tracking_rmse_n"] == pytest.approx(math.sqrt(np.mean(np.concatenate(sq))), rel=rel)
    assert m["controller_step_us"]["median"] == pytest.approx(np.median(log["step_time_us"]), rel=1e-3)
    assert m["controller_step_us"]["p99"] == pytest.approx(np.percentile(log["step_time_us"], 99), rel=1e-3)
    assert m["qp_answered_fraction"] == 0.0 and m["fallbacks"] == 0
    assert m["strategy"] == "closed-form" and m["solver"] is None and m["friction"] == MU


# the panels of tests/mixed_course.py, written out: (x start, slope deg, length along the slope, top length)
PANELS = ((1.5, 12.0, 0.4, 0.3), (3.5, 22.0, 0.5, 0.4))
LANDING_M = 0.3  # docs/OUTPUTS.md: a panel's landing counts as on the panel


def _rms(a):
    a = np.asarray(a, float).ravel()
    return math.sqrt(float(np.sum(a**2)) / a.size)


def test_fgx_and_contact_tracking_recomputed(mixed_run):
    log, m, _ = mixed_run
    ends = [x0 + length * math.cos(math.radians(deg)) + top for x0, deg, length, top in PANELS]
    on = np.zeros(len(log["t_s"]), dtype=bool)
    for w in (1, 2):
        cx = log["com_x_m"] + log[f"p{w}x_m"]
        for (x0, *_), x1 in zip(PANELS, ends):
            on |= (cx >= x0) & (cx <= x1 + LANDING_M)
    assert 0.1 < on.mean() < 0.6
    assert m["on_panel_fraction"] == pytest.approx(on.mean(), abs=2e-3)  # 6-digit CSV at the edges
    for key, other in (("command", "fGx_command_n"), ("measured", "fGx_measured_n")):
        err = log["fGx_desired_n"] - log[other]
        got = m["fGx_tracking_rmse_n"][key]
        assert got["all"] == pytest.approx(_rms(err), rel=1e-3)
        assert got["on_panels"] == pytest.approx(_rms(err[on]), rel=1e-2)
        assert got["off_panels"] == pytest.approx(_rms(err[~on]), rel=1e-2)
    err = np.concatenate([log["p1x_desired_m"] - log["p1x_m"], log["p2x_desired_m"] - log["p2x_m"]])
    both_on = np.concatenate([on, on])
    got = m["contact_x_error_rms_m"]
    assert got["all"] == pytest.approx(_rms(err), rel=1e-3)
    assert got["on_panels"] == pytest.approx(_rms(err[both_on]), rel=1e-2)
    assert got["off_panels"] == pytest.approx(_rms(err[~both_on]), rel=1e-2)
    # wheel 2 alone would give another number: both wheels are in the RMS
    assert abs(got["all"] - _rms(log["p2x_desired_m"] - log["p2x_m"])) > 1e-3 * got["all"]


def test_settle_time_recomputed(mixed_run):
    """From the CoM leaving the last panel to the start of the first 0.5 s inside |error| <= 0.5 deg,
    over every row of log.csv (the run goes on past the finish until all three axes settle)."""
    _, m, log = mixed_run
    t = log["t_s"]
    i0 = int(np.argmax(log["com_x_m"] >= max(x0 + length * math.cos(math.radians(deg)) + top
                                             for x0, deg, length, top in PANELS)))  # fmt: skip
    settled = 0
    for axis in ("roll", "pitch", "yaw"):
        inside = np.abs(log[f"phi_{axis}_rad"][i0:]) * 180.0 / math.pi <= 0.5
        expected = None
        # run starts: an inside step after an outside one (or the first step)
        starts = np.flatnonzero(inside & ~np.r_[False, inside[:-1]])
        for s in starts:
            end = s + np.argmin(inside[s:]) if not inside[s:].all() else len(inside)
            if t[i0 + end - 1] - t[i0 + s] >= 0.5:
                expected = t[i0 + s] - t[i0]
                break
        got = m["settle_time_s"][axis]
        if expected is None:
            assert got is None, axis
        else:
            settled += 1
            assert got == pytest.approx(expected, abs=1.5e-3), axis
    assert settled == 3
    # on this course every axis settles before the finish: the run is not extended
    assert m["settle_run"] == {"steps_to_finish": len(t), "past_finish_s": 0.0, "ended": "settled", "cap_s": 5.0}
    assert t[i0] + max(m["settle_time_s"].values()) + 0.5 <= m["sim_time_s"]


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    """The paper course, closed form: roll settles only after the finish (docs/REPRODUCTION.md)."""
    tmp = tmp_path_factory.mktemp("paper")
    course = load_course("paper")
    # the two-contact loop (docs/REPRODUCTION.md's settling numbers are that loop's)
    cfg = RunConfig(course, strategy="closed-form", duration_s=10.0, flight_handling=False)
    write_run(tmp / "out", simulate(cfg), course)
    _, log = read_log_csv(tmp / "out" / "log.csv")
    return log, json.loads((tmp / "out" / "metrics.json").read_text())


def _first_hold(t, inside, hold_s=0.5):
    """Index of the start of the first run of ``inside`` lasting ``hold_s`` (written apart from the package)."""
    k = 0
    while k < len(inside):
        if not inside[k]:
            k += 1
            continue
        j = k
        while j + 1 < len(inside) and inside[j + 1]:
            j += 1
            if t[j] - t[k] >= hold_s:
                return k, j
        k = j + 1
    return None, None


def test_settling_past_the_finish_recomputed(paper_run):
    log, m = paper_run
    t, x = log["t_s"], log["com_x_m"]
    # the paper course's panels end at x = 6 + 0.5 cos(20 deg) + 0 (no level top)
    i0 = int(np.argmax(x >= 6.0 + 0.5 * math.cos(math.radians(20.0))))
    done = {}
    for axis in ("roll", "pitch", "yaw"):
        s, e = _first_hold(t[i0:], np.abs(np.degrees(log[f"phi_{axis}_rad"][i0:])) <= 0.5)
        assert s is not None, axis
        done[axis] = (t[i0 + s] - t[i0], i0 + e)
        assert m["settle_time_s"][axis] == pytest.approx(done[axis][0], abs=1.5e-3), axis
    # roll is the slowest axis and settles after the finish; the run stops at the step where it
    # has held for 0.5 s
    assert done["roll"][0] > done["pitch"][0] > done["yaw"][0]
    finish = m["sim_time_s"]
    assert t[i0] + done["roll"][0] + 0.5 > finish
    assert len(t) - 1 == max(e for _, e in done.values())
    run = m["settle_run"]
    assert run["ended"] == "settled" and run["steps_to_finish"] == int(np.sum(t < finish - 0.5 * DT))
    assert run["past_finish_s"] == pytest.approx(t[-1] + DT - finish, abs=1e-6)
    # the metrics keep their meaning: up to the finish (the last pre-finish row is past 12 m)
    pre = t < finish - 0.5 * DT
    assert x[pre][-1] > 12.0 and x[pre][-2] <= 12.0
    roll = np.abs(np.degrees(log["phi_roll_rad"]))
    assert m["max_abs_orientation_error_deg"]["roll"] == pytest.approx(roll[pre].max(), rel=1e-4)
    assert m["avg_com_speed_mps"] == pytest.approx((x[pre][-1] - x[0]) / finish, rel=1e-4)


def test_window_speed_on_the_paper_course(paper_run):
    log, m = paper_run
    t, x = log["t_s"], log["com_x_m"]
    a, b = int(np.argmax(x >= 0.0)), int(np.argmax(x >= 10.0))
    assert m["avg_com_speed_window_mps"] == pytest.approx((x[b] - x[a]) / (t[b] - t[a]), rel=1e-4)
    assert m["avg_com_speed_window_mps"] > m["avg_com_speed_mps"] * 1.02  # the window leaves out the start


def test_window_speed_recomputed(mixed_run):
    """``avg_com_speed_window_mps``: CoM x from 0 to the window's end (first crossings), up to the finish."""
    log, m, _ = mixed_run
    assert m["speed_window_m"] == [0.0, 10.0]
    t, x = log["t_s"], log["com_x_m"]
    assert x.max() < 10.0  # this 8 m course does not reach the window's end before the finish
    assert m["avg_com_speed_window_mps"] is None
    # a window inside the course, from the same columns, against the package's function
    from lwhr_qp.claim_metrics import window_speed

    a, b = int(np.argmax(x >= 1.0)), int(np.argmax(x >= 6.0))
    expected = (x[b] - x[a]) / (t[b] - t[a])
    assert window_speed({"t_s": t, "com_x_m": x}, (1.0, 6.0)) == pytest.approx(expected, rel=1e-12)
    assert expected != pytest.approx(m["avg_com_speed_mps"], rel=1e-2)  # not the whole-course average


def test_vertical_load_margin_recomputed(mixed_run):
    """``singular_margins.vertical_load_n``: the smallest commanded f1z + f2z before the finish."""
    log, m, _ = mixed_run
    fz = log["grf_cmd_1z_n"] + log["grf_cmd_2z_n"]
    got = m["singular_margins"]["vertical_load_n"]
    assert got["min"] == pytest.approx(fz.min(), rel=1e-4)
    at = int(np.argmin(np.abs(log["t_s"] - got["t_s"])))
    assert fz[at] == pytest.approx(fz.min(), rel=1e-4)  # the time of the minimum (6-digit CSV: ties)
    # over the steps with both wheels on the ground by MuJoCo's truth (the wheels fly off each drop)
    both = (log["contact_true_1"] == 1) & (log["contact_true_2"] == 1)
    assert 0.5 < both.mean() < 1.0
    assert got["min_in_contact"] == pytest.approx(fz[both].min(), rel=1e-4)
    # the contacts stay about a track width apart: |p1y - p2y| within 0.3-0.7 m (track 0.6 m)
    assert 0.3 < m["singular_margins"]["lateral_separation_m"]["min"] < 0.7


def test_rms_of_values_whose_squares_overflow_is_their_rms_without_a_warning():
    """A gain of 1e200 commands forces near 1e200 N: their squares overflow.  The RMS is still the RMS
    (a numpy overflow warning once went to the console and the metric became null); small values are
    computed as before, bit for bit."""
    import warnings

    from lwhr_qp.claim_metrics import _rms as rms

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert rms(np.array([3e200, -4e200, 0.0, 0.0])) == pytest.approx(2.5e200, rel=1e-12)
        assert rms(np.array([3.0, -4.0, 0.0, 0.0])) == math.sqrt(np.mean(np.array([9.0, 16.0, 0.0, 0.0])))
    assert rms(np.array([])) is None
    assert math.isinf(rms(np.array([np.inf, 1.0])))
