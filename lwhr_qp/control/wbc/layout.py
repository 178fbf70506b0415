"""The whole-body QP's named row layout and its record workspaces (docs/WBC.md).

The problem over ``x = [v_dot (14); f1 (3); f2 (3)]`` is stacked from named blocks, listed
once each beside their functions: :data:`lwhr_qp.control.wbc.constraints.INEQUALITY_BLOCKS` and
``EQUALITY_BLOCKS`` (the constraint matrix ``C = [G; A]``, inequalities first, as DAQP takes
it) and :data:`lwhr_qp.control.wbc.costs.TASK_BLOCKS` (the least-squares rows).  A
:class:`RowLayout` gives each block its first row, once per active-contact pattern, in a record
whose fields are the blocks' names, so that a row function writes at ``L.cone[i]`` or
``L.posture`` and inserting a block changes one list.  The shapes do not change with the
pattern (a wheel's block holds its rolling or its ``f_i = 0`` rows, its cone or inert rows):
the native solver workspaces keep one shape.

The inputs of the row functions are record workspaces of fixed fields: :data:`TERMS` (the
rigid-body terms of one state), :data:`REFS` (one step's task references) and :data:`PARAMS`
(the formulation, the robot's limits and joints, set once).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np

from .formulation import WbcFormulation

NV = 14  # Pinocchio's generalized velocity
NQ = 17  # the wheels are continuous joints (cos, sin)
NX = NV + 6
MAX_JOINTS = 6  # the posture's and the joint limits' joints: roll, pitch and knee of both legs

TERMS = np.dtype([
    ("M", "f8", (NV, NV)), ("h", "f8", (NV,)),
    ("Jm", "f8", (2, 3, NV)),  # the material points at the contacts
    ("J_centre", "f8", (2, 3, NV)), ("J_com", "f8", (3, NV)),
    ("drift_material", "f8", (2, 3)), ("drift_centre", "f8", (2, 3)), ("drift_com", "f8", (3,)),
    ("rolling", "f8", (2, 3)),  # -w x g_dot: the material point's acceleration when rolling
    ("w", "f8", (2, 3)), ("centre_velocity", "f8", (2, 3)),
    ("com", "f8", (3,)), ("com_velocity", "f8", (3,)), ("R_B", "f8", (3, 3)),
    ("q", "f8", (NQ,)), ("v", "f8", (NV,)),
    ("points", "f8", (2, 3)), ("centres", "f8", (2, 3)), ("normals", "f8", (2, 3)),
    ("frames", "f8", (2, 3, 3)),  # per wheel the rows t, s, n (distribution.qp's terrain frames)
])  # fmt: skip

REFS = np.dtype([
    ("wrench", "f8", (6,)),  # the re-set wrench (18)
    ("fp", "f8", (2, 3)),  # the position task (32) per wheel
    ("ground", "f8", (2,)), ("heading", "f8", (3,)), ("clearance", "f8", (2,)),
    ("takeoff", "f8", (2,)),  # an airborne wheel's fore-aft place at takeoff; NaN: not held
    ("apothem", "f8"),  # the facets' offset at this step's mu (distribution.qp.pyramid_apothem)
    ("share", "f8", (6,)),  # the closed form's (19)-(21) forces: the one-wheel cap's share
])  # fmt: skip

# the formulation's numbers (every float field of WbcFormulation), by the same names
FORMULATION_FIELDS = tuple(f.name for f in fields(WbcFormulation) if type(getattr(WbcFormulation(), f.name)) is float)
PARAMS = np.dtype(
    [(name, "f8") for name in FORMULATION_FIELDS]
    + [
        ("inertia", "f8", (3,)),  # the centroidal inertia's diagonal at home (eqs. 30-31)
        ("tau_limit", "f8", (NV - 6,)),  # Pinocchio's joint order
        ("radius", "f8"),  # the robot's wheel radius R
        ("n_post", "i8"), ("post_iv", "i8", (MAX_JOINTS,)), ("post_iq", "i8", (MAX_JOINTS,)),
        ("post_home", "f8", (MAX_JOINTS,)), ("post_leg", "i8", (MAX_JOINTS,)),
        ("post_roll", "i8", (MAX_JOINTS,)),  # 1: a hip roll
        ("n_lim", "i8"), ("lim_iv", "i8", (MAX_JOINTS,)), ("lim_iq", "i8", (MAX_JOINTS,)),
        ("lim_lo", "f8", (MAX_JOINTS,)), ("lim_hi", "f8", (MAX_JOINTS,)),
    ]
)  # fmt: skip


def workspace(dtype: np.dtype) -> np.recarray:
    """One zeroed record of ``dtype``, as a length-1 recarray (``ws[0]`` is the record, in numba and Python)."""
    return np.zeros(1, dtype=dtype).view(np.recarray)


def records(ws: np.recarray, compiled: bool) -> np.ndarray:
    """The record workspace ``ws`` as the row functions take it: a recarray for Python (``ws[0].name``),
    a plain array for numba (the same type; a recarray costs numba about 5 us a call to type)."""
    return ws.view(np.ndarray) if compiled else ws


class Sizes(NamedTuple):
    """What a block's row count depends on."""

    facets: int
    n_tau: int  # 8 with torque limits, else 0
    n_lim: int  # 2 per limited joint
    n_post: int


