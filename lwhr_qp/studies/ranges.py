"""The wide course generator (``evaluate --ranges wide``) and the passability argument behind it.

Every wide course is drawn from :data:`WIDE_RANGES` and each panel and push is kept only if the
argument of docs/RANGES.md says the course stays passable for this robot; a draw that fails is
drawn again (rejection sampling: the courses are uniform over the passable part of the ranges).
The argument rests on four pieces, each a function here:

* :func:`model_time_at` / :func:`speed_band`: where the robot is and how fast, from a first-order
  speed model (the Sec. IV-B forward command ``f_Gx = k_D,x (v_d - v) - a`` on the whole mass) with
  a time constant and a start delay fitted per strategy family to runs on flat ground;
* :func:`friction_needed`: climbing a slope needs ``mu >= tan(theta)`` plus the drive force over the
  normal load (at the slow end of the speed band);
* :data:`ONE_WHEEL_RISE_MAX_M`: a one-wheel panel never lifts its wheel so high that the robot,
  legs held rigid, would have its CoM over the lower wheel;
* :func:`landing_x_worst`: a wheel launched off a ramp (ballistic, legs rigid) lands before the
  next ramp on its track, at any speed of the band;

and the course ends where the slower model still finishes inside the default run time
(:func:`reachable_m`).
"""

from __future__ import annotations

import json
import math

import numpy as np

from .. import params as P
from ..errors import InvalidInputError

# The wide ranges (uniform; integers inclusive).  The paper ranges are lwhr_qp.studies.evaluate.RANGES.
WIDE_RANGES = {
    "generator": "wide",
    "panels": [0, 8],
    "slope_deg": [10.0, 32.0],
    "panel_length_m": [0.3, 0.6],  # along the slope
    "top_length_m": [0.0, 1.0],  # the flat top after the ramp (course.panel.top_length)
    "flat_top_share": 0.5,  # share of panels with a flat top; the others are wedges (top 0)
    "wheels": ["both", "right", "left"],
    "first_panel_x_m": [1.5, 2.5],
    "spacing_m": [0.8, 2.5],  # ramp start to ramp start
    "runout_m": [3.0, 28.0],  # from the last drop to the finish, cut to max_length_m and reachable_m
    "max_length_m": 30.0,
    "friction": [0.45, 1.0],
    "pushes": [0, 3],
    "push_axes": ["x", "y"],  # fore-aft or lateral, with equal probability
    "push_force_n": [-100.0, 100.0],
    "push_on_panel_share": 0.5,  # share of pushes timed while the CoM is over a panel (by one speed model)
    "push_t_s": [0.3, None],  # None: up to the speed model's finish time
    "push_duration_s": [0.1, 0.1],
    "passable": {  # docs/RANGES.md
        "speed_mps": 5.0,  # the speed model's reference v_d (the default --speed)
        # x(t) = v_d (t' - tau (1 - exp(-t' / tau))), t' = t - delay: least-squares fits to the CoM x of
        # 10 s runs on a flat 30 m course at friction 0.8, tuned gains (RMS 0.047 m and 0.033 m; docs/RANGES.md)
        "speed_models": {"paper maps": {"tau_s": 1.80, "delay_s": 0.475}, "wbc": {"tau_s": 2.65, "delay_s": 0.35}},
        "duration_s": 10.0,  # the default --duration: the slower model must finish inside it ...
        "finish_margin_s": 0.5,  # ... by this margin ...
        "panel_time_s": 0.35,  # ... with this allowance per panel (wbc lost 0.24-0.34 s per panel, docs/RANGES.md)
        "min_friction_margin": 0.05,  # mu - tan(theta) at least this, even where the drive force is ~0
        "draws_per_item": 100,  # rejection draws before a course gets no further panel (or push)
    },
}

TOTAL_MASS_KG = P.M_B + 2.0 * (2.0 * P.M_L + P.M_W + P.M_HIP)  # Fig. 4: 24 kg


