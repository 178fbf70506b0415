"""The whole-body QP actuation layer (strategy ``wbc``): see docs/WBC.md.

``terms.py`` reads the rigid-body terms from Pinocchio, ``build.py`` names the variables
``x = [v_dot; f1; f2]`` and the task references, ``constraints.py`` and ``costs.py`` write one
block of rows each at the rows ``layout.py`` names, ``inplace.py`` assembles them (stages: compiled,
or as Python, :mod:`lwhr_qp.control.stages.jit`), ``solve.py`` solves them (qpsolvers or a native
workspace) and returns torques.
"""

from .build import LAYOUT, Layout, TaskReferences
from .formulation import WbcFormulation, load_wbc_formulation, wbc_formulation_from_dict
from .solve import WbcResult, WholeBodyQP
from .terms import ContactRecord, DynamicsTerms, dynamics_terms

__all__ = [
    "LAYOUT",
    "ContactRecord",
    "DynamicsTerms",
    "Layout",
    "TaskReferences",
    "WbcFormulation",
    "WbcResult",
    "WholeBodyQP",
    "dynamics_terms",
    "load_wbc_formulation",
    "wbc_formulation_from_dict",
]
