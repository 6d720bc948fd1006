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
an end is then reported as open (``None``) with the last value tried.

**Interval ends by refinement, not interpolation.**  Between the last grid point inside the
threshold and the first one outside it, the end is found by further refits (:func:`refine_end`,
each warm-started from the inner end of the bracket, so the refits stay on the estimate's branch):
a secant step in the signed root ``±√λ`` (exact where the profile is quadratic: one refit), and
bisection where the bracket's ends differ in ``√λ`` by more than :data:`STEEP` times the
quadratic's slope (a wall: a refit jumping to another branch, or λ rising by orders of magnitude
between neighbours, where an interpolation put the end anywhere in the bracket) or where a secant
step did not halve the bracket.  It stops when ``|√λ − √χ²| ≤`` :data:`ROOT_TOL` at a refit (λ
within ±0.04 of 3.84; where the profile is quadratic, the end within 0.01 SE) or when the bracket
is narrower than :data:`END_TOL_SE` standard errors (the end is then the bracket's middle, within
half that), after :data:`MAX_REFINE` refits at most (then the bracket is reported as it is, and
the note says so).  The refits join the profile's points (``refined``).

**Non-converged refits** (IPOPT did not report success) are marked per point (``converged``); their
λ is an upper bound of the profile there (the objective was not minimised).  An end that rests on
one is named in the note.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from pneumaopt.results import solver_succeeded

from .problem import WARM_START, MultipleShooting

#: the threshold of λ: χ²₁ at 95 %
CHI2_95 = 3.841458820694124
#: grid step in reported standard errors (the ends are refined between grid points, so a coarse
#: grid loses nothing but the shape between its points)
STEP_SE = 1.0
#: steps per side at most (8 standard errors)
MAX_STEPS = 8
#: a side ends once λ exceeds the threshold by this factor
OVERSHOOT = 1.5
#: an end is accepted at a refit whose ``|√λ − √χ²|`` is at most this (see the module doc)
ROOT_TOL = 0.01
#: ... or once its bracket is narrower than this many reported standard errors
END_TOL_SE = 0.05
#: a bracket whose ends differ in √λ by more than this times the quadratic profile's slope (1/SE)
#: is bisected, not interpolated: a wall
STEEP = 4.0
#: refits per interval end at most (bisection alone takes 5 from a bracket of 1 SE to END_TOL_SE)
MAX_REFINE = 10


@dataclasses.dataclass
class ProfilePoint:
    """One refit of a profile: the held value ``v`` [the key's unit], its statistic ``stat`` (λ),
    the solver's ``status``, whether it ``converged``, whether it was a ``refined`` end's refit, and
    the solution ``warm`` to start neighbouring refits from (opaque to this module)."""

    v: float
    stat: float
    status: str
    converged: bool
    refined: bool = False
    warm: object = None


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
    row = {"key": key, "unit": prob.params.meta(key)["unit"], "value": k_hat, "stderr": float(se),
           "threshold": CHI2_95, "level": 0.95,
           "scale_factor": float(vr / vc) if vc > 0 and np.isfinite(vr) else None,
           "quadratic": _quadratic(k_hat, se), "grid": [k_hat], "stat": [0.0],
           "status": ["estimate"], "converged": [True], "refined": [False], "lower": None, "upper": None,
           "lower_open": True, "upper_open": True, "lower_bracket": None, "upper_bracket": None,
           "end_tolerance": {"root": ROOT_TOL, "stderr": END_TOL_SE}, "note": ""}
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

    def evaluate(v: float, warm) -> ProfilePoint:
        sub.set_held(key, v)
        th, Zs, st, ws = sub.solve(warm[0], warm[1], nodes_first=False, ipopt=WARM_START)
        f = sub.value(ws)[0] + (0.5 * ((v - pk[0]) / pk[1]) ** 2 if pk else 0.0)
        ok = bool(np.all(np.isfinite(th)) and np.isfinite(f))
        return ProfilePoint(v, 2.0 * (f - f_hat) / kappa, str(st.get("return_status", "unknown")),
                            ok and solver_succeeded(st), warm=(th, Zs) if ok else warm)

    row.update(profile_points(evaluate, k_hat, float(se), lo_b, hi_b, (th_o, Z)))
    return row


