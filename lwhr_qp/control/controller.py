"""The balance controller of Sec. III (Fig. 6) as one object: state in, torques and diagnostics out.

A step is a *task layer* (the paper's balance layer, shared by every strategy: steps 1-3 and
6-8 below, returned as :class:`TaskReferences`) followed by an *actuation layer*: the paper's
maps (steps 4, 5 and 9), or the whole-body QP of :mod:`lwhr_qp.control.wbc` (strategy ``wbc``, which
replaces (19)-(22) and (26)-(27); it takes the closed form's forces for eq. (23)).

One step, in the paper's order:

1. height PD with gravity compensation -> ``f_G,z``                          eq. (29)
2. orientation error in the local (yaw) frame, PD -> ``mu_G``                eqs. (30)-(31)
3. "set" ``[0, 0, f_G,z, mu_G]`` and "re-set" the horizontal force           eq. (18)
4. force distribution (closed form by default, or a QP strategy)            eqs. (19)-(21)
5. ``tau_G = J^_GC^T f_C`` with ``f_C = -f``                                 eq. (22)
6. forward command ``f*_G,x = k_D,x (v_d - v) - a``                          Sec. IV-B
7. desired contact x-positions from eq. (23)
8. position task ``f_p = K_P,i (p* - p) - K_D,i v`` in the local frame       eq. (32)
9. ``tau = tau_G + J_C,g^T f_p`` with the Generalized Jacobian              eqs. (26)-(27)

Two contact points are kept apart (docs/PAPER_NOTES.md, "Pitfalls"): the force map (22) uses
the wheel's *material* point at the contact; the position task (23), (26), (27),
(32) uses the *geometric* contact point, whose Jacobian has a zero wheel column.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from .. import params as P
from ..errors import InvalidInputError
from ..params import Gains
from .contact_state import ContactState
from .distribution import ForceDistributor, make_distributor, project_into_cones
from .distribution.qp import _frames
from .drop_preview import DropPreview
from .flight import AirborneLegs, lost_contact_torques, with_landing_damping
from .model import LwhrModel, RobotState
from .stages import back_record as BR
from .stages import compose as SC
from .stages import distribution as SD
from .stages import jit as SJ
from .stages import maps as SM
from .task_layer import TaskShaper
from .wbc import TaskReferences as WbcReferences
from .wbc import WholeBodyQP
from .wbc.build import LANDING_SINK_M

_HALF_PI = math.pi / 2  # theta_o of the minimum-norm closed form (20)

# Gain sets (see docs/REPRODUCTION.md for the evidence behind each):
# * "paper": eq. (33) and Sec. IV-B as printed.  Stands still; falls after the first panel.
# * "minimal": the smallest change we found that completes the paper course: K_D,i 30 -> 60.
#   It completes, but with 35 deg of pitch error and (QP) 42 deg of roll.
# * "tuned" (default): the gain scan's best (`lwhr-qp scan`, 60 random training courses of seed
#   2000, never the paper course; docs/design/001-gains-from-the-scan.md):
#   K_P,o 30 -> 150, K_D,o 10 -> 45, K_P,i 500 -> 200, K_D,i 30 -> 60; the "- a" term is kept.
# * "hand-tuned": the earlier default, chosen by hand on the paper course: K_P,o 100, K_D,o 30,
#   the same position task.  Numbers in docs/ measured before the scan-derived default used it.
# * "stiff-height": "hand-tuned" with K_P,z 100 -> 800.  The soft height loop lets the robot crouch
#   by up to 16 cm while the position task accelerates it; on the long uphill (slope.toml) the
#   crouch trips the 60 % base-height fall limit.  Stiffer height gains climb it, at the price
#   of more roll on the one-wheel panels (19 deg with the QP on the paper course).
GAIN_SETS: dict[str, Gains] = {
    "paper": P.PAPER_GAINS,
    "minimal": replace(P.PAPER_GAINS, kd_i=(60.0, 0.0, 0.0)),
    "tuned": replace(
        P.PAPER_GAINS,
        kp_o=(150.0, 150.0, 150.0),
        kd_o=(45.0, 45.0, 45.0),
        kp_i=(200.0, 0.0, 0.0),
        kd_i=(60.0, 0.0, 0.0),
    ),
    "hand-tuned": replace(
        P.PAPER_GAINS,
        kp_o=(100.0, 100.0, 100.0),
        kd_o=(30.0, 30.0, 30.0),
        kp_i=(200.0, 0.0, 0.0),
        kd_i=(60.0, 0.0, 0.0),
    ),
}
GAIN_SETS["stiff-height"] = replace(GAIN_SETS["hand-tuned"], kp_z=800.0)


def gains_by_name(name: str | Gains) -> Gains:
    """A named set (:data:`GAIN_SETS`), a :class:`Gains` as is, or a gain file's (a path ending in ``.toml``:
    :func:`lwhr_qp.config.load_gains_file`)."""
    if isinstance(name, Gains):
        return name
    from ..config import is_gain_file, load_gains_file

    if is_gain_file(name):
        return load_gains_file(name)
    if not isinstance(name, str) or name not in GAIN_SETS:
        raise InvalidInputError(f"unknown gain set {name!r}; choose one of: {', '.join(GAIN_SETS)}")
    return GAIN_SETS[name]


def rotz(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class StepDiagnostics:
    """Everything one control step computed, for logs and figures (world frame unless named)."""

    phi: np.ndarray  # orientation error (roll, pitch, yaw), rad, eq. (30)
    wrench_set: np.ndarray  # [0, 0, f_Gz, mu_G]
    wrench: np.ndarray  # re-set wrench (18)
    fGx_desired: float  # f*_G,x of Sec. IV-B
    grf: np.ndarray  # commanded GRFs [f1; f2]
    p_rel: np.ndarray  # (2, 3) geometric contacts relative to the CoM
    p_x_desired: np.ndarray  # (2,) p*_ix from eq. (23), local frame
    tau: np.ndarray  # (8,) actuator order, clipped to the motor limits
    strategy: str
    solver: str | None
    status: str
    solve_time_us: float
    step_time_us: float


@dataclass(frozen=True)
class TaskReferences:
    """The task layer's output, the seam to the actuation layer (world frame unless named)."""

    phi: np.ndarray  # orientation error (roll, pitch, yaw), rad, eq. (30)
    wrench_set: np.ndarray  # [0, 0, f_Gz, mu_G], eq. (18) "set"
    wrench: np.ndarray  # the re-set wrench (18)
    fGx_desired: float  # f*_G,x of Sec. IV-B
    grf: np.ndarray  # (6,) GRFs of the strategy's distribution, eqs. (19)-(21) or a QP
    p_rel_local: np.ndarray  # (2, 3) geometric contacts relative to the CoM, local frame
    p_x_desired: np.ndarray  # (2,) p*_ix from eq. (23), local frame
    position_task_force: np.ndarray  # (6,) f_p of eq. (32), world frame


