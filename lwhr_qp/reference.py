"""Recorded reference runs: the paper course's ``metrics.json`` and a few log columns, for regression tests.

A reference is what the closed loop produced on the paper course for each strategy in
:data:`REFERENCE_CONFIGS`, minus the wall-clock fields (:data:`TIMING_KEYS`), plus the
log columns in :data:`REFERENCE_COLUMNS` every :data:`REFERENCE_EVERY` control steps and
at the last step.  ``scripts/record_reference.py`` writes it to
``tests/data/paper_reference.json``; ``tests/test_reference.py`` reruns the configurations
and compares.  A change to the control law legitimately changes the reference: re-record it
with that script (and say why in the commit).

Floats are stored as JSON numbers with Python's shortest round-trip ``repr``, so a reread
reference is bit-identical to what was recorded.
"""

from __future__ import annotations

import json
from pathlib import Path

REFERENCE_PATH = Path(__file__).resolve().parent.parent / "tests" / "data" / "paper_reference.json"
REFERENCE_DURATION_S = 10.0
# (label, strategy, solver): the default closed form and both native QP workspaces
REFERENCE_CONFIGS = (
    ("closed-form", "closed-form", None),
    ("qp proxqp-native", "qp", "proxqp-native"),
    ("qp daqp-native", "qp", "daqp-native"),
)
# metrics that measure the machine, not the controller
TIMING_KEYS = ("controller_step_us", "real_time_factor")
REFERENCE_EVERY = 500
REFERENCE_COLUMNS = (
    "t_s", "com_x_m", "com_y_m", "com_z_m", "com_vx_mps",
    "phi_roll_rad", "phi_pitch_rad", "phi_yaw_rad",
    "fGx_desired_n", "fGx_command_n", "fGx_measured_n", "p1x_desired_m", "p1x_m",
    "grf_cmd_1x_n", "grf_cmd_1z_n", "grf_cmd_2z_n", "grf_meas_1z_n", "grf_meas_2x_n",
    "tau_right_hip_pitch_nm", "tau_left_knee_nm", "tau_right_wheel_nm",
    "slip_1_mps", "theta_g1_rad", "theta_g2_rad", "status",
)  # fmt: skip


def reference_steps(n: int, every: int = REFERENCE_EVERY) -> list[int]:
    """The recorded step indices of a log with ``n`` rows: every ``every``-th and the last."""
    steps = list(range(0, n, every))
    if n and steps[-1] != n - 1:
        steps.append(n - 1)
    return steps


def run_reference(strategy: str, solver: str | None, duration_s: float = REFERENCE_DURATION_S):
    """One reference configuration on the paper course (default gains, speed and formulation).

    Pinned to the paper's two-contact loop (``flight_handling=False``) whatever ``RunConfig``'s
    default is, so that the recorded runs keep their meaning."""
    from .sim import RunConfig, simulate
    from .terrain import load_course

    course = load_course("paper")
    return simulate(RunConfig(course, strategy=strategy, solver=solver, duration_s=duration_s, flight_handling=False))


def reference_record(result) -> dict:
    """``{"metrics": ..., "n_steps": ..., "steps": [...], "columns": {name: [values]}}`` of one run."""
    metrics = {k: v for k, v in result.metrics.items() if k not in TIMING_KEYS}
    metrics = json.loads(json.dumps(metrics))  # plain JSON types (tuples -> lists), as stored
    n = len(result.log["t_s"])
    steps = reference_steps(n)
    columns = {}
    for c in REFERENCE_COLUMNS:
        col = result.log[c]
        columns[c] = [col[k] if isinstance(col[k], str) else float(col[k]) for k in steps]
    return {"metrics": metrics, "n_steps": n, "steps": steps, "columns": columns}


def record_all(path: Path = REFERENCE_PATH) -> dict:
    """Run every reference configuration and write the reference file."""
    from .outputs import machine_info, write_json_atomic

    doc = {
        "course": "paper",
        "duration_s": REFERENCE_DURATION_S,
        "every": REFERENCE_EVERY,
        "recorded_on": machine_info(),
        "runs": {label: reference_record(run_reference(s, sol)) for label, s, sol in REFERENCE_CONFIGS},
    }
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(Path(path), doc)
    return doc


def load_reference(path: Path = REFERENCE_PATH) -> dict:
    return json.loads(Path(path).read_text())


def differences(recorded, rerun, rtol: float = 0.0, atol: float = 0.0, where: str = "") -> list[str]:
    """Every place where ``rerun`` differs from ``recorded`` beyond ``atol + rtol |recorded|``.

    Both are plain JSON trees (dicts, lists, numbers, strings, None).  Keys present only in
    ``rerun`` are ignored, so that new metrics or log columns do not invalidate a reference.
    """
    out: list[str] = []
    if isinstance(recorded, dict):
        if not isinstance(rerun, dict):
            return [f"{where}: expected a mapping, got {rerun!r}"]
        for k, v in recorded.items():
            at = f"{where}.{k}" if where else str(k)
            if k not in rerun:
                out.append(f"{at}: missing")
            else:
                out += differences(v, rerun[k], rtol, atol, at)
    elif isinstance(recorded, list):
        if not isinstance(rerun, list) or len(rerun) != len(recorded):
            return [f"{where}: expected {len(recorded)} entries, got {rerun!r:.80}"]
        for k, (a, b) in enumerate(zip(recorded, rerun)):
            out += differences(a, b, rtol, atol, f"{where}[{k}]")
    elif isinstance(recorded, float) and isinstance(rerun, (int, float)) and not isinstance(rerun, bool):
        if not abs(float(rerun) - recorded) <= atol + rtol * abs(recorded):
            out.append(f"{where}: recorded {recorded!r}, now {float(rerun)!r}")
    elif recorded != rerun:
        out.append(f"{where}: recorded {recorded!r}, now {rerun!r}")
    return out


def compare_run(recorded_run: dict, result, rtol: float = 0.0, atol: float = 0.0) -> list[str]:
    """Differences between a stored reference run and a fresh :class:`~lwhr_qp.sim.RunResult`."""
    rec = reference_record(result)
    if rec["n_steps"] != recorded_run["n_steps"]:
        return [f"n_steps: recorded {recorded_run['n_steps']}, now {rec['n_steps']}"]
    return differences({"metrics": recorded_run["metrics"], "columns": recorded_run["columns"]},
                       {"metrics": rec["metrics"], "columns": rec["columns"]}, rtol, atol)  # fmt: skip
