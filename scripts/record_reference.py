"""Re-record tests/data/paper_reference.json: the paper course per strategy, timing fields aside.

Run it after a change that legitimately changes the closed loop (the control law, the
model, the course), and commit the new file with the reason.  Pure speed work must not
need it: ``tests/test_reference.py`` checks that the loop still reproduces the file.
"""

import warnings
from pathlib import Path

from lwhr_qp.reference import REFERENCE_PATH, record_all

if __name__ == "__main__":
    warnings.simplefilter("ignore")
    doc = record_all(REFERENCE_PATH)
    for label, run in doc["runs"].items():
        m = run["metrics"]
        print(f"{label:<20} steps {run['n_steps']:>6}  completed {m['completed']}  fallbacks {m['fallbacks']}")
    print(f"wrote {Path(REFERENCE_PATH).relative_to(Path(__file__).resolve().parent.parent)}")
