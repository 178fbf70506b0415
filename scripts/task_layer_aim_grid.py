"""The friction-aware task layer's aim at every point of a gain grid: `wbc`, the paper course, mu = 0.35.

    python scripts/task_layer_aim_grid.py --orientation 60/20,100/30,150/45 --position 150/40,200/60 --out runs/aim.json

The aim (docs/TASK_LAYER.md; tests/test_task_layer.py::test_wbc_friction_aware_meets_the_aim_at_mu_035):
the run completes inside the cones (``max_friction_ratio`` <= 1 + 1e-6) with ``max_slip_speed_mps``
and ``landing_slip_mps`` <= 0.5 m/s.  Each grid point is run as the gain scan runs it
(``lwhr_qp.studies.scan.gains_of``: K_P,o / K_D,o on all three axes, K_P,i / K_D,i on x), one run
per point, through ``lwhr_qp.run`` as the test does.
"""

import argparse
import sys
from pathlib import Path

import lwhr_qp
from lwhr_qp.outputs import machine_info, write_json_atomic
from lwhr_qp.studies import scan as sc
from lwhr_qp.studies.stress import spec_gains

KEYS = ("completed", "fell", "max_friction_ratio", "max_slip_speed_mps", "landing_slip_mps", "avg_com_speed_mps")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--orientation", default="60/20,100/30,150/45", help="K_P,o/K_D,o pairs")
    p.add_argument("--position", default="150/40,200/60", help="K_P,i/K_D,i pairs")
    p.add_argument("--friction", type=float, default=0.35)
    p.add_argument("--strategy", default="wbc")
    p.add_argument("--out", default="runs/aim_grid.json")
    a = p.parse_args(argv)
    rows = []
    for o in sc.parse_pairs(a.orientation, "--orientation"):
        for q in sc.parse_pairs(a.position, "--position"):
            m = lwhr_qp.run(course="paper", strategy=a.strategy, friction=a.friction, task_layer="friction-aware",
                            gains=spec_gains(sc.gains_of(o, q))).metrics  # fmt: skip
            row = {"kp_o": o[0], "kd_o": o[1], "kp_i": q[0], "kd_i": q[1], **{k: m[k] for k in KEYS}}
            row["aim_met"] = bool(m["completed"] and not m["fell"] and m["max_friction_ratio"] <= 1.0 + 1e-6
                                  and m["max_slip_speed_mps"] <= 0.5 and m["landing_slip_mps"] <= 0.5)  # fmt: skip
            rows.append(row)
            print(f"{o[0]:g}/{o[1]:g}, {q[0]:g}/{q[1]:g}: completed {m['completed']}, ratio "
                  f"{m['max_friction_ratio']:.6f}, max slip {m['max_slip_speed_mps']:.3f} m/s, aim "
                  f"{'met' if row['aim_met'] else 'not met'}", flush=True)  # fmt: skip
    write_json_atomic(Path(a.out), {"friction": a.friction, "strategy": a.strategy, "task_layer": "friction-aware",
                              "rows": rows, "machine": machine_info()})  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