@dataclass(frozen=True)
class Block:
    """A named block of rows: ``rows(sizes)`` each (per wheel when ``per_wheel``), labelled by ``label``."""

    name: str
    rows: Callable[[Sizes], int]
    per_wheel: bool = False
    # (wheel, active, capped, sizes) -> one label per row; None: the block's name
    label: Callable | None = None


def _offsets(blocks, sizes: Sizes, start: int = 0) -> tuple[dict, int]:
    out, o = {}, start
    for b in blocks:
        n = b.rows(sizes)
        if b.per_wheel:
            out[b.name] = (o, o + n)
            o += 2 * n
        else:
            out[b.name] = o
            o += n
    return out, o


class RowLayout:
    """The blocks' first rows (a record, ``record[0].<name>``) and the rows' labels, for one contact pattern."""

    def __init__(self, sizes: Sizes, active: tuple[bool, bool], capped: bool):
        from .constraints import EQUALITY_BLOCKS, INEQUALITY_BLOCKS
        from .costs import TASK_BLOCKS

        blocks = INEQUALITY_BLOCKS + EQUALITY_BLOCKS + TASK_BLOCKS
        ineq, self.n_in = _offsets(INEQUALITY_BLOCKS, sizes)
        eq, n_c = _offsets(EQUALITY_BLOCKS, sizes, self.n_in)
        self.n_eq = n_c - self.n_in
        task, self.n_task = _offsets(TASK_BLOCKS, sizes)
        offsets = {**ineq, **eq, **task}
        if len(offsets) != len(blocks):
            raise ValueError("two whole-body QP blocks share a name")
        fields = [(b.name, "i8", (2,)) if b.per_wheel else (b.name, "i8") for b in blocks]
        self.record = workspace(np.dtype(fields + [("active", "i8", (2,)), ("capped", "i8")]))
        L = self.record[0]
        for name, o in offsets.items():
            setattr(L, name, o)
        L.active[:] = active
        L.capped = int(capped)
        self.offsets = offsets
        self.as_records = {c: records(self.record, c) for c in (False, True)}  # Python's, numba's
        self.labels = self._labels(EQUALITY_BLOCKS, sizes, active, capped)
        self.labels += self._labels(INEQUALITY_BLOCKS, sizes, active, capped)

    @staticmethod
    def _labels(blocks, sizes, active, capped) -> list[str]:
        out = []
        for b in blocks:
            for i in range(2) if b.per_wheel else (None,):
                n = b.rows(sizes)
                out += b.label(i, active, capped, sizes) if b.label is not None else [b.name] * n
        return out
