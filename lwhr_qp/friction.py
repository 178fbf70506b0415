"""The friction ratio of a run's wheel forces, commanded and realized, from its log columns.

For wheel ``i`` at one step, with the terrain normal ``n = (-sin theta_gi, 0, cos theta_gi)``
(the logged slope ``theta_gi_rad``, the normal :meth:`LwhrModel.state` uses) and a force ``f``:
``f_n = f . n``, ``f_t = |f - f_n n|`` and the ratio ``r = f_t / (mu f_n)``; ``r <= 1`` is inside
the Coulomb cone (the QP's pyramid, eq. 24 with docs/OUTPUTS.md's apothem, lies inside it).

* ``max_friction_ratio_commanded``: ``r`` of the commanded GRFs (``grf_cmd_*``, what the
  distribution asked for), the largest over every step and wheel whose commanded ``f_n`` is
  positive (``> FN_EPS_N``); ``None`` when there is none.
* ``tension_steps``: the number of steps on which a wheel in contact (MuJoCo's truth,
  ``contact_true_i``) was commanded a non-positive normal force (``f_n <= FN_EPS_N``: pulling on
  the ground, outside every cone; such a wheel-step has no ratio).  A step counts once.
* ``max_friction_ratio_realized``: ``r`` of MuJoCo's measured GRFs (``grf_meas_*``), the largest
  over the steps on which the wheel is in contact per MuJoCo's truth and its measured ``f_n`` is
  positive; ``None`` when the wheels never touched.
* ``nonpositive_normal_command_steps``: wheel-steps (both wheels summed) with a commanded
  ``f_n <= FN_EPS_N``, in contact or not (an airborne wheel is commanded no force).

``lwhr_qp.studies.claims.realized_friction`` (``lwhr-qp reproduce``) gives the per-wheel detail with
:func:`normal_tangential`.
"""

from __future__ import annotations

import numpy as np

FN_EPS_N = 1e-6  # a normal force at or below this (N) counts as non-positive
CHUNK = 4096  # steps per chunk: the temporaries stay small on long runs


def normal_tangential(log, kind: str, wheel: int, rows=slice(None)) -> tuple[np.ndarray, np.ndarray]:
    """``(f_n, f_t)`` of wheel ``wheel`` (1 or 2) for the ``kind`` GRFs (``"cmd"`` or ``"meas"``) on ``rows``."""
    f = np.stack([np.asarray(log[f"grf_{kind}_{wheel}{a}_n"])[rows] for a in "xyz"], axis=1)
    th = np.asarray(log[f"theta_g{wheel}_rad"])[rows]
    n = np.stack([-np.sin(th), np.zeros_like(th), np.cos(th)], axis=1)
    fn = np.einsum("ij,ij->i", f, n)
    ft = np.linalg.norm(f - fn[:, None] * n, axis=1)
    return fn, ft


def _max_ratio(fn: np.ndarray, ft: np.ndarray, keep: np.ndarray, mu: float) -> float | None:
    keep = keep & (fn > FN_EPS_N)
    return float(np.max(ft[keep] / (mu * fn[keep]))) if keep.any() else None


def _larger(a: float | None, b: float | None) -> float | None:
    return b if a is None else a if b is None else max(a, b)


def friction_metrics(log, mu: float, chunk: int = CHUNK) -> dict:
    """The module docstring's keys (and ``max_friction_ratio``, the commanded one's alias) of one run's log."""
    n = len(log["t_s"])
    commanded = realized = None
    tension, nonpositive = 0, 0
    for i in range(0, n, chunk):
        rows = slice(i, i + chunk)
        pulled = np.zeros(len(log["t_s"][rows]), dtype=bool)
        for w in (1, 2):
            touching = np.asarray(log[f"contact_true_{w}"][rows]) != 0
            fn, ft = normal_tangential(log, "cmd", w, rows)
            commanded = _larger(commanded, _max_ratio(fn, ft, np.ones_like(touching), mu))
            pulled |= touching & (fn <= FN_EPS_N)
            nonpositive += int(np.sum(fn <= FN_EPS_N))
            fn, ft = normal_tangential(log, "meas", w, rows)
            realized = _larger(realized, _max_ratio(fn, ft, touching, mu))
        tension += int(pulled.sum())
    return {
        "max_friction_ratio_commanded": commanded,
        "max_friction_ratio_realized": realized,
        "tension_steps": tension,
        "max_friction_ratio": commanded,  # the alias (docs/OUTPUTS.md)
        "nonpositive_normal_command_steps": nonpositive,
    }
