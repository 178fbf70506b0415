"""Flight-handling variants on the paper course and on held-out courses: why a slip-free landing falls.

A diagnostic study, not part of the library: each variant replaces the controller's step for a
wheel airborne or landing (``Controller._step_lost_contact``, the step ``RunConfig(flight_handling=True)``
takes) by a composition of the pieces named below, inside the worker process that runs it.

Pieces (joined with ``+``; ``two-contact`` is the paper's loop, ``shipped`` the first flight handling
(``lwhr_qp.flight.lost_contact_torques`` in every contact mode, 500 N s/m of touchdown damping, no
drop preview), on which every other variant builds; ``default`` alone is the library's flight
handling as it is now, ``RunConfig(flight_handling=True)``):

* ``servo``: the paper's two-contact step (distribution (19)-(21) or the QP, eq. (22), the position
  task (23), (32)), except that an airborne wheel's motor torque becomes the spin servo to ``v / R``
  (``lwhr_qp.flight.spin_servo_torque``), blended with the landing ramp: ``w tau + (1 - w) tau_servo``;
* ``zero_force``: the airborne wheel's GRF in eq. (22) scaled by its contact weight (zero in the air);
* ``no_position_task``: the position task (32) on the airborne wheel scaled by its contact weight;
* ``landing_term``: the shipped landing term on ``f_G,z`` (``lwhr_qp.flight.landing_damping_force``);
* ``flight_hips``: with both wheels airborne, the shipped handling's orientation PD through the hips;
* ``hip_reaction``: the two-contact torque the servo takes off an airborne wheel goes to that leg's
  hip pitch joint instead (same axis), so the body feels the reaction it felt in the paper's loop;
* ``landing_pulse``: the angular momentum the paper's loop would have put into an airborne wheel
  (``integral (tau_two - tau_servo) dt``) is handed to the ground after touchdown as extra wheel
  torque (time constant 40 ms, at the motor limit), the slip-free version of the landing slip's impulse;
  ``pulse_friction_bound`` bounds the total wheel torque by ``0.7 mu f_z R`` (``f_z`` commanded);
  ``traction`` scales the pulse by ``max(0, 1 - |v_t| / 0.3 m/s)``, ``v_t`` the contact point's rolling-direction
  velocity from the state (a traction control);
* ``shipped_one_wheel``: with exactly one wheel airborne, the shipped handling's step;
* ``shipped_both_wheels``: with both wheels airborne (or both landing), the shipped handling's step;
* ``place``: with both wheels airborne, each airborne wheel's contact point is placed for touchdown
  relative to the CoM (a runner placing a foot): a PD along the heading, ``f_x = PLACE_KP (x* - x) -
  PLACE_KD v_x`` on the contact point's heading-frame ``x`` relative to the CoM and its velocity
  relative to the CoM, applied through the leg joints (``J^T f``), weighted by ``(1 - w_1)(1 - w_2)``
  and bounded by ``PLACE_FMAX``; ``place_one`` applies it to any airborne wheel (weight ``1 - w_i``);
  the constants are set with ``place.X=...``, ``place.KP=...``, ``place.KD=...``, ``place.FMAX=...``;
* ``preview``: the terrain map ahead of the wheels lowers the take-off pitch momentum: while a drop
  (a height decrease of more than 5 cm between map samples 2 cm apart) lies between ``B`` m behind
  and ``D`` m ahead of a wheel's contact point, the pitch component of ``mu_G`` (31) gets the bias
  ``K_P,o,y * LEAN`` (a desired pitch of ``LEAN`` deg, in both modes of the step; set with
  ``preview.LEAN=...``, ``preview.D=...``, ``preview.B=...``; with ``preview.BOTH=1`` only where a
  drop lies ahead of both wheels; ``preview.DX=...`` also moves both contacts' targets of eq. (23)
  by ``DX`` m along the heading there; ``preview.ROLL=...`` adds a roll bias ``K_P,o,x * ROLL`` deg,
  signed ``+`` for a drop under the left wheel only and ``-`` under the right wheel only);
* ``traction_cap``: during a landing (``contact.landing > 0``) each wheel's motor torque is clipped to
  ``0.7 mu f_z R``, ``f_z`` the wheel's commanded vertical GRF (a traction limit from the command);
* ``flight.NAME=value``: a constant of ``lwhr_qp.flight`` overridden (e.g. ``flight.KD_LEG_NSPM=150``).

Per run: completion, fall time, max slip, landing slip, peak roll/pitch/yaw error, the contact-estimate
accuracy, and at the first touchdown of the right wheel after a flight of both wheels: the flight's
length, the pitch error, the right contact's x relative to the CoM and the CoM's vertical speed at the
touchdown, and the largest CoM speed within 0.5 s after it.

Usage: python scripts/flight_variants.py [--strategy closed-form] [--workers 2] [--out docs/flight_variants.json]
       [--variants two-contact,shipped,servo,...] [--courses paper,random-1-006,...] [--logs DIR]
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import csv
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

# Where the shipped handling falls on the held-out courses of seed 1, closed form (19 of 50; from
# `lwhr-qp evaluate --random 50 --seed 1 --strategies closed-form --flight-handling`), and three it completes.
# The default set takes ten of them: six that fall with at most 1.3 deg of roll after both wheels flew
# (006, 011, 026, 038, 048, 049) and four that fall rolling (002, 005, 007, 012).
HELD_OUT_FAILS = ("002", "005", "006", "007", "011", "012", "014", "016", "017", "026", "027", "028", "038", "039",
                  "041", "044", "047", "048", "049")  # fmt: skip
HELD_OUT_DEFAULT = ("002", "005", "006", "007", "011", "012", "026", "038", "048", "049", "000", "001")
DEFAULT_COURSES = ("paper",) + tuple(f"random-1-{k}" for k in HELD_OUT_DEFAULT)
DEFAULT_VARIANTS = (
    "two-contact",
    "shipped",
    "servo",
    "servo+zero_force+no_position_task",
    "servo+landing_term",
    "servo+shipped_one_wheel+flight_hips+landing_term",
    "servo+landing_pulse",
    "shipped+flight.KD_LEG_NSPM=150",
)
PAPER_KEYS = ("completed", "max_slip_speed_mps", "peak_roll_deg", "peak_pitch_deg", "peak_yaw_deg",
              "first_both_landing")  # fmt: skip
PULSE_S = 0.04
PULSE_FRICTION_MARGIN = 0.7
TRACTION_SLIP_MPS = 0.3
PREVIEW = {"LEAN": 0.0, "D": 0.4, "B": 0.0, "BOTH": 0.0, "DX": 0.0, "ROLL": 0.0}
PREVIEW_ACTIVE = [False]  # ``preview``: deg, m ahead, m behind
PREVIEW_COURSE = []  # the course of the run in this worker (the controller does not hold it)
PLACE = {"X": 0.0, "KP": 3000.0, "KD": 150.0, "FMAX": 400.0}  # ``place``: target x (m), N/m, N s/m, N
EXTEND = {"KP": 4000.0, "KD": 100.0, "FMAX": 400.0, "FF": 1.0}  # ``extend_one``: N/m, N s/m, N, share factor
MIN_FLIGHT_STEPS = 20  # both wheels airborne for at least 20 control steps (20 ms at the 1 ms control step)


def _course(name: str):
    from lwhr_qp.studies.evaluate import random_course
    from lwhr_qp.terrain import load_course

    if name.startswith("random-"):
        _, seed, index = name.split("-")
        return load_course(random_course(int(seed), int(index)))
    return load_course(name)


def _install(variant: str) -> None:
    """Put the variant's step in place of ``Controller._step_lost_contact`` (this process only)."""
    from lwhr_qp import controller as C
    from lwhr_qp import flight as F

    if not hasattr(C.Controller, "_shipped_step_lost_contact"):
        C.Controller._shipped_step_lost_contact = C.Controller._step_lost_contact
        F._shipped_constants = {k: getattr(F, k) for k in dir(F) if k.isupper()}
    C.Controller._step_lost_contact = C.Controller._shipped_step_lost_contact
    for k, v in F._shipped_constants.items():
        setattr(F, k, v)
    from lwhr_qp import drop_preview as D  # the simulator's preview is built by D.drop_preview_for

    if not hasattr(D, "_library_drop_preview"):
        D._library_drop_preview = D.DropPreview
    D.DropPreview = D._library_drop_preview
    if not hasattr(C.Controller, "_shipped_wrench_task"):
        C.Controller._shipped_wrench_task = C.Controller._wrench_task
    C.Controller._wrench_task = C.Controller._shipped_wrench_task
    from lwhr_qp import indirect

    C.eq23_solve = F.eq23_solve = indirect.eq23_solve
    if variant == "default":  # the library's flight handling, as it is now
        return
    # every other variant builds on the first flight handling, which ``shipped`` names: its
    # one-contact step on one-wheel flights, 500 N s/m of touchdown damping, no library preview
    D.DropPreview = lambda *args, **kw: None
    F.KD_LEG_NSPM = 500.0
    C.Controller._step_lost_contact = _first_step_lost_contact
    parts = variant.split("+")
    place = {"X": 0.0, "KP": 3000.0, "KD": 150.0, "FMAX": 400.0}
    extend = {"KP": 4000.0, "KD": 100.0, "FMAX": 400.0, "FF": 1.0}
    preview = {"LEAN": 0.0, "D": 0.4, "B": 0.0, "BOTH": 0.0, "DX": 0.0, "ROLL": 0.0}
    for p in parts:
        if p.startswith("preview."):
            k, v = p[len("preview.") :].split("=")
            preview[k] = float(v)
        elif p.startswith("place."):
            k, v = p[len("place.") :].split("=")
            place[k] = float(v)
        elif p.startswith("extend."):
            k, v = p[len("extend.") :].split("=")
            extend[k] = float(v)
        elif p.startswith("flight."):
            k, v = p[len("flight.") :].split("=")
            if k not in F._shipped_constants:
                raise SystemExit(f"unknown constant {k!r} of lwhr_qp.flight")
            setattr(F, k, float(v))
    PLACE.update(place)
    EXTEND.update(extend)
    PREVIEW.update(preview)
    opts = {p for p in parts if not p.startswith(("flight.", "place.", "preview.", "extend."))}
    if not hasattr(C.Controller, "_shipped_wrench_task"):
        C.Controller._shipped_wrench_task = C.Controller._wrench_task
    C.Controller._wrench_task = C.Controller._shipped_wrench_task
    from lwhr_qp import indirect

    C.eq23_solve = F.eq23_solve = indirect.eq23_solve
    if "preview" in opts:
        C.Controller._wrench_task = _preview_wrench_task
        opts.discard("preview")
        if PREVIEW["DX"]:
            C.eq23_solve = F.eq23_solve = _preview_eq23
    if opts <= {"two-contact", "shipped"}:
        return
    shipped = _first_step_lost_contact

    def step(self, st, contact, t0, phi, wrench_set, wrench, z_d):
        w = contact.weights
        if "extend_one" in opts:
            if (w[0] < 1.0) != (w[1] < 1.0):
                return _extend_one_step(self, st, contact, t0, wrench_set, wrench, z_d, phi, opts)
            return shipped(self, st, contact, t0, phi, wrench_set, wrench, z_d)
        if "shipped_one_wheel" in opts and (w[0] < 1.0) != (w[1] < 1.0):
            return shipped(self, st, contact, t0, phi, wrench_set, wrench, z_d)
        if "shipped_both_wheels" in opts and w[0] < 1.0 and w[1] < 1.0:
            return shipped(self, st, contact, t0, phi, wrench_set, wrench, z_d)
        if "landing_term" in opts and contact.landing > 0.0:
            wrench_set, wrench = F.with_landing_damping(st, contact, wrench_set, z_d - float(st.com_in_world[2]))
        task = self._contact_task(st, phi, wrench_set, wrench)
        f, f_p = task.grf.copy(), task.position_task_force.copy()
        for i in (0, 1):
            if "zero_force" in opts:
                f[3 * i : 3 * i + 3] *= w[i]
            if "no_position_task" in opts:
                f_p[3 * i : 3 * i + 3] *= w[i]
        task = replace(task, grf=f, position_task_force=f_p)
        tau = self._actuate_paper_maps(st, task)  # actuator order, clipped
        vi = self.model.v_index

        def act(col):  # actuator index of Pinocchio v column ``col``
            return int(np.flatnonzero(self._v_idx == col - 6)[0])

        none = (1.0 - w[0]) * (1.0 - w[1])
        if "flight_hips" in opts and none > 0.0:
            mu_body = st.base_rotation.T @ np.asarray(wrench_set[3:])
            for i in (0, 1):
                tau[act(vi[4 * i])] -= none * 0.5 * mu_body[0]
                tau[act(vi[4 * i + 1])] -= none * 0.5 * mu_body[1]
        p1, p2 = st.contact_relative_to_com
        if "place" in opts or "place_one" in opts:
            RL = self._R_L
            J_all = st.J_contact_geometric
            for i in (0, 1):
                wt = none if "place" in opts else 1.0 - w[i]
                if wt <= 0.0:
                    continue
                x = float(RL[:, 0] @ st.contact_relative_to_com[i])
                vx = float(RL[:, 0] @ (J_all[i] @ st.v - st.com_velocity_in_world))
                fx = PLACE["KP"] * (PLACE["X"] - x) - PLACE["KD"] * vx
                fx = min(max(fx, -PLACE["FMAX"]), PLACE["FMAX"])
                cols = vi[4 * i : 4 * i + 3]
                g = J_all[i][:, cols].T @ (fx * RL[:, 0])
                for c, gc in zip(cols, g):
                    tau[act(int(c))] += wt * gc
        if "landing_pulse" in opts:
            h = self.__dict__.setdefault("_wheel_momentum_nms", [0.0, 0.0])
            for i in (0, 1):
                if w[i] > 0.0 and h[i] != 0.0:
                    k = act(int(self.model.wheel_v_index[i]))
                    lim = float(self.model.torque_limit[k])
                    if "pulse_friction_bound" in opts:
                        fz = max(0.0, float(task.grf[3 * i + 2]))
                        lim = min(lim, PULSE_FRICTION_MARGIN * self.mu * fz * 0.15)
                    p = min(max(h[i] / PULSE_S, -lim - tau[k]), lim - tau[k])
                    if "traction" in opts:  # cut the pulse as the contact point starts to slide
                        n_i = st.contact_normal_in_world[i]
                        v_t = float(F._rolling_direction(p1, p2, n_i) @ (st.J_contact_material[i] @ st.v))
                        p *= max(0.0, 1.0 - abs(v_t) / TRACTION_SLIP_MPS)
                    tau[k] += w[i] * p
                    h[i] -= w[i] * p * self.dt
                    if abs(h[i]) < 1e-4:
                        h[i] = 0.0
        p1, p2 = st.contact_relative_to_com
        for i in (0, 1):
            if w[i] >= 1.0 or "servo" not in opts:
                continue
            a = 1.0 - w[i]
            col = int(self.model.wheel_v_index[i])
            k = act(col)
            servo = F.spin_servo_torque(st, i, col, F._rolling_direction(p1, p2, st.contact_normal_in_world[i]))
            if "hip_reaction" in opts:
                tau[act(vi[4 * i + 1])] += a * (tau[k] - servo)
            if "landing_pulse" in opts:
                h[i] += a * (tau[k] - servo) * self.dt
            tau[k] = w[i] * tau[k] + a * servo
        if "traction_cap" in opts and contact.landing > 0.0:
            for i in (0, 1):
                k = act(int(self.model.wheel_v_index[i]))
                cap = PULSE_FRICTION_MARGIN * self.mu * max(0.0, float(task.grf[3 * i + 2])) * 0.15
                tau[k] = min(max(tau[k], -cap), cap)
        tau = np.minimum(np.maximum(tau, self._neg_limit), self.model.torque_limit)
        res = self.distributor.last
        return tau, self._diagnostics(task, tau, res.strategy, res.solver, res.status, res.solve_time_us, t0)

    C.Controller._step_lost_contact = step