@dataclass
class Controller:
    """The Sec. III controller.  ``step(state, slopes)`` returns torques in actuator order."""

    model: LwhrModel
    distributor: ForceDistributor = field(default_factory=lambda: make_distributor("closed-form"))
    gains: Gains = field(default_factory=lambda: GAIN_SETS["tuned"])
    v_desired_mps: float = 5.0  # Sec. IV-B
    heading_rad: float = 0.0  # psi of the local frame (the course runs along +x)
    com_height_desired_m: float | None = None  # above the mean ground height under the wheels
    mu: float = 1.0  # friction coefficient fed to the distributor
    dt: float = 1e-3
    wbc: WholeBodyQP | None = None  # set: the whole-body QP is the actuation layer (strategy "wbc")
    task_layer: TaskShaper | None = None  # None: the paper's task layer; else lwhr_qp.control.task_layer's shaping
    # (6,) N, world frame, [f_p1; f_p2]: added to eq. (32)'s f_p when set (the decoupling study of (28),
    # lwhr_qp/studies/decoupling.py), on every step (a wheel below weight 1: weighted as f_p) and on both paths
    # (the back record's fp_offset, refilled when it changes, also within a run); None in every other run
    position_task_offset_n: np.ndarray | None = None
    # set: the terrain map ahead biases the pitch moment (31) and shifts the targets (23) before a
    # drop (lwhr_qp.control.drop_preview; the flight handling sets it for the paper's maps, and for wbc under the
    # paper's task layer: its references, the set/re-set wrench (18) and eq. (32)'s f_p, carry both)
    drop_preview: DropPreview | None = None

    def __post_init__(self):
        self._bk = BR.new_back()  # the task layer's fields (stages.back_record), shared with the compiled step
        self._v = BR.views(self._bk)  # ... as array views, for Python
        self._key = None
        self._R_L = rotz(self.heading_rad)
        self._heading_in_world = tuple(self._R_L[:, 0].tolist())  # the local x axis (the whole-body QP's d)
        self._v_idx = self.model.v_index - 6  # joint columns of Pinocchio v in actuator order
        self._act_of_v = np.argsort(self._v_idx)  # the inverse: actuator index of each joint column
        g = self.gains
        self._alpha = 1.0 - math.exp(-2.0 * math.pi * g.accel_filter_hz * self.dt)
        self._neg_limit = -self.model.torque_limit
        self._v_col = np.ascontiguousarray(self.model.v_index, dtype=np.int64)  # Pinocchio v column per actuator
        self._lim = np.ascontiguousarray(self.model.torque_limit, dtype=float)
        self._airborne_legs = AirborneLegs(self._v)  # airborne legs' takeoff places (lwhr_qp.control.flight)
        self._preview_shift_m = 0.0  # this step's shift of the targets of (23) (lwhr_qp.control.drop_preview)

    # ------------------------------------------------------------------ the step
    def step(
        self,
        st: RobotState,
        ground_height_m: float = 0.0,
        contact: ContactState | None = None,
        wheel_ground_heights_m: tuple[float, float] | None = None,
    ) -> tuple[np.ndarray, StepDiagnostics]:
        """One control step: the task layer, then the actuation layer (the paper's maps or ``wbc``).

        ``contact`` (default: both wheels in contact) is the contact estimate.  With the paper's
        maps and a wheel airborne or landing, the step continues in :mod:`lwhr_qp.control.flight`; the
        whole-body QP handles contact loss itself (its rolling rows and forces follow ``contact``).
        ``wheel_ground_heights_m`` is the terrain height under each wheel (the whole-body QP's
        touchdown task); it defaults to ``ground_height_m`` for both.
        """
        t0 = time.perf_counter()
        if not isinstance(st, RobotState):
            raise InvalidInputError(f"step: state must be a RobotState (LwhrModel.state), got {type(st).__name__}")
        phi, wrench_set, wrench, z_d = self._wrench_task(st, ground_height_m)
        if self.wbc is None and contact is not None and not contact.full:  # one or no wheel down, or landing
            return self._step_lost_contact(st, contact, t0, phi, wrench_set, wrench, z_d)
        if self.wbc is not None and contact is not None and contact.landing > 0.0:
            # a landing that has sunk the CoM more than LANDING_SINK_M below its height target: the
            # paper maps' landing support (lwhr_qp.control.flight) on the sink beyond it, then the re-set
            # (18) again; the soft height loop (29) alone lets the legs fold (docs/WBC.md)
            sink = z_d - float(st.com_in_world[2]) - LANDING_SINK_M
            if sink > 0.0:
                wrench_set, wrench = with_landing_damping(st, contact, wrench_set, sink)
        task = self._contact_task(st, phi, wrench_set, wrench)
        if self.wbc is not None:
            heights = wheel_ground_heights_m or (ground_height_m, ground_height_m)
            return self._actuate_wbc(st, task, contact, heights, t0)
        tau = self._actuate_paper_maps(st, task)
        res = self.distributor.last
        return tau, self._diagnostics(task, tau, res.strategy, res.solver, res.status, res.solve_time_us, t0)

    # ------------------------------------------------------------------ the task layer
    @property
    def _accel(self) -> float:
        """The forward command's low-pass CoM x-acceleration (m/s^2), the back record's."""
        return float(self._v.accel[0])

    @_accel.setter
    def _accel(self, value: float) -> None:
        self._v.accel[0] = value

    @property
    def _prev_vx(self) -> float | None:
        """The previous step's CoM x-velocity (None before the first step)."""
        return float(self._v.prev_vx[0]) if self._v.has_prev[0] != 0.0 else None

    @_prev_vx.setter
    def _prev_vx(self, value: float | None) -> None:
        self._v.has_prev[0] = 0.0 if value is None else 1.0
        self._v.prev_vx[0] = 0.0 if value is None else value

    def _back_record(self):
        """The task layer's and the distribution's record's storage (stages.back_record), its parameters
        filled from this controller now; the compiled step (lwhr_qp.control.loop) shares it."""
        b = BR.record_of(self._bk)
        BR.fill_task(b, self)
        BR.fill_distribution(b, self.distributor, self.mu)
        BR.fill_layer(b, self)
        self._key = self._params_key()
        return self._bk

    def _params_key(self) -> tuple:
        d = self.distributor
        return (id(self.gains), self.v_desired_mps, self.heading_rad, self.com_height_desired_m, self.dt,
                id(self.drop_preview), id(d), d.theta_o, id(d.formulation), self.mu,
                BR.layer_key(self.task_layer), BR.offset_key(self.position_task_offset_n))  # fmt: skip

    def _record(self):
        """:meth:`_back_record`'s storage, refilled when a parameter changed; the stages compiled
        on the first call where numba is installed."""
        if self._key != self._params_key():
            SJ.ensure()
            self._back_record()
        return self._bk

    def _wrench_task(self, st: RobotState, ground_height_m: float):
        """Eqs. (29)-(31), the drop preview and the set/re-set (18): the desired CoM wrench
        (:func:`lwhr_qp.control.stages.task.task_wrench`)."""
        if self.com_height_desired_m is None:
            raise InvalidInputError("com_height_desired_m is not set (the simulator sets it at spawn)")
        w, b = self._record(), self._v
        # the paper's desired vertical velocity is 0; the friction-aware layer gives the ground's rise rate
        vz_d = 0.0 if self.task_layer is None else float(self.task_layer.height_rate(st))
        drop = self.drop_preview is not None and self.drop_preview.active(st.contact_in_world)
        code = SC.task_layer(w, float(ground_height_m), st.com_in_world, st.com_velocity_in_world, vz_d,
                              st.base_rotation, st.base_angular_velocity_in_world, st.contact_in_world.reshape(-1),
                              drop, 0.0)  # fmt: skip
        if code < 0:
            SD.raise_for(code, " (the task layer's re-set, eq. 18)")
        self._preview_shift_m = float(b.shift_now[0])
        return b.phi.copy(), b.wset.copy(), b.wrench.copy(), float(b.z_target[0])

    def _contact_task(self, st: RobotState, phi, wrench_set, wrench) -> TaskReferences:
        """The GRFs that realise the wrench (the strategy's distribution), the forward command,
        eq. (23) and the position task (32): the task layer's references for the actuation layer."""
        b = self._v
        b.wrench[:] = wrench  # (23) reads its mu_G
        p_rel = b.prel.reshape(2, 3).copy()  # st.contact_relative_to_com, from _wrench_task
        p1, p2 = p_rel

        # eqs. (19)-(21) or a QP: the strategy (the whole-body QP takes the closed form's forces here)
        n1, n2 = st.contact_normal_in_world
        if self.distributor.formulation.torque_limits:
            self.distributor.set_torque_map(self._grf_to_torque(st), self.model.torque_limit)
        shaper = self.task_layer
        shaped = wrench  # the friction-aware layer: the re-set's f_G,x inside the cones; (23) keeps mu_G
        if shaper is not None:
            shaped = shaper.shape_wrench(st, wrench_set, wrench, self.mu)
        dist = self.distributor
        dist_wrench = wrench_set if dist.formulation.free_fx else shaped
        fast = self.wbc is not None and dist.strategy == "closed-form" and dist.theta_o == _HALF_PI
        if fast and not dist.formulation.free_fx and dist.record is None:
            # the whole-body QP's eq. (23) input: (19)-(21) without the distributor's result object (the
            # builder checks the normals and mu); a distributor that records its inputs is called as before
            code = SD.closed_form(np.asarray(dist_wrench, dtype=float), b.prel, _HALF_PI, b.fclosed)
            if code < 0:
                SD.raise_for(code, " (eqs. 19-21)")
            f = b.fclosed.copy()
        else:
            f = dist.solve(dist_wrench, p1, p2, n1, n2, self.mu)

        f_star = self._forward_command(float(st.com_velocity_in_world[0]))
        if shaper is not None:  # ... and f*_G,x too, with the preview of the panel ahead
            f_star = shaper.shape_forward_command(st, f_star, self.mu)
        # eq. (23) in the local frame, delta*_x = 0 (wheels side by side), shifted before a drop
        SC.targets(self._bk, np.ascontiguousarray(f, dtype=float), float(f_star))
        # eq. (32): position task in the local frame, on the geometric contact points, plus position_task_offset_n
        SC.position(self._bk, SM.stacked_jacobians(st), st.v, st.com_velocity_in_world)
        f_p = b.fp.copy()  # with position_task_offset_n added (the back record's fp_offset)
        return TaskReferences(
            phi=phi,
            wrench_set=wrench_set,
            wrench=shaped,
            fGx_desired=f_star,
            grf=f,
            p_rel_local=b.qloc.reshape(2, 3).copy(),
            p_x_desired=b.pxd.copy(),
            position_task_force=f_p,
        )

    # ------------------------------------------------------------------ the actuation layer
    def _actuate_paper_maps(self, st: RobotState, task: TaskReferences) -> np.ndarray:
        """Eq. (22) for the GRFs plus eqs. (26)-(27) for the position task: torques, clipped."""
        return self._paper_map_torques(st, task.grf, task.position_task_force)

    def _paper_map_torques(self, st: RobotState, f: np.ndarray, f_p: np.ndarray) -> np.ndarray:
        """:meth:`_actuate_paper_maps` on the GRFs ``f`` (6) and eq. (32)'s force ``f_p`` (6)
        (:func:`lwhr_qp.control.stages.maps.paper_maps`)."""
        tau = np.empty(self._v_col.shape[0])
        f, f_p = np.ascontiguousarray(f, dtype=float), np.ascontiguousarray(f_p, dtype=float)
        SM.paper_maps(f, f_p, SM.stacked_jacobians(st), np.ascontiguousarray(st.M), self._v_col, self._lim, tau)
        return tau

    def _actuate_wbc(self, st: RobotState, task: TaskReferences, contact, heights, t0: float):
        """One whole-body QP (:mod:`lwhr_qp.control.wbc`) in place of (19)-(22) and (26)-(27).

        A failed solve falls back to the paper's maps with the closed form's forces projected
        into the cones (the force QP's policy); it is counted in ``wbc.fallbacks``."""
        if contact is None:
            active = (True, True)
        else:
            w1, w2 = contact.weights
            active = (w1 > 0.0, w2 > 0.0)
        clearance = (0.0, 0.0) if contact is None else tuple(contact.clearance_m)
        refs = WbcReferences(
            wrench=task.wrench,
            contact_force_task_in_world=task.position_task_force.reshape(2, 3),
            contact_active=active,
            ground_height_m=heights,
            heading_in_world=self._heading_in_world,
            clearance_m=clearance,
        )
        tau, grf, res = self._solve_wbc(st, refs, task.grf, task.position_task_force)
        diag = self._diagnostics(task, tau, "wbc", res.solver, res.status, res.solve_time_us, t0, grf=grf)
        return tau, diag

    def _solve_wbc(self, st: RobotState, refs: WbcReferences, grf: np.ndarray, position_task_force: np.ndarray):
        """The whole-body QP's clipped torques and forces, and its result: ``(tau, grf, res)``.

        A failed solve falls back to the paper's maps on ``grf`` (the closed form's forces)
        projected into the cones, with eq. (32)'s ``position_task_force`` (the force QP's policy);
        the compiled step (lwhr_qp.control.loop) calls this too."""
        res = self.wbc.solve(st, refs, self.mu)
        if res.found:
            return np.minimum(np.maximum(res.tau, self._neg_limit), self.model.torque_limit), res.forces, res
        p1, p2 = st.contact_relative_to_com  # the terrain frames and the projection: the distribution's stages
        frames = _frames(p1, p2, *st.contact_normal_in_world)
        F = self.wbc.formulation
        grf = project_into_cones(grf, frames, self.mu, F.facets, F.f_min, F.f_max)
        return self._paper_map_torques(st, grf, position_task_force), grf, res

    def _diagnostics(
        self, task: TaskReferences, tau, strategy, solver, status, solve_time_us, t0, grf=None
    ) -> StepDiagnostics:
        """``grf``: the forces to report, when they are not ``task.grf`` (the whole-body QP's)."""
        return StepDiagnostics(
            phi=task.phi,
            wrench_set=task.wrench_set,
            wrench=task.wrench,
            fGx_desired=task.fGx_desired,
            grf=task.grf if grf is None else grf,
            p_rel=task.p_rel_local,
            p_x_desired=task.p_x_desired,
            tau=tau,
            strategy=strategy,
            solver=solver,
            status=status,
            solve_time_us=solve_time_us,
            step_time_us=(time.perf_counter() - t0) * 1e6,
        )

    @property
    def fallbacks(self) -> int:
        """Failed solves answered by a fallback: the distribution's, plus the whole-body QP's."""
        return self.distributor.fallbacks + (self.wbc.fallbacks if self.wbc is not None else 0)

    def _forward_command(self, vx: float) -> float:
        """Sec. IV-B forward command, with a low-pass CoM x-acceleration estimate ("earned recursively"):
        :func:`lwhr_qp.control.stages.task.forward_command` (the paper's "- a", accel_feedback = 1 N s^2/m)."""
        return float(SC.forward(self._record(), float(vx)))

    def _step_lost_contact(self, st, contact, t0, phi, wrench_set, wrench, z_d) -> tuple[np.ndarray, StepDiagnostics]:
        """Steps 4-9 with a wheel airborne or landing: :func:`lwhr_qp.control.flight.lost_contact_torques`,
        or, with one wheel airborne or landing and the other in contact, :meth:`_step_one_wheel`."""
        w1, w2 = contact.weights
        one_wheel = (w1 < 1.0) != (w2 < 1.0)
        if not one_wheel:
            f_star = self._forward_command(float(st.com_velocity_in_world[0]))
        if contact.landing > 0.0:  # landing: extra vertical damping on f_G,z, then the re-set again
            wrench_set, wrench = with_landing_damping(st, contact, wrench_set, z_d - float(st.com_in_world[2]))
        if one_wheel:
            return self._step_one_wheel(st, contact, t0, phi, wrench_set, wrench)
        out = lost_contact_torques(self, st, contact, wrench_set, wrench, f_star)
        tau = out.tau
        res = out.result
        diag = StepDiagnostics(
            phi=phi,
            wrench_set=wrench_set,
            wrench=wrench,
            fGx_desired=f_star,
            grf=out.grf,
            p_rel=out.p_rel_local,
            p_x_desired=out.p_x_desired,
            tau=tau,
            strategy=res.strategy,
            solver=res.solver,
            status=res.status,
            solve_time_us=res.solve_time_us,
            step_time_us=(time.perf_counter() - t0) * 1e6,
        )
        return tau, diag

    def _step_one_wheel(self, st, contact, t0, phi, wrench_set, wrench) -> tuple[np.ndarray, StepDiagnostics]:
        """One wheel airborne (or landing), the other in contact: the paper's two-contact step for
        the body and the supporting leg, the airborne leg and wheel as in
        :func:`lwhr_qp.control.stages.flight.one_wheel` (the compiled step's stage); the airborne
        wheel's force is scaled by its weight (zero in the air)."""
        a = 0 if contact.weights[0] < 1.0 else 1
        w_a = float(contact.weights[a])
        task = self._contact_task(st, phi, wrench_set, wrench)
        tau = np.empty(self._v_col.shape[0])
        c = np.ascontiguousarray
        code = SC.one_wheel(self._bk, c(task.grf, dtype=float), c(task.position_task_force, dtype=float),
                            SM.stacked_jacobians(st), st.v, c(st.M), c(st.base_rotation), st.base_position_in_world,
                            c(st.contact_in_world).reshape(-1), c(st.contact_normal_in_world).reshape(-1), self._v_col,
                            self._lim, a, w_a, float(contact.clearance_m[a]), tau)  # fmt: skip
        if code < 0:
            SD.raise_for(code, " (the one-wheel step)")
        grf = task.grf.copy()
        grf[3 * a : 3 * a + 3] *= w_a  # commanded: zero in the air, ramped in after the touchdown
        res = self.distributor.last
        diag = self._diagnostics(replace(task, grf=grf), tau, res.strategy, res.solver, res.status,
                                 res.solve_time_us, t0)  # fmt: skip
        return tau, diag

    def _grf_to_torque(self, st: RobotState) -> np.ndarray:
        """``T`` with ``tau = T f`` (actuator order): eq. (22) with ``f_C = -f``
        (:func:`lwhr_qp.control.stages.distribution.torque_map`)."""
        T = np.empty((self._v_col.shape[0], 6))
        SD.torque_map(np.ascontiguousarray(SM.stacked_jacobians(st)), self._v_col, T)
        return T
