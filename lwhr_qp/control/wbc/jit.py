"""The whole-body QP's row functions, run as Python (the reference) or compiled by numba.

Each block of the problem (:mod:`.constraints`, :mod:`.costs`) is one plain function over
numpy arrays and record workspaces (:mod:`.layout`), marked with :func:`kernel`.  The module's
names stay the Python functions; :func:`load` compiles copies of them, bound to copies of their
modules' globals in which every kernel is its compiled twin, so numba's functions call numba's
functions and the Python ones keep calling Python ones.  :func:`current` is what
:class:`lwhr_qp.control.wbc.inplace.InPlaceBuilder` calls: the compiled functions where numba
is installed (loaded on the first build), the Python ones otherwise.  Both do the same
floating-point operations in the same order, so they give the same problem bit for bit
(``tests/test_wbc.py``); :func:`python` runs the reference explicitly.

numba is imported on the first :func:`load` only; the compiled code is cached on disk beside
these files (``cache=True``).  numba checks a cached function against its own file only, and a
cached function holds the machine code of the functions it calls: a composition cached in one
file kept a block's old code after the block's file changed.  :func:`load` therefore drops the
row modules' cache files whenever the sources of any of them changed (:func:`_drop_stale_cache`).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.util
import sys
import types
from pathlib import Path
from types import SimpleNamespace

import numpy as np

_KERNELS: list = []  # the Python functions, in the order they were defined
_compiled: SimpleNamespace | None = None
_python: SimpleNamespace | None = None


def kernel(f):
    """Mark ``f`` as a row function: a Python function that numba can compile (:func:`load`)."""
    _KERNELS.append(f)
    return f


def python() -> SimpleNamespace:
    """Every row function as Python, by name (the reference)."""
    global _python
    if _python is None or len(vars(_python)) != len(_KERNELS) + 1:  # a row module imported since
        _python = SimpleNamespace(compiled=False, **{f.__name__: f for f in _KERNELS})
    return _python


def load() -> SimpleNamespace:
    """Every row function compiled (``numba.njit(cache=True)``), by name; compiled or loaded once per process."""
    global _compiled
    if _compiled is None:
        from numba import njit

        from ..stages import jit as stages
        from ..stages.jit import tolerant_cache  # a corrupt cache file: a warning and a fresh compile

        if not stages.ensure():  # the rows call stages (the cone rows): their globals must be dispatchers
            raise RuntimeError(
                "the whole-body QP's rows compile only with the stages compiled (numba, outside uncompiled())"
            )
        _drop_stale_cache(sorted({f.__module__ for f in _KERNELS}))
        spaces = {}  # module name -> a copy of its globals, where the compiled functions live
        for f in _KERNELS:
            spaces.setdefault(f.__module__, dict(sys.modules[f.__module__].__dict__))
        twins = {}
        for f in _KERNELS:
            g = spaces[f.__module__]
            twin = types.FunctionType(f.__code__, g, f.__name__, f.__defaults__, f.__closure__)
            twin.__qualname__ = f.__qualname__
            twins[f] = tolerant_cache(njit(cache=True)(twin))
        for g in spaces.values():  # a kernel imported from another row module: its twin too
            for name, value in list(g.items()):
                if isinstance(value, types.FunctionType) and value in twins:
                    g[name] = twins[value]
        _compiled = SimpleNamespace(compiled=True, **{f.__name__: twins[f] for f in _KERNELS})
    return _compiled


def records(ws: np.recarray, compiled: bool) -> np.ndarray:
    """The record workspace ``ws`` as the functions take it: a recarray for Python (``ws[0].name``),
    a plain array for numba (the same type; a recarray costs numba about 5 us a call to type)."""
    return ws.view(np.ndarray) if compiled else ws


def _drop_stale_cache(modules: list[str]) -> None:
    """Remove numba's cache files of ``modules`` unless their sources are the ones the cache was made from.

    The sources' digest (with the stages' stamp: the rows call stages) is kept beside the cache files
    (``__pycache__/wbc_rows.sha256``); a cache elsewhere (``NUMBA_CACHE_DIR``, or numba's user-wide
    one for a read-only install) is left alone."""
    from ..stages.jit import _source_stamp  # the stages the rows call: their code is in the rows' cache

    files = [Path(sys.modules[m].__file__) for m in modules]
    digest = hashlib.sha256(b"".join(f.read_bytes() for f in files) + _source_stamp().encode()).hexdigest()
    cache = files[0].parent / "__pycache__"
    stamp = cache / "wbc_rows.sha256"
    with contextlib.suppress(OSError):
        if stamp.read_text() == digest:
            return
    with contextlib.suppress(OSError):
        for f in files:
            for old in [*cache.glob(f"{f.stem}.*.nbi"), *cache.glob(f"{f.stem}.*.nbc")]:
                old.unlink()
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest)


def loaded() -> bool:
    """Whether this process has compiled (or loaded) the row functions."""
    return _compiled is not None


def current() -> SimpleNamespace:
    """The compiled row functions (loaded on the first call) where numba is installed, else the Python ones."""
    if _compiled is None and _numba_installed() and _stages_compiled():
        load()
    return _compiled if _compiled is not None else python()


@functools.lru_cache(maxsize=1)
def _numba_installed() -> bool:
    return importlib.util.find_spec("numba") is not None


def _stages_compiled() -> bool:
    from ..stages import jit as stages

    return stages.ensure()  # False within stages.jit.uncompiled(): the rows run as Python
