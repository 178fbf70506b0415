"""The log row's stage: the floats of one step written by named column.

:data:`LOG_FLOATS` is the row's layout (name, shape) in order; :func:`column_offsets` gives
each named block's first column once, and the constants below are read by the stage (frozen
when it compiles).  No column number is written by hand.
"""

from __future__ import annotations

import math

from .jit import stage

LOG_FLOATS = (
    ("t_s", ()), ("com", (3,)), ("com_v", (3,)), ("phi", (3,)), ("fGx_desired_n", ()), ("fGx_command_n", ()),
    ("p_x_desired", (2,)), ("p_x", (2,)), ("grf_cmd", (6,)), ("grf_meas", (2, 3)), ("tau", (8,)),
    ("theta_g", (2,)), ("solve_time_us", ()), ("step_time_us", ()),
    ("contact_est", (2,)), ("contact_true", (2,)), ("clearance", (2,)), ("contact_weight", (2,)),
    ("mj_pose", (12,)), ("mj_rates", (8,)),  # MuJoCo's qpos[3:15] (base quaternion, joints) and qvel[6:14]
)  # fmt: skip


def column_offsets(layout=LOG_FLOATS) -> dict[str, int]:
    """``{name: first column}`` of each block of ``layout``, and ``"width"``: the row's length."""
    out, k = {}, 0
    for name, shape in layout:
        out[name] = k
        k += math.prod(shape)
    out["width"] = k
    return out


COLUMNS = column_offsets()
_C = COLUMNS
C_T, C_COM, C_VCOM, C_PHI = _C["t_s"], _C["com"], _C["com_v"], _C["phi"]
C_FSTAR, C_FCMD, C_PXD, C_PX = _C["fGx_desired_n"], _C["fGx_command_n"], _C["p_x_desired"], _C["p_x"]
C_GRF, C_GRF_MEAS, C_TAU, C_SLOPE = _C["grf_cmd"], _C["grf_meas"], _C["tau"], _C["theta_g"]
C_SOLVE, C_STEP, C_EST, C_TRUE = _C["solve_time_us"], _C["step_time_us"], _C["contact_est"], _C["contact_true"]
C_CLEAR, C_WEIGHT, C_POSE, C_RATES = _C["clearance"], _C["contact_weight"], _C["mj_pose"], _C["mj_rates"]
WIDTH = COLUMNS["width"]


@stage
def write_floats(row, t, com, vcom, phi, fstar, fcmd, pxd, p, grf, tau, slopes, est, clear, weights):
    """The controller's floats of one step into ``row`` (an array, or a list), by named column: all but the measured
    GRFs, the contact truth, the two times and MuJoCo's pose and rates (:func:`write_measured`,
    :func:`write_times`, :func:`write_mujoco`).  ``p``: the contacts relative to the CoM, local
    frame, flat (6,) (its x per wheel); the compiled step's (:func:`write_row`) and the Python path's."""
    row[C_T] = t
    for i in range(3):
        row[C_COM + i] = com[i]
        row[C_VCOM + i] = vcom[i]
        row[C_PHI + i] = phi[i]
    row[C_FSTAR], row[C_FCMD] = fstar, fcmd
    row[C_PXD], row[C_PXD + 1], row[C_PX], row[C_PX + 1] = pxd[0], pxd[1], p[0], p[3]
    for i in range(6):
        row[C_GRF + i] = grf[i]
    for i in range(8):
        row[C_TAU + i] = tau[i]
    for i in range(2):
        row[C_SLOPE + i] = slopes[i]
        row[C_EST + i] = est[i]
        row[C_CLEAR + i] = clear[i]
        row[C_WEIGHT + i] = weights[i]


@stage
def write_row(row, t, b, com, vcom, slopes, est, clear, weights):
    """:func:`write_floats` from the back record ``b`` and the state (the compiled step's)."""
    fcmd = b.wshaped[0]  # the distribution's f_G,x (the friction-aware layer's shaped re-set)
    write_floats(row, t, com, vcom, b.phi, b.fstar, fcmd, b.pxd, b.qloc, b.grf, b.tau, slopes, est, clear, weights)


def write_measured(row, grf_meas, truth) -> None:
    """The columns known after ``mj_step``: the measured GRFs ``[f1; f2]`` (6,) and the contact truth (two flags)."""
    row[C_GRF_MEAS : C_GRF_MEAS + 6] = grf_meas
    row[C_TRUE], row[C_TRUE + 1] = truth


def write_times(row, solve_us, step_us) -> None:
    """The solver's and the controller step's times (us)."""
    row[C_SOLVE], row[C_STEP] = solve_us, step_us


def write_mujoco(row, qpos, qvel) -> None:
    """MuJoCo's base quaternion and joints ``qpos[3:15]`` and joint rates ``qvel[6:14]`` (before the step)."""
    row[C_POSE : C_POSE + 12] = qpos[3:15]
    row[C_RATES : C_RATES + 8] = qvel[6:14]
