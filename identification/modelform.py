"""The fit model's own bias (model-form error) by a parametric bootstrap on the exact simulator.

The fit's forward model (:mod:`identification.shooting`) is not the plant's exact law: it takes the
friction branch from the measured direction of motion with a stick law, and blends the branches
by ``tanh(v / v_eps)`` around a reversal without a rest.  On motion with many such reversals (the
random 5–120 ms mode blocks of a user's free-piston run) that biases the +y friction keys far beyond
their statistical errors: over 10 noise seeds of the check plant's 22 s logs cv_pos came out
+31 %, vs_pos −9 %, fc_pos −3 % with a scatter of 0.24 % (:mod:`identification.altplant`); the
exact simulator's logs of the same commands gave the same shifts, so the cause is the fit model,
not the plant or the noise.  Statistical standard errors cannot cover that.

What this module does (indirect inference, one bootstrap replicate without noise):

1. replay every log's commands through the EXACT simulator (:class:`pneumaopt.simulation.Simulator`,
   which switches the friction branch at ``v = 0`` and holds a resting piston by the exact
   Karnopp law) with the fitted parameters ``θ̂``, from the log's first measurement, through the
   fitted sensor model (the fitted pressure lag, no noise; the position quantised to the log's
   encoder step; a locked log stays locked);
2. prepare the replays as the logs were prepared (rests, directions of motion and usable samples
   found from the replayed position, :mod:`identification.experiments`), and refit the same keys
   (and the sensor lag, when it was fitted) from ``θ̂``, with the replay's states as the shooting
   nodes (a warm start: :data:`MAX_ITER` IPOPT iterations at most, no preliminary stages);
3. the shift ``b = θ̂* − θ̂`` is the estimator's bias at ``θ̂`` (the replay's truth is ``θ̂``).

The fit then reports ``θ̂ − b`` (the bias is a smooth function of the parameters, so its value
at ``θ̂`` is its value at the truth to first order) and counts ``|b|`` as a model-form standard
error beside the statistical one: ``SE² = SE_stat² + b²`` (the correction is trusted to within
its own size), ``b·bᵀ`` joining the covariance (the bias has one direction, so the friction band
F(v), which a shift along a valley of the fc/cv/vs costs little, is not widened as much as the
single keys).  A key whose model-form error exceeds half its value is named undetermined.  Such a
key (or one the logs do not determine) is not corrected, and the others are then shifted by what
the data prefer with it held, ``−b_f + Σ_fr Σ_rr⁻¹ b_r`` (``r`` the keys left as they are, ``Σ`` the
statistical covariance), not by ``−b_f``: along a valley such as the −y friction's fc/cv, the partner
of a key left alone must stay on the valley with it (``IdentificationResult.model_form["correction"]``
records the shift applied).

With priors, the refit's priors are centred on ``θ̂`` (same widths), so that ``b`` measures the fit
model alone, not the pull of the priors, which the MAP estimate keeps.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from .experiments import REST_TOL_QUANTA, Experiment, direction_mask, replay, rest_mask
from .problem import DELAY_KEY, LAG_KEY, WARM_START, MultipleShooting

#: IPOPT iterations of the refit at most: it starts next to its answer (θ̂, the replay's own states
#: on the nodes).  Measured on the check plant's 22 s logs (13 keys and the lag): after 4 iterations
#: every bias within 0.1 % of the value (0.4 % of tau_close, 0.1 ms) of its value after 10, after 6
#: within 0.01 %; after 2, cv_neg's and the lag's still 2-3 % off
MAX_ITER = 5
#: the refit is damped by a Gaussian prior on every key centred on θ̂, of sd DAMP curvature-only
#: standard errors (the objective's own scale): along the directions the logs determine it shrinks
#: the bias by 1/(1 + 1/DAMP²), 1 %; along those they leave flat it keeps the few warm-started
#: iterations from long Gauss-Newton steps (undamped, the refit of a 4 s log of a plant with another
#: Stribeck exponent sent fs_pos 70 statistical errors away and the replay of the corrected
#: parameters missed the position by 56 % of its span)
DAMP = 10.0
#: the friction keys of the stick-slip laws whose branch approximations bias the fit (the step is
#: made when one of them is free and a log has the piston free)
BRANCH_KEYS = frozenset({"fs_pos", "fs_neg", "fc_pos", "fc_neg", "cv_pos", "cv_neg", "vs_pos", "vs_neg"})


def applies(free_keys, experiments) -> bool:
    """The step matters here: a stick-slip friction key is free and a log has the piston free."""
    return any(k in BRANCH_KEYS for k in free_keys) and any(not e.locked for e in experiments)


def replay_experiment(params, e: Experiment, cutoff_hz: float | None, options) -> Experiment:
    """``e`` with its measurements replaced by the exact simulator's noise-free replay of its
    commands with ``params`` (:func:`~identification.experiments.replay`: pressures through the log's
    filter, or ``cutoff_hz`` when given and the log has a filter; the position on the log's encoder
    grid), prepared as the log was."""
    run = replay(params, e, cutoff_hz)
    if not run.success:
        return None
    y = np.asarray(run.y, dtype=float)
    q = float(e.quantum)
    if q > 0:
        y = np.round(y / q) * q
    pa = np.asarray(run.pa, dtype=float) if e.has_pressures else None
    pb = np.asarray(run.pb, dtype=float) if e.has_pressures else None
    if e.locked:
        y = np.full_like(y, e.y[0]) if e.y.size else y
        return dataclasses.replace(e, y=y, pa=pa, pb=pb), run
    rest = rest_mask(y, REST_TOL_QUANTA * q + 1e-12) if options.rest_detection else np.zeros(y.size, dtype=bool)
    direction = direction_mask(y, rest, e.Ts)
    m = options.end_margin
    usable = e.usable & (y > m) & (y < params.stroke - m)
    return dataclasses.replace(e, y=y, pa=pa, pb=pb, rest=rest, direction=direction, usable=usable), run


def estimate(prob: MultipleShooting, theta: np.ndarray, bounds: dict, priors: dict, cutoff_hz: float | None,
             sd_curv: np.ndarray):
    """The bias ``b`` [SI] of the fit of ``prob`` at its solution ``theta`` (plant keys, then the
    sensor lag when fitted), or None with a reason.  ``cutoff_hz``: the fitted pressure filter of
    the logs that declare one (None: their declared ones); ``sd_curv``: the curvature-only standard
    errors of the plant keys [SI] (the damping, :data:`DAMP`).  Returns ``(b, info)``."""
    t0 = time.perf_counter()
    free = list(prob.free)
    fitted = prob.params.replace(**{k: float(v) for k, v in zip(free, theta[: prob.np_])})
    syn, runs = [], []
    for e in prob.exps:
        out = replay_experiment(fitted, e, cutoff_hz, prob.options)
        if out is None:
            return None, {"reason": f"the exact-simulator replay of '{e.name}' failed"}
        syn.append(out[0])
        runs.append(out[1])
    lag = None
    if prob.lag0 is not None:
        lag = (float(theta[prob.i_lag]) if prob.fit_lag else prob.lag0, prob.fit_lag)
    # the refit's priors: centred on theta (the replay's truth), the damping of every key (DAMP) and
    # the fit's own priors combined by their precisions
    centred = {}
    for i, k in enumerate(free):
        prec = 1.0 / (DAMP * sd_curv[i]) ** 2 if np.isfinite(sd_curv[i]) and sd_curv[i] > 0 else 0.0
        if k in (priors or {}):
            prec += 1.0 / float(priors[k][1]) ** 2
        if prec > 0:
            centred[k] = (float(theta[i]), float(1.0 / np.sqrt(prec)))
    t1 = time.perf_counter()
    try:
        sub = MultipleShooting(fitted, free, bounds, syn, prob.options, prior=centred, lag=lag)
    except Exception as exc:  # noqa: BLE001 - a replay that cannot be cut into intervals: no estimate
        return None, {"reason": f"the replays cannot be cut into shooting intervals ({exc})"}
    Z0 = np.zeros((sub.n_nodes, 6))
    for i in range(sub.n_nodes):
        j, k = sub.node_exp[i], sub.node_sample[i]
        x, r = runs[j].x[k], runs[j]
        Z0[i] = (x[0], 0.0 if syn[j].locked else x[1], x[2], x[3],
                 r.pa[k] if syn[j].has_pressures else x[2], r.pb[k] if syn[j].has_pressures else x[3])
    opts = dict(WARM_START, max_iter=MAX_ITER)
    # (a fitted sensor delay is not refitted: the replays carry the fitted filter without it; its
    # bias is taken as 0)
    th0 = np.asarray(theta, dtype=float)[: prob.nk]
    th, _, st, _ = sub.solve(th0, Z0, nodes_first=False, ipopt=opts)
    if not np.all(np.isfinite(th)):
        return None, {"reason": "the refit of the replays returned non-finite values"}
    b = np.concatenate([th - th0, np.zeros(prob.nf - prob.nk)])
    names = free + ([LAG_KEY] if prob.fit_lag else []) + ([DELAY_KEY] if prob.fit_delay else [])
    info = {"status": str(st.get("return_status", "unknown")), "iterations": int(st.get("iter_count", -1)),
            "replay_s": t1 - t0, "refit_s": time.perf_counter() - t1, "names": names}
    return b, info
