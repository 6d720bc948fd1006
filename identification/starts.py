"""Starting values by equation error, and the valve delays on the sample grid.

Valves and delays.  With the measured pressures (the sensors' low-pass undone to first order,
``p ≈ p_f + ṗ_f/ω_c``, then Savitzky–Golay smoothed), the mass flow into each chamber over a
sampling period follows from the chamber equation of the model::

    m_a = (V_a·ṗ_a + γ·p_a·A_a·v) / (γ·R·T)       (and likewise for chamber B)

The valve flows are linear in the flow coefficients (each branch of qi2019's laws carries exactly
one of c_fill, c_dis, c_choked; lin2021's carries cs_rho), so for given delays the coefficients are
a linear least-squares fit of ``m_a, m_b`` to the valves' open fractions times the flow laws
evaluated with unit coefficients (the model's own ``flows`` function).  The delays are searched on
the sample grid — every pair of whole-sample delays up to :data:`MAX_DELAY_SAMPLES` — and the pair
with the smallest residual wins.  docs/design.md §3.3's rule (open at ``t`` when the command was on at both
``t − τ_open`` and ``t − τ_close``) is symmetric in the two delays — swapping them gives the same
valve — so the pair is ordered ``τ_open ≥ τ_close`` (as on both papers' valves) here and in the
refinement's bounds.

Friction.  While the piston moves, the force balance ``F_f = p_a·A_a − p_b·A_b + F_ext − M·a``
(acceleration from a Savitzky–Golay second derivative of the position) gives the friction force;
per direction the Stribeck law is linear in (F_c, F_s − F_c, C_v) for a given Stribeck velocity,
which is searched on a logarithmic grid.  lin2021's damping is the least-squares slope.
"""
from __future__ import annotations

import casadi as ca
import numpy as np
from scipy.signal import savgol_filter

from pneumaopt.models import GAMMA, R_AIR, get_model
from pneumaopt.valves import open_fractions

from .experiments import Experiment

#: largest delay of the grid search [samples]
MAX_DELAY_SAMPLES = 12
#: flow coefficients per model (linear in the flows)
FLOW_KEYS = {"qi2019": ("c_fill", "c_dis", "c_choked"), "lin2021": ("cs_rho",)}
#: weight of the pull of the friction starts towards the plant file's values (see friction_starts)
RIDGE = 1e-2
#: fewest moving samples per direction for a friction estimate
MIN_MOVING = 50


def _true_pressure(p: np.ndarray, Ts: float, wc: float) -> np.ndarray:
    """The chamber pressure with the sensor low-pass undone to first order (smoothed)."""
    ps = savgol_filter(p, 9, 2)
    if wc > 0:
        ps = ps + savgol_filter(p, 9, 2, deriv=1, delta=Ts) / wc
        ps = savgol_filter(ps, 9, 2)
    return ps


def _lowpass(x: np.ndarray, Ts: float, wc: float) -> np.ndarray:
    """The sensors' first-order low-pass applied to per-period rates (columns of ``x``)."""
    if wc <= 0:
        return x
    from scipy.signal import lfilter
    a = 1.0 - np.exp(-wc * Ts)
    return lfilter([a], [1.0, a - 1.0], x, axis=0)


