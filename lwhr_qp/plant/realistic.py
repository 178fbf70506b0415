"""The robot side of a realistic run (:mod:`lwhr_qp.realism`, docs/REALISM.md).

- :class:`SensorModels`: MuJoCo's true sensor signals (the IMU site's ``gyro`` and
  ``accelerometer``, each joint's ``jointpos``/``jointvel``, each motor's ``actuatorfrc``) with
  the datasheet noise on top: the IMU's white noise and turn-on bias, the encoders' quantisation and
  the drive's velocity (finite difference, first-order low-pass), the torque sensor's noise.
- :class:`DelayLine`: a ring buffer at the MuJoCo step's resolution (the sensor-to-controller and
  controller-to-actuator latencies).
- :func:`actuator_kernel`: a first-order torque lag, then the motor's linear torque-speed envelope
  (it, the sensor models' and the delay lines' arithmetic: :mod:`lwhr_qp.plant.sensor_kernels`, compiled).
- :func:`apply_mismatch`: the simulated robot's masses, inertias, base CoM, payload and link
  lengths changed in the compiled model (the controller keeps its nominal model).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from .. import params as P
from ..control.stages import jit as J
from ..errors import InvalidInputError
from . import sensor_kernels as SK
from .mujoco_robot import Measurements, MujocoRobot, bad_torques, push_force
from .sensor_kernels import actuator_kernel, measure_kernel  # noqa: F401 - re-exported

# sensordata's layout (lwhr_qp.model_files.SENSORS): gyro, accelerometer, framequat, then 8 of each
GYRO, ACCEL, QUAT = slice(0, 3), slice(3, 6), slice(6, 10)
JPOS, JVEL, JFRC = slice(10, 18), slice(18, 26), slice(26, 34)
N_SENSORDATA = 34


class DelayLine:
    """A ring of ``delay + 1`` rows: :meth:`push` one row per MuJoCo step, :meth:`delayed` the row
    pushed ``delay`` steps ago (the first row until that many were pushed).  The ring's arithmetic is
    :mod:`lwhr_qp.plant.sensor_kernels`' (``count``: the pushes so far, one int64)."""

    def __init__(self, width: int, delay: int):
        self.delay, self.rows = int(delay), np.zeros((int(delay) + 1, width))
        self.count = np.zeros(1, dtype=np.int64)

    @property
    def n(self) -> int:
        return int(self.count[0])

    def push(self, row) -> None:
        SK.ring_push(self.rows, self.count, np.asarray(row, dtype=float))

    def overwrite(self, row) -> None:
        """Replace the newest row (the state changed without a step: a spawn's lift)."""
        SK.ring_overwrite(self.rows, self.count, np.asarray(row, dtype=float))

    def newest(self) -> np.ndarray:
        return self.rows[(self.n - 1) % len(self.rows)]

    def delayed(self) -> np.ndarray:
        return self.rows[SK.ring_delayed(self.count, self.delay, len(self.rows))]


def white_sigma(density: float, dt: float) -> float:
    """The standard deviation of white noise of ``density`` (unit/sqrt(Hz)) sampled every ``dt``
    seconds: ``density / sqrt(dt)`` (docs/REALISM.md)."""
    return density / math.sqrt(dt)


def lowpass_alpha(cutoff_hz: float, dt: float) -> float:
    """The first-order low-pass's gain per sample: ``1 - exp(-2 pi f_c dt)``; 1 (no filter) at 0 Hz."""
    return 1.0 if cutoff_hz <= 0.0 else 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt)


NOISE_BLOCK = 1024  # periods of white noise drawn at once (one generator call)