def _first_step_lost_contact(self, st, contact, t0, phi, wrench_set, wrench, z_d):
    """The first flight handling's step: ``lwhr_qp.flight.lost_contact_torques`` in every contact mode."""
    import time

    from lwhr_qp import controller as C
    from lwhr_qp import flight as F

    f_star = self._forward_command(float(st.com_velocity_in_world[0]))
    if contact.landing > 0.0:
        wrench_set, wrench = F.with_landing_damping(st, contact, wrench_set, z_d - float(st.com_in_world[2]))
    out = F.lost_contact_torques(self, st, contact, wrench_set, wrench, f_star)
    tau = np.minimum(np.maximum(out.tau_v[self._v_idx], self._neg_limit), self.model.torque_limit)
    res = out.result
    diag = C.StepDiagnostics(
        phi=phi, wrench_set=wrench_set, wrench=wrench, fGx_desired=f_star, grf=out.grf, p_rel=out.p_rel_local,
        p_x_desired=out.p_x_desired, tau=tau, strategy=res.strategy, solver=res.solver, status=res.status,
        solve_time_us=res.solve_time_us, step_time_us=(time.perf_counter() - t0) * 1e6,
    )  # fmt: skip
    return tau, diag


def _extend_one_step(self, st, contact, t0, wrench_set, wrench, z_d, phi, opts=()):
    """``extend_one``: one wheel airborne (or landing), the other in contact.

    The paper's two-contact step (distribution (19)-(21) or the QP, eqs. (22), (26)-(27)) for the
    body and the supporting leg; the airborne wheel's commanded force is zero (its position task
    (32) scaled by its contact weight), its leg's joints get, instead of their (22) share, a
    leg-extension task along the hip-to-contact line towards the terrain map under the wheel
    (``EXTEND``: a PD on the rim clearance plus ``FF`` times the wheel's two-contact vertical share
    as feed-forward, bounded by ``FMAX``), and its wheel the spin servo to ``v / R``.  All blended
    with the contact weight ``w`` of the airborne wheel: ``w paper + (1 - w) airborne``.
    """
    from lwhr_qp import flight as F

    w = contact.weights
    a = 0 if w[0] < 1.0 else 1
    wa = w[a]
    if contact.landing > 0.0:  # the shipped landing term on f_G,z (as in Controller._step_lost_contact)
        wrench_set, wrench = F.with_landing_damping(st, contact, wrench_set, z_d - float(st.com_in_world[2]))
    task = self._contact_task(st, phi, wrench_set, wrench)
    f_p = task.position_task_force.copy()
    f_p[3 * a : 3 * a + 3] *= wa
    share_z = max(0.0, float(task.grf[3 * a + 2]))
    tau = self._actuate_paper_maps(st, replace(task, position_task_force=f_p))
    vi = self.model.v_index

    def act(col):
        return int(np.flatnonzero(self._v_idx == col - 6)[0])

    leg_cols = vi[4 * a : 4 * a + 3]
    J = st.J_contact_geometric[a]
    d = st.contact_in_world[a] - F.hip_in_world(st, a)
    u = d / np.linalg.norm(d)
    rate = float(u @ (J[:, 6:] @ st.v[6:]))
    f_len = EXTEND["FF"] * share_z + EXTEND["KP"] * (contact.clearance_m[a] + F.TOUCHDOWN_PRESS_M) - EXTEND["KD"] * rate
    f_len = min(max(f_len, -EXTEND["FMAX"]), EXTEND["FMAX"])
    g = J[:, leg_cols].T @ (f_len * u)
    if "ext_swing" in opts:  # the shipped fore-aft hold of the airborne leg (place at takeoff, base frame)
        legs = self._airborne_legs
        if legs.targets[a] is None:
            rel = st.base_rotation.T @ (st.contact_in_world[a] - st.base_position_in_world)
            legs.targets[a] = float(rel[0])
        g = g + F.leg_swing_torque(st, a, leg_cols, legs.targets[a])[leg_cols]
    for c, gc in zip(leg_cols, g):
        k = act(int(c))
        tau[k] = wa * tau[k] + (1.0 - wa) * gc
    p1, p2 = st.contact_relative_to_com
    col = int(self.model.wheel_v_index[a])
    k = act(col)
    servo = F.spin_servo_torque(st, a, col, F._rolling_direction(p1, p2, st.contact_normal_in_world[a]))
    missing = (1.0 - wa) * (tau[k] - servo)  # the airborne wheel's (22) torque that the servo replaces
    if "ext_hip" in opts:  # ... to the airborne leg's hip pitch (same axis): the body feels its reaction
        tau[act(int(vi[4 * a + 1]))] += missing
    if "ext_support" in opts:  # ... to the supporting wheel's motor
        tau[act(int(self.model.wheel_v_index[1 - a]))] += missing
    tau[k] = wa * tau[k] + (1.0 - wa) * servo
    tau = np.minimum(np.maximum(tau, self._neg_limit), self.model.torque_limit)
    grf = task.grf.copy()
    grf[3 * a : 3 * a + 3] *= wa
    res = self.distributor.last
    return tau, self._diagnostics(replace(task, grf=grf), tau, res.strategy, res.solver, res.status,
                                  res.solve_time_us, t0)  # fmt: skip


