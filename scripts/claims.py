"""Runs behind three statements of docs/REPRODUCTION.md; prints one line per run.

    python scripts/claims.py long-course       # the paper course's panels on a 20 m course
    python scripts/claims.py mass-scaled-a     # Sec. IV-B's "- a" scaled by the mass, printed gains, standing
    python scripts/claims.py facet-alignment   # QP pyramid with facets (not a vertex) on the rolling direction
    python scripts/claims.py tracking          # settle_time_s, window speed, fGx and contact tracking: 12, 20, 25 m
    python scripts/claims.py uphill            # slope.toml with the tuned and stiff-height gains; stiff-height's roll
    python scripts/claims.py singular          # singular_margins on the paper course, every strategy
    python scripts/claims.py actuation         # "fully actuated by 6 forces + 2 positions": rank of the torque maps
    python scripts/claims.py realized-friction # default loop, mu = 1: commanded vs MuJoCo's friction ratio
    python scripts/claims.py                   # all of them (a few minutes on 2 cores)
"""

from __future__ import annotations

import math
import sys
from dataclasses import replace

from lwhr_qp import params as P
from lwhr_qp.sim import RunConfig, simulate
from lwhr_qp.terrain import load_course


def _paper_loop(course, **kw) -> RunConfig:
    """The paper's two-contact loop (flight handling off): the loop the documented numbers are of."""
    return RunConfig(course, flight_handling=False, **kw)


def _line(label: str, m: dict) -> str:
    peak = m["max_abs_orientation_error_deg"]
    outcome = "completed" if m["completed"] else ("fell" if m["fell"] else "time limit")
    return (f"{label:<48} {outcome:<10} t = {m['sim_time_s']:6.3f} s  x = {m['distance_m']:6.2f} m  "
            f"v = {m['avg_com_speed_mps']:.2f} m/s  peak roll/pitch/yaw {peak['roll']:.1f}/{peak['pitch']:.1f}/"
            f"{peak['yaw']:.1f} deg")  # fmt: skip


def long_course() -> None:
    """The paper course's three panels, with the finish moved from 12 m to 20 m (tuned gains)."""
    course = replace(load_course("paper"), length=20.0, name="paper-20m")
    for strategy, solver in (("closed-form", None), ("qp", "proxqp")):
        m = simulate(_paper_loop(course, strategy=strategy, solver=solver, duration_s=15.0)).metrics
        print(_line(f"20 m course, tuned, {strategy}", m), flush=True)


def mass_scaled_a() -> None:
    """Printed gains, standing on flat ground: the "- a" term as printed (1 N s^2/m) and scaled by the mass."""
    mass = 24.000002  # kg, models/lwhr/README.md
    for label, k in (("-a as printed (1 N s^2/m)", 1.0), (f"-m a (m = {mass:.1f} kg)", mass)):
        gains = replace(P.PAPER_GAINS, accel_feedback=k)
        m = simulate(_paper_loop(load_course("flat"), gains=gains, speed_mps=0.0, duration_s=5.0)).metrics
        print(_line(f"standing, printed gains, {label}", m), flush=True)
    for label, k in (("-a as printed", 1.0), ("-m a", mass)):
        gains = replace(P.PAPER_GAINS, accel_feedback=k)
        m = simulate(_paper_loop(load_course("paper"), gains=gains, duration_s=10.0)).metrics
        print(_line(f"paper course, printed gains, {label}", m), flush=True)


def facet_alignment(mu: float = 0.5) -> None:
    """The shipped pyramid (a vertex on the rolling direction t) against one rotated by pi/N (a facet on t)."""
    import lwhr_qp.distribution as dist
    import lwhr_qp.distribution.qp as qp

    shipped = qp._facet_dirs

    def facets_on_t(facets: int) -> tuple[tuple[float, float], ...]:
        return tuple((math.cos(2 * k * math.pi / facets), math.sin(2 * k * math.pi / facets)) for k in range(facets))

    course = load_course("paper")
    m = simulate(_paper_loop(course, strategy="closed-form", friction=mu, duration_s=10.0)).metrics
    print(_line(f"mu = {mu}, closed form", m), flush=True)
    for label, dirs in (("vertex on t (shipped)", shipped), ("facet on t", facets_on_t)):
        qp._facet_dirs = dist._facet_dirs = dirs
        try:
            m = simulate(_paper_loop(course, strategy="qp", solver="proxqp", friction=mu, duration_s=10.0)).metrics
        finally:
            qp._facet_dirs = dist._facet_dirs = shipped
        print(_line(f"mu = {mu}, QP, {label}", m) + f"  max friction ratio {m['max_friction_ratio']:.3f}", flush=True)
    n = 4
    print(f"forward force available along t with {n} facets: vertex on t {mu:.2f} f_n, facet on t "
          f"{mu * math.cos(math.pi / n):.3f} f_n (= mu cos(pi/N))")  # fmt: skip


