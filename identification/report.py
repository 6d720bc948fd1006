"""The figures and tables of ``identify --report DIR``.

* ``fit_<log>.png`` — per log, measured against the exact-simulator replay of its commands with the
  fitted parameters: position (not for a clamped log: it has none to show), pressures, and below
  them the residuals (measured − replay) of each signal.
* ``edges_<log>.png`` — per log with pressures, a zoom on up to two valve-opening and two
  valve-closing edges (−5…+40 ms around the command) with the command and the fitted delay of
  that edge marked (opening: τ_open, closing: τ_close), measured and replayed pressures: where a
  delay off by a millisecond shows.  Only edges where the chamber's pressure moves by more than
  :data:`EDGE_MIN_PA` within 20 ms of an opening are shown, and closings where it moved at that
  rate (2.5 kPa in 5 ms) before, the chamber's other valve stays closed and the pressure then
  slows to less than half its rate: a valve that opens onto a chamber already at its pressure,
  or closes as the other one opens, shows nothing of its own delay.
* ``friction.png`` — when friction keys are fitted: the fitted friction force against velocity per
  direction of motion, with its band of ±2 standard errors (linear propagation of the reported
  covariance of the free keys through the friction law), above a histogram of the speeds the free
  logs contain (Savitzky–Golay velocity of the measured position): the curve is determined where
  the logs have speeds, and only there.
* ``profile_<key>.png`` — per ``--profile`` key the profile statistic at its refits (those that
  did not converge marked, those that refined an interval end apart), its χ² threshold, the
  quadratic curve of the reported standard error and the interval, the x axis in the key's unit.
* ``validation.csv`` — NRMSE per log and signal.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pneumaopt import atomic

from .fit import IdentificationResult

FRICTION_KEYS = ("fs_pos", "fs_neg", "fc_pos", "fc_neg", "cv_pos", "cv_neg", "vs_pos", "vs_neg", "damping")


def _figure(size):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _fmt(v):
    return "–" if v is None or not math.isfinite(v) else f"{100 * v:.2f} %"


def fit_figure(e, run, row):
    """Measured vs replay and the residuals of one log."""
    names = (["y"] if not e.locked else []) + (["pa", "pb"] if e.has_pressures else [])
    fig = _figure((9, 2.0 * 2 * len(names) + 0.8))
    axes = fig.subplots(2 * len(names), 1, sharex=True)
    t = e.log.t - e.log.t[0]
    unit = {"y": (1e3, "mm"), "pa": (1e-5, "bar abs"), "pb": (1e-5, "bar abs")}
    for i, name in enumerate(names):
        f, u = unit[name]
        meas, sim = getattr(e, name), getattr(run, name)
        ax = axes[i]
        ax.plot(t, meas * f, lw=1.0, label="measured")
        ax.plot(t, sim * f, lw=1.0, label="fitted model (exact simulator)")
        ax.set_ylabel(f"{name} [{u}]")
        r_ax = axes[len(names) + i]
        res = (meas - sim) * (1e3 if name == "y" else 1e-3)
        r_ax.plot(t, res, lw=0.6, color="C3")
        r_ax.axhline(0.0, color="k", lw=0.5)
        r_ax.set_ylabel(f"{name} resid. [{'mm' if name == 'y' else 'kPa'}]")
        r_ax.set_title(f"residual {name}: RMS {np.sqrt(np.mean(res ** 2)):.3g} {'mm' if name == 'y' else 'kPa'}",
                       fontsize=8, loc="left")
    n = row["nrmse"]
    axes[0].set_title(f"{e.name}{' (clamped piston)' if e.locked else ''}: replay of the logged commands — NRMSE "
                      + ", ".join(f"{s} {_fmt(n[s])}" for s in names), fontsize=9)
    axes[0].legend(fontsize=8, loc="best")
    axes[-1].set_xlabel("t [s]")
    return fig


#: smallest change of the chamber pressure [Pa] over an edge's window for the edge to be shown
EDGE_MIN_PA = 10e3


def edge_times(e, max_edges: int = 4, after_s: float = 0.04) -> list[tuple[int, int, bool]]:
    """Up to ``max_edges`` (sample, valve, opens) edges of ``e``'s commands, half opening and half
    closing where there are both, spread over the log: edges that stand ``after_s`` without another
    edge of the same valve on either side and where the valve's chamber pressure changes by more
    than :data:`EDGE_MIN_PA` in 20 ms after an opening or at that rate before a closing (module doc)."""
    c = np.asarray(e.valves, dtype=np.int8)
    n_after = int(round(after_s / e.Ts))
    found: dict = {True: [], False: []}
    for i in range(4):
        p = getattr(e, "pa" if i < 2 else "pb") if e.has_pressures else None
        for opens in (True, False):
            ks = np.flatnonzero(np.diff(c[:, i]) > 0 if opens else np.diff(c[:, i]) < 0) + 1
            for k in ks:
                if not (n_after < k and k + n_after < c.shape[0]):
                    continue
                if np.any(np.diff(c[k:k + n_after, i])) or np.any(np.diff(c[k - n_after:k, i])):
                    continue
                if p is None:
                    continue
                if opens:  # the pressure moves within 20 ms
                    ok = abs(float(p[k + 20] - p[k])) > EDGE_MIN_PA
                else:
                    # it was moving in the last 5 ms and turns after the close: the chamber's other valve
                    # stays closed (a mode switch's opening would show its own delay) and the pressure
                    # moves less than half as fast 5-15 ms after (on a free piston the motion goes on
                    # changing it)
                    other = c[k - n_after:k + n_after, i ^ 1]
                    before = abs(float(p[k] - p[k - 10]))
                    ok = (not other.any() and 4.0 * abs(float(p[k] - p[k - 5])) > EDGE_MIN_PA
                          and abs(float(p[k + 15] - p[k + 5])) < 0.5 * before)
                if ok:
                    found[opens].append((int(k), i, opens))
    out = []
    for opens, want in ((True, max_edges - min(max_edges // 2, len(found[False]))), (False, max_edges // 2)):
        f = sorted(found[opens])
        want = min(want, len(f))
        if want:
            out += [f[j] for j in np.unique(np.linspace(0, len(f) - 1, want).round().astype(int))]
    return sorted(out)


def edges_figure(e, run, tau_open: float, tau_close: float):
    """Zoom on valve-opening edges: measured and replayed pressure of the valve's chamber."""
    edges = edge_times(e)
    if not edges or not e.has_pressures:
        return None
    fig = _figure((9, 5.5))
    axes = np.atleast_1d(fig.subplots(2, 2)).ravel()
    for ax, (k, i, opens) in zip(axes, edges):
        name = "pa" if i < 2 else "pb"
        lo, hi = max(k - 5, 0), min(k + 40, e.n)
        t = (np.arange(lo, hi) - k) * e.Ts * 1e3
        ax.plot(t, getattr(e, name)[lo:hi] / 1e3, ".-", ms=3, lw=0.8, label="measured")
        ax.plot(t, getattr(run, name)[lo:hi] / 1e3, lw=1.0, label="fitted model")
        ax.axvline(0.0, color="k", lw=0.8, ls=":", label="command")
        if opens:
            ax.axvline(tau_open * 1e3, color="C2", lw=0.8, ls="--", label=f"τ_open {tau_open * 1e3:.2f} ms")
        else:
            ax.axvline(tau_close * 1e3, color="C4", lw=0.8, ls="--", label=f"τ_close {tau_close * 1e3:.2f} ms")
        ax.legend(fontsize=7, loc="best")
        ax.set_title(f"v{i + 1} {'opens' if opens else 'closes'} at t = {k * e.Ts:.3f} s ({name})", fontsize=8)
        ax.set_xlabel("time from the command [ms]")
        ax.set_ylabel(f"{name} [kPa abs]")
    for ax in axes[len(edges):]:
        ax.set_visible(False)
    fig.suptitle(f"{e.name}: valve edges — the delays show as the lag of the pressure's turn after the command",
                 fontsize=9)
    return fig


