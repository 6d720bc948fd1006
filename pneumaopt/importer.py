"""Bench exports in: turn a logger's CSV (LabVIEW, dSPACE, TwinCAT, a PLC trace...) into a log.

:func:`import_log` reads a *raw* export in its own layout and returns pneumaopt logs (the format of :mod:`pneumaopt.logs`)
that the strict reader accepts; ``pneumaopt import RAW --out LOG`` (:mod:`pneumaopt.commands.import_log`)
writes them.  What it does, in order:

1. **Text.**  The file is decoded (``encoding``, default UTF-8; a byte-order mark is accepted) and
   split into lines; fields are separated by ``delimiter`` (one character, ``tab`` for a tab) and
   may be quoted (CSV rules); ``decimal`` is the decimal mark of the numbers (``.`` or ``,``; with
   ``,`` a number holding both marks is refused rather than guessed).
2. **Header.**  The header row is the first line whose fields include every mapped source name
   (``header_row`` names it instead, 1-based).  Without any mapping it is the first line holding
   ``t`` and ``y`` and the command columns.  The lines before it are the *preamble*: a ``# key: value``
   line is kept as metadata as it is, any other non-blank line as a ``# source-preamble: <line>``
   comment.
3. **Mapping.**  ``columns`` maps a log column (``t``, ``mode`` or ``v1..v4``, ``y``, ``v``, ``pa``,
   ``pb``, ``ps``, ``y_ref``) to a source column by its exact name; a log column that is not mapped
   takes the source column of its own name if there is one.  ``t``, ``y`` and the commands are
   required.  Source columns left unmapped are dropped and named in ``# source-unmapped:``.
4. **Units** (``units``): time ``s|ms|us``; position ``m|mm|um``; velocity ``m/s|mm/s``; pressure
   ``Pa|kPa|MPa|bar|psi`` absolute, or with ``_g`` (``Pa_g``, ``kPa_g``, ``MPa_g``, ``bar_g``,
   ``psi_g``) gauge, to which ``p_atm`` [Pa] (default 101325) is added.  Unmapped units are SI.
   Commands take no unit: valve columns hold 0/1 (``TRUE``/``FALSE`` are read as 1/0, as digital
   outputs are often exported), a mode column 1/2/3.
5. **Time grid.**  Without ``resample`` the time stamps must already be uniform within the log
   format's 1 %.  With ``resample = DT`` [s] the samples are put on the grid of the whole multiples
   ``k·DT`` that lie within the source's span (rounded to 1e-12 s):
   measurements (``y``, ``v``, ``pa``, ``pb``, ``ps``) are interpolated linearly between the two
   source rows around each grid time (a row's measurements were taken at its stamp); commands
   (``mode``, ``v1..v4``) and the reference ``y_ref`` (a command too) are held from the row in
   force.  Which row is in force is decided with the jitter taken out: each row stands for the grid
   slot nearest its stamp (``round(t / DT)``), and a grid time holds the last row whose slot is at
   or before it.  So a command edge keeps its sample exactly while the jitter stays below DT/2
   (holding the last row *stamped* at or before the grid time would delay every edge whose stamp
   came late by a whole period — half of them, for symmetric jitter).  The
   largest jitter, ``max |Δt − median Δt|`` over the source's steps that are not gaps, is reported.  A step longer
   than :data:`GAP_FACTOR` · DT is a *gap*: an error, unless ``split_gaps`` makes one log per
   contiguous piece (``LOG_1.csv``, ``LOG_2.csv``...; a piece too short to hold two grid samples is
   skipped and reported).
6. **Metadata.**  ``locked`` writes ``# locked: true`` and ``pressure_cutoff`` writes
   ``# pressure_cutoff_hz:`` (both read by ``identify``); ``# source:``, ``# source-sha256:``,
   ``# source-layout:``, ``# source-header-line:``, ``# source-mapping:`` (log column = source
   column [unit] for each) and the resampling record say where the log came from.
7. **Validation.**  Every cell is checked with its source line (file, line, source column and log
   column, value and fix in one line), pressures must be > 0 Pa absolute after conversion, and the
   written text is read back by :func:`pneumaopt.logs.read_log` (with the plant's stroke and
   pressure checks when a plant is given) before it replaces the output file, so an import never
   produces a log that ``identify`` would refuse.

Settings can come from a schema TOML (:func:`load_schema`): the same keys as
:class:`ImportSettings` at the top level, ``[columns]`` and ``[units]`` tables; command-line
flags override it key by key.
"""
from __future__ import annotations

import csv
import dataclasses
import difflib
import hashlib
import re
import tomllib
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .errors import ConfigError, DataError, LogError, suggest
from .logs import VALVE_COLUMNS, Log, format_log, read_log
from .results import Result, StatusTable

__all__ = ["KEYS", "UNITS", "GAP_FACTOR", "ImportSettings", "ImportedPiece", "ImportResult",
           "load_schema", "import_log", "write_import"]