class SensorModels:
    """Measured signals from one delayed row of true signals (module docstring).

    ``imu``, ``encoders``, ``torque_sensor``: the realism's sections; ``dt``: the control period
    (one sample per period); ``rng``: the run's one ``numpy.random.Generator`` (the turn-on biases
    first, then the white noise in blocks of :data:`NOISE_BLOCK` periods).  :meth:`measure` writes
    ``gyro``, ``accel``, ``joint_pos``, ``joint_vel``, ``joint_torque`` (views of one array)."""

    def __init__(self, imu: dict, encoders: dict, torque_sensor: dict, dt: float, rng: np.random.Generator):
        self.rng, self.dt = rng, dt
        self.imu_on, self.enc_on, self.trq_on = imu["enabled"], encoders["enabled"], torque_sensor["enabled"]
        self.sig_gyro = white_sigma(imu["gyro_noise_density"], dt)
        self.sig_accel = white_sigma(imu["accel_noise_density"], dt)
        # the turn-on biases, drawn once per run
        self.bias_gyro = rng.standard_normal(3) * imu["gyro_bias"] if self.imu_on else np.zeros(3)
        self.bias_accel = rng.standard_normal(3) * imu["accel_bias"] if self.imu_on else np.zeros(3)
        bits = [encoders["wheel_bits"] if n.endswith("wheel") else encoders["joint_bits"] for n in P.JOINT_NAMES]
        self.lsb = np.array([2.0 * math.pi / 2.0**b for b in bits])
        self.alpha = lowpass_alpha(encoders["velocity_cutoff_hz"], dt)
        self.sig_torque = torque_sensor["noise_nm"]
        on_i, on_t = float(self.imu_on), float(self.trq_on)
        scale = [self.sig_gyro * on_i] * 3 + [self.sig_accel * on_i] * 3 + [self.sig_torque * on_t] * 8
        offset = [*self.bias_gyro, *self.bias_accel] + [0.0] * 8
        self.par = np.array(scale + offset + list(self.lsb) + [self.alpha, dt, float(self.enc_on)])
        self.mem = np.zeros(17)  # the last counts (8), the drive's rates (8), started (1)
        self.out = np.zeros(30)
        o = self.out
        self.gyro, self.accel, self.joint_pos = o[0:3], o[3:6], o[6:14]
        self.joint_vel, self.joint_torque = o[14:22], o[22:30]
        self._noise, self._k = None, NOISE_BLOCK

    def measure(self, row: np.ndarray) -> np.ndarray:
        """This period's signals from ``row`` (sensordata) through :func:`measure_kernel`."""
        _kernels()[0](row, self.noise_row(), self.par, self.mem, self.out)
        return self.out

    def noise_row(self) -> np.ndarray:
        """This period's 14 standard normal draws (a new block of :data:`NOISE_BLOCK` periods when one is used up)."""
        if self._k == NOISE_BLOCK:
            self._noise, self._k = self.rng.standard_normal((NOISE_BLOCK, 14)), 0
        self._k += 1
        return self._noise[self._k - 1]


def _kernels():
    """(:func:`~lwhr_qp.plant.sensor_kernels.measure_kernel`, :func:`~lwhr_qp.plant.sensor_kernels.actuator_kernel`),
    compiled where numba is available (the Python functions where it is missing)."""
    J.ensure()
    return SK.measure_kernel, SK.actuator_kernel


