"""Flight and landing: the paper's two-contact loop against the flight handling (the default).

Per course and strategy: completion, max slip, slip within 100 ms of each touchdown, peak
measured vertical GRF per landing, the largest joint-torque step (per control step, as a
fraction of the motor limit) within 100 ms of a touchdown, and the contact-estimate accuracy.
Then the drop test on flat ground, and the lowest friction each strategy completes the paper
course at.  Writes docs/flight_study.json.  Usage: python scripts/flight_study.py [--quick]

``--flight-only [--workers N] [--out PATH]``: the flight handling's side only (every course,
drop and friction run of the handling), N runs at a time, written to PATH
(default docs/flight_default.json).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from lwhr_qp import params as P
from lwhr_qp.contact_state import touchdowns
from lwhr_qp.model import LwhrModel
from lwhr_qp.sim import RunConfig, simulate
from lwhr_qp.terrain import load_course

STRATEGIES = ("closed-form", "qp", "auto")
WINDOW_S = 0.1


def landing_table(log) -> list[dict]:
    """One row per true touchdown: wheel, time, peak measured f_z and slip within WINDOW_S, torque step."""
    t = log["t_s"]
    limits = LwhrModel().torque_limit
    tau = np.stack([log[f"tau_{n}_nm"] for n in P.JOINT_NAMES], axis=1)
    dtau = np.vstack([np.zeros((1, 8)), np.abs(np.diff(tau, axis=0))]) / limits
    rows = []
    for w in (1, 2):
        for k in touchdowns(log[f"contact_true_{w}"]):
            win = (t >= t[k]) & (t <= t[k] + WINDOW_S)
            rows.append(
                {
                    "wheel": w,
                    "t_s": round(float(t[k]), 3),
                    "peak_fz_n": round(float(log[f"grf_meas_{w}z_n"][win].max()), 1),
                    "slip_mps": round(float(log[f"slip_{w}_mps"][win].max()), 3),
                    "max_torque_step_fraction": round(float(dtau[win].max()), 3),
                }
            )
    return sorted(rows, key=lambda r: r["t_s"])


def summary(r) -> dict:
    m = r.metrics
    keys = ("completed", "fell", "avg_com_speed_mps", "max_slip_speed_mps", "landing_slip_mps", "airborne_time_s",
            "contact_estimate_accuracy", "grf_tracking_rmse_n")  # fmt: skip
    out = {k: m[k] for k in keys}
    out["peak_pitch_deg"] = m["max_abs_orientation_error_deg"]["pitch"]
    out["events"] = m["events"]
    out["landings"] = landing_table(r.log)
    return out


def run(course, strategy, flight, friction=None, gains="tuned"):
    cfg = RunConfig(
        load_course(course),
        strategy=strategy,
        solver=None if strategy == "closed-form" else "proxqp",
        gains=gains,
        friction=friction,
        duration_s=10.0,
        flight_handling=flight,
    )
    return simulate(cfg)


def main(quick: bool = False) -> dict:
    report: dict = {"courses": {}, "drop": {}, "friction": {}}
    for course, gains in (("paper", "tuned"), ("flat", "tuned"), ("slope", "stiff-height")):
        for s in STRATEGIES:
            for flight in (False, True):
                key = f"{course}/{s}/{'flight' if flight else 'two-contact'}"
                report["courses"][key] = summary(run(course, s, flight, gains=gains))
                print(key, {k: report["courses"][key][k] for k in ("completed", "max_slip_speed_mps")}, flush=True)
    for s in STRATEGIES:
        for flight in (False, True):
            for w in (20.0, -20.0):
                cfg = RunConfig(load_course("flat"), strategy=s, solver=None if s == "closed-form" else "proxqp",
                                speed_mps=0.0, duration_s=2.0, spawn_height_m=0.05, initial_wheel_speed_radps=w,
                                flight_handling=flight)  # fmt: skip
                key = f"{s}/{'flight' if flight else 'two-contact'}/{w:+.0f}radps"
                report["drop"][key] = summary(simulate(cfg))
    frictions = (0.3, 0.35, 0.4, 0.45, 0.5) if not quick else (0.4,)
    for s in STRATEGIES:
        for flight in (False, True):
            done = [mu for mu in frictions if run("paper", s, flight, friction=mu).metrics["completed"]]
            report["friction"][f"{s}/{'flight' if flight else 'two-contact'}"] = {
                "completed_at": done,
                "lowest": min(done) if done else None,
            }
    return report


def _flight_job(job):
    kind, a, b, c = job
    if kind == "course":
        return job, summary(run(a, b, True, gains=c))
    if kind == "drop":
        cfg = RunConfig(load_course("flat"), strategy=a, solver=None if a == "closed-form" else "proxqp",
                        speed_mps=0.0, duration_s=2.0, spawn_height_m=0.05, initial_wheel_speed_radps=b,
                        flight_handling=True)  # fmt: skip
        return job, summary(simulate(cfg))
    r = run("paper", a, True, friction=b)
    return job, {k: r.metrics[k] for k in ("completed", "fell", "max_slip_speed_mps", "avg_com_speed_mps")}


def flight_only(workers: int) -> dict:
    import concurrent.futures as cf

    jobs = [("course", c, s, g) for c, g in (("paper", "tuned"), ("flat", "tuned"), ("slope", "stiff-height"))
            for s in STRATEGIES]  # fmt: skip
    jobs += [("drop", s, w, None) for s in STRATEGIES for w in (20.0, -20.0)]
    jobs += [("friction", s, mu, None) for s in STRATEGIES for mu in (0.3, 0.35, 0.4, 0.45, 0.5)]
    report: dict = {"courses": {}, "drop": {}, "friction": {}}
    with cf.ProcessPoolExecutor(max_workers=workers) as ex:
        for (kind, a, b, _), out in ex.map(_flight_job, jobs):
            if kind == "course":
                report["courses"][f"{a}/{b}/flight"] = out
            elif kind == "drop":
                report["drop"][f"{a}/flight/{b:+.0f}radps"] = out
            else:
                report["friction"].setdefault(f"{a}/flight", {})[str(b)] = out
            print(kind, a, b, {k: out[k] for k in ("completed", "max_slip_speed_mps")}, flush=True)
    for runs in report["friction"].values():
        done = [float(mu) for mu, r in runs.items() if r["completed"]]
        runs["lowest"] = min(done) if done else None
    return report


if __name__ == "__main__":
    if "--flight-only" in sys.argv:
        args = sys.argv[1:]
        workers = int(args[args.index("--workers") + 1]) if "--workers" in args else 2
        path = args[args.index("--out") + 1] if "--out" in args else "docs/flight_default.json"
        Path(path).write_text(json.dumps(flight_only(workers), indent=1))
        print(f"wrote {path}")
        sys.exit(0)
    rep = main("--quick" in sys.argv)
    out = Path(__file__).resolve().parent.parent / "docs" / "flight_study.json"
    out.write_text(json.dumps(rep, indent=1))
    print(f"wrote {out}")