#: the log columns a source column can be mapped to
KEYS: tuple[str, ...] = ("t", "mode") + VALVE_COLUMNS + ("y", "v", "pa", "pb", "ps", "y_ref")
_KIND = {"t": "time", "y": "position", "y_ref": "position", "v": "velocity",
         "pa": "pressure", "pb": "pressure", "ps": "pressure"}
_PSI = 6894.757293168361  # Pa: 1 lbf/in² = 0.45359237 kg · 9.80665 m/s² / (0.0254 m)²
_PRESSURE = {"Pa": 1.0, "kPa": 1e3, "MPa": 1e6, "bar": 1e5, "psi": _PSI}
#: unit name -> (factor to SI, True if gauge), by kind
UNITS: dict[str, dict[str, tuple[float, bool]]] = {
    "time": {"s": (1.0, False), "ms": (1e-3, False), "us": (1e-6, False)},
    "position": {"m": (1.0, False), "mm": (1e-3, False), "um": (1e-6, False)},
    "velocity": {"m/s": (1.0, False), "mm/s": (1e-3, False)},
    "pressure": {**{u: (f, False) for u, f in _PRESSURE.items()},
                 **{u + "_g": (f, True) for u, f in _PRESSURE.items()}},
}
_SI = {"time": "s", "position": "m", "velocity": "m/s", "pressure": "Pa"}
#: a time step longer than GAP_FACTOR resampling periods is a gap
GAP_FACTOR = 5.0
_COMMANDS = ("mode",) + VALVE_COLUMNS
_HELD = _COMMANDS + ("y_ref",)
_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")
_SCHEMA_KEYS = ("columns", "units", "delimiter", "decimal", "header_row", "p_atm", "resample",
                "split_gaps", "locked", "pressure_cutoff", "encoding")


# ------------------------------------------------------------------------------------------------
# settings
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ImportSettings:
    """How to read one bench's exports (a schema file holds the same keys).

    columns         : log column -> source column name (exact)
    units           : log column -> unit (see :data:`UNITS`); unnamed columns are SI
    delimiter       : field separator, one character (``"tab"`` or ``"\\t"`` for a tab) [default ``,``]
    decimal         : decimal mark, ``.`` or ``,`` [default ``.``]
    header_row      : 1-based line of the header row, or None to find it
    p_atm           : atmospheric pressure added to gauge readings [Pa abs] (default 101325)
    resample        : uniform grid period DT [s], or None (time stamps must then be uniform)
    split_gaps      : write one log per contiguous piece instead of refusing a gap
    locked          : the piston was clamped (``# locked: true``)
    pressure_cutoff : the pressure sensors' first-order low-pass [Hz] (``# pressure_cutoff_hz:``)
    encoding        : text encoding of the export (default ``utf-8``; e.g. ``cp1252``)
    """

    columns: Mapping[str, str] = dataclasses.field(default_factory=dict)
    units: Mapping[str, str] = dataclasses.field(default_factory=dict)
    delimiter: str = ","
    decimal: str = "."
    header_row: int | None = None
    p_atm: float = 101325.0
    resample: float | None = None
    split_gaps: bool = False
    locked: bool = False
    pressure_cutoff: float | None = None
    encoding: str = "utf-8"

    def __post_init__(self):
        for name in ("columns", "units"):
            table = getattr(self, name)
            if not isinstance(table, Mapping) or not all(isinstance(k, str) and isinstance(v, str)
                                                         for k, v in table.items()):
                raise ConfigError(f"import settings: '{name}' must map log column names to strings, got {table!r}.")
            for key in table:
                if key not in KEYS:
                    same = [k for k in KEYS if k.lower() == key.lower()]
                    hint = f" Did you mean '{same[0]}'? (names are case-sensitive)" if same else suggest(key, KEYS)
                    raise ConfigError(f"import: unknown log column '{key}' in the {name}: the log columns are "
                                      f"{', '.join(KEYS)}." + hint)
            object.__setattr__(self, name, dict(table))
        seen: dict[str, str] = {}
        for key, src in self.columns.items():
            if src in seen:
                raise ConfigError(f"import: source column '{src}' is mapped twice (to '{seen[src]}' and '{key}'); "
                                  f"map each log column to its own source column.")
            seen[src] = key
        for key, unit in self.units.items():
            if key not in _KIND:
                raise ConfigError(f"import: '{key}' takes no unit (got {unit!r}): valve columns hold 0/1 and a mode "
                                  f"column 1/2/3. Drop '--unit {key}={unit}'.")
            valid = UNITS[_KIND[key]]
            if unit not in valid:
                close = [u for u in valid if u.lower() == unit.lower()] or \
                    difflib.get_close_matches(unit, valid, n=1, cutoff=0.4)
                hint = f" Did you mean '{close[0]}'?" if close else ""
                src = self.columns.get(key, key)
                raise ConfigError(f"import: unknown {_KIND[key]} unit {unit!r} for '{key}' (source column "
                                  f"'{src}'); expected one of {'|'.join(valid)}.{hint} Give e.g. "
                                  f"'--unit {key}={close[0] if close else _SI[_KIND[key]]}'.")
        delim = {"tab": "\t", "\\t": "\t"}.get(self.delimiter, self.delimiter)
        if not isinstance(delim, str) or len(delim) != 1 or delim in "\"\r\n" or delim.isalnum():
            raise ConfigError(f"import: --delimiter must be one character such as ',' ';' or 'tab', got "
                              f"{self.delimiter!r}.")
        object.__setattr__(self, "delimiter", delim)
        if self.decimal not in (".", ","):
            raise ConfigError(f"import: --decimal must be '.' or ',', got {self.decimal!r}.")
        if self.decimal == delim:
            raise ConfigError(f"import: the decimal mark and the delimiter are both {delim!r}: a bench export with "
                              f"decimal commas separates its fields by ';' or tabs. Give --delimiter ';'.")
        if self.header_row is not None and (isinstance(self.header_row, bool) or not isinstance(self.header_row, int)
                                            or self.header_row < 1):
            raise ConfigError(f"import: --header-row must be a line number >= 1, got {self.header_row!r}.")
        for name, low in (("p_atm", 0.0), ("resample", 0.0), ("pressure_cutoff", -1e-300)):
            value = getattr(self, name)
            if value is None and name != "p_atm":
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) \
                    or not value > low:
                flag = "--" + name.replace("_", "-")
                raise ConfigError(f"import: {flag} must be a positive number"
                                  f"{' (or 0 for unfiltered)' if name == 'pressure_cutoff' else ''}, got {value!r}.")
            object.__setattr__(self, name, float(value))
        if self.p_atm < 5e4 or self.p_atm > 1.1e5:
            raise ConfigError(f"import: --p-atm is the atmospheric pressure in Pa (about 1e5), got {self.p_atm:g}. "
                              f"Give e.g. --p-atm 101325.")
        for name in ("split_gaps", "locked"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"import: '{name}' must be true or false, got {getattr(self, name)!r}.")
        try:
            "".encode(self.encoding)
        except (LookupError, TypeError):
            raise ConfigError(f"import: unknown text encoding {self.encoding!r}; give e.g. 'utf-8' or "
                              f"'cp1252'.") from None

    def merged(self, **overrides) -> "ImportSettings":
        """These settings with ``overrides`` applied (``None`` leaves a key; ``columns`` and
        ``units`` update the tables key by key)."""
        values = dataclasses.asdict(self)
        for key, value in overrides.items():
            if value is None:
                continue
            if key in ("columns", "units"):
                values[key] = {**values[key], **value}
            else:
                values[key] = value
        return ImportSettings(**values)


