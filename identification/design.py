"""Experiment design: the next open-loop experiment that determines what the logs so far leave
undetermined (``pneumaopt design``).

Given a fitted plant (its values and its ``[uncertainty]``) and the keys to determine, propose a
mode sequence ``t, mode`` at the plant's sampling period, from rest at ``y0`` with both chambers at
atmospheric pressure, that maximises an optimal-design criterion (D, E or A, :data:`CRITERIA`) over
those keys while keeping the piston away from the end stops.

* **Information.**  The fit's own forward model (:mod:`identification.shooting`: the compiled RK4
  kernels with forward sensitivities, the pressure sensors' low-pass of the logs fitted so far) gives
  the derivatives of the measured ``y``, ``pa``, ``pb`` with respect to the initial state and the
  parameters along a candidate sequence.  Weighted by the fit's residual scales (``sigma_y``,
  ``sigma_p`` of the fitted file's provenance) they give the information matrix of the new
  experiment; the initial state is eliminated (its Schur complement), as the refit estimates it.
  It is divided by the fitted file's ``stderr_inflation`` (the ratio of the reported block-sandwich
  variances to the curvature-only ones in the fit that made the file: residuals are correlated, so
  a sample carries less information than white noise would), and added to the information the
  earlier logs hold, ``diag(1/SE²)`` from ``[uncertainty]`` (the file keeps no correlations; where
  the fit counted a model-form term, the statistical part of its errors, ``[provenance.model_form]``).
  Keys are in relative units (``θ/θ̂``), so the criteria do not depend on units.
* **Criteria** (:data:`CRITERIA`, of that scaled information ``S`` over the design keys):
  ``D`` maximises ``log det S`` (the volume of the confidence ellipsoid, invariant to how the keys
  are scaled); ``E`` maximises the smallest eigenvalue ``λ_min(S)`` (the longest axis of the
  ellipsoid: the worst-determined combination of keys); ``A`` minimises ``tr S⁻¹`` (the sum of the
  keys' relative variances).  The greedy search compares gains per second of a logarithm of each:
  ``log det S`` and ``−log tr S⁻¹``.  For E it maximises Kiefer's ``φ_p``, ``−(1/p)·log tr S⁻ᵖ``
  (``p = 1`` is A, ``p → ∞`` is ``log λ_min``): ``λ_min`` itself does not move when a block informs
  only some of the keys, which every single block does at first, so a greedy search on it would
  have nothing to choose by, and a greedy search is myopic on a criterion that only one direction
  moves (measured, 8 friction keys with 30 % errors, 3 s: greedy on ``φ_10`` ended at ``λ_min`` 917,
  on ``φ_3`` 1179, on ``φ_1`` 2594; at 2 s 456, 516 and 390).  So the E design runs the search once
  for each ``p`` of :data:`E_POWERS` and keeps the sequence with the largest ``λ_min`` (three times
  the work of a D design).  The result reports all three criteria, exactly, before and after,
  whichever the design maximised.
* **Search.**  Greedy, block by block: from the state the sequence has reached, every candidate
  block — a pulse of mode 1 or 2 lasting one of :data:`PULSE_MS`, then the valves closed for one of
  :data:`HOLD_MS` — is simulated with sensitivities, and the block with the largest gain of
  ``log det`` per second that stays clear of the stops is appended.  The friction branch of each
  20 ms chunk is the commanded direction (or that of the motion, or of the net force beyond the
  static band).  Greedy search is myopic, but every block ends at rest or slowing down with the
  valves closed, so the next block starts from a state like the one it was chosen from.
* **Stops.**  Which worst cases are checked: every fitted key with a sensitivity off by its
  standard error, but by at most :data:`MAX_REL_SHIFT` of its value (an infinite error counts as
  that share).  A block is accepted only if (1) the predicted position, widened by the linearised
  effect of each such key off by its error (``Σ|∂y/∂θ_k|·SE_k``: every corner of that box, to first
  order), stays at least the internal margin (:data:`MARGIN_M` plus :data:`FIRST_EXTRA_M`) from
  both stops, and (2) the exact simulator, run on from each one's own state, keeps five corners of
  that box as clear: the nominal parameters; every key at less and at more friction (the piston
  travels further / less far); and less +y friction with more −y friction and the reverse (it
  drifts up / down — :func:`_drift_sign`).  Open loop, nothing brings these runs back together:
  their positions part with every stroke (a ratchet: a short pulse moves the low-friction run and
  not the other), and the drift corners are the ones that reach the stops.  So the spread of the
  runs — the linearised box's width and the exact runs' spread at the end of each block — is
  rationed over the time asked (:data:`SPREAD_BUDGET`, :data:`SPREAD_FREE`): a block that widens it
  beyond its share at that time is refused, and when only the budget refuses every block the valves
  stay closed for :data:`FALLBACK_HOLD` samples while it grows.  The finished sequence is run once
  more on the exact simulator, nominal, the five corners, and four corners with the signs of the
  linearised sensitivities at the closest approach to each stop, and those margins are reported;
  a corner closer than 20 mm sends the search back to the block before it with that corner checked
  too (and a 5 mm wider internal margin, :data:`RETRIES` times).  When no candidate keeps every run
  clear even so (not the budget: the stops), the design ends there (status ``short``) rather than
  pad the rest with closed valves; only a refit with the new log can narrow the runs.  This is a
  worst-case check of a box's corners, not of every point of the box: a parameter set inside it
  that is not one of the checked corners is covered only to first order (the linearised test).
* **Prediction.**  The standard errors after the experiment are computed on the finished sequence
  with the friction directions the exact simulator's position shows (what the refit will see).
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from pneumaopt.errors import ConfigError, DataError
from pneumaopt.params import read_plant
from pneumaopt.results import Result, StatusTable
from pneumaopt.sensors import SensorModel
from pneumaopt.simulation import Simulator
from pneumaopt.valves import modes_to_valves

from .experiments import direction_mask, rest_mask
from .groups import parse_free
from .problem import Z_SCALE, FitOptions, _Kernels
from .shooting import SENS_EXTRA, SENS_KEYS, StepKey, pulse_data, surface_order

#: smallest distance [m] the predicted piston keeps from either stop
MARGIN_M = 0.02
#: pulse lengths of the candidate blocks [ms] (multiples of the 20-sample chunk)
PULSE_MS = (20, 60, 120, 220)
#: closed-valve holds after a pulse [ms]
HOLD_MS = (100, 200, 300)
#: the stop margins allow for each fitted key off by its standard error, but by at most this share of
#: its value (an undetermined key's error can exceed its value many times or be infinite, where a
#: linearised effect means nothing).  A smaller share designs faster (10 s for 8 undetermined keys:
#: ~45 s at 0.2, ~75 s at 0.5 on the loaded 2-core machine) but a 20 % box did not hold the truth of
#: the design test, whose −y friction was 60 % below the undetermined fit's
MAX_REL_SHIFT = 0.5
def _travel_sign(params, key: str) -> float:
    """The sign of a shift of ``key`` that makes the piston travel further: more flow, less friction
    (a Stribeck velocity lowers the friction at speed when its branch's static friction exceeds
    its Coulomb friction, raises it otherwise)."""
    if key in ("vs_pos", "vs_neg"):
        b = key[3:]
        return -float(np.sign(getattr(params, "fs_" + b) - getattr(params, "fc_" + b)))
    return TRAVEL_SIGN.get(key, 0.0)


#: the sign of a key's shift that makes the piston travel further (more flow, less friction)
TRAVEL_SIGN = {"c_fill": 1.0, "c_dis": 1.0, "c_choked": 1.0, "cs_rho": 1.0, "fs_pos": -1.0, "fs_neg": -1.0,
               "fc_pos": -1.0, "fc_neg": -1.0, "cv_pos": -1.0, "cv_neg": -1.0,
               "damping": -1.0, "mass": -1.0}
#: designs redone with a wider internal margin when the final exact-simulator check finds a corner
#: closer than MARGIN_M
RETRIES = 2
#: extra internal margin [m] of the first attempt (the final corners are stricter than the block checks)
FIRST_EXTRA_M = 0.01
#: samples of closed valves appended when no candidate block keeps clear of the stops
FALLBACK_HOLD = 100
#: the spread of the checked runs (the linearised box's width, and the exact corners' spread at the
#: end of each block) may take ``SPREAD_FREE`` of the room between the margins, ``L - 2·margin``, at
#: once, and ``SPREAD_FREE + (SPREAD_BUDGET - SPREAD_FREE)·(t/T)**SPREAD_POWER`` of it after ``t``
#: of the ``T`` asked: open loop the corners part with every stroke and nothing brings them back
#: together, so a search that spends the room in the first seconds (it did: the drift corners 0.036
#: and 0.564 m apart after 2.76 s of a 10 s design) has no safe block left for the rest.  A block
#: that does not widen the spread is always allowed; when only the budget refuses every block, the
#: valves stay closed for FALLBACK_HOLD samples (the budget grows with the time) instead of the
#: design ending short.  Below 1 it keeps a reserve for the end: at 1.0 designs ran out of safe
#: blocks in their last 0.1-0.4 s (3 s from 0.2 and 0.3 m, and the benchmark's 10 s)
SPREAD_BUDGET = 0.8
#: the budget's growth with the time (linear)
SPREAD_POWER = 1.0
#: the share of the room free from the start: a short design, or one whose errors are small, is not
#: held back (the D/E/A designs of 2 s for 8 keys with 30 % errors are the same as without a
#: budget; with 0.3 the A design no longer had the smallest trace of the inverse of the three).
#: Measured on the benchmark's 10 s design (bench/bench_design.py, the check plant's refit): from
#: 0 (budget 0 -> 1) the refit came within 2.9 % (fs, fc) and 21 % (cv, vs) but no pulse was made in
#: the first second; max(0.5, 0.8·t/T) left 4 s without a pulse and cv_neg at -35 %
SPREAD_FREE = 0.5
#: candidate blocks checked on the exact simulator per step (best gains first)
MAX_CHECKS = 8
#: samples per kernel call (the fit's shooting interval)
CHUNK = 20
#: a block must end with the piston at rest (predicted speed below this [m/s]): the refit's stick
#: law then restarts it from a rest (reversals without a rest make the fit's valleys flat)
REST_SPEED = 1e-3
#: speed [m/s] beyond which a chunk's friction branch is the direction of motion
DIR_SPEED = 0.015
#: the powers p of Kiefer's phi_p criterion the E-optimal design searches with, keeping the best
#: sequence on lambda_min (module doc); phi_10 is within log(8)/10 = 0.21 of log lambda_min for 8 keys
E_POWERS = (10.0, 3.0, 1.0)
#: the optimal-design criteria: letter -> its name
CRITERIA = {"D": "D-optimal (max log det S)", "E": "E-optimal (max smallest eigenvalue of S)",
            "A": "A-optimal (min trace of S^-1)"}


def _check_criterion(criterion: str) -> None:
    if criterion not in CRITERIA:
        raise ConfigError(f"design: unknown criterion {criterion!r}; expected one of "
                          f"{', '.join(CRITERIA)} ({'; '.join(f'{k}: {v}' for k, v in CRITERIA.items())}).")


def _eig(S):
    return np.linalg.eigvalsh(0.5 * (S + S.T))


def search_value(criterion: str, S, power: float = E_POWERS[0]) -> float:
    """The quantity the greedy search maximises for ``criterion`` (module doc; for E, Kiefer's
    ``φ_p`` with ``p = power``); ``-inf`` for a singular ``S``."""
    lam = _eig(S)
    if not lam.min() > 0:
        return -np.inf
    if criterion == "D":
        return float(np.sum(np.log(lam)))
    if criterion == "A":
        return float(-np.log(np.sum(1.0 / lam)))
    q = -power * np.log(lam)  # log of lambda^-p, summed in log space (lambda can be 1e-8)
    return float(-(q.max() + np.log(np.sum(np.exp(q - q.max())))) / power)


def criterion_values(S) -> dict:
    """The three criteria of the scaled information ``S``, exactly: ``log_det``, ``lambda_min``,
    ``trace_inv`` (inf for a singular ``S``)."""
    lam = _eig(S)
    if not lam.min() > 0:
        return {"log_det": -np.inf, "lambda_min": float(max(lam.min(), 0.0)), "trace_inv": np.inf}
    return {"log_det": float(np.sum(np.log(lam))), "lambda_min": float(lam.min()),
            "trace_inv": float(np.sum(1.0 / lam))}


#: the status words of a :class:`DesignResult`
DESIGN_STATUS = StatusTable("design", {
    "ok": (True, "the design keeps its margin to both stops on the exact simulator"),
    "margin": (False, "on the exact simulator the piston comes closer to a stop than the margin"),
    "short": (True, "the design keeps its margins but is shorter than asked: after it no block kept the "
                    "nominal plant and every ±SE corner clear of the stops"),
})


@dataclasses.dataclass
class DesignResult(Result):
    """The outcome of :func:`design` (``success``, ``status`` a word of :data:`DESIGN_STATUS`,
    ``message`` as every result).

    keys         : the keys the design is for
    modes        : (N,) the proposed modes at ``Ts``, from ``t = 0``
    stderr_before: key -> standard error from the fitted file [SI]
    stderr_after : key -> predicted standard error after refitting with the new log too [SI]
    margins      : predicted closest distance [m] to the lower and upper stop: linearised
                   (``predicted_*``) and on the exact simulator, nominal and worst ±SE corners (``exact_*``)
    """

    success: bool
    status: str
    message: str
    keys: tuple
    Ts: float
    y0: float
    modes: np.ndarray
    stderr_before: dict
    stderr_after: dict
    criterion: dict
    margins: dict
    blocks: list
    wall_s: float
    plant: str
    requested_s: float = float("nan")

    STATUS = DESIGN_STATUS

    def to_dict(self) -> dict:
        return {**self.result_fields(), "plant": self.plant,
                "keys": list(self.keys), "Ts": self.Ts, "y0": self.y0, "duration_s": self.modes.size * self.Ts,
                "requested_s": self.requested_s,
                "stderr_before": self.stderr_before, "stderr_after": self.stderr_after,
                "rel_stderr_before": {k: _rel(self.stderr_before[k], self.criterion["values"][k]) for k in self.keys},
                "rel_stderr_after": {k: _rel(self.stderr_after[k], self.criterion["values"][k]) for k in self.keys},
                "criterion": self.criterion, "margins": self.margins, "blocks": len(self.blocks),
                "wall_s": self.wall_s}

    def format(self) -> str:
        lines = [self.message, f"{'key':<10} {'value':>11} {'SE before':>11} {'rel.':>8} {'SE after':>11} {'rel.':>8}"]
        for k in self.keys:
            v = self.criterion["values"][k]
            b, a = self.stderr_before[k], self.stderr_after[k]
            lines.append(f"{k:<10} {v:>11.5g} {b:>11.3g} {_rel(b, v):>8.2%} {a:>11.3g} {_rel(a, v):>8.2%}")
        c = self.criterion
        if "before" in c:
            b, a = c["before"], c["after"]
            lines.append(f"criterion {c['name']} on the scaled information of these keys: log det "
                         f"{b['log_det']:.4g} -> {a['log_det']:.4g}, smallest eigenvalue {b['lambda_min']:.4g} -> "
                         f"{a['lambda_min']:.4g}, trace of the inverse {b['trace_inv']:.4g} -> {a['trace_inv']:.4g}")
        m = self.margins
        lines.append(f"closest approach to the stops: predicted ±SE {m['predicted_lower_m'] * 1e3:.1f} / "
                     f"{m['predicted_upper_m'] * 1e3:.1f} mm, exact simulator (nominal and ±SE corners) "
                     f"{m['exact_lower_m'] * 1e3:.1f} / {m['exact_upper_m'] * 1e3:.1f} mm (at least "
                     f"{MARGIN_M * 1e3:.0f} mm kept)")
        return "\n".join(lines)


def _rel(se: float, value: float) -> float:
    return se / abs(value) if value else float("inf")


class _Predictor:
    """The fit model with sensitivities along a mode sequence, chunk by chunk."""

    def __init__(self, params, keys_all, design_keys, cutoff_hz: float, options: FitOptions):
        self.params = params
        self.model = params.MODEL
        self.Ts = 1e-3
        self.opt = options
        self.sens = SENS_KEYS[self.model]
        self.cols_all = np.array([self.sens.index(k) for k in keys_all])
        self.keys_all = tuple(keys_all)
        self.cols_d = np.array([keys_all.index(k) for k in design_keys])
        self.p = params.to_vector()
        self.theta = np.array([getattr(params, k) for k in keys_all])
        # the unit of each key's relative scale: its value, but not below a tenth of the preset's
        # (a fit can leave a key at ~0, where "relative" would mean nothing)
        from pneumaopt.params import load_plant
        preset = load_plant(params.MODEL)
        self.unit = np.array([max(abs(float(getattr(params, k))), 0.1 * abs(float(getattr(preset, k))), 1e-12)
                              for k in keys_all])
        self.wc = 2 * np.pi * cutoff_hz
        self.filt = cutoff_hz > 0
        self.to = (params.tau_open,) * 2
        self.tc = (params.tau_close,) * 2
        key = StepKey(self.model, self.Ts, options.substeps, 1, float(options.v_eps), surface_order(params))
        #: one compiled sensitivity kernel per worker thread (their buffers are not shared)
        self.kerns = [fs for _, fs in _Kernels(key, CHUNK, max(1, options.threads)).sets]
        self.fs_pos, self.fs_neg = self._band()

    def _band(self):
        p = self.params
        return (float(getattr(p, "fs_pos", 0.0)), float(getattr(p, "fs_neg", 0.0)))

    def pulse(self, modes_tail: np.ndarray):
        D, K = pulse_data(modes_to_valves(modes_tail), self.opt.substeps, self.to, self.tc, self.Ts, 1)
        return D

    def direction(self, z, mode: int, prev: int) -> int:
        v = z[1]
        if mode == 1 and v > -DIR_SPEED:
            return 1
        if mode == 2 and v < DIR_SPEED:
            return -1
        if v > DIR_SPEED:
            return 1
        if v < -DIR_SPEED:
            return -1
        p = self.params
        f = z[2] * p.area_a - z[3] * p.area_b + p.f_ext
        if f > self.fs_pos:
            return 1
        if f < -self.fs_neg:
            return -1
        return prev

    def run(self, z, T, modes_tail, n_tail, d_prev, directions=None, keep=False, worker=0):
        """Integrate the samples after ``n_tail`` of ``modes_tail`` from state ``z`` (at the first of
        them) with its sensitivity ``T`` (6 × (6 + m)) w.r.t. [z0, θ_all].  Returns per sample the
        state (n, 6) and the output Jacobian (n, 3, 6 + m) [scaled: y/σ_y, p/σ_p; θ relative; z0 by
        Z_SCALE]; then the end state, its T and the last direction — or, with ``keep``, those per
        sample (n, 6), (n, 6, 6 + m) and per chunk."""
        D = self.pulse(modes_tail)[:, n_tail:]
        modes = modes_tail[n_tail:]
        n = modes.size
        m = self.cols_all.size
        X = np.zeros((n, 6))
        J = np.zeros((n, 3, 6 + m))
        Tk = np.zeros((n, 6, 6 + m)) if keep else None
        dk = []
        sa, sb = (4, 5) if self.filt else (2, 3)
        wy, wp = 1.0 / self.opt.sigma_y, 1.0 / self.opt.sigma_p
        colscale = np.concatenate([Z_SCALE, self.unit])
        d = d_prev
        for c in range(0, n, CHUNK):
            k = min(CHUNK, n - c)
            Dq = np.full((D.shape[0], CHUNK), 1e7)
            Dq[0::5] = 0.0
            Dq[:, :k] = D[:, c:c + k]
            motion = np.zeros((2, CHUNK))
            if directions is None:
                d = self.direction(z, int(modes[c]), d)
                motion[1] = d
            else:
                motion[1, :k] = directions[c:c + k]
                motion[1, k:] = directions[c + k - 1]
            dk.append(d)
            Zc, Sc = self.kerns[worker](z, self.p, Dq, motion, self.wc)
            Sc = Sc.reshape(6, 6 + len(self.sens) + SENS_EXTRA, CHUNK, order="F")  # [z0, θ, wc]
            Sz = np.transpose(Sc[:, :6, :k], (2, 0, 1))  # (k, 6, 6)
            Sp = np.transpose(Sc[:, 6 + self.cols_all, :k], (2, 0, 1))  # (k, 6, m)
            full = np.einsum("kij,jc->kic", Sz, T)
            full[:, :, 6:] += Sp
            X[c:c + k] = Zc[:, :k].T
            if keep:
                Tk[c:c + k] = full
            F = full * colscale
            J[c:c + k, 0] = F[:, 0] * wy
            J[c:c + k, 1] = F[:, sa] * wp
            J[c:c + k, 2] = F[:, sb] * wp
            z = Zc[:, k - 1].copy()
            T = full[k - 1]
        if keep:
            return X, J, X, Tk, dk
        return X, J, z, T, d


def _drift_sign(params, key: str) -> float:
    """The sign of a shift of ``key`` that makes the piston drift up (+y): travel further in +y
    and less far in −y (:func:`_travel_sign` for a +y friction key, its opposite for a −y one; 0
    for a key of neither direction)."""
    if key.endswith("_pos"):
        return _travel_sign(params, key)
    if key.endswith("_neg"):
        return -_travel_sign(params, key)
    return 0.0


def _width(states) -> float:
    """The spread [m] of the positions of the checked runs (nominal and corners)."""
    y = [float(x[0]) for x in states]
    return max(y) - min(y)


def _schur(M, nd):
    """Information of the keys with the initial state (first 6) eliminated."""
    A, B, C = M[:6, :6], M[:6, 6:], M[6:, 6:]
    lam, V = np.linalg.eigh(0.5 * (A + A.T))
    keep = lam > 1e-12 * max(lam.max(), 1e-300)
    Ai = (V[:, keep] / lam[keep]) @ V[:, keep].T
    return C - B.T @ Ai @ B


def _logdet(S):
    sign, val = np.linalg.slogdet(0.5 * (S + S.T))
    return val if sign > 0 else -np.inf


def design(plant, free, duration: float, *, y0: float | None = None, options: FitOptions | None = None,
           criterion: str = "D") -> DesignResult:
    """Propose a mode sequence of ``duration`` seconds that determines the keys ``free`` (groups or
    keys, which the fitted ``plant`` file must hold standard errors of), by ``criterion`` (``"D"``,
    ``"E"`` or ``"A"``, :data:`CRITERIA`) — see the module doc."""
    t_all = time.perf_counter()
    _check_criterion(criterion)
    if criterion != "E":
        return _design(plant, free, duration, y0, options, criterion, 1.0, t_all)
    tried = [_design(plant, free, duration, y0, options, "E", p, t_all) for p in E_POWERS]
    # the best sequence on the smallest eigenvalue; one that keeps its margins before one that does not
    best = max(tried, key=lambda r: (r.success, r.criterion["after"]["lambda_min"]))
    best.criterion["search"] = {"powers": list(E_POWERS), "kept_power": best.criterion["power"],
                                "lambda_min_by_power": [r.criterion["after"]["lambda_min"] for r in tried]}
    best.wall_s = time.perf_counter() - t_all
    return best


def predict(plant, free, modes, *, y0: float | None = None, options: FitOptions | None = None,
            criterion: str = "D") -> DesignResult:
    """The standard errors a refit would have after the experiment ``modes`` (1 kHz, from rest at
    ``y0``), predicted as :func:`design` predicts them for its own sequence, and the same stop
    checks on the exact simulator: what a given experiment (another design, a sequence made by
    hand) is worth at the fitted ``plant``'s values."""
    _check_criterion(criterion)
    modes = np.asarray(modes, dtype=np.int64)
    return _design(plant, free, modes.size * 1e-3, y0, options, criterion, E_POWERS[0], time.perf_counter(),
                   fixed=modes)


