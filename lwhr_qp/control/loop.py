"""The compiled closed loop: one fused control step on preallocated arrays (the default loop's path).

The Python path (:meth:`LwhrModel.state`, :meth:`Controller.step`, the contact estimate, the log
row) is the readable reference.  This module computes the same step as a composition of the
stages of :mod:`lwhr_qp.control.stages`, the same functions the Python path calls, compiled by
``numba`` (:mod:`lwhr_qp.control.stages.jit`) on preallocated arrays and named records;
Pinocchio's algorithms, ``mujoco.mj_step`` and the solvers' native calls stay as they are,
called from Python.  One step:

1. the estimator's ``(q, v)`` (Pinocchio's coordinates, rewritten in place each period) into the
   state record;
2. Pinocchio: forward kinematics, joint Jacobians, CRBA, CoM and its Jacobian (as ``state``);
3. ``_front``: the stages :func:`lwhr_qp.control.stages.state.assemble` (M, CoM, contacts on the slope
   of the previous step's wheel centres, the material and geometric contact Jacobians, the ground
   heights) and :mod:`lwhr_qp.control.stages.contact` (rim clearance with hysteresis, the landing
   weights, on the estimator's own records), then :func:`lwhr_qp.control.stages.compose.distribute`:
   the task layer's height PD (29), orientation PD (30)-(31), the set / re-set (18), the closed form
   (19)-(21), and for a QP strategy the force QP's ``P``, ``q``, ``G`` written in place
   (:class:`QPBuilder`'s arrays), over the controller's own back record
   (:mod:`lwhr_qp.control.stages.back_record`);
4. for ``qp`` (or ``auto`` outside the cones): the native solver call, in Python, and
   :func:`lwhr_qp.control.stages.compose.answer` (the residual check and fallback);
5. ``_back``: :func:`lwhr_qp.control.stages.compose.actuate` (the forward command (Sec. IV-B),
   eq. (23), the position task (32), the maps (22), (26)-(27) and the clipped torques), the torques
   into the loop's array, and the log row's floats (:func:`lwhr_qp.control.stages.logrow.write_row`).

After ``mj_step`` the measured GRFs are scanned in Python (``mj_contactForce``) and written into
the row.  ``tests/test_loop.py`` checks every per-step output against the Python path at
recorded states.  The path covers the paper's task layer and the shipped friction-aware one
(:mod:`lwhr_qp.control.stages.shaping`, on the steps where ``Controller._contact_task`` shapes)
at any heading (the drop preview's
look-ahead too) with the closed form, ``auto`` or ``qp`` on every shipped formulation (the torque-limit rows of
``torque_limited``: the map ``tau = T f`` of eq. (22) in the back record's ``tmap``; ``free_fx``'s
``x = [f; lambda]`` with its equalities, :meth:`FastStep._qp_arrays`) and with the decoupling study's
position-task offset; every other run takes the Python path (:func:`eligible`).  In the two-contact loop
(``flight_handling=False``) the kernels compute every step.  In the default loop (flight handling)
they compute every step where the contact estimate (computed in ``_front`` every step) has both
wheels at contact weight 1, with the drop preview's lean (31) and shift (23)
(:mod:`lwhr_qp.control.drop_preview`, its flag from the terrain spans in the kernel) and, in the
landing window, the landing support on ``f_G,z`` (:func:`lwhr_qp.control.flight.landing_damping_force`;
at weights 1 ``lost_contact_torques`` is the two-contact step with it, and it clears the take-off
places), and every step with exactly one wheel below weight 1 (the one-wheel step,
:func:`lwhr_qp.control.stages.compose.actuate_one_wheel`: ``Controller._step_one_wheel``'s stages, the
landing support faded by the smaller weight), and every step with both wheels below weight 1 (the
lost-contact step, :func:`lwhr_qp.control.stages.compose.actuate_lost_contact`,
``flight.lost_contact_torques``'s stages; a QP strategy's two- and single-contact solves in Python
between the kernels, :meth:`FastStep._lost_contact_forces`).  With strategy ``wbc`` the kernels compute
the state assembly, the estimate and the paper's two-contact task layer on every step, whatever the
weights (``Controller.step``'s for ``wbc``: on a landing the support on ``f_G,z`` beyond
``LANDING_SINK_M`` of sink, the back record's ``land_sink``), and the whole-body QP
(:mod:`lwhr_qp.control.wbc`) takes the kernels' state (a :class:`RobotState` of views), references and
contact weights and replaces the maps' torques (:meth:`FastStep._wbc_step`).  No step leaves the
kernels for the Python path.  Why numba, and what it costs: docs/design/007-compiled-step.md.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pinocchio as pin
import qpsolvers

from ..errors import DegenerateGeometryError, InvalidInputError
from . import contact_state as CS
from . import drop_preview as DP
from .contact_map import closed_form_forces
from .distribution import solve_with
from .distribution.qp import _facet_dirs
from .flight import one_wheel_wrench
from .stages import back_record as BR
from .stages import compose as SC
from .stages import contact as C
from .stages import distribution as SD
from .stages import jit as J
from .stages import logrow as LR
from .stages import state as S
from .stages import terrain as T
from .stages.jit import numba_available, tolerant_cache  # noqa: F401 - the loop's and the tests' names
from .task_layer import compiles
from .wbc import TaskReferences as WbcReferences

# ------------------------------------------------------------------ parameter layout (par)
# the state assembly's and the contact estimate's fields are named: stages.state.state_dtype (ss),
# stages.contact.ESTIMATE (es, the estimator's record) and WEIGHTS (ws, the weights' record); the task
# layer's, the distribution's and the maps' are the back record's (stages.back_record, bk)
# the flight handling: the contact estimate's weights and landing factor (PAR_FLIGHT), and
# the drop preview (lwhr_qp.control.drop_preview: on/off, DROP_M, the look-ahead, its heading's cos, sin)
PAR_FLIGHT, PAR_PREVIEW, PAR_DROP, PAR_AHEAD, PAR_HEADING_C, PAR_HEADING_S = 0, 1, 2, 3, 4, 5
# ... and whether a step with a wheel below weight 1 is the paper maps' one-wheel or lost-contact step
# (stages.flight); off for wbc, whose whole-body QP takes contact loss in its rows (the two-contact task layer)
PAR_FLIGHT_MAPS = 6
N_PAR = 7
# the step's outputs (out): the slip rows' contact velocities (the rest are the records')
OUT_VCONTACT = 0
OUT_MODE = 6  # the lost-contact step's mode (stages.compose.AIRBORNE ...), -1 on any other step
N_OUT = 7
# kernel return codes: >= 0 fine, < 0 an error (_ERRORS)
DONE, NEED_QP = SC.DONE, SC.NEED_QP
_ERRORS = {
    code: (DegenerateGeometryError if kind == "degenerate" else InvalidInputError, msg)
    for code, (kind, msg) in SD.ERRORS.items()
}

_jit = J.stage(inline=False)  # the composition's entry kernels (lwhr_qp.control.stages.jit)


def _load_kernels() -> None:
    """Compile the stages and this module's kernels (:func:`lwhr_qp.control.stages.jit.load`), once per process."""
    J.load()


