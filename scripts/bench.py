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
