"""The friction keys of ``metrics.json`` recomputed from ``log.csv``, on both paths.

The paper course at mu = 0.5 with the closed form (the default loop): its commands leave the cones
on the one-wheel panels, pull on the ground on a few steps with a wheel in contact, and MuJoCo's
measured forces stay near the cone.  Every value is recomputed below from the CSV text, one wheel-step
at a time, from docs/OUTPUTS.md's definitions (not with ``lwhr_qp.friction``).
"""

import json
import math

import pytest

from lwhr_qp.outputs import write_run
from lwhr_qp.sim import RunConfig, simulate
from lwhr_qp.terrain import load_course

from .test_metrics import read_log_csv

MU = 0.5


def _ratio_parts(log, kind, w, k):
    """(f_n, f_t) of wheel ``w`` at row ``k``: the force against the normal (-sin theta, 0, cos theta)."""
    fx, fy, fz = (float(log[f"grf_{kind}_{w}{a}_n"][k]) for a in "xyz")
    th = float(log[f"theta_g{w}_rad"][k])
    nx, nz = -math.sin(th), math.cos(th)
    fn = fx * nx + fz * nz
    tx, ty, tz = fx - fn * nx, fy, fz - fn * nz
    return fn, math.sqrt(tx * tx + ty * ty + tz * tz)


def _recomputed(log):
    commanded = realized = 0.0
    tension = 0
    for k in range(len(log["t_s"])):
        pulled = False
        for w in (1, 2):
            touching = log[f"contact_true_{w}"][k] == 1
            fn, ft = _ratio_parts(log, "cmd", w, k)
            if fn > 1e-6:
                commanded = max(commanded, ft / (MU * fn))
            elif touching:
                pulled = True
            fn, ft = _ratio_parts(log, "meas", w, k)
            if touching and fn > 1e-6:
                realized = max(realized, ft / (MU * fn))
        tension += pulled
    return commanded, realized, tension


@pytest.fixture(scope="module", params=[True, False], ids=["compiled", "python"])
def run(request, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("friction")
    course = load_course("paper")
    result = simulate(RunConfig(course, friction=MU, settle=False, fast_path=request.param))
    write_run(tmp / "out", result, course)
    _, log = read_log_csv(tmp / "out" / "log.csv")
    return log, json.loads((tmp / "out" / "metrics.json").read_text())


def test_friction_keys_recomputed_from_log_csv(run):
    log, m = run
    commanded, realized, tension = _recomputed(log)
    assert m["completed"]
    # log.csv keeps 6 significant digits; the commanded peak has a ~1 N normal load, so its
    # relative rounding is that of a 6-digit force over f_n
    assert m["max_friction_ratio_commanded"] == pytest.approx(commanded, rel=1e-3)
    assert m["max_friction_ratio"] == m["max_friction_ratio_commanded"]  # the alias
    assert m["max_friction_ratio_realized"] == pytest.approx(realized, rel=1e-4)
    assert m["tension_steps"] == tension
    # what the run is here for: commands far outside the cones and some pulling on the ground, while
    # MuJoCo's forces stay near the cone (above 1 only at a drop's edge: docs/OUTPUTS.md)
    assert commanded > 5.0 and 0 < tension < 100 and realized < 2.0
    assert m["nonpositive_normal_command_steps"] >= tension