def friction_band(result: IdentificationResult, v: np.ndarray, direction: int):
    """The fitted friction force [N] of one branch at speeds ``v`` and its standard error from the
    reported covariance of the free keys (linear propagation, central differences); with the
    friction-law step, the keys' errors without its term and the spread of the curves under the
    other Stribeck exponents, each with its own law, added (:func:`identification.frictionlaw.curve_spread`:
    the law moves the keys along the valley in which ``F(v)`` hardly changes)."""
    import casadi as ca
    from pneumaopt.models import get_model
    model = get_model(result.params.MODEL)
    keys = result.params.keys()
    P = {k: ca.SX.sym(k) for k in keys}
    vs = ca.SX.sym("v")
    f = ca.Function("f", [vs, ca.vertcat(*[P[k] for k in keys])], [model.friction_moving(vs, direction, P)])
    p = result.params.to_vector()
    F = np.array([float(f(x, p)) for x in v])
    free = list(result.free)
    law = result.friction_law if result.friction_law.get("applied") else {}
    s_law = law.get("stderr_law", {})
    se = np.array([np.sqrt(max(result.stderr[k] ** 2 - s_law.get(k, 0.0) ** 2, 0.0)) for k in free])
    cov = np.asarray(result.corr) * np.outer(se, se)
    G = np.zeros((v.size, len(free)))
    for j, k in enumerate(free):
        if k not in FRICTION_KEYS or not np.isfinite(se[j]) or se[j] == 0:
            continue
        h = 1e-6 * max(abs(getattr(result.params, k)), 1e-6)
        q = p.copy()
        i = keys.index(k)
        q[i] += h
        up = np.array([float(f(x, q)) for x in v])
        q[i] -= 2 * h
        dn = np.array([float(f(x, q)) for x in v])
        G[:, j] = (up - dn) / (2 * h)
    ok = np.isfinite(cov).all(axis=1) & np.isfinite(cov).all(axis=0)
    G, cov = G[:, ok], cov[np.ix_(ok, ok)]
    var = np.einsum("ni,ij,nj->n", G, cov, G)
    fam = law.get("directions", {}).get("+y" if direction > 0 else "-y")
    if fam:
        from .frictionlaw import curve_spread
        var = var + curve_spread({k: float(x) for k, x in zip(keys, p)}, fam, np.asarray(v, dtype=float),
                                 "+y" if direction > 0 else "-y", law["exponents"]) ** 2
    return F, np.sqrt(np.maximum(var, 0.0))


