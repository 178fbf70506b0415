"""`make bench`: per-call medians of the hot paths (contact map, force distribution, controller step)."""

from lwhr_qp import benchmarks

if __name__ == "__main__":
    benchmarks.print_table("contact map (per call)", benchmarks.contact_map_benchmarks())