def load_schema(path) -> ImportSettings:
    """Read a schema TOML: the keys of :class:`ImportSettings` with ``[columns]`` and ``[units]``."""
    where = str(path)
    try:
        doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"schema file '{where}' does not exist. Check the --schema path.") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"schema file '{where}' cannot be read ({exc}).") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"schema file '{where}' is not valid TOML ({exc}). Fix the syntax.") from None
    for key in doc:
        if key not in _SCHEMA_KEYS:
            raise ConfigError(f"schema file '{where}': unknown key '{key}'." + suggest(key, _SCHEMA_KEYS))
    try:
        return ImportSettings(**doc)
    except ConfigError as exc:
        raise ConfigError(f"schema file '{where}': {exc}") from None
    except TypeError as exc:
        raise ConfigError(f"schema file '{where}': {exc}") from None


# ------------------------------------------------------------------------------------------------
# results
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ImportedPiece:
    """One output log: the log, the meta written with it, the source lines it came from."""

    log: Log
    first_line: int
    last_line: int
    comments: tuple[str, ...]


IMPORT_STATUS = StatusTable("import", {
    "ok": (True, "one log was made from the raw file and passed the strict reader"),
    "split": (True, "the raw file had gaps; one log was made per contiguous piece, each passing the strict reader"),
})


