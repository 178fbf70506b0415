"""The realistic plant's per-step arithmetic (:mod:`lwhr_qp.plant.realistic`), compiled: the sensor
models, the delay lines' ring buffers, the actuator model, and the two per-period passes that chain
them (:func:`sense_step`, :func:`actuate_step`).

Each is a stage (:func:`lwhr_qp.control.stages.jit.stage`): a plain Python function until the
stages load, then a ``numba.njit`` kernel; :class:`~lwhr_qp.plant.realistic.RealisticRobot` calls the
two passes through their bound entry points, MuJoCo's ``mj_step1``/``mj_step2`` between them.
"""

from __future__ import annotations

import numpy as np

from ..control.stages import jit as J
from ..control.stages.jit import stage

J.register_file(__file__)  # compiled with the stages: an edit recompiles them


@stage
def ring_push(rows, count, row):
    """A ring buffer's push (:class:`~lwhr_qp.plant.realistic.DelayLine`): ``row`` into the slot of
    ``count[0]`` (into every slot on the first push), then ``count[0] += 1``."""
    n, size = count[0], rows.shape[0]
    for i in range(size):
        if n == 0 or i == n % size:
            rows[i, :] = row
    count[0] = n + 1


@stage
def ring_overwrite(rows, count, row):
    """The newest row replaced by ``row`` (every slot while at most one was pushed)."""
    n, size = count[0], rows.shape[0]
    for i in range(size):
        if n <= 1 or i == (n - 1) % size:
            rows[i, :] = row


@stage
def ring_delayed(count, delay, size):
    """The slot of the row pushed ``delay`` pushes ago (slot 0 until that many were pushed)."""
    n = count[0]
    return (n - 1 - delay) % size if n > delay else 0


@stage
def measure_kernel(row, noise, par, mem, out):
    """One period's measurements from the true row (``sensordata``'s layout) into ``out`` (gyro 3,
    accel 3, joint angles 8, rates 8, torques 8).  ``par``: the white noise's scales (14), the
    offsets (14: the turn-on biases), the counts' sizes (8), the drive filter's gain, the period, the
    encoders on; ``mem``: the last counts, the drive's rates, started.  Gyro, accelerometer and
    torque = truth + offset + scale * noise; each angle rounded to whole counts; each rate the
    first-order low-pass of the counts' finite difference, started at the true rate."""
    alpha, dt, enc_on = par[36], par[37], par[38] > 0.0
    for i in range(6):
        out[i] = row[i] + par[14 + i] + par[i] * noise[i]
    for i in range(8):
        out[22 + i] = row[26 + i] + par[20 + i] + par[6 + i] * noise[6 + i]
        if enc_on:
            lsb = par[28 + i]
            q = np.rint(row[10 + i] / lsb) * lsb
            if mem[16] == 0.0:
                mem[8 + i] = row[18 + i]
            else:
                mem[8 + i] = (1.0 - alpha) * mem[8 + i] + alpha * (q - mem[i]) / dt
            mem[i] = q
            out[6 + i], out[14 + i] = q, mem[8 + i]
        else:
            out[6 + i], out[14 + i] = row[10 + i], row[18 + i]
    mem[16] = 1.0


@stage
def actuator_kernel(state, command, alpha, stall, inv_no_load, omega, ctrl):
    """One MuJoCo step of the actuators: each torque ``state[i]`` moves by ``alpha`` toward
    ``command[i]`` (a first-order lag, :func:`~lwhr_qp.plant.realistic.lowpass_alpha` of the
    bandwidth), then is clipped into the motor's linear torque-speed envelope at speed ``omega[i]``:
    ``[-s min(1, 1 + w/w0), s min(1, 1 - w/w0)]`` (stall torque ``s``; ``inv_no_load`` = 1/w0, 0 for
    no envelope): the full stall torque when braking, none at the no-load speed.  Into ``ctrl`` too."""
    for i in range(state.shape[0]):
        r = omega[i] * inv_no_load[i]
        lo, hi = -stall[i] * min(1.0, 1.0 + r), stall[i] * min(1.0, 1.0 - r)
        x = state[i] + alpha * (command[i] - state[i])
        x = min(max(x, lo), hi)
        state[i] = x
        ctrl[i] = x


@stage
def line_in(qpos, qvel, sd, row, rows, count, stepped):
    """One MuJoCo step's true signals (``qpos``, ``qvel``, ``sensordata``) as ``row``, pushed into the
    sensor line (``rows``, ``count``), or overwriting its newest row where no step was taken."""
    nq, nv = qpos.shape[0], qvel.shape[0]
    row[0:nq] = qpos
    row[nq : nq + nv] = qvel
    row[nq + nv :] = sd
    if stepped:
        ring_push(rows, count, row)
    else:
        ring_overwrite(rows, count, row)


@stage
def sense_step(qpos, qvel, sd, row, rows, count, delay, stepped, noise, par, mem, out):
    """:func:`line_in`, then :func:`measure_kernel` on the sensor part of the row ``delay`` steps old."""
    line_in(qpos, qvel, sd, row, rows, count, stepped)
    old = rows[ring_delayed(count, delay, rows.shape[0])]
    measure_kernel(old[qpos.shape[0] + qvel.shape[0] :], noise, par, mem, out)


@stage
def actuate_step(tau, rows, count, delay, state, alpha, stall, inv_no_load, omega, ctrl):
    """``tau`` into the command line (``rows``, ``count``), then :func:`actuator_kernel` on the
    command ``delay`` steps old, into ``ctrl``."""
    ring_push(rows, count, tau)
    actuator_kernel(state, rows[ring_delayed(count, delay, rows.shape[0])], alpha, stall, inv_no_load, omega, ctrl)
