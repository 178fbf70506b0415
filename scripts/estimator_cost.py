"""What the filter estimator costs per control period, alone and in the loop.

1. A ``robot``-realism run of ``--duration`` seconds on the paper course (closed form, gains
   ``stiff-height``; the runner's spawn, then sense, estimate, control, actuate) records every period's
   measurements; a fresh :class:`FilterEstimator` (with the run's map) replays them: the mean and
   median of ``update``'s wall time per period (``--record PATH`` also saves the measurements and the
   estimates to an ``.npz``; ``--metrics PATH`` the ``robot`` run's metrics).
2. ``simulate_whole`` over the same run under ``robot`` and ``ideal``, interleaved ``--repeats`` times in
   this process: each one's mean loop cost per period (the mean of ``timings['loop']``), its wall, the ratio.
3. ``--parts`` (alone): each call of a ``robot`` period in the runner's order, timed by ``time.perf_counter``
   after 500 periods of one ``--duration`` run (seed 1): the plant's ``sense``, the estimator's ``update``,
   the estimation log's row, the controller's ``step``, the plant's ``actuate`` and ``check``, the log row
   (``lwhr_qp.sim._record``); each call's mean and median (us).

    python scripts/estimator_cost.py [--duration 5] [--repeats 3] [--record PATH] [--metrics PATH]
    python scripts/estimator_cost.py --parts [--duration 3]
"""

import argparse
import json
import os
import statistics
import time
from types import SimpleNamespace

import numpy as np

from lwhr_qp import sim
from lwhr_qp.estimation import filter as F
from lwhr_qp.sim import RunConfig, _spawn, simulate_whole
from lwhr_qp.terrain import load_course

FIELDS = ("gyro", "accel", "joint_pos", "joint_vel", "joint_torque")
PARTS = ("sense", "update", "estimation_log", "step", "actuate", "check", "record")


def record_run(duration: float):
    """The run's estimator and every period's measurements (copies): the runner's own spawn, then
    sense, estimate, control and actuate, each period (the loop of :func:`lwhr_qp.sim.simulate` without
    its log and checks); and the same configuration's :func:`simulate_whole` result (its metrics)."""
    run = _spawn(_config("robot", duration))
    seen, plant, est = [], run.plant, run.estimator
    for _ in range(run.n_steps):
        meas = plant.sense()
        seen.append(SimpleNamespace(t=float(meas.t), **{k: np.array(getattr(meas, k), dtype=float) for k in FIELDS}))
        if plant.actuate(run.controller.step(est.update(meas), run.terrain)):
            break
    return est, seen, simulate_whole(_config("robot", duration))


def _config(realism: str, duration: float, seed: int = 0) -> RunConfig:
    return RunConfig(load_course("paper"), strategy="closed-form", gains="stiff-height", duration_s=duration,
                     realism=realism, seed=seed)  # fmt: skip


def loop_parts(duration: float, warmup: int = 500) -> dict:
    """Each call's times (us) of the ``robot`` periods after ``warmup`` (module docstring, 3.)."""
    run = _spawn(_config("robot", duration, seed=1))
    plant, est, ctrl, terrain, perf = run.plant, run.estimator, run.controller, run.terrain, time.perf_counter
    times = []
    for k in range(run.n_steps):
        t0, t = perf(), plant.d.time
        meas = plant.sense()
        t1 = perf()
        state = est.update(meas)
        t2 = perf()
        run.est_log.record(k, est, meas.truth_qpos, meas.truth_qvel)
        t3 = perf()
        tau = ctrl.step(state, terrain)
        t4 = perf()
        why = plant.actuate(tau)
        t5 = perf()
        why = why or plant.check(t)
        t6 = perf()
        sim._record(run, k, t, meas, (t0, t0, t4, t5, t6))
        if k >= warmup:
            times.append((t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5, perf() - t6))
        if why or sim._ended(run, k, t):
            break
    a = np.array(times) * 1e6
    return {n: a[:, i] for i, n in enumerate(PARTS)}


def replay(template, meas):
    """A fresh estimator like ``template`` over ``meas``: per-period times (s) and the estimates."""
    est = F.FilterEstimator(template.model, template.dt, terrain=template.map, initial_xy=template._xy0,
                            **template.settings)  # fmt: skip
    perf, times, out = time.perf_counter, [], []
    for m in meas:
        t0 = perf()
        st = est.update(m)
        times.append(perf() - t0)
        out.append(np.concatenate([st.q, st.v, est.contact, est.normal_force, [est.height_m]]))
    return np.array(times), np.array(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--record", default=None)
    ap.add_argument("--metrics", default=None, help="write the recorded run's metrics (JSON) here")
    ap.add_argument("--parts", action="store_true", help="only each call's cost in the loop (module docstring, 3.)")
    a = ap.parse_args()
    if a.parts:
        parts = loop_parts(a.duration)
        for name, v in parts.items():
            print(f"{name:15s} mean {v.mean():7.2f} us  median {np.median(v):7.2f} us")
        print(f"{'total':15s} mean {sum(v.mean() for v in parts.values()):7.2f} us over {len(parts['sense'])} periods; "
              f"load {os.getloadavg()}")  # fmt: skip
        return
    template, meas, result = record_run(a.duration)
    if a.metrics:
        with open(a.metrics, "w") as f:
            json.dump(result.metrics, f, indent=1, sort_keys=True, default=str)
    replay(template, meas[:50])  # warm-up
    times, out = replay(template, meas)
    print(f"FilterEstimator.update over {len(meas)} periods: mean {1e6 * times.mean():.1f} us, "
          f"median {1e6 * np.median(times):.1f} us")  # fmt: skip
    if a.record:
        arrays = {k: np.array([getattr(m, k) for m in meas]) for k in FIELDS}
        np.savez_compressed(a.record, t=np.array([m.t for m in meas]), estimate=out, **arrays)
    per = {"robot": [], "ideal": []}
    for _ in range(a.repeats):
        for name in per:
            t0 = time.perf_counter()
            r = simulate_whole(_config(name, a.duration))
            per[name].append((1e-6 * float(np.mean(r.timings["loop"])), time.perf_counter() - t0))
    mean = {k: statistics.mean(x for x, _ in v) for k, v in per.items()}
    for name, v in per.items():
        print(f"{name}: mean loop per period {1e6 * mean[name]:.1f} us (runs {[round(1e6 * x, 1) for x, _ in v]}), "
              f"simulate wall {[round(w, 2) for _, w in v]} s")  # fmt: skip
    print(f"robot / ideal (mean loop per period): {mean['robot'] / mean['ideal']:.3f}; load {os.getloadavg()}")


if __name__ == "__main__":
    main()
