"""Reading the configuration files: TOML text, a float that may overflow, a value shortened for an
error message (a leaf module: the course, formulation, robot, gain and run file loaders share it)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from .errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def as_float(v) -> float:
    """``float(v)``, with an integer too large for a float as ``inf``."""
    try:
        return float(v)
    except OverflowError:
        return math.inf


def short(v):
    """An integer with thousands of digits, shortened for the message."""
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) > 10**30:
        return f"<integer with {len(str(abs(v)))} digits>"
    return v


def finite_number(source: str, key: str, v) -> float:
    """``v`` as a float when it is a finite int or float of a file (not a bool), else the
    :class:`ConfigError` naming the file and key (every loader's "must be a finite number")."""
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(as_float(v)):
        raise ConfigError(source, key, short(v), "must be a finite number")
    return float(v)


def read_toml(path: Path) -> dict:
    """A TOML file as a dict; an unreadable or pathological file is a :class:`ConfigError` naming it."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ConfigError(str(path), "<file>", None, f"cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(str(path), "<toml>", None, f"not valid TOML: {exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(path), "<toml>", None, f"not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(str(path), "<toml>", None, "nested too deeply to parse") from None
