"""The stages' compilation: ``@stage`` marks a function, :func:`load` compiles them all, once.

A stage stays a plain Python function (the readable, uncompiled reference) until :func:`load`
replaces it by its ``numba.njit(cache=True)`` dispatcher in every ``lwhr_qp`` module that holds it
under its name (a caller may write ``module.stage(...)`` or import the name before :func:`load`
runs: both are rebound); compiled callers resolve their callees when they compile (on their first
call).  Each stage is compiled on its own and called, not inlined into its callers: with the back and
flight stages inlined (numba ``inline='always'``) a cold compile of a closed-form run
(``scripts/jit_cost.py closed-form`` in a fresh clone, 2 cores, load 1) took 41.8 s, without 30.2 s,
for a loop median of 3.79 against 3.87 x ``mj_step`` (``lwhr-qp bench --repeats 2``);
``stage(inline=True)`` inlines one.  numba is imported in :func:`load`, not at import.

numba's on-disk cache checks only the caller's own source file, but a compiled caller holds its
callees' code.  :func:`load` therefore stamps every stage's cache with one hash over this package's
sources, the whole-body QP's (:mod:`lwhr_qp.control.wbc`, whose row functions are stages), the
composition's (:mod:`lwhr_qp.control.loop`) and any file given to
:func:`register_file` (each by its path inside ``lwhr_qp``: a copy of the tree keeps its caches), so
an edit of any of them recompiles them all.

Records: the front stages take a length-1 structured array (:func:`record`; from Python through
:class:`Entries`, read through :func:`fields`), the back stages a flat float64 array viewed as a
record (:func:`record_view`).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import os
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

_STAGES: list = []  # (the stages' Python functions, inline), in definition order
_COMPILED: dict[int, object] = {}  # id(python function) -> its dispatcher
_HERE = Path(__file__).resolve().parent
_FILES: set[str] = {str(_HERE.parent / "loop.py")}  # and every .py of _DIRS (_source_stamp)
_DIRS = (_HERE, _HERE.parent / "wbc")  # this package's and the whole-body QP's rows (stages too)
_VIEWS: list = []  # (function, dtype) of record_view, their numba implementations registered by load
_registered: set[int] = set()
_loaded = False
_python = False  # within uncompiled(): the stages run as Python, and ensure() loads nothing
_warned_cache = False
_stamp: str | None = None


def stage(f=None, *, inline: bool = False):
    """Mark ``f`` as a stage: it stays a Python function until :func:`load` replaces it (a stage
    defined after :func:`load` is compiled at once).  ``stage(inline=True)``: inlined into its
    compiled callers (module docstring)."""
    if f is None:
        return lambda g: stage(g, inline=inline)
    _STAGES.append((f, inline))
    return _compile_new([(f, inline)])[id(f)] if _loaded else f


def record(dtype) -> np.ndarray:
    """A zeroed length-1 record array of ``dtype``: the one argument a stage takes for it (as Python, a
    stage takes its ``np.recarray`` view: :class:`Entries` makes it)."""
    return np.zeros(1, dtype=dtype)


def fields(rec) -> SimpleNamespace:
    """Views of ``rec``'s fields, for Python readers (a record array's own field access costs
    microseconds): a scalar field as a (1,) array, a subarray field at its shape."""
    return SimpleNamespace(**{n: rec[n] if rec.dtype[n].shape == () else rec[n][0] for n in rec.dtype.names})


def record_view(dtype):
    """A function ``of(w)``: the record of ``dtype`` that views the flat float64 array ``w`` (its fields
    are views: writes go through).  A stage takes the record; a caller from Python passes ``w`` (a
    plain array: numba's dispatch on a structured array costs about 3 us, on a float array 0.3 us)
    to an entry kernel that calls ``of(w)``.  Compiled, ``of`` is ``w.view(dtype)[0]``."""

    def of(w):
        return w.view(dtype).view(np.recarray)[0]

    _VIEWS.append((of, dtype))
    return of


def _register_views() -> None:
    from numba.extending import overload

    for of, dtype in _VIEWS:
        if id(of) not in _registered:
            _registered.add(id(of))
            overload(of)(_typer_of(dtype))


def _typer_of(dtype):
    def typer(w):
        def impl(w):
            return w.view(dtype)[0]

        return impl

    return typer


def numba_available() -> bool:
    """Whether numba can be imported (a dependency; without it the stages run as Python)."""
    return importlib.util.find_spec("numba") is not None


def loaded() -> bool:
    """Whether the stages run compiled: :func:`load` ran, and not within :func:`uncompiled`."""
    return _loaded


def ensure() -> bool:
    """:func:`load` where numba is available (nothing within :func:`uncompiled`); returns :func:`loaded`."""
    if not _loaded and not _python and numba_available():
        load()
    return _loaded


def entry(dispatcher, *args):
    """The compiled entry point of the stage ``dispatcher`` for the types of ``args`` (loaded from the
    cache or compiled now), or ``dispatcher`` itself where the stages run as Python.

    Calling the entry point skips numba's type dispatch, which costs about 1 us per record-array
    argument and 5 us per ``np.recarray`` on every call.  Only for calls whose arguments keep
    exactly these types (dtype, dimensions, layout): a loop's own preallocated arrays."""
    if not _loaded or not hasattr(dispatcher, "compile"):
        return dispatcher
    from numba import typeof

    return dispatcher.compile(tuple(typeof(a) for a in args))


class Entries:
    """One object's stage calls through :func:`entry`, bound on the first call of each name (its
    arguments must keep their types: the object's own arrays); as Python where the stages run as Python."""

    def __init__(self):
        self._bound: dict = {}

    def __call__(self, name: str, module, *args):
        if not _loaded:  # as Python: a record array's fields by attribute, through its np.recarray view
            args = [a.view(np.recarray) if isinstance(a, np.ndarray) and a.dtype.names else a for a in args]
            return getattr(module, name)(*args)
        f = self._bound.get(name)
        if f is None:
            f = self._bound[name] = entry(getattr(module, name), *args)
        return f(*args)


def register_file(path: str) -> None:
    """Add a source file (one whose own code compiles into the stages' callers) to the cache stamp."""
    global _stamp
    _FILES.add(str(path))
    _stamp = None


def _source_stamp() -> str:
    """One hash over this package's and the whole-body QP's sources, the composition's and the registered files, each
    named by its path inside ``lwhr_qp`` (a copy of the tree elsewhere keeps its stamps)."""
    global _stamp
    if _stamp is None:
        root = _HERE.parents[1]
        files = {str(d / n) for d in _DIRS for n in os.listdir(d) if n.endswith(".py")} | _FILES
        h = hashlib.sha256()
        for p in sorted(files):
            path = Path(p).resolve()
            with contextlib.suppress(OSError):
                data = path.read_bytes()
                h.update(str(path.relative_to(root) if path.is_relative_to(root) else path.name).encode())
                h.update(data)
        _stamp = h.hexdigest()
    return _stamp


def _compile_new(todo) -> dict:
    """Each ``(f, inline)`` of ``todo`` compiled (its cache stamped, :func:`tolerant_cache`) and rebound
    in every ``lwhr_qp`` module that holds ``f``; returns ``{id(f): dispatcher}``."""
    from numba import njit

    _register_views()
    stamp = _source_stamp()
    new = {}
    for f, inline in todo:
        d = njit(cache=True, inline="always")(f) if inline else njit(cache=True)(f)
        new[id(f)] = _stamped(tolerant_cache(d), stamp)
    _COMPILED.update(new)
    _rebind(new)
    return new


def _stamped(dispatcher, stamp: str):
    cache_file = getattr(getattr(dispatcher, "_cache", None), "_cache_file", None)
    if cache_file is not None and hasattr(cache_file, "_source_stamp"):
        cache_file._source_stamp = stamp
    return dispatcher


def load() -> None:
    """Replace each stage by its ``numba.njit(cache=True)`` dispatcher, wherever it is held, once per process."""
    global _loaded
    if _loaded or _python:
        return
    import numba  # noqa: F401 - before jit_clock.watch, which listens to numba's events

    from ... import jit_clock

    jit_clock.watch()  # the compile notice and the run's start-up time see every load and compile
    _compile_new([(f, inline) for f, inline in _STAGES if id(f) not in _COMPILED])
    _loaded = True


def _rebind(swap: dict) -> None:
    """In every ``lwhr_qp`` module, each global ``value`` with ``id(value)`` in ``swap`` -> ``swap[...]``."""
    for name, mod in list(sys.modules.items()):
        if not name.startswith("lwhr_qp") or mod is None:
            continue
        d = mod.__dict__
        for key, value in list(d.items()):
            hit = swap.get(id(value))
            if hit is not None:
                d[key] = hit


def tolerant_cache(dispatcher):
    """``dispatcher`` (a ``numba.njit(cache=True)`` kernel), made to survive a corrupt cache file.

    numba unpickles its on-disk index and data files (``__pycache__/*.nbi``, ``*.nbc``) without a
    guard: a truncated or overwritten file raised ``UnpicklingError`` at the kernel's first call.
    Here such a failure is a cache miss: one warning line on stderr (once per process), the kernel
    compiles afresh, and its index is rewritten.  Returns ``dispatcher``.
    """
    cache = getattr(dispatcher, "_cache", None)
    index = getattr(getattr(cache, "_cache_file", None), "_index_path", None)
    if index is None or not hasattr(cache, "load_overload"):
        return dispatcher  # a numba whose cache has another layout keeps its own behaviour
    load_, save = cache.load_overload, cache.save_overload

    def load_overload(sig, target_context):
        try:
            return load_(sig, target_context)
        except Exception as exc:  # noqa: BLE001 - anything unpickling a bad file raises
            _report_bad_cache(index, exc)
            return None  # a miss: numba compiles, then save_overload writes the files again

    def save_overload(sig, data):
        try:
            save(sig, data)
        except Exception:  # noqa: BLE001 - the index itself is unreadable: start it afresh
            with contextlib.suppress(OSError):
                os.remove(index)
            with contextlib.suppress(Exception):
                save(sig, data)  # if this fails too, the kernel runs from memory and the next process compiles

    cache.load_overload, cache.save_overload = load_overload, save_overload
    return dispatcher


def _report_bad_cache(index: str, exc: Exception) -> None:
    global _warned_cache
    if not _warned_cache:
        _warned_cache = True
        why = " ".join(str(exc).split())[:80]
        print(f"warning: numba's cache {index} is unreadable ({type(exc).__name__}: {why}); "
              "compiling the kernels afresh", file=sys.stderr)  # fmt: skip


@contextlib.contextmanager
def uncompiled():
    """Within: every stage is its Python function again, in every ``lwhr_qp`` module (the uncompiled
    reference), :func:`loaded` False and :func:`ensure` loading nothing; on exit the compiled
    dispatchers are back."""
    global _loaded, _python
    was, was_python = _loaded, _python
    compiled = dict(_COMPILED)
    _rebind({id(d): d.py_func for d in compiled.values()})
    _loaded, _python = False, True
    try:
        yield
    finally:
        _rebind({id(d.py_func): d for d in compiled.values()})
        _loaded, _python = was, was_python
