"""The force-distribution family as a ``qpbenchmark`` test set: ``qpbenchmark lwhr_force_qp.py run``."""

from lwhr_qp.studies.qpbenchmark_sets import RecordedTestSet


class LwhrForceQp(RecordedTestSet):
    family = "force"
