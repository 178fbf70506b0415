"""The filter estimator: the controller's state from the IMU, the encoders and the joint torques
(docs/ESTIMATION.md).

One period (:meth:`FilterEstimator.update`):

1. attitude and rate: :class:`~lwhr_qp.estimation.attitude.MahonyFilter` on the gyro and the
   accelerometer;
2. the Kalman filter's prediction (:class:`~lwhr_qp.estimation.linear_kf.LinearKF`) with the IMU's
   acceleration in the world frame, ``R f + g_vec``;
3. the legs (:class:`~lwhr_qp.estimation.legs.LegSensor`): each wheel's contact point, the base
   velocity its rolling implies, and the ground force its leg carries;
4. the contact estimate: the force's normal component against a hysteresis band (on above
   ``force_on`` of the half weight, off below ``force_off``), and, where the run's terrain knowledge
   gives a map, the contact point no farther than ``clearance_m`` above the map;
5. the Kalman filter's updates, from each wheel estimated in contact: its odometry velocity, the base's
   height above that wheel's ground, and, with a map, that ground's height from the map.

The arithmetic of each step is :mod:`lwhr_qp.estimation.kernels`' (compiled with the controller's
stages); Pinocchio's two algorithms run between the kernels (:class:`~lwhr_qp.estimation.legs.LegSensor`).
The output is :class:`~lwhr_qp.estimation.ideal.EstimatedState` in Pinocchio's convention, as the
ideal estimator's; :attr:`contact` and :attr:`height_m` are logged beside the truth
(:mod:`lwhr_qp.estimation.metrics`).
"""

from __future__ import annotations

import math

import numpy as np

from ..control.stages import jit as J
from ..errors import InvalidInputError
from ..params import GRAVITY_MPS2
from . import kernels as K
from .attitude import MahonyFilter, quat_from_gravity
from .ideal import EstimatedState
from .legs import LegSensor
from .linear_kf import LinearKF

# the settings make_estimator accepts for the filter, with their defaults (docs/ESTIMATION.md)
FILTER_DEFAULTS = {
    "kp": 0.5,  # 1/s, the attitude filter's accelerometer gain
    "ki": 0.05,  # 1/s^2, its gyro-bias gain
    "accel_band": 0.25,  # the accelerometer corrects only while | |f| - g | < accel_band g
    "accel_noise": 0.3,  # m/s^2/sqrt(Hz), the Kalman filter's process noise
    "velocity_noise": 0.05,  # m/s, one wheel's odometry velocity (per axis)
    "height_noise": 0.005,  # m, the legs' height of the base above a contact
    "map_noise": 0.005,  # m, the map's ground height
    "ground_walk": 1.0,  # m/sqrt(s), the ground height's random walk under each wheel
    "force_on": 0.3,  # fraction of the half weight: a wheel's contact begins above it
    "force_off": 0.15,  # and ends below it
    "clearance_m": 0.05,  # with a map: a contact point more than this above the map is not in contact
    "gate": 25.0,  # a wheel's update is skipped while its innovation's squared Mahalanobis norm exceeds this
    "rate_tau_s": 0.005,  # s, the low-pass on the differenced joint and base rates (the legs' dynamics)
    "accel_tau_s": 0.1,  # s, the low-pass on the base's acceleration removed from the attitude's "up"
}