def _drop_near(course, x: float, y: float) -> bool:
    xs = np.arange(x - PREVIEW["B"], x + PREVIEW["D"] + 1e-9, 0.02)
    h = course.heights(xs, np.full_like(xs, y))
    return bool(np.any(np.diff(h) < -0.05))


def _preview_eq23(*args):
    from lwhr_qp import indirect

    x = list(indirect.eq23_solve(*args))
    if PREVIEW_ACTIVE[0]:
        x[2] += PREVIEW["DX"]
        x[3] += PREVIEW["DX"]
    return x


def _preview_wrench_task(self, st, ground_height_m):
    """The shipped task layer (29)-(31), (18), with the pitch bias of ``preview`` near a drop."""
    from lwhr_qp import controller as C

    phi, wrench_set, wrench, z_d = C.Controller._shipped_wrench_task(self, st, ground_height_m)
    course = PREVIEW_COURSE[0]
    (x1, y1, _), (x2, y2, _) = st.contact_in_world.tolist()
    d1, d2 = _drop_near(course, x1, y1), _drop_near(course, x2, y2)
    PREVIEW_ACTIVE[0] = bool((d1 and d2) or (not PREVIEW["BOTH"] and (d1 or d2)))
    if PREVIEW_ACTIVE[0]:
        wrench_set = wrench_set.copy()
        side = 1.0 if (d2 and not d1) else -1.0 if (d1 and not d2) else 0.0
        roll = side * float(self._kp_o[0]) * math.radians(PREVIEW["ROLL"])
        wrench_set[3:] += self._R_L @ np.array([roll, float(self._kp_o[1]) * math.radians(PREVIEW["LEAN"]), 0.0])
        wrench = C.reset_wrench(wrench_set, *st.contact_relative_to_com)
    return phi, wrench_set, wrench, z_d


