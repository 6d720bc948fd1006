"""The core package's commands, one module each (``replay``, ``plot``, ``simulate``, ``compare``,
``gap``): each defines ``add_arguments(parser)`` and ``run(args) -> int``, and
:data:`pneumaopt.cli.COMMANDS` names it.  Helpers the commands share live here.
"""
from __future__ import annotations

from pathlib import Path

from ..errors import DataError


def out_path(out) -> Path:
    """The output path, its folder created if needed (a folder that cannot be made is bad input)."""
    path = Path(out)
    if not path.parent.exists():
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DataError(f"cannot create the output folder '{path.parent}': {exc.strerror or exc}. "
                            f"Choose an --out path in a folder you can write to.") from None
    return path