def friction_figure(result: IdentificationResult):
    """Friction–velocity curve per direction with its ±2 SE band over a histogram of the speeds."""
    if not any(k in FRICTION_KEYS for k in result.free):
        return None
    speeds = np.concatenate([e.velocity()[e.usable & ~e.rest] for e in result.experiments if not e.locked]
                            or [np.zeros(0)])
    vmax = max(0.2, float(np.percentile(np.abs(speeds), 99.5)) * 1.15 if speeds.size else 1.0)
    fig = _figure((9, 6.5))
    ax, hx = fig.subplots(2, 1, sharex=True, height_ratios=[3, 1.3])
    for d, color in ((1, "C0"), (-1, "C1")):
        v = np.linspace(1e-4, vmax, 160) * d
        F, s = friction_band(result, v, d)
        ax.plot(v, F, color=color, lw=1.4, label=f"fitted friction, {'+' if d > 0 else '−'}y branch")
        ax.fill_between(v, F - 2 * s, F + 2 * s, color=color, alpha=0.25, lw=0,
                        label=f"±2 standard errors (up to ±{2 * s.max():.3g} N)")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.axvline(0.0, color="k", lw=0.5)
    ax.set_ylabel("friction force [N]")
    ax.legend(fontsize=8, loc="best")
    ax.set_title("fitted friction against velocity (the band from the reported covariance; it is determined "
                 "only where the logs have speeds)", fontsize=9)
    if speeds.size:
        hx.hist(speeds, bins=80, range=(-vmax, vmax), color="0.4")
    hx.set_ylabel("samples")
    hx.set_xlabel("velocity [m/s] (Savitzky–Golay from the measured position, moving samples of the free logs)")
    return fig


#: superscripts of the unit text of the parameter fields (``m^2`` -> ``m²``)
_SUPERSCRIPT = {"^2": "²", "^3": "³", "^0.5": "^½", "^-1": "⁻¹"}


def unit_text(unit: str) -> str:
    """A parameter field's unit (its metadata, e.g. ``N*s/m``, ``kg/(Pa*s)``, ``m^2``) as an axis
    label writes it (``N·s/m``, ``kg/(Pa·s)``, ``m²``); ``1`` (dimensionless) stays ``1``."""
    out = str(unit).replace("*", "·")
    for a, b in _SUPERSCRIPT.items():
        out = out.replace(a, b)
    return out


#: a line of the plotted profile is not drawn between neighbours whose λ differ by more than this
#: factor (a wall: the profile between them is not the straight line)
WALL_RATIO = 10.0