def tracking() -> None:
    """Fig. 7 and Fig. 8 metrics (``lwhr_qp/claim_metrics.py``) on the paper course and on 20 and 25 m copies."""
    for length in (12.0, 20.0, 25.0):
        course = replace(load_course("paper"), length=length, name=f"paper-{length:g}m")
        for strategy, solver in (("closed-form", None), ("qp", "proxqp")):
            r = simulate(_paper_loop(course, strategy=strategy, solver=solver, duration_s=15.0))
            m = r.metrics
            v_end = float(r.log["com_vx_mps"][m["settle_run"]["steps_to_finish"] - 1])  # at the finish
            settle = {k: (None if v is None else round(v, 3)) for k, v in m["settle_time_s"].items()}
            f, c = m["fGx_tracking_rmse_n"], m["contact_x_error_rms_m"]
            run = m["settle_run"]
            print(f"{length:g} m, {strategy}: v = {m['avg_com_speed_mps']:.2f} m/s (at the finish {v_end:.2f} m/s, "
                  f"v_d = 5), over x = 0-10 m "
                  f"{m['avg_com_speed_window_mps']:.3f} m/s; settle_time_s {settle} (run ended "
                  f"{run['past_finish_s']:.3f} s after the finish: {run['ended']}); "
                  f"fGx RMS command {f['command']['all']:.1f} N (panels {f['command']['on_panels']:.1f}, "
                  f"away {f['command']['off_panels']:.1f}), measured {f['measured']['all']:.1f} N (panels "
                  f"{f['measured']['on_panels']:.1f}, away {f['measured']['off_panels']:.1f}); contact x RMS "
                  f"{100 * c['all']:.1f} cm (panels {100 * c['on_panels']:.1f}, away {100 * c['off_panels']:.1f})",
                  flush=True)  # fmt: skip


def singular() -> None:
    """``singular_margins`` (``lwhr_qp/singular.py``) on the paper course, every strategy."""
    from lwhr_qp.singular import SINGULAR_SETS

    rows = {}
    for strategy, solver in (("closed-form", None), ("qp", "proxqp"), ("auto", "proxqp"), ("wbc", None)):
        rows[strategy] = simulate(_paper_loop(load_course("paper"), strategy=strategy, solver=solver)).metrics
    for k in SINGULAR_SETS:
        mins = ", ".join(f"{s} {m['singular_margins'][k]['min']:.4g} (t = {m['singular_margins'][k]['t_s']:.3f} s; "
                         f"both wheels down {m['singular_margins'][k]['min_in_contact']:.4g})"
                         for s, m in rows.items())  # fmt: skip
        print(f"{k:<26} threshold {SINGULAR_SETS[k][2]:g}: {mins}", flush=True)


def actuation(samples: int = 200) -> None:
    """Sec. IV-A, "fully actuated by regulating the 6 contact forces and the 2 relative positions":
    the 8 joint torques against [eq. (22)'s map of the 6 GRFs | eq. (27)'s map of f_p1,x, f_p2,x],
    an 8 x 8 matrix, at the home posture and at random leg configurations (flat ground)."""
    import numpy as np

    from lwhr_qp.model import LwhrModel

    robot = LwhrModel()
    rng = np.random.default_rng(0)
    cols = robot.v_index - 6  # Pinocchio's joint columns in actuator order

    def leg():
        return [rng.uniform(-0.2, 0.2), rng.uniform(0.2, 0.8), rng.uniform(-1.4, -0.5), rng.uniform(-3.0, 3.0)]

    ranks, ratios = [], []
    for k in range(samples + 1):
        legs = list(P.HOME_LEG_Q) * 2 if k == 0 else leg() + leg()
        q, v = robot.mj_to_pin(np.array([0.0, 0.0, 1.2, 1.0, 0.0, 0.0, 0.0] + legs), np.zeros(14))
        st = robot.state(q, v, (0.0, 0.0))
        T = np.hstack([-(st.J_contact_material[i][:, 6:] - st.J_com[:, 6:])[:, cols].T for i in range(2)])  # (22)
        J, M = st.J_contact_geometric.reshape(6, -1), st.M
        J_Cg = J[:, 6:] - J[:, :6] @ np.linalg.solve(M[:6, :6], M[:6, 6:])  # (26)
        A = np.hstack([T, J_Cg.T[cols][:, [0, 3]]])  # (27), the x rows of f_p
        sv = np.linalg.svd(A, compute_uv=False)
        ranks.append(int(np.linalg.matrix_rank(A)))
        ratios.append(float(sv[-1] / sv[0]))
    print(f"[(22) GRF map | (27) x-position map], 8 x 8: rank {min(ranks)}-{max(ranks)} over home and {samples} "
          f"random configurations; sigma_8/sigma_1 at home {ratios[0]:.4f}, smallest {min(ratios):.4f}", flush=True)