def home_com_height() -> float:
    """The CoM height (m) at the home posture on flat ground, from Fig. 4's masses (each link's
    mass at its midpoint, the wheel's at its axle): 0.947 m."""
    _, pitch, knee, _ = P.HOME_LEG_Q
    hip = P.HOME_BASE_HEIGHT - P.H_B / 2.0
    thigh = hip - P.L / 2.0 * math.cos(pitch)
    shank = hip - P.L * math.cos(pitch) - P.L / 2.0 * math.cos(pitch + knee)
    legs = P.M_L * (thigh + shank) + P.M_W * P.R + P.M_HIP * hip
    return (P.M_B * P.HOME_BASE_HEIGHT + 2.0 * legs) / TOTAL_MASS_KG


# A one-wheel panel's rise stays below the height at which the robot, its legs held rigid, would
# tilt about the lower wheel until its CoM is above that wheel: W_B sin(atan((W_B / 2) / z_CoM)).
ONE_WHEEL_RISE_MAX_M = P.W_B * math.sin(math.atan2(P.W_B / 2.0, home_com_height()))  # 0.181 m


def model_x(t: float, v_d: float, model: dict) -> float:
    """Distance (m) after ``t`` s from rest: ``v_d (t' - tau (1 - exp(-t' / tau)))``, ``t' = t - delay``."""
    tau, tp = model["tau_s"], max(0.0, t - model["delay_s"])
    return v_d * (tp - tau * (1.0 - math.exp(-tp / tau)))


def model_time_at(x: float, v_d: float, model: dict) -> float:
    """The time (s) the speed model reaches ``x`` (bisection on :func:`model_x`, monotonic)."""
    lo, hi = model["delay_s"], model["delay_s"] + 1.0
    while model_x(hi, v_d, model) < x:
        hi += 2.0 * (hi - model["delay_s"])
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if model_x(mid, v_d, model) < x else (lo, mid)
    return 0.5 * (lo + hi)


def model_speed(x: float, v_d: float, model: dict) -> float:
    """The speed model's speed (m/s) at ``x``: ``v_d (1 - exp(-t' / tau))``."""
    tp = model_time_at(x, v_d, model) - model["delay_s"]
    return v_d * (1.0 - math.exp(-tp / model["tau_s"]))


def speed_band(x: float, ranges: dict) -> tuple[float, float]:
    """The speeds (m/s) a strategy may have at ``x``: the slowest and the fastest speed model, less and
    plus one push's speed change (:func:`push_dv`)."""
    p = ranges["passable"]
    vs = [model_speed(x, p["speed_mps"], m) for m in p["speed_models"].values()]
    dv = push_dv(ranges)
    return max(0.0, min(vs) - dv), max(vs) + dv


def push_dv(ranges: dict) -> float:
    """The largest speed change (m/s) one push of the ranges gives the whole robot: |F| T / m."""
    f = max(abs(v) for v in ranges["push_force_n"])
    return f * max(ranges["push_duration_s"]) / TOTAL_MASS_KG


def friction_needed(slope_deg: float, x: float, ranges: dict) -> float:
    """The friction a panel at ``x`` needs: ``tan(theta) + max(margin, F_drive / (m g cos(theta)))``,
    the drive force ``k_D,x (v_d - v)`` at the low end of :func:`speed_band` (the most drive force)."""
    v_d = ranges["passable"]["speed_mps"]
    v = speed_band(x, ranges)[0]
    s = math.radians(slope_deg)
    drive = P.PAPER_GAINS.kd_x * (v_d - v) / (TOTAL_MASS_KG * P.GRAVITY_MPS2 * math.cos(s))
    return math.tan(s) + max(ranges["passable"]["min_friction_margin"], drive)


def landing_x(panel: dict, v: float) -> float:
    """Where a wheel that rode ``panel`` at speed ``v`` lands (m), legs rigid: off the ramp's top at
    ``(v cos, v sin)`` onto the ground, or, if that flight comes down on the flat top, off the drop."""
    s = math.radians(panel["slope_deg"])
    h = panel["length"] * math.sin(s)
    x_top = panel["x"] + panel["length"] * math.cos(s)
    x_end = x_top + panel.get("top_length", 0.0)
    vx, vz, g = v * math.cos(s), v * math.sin(s), P.GRAVITY_MPS2
    if x_top + vx * 2.0 * vz / g <= x_end:  # back down at height h on the top, then over the drop
        return x_end + vx * math.sqrt(2.0 * h / g)
    return x_top + vx * (vz + math.sqrt(vz * vz + 2.0 * g * h)) / g