def torque_envelope(tau_stall: np.ndarray, no_load: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The envelope ``(lo, hi)`` of :func:`actuator_kernel` at ``omega`` (``no_load`` = 0: none)."""
    inv = np.divide(1.0, no_load, out=np.zeros(len(no_load)), where=np.asarray(no_load) > 0.0)
    lo, hi = np.full(len(inv), -1e300), np.full(len(inv), 1e300)
    junk = np.zeros(len(inv))
    _kernels()[1](lo, lo.copy(), 1.0, np.asarray(tau_stall, float), inv, np.asarray(omega, float), junk)
    _kernels()[1](hi, hi.copy(), 1.0, np.asarray(tau_stall, float), inv, np.asarray(omega, float), junk)
    return lo, hi


def actuator_torque(state: np.ndarray, command: np.ndarray, alpha: float, tau_stall, no_load, omega) -> np.ndarray:
    """:func:`actuator_kernel` on ``state`` (updated in place and returned); ``no_load`` = 0: no envelope."""
    inv = np.divide(1.0, no_load, out=np.zeros(len(no_load)), where=np.asarray(no_load) > 0.0)
    _kernels()[1](state, np.asarray(command, float), alpha, np.asarray(tau_stall, float), inv,
                  np.asarray(omega, float), np.zeros(len(state)))  # fmt: skip
    return state


def _body_ids(m, kind: str) -> list[int]:
    return [m.body("base").id] if kind == "base" else [m.body(f"{s}_{kind}").id for s in P.SIDES]


def _add_point_mass(m, b: int, mass: float, at: np.ndarray) -> None:
    """Body ``b`` gains a point mass ``mass`` at ``at`` (body frame): its mass, CoM and inertia
    (the parallel-axis theorem about the new CoM, re-diagonalised into ``body_iquat``)."""
    m0, c0 = float(m.body_mass[b]), m.body_ipos[b].copy()
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, m.body_iquat[b])
    R = R.reshape(3, 3)
    I0 = R @ np.diag(m.body_inertia[b]) @ R.T  # about c0, body frame
    M = m0 + mass
    c = (m0 * c0 + mass * at) / M

    def shift(mk, d):
        return mk * (float(d @ d) * np.eye(3) - np.outer(d, d))

    inertia = I0 + shift(m0, c0 - c) + shift(mass, at - c)
    w, V = np.linalg.eigh(inertia)
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, V.reshape(-1))
    m.body_mass[b], m.body_ipos[b], m.body_inertia[b], m.body_iquat[b] = M, c, w, q


def apply_mismatch(m, d, mismatch: dict) -> dict:
    """``mismatch`` (a realism section) applied to the compiled model ``m`` in place, then MuJoCo's
    derived constants recomputed (``mj_setConst``); returns what the simulated robot became."""
    nominal_mass = float(m.body_mass.sum())
    for kind, s in mismatch["mass_scale"].items():
        for b in _body_ids(m, kind):
            m.body_mass[b] *= s
            m.body_inertia[b] *= s
    base = m.body("base").id
    m.body_ipos[base] += np.asarray(mismatch["base_com_offset_m"], dtype=float)
    if mismatch["payload_kg"] > 0.0:
        _add_point_mass(m, base, mismatch["payload_kg"], np.asarray(mismatch["payload_offset_m"], dtype=float))
    k = mismatch["link_length_scale"]
    if k != 1.0:
        for side in P.SIDES:
            for child in ("shank", "wheel"):  # the knee lies L below the hip, the wheel L below the knee
                m.body_pos[m.body(f"{side}_{child}").id] *= k
            for link in ("thigh", "shank"):
                b = m.body(f"{side}_{link}").id
                m.body_ipos[b] *= k
                for g in np.flatnonzero(m.geom_bodyid == b):
                    m.geom_pos[g] *= k
                    if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
                        m.geom_size[g][1] *= k
    mujoco.mj_setConst(m, d)
    return {"nominal_mass_kg": nominal_mass, "mass_kg": float(m.body_mass.sum()),
            "base_com_m": m.body_ipos[base].tolist()}  # fmt: skip


class RealisticRobot(MujocoRobot):
    """:class:`MujocoRobot` with the realism's sensor models, latencies, actuator model and model
    mismatch (module docstring).  Each MuJoCo step is ``mj_step1`` (positions and velocities, their
    sensors: the true signals of this step, pushed into the sensor :class:`DelayLine`), the delayed
    command through the actuator model into ``d.ctrl``, then ``mj_step2`` -- the same integration as
    ``mj_step``.  The accelerometer and the motor forces are computed in ``mj_step2``: they
    report the last step's.  ``rng``: the run's generator (all noise)."""

    def __init__(self, course, mjcf_path, control_dt_s: float, realism, rng: np.random.Generator):
        m = course.build_model(mjcf_path)
        super().__init__(course, mjcf_path, control_dt_s, model=m)
        m, d = self.m, self.d
        m.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
        if m.nsensordata != N_SENSORDATA:
            raise InvalidInputError(f"the MuJoCo model has {m.nsensordata} sensor values, not {N_SENSORDATA} "
                                    "(regenerate it: scripts/generate_models.py)")  # fmt: skip
        self.realism = realism
        self.spawn_dz = self._mismatch(realism.mismatch)
        self.models = SensorModels(realism.imu, realism.encoders, realism.torque_sensor, self.dt, rng)
        self.exact = realism.estimator == "ideal"  # the ideal estimator reads the delayed exact state
        nq, nv = m.nq, m.nv
        self._cols = (slice(0, nq), slice(nq, nq + nv), slice(nq + nv, nq + nv + N_SENSORDATA))
        self.sensor_line = DelayLine(nq + nv + N_SENSORDATA, realism.latency_steps("sensor"))
        self.command_line = DelayLine(m.nu, realism.latency_steps("actuator"))
        self._row = np.zeros(nq + nv + N_SENSORDATA)
        act = realism.actuator
        on = act["enabled"]
        limit = m.actuator_ctrlrange[:, 1].copy()  # the robot's torque limits (actuators in JOINT_NAMES order)
        stall = np.array([act["stall_torque_nm"][n.split("_", 1)[1]] for n in P.JOINT_NAMES])
        self.tau_stall = np.minimum(np.where(stall > 0.0, stall, limit), limit) if on else limit
        self.no_load = np.array([act["no_load_speed_radps"][n.split("_", 1)[1]] for n in P.JOINT_NAMES]) * on
        self._inv_no_load = np.divide(1.0, self.no_load, out=np.zeros(8), where=self.no_load > 0.0)
        self._sd = d.sensordata  # views fetched once
        self._sd_jvel = d.sensordata[JVEL]
        self.act_alpha = lowpass_alpha(act["bandwidth_hz"] if on else 0.0, m.opt.timestep)
        self.tau_applied = np.zeros(m.nu)
        sm = self.models
        me = self.measurements = Measurements(0.0, None, None, sm.gyro, sm.accel, sm.joint_pos, sm.joint_vel,
                                              sm.joint_torque, d.qpos[3:7], d.qpos, d.qvel)  # fmt: skip
        if self.exact:
            me.qpos, me.qvel = np.zeros(nq), np.zeros(nv)
        self._stepped = True  # mj_step1 not yet called for the present state
        self._sense = None  # the per-period passes' entry points (_bind)

    def _mismatch(self, mismatch: dict) -> float:
        """The mismatch applied (:func:`apply_mismatch`); returns the spawn's height change that puts
        the wheels where the nominal robot's are (link-length error)."""
        m, d = self.m, self.d
        wheels = [m.body(f"{s}_wheel").id for s in P.SIDES]
        mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
        mujoco.mj_forward(m, d)
        z_nominal = float(min(d.xpos[b][2] for b in wheels))
        self.plant_report = apply_mismatch(m, d, mismatch)
        mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)  # mj_setConst leaves d at qpos0
        mujoco.mj_forward(m, d)
        dz = z_nominal - float(min(d.xpos[b][2] for b in wheels))
        self.plant_report["spawn_height_change_m"] = dz
        return dz

    def reset_home(self) -> None:
        super().reset_home()
        if self.spawn_dz:
            self.d.qpos[2] += self.spawn_dz
            mujoco.mj_forward(self.m, self.d)

    def _bind(self):
        """The two per-period passes' entry points (:func:`lwhr_qp.control.stages.jit.entry`), bound
        on the first period: their arguments are this plant's own arrays (``tau`` taken as float64)."""
        _, qpos, qvel = self._views
        sl, cl, sm = self.sensor_line, self.command_line, self.models
        self._sense_args = (qpos, qvel, self._sd, self._row, sl.rows, sl.count, sl.delay)
        self._model_args = (sm.par, sm.mem, sm.out)
        self._act_args = (cl.rows, cl.count, cl.delay, self.tau_applied, self.act_alpha, self.tau_stall,
                          self._inv_no_load, self._sd_jvel, self._ctrl)  # fmt: skip
        J.ensure()
        self._line_in = J.entry(SK.line_in, *self._sense_args[:6], True)
        self._sense = J.entry(SK.sense_step, *self._sense_args, True, np.zeros(14), *self._model_args)
        self._actuate = J.entry(SK.actuate_step, self.tau_applied, *self._act_args)

    def _step1(self) -> None:
        """``mj_step1`` and this step's true signals into the sensor delay line."""
        mujoco.mj_step1(self.m, self.d)
        if self._sense is None:
            self._bind()
        self._line_in(*self._sense_args[:6], self._stepped)
        self._stepped = False

    def sense(self) -> Measurements:
        """The measurements of this period: the row the sensor latency delayed, through the models
        (:func:`lwhr_qp.plant.sensor_kernels.sense_step`, after ``mj_step1``)."""
        mujoco.mj_step1(self.m, self.d)
        if self._sense is None:
            self._bind()
        self._sense(*self._sense_args, self._stepped, self.models.noise_row(), *self._model_args)
        self._stepped = False
        me = self.measurements
        if self.exact:
            row, (q, v, _) = self.sensor_line.delayed(), self._cols
            me.qpos[:], me.qvel[:] = row[q], row[v]
        me.t = self.d.time  # when the controller receives it (the log's time); the signals are the latency older
        return me

    def actuate(self, tau: np.ndarray) -> str:
        """``tau`` into the command delay line, then each MuJoCo step with the delayed command through
        the actuator model (:func:`lwhr_qp.plant.sensor_kernels.actuate_step`); returns '' or why
        ``tau`` is no simulation input."""
        m, d = self.m, self.d
        t = d.time
        if not math.isfinite(sum(tau.tolist())):
            return bad_torques(np.asarray(tau, dtype=float))
        if self.course.pushes:
            d.xfrc_applied[self.base_id, :3] = push_force(self.course, t)
        tau = np.ascontiguousarray(tau, dtype=float)
        if self._sense is None:
            self._bind()
        for i in range(self.substeps):
            if i:
                self._step1()
            self._actuate(tau, *self._act_args)
            mujoco.mj_step2(m, d)
            self._stepped = True
        return ""  # MujocoRobot.check: whether the state is still valid
