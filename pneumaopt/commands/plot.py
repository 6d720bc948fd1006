"""``pneumaopt plot``: a figure of a CSV log."""
from __future__ import annotations

from pathlib import Path

from . import out_path


def add_arguments(p) -> None:
    p.description = ("Plot a CSV log: position and reference [mm], pressures [bar abs], "
                     "and a raster of the valve commands.")
    p.add_argument("log", help="CSV log (DESIGN §4)")
    p.add_argument("--out", required=True, help="figure file (.png, .pdf or .svg)")


def run(args) -> int:
    from ..logs import read_log
    from ..plotting import plot_log

    log = read_log(args.log, require=())
    plot_log(log, out_path(args.out), title=Path(args.log).name)
    return 0