def _rate_regression(params, e: Experiment, flow_keys):
    """Per period and chamber: the measured (filtered) pressure rate ``b`` (n, 2), the known motion
    term already moved into it, and the rate each unit flow coefficient gives per valve before the
    filter ``R`` (n, 4, n_coef).  The filter is applied to the regressors (it is linear), so the
    pressure data are not differentiated more than once."""
    model = get_model(params.MODEL)
    P = params.to_dict()
    keys = params.keys()
    pa_f = savgol_filter(e.pa, 7, 2)
    pb_f = savgol_filter(e.pb, 7, 2)
    pa = _true_pressure(e.pa, e.Ts, e.wc)
    pb = _true_pressure(e.pb, e.Ts, e.wc)
    pa_m, pb_m = 0.5 * (pa[:-1] + pa[1:]), 0.5 * (pb[:-1] + pb[1:])
    b = np.stack([np.diff(pa_f), np.diff(pb_f)], axis=1) / e.Ts
    y = savgol_filter(e.y, 9, 2)
    ym = 0.5 * (y[:-1] + y[1:])
    v = np.zeros_like(ym) if e.locked else np.diff(y) / e.Ts
    va = P["area_a"] * ym + P["v_dead_a"]
    vb = P["area_b"] * (P["stroke"] - ym) + P["v_dead_b"]
    k = GAMMA * R_AIR * P["temperature"]
    motion = np.stack([-GAMMA * pa_m * P["area_a"] * v / va, GAMMA * pb_m * P["area_b"] * v / vb], axis=1)
    b = b - _lowpass(motion, e.Ts, e.wc)
    X = np.stack([ym, v, pa_m, pb_m])
    flows = ca.Function("fl", [model.x, model.p], [ca.vertcat(*model.flows(model.x, model.p))])
    feats = []
    for c in flow_keys:
        pv = params.to_vector()
        for cc in flow_keys:
            pv[keys.index(cc)] = 1.0 if cc == c else 0.0
        feats.append(np.asarray(flows.map(X.shape[1])(X, pv)))  # (4, n)
    F = np.stack(feats, axis=2).transpose(1, 0, 2)  # (n, 4, n_coef)
    scale = np.stack([k / va, k / va, k / vb, k / vb], axis=1)
    return b, F * scale[:, :, None]


def valve_starts(params, experiments: list[Experiment]) -> tuple[dict, dict]:
    """Flow coefficients and delays (whole samples) by equation error; returns (values, info)."""
    flow_keys = FLOW_KEYS[params.MODEL]
    data = []
    for e in experiments:
        if not e.has_pressures:
            continue
        b, R = _rate_regression(params, e, flow_keys)
        n = b.shape[0]
        ok = np.zeros(n, dtype=bool)
        ok[10: n - 10] = True
        ok &= e.usable[:-1] & e.usable[1:]
        data.append((e, b, R, ok))
    best = None
    Ts = experiments[0].Ts
    for no in range(MAX_DELAY_SAMPLES + 1):
        for nc in range(no + 1):  # the rule is symmetric in the two delays: order them (see below)
            A_rows, b_rows = [], []
            for e, b, R, ok in data:
                U = open_fractions(e.valves, e.Ts, no * e.Ts, nc * e.Ts, e.Ts, 0, e.n - 1)
                # chamber A: u1·m1 − u2·m2;  chamber B: u3·m3 − u4·m4 (as pressure rates), filtered
                fa = _lowpass(U[:, 0, None] * R[:, 0] - U[:, 1, None] * R[:, 1], e.Ts, e.wc)
                fb = _lowpass(U[:, 2, None] * R[:, 2] - U[:, 3, None] * R[:, 3], e.Ts, e.wc)
                A_rows += [fa[ok], fb[ok]]
                b_rows += [b[ok, 0], b[ok, 1]]
            A, bb = np.concatenate(A_rows), np.concatenate(b_rows)
            if A.shape[0] < 4 * len(flow_keys):
                continue
            col = np.maximum(np.abs(A).max(axis=0), 1e-300)
            coef, *_ = np.linalg.lstsq(A / col, bb, rcond=None)
            coef = coef / col
            res = float(np.sum((A @ coef - bb) ** 2))
            if best is None or res < best[0]:
                best = (res, no, nc, coef)
    if best is None:
        return {}, {"delay_grid": None}
    _, no, nc, coef = best
    out = {k: float(c) for k, c in zip(flow_keys, coef)}
    out["tau_open"], out["tau_close"] = no * Ts, nc * Ts
    return out, {"delay_grid_samples": [int(no), int(nc)]}


