"""Rewrite the marked numbers of the docs (REPRODUCTION.md, PERFORMANCE.md, WBC.md, TASK_LAYER.md) from docs/results.

    python scripts/fill_docs.py [RESULTS_DIR]

Run after ``make reproduce`` (``lwhr-qp reproduce --out docs``); ``tests/test_reproduce.py`` checks the
result. The marker convention is in ``lwhr_qp/studies/reproduce.py``.
"""

import sys
from pathlib import Path

from lwhr_qp.studies.reproduce import DOC_FILES, fill_quoted, load_results

DOCS = Path(__file__).resolve().parent.parent / "docs"

if __name__ == "__main__":
    results = load_results(Path(sys.argv[1]) if len(sys.argv) > 1 else DOCS / "results")
    for name in DOC_FILES:
        missing = fill_quoted(DOCS / name, results)
        for key in missing:
            print(f"{name}: no result for {key}", file=sys.stderr)
    print(f"filled {', '.join(DOC_FILES)} from {len(results)} result files")