@dataclasses.dataclass(frozen=True)
class ImportResult(Result):
    """What :func:`import_log` made (the common result convention of :mod:`pneumaopt.results`;
    a file that cannot be imported raises instead of giving a result).

    pieces       : the logs (one unless gaps were split)
    source       : the raw file
    header_line  : 1-based line of the header row
    mapping      : log column -> (source column, unit)
    unmapped     : source columns dropped
    period       : median time step of the source [s]
    resample     : the grid period [s] or None
    max_jitter   : largest |Δt − median Δt| over the source steps that are not gaps [s] (0 without
                   resampling)
    gaps         : (line, t_before, t_after) of every step longer than GAP_FACTOR·DT
    skipped      : (first_line, last_line) of pieces too short to keep
    """

    pieces: tuple[ImportedPiece, ...]
    source: str
    header_line: int
    mapping: dict[str, tuple[str, str]]
    unmapped: tuple[str, ...]
    period: float
    resample: float | None
    max_jitter: float
    gaps: tuple[tuple[int, float, float], ...]
    skipped: tuple[tuple[int, int], ...]

    STATUS = IMPORT_STATUS

    @property
    def status(self) -> str:
        return "split" if len(self.pieces) > 1 or self.gaps else "ok"

    @property
    def success(self) -> bool:
        return self.STATUS.success(self.status)

    @property
    def message(self) -> str:
        n = len(self.pieces)
        return f"imported {self.source} as {n} log{'s' if n > 1 else ''}"

    def to_dict(self) -> dict[str, Any]:
        return {**self.result_fields(), "source": self.source, "header_line": self.header_line,
                "mapping": {k: list(v) for k, v in self.mapping.items()}, "unmapped": list(self.unmapped),
                "period": self.period, "resample": self.resample, "max_jitter": self.max_jitter,
                "gaps": [list(g) for g in self.gaps], "skipped": [list(k) for k in self.skipped],
                "pieces": len(self.pieces)}

    def outputs(self, out) -> list[Path]:
        """The file of each piece: ``out`` itself, or ``<stem>_<k><suffix>`` for k = 1.. when split."""
        out = Path(out)
        if len(self.pieces) == 1 and not self.gaps:
            return [out]
        return [out.with_name(f"{out.stem}_{k + 1}{out.suffix}") for k in range(len(self.pieces))]

    def format(self) -> str:
        lines = [f"imported {self.source} (header on line {self.header_line}): "
                 + ", ".join(f"{k} <- '{s}'" + (f" [{u}]" if u else "") for k, (s, u) in self.mapping.items())]
        if self.unmapped:
            lines.append(f"  dropped source columns: {', '.join(repr(u) for u in self.unmapped)}")
        if self.resample is not None:
            lines.append(f"  resampled to dt = {self.resample:g} s (source median step {self.period:.6g} s); "
                         f"largest jitter {self.max_jitter:.3g} s ({100 * self.max_jitter / self.period:.3g} % of the source step)")
        for line, a, b in self.gaps:
            lines.append(f"  gap of {b - a:.6g} s before line {line} (t = {a:.6g} s to {b:.6g} s)")
        for a, b in self.skipped:
            lines.append(f"  skipped the piece on lines {a}-{b}: too short for two samples on the grid")
        return "\n".join(lines)


# ------------------------------------------------------------------------------------------------
# reading the raw text
# ------------------------------------------------------------------------------------------------
def _fields(line: str, delimiter: str) -> list[str]:
    row = next(csv.reader([line], delimiter=delimiter), [])
    return [f.strip() for f in row]


def _trim(fields: list[str]) -> list[str]:
    while fields and not fields[-1]:
        fields = fields[:-1]
    return fields


def _delimiter_hint(line: str, settings: ImportSettings) -> str:
    for d, label in ((";", "';'"), ("\t", "tab"), (",", "','")):
        if d != settings.delimiter and d in line and len(_fields(line, d)) > len(_fields(line, settings.delimiter)):
            return f" The line looks separated by {label}: give --delimiter {label}" + (
                " (and --decimal ',' for decimal commas)." if d != "," else ".")
    return ""


def _read_lines(raw: Path, where: str, encoding: str) -> tuple[list[str], bytes]:
    try:
        data = raw.read_bytes()
    except FileNotFoundError:
        raise LogError(where, "file not found", f"Check the path (relative paths start at '{Path.cwd()}').") from None
    except IsADirectoryError:
        raise LogError(where, "is a folder, not a file", "Give the path of the exported CSV file.") from None
    except OSError as exc:
        raise LogError(where, f"file cannot be read ({exc.strerror or exc})",
                       "Check the file's permissions.") from None
    enc = "utf-8-sig" if encoding.lower().replace("_", "-") in ("utf-8", "utf8") else encoding
    if data.startswith((b"\xff\xfe", b"\xfe\xff")) and not encoding.lower().startswith("utf-16"):
        enc = "utf-16"
    try:
        text = data.decode(enc)
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise LogError(where, f"file is not {encoding} text (byte 0x{data[exc.start]:02x} at offset {exc.start})",
                       "Give the export's encoding, e.g. --encoding cp1252 (Windows, Western Europe) or "
                       "--encoding latin-1.", line=line) from None
    return text.replace("\r\n", "\n").replace("\r", "\n").split("\n"), data


