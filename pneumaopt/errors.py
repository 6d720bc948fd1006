"""The exception hierarchy of pneumaopt.

Every error raised for bad input is a :class:`PneumaOptError`; its message says what was wrong,
what was expected and how to fix it.  The command line prints the message on one line and exits
with status 2 for :class:`DataError` (bad input) and 1 for :class:`SolverError` (a failed run).
"""
from __future__ import annotations

import difflib
from typing import Iterable


class PneumaOptError(Exception):
    """Base class of all errors raised by pneumaopt."""


class DataError(PneumaOptError):
    """Bad input: a file, a key, a value or an argument that cannot be used as given."""


class ConfigError(DataError):
    """A bad parameter set, settings table or option (unknown key, out-of-range value...)."""


class LogError(DataError):
    """A CSV log that breaks a rule of the log format (docs/design.md §4).

    Attributes name the place: ``path``, ``line`` (1-based line of the file, or ``None``),
    ``column`` (the column name, or ``None``), ``value`` (the offending text), ``rule`` and ``fix``.
    """

    def __init__(self, path, rule: str, fix: str, line: int | None = None,
                 column: str | None = None, value: object = None):
        self.path = str(path)
        self.line = line
        self.column = column
        self.value = value
        self.rule = rule
        self.fix = fix
        where = self.path
        if line is not None:
            where += f", line {line}"
        if column is not None:
            where += f", column '{column}'"
        got = "" if value is None else f" (got {value!r})"
        super().__init__(f"{where}: {rule}{got}. {fix}")


class OutputError(DataError):
    """A file cannot be written where asked (full disk, no permission, missing folder); the previous
    file of that name, if any, is left unchanged (see :mod:`pneumaopt.atomic`)."""


class ModelError(PneumaOptError):
    """A model cannot be built or evaluated as asked (unknown model, inconsistent options)."""


class SolverError(PneumaOptError):
    """A numerical run failed (diverged simulation, compiler failure that cannot fall back...)."""


def suggest(name: str, candidates: Iterable[str]) -> str:
    """Return ``" Did you mean 'x'?"`` for the closest candidate, or a list of the valid names."""
    candidates = sorted(candidates)
    close = difflib.get_close_matches(name, candidates, n=1, cutoff=0.5)
    if close:
        return f" Did you mean '{close[0]}'?"
    return " Valid names: " + ", ".join(f"'{c}'" for c in candidates) + "."
