"""The library's own errors: one base class, messages that name the bad thing."""

from __future__ import annotations


class LwhrError(Exception):
    """Base class of every error lwhr_qp raises on purpose."""


class DegenerateGeometryError(LwhrError, ValueError):
    """The contact geometry or wrench makes a map singular or undefined."""


class InvalidInputError(LwhrError, ValueError):
    """An argument has the wrong shape, a non-finite entry, or an unknown value."""


class ConfigError(LwhrError, ValueError):
    """A course or formulation file (or a CLI option) is malformed.

    The message names the file, the key and the value.
    """

    def __init__(self, source: str, key: str, value: object, why: str):
        self.source, self.key, self.value, self.why = source, key, value, why
        super().__init__(f"{source}: key '{key}' = {value!r}: {why}")


class SolverError(LwhrError, RuntimeError):
    """A QP solver raised or failed; the problem travels with the error."""

    def __init__(self, message: str, problem=None, result=None):
        super().__init__(message)
        self.problem = problem
        self.result = result


class UnknownSolverError(LwhrError, ValueError):
    """A solver name that is not installed (the message lists those that are)."""


def check_tables(doc, source: str, schema: dict[str, set[str]]) -> None:
    """``doc`` is a table of the tables in ``schema``, each holding only its allowed keys."""
    if not isinstance(doc, dict):
        raise ConfigError(source, "<top level>", doc, "must be a table")
    for table, body in doc.items():
        if table not in schema:
            raise ConfigError(source, table, body, f"unknown table (allowed: {', '.join(schema)})")
        if not isinstance(body, dict):
            raise ConfigError(source, table, body, "must be a table")
        for k in body:
            if k not in schema[table]:
                raise ConfigError(
                    source, f"{table}.{k}", body[k], f"unknown key (allowed: {', '.join(sorted(schema[table]))})"
                )
