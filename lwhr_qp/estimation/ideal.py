"""The ideal estimator: the measured MuJoCo state, converted to the controller's model (no noise, no lag)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..control.stages import jit as J
from ..control.stages import state as S


@dataclass
class EstimatedState:
    """What an estimator gives the controller at one control period.

    ``q``, ``v``: the configuration and velocity in the controller's model's convention (Pinocchio's:
    base position, quaternion ``(x, y, z, w)``, then the joints; ``v`` with the base's velocity in
    the base frame), written in place each period; ``t``: the time of the measurement (s); ``contact``:
    the wheels' contact as the estimator sees it (proprioception; ``None``: it has none, and the
    controller estimates contact on its terrain map alone, docs/ESTIMATION.md)."""

    t: float
    q: np.ndarray
    v: np.ndarray
    contact: np.ndarray | None = None  # per wheel 1.0 / 0.0 from the estimator's own contact estimate, or None


class IdealEstimator:
    """:meth:`update` converts MuJoCo's ``(qpos, qvel)`` to the model's ``(q, v)``
    (:meth:`lwhr_qp.control.model.LwhrModel.mj_to_pin`): the exact state, today's behaviour."""

    name = "ideal"

    def __init__(self, model):
        self.model = model
        self.state = EstimatedState(0.0, np.zeros(model.nq), np.zeros(model.nv))
        self._checked = (None, None, None)  # the (qpos, qvel) arrays mj_to_pin checked, and the bridge bound to them

    def update(self, measurements) -> EstimatedState:
        st = self.state
        qpos, qvel = measurements.qpos, measurements.qvel
        seen_qpos, seen_qvel, bridge = self._checked
        if qpos is seen_qpos and qvel is seen_qvel:  # the buffers checked before (the plant's, rewritten each
            bridge(qpos, qvel, st.q, st.v, self.model._bridge_idx)  # period by MuJoCo): the bridge alone
        else:  # new arrays: mj_to_pin's checks (types, shapes, a zero quaternion), then the bridge bound to them
            self.model.mj_to_pin(qpos, qvel, out=(st.q, st.v))
            if J.loaded() and _plain(qpos) and _plain(qvel):  # (as Python, mj_to_pin on every period)
                a = (qpos, qvel, st.q, st.v, self.model._bridge_idx)
                self._checked = (qpos, qvel, J.entry(S.bridge, *a))
        st.t = measurements.t
        return st


def _plain(a) -> bool:
    """Whether ``a`` is a contiguous float64 numpy array (the bridge's compiled types, as the plant's buffers)."""
    return type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous
