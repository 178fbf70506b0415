"""`make bench`: per-call medians of the hot paths (contact map, force distribution, controller step)."""

import warnings

from lwhr_qp import benchmarks

if __name__ == "__main__":
    warnings.simplefilter("ignore")
    benchmarks.print_table("contact map (per call)", benchmarks.contact_map_benchmarks())
    for facets in (4, 6):
        benchmarks.print_table(
            f"force QP, 6 variables, {2 * facets + 4} inequalities (per solve)",
            benchmarks.distribution_benchmarks(facets),
        )
    print("\nfree_fx (7 equality rows of rank 6): success rate per solver over 200 random cases")
    for name, rate in benchmarks.free_fx_coping().items():
        print(f"  {name:<16} {rate:6.1%}")
    rows = benchmarks.controller_benchmarks()
    print("\ncontroller step on the paper course (state -> torques), and the whole simulation (median of 3 runs)")
    print(f"{'strategy':<24} {'median us':>10} {'p90 us':>10} {'x real time':>12} {'(range)':>14} {'completed':>10}")
    for name, r in rows.items():
        lo, hi = r["real_time_factor_range"]
        rng = f"{lo:.1f}-{hi:.1f}"
        print(
            f"{name:<24} {r['median_us']:>10.1f} {r['p90_us']:>10.1f} {r['real_time_factor']:>12.2f} {rng:>14} "
            f"{r['completed']!s:>10}"
        )
