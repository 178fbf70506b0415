"""The whole-body QP family as a ``qpbenchmark`` test set: ``qpbenchmark lwhr_wbc.py run``."""

from lwhr_qp.studies.qpbenchmark_sets import RecordedTestSet


class LwhrWbc(RecordedTestSet):
    family = "wbc"
