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

__all__ = ["plot_log", "log_figure", "FORMATS", "magnitude_hints", "run_description"]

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


#: what each valve does (the raster's labels)
_VALVE_NAMES = {"v1": "supply>A", "v2": "A>exhaust", "v3": "supply>B", "v4": "B>exhaust"}


def magnitude_hints(log: Log) -> dict[str, str]:
    """Hints for numbers that look like another unit than the log format's (m, Pa absolute):
    ``{"y": ..., "p": ...}``.  Positions are a cylinder's stroke (under a few metres): a largest
    |y| above 5 reads as millimetres.  Absolute pressures of these servos lie between 10 kPa and
    2 MPa: a largest pressure under 100 reads as bar (or MPa), one under 2000 as kPa."""
    out = {}
    ys = [a for a in (log.y, log.y_ref) if a is not None]
    if ys:
        top = max(float(np.nanmax(np.abs(a))) for a in ys)
        if top > 5.0:
            out["y"] = (f"positions up to {top:g} look like mm: logs are in m (divide by 1000, or convert with "
                        f"'pneumaopt import --unit y=mm')")
    ps = [a for a in (log.pa, log.pb, log.ps) if a is not None]
    if ps:
        top = max(float(np.nanmax(a)) for a in ps)
        if top < 100.0:
            out["p"] = (f"pressures up to {top:g} look like bar: logs are in Pa absolute (multiply by 1e5, or "
                        f"'pneumaopt import --unit pa=bar')")
        elif top < 2000.0:
            out["p"] = (f"pressures up to {top:g} look like kPa: logs are in Pa absolute (multiply by 1000, or "
                        f"'pneumaopt import --unit pa=kPa')")
    return out


def run_description(meta) -> str:
    """One line from a log's metadata: controller and settings, plant, scenario, sensors."""
    import json
    parts = []
    ctrl = meta.get("controller")
    if ctrl:
        text = ctrl
        try:
            settings = json.loads(meta.get("settings", "") or "{}")
        except ValueError:
            settings = {}
        if settings:
            text += " (" + ", ".join(f"{k} {v:g}" if isinstance(v, (int, float)) else f"{k} {v}"
                                     for k, v in settings.items()) + ")"
        parts.append(text)
    if meta.get("plant"):
        parts.append(f"plant {meta['plant']}" + (f", {float(meta['mass_kg']):g} kg" if meta.get("mass_kg") else ""))
    if meta.get("scenario"):
        parts.append(f"scenario {meta['scenario']}" + (f" ({float(meta['duration_s']):g} s)" if meta.get("duration_s")
                                                        else ""))
    if meta.get("sensors"):
        parts.append(f"sensors {meta['sensors']}" + (f" (seed {meta['seed']})" if meta.get("sensors") == "bench"
                                                     and meta.get("seed") else ""))
    if meta.get("status") and meta.get("status") != "ok":
        parts.append(f"status: {meta['status']}")
    return "; ".join(parts)


def _hint(ax, text) -> None:
    if text:
        ax.text(0.01, 0.02, "hint: " + text, transform=ax.transAxes, ha="left", va="bottom", fontsize="small",
                color="tab:red", wrap=True, bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "tab:red"})