def _first_both_landing(log) -> dict | None:
    """The right wheel's first touchdown after a flight of both wheels (MuJoCo's truth, >= 20 ms)."""
    t = log["t_s"]
    c1, c2 = np.asarray(log["contact_true_1"], bool), np.asarray(log["contact_true_2"], bool)
    both_air = ~c1 & ~c2
    wheels = np.asarray(log["tau_right_wheel_nm"]) + np.asarray(log["tau_left_wheel_nm"])
    for k in np.flatnonzero(c1[1:] & ~c1[:-1]) + 1:
        start = k - 1
        while start > 0 and not c1[start - 1]:
            start -= 1
        if both_air[start:k].sum() >= MIN_FLIGHT_STEPS:  # a flight, not a one-step flicker of the contact
            after = (t >= t[k]) & (t <= t[k] + 0.5)
            return {
                "t_s": round(float(t[k]), 3),
                "flight_s": round(float(t[k] - t[start]), 3),
                "pitch_error_deg": round(math.degrees(float(log["phi_pitch_rad"][k])), 2),
                "contact_x_rel_com_m": round(float(log["p1x_m"][k]), 3),
                "com_vz_mps": round(float(log["com_vz_mps"][k]), 2),
                "peak_fz_n": round(float(np.max(log["grf_meas_1z_n"][(t >= t[k]) & (t <= t[k] + 0.1)]))),
                "max_com_vx_after_mps": round(float(np.max(log["com_vx_mps"][after])), 2),
                "slip_after_mps": round(float(np.max(log["slip_1_mps"][(t >= t[k]) & (t <= t[k] + 0.1)])), 3),
                # angular momentum the wheel motors put into both wheels during the flight (about their axes)
                "wheel_torque_impulse_nms": round(float(np.sum(wheels[start:k] * np.diff(t)[start:k])), 3),
            }
    return None


