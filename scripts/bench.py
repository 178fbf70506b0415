"""`make bench`, second part: per-call medians of the hot paths (contact map, force distribution).

The closed loop per strategy is `lwhr-qp bench` (bench.json), which `make bench` runs first.
"""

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
