"""The uncertainty due to the friction law's form: the fit refitted under other Stribeck exponents.

The fit model's friction is the paper's law (Qi, Bone & Zhang 2019, eq. 19) with a Stribeck term
``exp(−(|v|/vs)²)``.  A bench's friction need not have that shape: other exponents are common in the
literature, and a LuGre law has the same steady state with other dynamics.  When the shape differs,
the fit trades ``fc``, ``cv`` and ``vs`` of a direction along the valley in which ``F(v)`` over the
logs' speeds hardly moves, far beyond their statistical errors: on the check plant's 22 s logs
(:mod:`identification.altplant`) with an exponent of 1.8, fc_neg came out −15 %, vs_neg −9 % and
cv_neg +78 %, with reported errors of 1–15 %.  Neither the statistical errors nor the model-form step
(:mod:`identification.modelform`, whose replays use the fit's own law) can see that.

What this module does (the exponent ``δ`` of the Stribeck term as a nuisance parameter of the law):

1. the friction keys alone are refitted under the family of laws ``δ ∈`` :data:`FAMILY` in both
   directions (the fit model with another exponent, :class:`identification.shooting.StribeckLaw`),
   every other key, the sensor chain and the shooting nodes held at or started from the fit, on
   the logs with the piston free, :data:`MAX_ITER` warm-started IPOPT iterations at most each
   (the middle member, δ = 2, is the fit itself);
2. per direction, the objective over the family (the intervals in which the data move that way) is
   a profile ``f(δ)``; its curvature ``H``, scaled as the reported errors are (``κ``, the block
   sandwich's variance over the curvature-only one of that direction's friction keys, as the
   profile likelihood of :mod:`identification.profile` does), is the logs' precision of the
   exponent, combined with a prior ``δ − 2 ~ N(0,`` :data:`PRIOR_SD` ``²)``:
   ``sd = (H/κ + 1/PRIOR_SD²)^(−½)``;
3. each friction key is a parabola ``θ(δ) = θ(2) + θ'·x + ½θ''·x²`` (``x = δ − 2``) through its
   three values; with ``x ~ N(0, sd²)`` its root-mean-square departure from ``θ(2)``,
   ``√(θ'²·sd² + ¾·θ''²·sd⁴)``, is the key's friction-law standard error; it joins the reported
   error (``SE² = stat² + model-form² + law²``) and the covariance as the two directions ``θ'·sd``
   and ``√¾·θ''·sd²``;
4. the friction band ``F(v)`` over the logs' speeds (:func:`curve_spread`,
   :mod:`identification.identifiability`) gets the spread of the refits' curves, each with its own
   exponent: the law changes the keys along the valley in which ``F(v)`` hardly moves, so the band
   stays narrow where the keys do not (the combination named undetermined says "only F(v) on
   … m/s is determined, ± … N").

A friction with dynamics of its own (LuGre: the same steady state, bristles that lag it after every
reversal) is outside this family of static laws; what it does shows in residuals above the sensors'
noise, and the fit scales its errors by that (``identification.fit._misfit``).

The estimate is NOT moved: the fitted file's plant has the paper's law, and under that law the
fit's values are the ones that reproduce the logs' friction best.

Only the profile's curvature is used, not where it is lowest: through this fit model its slope is
tilted by the fit model's own approximations (the friction branch at reversals without a rest,
:mod:`identification.modelform`): on the check plant's 12 s free-piston run the +y profile was
lowest near 2.45 both for the plant's exponent 2 and for 1.8, and the −y profile fell towards 1.75
for both.  So the exponent is taken as 2 with the sd above; where the profile is not convex (the
logs say nothing about the exponent) the sd is the prior's 0.5 (the paper's 2, the family's
reach, and the check departures 1.8 and 1.5 within one sd).
"""
from __future__ import annotations

import time

import numpy as np

from .problem import WARM_START, MultipleShooting

