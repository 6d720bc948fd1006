"""Profile-likelihood intervals of chosen keys (``identify --profile KEYS``).

For a key ``k`` the fit is repeated with ``k`` held at each value of a grid around its estimate and
every other free parameter and node state re-optimised (warm-started from the neighbouring grid
point).  The profile statistic is

    λ(k) = 2·(f(k) − f̂) · var_curv(k) / var_robust(k)

with ``f`` the fit's objective (soft-L1 residuals in their scales plus any priors), ``var_curv``
the curvature-only variance of ``k`` (the inverse of the objective's Gauss–Newton matrix, node states
eliminated) and ``var_robust`` the reported block-sandwich variance.  The scaling is what makes the
profile use the *same* robust scaling as the reported standard errors: where the objective is
quadratic in ``k``, ``λ = ((k − k̂)/SE)²`` with ``SE`` the reported error, and the interval
``λ ≤ χ²₁(0.95) = 3.84`` is exactly ``k̂ ± 1.96·SE``.  Where it is not quadratic (a flat valley,
a bound, a second minimum), the profile shows it and the interval follows the profile, not the
parabola.  (An unscaled likelihood ratio would assume independent residuals: it gives intervals as
narrow as the white-noise errors, 5–20× too narrow on the shipped logs.)

The grid steps by :data:`STEP_SE` reported standard errors outwards on each side until λ exceeds the
threshold by :data:`OVERSHOOT` or :data:`MAX_STEPS` steps are taken or the key's bound is reached;
an end is then reported as open (``None``) with the last value tried.  The interval's ends are
interpolated linearly in the signed root ``±√λ`` (linear in ``k`` where the profile is quadratic).
"""
from __future__ import annotations

import numpy as np

from .problem import WARM_START, MultipleShooting

#: the threshold of λ: χ²₁ at 95 %
CHI2_95 = 3.841458820694124
#: grid step in reported standard errors (the ends are interpolated in √λ, exact where the profile
#: is quadratic, so a coarse grid loses little)
STEP_SE = 1.0
#: steps per side at most (8 standard errors)
MAX_STEPS = 8
#: a side ends once λ exceeds the threshold by this factor
OVERSHOOT = 1.5


def profile_keys(prob: MultipleShooting, w: np.ndarray, keys, stderr: dict, var_curv: dict, var_robust: dict,
                 prior: dict | None = None) -> list[dict]:
    """Profiles of ``keys`` (free keys of ``prob``) around the solution ``w``; one dict per key
    (see :func:`_profile_one`)."""
    return [_profile_one(prob, w, k, stderr[k], var_curv[k], var_robust[k], prior or {}) for k in keys]


