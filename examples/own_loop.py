"""A control loop of your own: step lwhr_qp's controller with MuJoCo, using only names lwhr_qp exports.

    python examples/own_loop.py --duration 2 --speed 1 --out runs/example_own_loop

The robot starts at its home keyframe on the flat course and drives at ``--speed`` (m/s); each
1 ms MuJoCo step the controller gets the state and returns the eight torques (N m). Writes
own_loop.json: the CoM's height range and the distance driven (m), as `lwhr-qp run` reports them.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import mujoco
import numpy as np

import lwhr_qp


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=2.0, help="simulated time (s)")
    ap.add_argument("--speed", type=float, default=1.0, help="desired forward speed (m/s)")
    ap.add_argument("--strategy", default="closed-form", help="closed-form, qp, auto or wbc")
    ap.add_argument("--out", type=Path, default=Path("runs/example_own_loop"))
    args = ap.parse_args(argv)

    m = lwhr_qp.load_course("flat").build_model()  # or mujoco.MjModel.from_xml_path(str(lwhr_qp.SCENE_PATH))
    d = mujoco.MjData(m)
    d.qpos[:] = lwhr_qp.home_qpos()  # the home keyframe, wheels on the ground at z = 0
    mujoco.mj_forward(m, d)
    ctrl = lwhr_qp.make_controller(strategy=args.strategy, speed=args.speed, control_rate=1.0 / m.opt.timestep)
    com = []
    for _ in range(round(args.duration / m.opt.timestep)):
        state = lwhr_qp.state_from_mujoco(ctrl, d.qpos, d.qvel)  # flat ground: slopes 0
        d.ctrl[:], _diagnostics = ctrl.step(state, 0.0)  # torques (N m), ground height 0 m
        com.append(state.com_in_world.copy())
        mujoco.mj_step(m, d)
    com = np.array(com)
    x, z = com[:, 0], com[:, 2]
    report = {"steps": len(com), "distance_m": float(x[-1] - x[0]), "com_z_min_m": float(z.min()),
              "com_z_max_m": float(z.max()), "com_x_m": x.tolist(), "com_z_m": z.tolist()}  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "own_loop.json").write_text(json.dumps(report))
    print(f"{report['steps']} steps: distance {report['distance_m']:.2f} m, CoM height "
          f"{report['com_z_min_m']:.3f}-{report['com_z_max_m']:.3f} m")  # fmt: skip
    return report


if __name__ == "__main__":
    main()