#: the family of Stribeck exponents refitted under (the paper's 2 in the middle: the fit itself);
#: close enough to 2 for a few warm-started iterations, far enough for the parabola's curvature
FAMILY = (1.75, 2.0, 2.25)
#: sd of the exponent about the paper's 2 (the exponent is not estimated, see the module doc): the
#: parabolas through the family are read out to about twice its half-width
PRIOR_SD = 0.5
#: IPOPT iterations of each refit at most (warm-started next to its answer)
MAX_ITER = 4
#: the friction keys of each direction's law (qi2019)
DIRECTIONS = {"+y": ("fs_pos", "fc_pos", "cv_pos", "vs_pos"), "-y": ("fs_neg", "fc_neg", "cv_neg", "vs_neg")}
LAW_KEYS = DIRECTIONS["+y"] + DIRECTIONS["-y"]


def applies(model: str, free_keys, experiments) -> bool:
    """The step matters here: a qi2019 plant, a Stribeck velocity free and a log with the piston free."""
    return model == "qi2019" and any(k in ("vs_pos", "vs_neg") for k in free_keys) \
        and any(not e.locked for e in experiments)


def estimate(prob: MultipleShooting, w: np.ndarray, priors: dict | None = None, kappa: dict | None = None):
    """The friction-law term at the fit ``prob``'s solution ``w``; ``kappa``: per direction the ratio
    of the reported (block-sandwich) variances of its friction keys to their curvature-only ones.

    Returns ``(lin, quad, info)``: per free key of ``prob`` (plant keys, then the sensor lag and
    delay, whose entries are 0) ``θ'·sd`` and ``√¾·θ''·sd²`` [SI] with ``sd`` its direction's
    exponent sd (the friction-law error is the root of their squares' sum; each a direction of the
    covariance), and a record (``stderr_law`` per key; per direction its ``refits``, the profile's
    ``cost``, ``exponent_sd`` and ``exponent_data_sd``; the refits' ``status`` and ``iterations``;
    ``s``); or ``(None, None, {"reason": ...})``."""
    t0 = time.perf_counter()
    theta, Z = prob.unpack(w)
    params = prob.params.replace(**{k: float(v) for k, v in zip(prob.free, theta[: prob.np_])})
    fkeys = [k for k in prob.free if k in LAW_KEYS]
    idx = [prob.free.index(k) for k in fkeys]
    bounds = {k: tuple(prob.bounds[prob.free.index(k)]) for k in fkeys}
    sub_prior = {k: v for k, v in (priors or {}).items() if k in fkeys}
    th0 = np.array([theta[i] for i in idx])
    # only the logs with the piston free: a clamped log's residuals do not depend on the friction
    moving = [j for j, e in enumerate(prob.exps) if not e.locked]
    exps = [prob.exps[j] for j in moving]
    Zm = np.concatenate([Z[prob.node_exp == j] for j in moving])
    fits, costs, status, iters, split = [], [], [], [], []
    for d in FAMILY:
        try:
            sub = MultipleShooting(params, fkeys, bounds, exps, prob.options, prior=sub_prior,
                                   lag=prob.lag_held(w), sensor_delay=prob.delay_held(w), stribeck=(d, d))
        except Exception as exc:  # noqa: BLE001 - no estimate, said why
            return None, None, {"reason": f"the refit under a Stribeck exponent of {d:g} could not be set up ({exc})"}
        if sub.n_nodes != Zm.shape[0]:
            return None, None, {"reason": "the refit's shooting nodes are not the fit's"}
        if d == 2.0:  # the fit itself: its objective on these logs
            th, ws, st = th0, sub.pack(th0, Zm), {"return_status": "the fit", "iter_count": 0}
        else:
            th, _, st, ws = sub.solve(th0, Zm, nodes_first=False, ipopt=dict(WARM_START, max_iter=MAX_ITER))
        f = float(sub.value(ws)[0])
        # the objective per direction: the intervals in which the data move mostly in +y / -y
        r, _, _ = sub.residuals(ws)
        per = sub.loss(r)[0].sum(axis=(1, 2))
        dmov = sub.motion[:, 1, :]
        side_of = np.sign((dmov > 0).sum(axis=1) - (dmov < 0).sum(axis=1))
        split.append({"+y": float(per[side_of > 0].sum()), "-y": float(per[side_of < 0].sum())})
        if not (np.all(np.isfinite(th)) and np.isfinite(f)):
            return None, None, {"reason": f"the refit under a Stribeck exponent of {d:g} returned non-finite values"}
        fits.append(th)
        costs.append(f)
        status.append(str(st.get("return_status", "unknown")))
        iters.append(int(st.get("iter_count", -1)))
    A = _parabola(FAMILY)
    # per direction the exponent's sd: the prior's, combined with the data's precision, the
    # curvature of that direction's profile (its objective over the family; scaled by κ as the
    # reported errors are) where it is convex
    coef = np.linalg.solve(A, np.stack(fits))  # rows: θ(2), θ', θ''
    lin_all, quad_all = np.zeros(prob.nf), np.zeros(prob.nf)
    info = {"applied": True, "exponents": list(FAMILY), "prior_sd": PRIOR_SD, "keys": fkeys,
            "cost": [float(x) for x in costs], "status": status, "iterations": iters,
            "stderr_law": {}, "directions": {}}
    for side, dkeys in DIRECTIONS.items():
        ks = [k for k in fkeys if k in dkeys]
        if not ks:
            continue
        c_side = np.array([sp[side] for sp in split])
        H = float(np.linalg.solve(A, c_side)[2])
        kap = float((kappa or {}).get(side, 1.0))
        prec_data = H / kap if H > 0 and kap > 0 else 0.0
        sd = float(1.0 / np.sqrt(prec_data + 1.0 / PRIOR_SD ** 2))
        # each key as a parabola θ(δ) = θ(2) + θ'·x + ½θ''·x² through its refits (x = δ − 2); with
        # x ~ N(0, sd²) its root-mean-square departure from θ(2) is √(θ'²·sd² + ¾·θ''²·sd⁴)
        j = [fkeys.index(k) for k in ks]
        lin, quad = coef[1, j] * sd, np.sqrt(0.75) * coef[2, j] * sd ** 2
        lin_all[[idx[i] for i in j]], quad_all[[idx[i] for i in j]] = lin, quad
        info["stderr_law"].update({k: float(np.hypot(a, q)) for k, a, q in zip(ks, lin, quad)})
        info["directions"][side] = {
            "keys": ks, "exponent_sd": sd, "kappa": kap, "cost": [float(x) for x in c_side],
            "exponent_data_sd": float(1.0 / np.sqrt(prec_data)) if prec_data > 0 else None,
            "refits": {f"{d:g}": {k: float(th[fkeys.index(k)]) for k in ks} for d, th in zip(FAMILY, fits)}}
    info["s"] = time.perf_counter() - t0
    return lin_all, quad_all, info


