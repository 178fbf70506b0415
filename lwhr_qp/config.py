"""Configuration from files: a gain file (``--gains PATH.toml``) and a run file (``run --config PATH.toml``).

A **gain file** holds the fields of :class:`lwhr_qp.params.Gains` at the top level, and optionally
``base``, the named set the file starts from (default ``tuned``, the set a ``gains`` dict
overrides in :func:`lwhr_qp.resolve_gains`)::

    base = "tuned"                 # optional: tuned, hand-tuned, minimal, paper, stiff-height
    kp_o = [150.0, 150.0, 150.0]   # eq. (30) K_P,o, N m/rad (3 numbers)
    kd_i = [60.0, 0.0, 0.0]        # eq. (32) K_D,i, N s/m
    kp_z = 100.0                   # eq. (29) K_P,z, N/m

Every gain is a finite number >= 0 (``accel_filter_hz`` > 0); an unknown key, a wrong type or
shape is refused naming the file and the key.

A **run file** holds the options of ``lwhr-qp run`` as top-level keys, spelled as the options
with ``_`` for ``-`` (:data:`RUN_KEYS`; docs/OUTPUTS.md, "Run configuration").  ``gains`` is a
set name, a gain-file path or an inline table of a gain file; ``course`` a name, a path or an
inline table of a course file.  Paths in a run file are relative to the file's folder.
``metrics.json`` records a run's resolved configuration under ``config`` in this schema, so
``lwhr-qp run --config`` of it repeats the run.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

from .errors import ConfigError
from .params import Gains

GAIN_FIELDS = tuple(f.name for f in dataclasses.fields(Gains))
GAIN_FILE_BASE = "tuned"  # the set a gain file (and a gains dict) overrides when it names no base


def _finite(v) -> bool:
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


def _gain_value(source: str, key: str, v, default) -> float | tuple[float, ...]:
    n = len(default) if isinstance(default, tuple) else 0
    items = v if isinstance(v, list) else [v]
    if (n and (not isinstance(v, list) or len(v) != n)) or (not n and isinstance(v, list)):
        raise ConfigError(source, key, v, f"must be {'a list of ' + str(n) + ' numbers' if n else 'a number'}")
    for i, x in enumerate(items):
        name = f"{key}[{i}]" if n else key
        if not isinstance(x, (int, float)) or isinstance(x, bool) or not _finite(x):
            raise ConfigError(source, name, x, "must be a finite number")
        if x < 0:
            raise ConfigError(source, name, x, "must be >= 0 (a negative gain destabilises its loop)")
        if key == "accel_filter_hz" and x <= 0:
            raise ConfigError(source, name, x, "must be > 0 Hz")
    return tuple(float(x) for x in items) if n else float(items[0])


def gains_from_dict(doc: Any, source: str = "<dict>") -> Gains:
    """A :class:`Gains` from a gain file's table (module docstring), validated."""
    from .controller import GAIN_SETS

    if not isinstance(doc, dict):
        raise ConfigError(source, "<top level>", doc, "must be a table of gains")
    base_name = doc.get("base", GAIN_FILE_BASE)
    if base_name not in GAIN_SETS:
        raise ConfigError(source, "base", base_name, f"unknown gain set (choose one of: {', '.join(GAIN_SETS)})")
    base = GAIN_SETS[base_name]
    over = {}
    for k, v in doc.items():
        if k == "base":
            continue
        if k not in GAIN_FIELDS:
            raise ConfigError(source, k, v, f"unknown key (allowed: base, {', '.join(GAIN_FIELDS)})")
        over[k] = _gain_value(source, k, v, getattr(base, k))
    return dataclasses.replace(base, **over)


def is_gain_file(gains: object) -> bool:
    """Whether ``gains`` names a gain file: a ``Path``, or a string ending in ``.toml``."""
    return isinstance(gains, Path) or (isinstance(gains, str) and gains.lower().endswith(".toml"))


def load_gains_file(path: str | Path) -> Gains:
    """The gains of a gain file (module docstring); a bad file is a :class:`ConfigError` naming it."""
    from .formulation import read_toml

    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), "<file>", str(path), "no such gain file")
    return gains_from_dict(read_toml(p), str(p))


def gains_record(gains: str | Gains) -> str | dict:
    """How ``metrics.json`` (and a run file) records a gain set: its name, or every field's value."""
    if isinstance(gains, str):
        return gains
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(gains).items()}