def profile_points(evaluate, k_hat: float, se: float, lo_b: float, hi_b: float, warm0) -> dict:
    """The profile of one key from its refits: ``evaluate(v, warm) -> ProfilePoint`` refits with the
    key held at ``v`` starting from ``warm`` (``warm0`` the estimate's solution); ``k_hat`` the
    estimate, ``se`` its reported standard error, ``(lo_b, hi_b)`` its bounds.  Returns the row's
    fields: ``grid``, ``stat``, ``status``, ``converged``, ``refined`` (sorted by value, the
    estimate included), ``lower``/``upper`` (None when open), ``*_open``, ``*_bracket`` (the final
    bracket ``[inside, outside]`` of a refined end) and ``note`` (see the module doc)."""
    est = ProfilePoint(k_hat, 0.0, "estimate", True, warm=warm0)
    sides = {}
    for side in (-1, 1):
        pts, warm = [], warm0
        for j in range(1, MAX_STEPS + 1):
            v = k_hat + side * j * STEP_SE * se
            hit = v <= lo_b if side < 0 else v >= hi_b
            v = min(max(v, lo_b), hi_b)
            p = evaluate(v, warm)
            warm = p.warm
            pts.append(p)
            if p.stat > OVERSHOOT * CHI2_95 or hit:
                break
        sides[side] = pts
    out = {"lower": None, "upper": None, "lower_open": True, "upper_open": True,
           "lower_bracket": None, "upper_bracket": None}
    notes, extra = [], []
    t = np.sqrt(CHI2_95)
    for side, name in ((-1, "lower"), (1, "upper")):
        inner = est
        for p in sides[side]:   # the first crossing of the threshold outwards from the estimate
            if np.sqrt(max(p.stat, 0.0)) >= t:
                x, bracket, refits, done = refine_end(evaluate, inner, p, se)
                extra += refits
                out[name], out[f"{name}_open"], out[f"{name}_bracket"] = float(x), False, [float(b) for b in bracket]
                if not done:
                    notes.append(f"the {name} end was not resolved within {MAX_REFINE} refits (it lies in "
                                 f"[{min(bracket):.6g}, {max(bracket):.6g}])")
                shaky = [q for q in [inner, p] + refits if not q.converged
                         and min(bracket) <= q.v <= max(bracket)]
                if shaky:
                    notes.append(f"the {name} end rests on a refit that did not converge ({shaky[0].status} at "
                                 f"{shaky[0].v:.6g}: λ there is an upper bound, the end may lie further out)")
                break
            inner = p
    pts = sorted([est] + sides[-1] + sides[1] + extra, key=lambda q: q.v)
    g = np.array([q.v for q in pts])
    s = np.array([q.stat for q in pts])
    out.update(grid=g.tolist(), stat=s.tolist(), status=[q.status for q in pts],
               converged=[bool(q.converged) for q in pts], refined=[bool(q.refined) for q in pts])
    if s.min() < -1e-6 * CHI2_95:
        j = int(np.argmin(s))
        notes.insert(0, f"the profile found a lower objective at {g[j]:.6g} than at the estimate "
                        f"(λ = {s[j]:.3g}): the fit stopped short of its optimum")
    bad = sum(not q.converged for q in pts)
    if bad:
        notes.append(f"{bad} of {len(pts) - 1} refits did not converge (marked in the profile)")
    out["note"] = "; ".join(notes)
    return out


def refine_end(evaluate, inner: ProfilePoint, outer: ProfilePoint, se: float):
    """The interval end between ``inner`` (λ below χ²) and ``outer`` (λ at or above it) by refits
    (see the module doc); returns ``(end, [inside, outside], refits, resolved)``."""
    t = np.sqrt(CHI2_95)

    def r(q):
        return np.sqrt(max(q.stat, 0.0)) - t

    a, b = inner, outer
    refits = []
    secant_ok = True
    for _ in range(MAX_REFINE + 1):
        if r(b) <= ROOT_TOL:
            return b.v, [a.v, b.v], refits, True
        if -r(a) <= ROOT_TOL:
            return a.v, [a.v, b.v], refits, True
        width = abs(b.v - a.v)
        if width <= END_TOL_SE * se:
            return 0.5 * (a.v + b.v), [a.v, b.v], refits, True
        if len(refits) == MAX_REFINE:
            break
        ra, rb = r(a), r(b)
        steep = (rb - ra) > STEEP * width / se
        x = 0.5 * (a.v + b.v) if steep or not secant_ok else a.v + (b.v - a.v) * (-ra) / (rb - ra)
        q = evaluate(x, a.warm)
        q.refined = True
        refits.append(q)
        if r(q) < 0:
            a = q
        else:
            b = q
        secant_ok = abs(b.v - a.v) <= 0.5 * width
    return 0.5 * (a.v + b.v), [a.v, b.v], refits, False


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
            if row.get(f"{side}_bracket"):
                row[f"{side}_bracket"] = [float(b) + d for b in row[f"{side}_bracket"]]
        se = float(stderr[row["key"]])
        row["quadratic"] = _quadratic(row["value"], se)
    return profiles