def friction_starts(params, experiments: list[Experiment]) -> dict:
    """Friction parameters from the force balance while the piston moves (empty when the data
    hold too little motion in a direction)."""
    P = params.to_dict()
    F_all, v_all = [], []
    for e in experiments:
        if e.locked or not e.has_pressures or e.n < 40:
            continue
        v = savgol_filter(e.y, 11, 3, deriv=1, delta=e.Ts)
        a = savgol_filter(e.y, 11, 3, deriv=2, delta=e.Ts)
        pa = _true_pressure(e.pa, e.Ts, e.wc)
        pb = _true_pressure(e.pb, e.Ts, e.wc)
        F = pa * P["area_a"] - pb * P["area_b"] + P["f_ext"] - P["mass"] * a
        ok = e.usable & ~e.rest
        ok[:20], ok[-20:] = False, False
        F_all.append(F[ok])
        v_all.append(v[ok])
    if not F_all:
        return {}
    F, v = np.concatenate(F_all), np.concatenate(v_all)
    out: dict[str, float] = {}
    if params.MODEL == "lin2021":
        m = np.abs(v) > 0.005
        if m.sum() >= MIN_MOVING:
            out["damping"] = float(max(np.dot(F[m], v[m]) / np.dot(v[m], v[m]), 0.0))
        return out
    for sign, suf in ((1, "pos"), (-1, "neg")):
        m = sign * v > 0.01
        if m.sum() < MIN_MOVING:
            continue
        vv, ff = sign * v[m], sign * F[m]  # both positive in the direction of motion
        # the Stribeck terms are nearly collinear when F_s is close to F_c: a weak pull towards the
        # plant file's values (weight RIDGE per sample and coefficient, in units of 1 N) keeps the
        # start sensible where the data cannot decide
        prior = np.array([P[f"fc_{suf}"], P[f"fs_{suf}"] - P[f"fc_{suf}"], P[f"cv_{suf}"]])
        colsc = np.array([1.0, 1.0, max(np.abs(vv).max(), 1e-3)])
        lam = np.sqrt(RIDGE * vv.size)
        best = None
        for vs in np.geomspace(0.05, 2.0, 40):
            A = np.stack([np.ones_like(vv), np.exp(-(vv / vs) ** 2), vv], axis=1)
            Aa = np.vstack([A, lam * np.diag(1.0 / colsc) * colsc])
            bb = np.concatenate([ff, lam * prior])
            coef, *_ = np.linalg.lstsq(Aa, bb, rcond=None)
            res = float(np.sum((Aa @ coef - bb) ** 2))
            if best is None or res < best[0]:
                best = (res, vs, coef)
        _, vs, (fc, dfs, cv) = best
        out[f"fc_{suf}"] = float(max(fc, 1.0))
        out[f"fs_{suf}"] = float(max(fc + dfs, 1.0))
        out[f"cv_{suf}"] = float(max(cv, 0.0))
        out[f"vs_{suf}"] = float(vs)
    return out


#: the residual without a delay must exceed the best one by this factor for a delay to be taken
DELAY_GAIN = 1.3
#: candidate extra pressure-sensor delays of :func:`pressure_delay_estimate` [s] (negative: the
#: pressures lead the declared filter, as a discrete filter at the sampling rate does)
DELAY_GRID = np.arange(-1.0e-3, 3.01e-3, 0.25e-3)


def _analog_lowpass(wc: float, Ts: float):
    """``(b, a)`` of the declared first-order analog low-pass sampled exactly for a signal linear
    between its samples (first-order hold).  The recursion ``y_k = y_(k-1) + α(x_k − y_(k-1))``
    leads the analog filter by about half a sample (0.45 ms at 95 Hz and 1 kHz), and the delay
    estimated with it came out that much too long."""
    from scipy.signal import cont2discrete
    b, a, _ = cont2discrete(([wc], [1.0, wc]), Ts, method="foh")
    return np.ravel(b), np.ravel(a)