class FilterEstimator:
    """The estimator of the module docstring.  ``model``: the controller's
    :class:`~lwhr_qp.control.model.LwhrModel`; ``terrain``: a
    :class:`~lwhr_qp.control.terrain_map.TerrainMap` (its ``known`` flag says whether it is a map) or
    ``None``; ``initial_xy``: where the base starts (m); settings: :data:`FILTER_DEFAULTS`."""

    name = "filter"

    def __init__(self, model, dt: float, terrain=None, initial_xy=(0.0, 0.0), **settings):
        unknown = sorted(set(settings) - set(FILTER_DEFAULTS))
        if unknown:
            raise InvalidInputError(f"filter estimator: unknown settings {unknown}; known: {sorted(FILTER_DEFAULTS)}")
        s = {**FILTER_DEFAULTS, **settings}
        for k, val in s.items():
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val >= 0.0):
                raise InvalidInputError(f"filter estimator: {k} = {val!r} must be a finite number >= 0")
        if not s["force_off"] <= s["force_on"]:
            raise InvalidInputError(f"filter estimator: force_off = {s['force_off']} must not exceed force_on")
        self.settings, self.model, self.dt = s, model, float(dt)
        self.map = terrain if terrain is not None and getattr(terrain, "known", False) else None
        self.attitude = MahonyFilter(s["kp"], s["ki"], s["accel_band"])
        self.kf = LinearKF(s["accel_noise"], s["ground_walk"])
        self.legs = LegSensor(model)
        self.state = EstimatedState(0.0, np.zeros(model.nq), np.zeros(model.nv))
        self.contact = np.ones(2)  # 1.0: in contact
        self.state.contact = self.contact  # the controller's contact estimate takes it (docs/ESTIMATION.md)
        self.height_m = 0.0  # the base's height above the ground under it
        self.normal_force = np.zeros(2)  # each leg's estimated normal force (N)
        half_weight = 0.5 * model.mass_kg * GRAVITY_MPS2
        self._on, self._off = s["force_on"] * half_weight, s["force_off"] * half_weight
        self._xy0 = tuple(float(v) for v in initial_xy)
        self._t = None
        self._normals = np.tile((0.0, 0.0, 1.0), (2, 1))
        self._accel_est = np.zeros(3)  # the base's acceleration (world), for the attitude filter's "up"
        self._v_prev = np.zeros(3)
        # the joints' and the base rate's low-passed accelerations, their last velocities (rows of _rates)
        self._rates = np.zeros((4, 8))
        self._joint_acc, self._ang_acc = self._rates[0], self._rates[1, 0:3]
        self._R, self._a_body = np.eye(3), np.zeros(3)  # the period's rotation; the base's acceleration (base frame)
        self._meas = np.zeros((5, 8))  # the period's gyro, accel (3 each), joint_pos, joint_vel, joint_torque (8 each)
        self._spans = np.ascontiguousarray(self.map.spans if self.map is not None else np.zeros((0, 7)), dtype=float)
        self._prm = self._settings_array(model)
        self._height = np.zeros(1)  # filter_legs_back's height
        self._call = J.Entries()
        J.ensure()

    def _settings_array(self, model) -> np.ndarray:
        """The kernels' settings (:data:`lwhr_qp.estimation.kernels.KP` and on)."""
        s, kf, prm = self.settings, self.kf, np.zeros(K.N_PRM)
        for slot, val in (
            (K.KP, s["kp"]), (K.KI, s["ki"]), (K.BAND, s["accel_band"]), (K.RATE_TAU, s["rate_tau_s"]),
            (K.ACCEL_TAU, s["accel_tau_s"]), (K.GATE, s["gate"]), (K.CLEARANCE, s["clearance_m"]),
            (K.QA, kf.accel_noise**2), (K.PW2, kf.position_walk**2), (K.GW2, kf.ground_walk**2),
            (K.VEL_R, s["velocity_noise"] ** 2), (K.HEIGHT_R, s["height_noise"] ** 2), (K.MAP_R, s["map_noise"] ** 2),
            (K.F_ON, self._on), (K.F_OFF, self._off), (K.RADIUS, model._radius), (K.G, GRAVITY_MPS2),
            (K.HAS_MAP, float(self.map is not None)), (K.X0, self._xy0[0]), (K.Y0, self._xy0[1]),
        ):  # fmt: skip
            prm[slot] = val
        return prm

    def update(self, meas) -> EstimatedState:
        """One period's estimate from ``meas`` (its ``t``, ``gyro``, ``accel``, ``joint_pos``,
        ``joint_vel`` and ``joint_torque``)."""
        m, asarray = self._meas, np.ascontiguousarray
        signals = (asarray(meas.gyro, dtype=float), asarray(meas.accel, dtype=float),
                   asarray(meas.joint_pos, dtype=float), asarray(meas.joint_vel, dtype=float),
                   asarray(meas.joint_torque, dtype=float))  # fmt: skip
        first = self._t is None
        dt = 0.0 if first else float(meas.t - self._t)
        self._t = meas.t
        att, kf, legs, call, prm, spans = self.attitude, self.kf, self.legs, self._call, self._prm, self._spans
        if first:  # level unless the accelerometer reads a base at rest (a spawn on its legs but unpowered falls)
            accel = signals[1]
            at_rest = abs(float(np.linalg.norm(accel)) - GRAVITY_MPS2) < 0.05 * GRAVITY_MPS2
            att.reset(quat_from_gravity(accel) if at_rest else np.array([1.0, 0.0, 0.0, 0.0]))
        call("filter_front", K, first, dt, prm, signals, m, att.quat, att.bias, att.rate, self._R, self._accel_est,
             kf.x, kf.P, self._a_body)  # fmt: skip
        call("filter_legs_in", K, first, dt, prm, spans, kf.x, m, att.quat, att.rate, self._a_body, legs.index, legs.q,
             legs.v, legs.a, legs.centre_rel, self._normals, self._rates)  # fmt: skip
        tau_full = legs.pinocchio_passes()
        st = self.state
        fail = call("filter_legs_back", K, first, dt, prm, spans, legs._J, legs._oM, legs.v, self._normals, legs._cols,
                    legs.contact_rel, legs.centre_rel, legs.base_velocity, legs._Jl, tau_full, m, legs.leg_cols,
                    legs.leg_joints, legs.force, kf.x, kf.P, kf._skipped, self.contact, self.normal_force,
                    self._accel_est, self._v_prev, self._R, legs.q, st.q, st.v, kf.work, self._height)  # fmt: skip
        if fail:
            legs.raise_failure(fail)
        self.height_m = float(self._height[0])
        st.t = meas.t
        return st