# ------------------------------------------------------------------ the step's kernels
@_jit
def _front(par, ss, es, ws, bk, spans, coarse, fine, dirs, Mp, J, Jcom, com0, vcom0, RB, t1, R1, t2, R2, v, A, G,
           Pm, qv, mode, samples, v_idx):  # fmt: skip
    """State assembly, contact estimate, eqs. (29)-(31), (18), (19)-(21) and (``mode`` 1, 2) the QP build.

    ``ss``, ``es``, ``ws``: the state's, the estimator's and the weights' records, ``bk`` the back
    record's storage (lwhr_qp.control.stages); ``mode``: 0 closed form, 1 qp, 2 auto; ``samples``:
    the drop preview's map samples ahead; ``v_idx``: the actuators' columns of ``v`` (with torque limits,
    the map ``tau = T f`` of eq. (22) into the back record's ``tmap``).
    With flight handling the landing support on ``f_G,z`` is faded by the smaller weight
    (``flight.with_landing_damping``'s fade; for ``wbc`` on the sink beyond ``LANDING_SINK_M`` only, the
    back record's ``land_sink``).  Returns DONE (the closed form answered), NEED_QP or an error code (< 0)."""
    code = S.assemble(ss, es, spans, Mp, J, Jcom, com0, vcom0, RB, t1, R1, t2, R2, v)
    if code == 0:
        code = C.estimate(es, spans, ss[0].centre, ss[0].axis, coarse, fine)
    if code != 0:
        return code
    C.landing_weights(ws, es[0].in_contact)
    st, w = ss[0], ws[0]
    if BR.record_of(bk).tl != 0.0:  # the QP's torque-limit rows (and auto's test) read T
        SD.torque_map(st.jac, v_idx, BR.record_of(bk).tmap)
    landing = 0.0  # ContactWeights.landing, with flight handling
    if par[PAR_FLIGHT] != 0.0:  # at weights 1 the fade is the landing factor itself (min(w1, w2) = 1)
        landing = C.landing(ws) * min(w.weights[0], w.weights[1])  # flight.with_landing_damping's fade
    drop = False
    if par[PAR_PREVIEW] != 0.0:  # lwhr_qp.control.drop_preview: a drop ahead of either contact point
        ahead, dm, hc, hs = par[PAR_AHEAD], par[PAR_DROP], par[PAR_HEADING_C], par[PAR_HEADING_S]
        p = st.contact
        drop = T.drop_ahead(spans, p[0, 0], p[0, 1], hc, hs, ahead, samples, dm) or T.drop_ahead(
            spans, p[1, 0], p[1, 1], hc, hs, ahead, samples, dm
        )
    # the task layer (29)-(31), (18), the friction-aware shaping on the steps of Controller._contact_task (every
    # step but the paper maps' flight handling's with both wheels below 1 or a landing), the distribution (19)-(21)
    # or the QP's rows (stages.compose)
    ground = 0.5 * (st.height[0] + st.height[1])
    w1, w2 = w.weights[0], w.weights[1]
    shape = par[PAR_FLIGHT_MAPS] == 0.0 or (w1 < 1.0) != (w2 < 1.0) or (w1 >= 1.0 and w2 >= 1.0 and landing <= 0.0)
    return SC.distribute(bk, ground, st.com, st.vcom, 0.0, RB, st.omega, st.contact.reshape(6),
                         st.normal.reshape(6), drop, landing, shape, spans, mode, dirs, A, G, Pm, qv)  # fmt: skip