def curve_spread(P: dict, fam: dict, v: np.ndarray, direction: str, exponents=FAMILY) -> np.ndarray:
    """The friction-law standard error [N] of ``F(v)`` at speeds ``v`` of one direction: the curves
    of the family's refits (``fam``: a direction's record of :func:`estimate`), each with its own
    exponent, as a parabola in the exponent at each speed, its root-mean-square departure from the
    paper's law's curve (as the keys', see :func:`estimate`)."""
    from .identifiability import friction_force
    A = _parabola(exponents)
    F = np.stack([friction_force(dict(P, **fam["refits"][f"{d:g}"]), v, direction, d) for d in exponents])
    coef = np.linalg.solve(A, F)
    sd = fam["exponent_sd"]
    return np.sqrt((coef[1] * sd) ** 2 + 0.75 * (coef[2] * sd ** 2) ** 2)


def _parabola(exponents) -> np.ndarray:
    """The matrix that maps ``(θ(2), θ', θ'')`` to the values ``θ(δ)`` at the three ``exponents``
    (``θ(δ) = θ(2) + θ'·x + ½θ''·x²``, ``x = δ − 2``); solved for a parabola through them."""
    dl = np.asarray(exponents, dtype=float) - 2.0
    return np.stack([np.ones(3), dl, 0.5 * dl ** 2], axis=1)