def plot_log(log: Log, out, *, title: str | None = None, dpi: int = 120) -> Path:
    """Plot a log in three panels on a shared time axis and save the figure.

    log   : the :class:`~pneumaopt.logs.Log` to plot
    out   : str or Path — the file to write; its suffix picks the format (``.png``, ``.pdf``,
            ``.svg``) and its directory must exist
    title : figure title; default: the log's ``meta['title']``, else its file name
    dpi   : resolution of raster formats [dots per inch]

    Panels: (1) position ``y`` and reference ``y_ref`` [mm]; (2) the tracking error
    ``y_ref − y`` [mm] when both are logged; (3) the pressures of chamber A, chamber B and, when
    logged, the supply [bar abs]; (4) the valve commands v1..v4 as bars where the command is on
    (row k's command lasts from ``t[k]`` to ``t[k+1]``, the last row's for one period).  Signals the
    log does not have are noted in their panel; numbers that look like mm or bar get a hint
    (:func:`magnitude_hints`).  The title says what ran: controller and settings, plant, scenario,
    sensors and a status other than ok, from the log's metadata (:func:`run_description`).  Returns the path written.  Raises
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

    fig = log_figure(log, title=title)
    atomic.save_figure(fig, out, format=fmt, dpi=dpi)
    return out


def log_figure(log: Log, *, title: str | None = None) -> Figure:
    """The figure of :func:`plot_log` (not saved)."""
    hints = magnitude_hints(log)
    has_e = log.y is not None and log.y_ref is not None
    fig = Figure(figsize=(9.0, 9.0 if has_e else 7.5), layout="constrained")
    FigureCanvasAgg(fig)
    ratios = [3, 1.6, 3, 1.6] if has_e else [3, 3, 1.6]
    axes = fig.subplots(len(ratios), 1, sharex=True, gridspec_kw={"height_ratios": ratios})
    ax_y, ax_e, ax_p, ax_v = axes if has_e else (axes[0], None, axes[1], axes[2])
    t = log.t

    # -- position
    if log.y is not None:
        ax_y.plot(t, log.y / _M_PER_MM, color="C0", lw=1.2, label="position y")
    if log.y_ref is not None:
        ax_y.plot(t, log.y_ref / _M_PER_MM, color="k", lw=1.0, ls="--", drawstyle="steps-post",
                  label="reference y_ref")
    if log.y is None and log.y_ref is None:
        ax_y.text(0.5, 0.5, "no position logged", transform=ax_y.transAxes, ha="center", va="center",
                  color="0.4")
    else:
        ax_y.legend(loc="best", fontsize="small")
    ax_y.set_ylabel("position [mm]")
    ax_y.grid(True, alpha=0.3)
    _hint(ax_y, hints.get("y"))

    # -- tracking error
    if ax_e is not None:
        e = (log.y_ref - log.y) / _M_PER_MM
        ax_e.plot(t, e, color="C3", lw=1.0, label="e = y_ref - y")
        ax_e.axhline(0.0, color="0.3", lw=0.6)
        ax_e.set_ylabel("error [mm]")
        ax_e.legend(loc="best", fontsize="small")
        ax_e.grid(True, alpha=0.3)

    # -- pressures
    drawn = False
    for name, color, label in (("pa", "C1", "chamber A (pa)"), ("pb", "C2", "chamber B (pb)"),
                               ("ps", "0.5", "supply (ps)")):
        p = getattr(log, name)
        if p is not None:
            ax_p.plot(t, p / _PA_PER_BAR, color=color, lw=1.0 if name != "ps" else 0.8,
                      ls="-" if name != "ps" else ":", label=label)
            drawn = True
    if drawn:
        ax_p.legend(loc="best", fontsize="small")
    else:
        ax_p.text(0.5, 0.5, "no pressures logged", transform=ax_p.transAxes, ha="center", va="center",
                  color="0.4")
    ax_p.set_ylabel("pressure [bar abs]")
    ax_p.grid(True, alpha=0.3)
    _hint(ax_p, hints.get("p"))

    # -- valve raster (v1 on top)
    period = log.period
    for k, name in enumerate(VALVE_COLUMNS):
        row = len(VALVE_COLUMNS) - 1 - k
        spans = _valve_spans(t, log.valves[:, k], period)
        if spans:
            ax_v.broken_barh(spans, (row - 0.35, 0.7), facecolors=f"C{k + 3}", edgecolor="none")
    ax_v.set_yticks(range(len(VALVE_COLUMNS)), [f"{n} ({_VALVE_NAMES[n]})" for n in reversed(VALVE_COLUMNS)])
    ax_v.set_ylim(-0.6, len(VALVE_COLUMNS) - 0.4)
    ax_v.set_ylabel("valve on")
    ax_v.set_xlabel("time [s]")
    ax_v.set_xlim(float(t[0]), float(t[-1] + period))
    ax_v.grid(True, axis="x", alpha=0.3)

    if title is None:
        title = log.meta.get("title") or (Path(log.path).name if log.path else None)
    lines = [title] if title else []
    about = run_description(log.meta)
    if about:
        lines.append(about)
    if lines:
        fig.suptitle(lines[0], fontsize="large")
        if len(lines) > 1:
            import textwrap
            ax_y.set_title(textwrap.fill(lines[1], 125), fontsize="small", loc="left")
    return fig