def uphill() -> None:
    """slope.toml with the default and the stiff-height gains; stiff-height on the paper course."""
    slope = load_course("slope")
    for gains in ("tuned", "stiff-height"):
        r = simulate(_paper_loop(slope, gains=gains, duration_s=10.0))
        print(_line(f"slope.toml, {gains}, closed-form", r.metrics) + f"  {r.metrics['events'][-1]}", flush=True)
    for strategy, solver in (("closed-form", None), ("qp", "proxqp")):
        m = simulate(_paper_loop(load_course("paper"), gains="stiff-height", strategy=strategy, solver=solver)).metrics
        print(_line(f"paper course, stiff-height, {strategy}", m), flush=True)


def realized_friction() -> None:
    """The paper course on the default loop (flight handling on), mu = 1: the friction ratio of the
    commanded GRFs (``max_friction_ratio``) against that of MuJoCo's measured ones, the slip, and on the
    steps whose command leaves the cone the measured normal and tangential force; ``tuned`` and
    ``hand-tuned``, closed form and auto (which hands the closed form's cone-violating steps to the QP)."""
    import numpy as np

    from lwhr_qp.friction import normal_tangential

    course = load_course("paper")

    def ratios(log, kind: str):  # per wheel (f_n, f_t): lwhr_qp.friction, the metrics' own computation
        return [normal_tangential(log, kind, w) for w in (1, 2)]

    for gains in ("tuned", "hand-tuned"):
        for strategy, solver in (("closed-form", None), ("auto", "proxqp")):
            r = simulate(RunConfig(course, strategy=strategy, solver=solver, gains=gains))
            m, log = r.metrics, r.log
            upto = m["settle_run"]["steps_to_finish"]
            log = {k: np.asarray(v)[:upto] for k, v in log.items()}
            cmd, meas = ratios(log, "cmd"), ratios(log, "meas")
            line = (f"{gains:<10} {strategy:<11} commanded max ratio {m['max_friction_ratio_commanded']:.3f} "
                    f"(realized {m['max_friction_ratio_realized']:.3f}, tension steps {m['tension_steps']}); "
                    f"max slip {m['max_slip_speed_mps']:.3f} m/s")  # fmt: skip
            for w in (0, 1):
                fn_c, ft_c = cmd[w]
                fn_m, ft_m = meas[w]
                loaded = fn_m > 1.0  # the slip's "carries load"
                r_m = np.where(loaded, ft_m / np.maximum(fn_m, 1e-9), 0.0) / course.friction
                out = (fn_c > 1e-6) & (ft_c > course.friction * fn_c)
                k = int(np.argmax(r_m))
                line += (f"; wheel {w + 1}: realized max ratio {r_m[k]:.3f} (f_n > 1 N; t = {log['t_s'][k]:.3f} s, "
                         f"measured f_n {fn_m[k]:.1f} N), {int(out.sum())} steps out")  # fmt: skip
                if out.any():
                    slip = log[f"slip_{w + 1}_mps"][out]
                    line += (f" (commanded f_n {fn_c[out].min():.2f}-{fn_c[out].max():.2f} N, f_t "
                             f"{ft_c[out].min():.1f}-{ft_c[out].max():.1f} N; measured f_n {fn_m[out].min():.1f}-"
                             f"{fn_m[out].max():.1f} N, f_t {ft_m[out].min():.1f}-{ft_m[out].max():.1f} N, realized "
                             f"ratio <= {r_m[out].max():.3f}; slip <= {slip.max():.3f} m/s)")  # fmt: skip
            if strategy == "auto":
                qp = log["strategy"] == "qp"
                line += f"; QP-answered steps {int(qp.sum())}"
            print(line, flush=True)


CLAIMS = {
    "long-course": long_course,
    "mass-scaled-a": mass_scaled_a,
    "facet-alignment": facet_alignment,
    "tracking": tracking,
    "uphill": uphill,
    "singular": singular,
    "actuation": actuation,
    "realized-friction": realized_friction,
}

if __name__ == "__main__":
    names = sys.argv[1:] or list(CLAIMS)
    bad = [n for n in names if n not in CLAIMS]
    if bad:
        sys.exit(f"unknown claim(s) {bad}; choose from: {', '.join(CLAIMS)}")
    for n in names:
        CLAIMS[n]()
