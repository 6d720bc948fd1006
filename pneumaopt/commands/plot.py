"""``pneumaopt plot``: a figure of a CSV log."""
from __future__ import annotations

import sys
from pathlib import Path

from . import out_path


def add_arguments(p) -> None:
    p.description = ("Plot a CSV log: position and reference [mm], the tracking error [mm], the pressures of "
                     "chamber A, chamber B and the supply [bar abs], and a raster of the valve commands; the "
                     "title says what ran (controller, settings, plant, scenario, sensors) from the log's "
                     "metadata. Numbers that look like mm or bar get a hint in the figure and on stderr.")
    p.add_argument("log", help="CSV log (docs/design.md §4)")
    p.add_argument("--out", required=True, help="figure file (.png, .pdf or .svg)")


def run(args) -> int:
    from ..logs import read_log
    from ..plotting import magnitude_hints, plot_log

    log = read_log(args.log, require=())
    for hint in magnitude_hints(log).values():
        print(f"warning: {args.log}: {hint}", file=sys.stderr)
    plot_log(log, out_path(args.out), title=Path(args.log).name)
    return 0