def _find_header(lines: list[str], settings: ImportSettings, where: str) -> tuple[int, list[str]]:
    wanted = list(dict.fromkeys(settings.columns.values()))
    if settings.header_row is not None:
        k = settings.header_row - 1
        if k >= len(lines) or not lines[k].strip():
            raise LogError(where, f"--header-row {settings.header_row} is "
                                  f"{'past the end of the file' if k >= len(lines) else 'a blank line'}",
                           "Give the line number of the row holding the column names (1-based).",
                           line=settings.header_row)
        fields = _fields(lines[k], settings.delimiter)
        for src in wanted:
            if src not in fields:
                _unknown_source(src, settings, fields, k + 1, where, lines[k])
        return k, fields

    def holds(fields):
        if wanted:
            return all(s in fields for s in wanted)
        return "t" in fields and "y" in fields and ("mode" in fields or all(v in fields for v in VALVE_COLUMNS))

    best = ((-1, -1), -1, [])
    for k, line in enumerate(lines):
        if not line.strip():
            continue
        fields = _fields(line, settings.delimiter)
        if holds(fields):
            return k, fields
        # the closest candidate: most names as fields, then most names anywhere in the line
        score = (sum(s in fields for s in wanted), sum(s in line for s in wanted)) if wanted else \
            (sum(c in fields for c in ("t", "y", "mode")), len(fields))
        if score > best[0]:
            best = (score, k, fields)
    _, k, fields = best
    if not wanted:
        raise LogError(where, "no line holds the columns 't', 'y' and 'mode' (or 'v1'..'v4'), and no --column "
                              "mapping was given",
                       "Map the export's columns, e.g. --column t='Time [ms]' --unit t=ms --column y=... "
                       "--column mode=... (see 'pneumaopt import --help')." + _delimiter_hint(lines[k], settings),
                       line=k + 1 if k >= 0 else None)
    missing = next(s for s in wanted if s not in fields)
    _unknown_source(missing, settings, fields, k + 1, where, lines[k])
    raise AssertionError("unreachable")


def _unknown_source(src: str, settings: ImportSettings, fields: list[str], line: int, where: str, text: str):
    key = next(k for k, s in settings.columns.items() if s == src)
    names = [f for f in fields if f]
    close = difflib.get_close_matches(src, names, n=1, cutoff=0.5) or \
        [f for f in names if src.lower() in f.lower() or f.lower() in src.lower()][:1]
    shown = ", ".join(repr(f) for f in names[:12]) + (", ..." if len(names) > 12 else "")
    if close:
        fix = f"Did you mean '{close[0]}'? Give --column {key}='{close[0]}' (names are exact)."
    else:
        fix = f"Give --column {key}=NAME with NAME one of the header's names (exact)."
    where_text = f"the header row (line {line}) has {shown}" if settings.header_row else \
        f"no line holds all mapped names; the closest, line {line}, has {shown}"
    raise LogError(where, f"source column '{src}' (for log column '{key}') not found: {where_text}",
                   fix + _delimiter_hint(text, settings), line=line, column=src, value=src)


# ------------------------------------------------------------------------------------------------
# import
# ------------------------------------------------------------------------------------------------
_NUMBERS = re.compile(r"(?:[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?\n)*")


def _parse_column(cells: list[str], lines: np.ndarray, key: str, src: str, settings: ImportSettings,
                  where: str) -> np.ndarray:
    # fast path: every cell a plain number (one regex pass over the column, one conversion)
    text = "\n".join(cells) + "\n"
    if settings.decimal == ",":
        if "." not in text:
            text = text.replace(",", ".")
        else:
            text = ""  # both marks somewhere: the cell-by-cell path finds and names the cell
    if text and _NUMBERS.fullmatch(text):
        return np.array(text.split("\n")[:-1], dtype=np.float64)
    out = np.empty(len(cells))
    valve = key in VALVE_COLUMNS
    for i, cell in enumerate(cells):
        text = cell
        if settings.decimal == ",":
            if "." in text and "," in text:
                raise LogError(where, f"not a number (source column '{src}' -> '{key}'): it holds both '.' and ','",
                               "Export the numbers without thousands separators.", line=int(lines[i]),
                               column=src, value=cell)
            text = text.replace(",", ".")
        if _NUMBER.fullmatch(text):
            out[i] = float(text)
            continue
        if valve and text.upper() in ("TRUE", "FALSE"):
            out[i] = 1.0 if text.upper() == "TRUE" else 0.0
            continue
        if not text:
            rule, fix = "empty cell", "Fill in the value or cut the run before this row (values are never invented)."
        else:
            rule = "not a number"
            fix = "Numbers only (no units or text) in the mapped columns; cut trailer lines."
            if settings.decimal == "." and re.fullmatch(r"[+-]?\d*,\d+([eE][+-]?\d+)?", text):
                fix = "The number has a decimal comma: give --decimal ',' (and --delimiter ';' if fields use ';')."
            elif settings.decimal == "," and re.fullmatch(r"[+-]?\d*\.\d+", text):
                fix = "The number has a decimal point: drop --decimal ','."
        raise LogError(where, f"{rule} (source column '{src}' -> log column '{key}')", fix, line=int(lines[i]),
                       column=src, value=cell)
    return out