def profile_figure(row: dict):
    """The profile of one key: its refits (converged, not converged, refined ends), the χ² threshold,
    the quadratic of the reported error, the interval and, shaded, the final bracket of an end that
    lies in a wall (the end is the bracket's middle);
    the x axis in the key's unit.  No line joins neighbours across a wall (:data:`WALL_RATIO`); λ
    above the plot's top (4× the threshold, or the largest λ if lower) is drawn at the top."""
    fig = _figure((7, 4.5))
    ax = fig.subplots()
    g, s = np.array(row["grid"], dtype=float), np.array(row["stat"], dtype=float)
    ok = np.array(row.get("converged", [True] * g.size), dtype=bool)
    refined = np.array(row.get("refined", [False] * g.size), dtype=bool)
    thr = float(row["threshold"])
    top = max(2.0 * thr, min(float(np.nanmax(s)) if s.size else 1.0, 4.0 * thr)) * 1.05
    shift = row.get("model_form_shift") or 0.0
    # the line: broken at walls and at refits that did not converge
    lo_s, hi_s = np.minimum(s[:-1], s[1:]), np.maximum(s[:-1], s[1:])
    wall = (hi_s > WALL_RATIO * np.maximum(lo_s, 1e-3 * thr)) & (hi_s > thr)
    xs, ys = [], []
    for j in range(g.size):
        if j and (wall[j - 1] or not ok[j] or not ok[j - 1]):
            xs.append(np.nan)
            ys.append(np.nan)
        xs.append(g[j])
        ys.append(min(s[j], top))
    ax.plot(xs, ys, "-", lw=1.0, color="C0", label="profile (others re-fitted)" + (
        f", moved by the model-form correction {shift:+.4g}" if shift else "")
        + (", not drawn across walls" if wall.any() else ""))
    clip = s > top
    for sel, marker, label, kw in (
            (ok & ~refined, "o", "refit", {"color": "C0"}),
            (ok & refined, "D", "refit refining an interval end", {"color": "C2"}),
            (~ok, "x", "refit did not converge (λ an upper bound)", {"color": "C3"})):
        m = sel & ~clip
        if m.any():
            ax.plot(g[m], s[m], marker, ms=4, ls="none", label=label, **kw)
        m = sel & clip
        if m.any():
            ax.plot(g[m], np.full(m.sum(), top / 1.05), "^", ms=5, ls="none", color=kw["color"],
                    label=f"{label}, λ above the plot")
    if row["stderr"] and math.isfinite(row["stderr"]) and row["stderr"] > 0:
        x = np.linspace(g.min(), g.max(), 200)
        ax.plot(x, ((x - row["value"]) / row["stderr"]) ** 2, "--", lw=0.8, color="0.5",
                label="quadratic from the reported SE")
    ax.axhline(thr, color="C3", lw=0.8, label="χ²₁ 95 % (3.84)")
    for side in ("lower", "upper"):
        if row[side] is not None:
            ax.axvline(row[side], color="C2", lw=0.8)
        br = row.get(f"{side}_bracket")
        if br and row[side] not in br:   # an end in a bracket's middle (a wall), not at a refit
            ax.axvspan(min(br), max(br), color="C2", alpha=0.15, lw=0)
    unit = unit_text(row.get("unit", "")) if row.get("unit") else "unit unknown"
    lo = "unbounded" if row["lower"] is None else f"{row['lower']:.5g}"
    hi = "unbounded" if row["upper"] is None else f"{row['upper']:.5g}"
    ax.set_title(f"profile likelihood of {row['key']}: 95 % interval [{lo}, {hi}] {unit}", fontsize=9)
    ax.set_xlabel(f"{row['key']} [{unit}]")
    ax.set_ylabel("λ = 2Δf · var_curv / var_robust")
    ax.set_ylim(0, top)
    ax.legend(fontsize=7, loc="best")
    return fig


def write_report(result: IdentificationResult, folder: Path) -> list[str]:
    """All figures and ``validation.csv`` in ``folder`` (see the module doc); the paths written."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []

    def save(fig, name):
        if fig is not None:
            out = folder / name
            atomic.save_figure(fig, out, dpi=110)
            written.append(str(out))

    p = result.params
    for e, run, row in zip(result.experiments, result.replays, result.validation):
        stem = Path(e.name).stem
        save(fit_figure(e, run, row), f"fit_{stem}.png")
        save(edges_figure(e, run, p.tau_open, p.tau_close), f"edges_{stem}.png")
    save(friction_figure(result), "friction.png")
    for row in result.profiles:
        save(profile_figure(row), f"profile_{row['key']}.png")
    lines = ["log,samples,locked,nrmse_y,nrmse_pa,nrmse_pb"]
    for row in result.validation:
        n = row["nrmse"]
        cells = ["" if n[s] is None or not math.isfinite(n[s]) else repr(n[s]) for s in ("y", "pa", "pb")]
        lines.append(f"{row['name']},{row['samples']},{str(row['locked']).lower()}," + ",".join(cells))
    atomic.write_text(folder / "validation.csv", "\n".join(lines) + "\n")
    written.append(str(folder / "validation.csv"))
    return written