def landing_x_worst(panel: dict, v_lo: float, v_hi: float) -> float:
    """The farthest :func:`landing_x` over speeds in ``[v_lo, v_hi]``.  Each of its two cases grows with
    the speed, but the switch from "down on the top, then off the drop" to "clears the top" (at
    ``v*^2 = top g / sin(2 theta)``) shortens the flight, so the top case's value at ``min(v*, v_hi)``
    can be the farthest."""
    worst = landing_x(panel, v_hi)
    top = panel.get("top_length", 0.0)
    if top > 0.0:
        s = math.radians(panel["slope_deg"])
        v_star = math.sqrt(top * P.GRAVITY_MPS2 / math.sin(2.0 * s))
        if v_star >= v_lo:
            worst = max(worst, landing_x(panel, min(v_star, v_hi)))
    return worst


def _tracks(wheels: str) -> set[str]:
    return {"right", "left"} if wheels == "both" else {wheels}


def panel_passable(panel: dict, earlier: list[dict], friction: float, ranges: dict) -> bool:
    """The panel against the course's friction, a one-wheel rise, and the landings of the earlier
    panels on its tracks (each at the worst speed of its :func:`speed_band`)."""
    if friction < friction_needed(panel["slope_deg"], panel["x"], ranges):
        return False
    rise = panel["length"] * math.sin(math.radians(panel["slope_deg"]))
    if panel["wheels"] != "both" and rise > ONE_WHEEL_RISE_MAX_M:
        return False
    for q in earlier:
        if _tracks(q["wheels"]) & _tracks(panel["wheels"]):
            if panel["x"] < landing_x_worst(q, *speed_band(q["x"], ranges)):
                return False
    return True


def panel_end(panel: dict) -> float:
    """The x of a panel's drop: ramp run plus flat top."""
    s = math.radians(panel["slope_deg"])
    return panel["x"] + panel["length"] * math.cos(s) + panel.get("top_length", 0.0)


def _draw_panels(rng, friction: float, ranges: dict) -> tuple[list[dict], float]:
    """The panels and the first ramp's x (where a course without panels starts its run-out)."""
    lo, hi = ranges["panels"]
    n = int(rng.integers(lo, hi + 1))
    first = float(rng.uniform(*ranges["first_panel_x_m"]))
    panels: list[dict] = []
    for k in range(n):
        for _ in range(ranges["passable"]["draws_per_item"]):
            x = first if k == 0 else panels[-1]["x"] + float(rng.uniform(*ranges["spacing_m"]))
            p = {"x": round(x, 4), "slope_deg": round(float(rng.uniform(*ranges["slope_deg"])), 3),
                 "length": round(float(rng.uniform(*ranges["panel_length_m"])), 4),
                 "wheels": str(ranges["wheels"][int(rng.integers(len(ranges["wheels"])))])}  # fmt: skip
            if rng.random() < ranges["flat_top_share"]:
                p["top_length"] = round(float(rng.uniform(*ranges["top_length_m"])), 4)
            if panel_passable(p, panels, friction, ranges):
                panels.append(p)
                break
        else:
            break  # no passable panel in this many draws: the course ends its panels here
    return panels, first


