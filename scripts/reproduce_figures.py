"""Regenerate docs/figures: the paper course with the printed, minimal, tuned and hand-tuned gains (evidence for
docs/REPRODUCTION.md), and Fig. 7 / Fig. 8 of the default run."""

import json
from pathlib import Path

from lwhr_qp.plots import fig_contacts, fig_grfs, fig_orientation
from lwhr_qp.sim import RunConfig, simulate
from lwhr_qp.terrain import load_course


def _paper_loop(course, **kw) -> RunConfig:
    """The paper's two-contact loop (flight handling off): the loop the documented numbers are of."""
    return RunConfig(course, flight_handling=False, **kw)


DOCS = Path(__file__).resolve().parent.parent / "docs"

if __name__ == "__main__":
    figs = DOCS / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    course = load_course("paper")
    runs, summary = {}, {}
    for gains in ("paper", "minimal", "tuned", "hand-tuned"):
        for strategy, solver in (("closed-form", None), ("qp", "proxqp")):
            r = simulate(_paper_loop(course, strategy=strategy, solver=solver, gains=gains, duration_s=10.0))
            key = f"{gains} gains, {strategy}"
            runs[key] = r
            m = r.metrics
            summary[key] = {k: m[k] for k in ("completed", "fell", "sim_time_s", "distance_m", "avg_com_speed_mps",
                                              "max_abs_orientation_error_deg", "rms_orientation_error_deg",
                                              "com_height_range_m", "max_friction_ratio", "max_slip_speed_mps",
                                              "grf_tracking_rmse_n", "panel_recovery_s", "events")}  # fmt: skip
            print(f"{key:<32} completed={m['completed']} v={m['avg_com_speed_mps']:.2f} {m['events']}")
    cf = {k.split(" gains")[0] + " gains": r.log for k, r in runs.items() if k.endswith("closed-form")}
    fig_orientation(
        cf, figs / "orientation_by_gains.png", course, "Orientation errors, closed form: printed vs changed gains"
    )
    fig_contacts({"tuned": runs["tuned gains, closed-form"].log}, figs / "fig8_tuned_closed_form.png", course)
    fig_orientation({"tuned": runs["tuned gains, closed-form"].log}, figs / "fig7_tuned_closed_form.png", course)
    fig_contacts({"paper gains": runs["paper gains, closed-form"].log}, figs / "fig8_paper_gains.png", course,
                 "Fig. 8 with the printed gains (eq. 33): the run falls after panel 1")  # fmt: skip
    both = {"closed form": runs["tuned gains, closed-form"].log, "QP (proxqp)": runs["tuned gains, qp"].log}
    fig_orientation(both, figs / "orientation_closed_form_vs_qp.png", course, "Closed form vs QP, tuned gains")
    fig_grfs(both, figs / "grfs_closed_form_vs_qp.png", course, "Commanded GRFs, closed form vs QP")
    (DOCS / "paper_course_results.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    print(f"wrote {figs} and {DOCS / 'paper_course_results.json'}")