def _write_log(path: Path, log) -> None:
    names = list(log.keys())
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for k in range(len(log["t_s"])):
            w.writerow([log[n][k] for n in names])


def run(job) -> dict:
    course, strategy, variant, logs = job
    _install(variant)
    from lwhr_qp.sim import RunConfig, simulate

    PREVIEW_COURSE[:] = [_course(course)]
    cfg = RunConfig(
        PREVIEW_COURSE[0],
        strategy=strategy,
        solver=None if strategy == "closed-form" else "proxqp",
        duration_s=10.0,
        flight_handling="two-contact" not in variant.split("+"),
    )
    r = simulate(cfg)
    if logs:
        _write_log(Path(logs) / f"{course}_{strategy}_{variant}.csv", r.log)
    m = r.metrics
    oe = m["max_abs_orientation_error_deg"]
    return {
        "course": course,
        "strategy": strategy,
        "variant": variant,
        "completed": m["completed"],
        "end_s": round(m["sim_time_s"], 3),
        "avg_com_speed_mps": round(m["avg_com_speed_mps"], 3),
        "max_slip_speed_mps": round(m["max_slip_speed_mps"], 3),
        "landing_slip_mps": None if m["landing_slip_mps"] is None else round(m["landing_slip_mps"], 3),
        "peak_roll_deg": round(oe["roll"], 2),
        "peak_pitch_deg": round(oe["pitch"], 2),
        "peak_yaw_deg": round(oe["yaw"], 2),
        "contact_estimate_accuracy": round(m["contact_estimate_accuracy"], 4),
        "first_both_landing": _first_both_landing(r.log),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--strategy", default="closed-form")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--variants", default=",".join(DEFAULT_VARIANTS))
    ap.add_argument("--courses", default=",".join(DEFAULT_COURSES))
    ap.add_argument("--logs", default=None, help="folder for each run's log (CSV, the log.csv columns)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent.parent / "docs" / "flight_variants.json"))
    args = ap.parse_args()
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    courses = [c.strip() for c in args.courses.split(",") if c.strip()]
    if args.logs:
        Path(args.logs).mkdir(parents=True, exist_ok=True)
    jobs = [(c, args.strategy, v, args.logs) for v in variants for c in courses]
    rows = []
    with cf.ProcessPoolExecutor(max_workers=args.workers) as ex:
        for row in ex.map(run, jobs):
            rows.append(row)
            print(json.dumps({k: row[k] for k in ("variant", "course", "completed", "max_slip_speed_mps")}), flush=True)
    summary = {}
    for v in variants:
        mine = [r for r in rows if r["variant"] == v]
        held = [r for r in mine if r["course"] != "paper"]
        paper = [r for r in mine if r["course"] == "paper"]
        summary[v] = {
            "held_out_completed": sum(r["completed"] for r in held),
            "held_out_total": len(held),
            "paper": {k: paper[0][k] for k in PAPER_KEYS} if paper else None,
        }
    Path(args.out).write_text(json.dumps({"strategy": args.strategy, "summary": summary, "runs": rows}, indent=1))
    for v, s in summary.items():
        print(f"{v:58s} held-out {s['held_out_completed']}/{s['held_out_total']}  paper {s['paper']}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