def _draw_pushes(rng, panels: list[dict], t_finish: float, ranges: dict) -> list[dict]:
    lo, hi = ranges["pushes"]
    v_d, models = ranges["passable"]["speed_mps"], list(ranges["passable"]["speed_models"].values())
    t_lo = ranges["push_t_s"][0]
    t_hi = t_finish if ranges["push_t_s"][1] is None else ranges["push_t_s"][1]
    pushes: list[dict] = []
    for _ in range(int(rng.integers(lo, hi + 1))):
        for _ in range(ranges["passable"]["draws_per_item"]):
            axis = str(ranges["push_axes"][int(rng.integers(len(ranges["push_axes"])))])
            f = round(float(rng.uniform(*ranges["push_force_n"])), 2)
            d = round(float(rng.uniform(*ranges["push_duration_s"])), 3)
            if panels and rng.random() < ranges["push_on_panel_share"]:
                p, m = panels[int(rng.integers(len(panels)))], models[int(rng.integers(len(models)))]
                t = model_time_at(float(rng.uniform(p["x"], panel_end(p))), v_d, m)  # one family's time there
            else:
                t = float(rng.uniform(t_lo, t_hi))
            t = round(t, 3)
            if all(abs(t - q["t"]) >= max(d, q["duration"]) for q in pushes):  # one push at a time
                force = [f, 0.0, 0.0] if axis == "x" else [0.0, f, 0.0]
                pushes.append({"t": t, "force": force, "duration": d})
                break
    return sorted(pushes, key=lambda q: q["t"])


def reachable_m(n_panels: int, ranges: dict) -> float:
    """The longest course (m) the slower speed model finishes in time: by ``duration_s - finish_margin_s``
    less ``panel_time_s`` per panel (the time a strategy loses on each panel, measured; docs/RANGES.md)."""
    p = ranges["passable"]
    t = p["duration_s"] - p["finish_margin_s"] - p["panel_time_s"] * n_panels
    return min(model_x(t, p["speed_mps"], m) for m in p["speed_models"].values())


def wide_course(seed: int, index: int, ranges: dict = WIDE_RANGES) -> dict:
    """Course ``index`` of ``seed`` from the wide ranges: a course dict, passable by docs/RANGES.md."""
    rng = np.random.default_rng([int(seed), int(index)])
    friction = round(float(rng.uniform(*ranges["friction"])), 3)
    panels, first = _draw_panels(rng, friction, ranges)
    lo, hi = ranges["runout_m"]
    while panels and max(panel_end(q) for q in panels) + lo > reachable_m(len(panels), ranges):
        panels.pop()  # the course would not end in time: it loses its last panels
    end = max((panel_end(q) for q in panels), default=first)
    room = min(ranges["max_length_m"], reachable_m(len(panels), ranges)) - end
    runout = float(rng.uniform(lo, max(lo, min(hi, room))))
    length = round(end + runout, 3)
    p = ranges["passable"]
    t_finish = max(model_time_at(length, p["speed_mps"], m) for m in p["speed_models"].values())
    course = {
        "name": f"wide-{seed}-{index:03d}",
        "description": f"wide course {index} of seed {seed} (lwhr_qp.studies.ranges.WIDE_RANGES)",
        "friction": friction,
        "length": length,
        "panel": panels,
        "push": _draw_pushes(rng, panels, t_finish, ranges),
    }
    return {"course": course}


def range_sets() -> dict[str, dict]:
    """``{name: ranges}`` for ``--ranges``."""
    from .evaluate import RANGES

    return {"paper": RANGES, "wide": WIDE_RANGES}


def ranges_by_name(name: str, friction: tuple[float, float] | None = None) -> dict:
    """The ranges ``--ranges NAME`` selects (``paper``: the evaluation's ``RANGES``; ``wide``:
    :data:`WIDE_RANGES`), a copy, with the friction range replaced when given (``--friction-range``)."""
    sets = range_sets()
    if name not in sets:
        raise InvalidInputError(f"--ranges {name!r}: choose from {', '.join(sets)}")
    out = json.loads(json.dumps(sets[name]))
    if friction is not None:
        out["friction"] = [float(friction[0]), float(friction[1])]
    return out


__all__ = ["ONE_WHEEL_RISE_MAX_M", "WIDE_RANGES", "friction_needed", "home_com_height", "landing_x", "landing_x_worst",
           "model_speed", "model_time_at", "panel_passable", "ranges_by_name", "reachable_m", "speed_band",
           "wide_course"]  # fmt: skip
