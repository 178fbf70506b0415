"""Run outputs: ``log.csv``, ``metrics.json`` (written atomically) and the figures."""

from __future__ import annotations

import csv
import json
import math
import os
import platform
import tempfile
from pathlib import Path

import numpy as np

from .sim import LOG_COLUMNS, RunResult

# log.csv columns, documented (units in the names: _m, _mps, _rad, _n, _nm, _us)
LOG_DOC = {
    "t_s": "simulation time at the control step",
    "com_*": "CoM position (m) and velocity (m/s), world frame",
    "phi_*_rad": "orientation error (roll, pitch, yaw): ZYX Euler angles of eq. (30)",
    "fGx_desired_n": "f*_G,x = k_D,x (v_d - v) - a (Sec. IV-B, a in m/s^2 subtracted literally)",
    "fGx_command_n": "f_G,x of the re-set wrench (18), the one the GRFs produce",
    "fGx_measured_n": "sum of the x components of the MuJoCo-measured wheel GRFs",
    "p{1,2}x_desired_m / p{1,2}x_m": "desired (eq. 23) and actual contact x relative to the CoM, local frame",
    "grf_cmd_*": "commanded GRFs [f1; f2] (ground on wheel, world frame)",
    "grf_meas_*": "GRFs from mj_contactForce, world frame",
    "tau_*_nm": "joint torques sent to the actuators (after clipping to the motor limits)",
    "slip_{1,2}_mps": "tangential speed of the wheel's material point at the contact (0 when not in contact)",
    "theta_g{1,2}_rad": "slope fed forward under each wheel",
    "strategy / solver / status / solve_time_us": "what answered the force distribution, and how",
    "step_time_us": "controller step time (state -> torques)",
}


def write_json_atomic(path: Path, obj) -> None:
    """Write JSON to a temporary file in the same folder, then rename: never half-written."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(_finite(obj), fh, indent=2, sort_keys=False)
            fh.write("\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _finite(obj):
    """JSON has no inf/nan: map them to None."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, np.generic):
        return _finite(obj.item())
    return obj


def write_log_csv(path: Path, log: dict[str, np.ndarray]) -> None:
    path = Path(path)
    n = len(log["t_s"])
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(LOG_COLUMNS)
        cols = [log[c] for c in LOG_COLUMNS]
        for k in range(n):
            w.writerow([c[k] if isinstance(c[k], str) else f"{c[k]:.6g}" for c in cols])
    os.replace(tmp, path)


def machine_info() -> dict:
    import importlib.metadata as md

    versions = {}
    for pkg in (
        "lwhr_qp",
        "numpy",
        "pin",
        "mujoco",
        "qpsolvers",
        "osqp",
        "proxsuite",
        "daqp",
        "quadprog",
        "matplotlib",
    ):
        try:
            versions[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "packages": versions,
    }


def write_run(out_dir: Path, result: RunResult, course) -> dict[str, Path]:
    from .plots import fig_contacts, fig_orientation

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"log": out_dir / "log.csv", "metrics": out_dir / "metrics.json"}
    write_log_csv(paths["log"], result.log)
    label = result.metrics["strategy"] + (f" ({result.metrics['solver']})" if result.metrics["solver"] else "")
    paths["fig_orientation"] = fig_orientation({label: result.log}, out_dir / "fig_orientation.png", course)
    paths["fig_contacts"] = fig_contacts({label: result.log}, out_dir / "fig_contacts.png", course)
    metrics = dict(result.metrics)
    metrics["machine"] = machine_info()
    write_json_atomic(paths["metrics"], metrics)  # last: its presence means the run is complete
    return paths
