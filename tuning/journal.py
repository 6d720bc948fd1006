"""The evaluation journal ``OUT/journal.jsonl``: one JSON object a line, appended and synced to disk
the moment an evaluation finishes.

Each line is one finished evaluation (:func:`tuning.evaluate.assemble`): ``index`` (its place in
the backend's request order), ``key`` (hash of the rounded ``x``), ``x`` by name, ``status``
(``ok`` / ``failed``) and ``reason``, ``metrics`` per scenario, ``objective``, ``constraints``,
``violations``, ``feasible``, ``wall_s`` and ``worker``.  A line is written with one ``write``
call, then flushed and ``os.fsync``-ed, so a job killed at any moment (SIGKILL included) leaves at
most one torn last line.  Opening the journal repairs that: a last line without its newline or
that is not valid JSON is cut off (and reported in :attr:`Journal.repaired`); a bad line anywhere
else is damage we did not cause and is an error.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Iterator, Mapping

from pneumaopt import interrupt
from pneumaopt.atomic import fsync_dir
from pneumaopt.errors import DataError

from .evaluate import record_line


def _parse(raw: bytes, last: bool) -> "tuple[dict[str, Any] | None, str]":
    """One journal line as ``(record, "")``, or ``(None, what is wrong with it)``."""
    if last:
        return None, "no newline at the end (torn write)"
    try:
        rec = json.loads(raw.decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:  # json's own error, or bytes that are not UTF-8
        return None, str(exc)
    if not isinstance(rec, dict) or "index" not in rec or "key" not in rec:
        return None, "not an evaluation record"
    return rec, ""


class Journal:
    """An append-only journal file; ``records`` holds what it contained when opened plus what was
    appended since, ``by_key`` the same by evaluation key."""

    def __init__(self, path: "str | Path"):
        self.path = Path(path)
        self.records: list[dict[str, Any]] = []
        self.by_key: dict[str, dict[str, Any]] = {}
        self.repaired = ""
        self._open()

    def _open(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if not self.path.exists():
            self.path.touch()
            fsync_dir(self.path.parent)
        data = self.path.read_bytes()
        good = 0
        lines = data.split(b"\n")
        for i, raw in enumerate(lines):
            last = i == len(lines) - 1
            if last and raw == b"":
                break
            rec, problem = _parse(raw, last)
            if problem:
                if i >= len(lines) - 2 and (last or lines[-1] == b""):
                    self.repaired = f"cut a torn last line of {len(raw)} bytes ({problem})"
                    with open(self.path, "r+b") as fh:
                        fh.truncate(good)
                        fh.flush()
                        os.fsync(fh.fileno())
                    break
                raise DataError(f"{self.path}, line {i + 1}: not a journal record ({problem}). The journal is damaged "
                                f"before its last line; move it away to start the job afresh.")
            self._add(rec)
            good += len(raw) + 1
        self._fh = open(self.path, "ab")

    def _add(self, rec: dict[str, Any]) -> None:
        self.records.append(rec)
        self.by_key.setdefault(rec["key"], rec)

    def append(self, rec: Mapping[str, Any]) -> None:
        """Write one record, flush and fsync it (a Ctrl-C or SIGTERM waits until the line is whole)."""
        line = (record_line(rec) + "\n").encode("utf-8")
        with interrupt.deferred():
            self._fh.write(line)
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._add(dict(rec))

    def close(self) -> None:
        self._fh.close()

    def __iter__(self) -> Iterator[dict[str, Any]]:
        return iter(self.records)

    def __len__(self) -> int:
        return len(self.records)


def read_journal(path: "str | Path") -> list[dict[str, Any]]:
    """The records of a journal file, sorted by evaluation index (the file is repaired if torn)."""
    j = Journal(path)
    j.close()
    return sorted(j.records, key=lambda r: r["index"])
