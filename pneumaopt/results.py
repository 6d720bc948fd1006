"""What every result object of pneumaopt shares, and the one conversion of results to plain data.

The convention (as scipy's ``OptimizeResult``): a result has

* ``success`` — did it do what was asked (a bool),
* ``status`` — one word from the :class:`StatusTable` of its class (``STATUS``), which says for each
  word whether it is a success and what it means,
* ``message`` — a sentence for people,
* ``to_dict()`` — plain data (what ``--json`` prints, after :func:`jsonable`),
* ``format()`` — a text summary (what the command line prints).

:class:`Result` is the base of :class:`~pneumaopt.simulation.SimResult`,
:class:`~pneumaopt.run.RunResult`, the comparison tables, the gap report, the MI-MPC solves and
the results of ``identification`` and ``tuning``.  A new outcome is one more row in its class's
table (e.g. ``RunResult.STATUS.add("no motion", False, "...")``).

:func:`solver_succeeded` is the one place that decides whether an IPOPT or Bonmin solve succeeded.

:func:`jsonable` turns a result's ``to_dict()`` (numpy scalars and arrays, paths, non-finite
floats) into what :func:`json.dumps` writes with ``allow_nan=False``: every JSON output of the
command line and every JSON file (summaries, journals, reports) goes through it.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, ClassVar, Iterator, Mapping

import numpy as np

from .errors import PneumaOptError


class StatusTable(Mapping):
    """The status words of one kind of result: word -> (success, meaning), in the order given.

    ``table[word]`` is the meaning; :meth:`success` says whether ``word`` is a success;
    :meth:`check` returns ``word`` or raises for a word not in the table (a result never carries a
    status its table does not explain).
    """

    def __init__(self, kind: str, entries: "Mapping[str, tuple[bool, str]]"):
        self.kind = kind
        self._entries: dict[str, tuple[bool, str]] = {}
        for word, (ok, meaning) in entries.items():
            self.add(word, ok, meaning)

    def add(self, word: str, success: bool, meaning: str) -> None:
        """Add (or redefine) the status ``word``: whether it is a ``success`` and what it means."""
        self._entries[str(word)] = (bool(success), str(meaning))

    def success(self, word: str) -> bool:
        return self._entries[self.check(word)][0]

    def check(self, word: str) -> str:
        if word not in self._entries:
            raise PneumaOptError(f"{self.kind} status {word!r} is not in its status table "
                                 f"({', '.join(self._entries)}); add it to the table with its meaning.")
        return word

    def words(self, success: "bool | None" = None) -> tuple[str, ...]:
        """The words, or only those that are (``True``) or are not (``False``) a success."""
        return tuple(w for w, (ok, _) in self._entries.items() if success is None or ok == success)

    def __getitem__(self, word: str) -> str:
        return self._entries[word][1]

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)


class Result:
    """The base of every result (see the module doc): ``success``, ``status`` (a word of
    :attr:`STATUS`), ``message``, :meth:`to_dict` and :meth:`format`.

    A subclass sets ``STATUS`` and provides ``success``, ``status`` and ``message`` (dataclass fields,
    or properties; a derived ``success`` is ``self.STATUS.success(self.status)``).  The base defines
    no attribute of those names, so that a dataclass may declare them as fields.
    """

    STATUS: ClassVar[StatusTable]

    def to_dict(self) -> dict[str, Any]:  # pragma: no cover - interface
        raise NotImplementedError

    def format(self) -> str:  # pragma: no cover - interface
        raise NotImplementedError

    def result_fields(self) -> dict[str, Any]:
        """``success``, ``status`` and ``message``, the first keys of every :meth:`to_dict`."""
        return {"success": bool(self.success), "status": self.STATUS.check(self.status), "message": self.message}


#: IPOPT's and Bonmin's return statuses that are a converged solve
SOLVER_SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level", "SUCCESS")


def solver_succeeded(stats: Mapping[str, Any]) -> bool:
    """Whether an IPOPT or Bonmin solve succeeded, from CasADi's ``solver.stats()``: its
    ``success`` flag, or a return status in :data:`SOLVER_SUCCESS`."""
    return bool(stats.get("success", False)) or str(stats.get("return_status", "")) in SOLVER_SUCCESS


def jsonable(value):
    """``value`` with numpy scalars and arrays made plain and non-finite floats made ``None``
    (JSON has no NaN), recursively through dicts, lists and tuples."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return [jsonable(v) for v in value.tolist()]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, Path):
        return str(value)
    return value


def fmt(x, digits: int = 4) -> str:
    """``x`` with ``digits`` significant digits, ``"-"`` for ``None`` or NaN (text tables and summaries)."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.{digits}g}"