def import_log(raw, settings: ImportSettings | None = None, *, plant=None) -> ImportResult:
    """Read the export ``raw`` as ``settings`` say and return the log(s) (see the module doc).

    raw      : str or Path — the exported CSV
    settings : :class:`ImportSettings` (default: a pneumaopt-like layout, SI units)
    plant    : optional parameter set (``load_plant(...)``): positions are checked against its
               stroke and pressures against its supply when the result is validated

    Raises :class:`~pneumaopt.errors.LogError` (a ``DataError``) naming the raw file, line, source
    column, value and fix for the first problem found.
    """
    settings = settings or ImportSettings()
    where = str(raw)
    lines, data = _read_lines(Path(raw), where, settings.encoding)
    k_head, header = _find_header(lines, settings, where)
    header = _trim(header)

    # -- mapping
    for k, name in enumerate(header):
        if name and name in header[:k]:
            if name in settings.columns.values() or name in KEYS:
                raise LogError(where, f"the header names '{name}' twice", "Rename one of the two columns in the "
                               "export; a mapped column must be unique.", line=k_head + 1, column=name)
    used = set(settings.columns.values())
    mapping: dict[str, str] = {}
    for key in KEYS:
        if key in settings.columns:
            mapping[key] = settings.columns[key]
        elif key in header and key not in used:
            mapping[key] = key
    if "t" not in mapping or "y" not in mapping:
        miss = "t" if "t" not in mapping else "y"
        guess = difflib.get_close_matches(miss, header, n=1, cutoff=0.3)
        raise LogError(where, f"no source column for the log column '{miss}' (the header on line {k_head + 1} has "
                              f"{', '.join(repr(h) for h in header[:12])})",
                       f"Map it: --column {miss}='{guess[0] if guess else 'NAME'}'"
                       + (" --unit t=ms (if in ms)" if miss == "t" else " --unit y=mm (if in mm)") + ".",
                       line=k_head + 1, column=miss)
    valves = [v for v in VALVE_COLUMNS if v in mapping]
    if "mode" not in mapping and len(valves) < 4:
        absent = [v for v in VALVE_COLUMNS if v not in mapping]
        raise LogError(where, f"no command columns: need 'mode' or all of v1..v4"
                              f"{' (mapped only ' + ', '.join(valves) + ')' if valves else ''}",
                       f"Map the valve outputs, e.g. --column {absent[0]}=DO_{absent[0].upper()}, or a mode column "
                       f"with --column mode=NAME.", line=k_head + 1, column=absent[0])
    if 0 < len(valves) < 4:
        absent = [v for v in VALVE_COLUMNS if v not in mapping]
        raise LogError(where, f"incomplete valve columns: {', '.join(valves)} mapped but not {', '.join(absent)}",
                       "Map all four valve outputs v1..v4 (or only a mode column).", line=k_head + 1,
                       column=absent[0])
    index = {key: header.index(src) for key, src in mapping.items()}
    units = {key: settings.units.get(key, _SI[_KIND[key]]) for key in mapping if key in _KIND}
    unmapped = tuple(h for h in header if h and h not in mapping.values())

    # -- preamble
    meta: dict[str, str] = {}
    comments: list[str] = []
    for line in lines[:k_head]:
        s = line.strip()
        if not s:
            continue
        if s.startswith("#") and ":" in s[1:] and s[1:].split(":", 1)[0].strip():
            key, value = s[1:].split(":", 1)
            meta[key.strip()] = value.strip()
        else:
            comments.append(f"source-preamble: {s}")

    # -- data rows
    rows, row_lines = [], []
    width = len(header)
    body = [k for k in range(k_head + 1, len(lines)) if lines[k].strip() and not lines[k].lstrip().startswith("#")]
    if any('"' in lines[k] for k in body):  # quoted fields: the CSV rules
        split = [[f.strip() for f in r] for r in csv.reader((lines[k] for k in body), delimiter=settings.delimiter)]
    else:  # the common case, much faster: no quotes, so a plain split is the CSV reading
        split = [[f.strip() for f in lines[k].split(settings.delimiter)] for k in body]
    for k, fields in zip(body, split):
        s = lines[k].strip()
        if fields and not fields[-1]:
            fields = _trim(fields)
        if len(fields) != width and not (len(fields) < width and all(not h for h in header[len(fields):])):
            hint = ""
            if settings.decimal == "." and settings.delimiter == "," and len(fields) > width and \
                    re.search(r"\d,\d", lines[k]):
                hint = " The numbers look like they have decimal commas: give --delimiter ';' --decimal ','."
            raise LogError(where, f"wrong number of fields: the header (line {k_head + 1}) has {width}, this row "
                                  f"{len(fields)}",
                           "Every row needs one value per header column; cut trailer lines." + hint,
                           line=k + 1, value=s[:80])
        rows.append(fields)
        row_lines.append(k + 1)
    if len(rows) < 2:
        raise LogError(where, f"{'no' if not rows else 'only one'} data row after the header (line {k_head + 1})",
                       "Export at least two samples below the header.", line=k_head + 1)
    lines_arr = np.asarray(row_lines)
    cols: dict[str, np.ndarray] = {}
    for key, c in index.items():
        cells = [r[c] if c < len(r) else "" for r in rows]
        cols[key] = _parse_column(cells, lines_arr, key, mapping[key], settings, where)

    # -- units
    for key, unit in units.items():
        factor, gauge = UNITS[_KIND[key]][unit]
        raw_values = cols[key]
        cols[key] = raw_values * factor + (settings.p_atm if gauge else 0.0)
        if _KIND[key] == "pressure":
            bad = np.flatnonzero(~(cols[key] > 0))
            if bad.size:
                i = int(bad[0])
                fix = (f"Absolute pressures must be > 0: if the sensor reads gauge pressure give --unit {key}="
                       f"{unit if gauge else unit + '_g'}" + (" and the right --p-atm" if gauge else "")
                       + f"; else check --unit {key} (the log needs Pa absolute).")
                raise LogError(where, f"pressure is {cols[key][i]:.6g} Pa absolute after conversion from {unit} "
                                      f"(source column '{mapping[key]}' -> '{key}')",
                               fix, line=int(lines_arr[i]), column=mapping[key], value=rows[i][index[key]])

    # -- commands
    if "mode" in cols:
        bad = np.flatnonzero(~np.isin(cols["mode"], (1.0, 2.0, 3.0)))
        if bad.size:
            i = int(bad[0])
            raise LogError(where, f"mode must be 1, 2 or 3 (source column '{mapping['mode']}' -> 'mode')",
                           "Modes are 1 = v1+v4 open, 2 = v2+v3 open, 3 = all closed; for other valve patterns map "
                           "the four valve outputs with --column v1=... --column v4=... instead.",
                           line=int(lines_arr[i]), column=mapping["mode"], value=rows[i][index["mode"]])
    for v in valves:
        bad = np.flatnonzero(~np.isin(cols[v], (0.0, 1.0)))
        if bad.size:
            i = int(bad[0])
            raise LogError(where, f"valve command must be 0 or 1 (source column '{mapping[v]}' -> '{v}')",
                           "Map the valve's digital output (0/1, TRUE/FALSE), not a voltage or duty cycle.",
                           line=int(lines_arr[i]), column=mapping[v], value=rows[i][index[v]])

    # -- time
    t = cols["t"]
    dt = np.diff(t)
    bad = np.flatnonzero(~(dt > 0))
    if bad.size:
        i = int(bad[0]) + 1
        raise LogError(where, f"time must strictly increase: t = {t[i]:.9g} s follows t = {t[i - 1]:.9g} s on line "
                              f"{lines_arr[i - 1]} (source column '{mapping['t']}')",
                       "Sort the rows by time and remove repeated samples; one file holds one run.",
                       line=int(lines_arr[i]), column=mapping["t"], value=rows[i][index["t"]])
    period = float(np.median(dt))
    pieces_idx: list[tuple[int, int]]
    gaps: list[tuple[int, float, float]] = []
    if settings.resample is None:
        jit = np.abs(dt - period)
        if np.any(jit > 0.01 * period):
            i = int(np.argmax(jit > 0.01 * period)) + 1
            gap = bool(np.any(dt > GAP_FACTOR * period))
            raise LogError(where, f"time stamps are not uniform: dt = {dt[i - 1]:.6g} s against the median "
                                  f"{period:.6g} s (largest jitter {100 * jit.max() / period:.3g} % of the period; "
                                  f"a log allows 1 %)",
                           f"Put the samples on a uniform grid: add --resample {period:.6g}"
                           + (" --split-gaps (the run has gaps)" if gap else "") + ".",
                           line=int(lines_arr[i]), column=mapping["t"], value=rows[i][index["t"]])
        pieces_idx = [(0, len(t))]
        max_jitter = 0.0
    else:
        DT = settings.resample
        is_gap = dt > GAP_FACTOR * DT
        gaps = [(int(lines_arr[i + 1]), float(t[i]), float(t[i + 1])) for i in np.flatnonzero(is_gap)]
        steps = dt[~is_gap]
        max_jitter = float(np.max(np.abs(steps - np.median(steps)))) if steps.size else 0.0
        if gaps and not settings.split_gaps:
            line, a, b = gaps[0]
            raise LogError(where, f"gap in the time stamps: {b - a:.6g} s from t = {a:.6g} s to {b:.6g} s, longer than "
                                  f"{GAP_FACTOR:g} x the resampling period {DT:g} s ({len(gaps)} gap"
                                  f"{'s' if len(gaps) > 1 else ''} in all)",
                           "Add --split-gaps to write one log per contiguous piece, or cut the run at the gap "
                           "(values are never invented across a gap).",
                           line=line, column=mapping["t"], value=rows[int(np.flatnonzero(lines_arr == line)[0])][index["t"]])
        cuts = [0] + [int(i) + 1 for i in np.flatnonzero(is_gap)] + [len(t)]
        pieces_idx = list(zip(cuts[:-1], cuts[1:]))

    if settings.locked:
        # the rule identify applies to a log marked locked: the position moves by at most 4 quanta
        # of the sensor (the smallest step between readings) or 1 µm
        y = cols["y"]
        steps = np.diff(np.unique(y))
        quantum = float(steps.min()) if steps.size else 0.0
        if np.ptp(y) > max(4 * quantum, 1e-6):
            i = int(np.argmax(np.abs(y - y[0]) > max(4 * quantum, 1e-6)))
            raise LogError(where, f"--locked, but the position moves by {np.ptp(y) * 1e3:.3g} mm (source column "
                                  f"'{mapping['y']}' -> 'y')",
                           "Drop --locked for a run with a free piston, or check the position column and its unit.",
                           line=int(lines_arr[i]), column=mapping["y"], value=rows[i][index["y"]])

    # -- metadata common to all pieces
    src_mapping = "; ".join(f"{k}={mapping[k]}" + (f" [{units[k]}]" if k in units else "") for k in mapping)
    meta.update({
        "source": where,
        "source-sha256": hashlib.sha256(data).hexdigest(),
        "source-layout": f"delimiter {settings.delimiter!r}, decimal {settings.decimal!r}, encoding "
                         f"{settings.encoding}" + (f", p_atm {settings.p_atm:g} Pa for gauge readings"
                                                   if any(UNITS[_KIND[k]][u][1] for k, u in units.items()) else ""),
        "source-header-line": str(k_head + 1),
        "source-mapping": src_mapping,
    })
    if unmapped:
        meta["source-unmapped"] = ", ".join(unmapped)
    from . import __version__
    meta["imported-by"] = f"pneumaopt import {__version__}"
    if settings.locked:
        meta["locked"] = "true"
    if settings.pressure_cutoff is not None:
        meta["pressure_cutoff_hz"] = f"{settings.pressure_cutoff:g}"

    pieces: list[ImportedPiece] = []
    skipped: list[tuple[int, int]] = []
    for a, b in pieces_idx:
        first, last = int(lines_arr[a]), int(lines_arr[b - 1])
        piece_meta = dict(meta)
        if settings.resample is None:
            out_cols = {k: v[a:b] for k, v in cols.items()}
        else:
            out_cols = _resample({k: v[a:b] for k, v in cols.items()}, settings.resample)
            if out_cols is None:
                skipped.append((first, last))
                continue
            piece_meta["resampled"] = (f"dt {settings.resample:g} s from source steps of median {period:.6g} s; "
                                       f"measurements linear, commands held; largest jitter {max_jitter:.3g} s")
        if len(pieces_idx) > 1:
            piece_meta["source-lines"] = f"{first}-{last} (one contiguous piece between gaps)"
        for k in _COMMANDS:
            if k in out_cols:
                out_cols[k] = out_cols[k].astype(np.int64)
        log = Log.from_columns(out_cols, meta=piece_meta, path=None)
        pieces.append(ImportedPiece(log, first, last, tuple(comments)))
    if not pieces:
        raise LogError(where, f"no piece between the gaps holds two samples on the grid of {settings.resample:g} s",
                       "Check --resample (the grid period in seconds) and the time unit (--unit t=ms?).",
                       column=mapping["t"])
    return ImportResult(tuple(pieces), where, k_head + 1,
                        {k: (mapping[k], units.get(k, "")) for k in mapping}, unmapped, period,
                        settings.resample, max_jitter, tuple(gaps), tuple(skipped))


