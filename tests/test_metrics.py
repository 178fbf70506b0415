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
    header, log = read_log_csv(tmp / "out" / "log.csv")
    metrics = json.loads((tmp / "out" / "metrics.json").read_text())
    return log, metrics


def _friction_ratio(log, wheel, slope_column):
    f = np.stack([log[f"grf_cmd_{wheel}{a}_n"] for a in "xyz"], axis=1)
    th = log[slope_column]
    n = np.stack([-np.sin(th), np.zeros_like(th), np.cos(th)], axis=1)  # the ramp rises along +x
    fn = np.sum(f * n, axis=1)
    ft = np.linalg.norm(f - fn[:, None] * n, axis=1)
    assert np.all(fn > 1e-6)  # no pulling command on this course: no capped ratios
    return ft / (MU * fn)


def test_course_exercises_both_wheels_slopes_and_tops(mixed_run):
    log, m = mixed_run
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
    log, m = mixed_run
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
    log, m = mixed_run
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
    """From the CoM leaving the last panel to the start of the first 0.5 s inside |error| <= 0.5 deg."""
    log, m = mixed_run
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
    assert settled >= 1  # the course is long enough for at least one axis to settle
