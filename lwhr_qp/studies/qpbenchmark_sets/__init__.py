"""``qpbenchmark`` test sets over the problems `lwhr-qp timing` recorded (docs/QPBENCHMARK.md).

Importing this package needs ``qpbenchmark`` (the ``qpbenchmark`` extra).  Each family has a
file of its own here, named as ``qpbenchmark``'s command line wants (the file ``lwhr_wbc.py``
holds the class ``LwhrWbc``), so that

    LWHR_QP_PROBLEMS=runs/timing qpbenchmark lwhr_qp/studies/qpbenchmark_sets/lwhr_wbc.py \\
        --results-path runs/qpb/lwhr_wbc.csv run --author me

runs it; ``lwhr-qp qpbenchmark`` does the same for both families without the variable.
"""

from __future__ import annotations

from collections.abc import Iterator

import qpbenchmark

from ..qpbench import family, named_problems, problems_root


class RecordedTestSet(qpbenchmark.TestSet):
    """The recorded problems of one family (``family``: a key of ``lwhr_qp.studies.qpbench.FAMILIES``).

    Tolerances and solver settings are qpbenchmark's own four (``TestSet.define_tolerances``
    and ``define_solver_settings``, unchanged), as in its model-predictive-control test set.
    """

    family: str = ""

    def __init__(self, root=None):
        self.root = problems_root(root)
        family(self.family)  # an unknown family fails here, before qpbenchmark looks at the problems
        super().__init__()

    @property
    def description(self) -> str:
        return family(self.family).description

    @property
    def title(self) -> str:
        return family(self.family).title

    @property
    def sparse_only(self) -> bool:
        return False  # small dense problems: every installed solver, dense or sparse

    def __iter__(self) -> Iterator[qpbenchmark.Problem]:
        for name, prob in named_problems(self.root, self.family):
            yield qpbenchmark.Problem.from_qpsolvers(prob, name)


def make_test_set(name: str, root=None) -> RecordedTestSet:
    """The test set of family ``name`` over the problems under ``root`` (or ``$LWHR_QP_PROBLEMS``)."""
    from .lwhr_force_qp import LwhrForceQp
    from .lwhr_wbc import LwhrWbc

    classes = {cls.family: cls for cls in (LwhrForceQp, LwhrWbc)}
    family(name)
    return classes[name](root)