@_jit
def _back(par, ss, es, ws, bk, v, v_idx, lim, RB, base, out, ctrl, rows, k, t, vcontact, prel, axes, mode):
    """The forward command (Sec. IV-B), eq. (23), eq. (32), eqs. (22), (26)-(27) (lwhr_qp.control.stages),
    or with the paper maps' flight handling (``PAR_FLIGHT_MAPS``) and one wheel below weight 1 the one-wheel
    step (:func:`lwhr_qp.control.stages.compose.actuate_one_wheel`), both below 1 the lost-contact step
    (``wbc``: the two-contact stages at any weights, its QP replaces their torques): torques into ``ctrl``; then the log
    row's floats (:func:`lwhr_qp.control.stages.logrow.write_row`; the measured GRFs, the contact truth,
    MuJoCo's pose and the two times are written by the loop) and the slip / singular-margin rows.
    Returns 0 or an error code (< 0)."""
    st = ss[0]
    b = BR.record_of(bk)
    jac = st.jac
    w1, w2 = ws[0].weights[0], ws[0].weights[1]
    code = 0
    out[OUT_MODE] = -1.0  # the two-contact or one-wheel step
    maps = par[PAR_FLIGHT_MAPS] != 0.0
    if maps and w1 < 1.0 and w2 < 1.0:  # the lost-contact step (a QP strategy's forces from Python)
        code = SC.actuate_lost_contact(bk, jac, v, st.vcom, st.M, v_idx, lim, RB, base, st.contact.reshape(6),
                                       st.normal.reshape(6), ws[0].weights, es[0].clearance, mode != 0)  # fmt: skip
        if code >= 0:
            out[OUT_MODE], code = code, 0
    elif maps and (w1 < 1.0 or w2 < 1.0):  # one wheel below 1
        a = 0 if w1 < 1.0 else 1
        code = SC.actuate_one_wheel(bk, jac, v, st.vcom, st.M, v_idx, lim, RB, base, st.contact.reshape(6),
                                    st.normal.reshape(6), a, ws[0].weights[a], es[0].clearance[a])  # fmt: skip
    else:
        SC.actuate(bk, jac, v, st.vcom, st.M, v_idx, lim)
        if maps and ws[0].landing_left > 0.0:  # a landing at weights 1 clears the take-off
            b.has_leg_x[0] = b.has_leg_x[1] = 0.0  # places (flight.lost_contact_torques)
    tau, qloc = b.tau, b.qloc
    for a in range(v_idx.shape[0]):
        ctrl[a] = tau[a]
    LR.write_row(rows[k], t, b, st.com, st.vcom, st.slope, es[0].in_contact, es[0].clearance, ws[0].weights)
    S.contact_velocities(jac[3:9], v, vcontact[k])  # the material points' velocities (slip)
    for r in range(6):  # ... and the CoM-relative contacts and the axles
        out[OUT_VCONTACT + r] = vcontact[k, r]
        prel[k, r] = qloc[r]  # local frame, as StepDiagnostics.p_rel
        axes[k, r] = st.axis[r // 3, r % 3]
    return code


ROW_POSE, ROW_RATES = LR.C_POSE, LR.C_RATES  # the log row's MuJoCo qpos[3:15] and qvel[6:14] (the loop's)


# ------------------------------------------------------------------ eligibility and the loop's object
def eligible(enabled: bool, ctrl) -> bool:
    """Whether a run takes the compiled path: the paper's task layer or the shipped friction-aware one
    (:class:`~lwhr_qp.control.task_layer.FrictionAwareTaskLayer`, its formulas the stages of
    :mod:`lwhr_qp.control.stages.shaping`) at any heading, and the closed form, ``auto`` or ``qp`` on any
    formulation (torque limits, a free ``f_G,x``), with or without flight handling (module
    docstring), or ``wbc`` (its task layer and state assembly compiled, :meth:`FastStep._wbc_step`); with
    ``Controller.position_task_offset_n`` too (the back record's ``fp_offset``, followed within the run).
    Every other run takes the Python path: a run with a task layer of the user's (any other
    :class:`~lwhr_qp.control.task_layer.TaskShaper`, a subclass too: :func:`~lwhr_qp.control.task_layer.compiles`),
    one whose distributor or whole-body QP records its inputs (``record``, the studies'), or without numba.
    ``enabled``: the run asks for the compiled step (``RunConfig.fast_path``, and no per-step record)."""
    dist = ctrl.distributor
    return (
        numba_available()
        and (ctrl.wbc is None or ctrl.wbc.record is None)
        and compiles(ctrl.task_layer)
        and dist.strategy in ("closed-form", "qp", "auto")
        and dist.record is None
        and enabled
    )


class FastStep:
    """One run's compiled step: the preallocated arrays, the views into Pinocchio's and MuJoCo's
    data, and the kernels' calls (module docstring).  ``control(k, t)`` computes step ``k`` and
    writes the torques into ``d.ctrl`` and the row's floats into ``rows``; ``out`` holds the
    step's outputs the records do not hold (``OUT_*``), ``back`` the back record's fields.  The
    distributor's ``last`` result is not updated on this path; its QP fallbacks are counted in
    ``distributor.fallbacks`` as on the Python path."""

    def __init__(self, robot, ctrl, terrain, state, tau, estimator, weights, initial_centres, log,
                 flight_handling: bool = False):  # fmt: skip
        _load_kernels()
        self.robot, self.ctrl = robot, ctrl
        model, data = robot.model, robot.data
        self._model, self._data = model, data
        dist = ctrl.distributor
        self.dist = dist
        F = dist.formulation
        par = np.zeros(N_PAR)
        self.bk = ctrl._back_record()  # the task layer's and the distribution's fields (stages.back_record)
        self.back = ctrl._v  # their views, for Python
        self._fp23, self._wbc_strings = self.back.fp.reshape(2, 3), {}  # (the whole-body QP's: _wbc_step)
        self._wbc_refs = None  # its references (views, _wbc_references)
        par[PAR_FLIGHT] = 1.0 if flight_handling else 0.0
        self.wbc = ctrl.wbc
        if self.wbc is not None:  # the whole-body QP always sees the contact estimate (as in sim._simulate)
            par[PAR_FLIGHT] = 1.0
        else:  # the paper's maps: with flight handling, their one-wheel and lost-contact steps
            par[PAR_FLIGHT_MAPS] = par[PAR_FLIGHT]
        self.par = par
        self.use_map(terrain, ctrl.drop_preview)
        self.mode = {"closed-form": 0, "qp": 1, "auto": 2}[dist.strategy]
        # the state assembly's record (the whole-body QP reads its RobotState of views) and the estimate's
        self.st = robot._new_state()
        self.st.base_rotation, self.st.base_position_in_world[:] = robot._oMb_R, np.nan  # Pinocchio's, not computed
        self.ss, self.es, self.ws = self.st._rec, estimator.rec, weights.rec  # the estimator's own records
        self.fs, self.fe, self.fw = J.fields(self.ss), J.fields(self.es), J.fields(self.ws)  # their fields' views
        self.load(ctrl, estimator, weights, initial_centres)
        self.coarse, self.fine = CS.COARSE_CS, CS.FINE_CS
        self.dirs = np.array(_facet_dirs(F.facets), dtype=float)
        # the QP: the builder's own problem and arrays (solve_with takes the problem as it is)
        self._qp_arrays(dist, robot.torque_limit)
        self._workspace, self._solver = dist._workspace, dist.solver
        # Pinocchio's arrays (views updated in place by its algorithms, fetched once) and ours
        self.q, self.v = self.st.q, self.st.v
        self._pin = (robot._M, robot._J, robot._Jcom, robot._com0, robot._vcom0, robot._oMb_R,
                     robot._wheel_t[0], robot._wheel_R[0], robot._wheel_t[1], robot._wheel_R[1])  # fmt: skip
        self._base = robot._oMb_t  # the base origin (Pinocchio's, updated in place): the flight stages'
        self.v_idx = np.array(ctrl._v_idx, dtype=np.int64) + 6  # actuator order -> Pinocchio v
        self.lim = np.array(robot.torque_limit, dtype=float)
        self.out = np.zeros(N_OUT)
        self.ctrl_v = tau
        self.state = state  # the estimator's state, rewritten in place each period (control copies it)
        self.rows, self.vcontact, self.prel, self.axes = log.rows, log.v_contact, log.p_rel, log.axes
        if self.rows.shape[1] != LR.WIDTH:
            raise AssertionError("the log rows do not match stages.logrow.LOG_FLOATS")
        self.strings = _CLOSED_FORM  # the last step's strategy, solver, status (log.row's keywords)
        self.times = _NO_TIMES  # (build, solve, distribution) us, as sim._solver_times
        self.t_state = 0.0
        self._eps = [None, None, None, None]  # (-, qp answer, _front, _back: control, _bind)
        self._qp_strings: dict = {}
        self._offset_on = ctrl.position_task_offset_n is not None  # (control: the record follows it)

    def _qp_arrays(self, dist, torque_limit) -> None:
        """The force QP's arrays the kernels write: the builder's own problem and arrays (solve_with takes the
        problem as it is), or for ``free_fx`` (``x = [f; lambda]``, equalities ``A x = 0``) this step's own."""
        F, builder = dist.formulation, dist._builder
        self.problem = builder.problem if builder is not None and self.mode else None
        self.A = np.zeros((19, 6))  # QPBuilder's stacked cost matrix (rows 0-12), then the terrain frames
        if builder is not None:
            self.A[:13] = builder._A
        self.A[7:13] = self.back.sqeps[0] * np.eye(6)
        self.beq = np.zeros(0)
        if self.problem is not None:
            self.G, self.h, self.Pm, self.qv = builder._G, builder._h, builder._P, builder._q
            if F.torque_limits:  # h's torque-limit rows (the bounds' scale with them), once: tau_max is the model's
                builder._torque_rows(np.zeros((len(torque_limit), 6)), torque_limit)
                self.back.h_scale[0] = builder.h_scale
        elif F.free_fx and self.mode:
            N, lim = F.facets, np.asarray(torque_limit, dtype=float)
            bounds = [np.zeros(2 * N), [F.f_max, F.f_max, -F.f_min, -F.f_min]]
            h = np.concatenate(bounds + ([lim, lim] if F.torque_limits else []))
            self.problem = qpsolvers.Problem(np.zeros((12, 12)), np.zeros(12), np.zeros((h.size, 12)), h,
                                             np.zeros((7, 12)), np.zeros(7))  # fmt: skip
            pr = self.problem  # its own arrays are the buffers (whether or not Problem copied them)
            self.Pm, self.qv, self.G, self.h, self.A, self.beq = pr.P, pr.q, pr.G, pr.h, pr.A, pr.b
        else:
            self.G, self.h, self.Pm, self.qv = np.zeros((1, 6)), np.zeros(1), np.zeros((6, 6)), np.zeros(6)

    def use_map(self, terrain, preview) -> None:
        """The terrain map the kernels read (``terrain.spans``) and the drop preview on it (or ``None``;
        its pitch bias and shift are the back record's, refilled from the controller)."""
        self.spans = terrain.spans
        self._args = None  # the kernels' arguments hold the map's arrays (_kernel_args)
        layer = getattr(self.ctrl.task_layer, "terrain", None)  # the friction-aware layer reads the same map
        if layer is not None and layer is not terrain and not np.array_equal(layer.spans, terrain.spans):
            raise InvalidInputError("the friction-aware layer's terrain map is not the map the loop reads")
        par = self.par
        par[PAR_PREVIEW] = 0.0
        self.samples = np.zeros(1)
        self.ctrl._record()  # the back record's parameters, the drop preview's among them
        if preview is not None:  # DropPreview.active (lwhr_qp.control.drop_preview)
            par[PAR_PREVIEW], par[PAR_AHEAD], par[PAR_DROP] = 1.0, preview.ahead_m, DP.DROP_M
            par[PAR_HEADING_C], par[PAR_HEADING_S] = math.cos(preview.heading_rad), math.sin(preview.heading_rad)
            self.samples = np.arange(0.0, preview.ahead_m + 1e-9, DP.SAMPLE_M)  # drop_preview.drop_ahead's s

    def load(self, ctrl, estimator, weights, centres) -> None:
        """Take the wheel centres of the previous step (the same start as the Python path); the estimate
        is the estimator's own records, the forward command's state the controller's back record."""
        self.fs.prev_centre[:] = np.asarray(centres, dtype=float).reshape(2, 3)
        if estimator.rec is not self.es:  # the estimate's records are the estimator's own: nothing to copy
            self.es[:], self.ws[:] = estimator.rec, weights.rec

    def control(self, k: int, t: float) -> None:
        """Step ``k`` at time ``t``: the torques into ``d.ctrl``, the row's floats into ``rows[k]``
        (every step of the run, whatever the contact estimate)."""
        q, v, eps = self.q, self.v, self._eps  # the kernels' entry points, bound on the first step (_bind)
        if self._offset_on or self.ctrl.position_task_offset_n is not None:  # set, changed or cleared in the run:
            self.ctrl._record()  # the back record's fp_offset follows it (Controller._params_key)
            self._offset_on = self.ctrl.position_task_offset_n is not None
        q[:], v[:] = self.state.q, self.state.v  # the estimator's state, into the state record
        model, data = self._model, self._data
        pin.forwardKinematics(model, data, q, v)
        pin.computeJointJacobians(model, data)
        pin.crba(model, data, q)
        pin.centerOfMass(model, data, pin.VELOCITY, False)
        pin.jacobianCenterOfMass(model, data, False)
        t0 = self.t_state = time.perf_counter()
        a = self._args or self._kernel_args()
        code = (eps[2] or self._bind(2, _front, a[0]))(*a[0])
        if code < 0:
            cls, msg = _ERRORS[code]
            raise cls(f"{msg} (at t = {t:.4f} s)")
        mode = self.mode
        if mode != 0 and self.par[PAR_FLIGHT_MAPS] != 0.0 and max(self.fw.weights.tolist()) < 1.0:
            self._lost_contact_forces(code)  # both wheels below weight 1, a QP strategy
        elif code == NEED_QP:
            self._solve_qp()
        else:
            self.strings, self.times = _CLOSED_FORM, _NO_TIMES
        b = (*a[1], int(k), float(t), *a[2])
        code = (eps[3] or self._bind(3, _back, b))(*b)
        if code < 0:
            cls, msg = _ERRORS[code]
            raise cls(f"{msg} (at t = {t:.4f} s)")
        if mode == 0 and self.out[OUT_MODE] >= 0.0:  # the closed form's lost-contact step: the largest weight's
            self.strings = _LOST_CONTACT[int(self.out[OUT_MODE])]
        row = self.rows[k]
        if self.wbc is not None:
            self._wbc_step(row)
        LR.write_times(row, self.times[1], (time.perf_counter() - t0) * 1e6)

    def _kernel_args(self) -> tuple:
        """The kernels' arguments, all this run's own arrays (built once, and again after :meth:`use_map`):
        ``_front``'s, and ``_back``'s before and after the step's ``k`` and ``t``."""
        Mp, J, Jcom, com0, vcom0, RB, t1, R1, t2, R2 = self._pin
        front = (self.par, self.ss, self.es, self.ws, self.bk, self.spans, self.coarse, self.fine, self.dirs, Mp, J,
                 Jcom, com0, vcom0, RB, t1, R1, t2, R2, self.v, self.A, self.G, self.Pm, self.qv, self.mode,
                 self.samples, self.v_idx)  # fmt: skip
        back = (self.par, self.ss, self.es, self.ws, self.bk, self.v, self.v_idx, self.lim, RB, self._base, self.out,
                self.ctrl_v, self.rows)  # fmt: skip
        self._args = (front, back, (self.vcontact, self.prel, self.axes, self.mode))
        return self._args

    def _bind(self, i: int, kernel, args):
        """Kernel ``i``'s entry point for ``args``' types (:func:`lwhr_qp.control.stages.jit.entry`: no
        per-call type dispatch; every step passes this step's own arrays, of the same types)."""
        self._eps[i] = J.entry(kernel, *args)
        return self._eps[i]

    def _wbc_step(self, row) -> None:
        """The whole-body QP on the kernels' task layer (Controller._actuate_wbc; a wheel counts as
        in contact for the QP's rows where its weight is above 0): its clipped torques into ``d.ctrl``
        and its forces, torques, strings and times into the row, over the paper maps' that ``_back`` wrote."""
        ctrl, st, b = self.ctrl, self.st, self.back
        refs = self._wbc_refs
        if refs is None or refs.heading_in_world is not ctrl._heading_in_world:
            refs = self._wbc_refs = self._wbc_references()
        np.greater(self.fw.weights, 0.0, out=refs.contact_active)  # (a view, as the references' other fields)
        # the QP, or on a failed solve the paper maps on the closed form's forces projected into the cones
        tau, grf, res = ctrl._solve_wbc(st, refs, b.grf, b.fp)
        self.ctrl_v[:] = tau
        row[LR.C_GRF : LR.C_GRF + 6] = grf
        row[LR.C_TAU : LR.C_TAU + 8] = tau
        strings = self._wbc_strings.get(res.status)  # one dict per status (the log interns the strings)
        if strings is None or strings["solver"] != res.solver:
            strings = self._wbc_strings[res.status] = {"strategy": "wbc", "solver": res.solver, "status": res.status}
        self.strings = strings
        self.times = (res.build_time_us, res.solve_time_us, res.build_time_us + res.solve_time_us)

    def _wbc_references(self) -> WbcReferences:
        """The whole-body QP's references, made once: views of the back record's shaped wrench and ``f_p``,
        the state's ground heights, the estimate's clearances and the contact states (weight above 0,
        written by :meth:`_wbc_step` each step).  The builder copies them into its references' record, and
        the fallback (project_into_cones, the paper maps) only reads them, all within the step."""
        b = self.back
        return WbcReferences(
            wrench=b.wshaped,  # the friction-aware layer's shaped wrench (else the re-set)
            contact_force_task_in_world=self._fp23,
            contact_active=np.zeros(2, dtype=bool),
            ground_height_m=self.fs.height,
            heading_in_world=self.ctrl._heading_in_world,
            clearance_m=self.fe.clearance,
        )

    def log_measured(self, k: int, grf_meas: np.ndarray, truth) -> None:
        """The row's columns known after ``mj_step``: the measured GRFs (2, 3) and the contact truth."""
        LR.write_measured(self.rows[k], grf_meas.reshape(-1), truth)

    def com_x_phi(self) -> tuple[float, np.ndarray]:
        """The step's CoM x (m) and orientation error (rad), for the loop's termination checks."""
        return float(self.fs.com[0]), self.back.phi

    def _lost_contact_forces(self, code: int) -> None:
        """Both wheels below weight 1 with a QP strategy (:func:`lwhr_qp.control.flight.lost_contact_torques`'s
        distribution): ``w_1 w_2`` times the two-contact solve (the problem ``_front`` built, ``code``),
        ``w_j (1 - w_k)`` times the single-contact one of wheel ``j`` (:meth:`ForceDistributor.solve_single`,
        in Python) into the back record's ``flost``, the forces for (23) into ``ftwo``; the strings are the
        largest weight's solve's (a lesser one's fallback marked)."""
        b, dist = self.back, self.dist
        w1, w2 = (float(x) for x in self.fw.weights)
        both, only = w1 * w2, (w1 * (1.0 - w2), (1.0 - w1) * w2)
        fallbacks_before = dist.fallbacks
        if dist.formulation.torque_limits:  # the single-contact QPs' torque rows (flight.lost_contact_torques)
            dist.set_torque_map(b.tmap.copy(), self.lim)
        f, strings, best = np.zeros(6), _LOST_CONTACT[SC.AIRBORNE], 0.0
        self.times = (0.0, 0.0, 0.0)
        b.has_two[0] = 0.0
        if both > 0.0:
            if code == NEED_QP:
                self._solve_qp()
            else:  # auto: the closed form inside the cones
                self.strings = _CLOSED_FORM
            b.ftwo[:] = b.grf
            b.has_two[0] = 1.0
            f += both * b.ftwo
            strings, best = self.strings, both
        p, n = b.prel.reshape(2, 3), self.fs.normal
        if only[0] > 0.0 or only[1] > 0.0:
            share = closed_form_forces(b.wrench, p[0], p[1])  # eqs. (19)-(21): each wheel's two-contact share
            for j in (0, 1):
                if only[j] > 0.0:
                    lam = one_wheel_wrench(b.wset, share, j)
                    f += only[j] * dist.solve_single(lam, p[0], p[1], n[0], n[1], self.ctrl.mu, j)
                    if only[j] > best:
                        r = dist.last
                        strings, best = {"strategy": r.strategy, "solver": r.solver, "status": r.status}, only[j]
            if b.has_two[0] == 0.0:  # one contact: the grounded wheel's x target from its two-contact share
                b.ftwo[:] = share
                b.has_two[0] = 1.0
        if dist.fallbacks > fallbacks_before and not strings["status"].endswith("(fallback)"):
            strings = dict(strings, status=f"{strings['status']} (fallback)")
        b.flost[:] = f
        self.strings = strings

    def _solve_qp(self) -> None:
        """The native (or qpsolvers) call on the problem ``_front`` built, and the answer
        (:func:`lwhr_qp.control.stages.distribution.qp_answer`)."""
        t0 = time.perf_counter()
        x, status, found = None, "exception", False
        try:
            x, status, _, found = solve_with(self._workspace, self._solver, self.problem)
        except Exception:  # noqa: BLE001 - answered by the fallback, as ForceDistributor._qp does
            x = None
        t1 = time.perf_counter()
        if self.beq.size:  # free_fx: x = [f; lambda], and its equalities
            xa = _NAN12 if x is None else np.asarray(x, dtype=float)
            ok = SC.answer_with_equalities(self.bk, self.G, self.h, self.A, self.beq, xa, bool(found), self.dirs)
        else:
            xa = _NAN6 if x is None else np.ascontiguousarray(x, dtype=float)
            a = (self.bk, self.G, self.h, xa, bool(found), self.dirs)
            ok = (self._eps[1] or self._bind(1, SC.answer, a))(*a)
        if not ok:
            self.dist.fallbacks += 1
            if not found and status in ("solved", "exception"):
                status = "failed"
            status = f"{status} (fallback)"
        strings = self._qp_strings.get(status)  # one dict per status (the log interns the strings)
        if strings is None:
            strings = self._qp_strings[status] = {"strategy": "qp", "solver": self._solver, "status": status}
        self.strings = strings
        solve = (t1 - t0) * 1e6
        self.times = (0.0, solve, solve)


_NAN6, _NAN12 = np.full(6, np.nan), np.full(12, np.nan)
_NO_TIMES = (0.0, 0.0, 0.0)  # a step without a solver call: its (build, solve, total) times


_CLOSED_FORM = {"strategy": "closed-form", "solver": None, "status": "closed-form"}
_LOST_CONTACT = {  # stages.compose.actuate_lost_contact's modes: the strings of flight.lost_contact_torques
    SC.AIRBORNE: {"strategy": "none", "solver": None, "status": "airborne"},
    SC.TWO_CONTACT: _CLOSED_FORM,
    SC.SINGLE_1: {"strategy": "closed-form", "solver": None, "status": "single contact (wheel 1)"},
    SC.SINGLE_2: {"strategy": "closed-form", "solver": None, "status": "single contact (wheel 2)"},
}