def _resample(cols: Mapping[str, np.ndarray], DT: float) -> dict[str, np.ndarray] | None:
    t = cols["t"]
    k0 = int(np.ceil(t[0] / DT - 1e-6))
    k1 = int(np.floor(t[-1] / DT + 1e-6))
    if k1 - k0 + 1 < 2:
        return None
    grid = DT * np.arange(k0, k1 + 1)
    grid = np.clip(grid, t[0], t[-1])  # within 1e-6 DT of the span's ends: no extrapolation
    # rounded to 1e-12 s so that the grid reads as written (e.g. 0.003 rather than 0.0030000000000000001)
    grid = np.round(grid, 12)
    # commands: each source row stands for the grid slot nearest its stamp (the jitter taken out);
    # a grid time holds the command of the last row whose slot is at or before it
    slot = np.rint(t / DT)
    held = np.searchsorted(slot, np.arange(k0, k1 + 1), side="right") - 1
    out = {"t": grid}
    for k, v in cols.items():
        if k == "t":
            continue
        out[k] = v[held] if k in _HELD else np.interp(grid, t, v)
    return out


def write_import(result: ImportResult, out, *, plant=None) -> list[Path]:
    """Write the pieces of ``result`` to :meth:`ImportResult.outputs` ``(out)``, each validated by
    the strict reader (with ``plant``'s stroke and pressures if given) before it replaces the file."""
    from . import atomic
    from .logs import check_plausible

    paths = result.outputs(out)
    for piece, path in zip(result.pieces, paths):
        text = format_log(piece.log, comments=piece.comments, where=str(path))
        with atomic.replacing(path) as tmp:
            tmp.write_text(text, encoding="utf-8", newline="\n")
            try:
                back = read_log(tmp, stroke=None if plant is None else plant.stroke)
                check_plausible(back, plant=plant, where=str(path))
            except LogError as exc:
                raise DataError(f"{path}: the imported log would be refused ({exc.rule}"
                                f"{'' if exc.value is None else f', got {exc.value!r}'}; "
                                f"{'line ' + str(exc.line) + ' of the output, ' if exc.line else ''}"
                                f"column '{exc.column}'). {exc.fix}") from None
    return paths
