"""Provenance: what made a file, recorded the same way in a tuned controller config (``pneumaopt
tune``), a fitted plant (``pneumaopt identify``) and a comparison report (``pneumaopt compare``).

:func:`provenance` returns the common part — the tool, the package version, the git commit of the
checkout it runs from, the versions of the dependencies and the UTC date — with the caller's own
fields after it.
"""
from __future__ import annotations

import datetime as _dt
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

from . import __version__

#: the distributions whose versions are recorded in the provenance
DEPENDENCIES = ("casadi", "numpy", "scipy", "pandas", "PyNomadBBO", "nlopt", "distributed")


def git_commit() -> str:
    """The git commit of the checkout the package runs from ("" if none), with "-dirty" when it has
    uncommitted changes."""
    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return ""
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10)
        return head.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return ""


def versions() -> dict[str, str]:
    """The installed version of each of :data:`DEPENDENCIES` ("not installed" when missing)."""
    out = {}
    for name in DEPENDENCIES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def provenance(source: str, *, date: "str | None" = None, **fields: Any) -> dict[str, Any]:
    """``{"source", "pneumaopt", "git_commit", "versions", "date"}`` and then ``fields``.

    source : the tool, e.g. ``"pneumaopt tune"``
    date   : the UTC date (ISO 8601, seconds); default now
    """
    return {"source": source, "pneumaopt": __version__, "git_commit": git_commit(), "versions": versions(),
            "date": date or utc_now(), **fields}
