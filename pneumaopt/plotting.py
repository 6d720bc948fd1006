"""Figures of logs.

Figures are built on :class:`matplotlib.figure.Figure` with an Agg canvas attached directly, so
plotting never touches pyplot, the global backend or ``rcParams``: it is safe in scripts, servers and
notebooks alike.  The formats written are :data:`FORMATS`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from . import atomic
from .errors import DataError
from .logs import VALVE_COLUMNS, Log

__all__ = ["plot_log", "FORMATS"]

#: output file suffix -> format name (matplotlib's)
FORMATS: dict[str, str] = {".png": "png", ".pdf": "pdf", ".svg": "svg"}

_PA_PER_BAR = 1e5
_M_PER_MM = 1e-3


def _valve_spans(t: np.ndarray, on: np.ndarray, period: float) -> list[tuple[float, float]]:
    """(start, width) [s] of the intervals where a command is on; row k's command lasts to t[k+1]."""
    edges = np.diff(np.concatenate(([0], on.astype(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)
    t_ext = np.concatenate((t, [t[-1] + period]))
    return list(zip(t_ext[starts].tolist(), (t_ext[ends] - t_ext[starts]).tolist()))


def plot_log(log: Log, out, *, title: str | None = None, dpi: int = 120) -> Path:
    """Plot a log in three panels on a shared time axis and save the figure.

    log   : the :class:`~pneumaopt.logs.Log` to plot
    out   : str or Path — the file to write; its suffix picks the format (``.png``, ``.pdf``,
            ``.svg``) and its directory must exist
    title : figure title; default: the log's ``meta['title']``, else its file name
    dpi   : resolution of raster formats [dots per inch]

    Panels: (1) position ``y`` and reference ``y_ref`` [mm]; (2) chamber pressures ``pa``, ``pb``
    and the supply ``ps`` [bar abs]; (3) the valve commands v1..v4 as bars where the command is on
    (row k's command lasts from ``t[k]`` to ``t[k+1]``, the last row's for one period).  Signals the
    log does not have are noted in their panel.  Returns the path written.  Raises
    :class:`~pneumaopt.errors.DataError` for an unsupported suffix, a missing directory or a
    failed write.
    """
    if not isinstance(log, Log):
        raise DataError(f"plot_log needs a Log (see pneumaopt.logs.read_log), got {type(log).__name__}.")
    out = Path(out)
    fmt = FORMATS.get(out.suffix.lower())
    if fmt is None:
        raise DataError(f"cannot plot to {str(out)!r}: unsupported figure format {out.suffix or '(no suffix)'!r}; "
                        f"expected one of {', '.join(FORMATS)}. Give the output file one of these suffixes.")
    if not out.parent.is_dir():
        raise DataError(f"cannot plot to {str(out)!r}: directory {str(out.parent)!r} does not exist. "
                        f"Create it first.")
    if isinstance(dpi, bool) or not isinstance(dpi, int) or dpi <= 0:
        raise DataError(f"dpi must be a positive integer [dots per inch], got {dpi!r}.")

    fig = Figure(figsize=(9.0, 7.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax_y, ax_p, ax_v = fig.subplots(3, 1, sharex=True, gridspec_kw={"height_ratios": [3, 3, 1.6]})
    t = log.t

    # -- position
    if log.y is not None:
        ax_y.plot(t, log.y / _M_PER_MM, color="C0", lw=1.2, label="y")
    if log.y_ref is not None:
        ax_y.plot(t, log.y_ref / _M_PER_MM, color="k", lw=1.0, ls="--", drawstyle="steps-post", label="y_ref")
    if log.y is None and log.y_ref is None:
        ax_y.text(0.5, 0.5, "no position logged", transform=ax_y.transAxes, ha="center", va="center",
                  color="0.4")
    else:
        ax_y.legend(loc="best", fontsize="small")
    ax_y.set_ylabel("position [mm]")
    ax_y.grid(True, alpha=0.3)

    # -- pressures
    drawn = False
    for name, color in (("pa", "C1"), ("pb", "C2"), ("ps", "0.5")):
        p = getattr(log, name)
        if p is not None:
            ax_p.plot(t, p / _PA_PER_BAR, color=color, lw=1.0 if name != "ps" else 0.8,
                      ls="-" if name != "ps" else ":", label=name)
            drawn = True
    if drawn:
        ax_p.legend(loc="best", fontsize="small")
    else:
        ax_p.text(0.5, 0.5, "no pressures logged", transform=ax_p.transAxes, ha="center", va="center",
                  color="0.4")
    ax_p.set_ylabel("pressure [bar abs]")
    ax_p.grid(True, alpha=0.3)

    # -- valve raster (v1 on top)
    period = log.period
    for k, name in enumerate(VALVE_COLUMNS):
        row = len(VALVE_COLUMNS) - 1 - k
        spans = _valve_spans(t, log.valves[:, k], period)
        if spans:
            ax_v.broken_barh(spans, (row - 0.35, 0.7), facecolors=f"C{k + 3}", edgecolor="none")
    ax_v.set_yticks(range(len(VALVE_COLUMNS)), list(reversed(VALVE_COLUMNS)))
    ax_v.set_ylim(-0.6, len(VALVE_COLUMNS) - 0.4)
    ax_v.set_ylabel("valve on")
    ax_v.set_xlabel("time [s]")
    ax_v.set_xlim(float(t[0]), float(t[-1] + period))
    ax_v.grid(True, axis="x", alpha=0.3)

    if title is None:
        title = log.meta.get("title") or (Path(log.path).name if log.path else None)
    if title:
        fig.suptitle(title)
    atomic.save_figure(fig, out, format=fmt, dpi=dpi)
    return out