def _profile_one(prob: MultipleShooting, w: np.ndarray, key: str, se: float, vc: float, vr: float,
                 prior: dict) -> dict:
    theta, Z = prob.unpack(w)
    i = prob.free.index(key)
    k_hat = float(theta[i])
    lo_b, hi_b = (float(b) for b in prob.bounds[i])
    others = [k for k in prob.free if k != key]
    row = {"key": key, "value": k_hat, "stderr": float(se), "threshold": CHI2_95, "level": 0.95,
           "scale_factor": float(vr / vc) if vc > 0 and np.isfinite(vr) else None,
           "quadratic": _quadratic(k_hat, se), "grid": [k_hat], "stat": [0.0],
           "status": ["estimate"], "lower": None, "upper": None, "lower_open": True, "upper_open": True,
           "note": ""}
    if not (np.isfinite(se) and se > 0 and vc > 0 and np.isfinite(vr) and vr > 0):
        row["note"] = "no finite standard error: the profile needs its scale"
        return row
    kappa = vr / vc
    f_hat = prob.value(w)[0]
    params = prob.params.replace(**{k: float(v) for k, v in zip(prob.free, theta)})
    sub_bounds = {k: tuple(prob.bounds[prob.free.index(k)]) for k in others}
    delay = {key: (max(lo_b, k_hat - (MAX_STEPS + 1) * STEP_SE * se), min(hi_b, k_hat + (MAX_STEPS + 1) * STEP_SE * se))} \
        if key.startswith("tau") else None
    sub_prior = {k: v for k, v in prior.items() if k != key}
    sub = MultipleShooting(params, others, sub_bounds, prob.exps, prob.options, prior=sub_prior, delay_ranges=delay,
                           lag=prob.lag_held(w), sensor_delay=prob.delay_held(w))  # the fitted sensor chain held
    th_o = np.array([theta[prob.free.index(k)] for k in others])
    pk = prior.get(key)
    pts = []
    for side in (-1, 1):
        th_w, Z_w = th_o.copy(), Z.copy()
        for j in range(1, MAX_STEPS + 1):
            v = k_hat + side * j * STEP_SE * se
            hit = v <= lo_b if side < 0 else v >= hi_b
            v = min(max(v, lo_b), hi_b)
            sub.set_held(key, v)
            th, Zs, st, ws = sub.solve(th_w, Z_w, nodes_first=False, ipopt=WARM_START)
            f = sub.value(ws)[0] + (0.5 * ((v - pk[0]) / pk[1]) ** 2 if pk else 0.0)
            if np.all(np.isfinite(th)) and np.isfinite(f):
                th_w, Z_w = th, Zs
            stat = 2.0 * (f - f_hat) / kappa
            pts.append((v, stat, str(st.get("return_status", "unknown"))))
            if stat > OVERSHOOT * CHI2_95 or hit:
                break
    pts.sort()
    grid = [p[0] for p in pts] + [k_hat]
    stat = [p[1] for p in pts] + [0.0]
    status = [p[2] for p in pts] + ["estimate"]
    order = np.argsort(grid)
    g, s = np.array(grid)[order], np.array(stat)[order]
    row["grid"] = g.tolist()
    row["stat"] = s.tolist()
    row["status"] = [status[o] for o in order]
    if s.min() < -1e-6 * CHI2_95:
        j = int(np.argmin(s))
        row["note"] = (f"the profile found a lower objective at {key} = {g[j]:.6g} than at the estimate "
                       f"(λ = {s[j]:.3g}): the fit stopped short of its optimum")
    c = int(np.flatnonzero(g == k_hat)[0])
    root = np.sign(g - k_hat) * np.sqrt(np.maximum(s, 0.0))
    t = np.sqrt(CHI2_95)
    for side, name in ((-1, "lower"), (1, "upper")):
        idx = range(c - 1, -1, -1) if side < 0 else range(c + 1, g.size)
        prev = c
        for j in idx:
            if abs(root[j]) >= t:
                a, b = abs(root[prev]), abs(root[j])
                x = g[prev] + (g[j] - g[prev]) * (t - a) / (b - a) if b > a else g[j]
                row[name], row[f"{name}_open"] = float(x), False
                break
            prev = j
        else:
            row[name] = None
    return row


def _quadratic(value: float, se: float) -> list:
    """The 95 % interval of a quadratic profile: ``value ± 1.96·SE``."""
    return [value - 1.959964 * se, value + 1.959964 * se]


def centre(profiles: list, estimate: dict, stderr: dict) -> list:
    """Move each profile (computed about the fit's optimum) onto the reported ``estimate``: where
    the model-form step corrected a key (:mod:`identification.modelform`), the reported value is the
    optimum minus the fit model's bias, and a profile left at the optimum showed its minimum and
    interval beside the value reported (fc_neg: minimum 88.1, reported 91.5).  The grid, the ends
    and the quadratic interval move by the same correction (``model_form_shift``); the profile's
    width stays the statistical one (the reported error also counts the bias's size)."""
    for row in profiles:
        d = float(estimate[row["key"]]) - float(row["value"])
        row["model_form_shift"] = d
        if d == 0.0:
            continue
        row["value"] = float(estimate[row["key"]])
        row["grid"] = [float(g) + d for g in row["grid"]]
        for side in ("lower", "upper"):
            if row[side] is not None:
                row[side] = float(row[side]) + d
        se = float(stderr[row["key"]])
        row["quadratic"] = _quadratic(row["value"], se)
    return profiles