def _design(plant, free, duration, y0, options, criterion, power, t_all, fixed=None) -> DesignResult:
    """One greedy pass of :func:`design` maximising ``search_value(criterion, ·, power)`` (with
    ``fixed`` modes: no search, the prediction and checks of that sequence)."""
    pf = read_plant(plant)
    params = pf.parameters
    keys = parse_free(free if isinstance(free, str) else ",".join(free), params.MODEL)
    unc = {k: float(v) for k, v in pf.uncertainty.items()}
    missing = [k for k in keys if k not in unc]
    if missing:
        fitted = ", ".join(sorted(unc)) or "none: it is not a fitted plant file"
        raise ConfigError(f"design: {', '.join(missing)} {'is' if len(missing) == 1 else 'are'} not free in "
                          f"'{plant}' (its [uncertainty] names the fitted keys: {fitted}); design for keys the "
                          f"fit freed, or fit them first (pneumaopt identify --free ...).")
    if not (np.isfinite(duration) and duration > 0):
        raise DataError(f"design: --duration must be a positive number of seconds, got {duration!r}.")
    L = params.stroke
    y0 = 0.5 * L if y0 is None else float(y0)
    if not (MARGIN_M <= y0 <= L - MARGIN_M):
        raise DataError(f"design: --y0 {y0!r} m must lie at least {MARGIN_M * 1e3:.0f} mm from both stops "
                        f"(within [{MARGIN_M}, {L - MARGIN_M:.4g}] m for a stroke of {L} m).")
    for k in keys:
        if not unc[k] > 0:
            raise DataError(f"design: '{k}' has the standard error {unc[k]!r} in '{plant}'; the design needs a "
                            f"positive error (inf: unknown) in [uncertainty].")
    prov = pf.provenance or {}
    fo = prov.get("fit_options", {}) if isinstance(prov.get("fit_options", {}), dict) else {}
    options = options or FitOptions(**{k: fo[k] for k in ("sigma_y", "sigma_p", "substeps", "v_eps")
                                       if isinstance(fo.get(k), (int, float))})
    inflation = float(prov.get("stderr_inflation", 1.0)) if isinstance(prov.get("stderr_inflation", 1.0),
                                                                         (int, float)) else 1.0
    cut = [r.get("read_as", {}).get("cutoff_hz") for r in prov.get("logs", []) if isinstance(r, dict)]
    cut = [c for c in cut if isinstance(c, (int, float))]
    cutoff = float(max(cut)) if cut else 0.0
    # every fitted key with a sensitivity widens the stop margins; the design keys are the criterion's
    keys_all = [k for k in SENS_KEYS[params.MODEL] if k in unc and (np.isfinite(unc[k]) or k in keys)]
    pred = _Predictor(params, keys_all, keys, cutoff, options)
    se_all = np.array([unc[k] for k in keys_all])
    nd = len(keys)
    vals = np.array([getattr(params, k) for k in keys])
    units = pred.unit[pred.cols_d]
    # the earlier logs' information, relative units (an infinite error: none; a tiny floor keeps
    # log det finite before the new experiment adds any)
    # the earlier logs' information: the statistical part of the errors where the fit also counted
    # its model-form term (identification.modelform: a bias is not information; the stop margins
    # above take the whole error)
    mf = prov.get("model_form", {}) if isinstance(prov.get("model_form", {}), dict) else {}
    stat = mf.get("stderr_statistical", {}) if isinstance(mf.get("stderr_statistical", {}), dict) else {}
    se_info = np.array([float(stat[k]) if isinstance(stat.get(k), (int, float)) and stat[k] > 0 else unc[k]
                        for k in keys])
    I0 = np.diag(np.maximum((units / se_info) ** 2, 1e-8))
    sel = np.concatenate([np.arange(6), 6 + pred.cols_d])
    Ts = pred.Ts
    n_total = int(round(duration / Ts))
    from concurrent.futures import ThreadPoolExecutor
    pool = ThreadPoolExecutor(max_workers=len(pred.kerns))
    margin = MARGIN_M + FIRST_EXTRA_M
    extra_corners: list = []  # corners a finished attempt came too close with: the next checks them too
    for attempt in range(RETRIES + 1):
        if attempt == 0:
            z = np.array([y0, 0.0, params.p_atm, params.p_atm, params.p_atm, params.p_atm])
            T = np.zeros((6, 6 + len(keys_all)))
            T[:, :6] = np.eye(6)
            M = np.zeros((6 + nd, 6 + nd))
            M[:6, :6] = np.eye(6) * 1e-6
            modes = np.zeros(0, dtype=np.int64) if fixed is None else fixed
            d_prev = 1
            cur = search_value(criterion, I0, power)
            blocks = []
            lo_m, hi_m = np.inf, np.inf
            corner_x = []
            snaps = []
        se_cap = np.minimum(se_all, MAX_REL_SHIFT * pred.unit)  # see MAX_REL_SHIFT
        # the exact simulator follows every accepted block at the nominal parameters and at the two
        # corners of the ±SE box that make the piston travel further and less far (TRAVEL_SIGN); each
        # block ends with the valves closed longer than any delay, so each run goes on from its own state
        # and at the two corners that make it drift up and down (less friction in one direction, more
        # in the other: the positions these part from the nominal grow with the travel, not the net
        # displacement, so open loop they are the ones that reach the stops)
        sgn = np.array([_travel_sign(params, k) for k in keys_all])
        drift = np.array([_drift_sign(params, k) for k in keys_all])
        corner_params = [params] + [params.replace(**{k: float(max(getattr(params, k) + c * sg * d, 0.0))
                                                      for k, sg, d in zip(keys_all, signs, se_cap) if sg})
                                    for signs in (sgn, drift) for c in (1.0, -1.0)] + extra_corners
        sims = [Simulator(cp, Ts=pred.Ts) for cp in corner_params]
        for cp in corner_params[len(corner_x):]:  # corners new to this attempt: their state so far
            corner_x.append(Simulator(cp, Ts=pred.Ts).run(modes, y0=y0).x_end.copy() if modes.size
                            else np.array([y0, 0.0, params.p_atm, params.p_atm]))
        hold_max = max(HOLD_MS)

        def _budget(n_end):  # the width the runs may spread over by sample n_end (SPREAD_BUDGET)
            return (L - 2 * margin) * (SPREAD_FREE + (SPREAD_BUDGET - SPREAD_FREE) * (n_end / n_total) ** SPREAD_POWER)
        stuck = False
        while modes.size < n_total:
            snaps.append((modes.size, z, T, M, d_prev, cur, len(blocks), lo_m, hi_m, [x.copy() for x in corner_x]))
            tail = modes[-CHUNK:] if modes.size else np.full(CHUNK, 3, dtype=np.int64)
            left = n_total - modes.size
            ranked = []
            rationed = False  # a candidate kept clear of the stops but spread the runs too soon
            pairs = [(m, a) for m in (1, 2) for a in PULSE_MS if a <= left or a == PULSE_MS[0]]

            def simulate(part, worker):
                # one run per pulse, with the longest hold; the shorter holds are its prefixes
                out = []
                for m, a in part:
                    blk = np.r_[np.full(a, m), np.full(hold_max, 3)].astype(np.int64)[:left]
                    out.append((m, a, blk, pred.run(z, T, np.r_[tail, blk], tail.size, d_prev, keep=True,
                                                     worker=worker)))
                return out

            parts = [pairs[w::len(pred.kerns)] for w in range(len(pred.kerns))]
            runs_ = [r for part in pool.map(simulate, parts, range(len(parts))) for r in part]
            spread0 = float(np.abs(T[0, 6:]) @ se_cap)  # the linearised half-width at the present state
            for m, a, blk, (X, J, zs, Ts_, ds) in runs_:
                spread = (np.abs(J[:, 0, 6:]) / (pred.unit / options.sigma_y)) @ se_cap
                low = np.minimum.accumulate(X[:, 0] - spread)
                high = np.minimum.accumulate(L - (X[:, 0] + spread))
                Jd = J[:, :, sel]
                cum = np.cumsum(np.einsum("nri,nrj->nij", Jd, Jd), axis=0)
                for b in HOLD_MS:
                    n = min(a + b, blk.size)
                    if n < min(a, blk.size) or low[n - 1] < margin or high[n - 1] < margin \
                            or not np.all(np.isfinite(X[:n])) or (n < left and abs(X[n - 1, 1]) > REST_SPEED):
                        continue
                    if spread[n - 1] > spread0 + 1e-9 and 2 * spread[n - 1] > _budget(modes.size + n):
                        rationed = True  # clear of the stops, but widening the envelope too soon: SPREAD_BUDGET
                        continue
                    M1 = M + cum[n - 1]
                    gain = (search_value(criterion, I0 + _schur(M1, nd) / inflation, power) - cur) / (n * Ts)
                    ranked.append((gain, blk[:n], zs[n - 1], Ts_[n - 1], ds[(n - 1) // CHUNK], M1, (m, a, n - a),
                                   float(low[n - 1]), float(high[n - 1])))
            best = None
            ranked.sort(key=lambda r: -r[0])
            width = _width(corner_x)
            # the corners most likely to fail first (those found by an earlier attempt, the drift ones)
            order = list(range(len(sims) - 1, 2, -1)) + [0, 1, 2]
            for cand in ranked[:MAX_CHECKS]:
                budget = max(width + 1e-9, _budget(modes.size + cand[1].size))
                ends = [None] * len(sims)
                for i in order:
                    r = sims[i].run(cand[1], x0=corner_x[i])
                    yy = r.x[:, 0]
                    if not r.success or yy.min() < margin or yy.max() > L - margin:
                        break
                    ends[i] = r.x_end.copy()
                else:
                    if _width(ends) > budget:
                        rationed = True  # clear of the stops, but spreading the runs too soon: SPREAD_BUDGET
                        continue
                    best, corner_x = cand, ends
                    break
            if best is None and blocks and blocks[-1]["mode"] == 3 and not rationed and left > FALLBACK_HOLD:
                # a second hold in a row: the valves have been closed and every run at rest since the
                # last check, so every candidate fails again; more holds would only pad the sequence
                # with closed valves (they did: 2.5 s of pulses and 7.5 s of holds for a 10 s design
                # whose ±SE corners had drifted to 0.048 and 0.568 m).  The design ends here, short.
                stuck = True
                break
            if best is None:  # nothing keeps clear of the stops: close the valves for a while
                blk = np.full(min(FALLBACK_HOLD, left), 3, dtype=np.int64)
                X, J, zs, Ts_, ds = pred.run(z, T, np.r_[tail, blk], tail.size, d_prev, keep=True)
                Jd = J[:, :, sel].reshape(-1, sel.size)
                spread = (np.abs(J[:, 0, 6:]) / (pred.unit / options.sigma_y)) @ se_cap
                best = (0.0, blk, zs[-1], Ts_[-1], ds[-1], M + Jd.T @ Jd, (3, blk.size, 0),
                        float(np.min(X[:, 0] - spread)), float(np.min(L - X[:, 0] - spread)))
                corner_x = [sim.run(blk, x0=x).x_end.copy() for sim, x in zip(sims, corner_x)]
            _, blk, z, T, d_prev, M, spec, low, high = best
            cur = search_value(criterion, I0 + _schur(M, nd) / inflation, power)
            modes = np.r_[modes, blk]
            blocks.append({"mode": int(spec[0]), "pulse_ms": int(spec[1]), "hold_ms": int(spec[2])})
            lo_m, hi_m = min(lo_m, low), min(hi_m, high)
        # -- the finished sequence on the exact simulator, nominal and at the worst ±SE corners
        sim_sens = SensorModel(pressure_cutoff=cutoff)
        runs = [Simulator(cp, Ts=Ts, sensors=sim_sens).run(modes, y0=y0) for cp in corner_params]
        tried = list(corner_params)
        y_ex = runs[0].y
        rest = rest_mask(y_ex, 1e-9)
        dirs = direction_mask(y_ex, rest, Ts)
        z0 = np.array([y0, 0.0, params.p_atm, params.p_atm, params.p_atm, params.p_atm])
        T0 = np.zeros((6, 6 + len(keys_all)))
        T0[:, :6] = np.eye(6)
        X, J, _, _, _ = pred.run(z0, T0, np.r_[np.full(CHUNK, 3), modes], CHUNK, 1, directions=dirs)
        dy = J[:, 0, 6:] / (pred.unit / options.sigma_y)  # dy/dθ [m per SI]
        for j in (int(np.argmin(y_ex)), int(np.argmax(y_ex))):
            for s in (-1, 1):
                shift = {k: float(getattr(params, k) + s * np.sign(dy[j, i]) * se_cap[i])
                         for i, k in enumerate(keys_all)}
                shift = {k: max(v, 1e-12) if getattr(params, k) > 0 else v for k, v in shift.items()}
                tried.append(params.replace(**shift))
                runs.append(Simulator(tried[-1], Ts=Ts, sensors=sim_sens).run(modes, y0=y0))
        ex_lo = min(float(np.min(r.x[:, 0])) for r in runs)
        ex_hi = min(float(L - np.max(r.x[:, 0])) for r in runs)
        short = MARGIN_M - min(ex_lo, ex_hi)
        if short <= 0 or attempt == RETRIES or fixed is not None:
            break
        # the block checks missed a worse corner: again from the block before it came too close,
        # with that corner among the checked ones
        bad = [(cp, r) for cp, r in zip(tried, runs) if min(r.x[:, 0].min(), L - r.x[:, 0].max()) < MARGIN_M]
        extra_corners += [cp for cp, _ in bad if all(cp is not c for c in corner_params)]
        first = min(int(np.flatnonzero((r.x[:, 0] < MARGIN_M) | (r.x[:, 0] > L - MARGIN_M))[0]) for _, r in bad)
        i = max(max(j for j, sn in enumerate(snaps) if sn[0] <= first) - 1, 0)
        size, z, T, M, d_prev, cur, nb, lo_m, hi_m, corner_x = snaps[i]
        modes, blocks, snaps = modes[:size], blocks[:nb], snaps[:i]
        corner_x = [x.copy() for x in corner_x]
        margin += 5e-3
    Jd = J[:, :, sel].reshape(-1, sel.size)
    S_new = _schur(Jd.T @ Jd + np.eye(6 + nd) * np.r_[np.full(6, 1e-6), np.zeros(nd)], nd) / inflation
    C_after = np.linalg.inv(I0 + S_new)
    after = {k: float(np.sqrt(C_after[i, i]) * units[i]) for i, k in enumerate(keys)}
    before = {k: unc[k] for k in keys}
    ok = ex_lo >= MARGIN_M and ex_hi >= MARGIN_M and all(r.success for r in runs)
    status = "margin" if not ok else ("short" if stuck else "ok")
    msg = (f"designed {modes.size * Ts:g} s of open-loop modes ({len(blocks)} blocks) for "
           f"{', '.join(keys)} from rest at y0 = {y0:g} m ({CRITERIA[criterion].split(' (')[0]})")
    if fixed is not None:
        msg = f"predicted for the given {modes.size * Ts:g} s of modes for {', '.join(keys)} from rest at y0 = {y0:g} m"
    if stuck:
        msg += (f"; only {modes.size * Ts:g} of the {duration:g} s asked: after that no block kept the nominal "
                f"plant and every ±SE corner of the fitted keys clear of the stops (open loop, their positions "
                f"drift apart); run it, refit with the new log and design again")
    if not ok:
        msg += (f"; on the exact simulator the piston comes within {min(ex_lo, ex_hi) * 1e3:.1f} mm of a stop "
                f"(less than {MARGIN_M * 1e3:.0f} mm): shorten --duration or start nearer mid-stroke")
    pool.shutdown()
    return DesignResult(success=ok, status=status, message=msg, keys=keys, Ts=Ts, y0=y0, modes=modes,
                        stderr_before=before, stderr_after=after,
                        criterion={"name": CRITERIA[criterion].split(" (")[0], "letter": criterion,
                                   "log_det_before": float(_logdet(I0)),
                                   "log_det_after": float(_logdet(I0 + S_new)),
                                   "before": criterion_values(I0), "after": criterion_values(I0 + S_new),
                                   "power": power if criterion == "E" else None,
                                   "stderr_inflation": inflation,
                                   "values": {k: float(v) for k, v in zip(keys, vals)}, "cutoff_hz": cutoff},
                        margins={"predicted_lower_m": lo_m, "predicted_upper_m": hi_m, "exact_lower_m": ex_lo,
                                 "exact_upper_m": ex_hi, "internal_m": margin, "attempts": attempt + 1},
                        blocks=blocks, wall_s=time.perf_counter() - t_all,
                        plant=str(plant), requested_s=float(duration))


def write_design(result: DesignResult, out) -> Path:
    """The command file ``t, mode`` with the design's header."""
    from pneumaopt.logs import write_log
    meta = {"source": "pneumaopt design", "plant": result.plant, "design_keys": " ".join(result.keys),
            "criterion": result.criterion["name"], "y0_m": repr(result.y0), "start": "rest, both chambers at P0",
            "stderr_before": " ".join(f"{k}={v:.6g}" for k, v in result.stderr_before.items()),
            "stderr_after_predicted": " ".join(f"{k}={v:.6g}" for k, v in result.stderr_after.items())}
    t = np.arange(result.modes.size) * result.Ts
    return write_log(Path(out), {"t": t, "mode": result.modes}, meta=meta)