def pressure_delay_estimate(params, experiments: list[Experiment], lag_s: float | None = None) -> dict:
    """How much later than the declared filter the measured pressures follow the motion, from
    the force balance of the logs with the piston free (the encoder has no lag; a valve delay
    moves pressures and motion together, so only a lag of the pressure sensors shifts one against
    the other).

    For each candidate delay ``d`` (:data:`DELAY_GRID`) the measured pressure force
    ``A_a·p_a − A_b·p_b`` is regressed on ``M·a + F_f(v)`` taken ``d`` earlier and passed through
    the declared first-order filter, with ``F_f`` per direction linear in (1, v, exp(−(v/0.3)²)):
    the delay with the smallest residual (refined by a parabola through its neighbours) wins, if it
    explains the balance :data:`DELAY_GAIN` times better than none.
    Returns ``{"delay_s", "best_s", "residual_n": {d: rms}}`` (``best_s``: the best delay whatever
    its gain, a starting value for a fitted delay); empty without a free log with pressures.
    ``lag_s``: the time constant [s] of the filter of the logs that declare one, instead of the
    declared one (the lag the clamped logs show: a filter 30 % off the declared cut-off looks like
    a delay of -0.2 / +0.6 ms through the declared one)."""
    from scipy.signal import lfilter
    P = params.to_dict()
    rows = []
    for e in experiments:
        if e.locked or not e.has_pressures or e.n < 200:
            continue
        y = e.y
        v = savgol_filter(y, 11, 3, deriv=1, delta=e.Ts)
        a = savgol_filter(y, 11, 3, deriv=2, delta=e.Ts)
        fp = savgol_filter(e.pa * P["area_a"] - e.pb * P["area_b"], 5, 2)
        ok = e.usable & ~e.rest & (np.abs(v) > 0.02)
        ok[:30], ok[-30:] = False, False
        rows.append((e, v, a, fp, ok))
    if not rows or sum(int(r[4].sum()) for r in rows) < 400:
        return {}
    res = {}
    for d in DELAY_GRID:
        A_all, b_all = [], []
        for e, v, a, fp, ok in rows:
            t = np.arange(e.n) * e.Ts
            vd = np.interp(t - d, t, v)
            ad = np.interp(t - d, t, a)
            pos, neg = vd > 0, vd < 0
            basis = [pos * 1.0, pos * vd, pos * np.exp(-(vd / 0.3) ** 2),
                     neg * 1.0, neg * vd, neg * np.exp(-(vd / 0.3) ** 2), np.ones_like(vd)]
            X = np.stack([P["mass"] * ad] + basis, axis=1)
            if e.wc > 0:
                X = lfilter(*_analog_lowpass(e.wc if lag_s is None else 1.0 / lag_s, e.Ts), X, axis=0)
            A_all.append(X[ok, 1:])
            b_all.append(fp[ok] - X[ok, 0])
        A, b = np.concatenate(A_all), np.concatenate(b_all)
        coef, *_ = np.linalg.lstsq(A, b, rcond=None)
        res[float(d)] = float(np.sqrt(np.mean((A @ coef - b) ** 2)))
    ds = np.array(list(res))
    r = np.array([res[d] for d in ds])
    i = int(np.argmin(r))
    best = float(ds[i])
    if 0 < i < len(ds) - 1:
        den = r[i - 1] - 2 * r[i] + r[i + 1]
        if den > 0:
            best += 0.5 * (r[i - 1] - r[i + 1]) / den * (ds[1] - ds[0])
    raw = best
    # a delay is taken only where it explains the force balance clearly better than none: on the
    # check logs a correct declaration left 1.81 N at 0 and at best, a discrete filter 2.26 N at 0
    # against 2.15 N at -0.25 ms, a 1 ms converter delay 2.49 against 1.60 N
    zero = int(np.argmin(np.abs(ds)))
    if r[zero] < DELAY_GAIN * r[i]:
        best = 0.0
    return {"delay_s": best, "best_s": raw, "residual_n": res}
