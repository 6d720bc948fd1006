"""``identify``: fit the free parameter groups of a plant from bench logs (docs/design.md §8).

Steps: (1) read the plant (with its optional ``[fit]`` table) and the logs; check that the logs can
inform the free parameters; (2) equation-error starting values and the valve delays on the sample
grid (:mod:`identification.starts`); (3) output-error refinement by multiple shooting over all
logs with IPOPT (:mod:`identification.problem`); (4) standard errors and correlations from the
Gauss–Newton matrix at the solution; (5) a validation replay of every log's commands through the
EXACT simulator (:class:`pneumaopt.simulation.Simulator`) with the fitted parameters.
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from pneumaopt.errors import ConfigError, DataError, SolverError, suggest
from pneumaopt.logs import Log, check_plausible, read_log
from pneumaopt.provenance import provenance
from pneumaopt.results import Result, StatusTable, solver_succeeded

from .experiments import Experiment, clamp_evidence, declared_locked, declares_cutoff, experiment_from_log, replay
from .identifiability import MAX_REL_SD_COMBINATION, describe, friction_bands, poor_combinations
from .groups import MOTION_KEYS, PRESSURE_KEYS, FitPlant, default_bounds, parse_free, read_fit_plant
from . import frictionlaw, modelform
from .problem import DELAY_KEY, LAG_KEY, Z_SCALE, FitOptions, MultipleShooting
from .starts import friction_starts, pressure_delay_estimate, valve_starts

#: block length [s] of the sandwich covariance (see _covariance)
COV_BLOCK_S = 0.5
#: other sandwich block lengths [s]: the reported error of each key is the largest over these and COV_BLOCK_S
COV_BLOCKS_CHECK = (1.0, 2.0)
#: relative standard error above which a parameter counts as not identified
MAX_REL_SE = 0.5
#: a validation NRMSE (of any signal of any log) above this is a failed fit: the fitted model does
#: not explain the data (a good fit of a bench log replays within 1-3 %)
MAX_NRMSE = 0.25
#: an unmodelled pressure filter [s] above this, found in the residuals, is reported (a tenth of the
#: 95 Hz filter of the paper's bench)
MIN_REPORTED_LAG = 5e-4
#: the model-form correction is not applied when the exact-simulator replay of the corrected
#: parameters misses the logs by more than this NRMSE and three times the uncorrected one (the
#: corrected and uncorrected replays of the check plant's 22 s logs: 0.29 % and 0.16 %)
MODEL_FORM_NRMSE = 0.05
#: correlation magnitude above which a pair counts as not separately identified, unless each key's
#: own error is small (CORRELATED_REL_SE)
MAX_CORR = 0.99
#: a key correlated beyond MAX_CORR with another is still determined when its own standard error is
#: at most this share of its value.  Its error is the marginal one, which already contains the
#: trade-off along the pair's valley: the truth lies within it as for any other key.  What the
#: correlation says is that the logs separate the pair worse than each of its keys from the rest,
#: so the pair is named (a warning with the correlation) without declaring either undetermined.  The
#: bound is the one at which a combination is named (identifiability.MAX_REL_SD_COMBINATION, 10 %):
#: a valley that long is where the linearised errors are least to be trusted.  (The shipped 30 s bench
#: logs: tau_open and tau_close correlate 0.997 with errors of a few per cent, and the estimates lie
#: 0.4 / 0.5 of them from the truth.)
CORRELATED_REL_SE = MAX_REL_SD_COMBINATION
#: share of a key's information from its prior above which the prior holds the key (provenance)
PRIOR_HOLDS = 0.5
#: fewest samples with a valve open (valve group) / with the piston moving (friction group)
MIN_VALVE_SAMPLES = 100
MIN_MOVING_SAMPLES = 200


#: the status words of an :class:`IdentificationResult`
FIT_STATUS = StatusTable("fit", {
    "converged": (True, "IPOPT converged (solve succeeded, or to its acceptable level)"),
    "not converged": (False, "IPOPT stopped before converging; the result is the last iterate"),
    "not explained": (False, "IPOPT converged, but the exact-simulator replay with the fitted parameters "
                             "does not explain the logs (a validation NRMSE above MAX_NRMSE)"),
})


@dataclasses.dataclass
class IdentificationResult(Result):
    """The outcome of :func:`identify` (attributes as scipy's ``OptimizeResult``).

    success, status, message : IPOPT converged; a word of :data:`FIT_STATUS`; a sentence for people
    solver_status : IPOPT's return status
    params       : the fitted parameter set
    free         : the fitted keys
    x            : key -> fitted value [SI]
    start        : key -> starting value [SI]
    stderr       : key -> standard error [SI]: the statistical one (block sandwich: robust to correlated
                   residuals) and, where the model-form step ran, the fit model's bias, and where the
                   friction-law step ran, the friction law's form: ``√(stat² + bias² + law²)``
    stderr_stat  : key -> the statistical part of ``stderr`` [SI], scaled by the logs' misfit (``misfit``)
    model_form   : the model-form step (:mod:`identification.modelform`): ``applied``; ``bias``,
                   ``stderr_model`` per key [SI]; ``uncorrected`` the estimate before the correction;
                   ``correction`` the shift applied per key [SI] (``-bias`` where every key is corrected;
                   with a key refused, the others' shift given that it stays; see _apply_model_form);
                   the refit's ``status``, ``iterations``; or the ``reason`` it was not made
    friction_law : the friction-law step (:mod:`identification.frictionlaw`): ``applied``; the family's
                   ``exponents``; ``stderr_law`` per friction key [SI]; per direction the exponent's
                   sd, the refits and the objective at each exponent; the refits' ``status`` and
                   ``iterations``; or the ``reason`` it was not made
    misfit       : per log with pressures the ratio of the fit's pressure residuals' RMS to the log's
                   own sensor noise (``ratio``, ``rms_pa``, ``noise_pa``) and per key the scale of its
                   statistical error that follows (``scale_by_key``; see :func:`_misfit`), and the
                   largest ratio among the logs that inform the key (``worst_ratio_by_key``)
    stderr_white : key -> the purely statistical standard error (independent residuals assumed)
    corr         : (nf, nf) correlation matrix in ``free`` order
    unidentified : keys the data cannot pin down (relative SE > 50 %, or |corr| > 0.99 with another
                   and a relative SE above 10 %: a pair correlated so with both errors small is named
                   in a warning, both keys determined; see ``CORRELATED_REL_SE``)
    undetermined_combinations : principal directions of the relative covariance that the logs do
                   not determine: ``{"keys", "loadings", "rel_sd", "message"}``
                   (:mod:`identification.identifiability`)
    friction_bands : per direction the speeds in the logs and the standard error of F(v) over them [N]
    sensor       : the pressure filter: declared cut-off, fitted lag and its standard error, the
                   cut-off that fits (``fitted_cutoff_hz``), whether the declared one fits
    warnings     : sentences about the above
    notices      : what was assumed about the logs (a log recognised as clamped: file, force, limit)
    profiles     : per ``profile`` key its profile likelihood (:mod:`identification.profile`)
    stderr_curv  : key -> the curvature-only standard error (inverse Gauss–Newton matrix, residuals in
                   their nominal scales; what a prior is weighed against)
    validation   : per log ``{"name", "nrmse": {"y", "pa", "pb"}, ...}`` from the exact simulator
    cost         : final objective;  nit : IPOPT iterations;  wall_s : fit time [s]
    replays      : per log the simulated run (:class:`~pneumaopt.simulation.SimResult`)
    """

    success: bool
    status: str
    message: str
    params: Any
    free: tuple
    x: dict
    start: dict
    stderr: dict
    corr: np.ndarray
    unidentified: list
    warnings: list
    validation: list
    cost: float
    nit: int
    wall_s: float
    timings: dict
    options: FitOptions
    stderr_white: dict = dataclasses.field(default_factory=dict)
    replays: list = dataclasses.field(default_factory=list, repr=False)
    experiments: list = dataclasses.field(default_factory=list, repr=False)
    provenance: dict = dataclasses.field(default_factory=dict)
    notices: list = dataclasses.field(default_factory=list)
    profiles: list = dataclasses.field(default_factory=list)
    stderr_curv: dict = dataclasses.field(default_factory=dict)
    sensor: dict = dataclasses.field(default_factory=dict)
    stderr_blocks: dict = dataclasses.field(default_factory=dict)
    undetermined_combinations: list = dataclasses.field(default_factory=list)
    friction_bands: list = dataclasses.field(default_factory=list)
    cov_scaled: Any = dataclasses.field(default=None, repr=False)
    stderr_stat: dict = dataclasses.field(default_factory=dict)
    model_form: dict = dataclasses.field(default_factory=dict)
    friction_law: dict = dataclasses.field(default_factory=dict)
    misfit: dict = dataclasses.field(default_factory=dict)
    solver_status: str = ""

    STATUS = FIT_STATUS

    def to_toml(self) -> str:
        """The fitted plant file: parameters, ``[uncertainty]`` and ``[provenance]``."""
        return self.params.to_toml(uncertainty=self.stderr, provenance=self.provenance)

    def to_dict(self) -> dict:
        """The fit as plain data (what ``pneumaopt identify --json`` prints, with ``written``)."""
        return {**self.result_fields(), "solver_status": self.solver_status, "model": self.params.MODEL, "free": list(self.free), "x": self.x, "start": self.start,
                "stderr": self.stderr, "stderr_white": self.stderr_white, "stderr_stat": self.stderr_stat,
                "model_form": self.model_form, "friction_law": self.friction_law, "misfit": self.misfit,
                "rel_stderr": {k: (self.stderr[k] / abs(self.x[k]) if self.x[k] else None) for k in self.free},
                "corr": [[round(float(c), 6) for c in row] for row in self.corr],
                "unidentified": self.unidentified, "warnings": self.warnings, "notices": self.notices,
                "profiles": self.profiles, "validation": self.validation,
                "cost": self.cost, "nit": self.nit, "wall_s": self.wall_s, "timings": self.timings,
                "sensor": self.sensor, "undetermined_combinations": self.undetermined_combinations,
                "friction_bands": self.friction_bands}

    def format(self) -> str:
        """The message, the fitted parameters with their standard errors, the validation, the profile
        intervals and the warnings."""
        form = self.model_form.get("stderr_model", {}) if self.model_form.get("applied") else {}
        head = f"{'parameter':<11} {'start':>12} {'fitted':>12} {'std. error':>11} {'rel.':>8}"
        lines = [self.message, head + (f" {'of it model-form':>17}" if form else "")]
        for k in self.free:
            rel = self.stderr[k] / abs(self.x[k]) if self.x[k] else math.inf
            row = f"{k:<11} {self.start[k]:>12.5g} {self.x[k]:>12.5g} {self.stderr[k]:>11.3g} {rel:>8.2%}"
            if form:
                row += f" {form.get(k, 0.0):>17.3g}"
            lines.append(row)
        if form:
            lines.append("model-form: the estimate is corrected by the fit model's own bias (the exact simulator's "
                         "replay of the logs refitted), and its size is part of the standard error")
        lines.append("validation replay (exact simulator), NRMSE:")
        for row in self.validation:
            n = row["nrmse"]
            cells = ", ".join(f"{s} {100 * n[s]:.2f} %" for s in ("y", "pa", "pb")
                              if n[s] is not None and math.isfinite(n[s]))
            lines.append(f"  {row['name']}: {cells}")
        for row in self.profiles:
            lo = "unbounded" if row["lower"] is None else f"{row['lower']:.5g}"
            hi = "unbounded" if row["upper"] is None else f"{row['upper']:.5g}"
            unit = f" {row['unit']}" if row.get("unit") else ""
            lines.append(f"profile {row['key']}: 95 % interval [{lo}, {hi}]{unit} (quadratic from the reported error: "
                         f"[{row['quadratic'][0]:.5g}, {row['quadratic'][1]:.5g}])")
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def nrmse(measured: np.ndarray, simulated: np.ndarray) -> float:
    """RMS error normalised by the measured range (0 = perfect, 1 = error as large as the signal's span)."""
    span = float(np.ptp(measured))
    if span <= 0:
        return float("nan")
    return float(np.sqrt(np.mean((simulated - measured) ** 2)) / span)


def validate(params, experiments: Sequence[Experiment], cutoff_hz: float | None = None):
    """Exact-simulator replay of each log; NRMSE of y, pa, pb per log (``cutoff_hz``: the fitted
    filter of the logs that declare one)."""
    rows, runs = [], []
    for e in experiments:
        r = replay(params, e, cutoff_hz)
        runs.append(r)
        row = {"name": e.name, "samples": e.n, "locked": e.locked, "success": bool(r.success),
               "nrmse": {"y": None if e.locked else nrmse(e.y, r.y),
                         "pa": nrmse(e.pa, r.pa) if e.has_pressures else None,
                         "pb": nrmse(e.pb, r.pb) if e.has_pressures else None}}
        rows.append(row)
    return rows, runs


def _same_file(a, b) -> bool:
    try:
        return Path(a).resolve() == Path(b).resolve()
    except (OSError, RuntimeError):
        return str(a) == str(b)


def _load_logs(logs, params, need_pressures: bool, options: FitOptions, locked=(), pressure_cutoff=None,
               notes=None):
    """The experiments of ``logs`` and the notices about what was assumed (clamped pistons found
    in the data); also per log how it was read (``"locked"``: from where, ``"cutoff_hz"``).
    ``notes`` collects the magnitude checks' remarks (:func:`pneumaopt.logs.check_plausible`)."""
    stroke = params.stroke
    if pressure_cutoff is not None and not (np.isfinite(pressure_cutoff) and pressure_cutoff >= 0):
        raise DataError(f"--pressure-cutoff must be a number of Hz >= 0 (0: no filter), got {pressure_cutoff!r}.")
    locked = [str(x) for x in (locked or ())]
    matched = set()
    exps, notices, how = [], [], []
    for item in logs:
        if isinstance(item, Experiment):
            exps.append(item)
            how.append({"name": item.name, "locked": "given", "cutoff_hz": item.cutoff_hz})
            continue
        if isinstance(item, Log):
            log, name = item, item.path or f"log{len(exps) + 1}"
        else:
            log, name = read_log(item, stroke=stroke, require=("y",)), Path(item).name
        # magnitudes against the plant: a log in bar or mm is refused, not fitted to nonsense
        found = check_plausible(log, plant=params, where=log.path or name)
        if notes is not None:
            notes.extend(found)
        mark = [x for x in locked if log.path is not None and (x == str(log.path) or _same_file(x, log.path))]
        matched.update(mark)
        if need_pressures and not log.has_pressures:
            raise DataError(f"log '{log.path or name}' has no chamber pressures 'pa' and 'pb', but the free "
                            f"parameters include valve or volume parameters, which only pressures inform. "
                            f"Log pa and pb, or fit only --free friction (or mass) with this log.")
        said = declared_locked(dict(log.meta), str(log.path or name))
        source = "--locked" if mark else ("metadata" if said is not None else "free")
        force_lock = True if mark else None
        if not mark and said is None:
            ev = clamp_evidence(log, params, options.end_margin)
            if ev is not None:
                force_lock, source = True, "detected"
                notices.append(f"log '{log.path or name}': the position never moves (span "
                               f"{ev['span_m'] * 1e3:.3g} mm) while the measured pressure force reaches "
                               f"{ev['force_n']:.0f} N (above {ev['limit_n']:.0f} N, more than any plausible "
                               f"friction of this plant could hold, for {ev['time_s']:.2f} s); it is taken as "
                               f"a clamped-piston valve test. Pass --locked {log.path or name} to say so, or "
                               f"write '# locked: false' in the log if the piston was free.")
        e = experiment_from_log(log, stroke=stroke, end_margin=options.end_margin,
                                rest_detection=options.rest_detection, name=name, locked=force_lock,
                                default_cutoff_hz=0.0 if pressure_cutoff is None else float(pressure_cutoff))
        exps.append(e)
        how.append({"name": e.name, "locked": source if e.locked else "free",
                    "cutoff_hz": e.cutoff_hz,
                    "cutoff_from": "metadata" if declares_cutoff(dict(log.meta)) else
                    ("--pressure-cutoff" if pressure_cutoff is not None else "none declared")})
    for x in locked:
        if x not in matched:
            raise DataError(f"--locked {x!r} is not one of the --log files; give the same path as its --log.")
    if not exps:
        raise DataError("identify needs at least one --log.")
    Ts = {round(e.Ts, 12) for e in exps}
    if len(Ts) > 1:
        raise DataError(f"the logs have different sampling periods ({', '.join(f'{t:g} s' for t in sorted(Ts))}); "
                        f"fit logs of one sampling period together.")
    return exps, notices, how


def _check_excitation(exps: list[Experiment], free, options: FitOptions):
    N = options.interval
    usable = sum(int(e.usable.sum()) for e in exps)
    if usable < 3 * N:
        raise DataError(f"the logs hold {usable} usable samples (away from the end stops), too few to fit: "
                        f"at least {3 * N} are needed. Record longer logs.")
    if any(k in PRESSURE_KEYS for k in free):
        opened = sum(int((e.valves.any(axis=1) & e.usable).sum()) for e in exps)
        if opened < MIN_VALVE_SAMPLES:
            raise DataError(f"the logs have a valve open in only {opened} usable samples; the valve parameters "
                            f"need at least {MIN_VALVE_SAMPLES} (a log too short or without valve activity "
                            f"cannot excite them). Record a longer valve test.")
    if any(k in MOTION_KEYS for k in free):
        moving = sum(int((~e.rest & e.usable).sum()) for e in exps if not e.locked)
        if moving < MIN_MOVING_SAMPLES:
            raise DataError(f"the logs show the piston moving in only {moving} usable samples; the friction "
                            f"(and mass) parameters need at least {MIN_MOVING_SAMPLES}. Add a log with the "
                            f"piston free and moving, or drop 'friction' from --free.")


def _stage(params, keys, bounds, exps, options: FitOptions, prior=None, lag=None, sensor_delay=None) -> dict | None:
    """A preliminary fit of ``keys`` alone on ``exps`` (the other keys held at ``params``; ``lag``
    and ``sensor_delay`` as :class:`MultipleShooting`'s); None when the logs cannot be cut into
    intervals or the fit returns non-finite values."""
    # a stage gives the joint fit its start: it stops at the default tolerances even when the fit
    # is asked for stricter ones (with a held sensor delay, the noise-free logs of the fit model
    # leave the stages a residual, and at tol 1e-12 the friction stage ran to its 100-iteration cap)
    default = FitOptions()
    options = dataclasses.replace(options, tol=max(options.tol, default.tol),
                                  obj_change_tol=max(options.obj_change_tol, default.obj_change_tol))
    try:
        prob = MultipleShooting(params, keys, {k: bounds[k] for k in keys}, exps, options, prior=prior, lag=lag,
                                sensor_delay=sensor_delay)
    except DataError:
        return None
    th0 = np.array([getattr(params, k) for k in keys] + ([lag[0]] if prob.fit_lag else []))
    th, Z, st, _ = prob.solve(th0, prob.initial_nodes())
    if not (np.all(np.isfinite(th)) and np.all(np.isfinite(Z))):
        return None
    names = list(keys) + ([LAG_KEY] if prob.fit_lag else [])
    return {"free": names, "logs": [e.name for e in exps],
            "x": {k: float(np.clip(v, *b)) for k, v, b in zip(names, th, prob.bounds)},
            "status": str(st.get("return_status", "unknown")), "iterations": int(st.get("iter_count", -1)),
            "nodes": {id(e): Z[prob.node_exp == j] for j, e in enumerate(exps)}}


#: a pressure delay is undone by whole samples up to this share of a sample below its estimate
#: (the fitted lag and the fitted rest of the delay take up what is left; on the check logs a 1 ms delay was estimated 0.90 ms, a
#: 2 ms one 1.74 ms, and a filter 30 % slower than declared looked like 0.56 ms)
SHIFT_ROUND = 0.4


#: beyond the whole samples undone, the rest of a pressure delay is fitted when the force balance
#: through the clamped logs' lag puts it at this share of a sample or more, or when that lag is not
#: the declared filter's (off by more than LAG_MISMATCH: the chain is then another filter, whose
#: delay need not be whole samples).  A 95 Hz second-order filter's rest was 0.45 ms (held at the
#: whole sample, the valve delays took it up: +9 % / +15 % on the check plant's 22 s logs); on the
#: logs of the +y-sweep shape the force balance put it at 0.12 ms through the clamped logs' lag of
#: 1.10 ms (declared 1.68 ms), it was held and the valve delays came out +11 % / +14 %.  A 1 ms
#: converter delay's rest was -0.05 ms (the declared lag fits), and fitted, IPOPT cycled about the
#: optimum to its iteration cap on a 4 s free run (objective ±0.6 %, steps of 1.5 scaled units
#: accepted alternately by the filter's two criteria; still so with FitOptions.obj_settled), which
#: holding it at the sample avoids
REST_MIN = 0.2

#: beyond the whole samples undone, the rest is fitted within this share of a sample of its force
#: balance estimate through the clamped logs' lag.  The clamped logs fix each valve delay plus the
#: sensor delay, and only the free-piston logs split them: on the check plant's 22 s logs through a
#: 95 Hz second-order filter the joint fit moved the rest from its estimate of 0.48 ms to -0.06 ms
#: at its 60-iteration cap, the valve delays taking up the difference (+11 % / +14 %); fitted from
#: the same start, another code's fit kept it at 0.40 ms with the valve delays within 3.4 %
REST_RANGE = 0.3


#: a declared filter "does not fit" when the fitted lag differs from it by more than this share
#: of the declared time constant AND by more than 3 standard errors
LAG_MISMATCH = 0.15


#: a fitted sensor delay [s] beyond the declared filter smaller than this (and than 3 standard
#: errors) is consistent with the declared filter (a tenth of a sampling period at 1 kHz)
MIN_REPORTED_DELAY = 1e-4


def _sensor_report(prob: MultipleShooting, theta, se, corr, declared, free_keys, shift_s: float = 0.0) -> dict:
    """What the fit says about the pressure-sensor chain (see FitOptions.sensor_lag and
    sensor_delay); ``shift_s`` the whole samples of delay undone in the data before the fit."""
    out: dict[str, Any] = {"declared_cutoff_hz": declared[0] if len(declared) == 1 else (declared or 0.0),
                           "lag_fitted": bool(prob.fit_lag), "warnings": []}
    if not prob.fit_lag:
        if len(declared) > 1:
            out["warnings"].append(f"the logs declare different pressure filters ({', '.join(f'{c:g} Hz' for c in declared)}); "
                                   f"their lags were not fitted. Fit logs of one sensor chain together.")
        return out
    i = prob.i_lag
    tau, s_tau = float(theta[i]), float(se[i])
    tau_d = 1.0 / (2.0 * np.pi * declared[0])
    out.update({"declared_lag_s": tau_d, "lag_s": tau, "lag_stderr_s": s_tau,
                "fitted_cutoff_hz": 1.0 / (2.0 * np.pi * tau),
                "lag_corr": {k: round(float(corr[i, j]), 4) for j, k in enumerate(free_keys)}})
    fits = abs(tau - tau_d) <= max(LAG_MISMATCH * tau_d, 3.0 * s_tau)
    delay, s_delay = shift_s, 0.0
    if prob.fit_delay:
        j = prob.i_delay
        delay, s_delay = shift_s + float(theta[j]), float(se[j])
        lo, hi = prob.bounds[j]
        # at an end of its range, unless that end is no delay at all (the declared filter's own)
        near = [b for b in (lo, hi) if abs(theta[j] - b) < 0.01 * (hi - lo) and abs(shift_s + b) > 0.01 * (hi - lo)]
        out.update({"delay_fraction_s": float(theta[j]), "delay_fraction_stderr_s": s_delay,
                    "delay_at_bound": bool(near),
                    "delay_corr": {k: round(float(corr[j, m]), 4) for m, k in enumerate(free_keys)}})
    out["delay_fitted_s"] = float(delay)
    # (a delay undone by whole samples alone has its own warning, see identify)
    delayed = prob.fit_delay and abs(delay) > max(MIN_REPORTED_DELAY, 3.0 * s_delay)
    out["declared_fits"] = bool(fits and not delayed)
    # the first-order filter with the same delay at low frequencies (lag + delay)
    total = tau + delay
    out["equivalent_cutoff_hz"] = 1.0 / (2.0 * np.pi * total) if total > 0 else None
    if not out["declared_fits"]:
        if delayed:
            what = (f"the pressures follow as a first-order lag of {tau * 1e3:.2f} ± {s_tau * 1e3:.2f} ms "
                    f"{'delayed' if delay > 0 else 'advanced'} by {abs(delay) * 1e3:.2f} ± {s_delay * 1e3:.2f} ms")
            kind = (" (a discrete first-order filter at the sampling rate leads its analog version by about half a "
                    "sample)" if delay < 0 else " (a second-order filter, or a converter or bus delay, looks like "
                    "this)")
            fix = (f"The fit used the fitted lag and delay. A first-order filter of "
                   f"{out['equivalent_cutoff_hz']:.3g} Hz has the same total lag (--pressure-cutoff "
                   f"{out['equivalent_cutoff_hz']:.3g}); with --pressure-cutoff {out['fitted_cutoff_hz']:.3g} the lag "
                   f"is declared and the delay still fitted." if out["equivalent_cutoff_hz"] else
                   "The fit used the fitted lag and delay.")
        else:
            what = (f"the pressures lag by {tau * 1e3:.2f} ± {s_tau * 1e3:.2f} ms, as a first-order filter of "
                    f"{out['fitted_cutoff_hz']:.3g} Hz would")
            kind = " (a cut-off other than the declared one)"
            fix = f"The fit used the fitted lag; to state it, pass --pressure-cutoff {out['fitted_cutoff_hz']:.3g}."
        out["warnings"].append(
            f"the declared pressure filter ({declared[0]:g} Hz first order, a lag of {tau_d * 1e3:.2f} ms) does not "
            f"fit the data: {what}{kind}. {fix}")
    if out.get("delay_at_bound"):
        out["warnings"].append(
            f"the fitted pressure delay ({delay * 1e3:.2f} ms) is at the end of its range ({(shift_s + lo) * 1e3:.2f}"
            f"…{(shift_s + hi) * 1e3:.2f} ms, about the force balance's estimate): the sensor chain is not what the "
            f"fit can model; check the bench's pressure filter and converter, and declare the cut-off that fits.")
    return out


def _shift_pressures(e: Experiment, shift: int) -> Experiment:
    """``e`` with its pressures read ``shift`` samples later (a sensor delay undone); the last
    ``shift`` samples are not fitted."""
    if not e.has_pressures:
        return e
    usable = e.usable.copy()
    usable[-shift:] = False
    pad = lambda p: np.concatenate([p[shift:], np.full(shift, p[-1])])  # noqa: E731
    return dataclasses.replace(e, pa=pad(e.pa), pb=pad(e.pb), usable=usable)


def _residual_lag(prob: MultipleShooting, w: np.ndarray, declared) -> dict:
    """An unmodelled low-pass of the pressure sensors, from the residuals.  A first-order filter of
    time constant ``τ`` reads ``p − τ·ṗ + τ²·p̈ − …``: fitted valve delays absorb its lag (the
    ``ṗ`` term, which is why the delays come out long), but not its smoothing, so the residuals
    keep ``≈ (τ²/2)·p̈`` after a delay shift.  The least-squares regression of the pressure
    residuals on the modelled ``−ṗ`` and ``p̈`` gives the lag left over ``δ`` and the smoothing
    ``c``; ``τ ≈ √(2c) + δ`` is the filter that would fit.  Used when the lag is not fitted (no
    filter declared, or FitOptions.sensor_lag off)."""
    _, Zn, Zout, _ = prob._run(w, False)
    Y, _ = prob._outputs(Zn, Zout)
    G = np.zeros((2, 2))
    rhs = np.zeros(2)
    for c in (1, 2):
        m = Y[:, :, c]
        d1 = np.gradient(m, prob.Ts, axis=1)
        d2 = np.gradient(d1, prob.Ts, axis=1)
        ok = prob.wt[:, :, c] > 0
        ok[:, :2] = ok[:, -2:] = False  # one-sided differences at the interval ends
        X = np.stack([-d1[ok], d2[ok]], axis=1)
        G += X.T @ X
        rhs += X.T @ (prob.meas[:, :, c] - m)[ok]
    try:
        delta, smooth = np.linalg.solve(G, rhs)
    except np.linalg.LinAlgError:
        return {}
    tau = float(np.sqrt(2.0 * max(smooth, 0.0)) + max(delta, 0.0))
    out = {"residual_lag_s": float(delta), "residual_smoothing_s2": float(smooth), "residual_filter_s": tau}
    if tau > MIN_REPORTED_LAG:
        tau_all = tau + (1.0 / (2.0 * np.pi * declared[0]) if len(declared) == 1 else 0.0)
        fc = 1.0 / (2.0 * np.pi * tau_all)
        out["suggested_cutoff_hz"] = fc
        have = f"declare a {declared[0]:g} Hz filter" if declared else "declare no pressure filter"
        out["undeclared_lag"] = (
            f"the pressure residuals show a sensor low-pass of about {tau * 1e3:.2f} ms that the logs do not "
            f"model (they {have}): an undeclared filter makes the fitted valve delays come out long. "
            f"Refit with --pressure-cutoff {fc:.3g} (the first-order filter of that lag) or with the "
            f"bench's true cut-off.")
    return out


def _file_id(e: Experiment) -> dict:
    out = {"name": e.name, "samples": e.n}
    if e.log.path and Path(e.log.path).is_file():
        out["sha256"] = hashlib.sha256(Path(e.log.path).read_bytes()).hexdigest()
    return out


def identify(plant, logs, free: "str | Sequence[str]" = "valve,friction", *,
             options: FitOptions | None = None, start: dict | None = None, locked: Sequence = (),
             pressure_cutoff: float | None = None, prior: dict | None = None,
             profile: Sequence[str] = (), progress=None) -> IdentificationResult:
    """Fit ``free`` (groups or keys, see :mod:`identification.groups`) of ``plant`` from ``logs``.

    plant   : preset name, plant TOML path (may carry ``[fit.start]``/``[fit.bounds]``), a
              :class:`~identification.groups.FitPlant` or a parameter set
    logs    : CSV paths, :class:`~pneumaopt.logs.Log` objects or prepared experiments
    start   : key -> starting value, overriding the equation-error estimates and ``[fit.start]``
    locked  : paths of logs (among ``logs``) recorded with the piston clamped
    pressure_cutoff : the pressure filter's cut-off [Hz] of every log that declares none
    prior   : key -> (mean, sd) [SI], Gaussian priors on free keys (a MAP fit), over the plant
              file's ``[fit.prior]``; a prior on a key that is not free is bad input
    profile : free keys to compute profile-likelihood intervals of (:mod:`identification.profile`)
    progress: called with a short phrase as each phase starts (the command line prints it on stderr)

    Raises :class:`DataError` for bad input, :class:`SolverError` when the fit fails numerically.
    """
    t_all = time.perf_counter()
    options = options or FitOptions()
    if isinstance(plant, FitPlant):
        fp = plant
    elif hasattr(plant, "MODEL"):
        fp = FitPlant(plant, plant.MODEL, {}, {})
    else:
        fp = read_fit_plant(plant)
    base = fp.parameters
    model = base.MODEL
    free_keys = parse_free(free if isinstance(free, str) else ",".join(free), model)
    priors = dict(fp.prior)
    for k, v in (prior or {}).items():
        priors[k] = (float(v[0]), float(v[1]))
    profile = [str(k).strip() for k in ((profile.split(",") if isinstance(profile, str) else profile) or ())
               if str(k).strip()]
    for k in profile:
        if k not in free_keys:
            raise ConfigError(f"--profile: '{k}' is not a free key (--free gives {', '.join(free_keys)}); a profile "
                              f"re-fits the others with it held, so it must be fitted." + suggest(k, free_keys))
    from_file = f"{plant}: " if isinstance(plant, (str, Path)) and not hasattr(plant, "MODEL") else ""
    for k, (m, sd) in priors.items():
        where = from_file if k in fp.prior and not (prior and k in prior) else ""
        if k not in free_keys:
            raise ConfigError(f"{where}[fit.prior] {k}: '{k}' is not free (--free gives {', '.join(free_keys)}); a prior "
                              f"acts only on a fitted key. Add '{k}' to --free or remove its prior.")
        if not (np.isfinite(m) and np.isfinite(sd) and sd > 0):
            raise ConfigError(f"{where}[fit.prior] {k}: the mean must be finite and the sd > 0, got mean {m!r}, sd {sd!r}.")
    need_p = any(k in PRESSURE_KEYS for k in free_keys)
    log_notes: list[str] = []
    exps, notices, log_how = _load_logs(logs, base, need_p, options, locked, pressure_cutoff, notes=log_notes)
    _check_excitation(exps, free_keys, options)
    say = progress or (lambda phrase: None)
    timings = {}
    say(f"starting values of {len(free_keys)} parameter(s) from {len(exps)} log(s)")
    # -- a pure delay of the pressure sensors (whole samples; the fitted lag takes up the rest)
    delay_info = pressure_delay_estimate(base, exps) if options.sensor_delay and need_p else {}
    # with the declared filter's lag fitted (see below), the delay's rest beyond whole samples is
    # fitted too (FitOptions.sensor_delay), started at the estimate, negative ones included
    chain_fitted = options.sensor_lag and any(e.has_pressures and not e.locked for e in exps) \
        and len({float(e.cutoff_hz) for e in exps if e.has_pressures and e.cutoff_hz > 0}) == 1
    # (a delay of a sample or more is undone in the data by whole samples, and the rest beyond
    # them, −1 … +1 sample, is fitted with the lag from the estimate (beyond a shift, see
    # REST_MIN).  A lead — the pressures ahead
    # of the declared filter, as a discrete filter at the sampling rate puts them by about half a
    # sample — cannot be undone by a shift: the valve delays took it up (11-24 % short) and IPOPT
    # cycled at its iteration cap.  The whole samples come from the best delay whatever its gain:
    # a second-order filter's, 0.74 ms, explained the balance 1.29 times better than none.  With
    # the shift alone and no fitted rest, such a filter's delay stayed at the shift's 1 ms: a
    # 95 Hz Butterworth filter reads as a lag of 1.05 ms and a delay of 1.45 ms, and the valve
    # delays took up the missing 0.45 ms, +9 % / +15 % on the check plant's 22 s logs; with the
    # rest fitted from its estimate through the clamped logs' lag (below) -0.6 % / -3.8 %, at a
    # 20 % lower objective)
    Ts = exps[0].Ts
    frac0 = None
    best = delay_info.get("best_s" if chain_fitted else "delay_s", 0.0)
    shift = int(np.floor(max(best, 0.0) / Ts + SHIFT_ROUND))
    if chain_fitted and delay_info and shift == 0:
        frac0 = float(np.clip(delay_info.get("best_s", 0.0), -0.9 * Ts, 0.9 * Ts))
    # (beyond a shift, the rest is fitted when the force balance through the clamped logs' lag puts
    # it at REST_MIN samples or more, or when that lag is not the declared filter's, see the stages)
    rest_pending = bool(chain_fitted and delay_info and shift > 0)
    rest_range = None  # beyond a shift, the rest's range about its estimate (REST_RANGE)
    if shift > 0:
        exps = [_shift_pressures(e, shift) for e in exps]
    # -- starting values: equation error, then the plant file's [fit.start], then the caller's
    t0 = time.perf_counter()
    est: dict[str, float] = {}
    info: dict[str, Any] = {}
    if any(k in free_keys for k in ("c_fill", "c_dis", "c_choked", "cs_rho", "tau_open", "tau_close")):
        v, info = valve_starts(base, exps)
        est.update({k: x for k, x in v.items() if k in free_keys})
    if any(k in free_keys for k in MOTION_KEYS - {"mass"}):
        trial = base.replace(**{k: x for k, x in est.items()})
        est.update({k: x for k, x in friction_starts(trial, exps).items() if k in free_keys})
    est.update({k: x for k, x in fp.start.items() if k in free_keys})
    est.update({k: float(x) for k, x in (start or {}).items() if k in free_keys})
    bounds = {}
    for k in free_keys:
        s = est.get(k, getattr(base, k))
        lo, hi = fp.bounds.get(k, default_bounds(k, s))
        bounds[k] = (lo, hi)
        est[k] = float(np.clip(s, lo, hi))
    if "tau_open" in bounds and "tau_close" in bounds and bounds["tau_open"][0] < bounds["tau_close"][1]:
        # the delays are interchangeable (see identification.starts): keep tau_open >= tau_close
        mid = 0.5 * (est["tau_open"] + est["tau_close"])
        bounds["tau_open"] = (max(bounds["tau_open"][0], mid), bounds["tau_open"][1])
        bounds["tau_close"] = (bounds["tau_close"][0], min(bounds["tau_close"][1], mid))
    start_params = base.replace(**est)
    timings["starts_s"] = time.perf_counter() - t0
    # -- the pressure filter: its time constant is fitted with the other keys when the logs with
    # pressures declare one (and the same one); see FitOptions.sensor_lag
    # (only with a free-piston log among them: on clamped logs alone the lag trades against the
    # valve delays, and the fit of the shipped clamped log stopped at its iteration cap with it;
    # their residuals are checked instead, see _residual_lag.  With a free log, the stage on the
    # clamped logs fits it too: held there at the declared value, a filter 30 % slower left the
    # delays 11-21 % long and a second-order one stopped the joint fit at its iteration cap)
    declared = sorted({float(e.cutoff_hz) for e in exps if e.has_pressures and e.cutoff_hz > 0})
    lag = None
    if options.sensor_lag and len(declared) == 1 and any(e.has_pressures and not e.locked for e in exps):
        lag = [1.0 / (2.0 * np.pi * declared[0]), True]
    # -- with both pressure keys (valve, volumes) and motion keys (friction, mass) free: first the
    # pressure keys alone on the locked logs (else on every log), then the motion keys alone on
    # the logs with the piston free, each with the other keys held; then all jointly from there.
    # The joint fit from the equation-error starts alone can fall into a poor local minimum when
    # the starts are far off (a branch's Coulomb friction to zero, 10-20 % off starts)
    stages = []
    nodes: dict = {}
    est0 = dict(est)
    p_keys = [k for k in free_keys if k in PRESSURE_KEYS]
    m_keys = [k for k in free_keys if k not in PRESSURE_KEYS]
    if p_keys and m_keys:
        say("preliminary fits of the pressure and the motion parameters")
        t0 = time.perf_counter()
        for keys, sub, lag_free in ((p_keys, [e for e in exps if e.locked] or exps, True),
                                    (m_keys, [e for e in exps if not e.locked], False)):
            row = _stage(base.replace(**est), keys, bounds, sub, options, priors,
                         lag=None if lag is None else (lag[0], lag_free),
                         sensor_delay=None if lag is None or not frac0 else (frac0, False))
            if row is not None:
                if lag is not None and LAG_KEY in row["x"]:
                    lag[0] = row["x"].pop(LAG_KEY)
                    row["sensor_lag_s"] = lag[0]
                    if (frac0 is not None or rest_pending) and lag_free:
                        # the delay again through the lag the clamped logs show (through the
                        # declared one, a cut-off 30 % off looked like a delay, and the fitted delay
                        # stayed near that start with the valve delays 13-28 % off)
                        again = pressure_delay_estimate(base, exps, lag_s=lag[0]).get("best_s")
                        tau_d = 1.0 / (2.0 * np.pi * declared[0])
                        declared_lag = abs(lag[0] - tau_d) <= LAG_MISMATCH * tau_d
                        if frac0 is None and again is not None and abs(again) < REST_MIN * Ts and declared_lag:
                            again = None  # the declared filter and whole samples of delay hold the chain
                        if again is not None:
                            frac0 = 0.0 if frac0 is None else frac0
                            new = float(np.clip(again, -0.9 * Ts, 0.9 * Ts))
                            for k in ("tau_open", "tau_close"):  # the clamped logs fix delay + valve delay
                                if k in row["x"]:
                                    row["x"][k] = float(np.clip(row["x"][k] - (new - frac0), *bounds[k]))
                            row["sensor_delay_s"] = new
                            frac0 = new
                            if shift > 0:
                                rest_range = (new - REST_RANGE * Ts, new + REST_RANGE * Ts)
                est.update(row["x"])
                nodes.update(row.pop("nodes"))
                stages.append(row)
        start_params = base.replace(**est)
        timings["stages_s"] = time.perf_counter() - t0
    # -- output error by multiple shooting
    say("output-error fit by multiple shooting (IPOPT)")
    t0 = time.perf_counter()
    try:
        prob = MultipleShooting(start_params, free_keys, bounds, exps, options, prior=priors,
                                lag=None if lag is None else tuple(lag),
                                sensor_delay=None if lag is None or frac0 is None else (frac0, True, rest_range))
    except DataError as exc:
        raise DataError(f"the logs cannot be cut into shooting intervals: {exc}. Record longer runs away "
                        f"from the end stops.") from None
    timings["setup_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    theta0 = np.array([est[k] for k in free_keys] + ([lag[0]] if prob.fit_lag else [])
                      + ([prob.delay0] if prob.fit_delay else []))
    Z0 = prob.initial_nodes()
    from_stages = 0
    for j, e in enumerate(exps):  # the node states the stages found, where they fit the same log
        if id(e) in nodes and nodes[id(e)].shape == Z0[prob.node_exp == j].shape:
            Z0[prob.node_exp == j] = nodes[id(e)]
            from_stages += 1
    theta, Z, stats, w = prob.solve(theta0, Z0, nodes_first=from_stages < len(exps))
    timings["ipopt_s"] = time.perf_counter() - t0
    if not np.all(np.isfinite(theta)):
        raise SolverError("the fit diverged: IPOPT returned non-finite parameters. Check the logs and the "
                          "starting values ([fit.start]).")
    status = str(stats.get("return_status", "unknown"))
    success = solver_succeeded(stats)
    fitted = base.replace(**{k: float(v) for k, v in zip(free_keys, theta)})
    # -- uncertainty
    say("standard errors")
    t0 = time.perf_counter()
    by_block = {b: None for b in COV_BLOCKS_CHECK}
    se_all, corr_all, se_white_all, cov_info = _covariance(prob, w, blocks=by_block)
    cov_s = cov_info["cov"]
    # reported: per key the largest sandwich error over the block lengths (what the model leaves
    # out correlates the residuals for longer than a sensor filter does: on logs of a plant that is
    # not the fit model, 0.5 s blocks alone gave errors up to 8 of their standard errors), the
    # correlations of the 0.5 s blocks
    base_sd = np.sqrt(np.maximum(np.diag(cov_s), 0.0))
    widen = np.ones_like(base_sd)
    for C in by_block.values():
        sd = np.sqrt(np.maximum(np.diag(C), 0.0))
        widen = np.maximum(widen, np.divide(sd, base_sd, out=np.ones_like(sd), where=base_sd > 0))
    se_all = se_all * widen
    cov_s = cov_s * np.outer(widen, widen)
    # the residuals against the sensors' own noise: a log the fit model does not explain to its noise
    # scales the errors of the keys it informs (see _misfit)
    misfit = _misfit(prob, w, cov_info["curv_by_exp"])
    scale = np.ones(prob.nf)
    scale[: len(misfit["scale"])] = misfit["scale"]
    # (only the logs' share of a key's information is scaled, not a prior's: a key a prior holds
    # keeps the prior's sd)
    share = np.clip(np.nan_to_num(np.asarray(cov_info["prior_share"], dtype=float)[: prob.nf], nan=0.0), 0.0, 1.0)
    scale = np.sqrt(1.0 + (scale ** 2 - 1.0) * (1.0 - share))
    scale = np.where(np.isfinite(scale), scale, 1.0)
    misfit["scale_by_key"] = {k: float(x) for k, x in zip(misfit["scale_by_key"], scale)}
    se_all = se_all * scale
    cov_s = cov_s * np.outer(scale, scale)
    timings["covariance_s"] = time.perf_counter() - t0
    # -- the fit model's own bias on these logs (identification.modelform): corrected, and counted
    # as a model-form standard error beside the statistical one
    se_stat_all = se_all.copy()
    form: dict[str, Any] = {"applied": False}
    if options.model_form and modelform.applies(free_keys, exps):
        # also when IPOPT stopped at its cap: the files hold the last iterate, and its errors must be
        # as honest as a converged fit's (on the check plant, such iterates were as close to the truth
        # as the converged ones, and the +y friction as biased)
        say("the fit model's bias: the exact simulator's replay of the logs refitted")
        t0 = time.perf_counter()
        b, binfo = modelform.estimate(prob, theta, bounds, priors,
                                      1.0 / (2.0 * np.pi * theta[prob.i_lag]) if prob.fit_lag else None,
                                      np.sqrt(np.maximum(cov_info["var_curv"][:prob.np_], 0.0)))
        if b is None:
            form["reason"] = binfo["reason"]
        else:
            theta_c, cov_s, se_all, form = _apply_model_form(prob, theta, b, cov_s, se_all, binfo)
            fitted_c = base.replace(**{k: float(v) for k, v in zip(free_keys, theta_c)})
            # the corrected parameters must still explain the logs through the exact simulator
            cut = 1.0 / (2.0 * np.pi * theta[prob.i_lag]) if prob.fit_lag else None
            worst_c, worst_u = (_worst_nrmse(validate(p, exps, cut)[0]) for p in (fitted_c, fitted))
            if worst_c > max(MODEL_FORM_NRMSE, 3.0 * worst_u):
                form["corrected"] = []
                form["reason"] = (f"the exact-simulator replay of the corrected parameters misses the logs by "
                                  f"NRMSE {worst_c:.0%} (the fitted ones by {worst_u:.1%}): the bias estimate is not "
                                  f"trusted as a correction, the estimate is left uncorrected")
            else:
                theta, fitted = theta_c, fitted_c
        timings["model_form_s"] = time.perf_counter() - t0
    # -- the friction law's form (identification.frictionlaw): the friction keys refitted under
    # other Stribeck exponents, the spread counted as a friction-law standard error
    law: dict[str, Any] = {"applied": False}
    cov_nolaw = cov_s
    if options.friction_law and frictionlaw.applies(model, free_keys, exps):
        say("the friction law's form: the friction refitted under other Stribeck exponents")
        t0 = time.perf_counter()
        cov_s, se_all, law = _friction_law(prob, w, priors, cov_s, se_all, se_stat_all, cov_info["var_curv"])
        timings["friction_law_s"] = time.perf_counter() - t0
    nk = len(free_keys)
    se, se_white, corr = se_all[:nk], se_white_all[:nk], corr_all[:nk, :nk]
    sensor = _sensor_report(prob, theta, se_all, corr_all, declared, free_keys, shift * exps[0].Ts)
    if "delay_s" in delay_info:
        sensor["delay_estimate_s"] = float(delay_info["delay_s"])
    sensor["delay_shift_s"] = float(shift * exps[0].Ts)
    sensor["delay_s"] = float(sensor.get("delay_fitted_s", shift * exps[0].Ts))
    if shift > 0 and not prob.fit_delay:
        sensor["warnings"].append(
            f"the measured pressures follow the motion {delay_info['delay_s'] * 1e3:.1f} ms later than the "
            f"declared filter ({declared[0]:g} Hz) explains" if declared else
            f"the measured pressures follow the motion {delay_info['delay_s'] * 1e3:.1f} ms late although the "
            f"logs declare no pressure filter")
        sensor["warnings"][-1] += (f" (force balance of the free-piston logs): the fit took a sensor delay of "
                                   f"{shift * exps[0].Ts * 1e3:g} ms. Check the bench's pressure chain "
                                   f"(filter order, converter delay) and declare it with --pressure-cutoff.")
    se_blocks = {f"{b:g}": {k: float(np.sqrt(max(C[i, i], 0.0)) * prob.scale[i]) for i, k in enumerate(free_keys)}
                 for b, C in by_block.items()}
    stderr = {k: float(s) for k, s in zip(free_keys, se)}
    stderr_white = {k: float(s) for k, s in zip(free_keys, se_white)}
    unident, warns = [], list(log_notes)
    bias = form.get("bias", {})
    rel_all = np.array([se[i] / abs(theta[i]) if theta[i] != 0 else np.inf for i in range(len(free_keys))])
    pairs = []  # correlated beyond MAX_CORR, each key's own error small: named as a pair, both determined
    for i, k in enumerate(free_keys):
        rel = rel_all[i]
        partners = [free_keys[j] for j in range(len(free_keys)) if j != i and abs(corr[i, j]) > MAX_CORR]
        if partners and np.isfinite(rel) and rel <= CORRELATED_REL_SE:
            pairs += [(k, free_keys[j], float(corr[i, j])) for j in range(i + 1, len(free_keys))
                      if abs(corr[i, j]) > MAX_CORR and rel_all[j] <= CORRELATED_REL_SE]
            partners = [p for p in partners if rel_all[free_keys.index(p)] > CORRELATED_REL_SE]
        if not np.isfinite(rel) or rel > MAX_REL_SE or partners:
            unident.append(k)
            s_law = law.get("stderr_law", {}).get(k, 0.0)
            if not partners and s_law > max(se_stat_all[i], abs(bias.get(k, 0.0))):
                side = "+y" if k.endswith("_pos") else "-y"
                fam = law["directions"][side]
                lo, hi = law["exponents"][0], law["exponents"][-1]
                moves = " / ".join(f"{100 * (fam['refits'][f'{d:g}'][k] / fam['refits']['2'][k] - 1):+.0f} %"
                                   for d in (lo, hi))
                warns.append(
                    f"parameter '{k}' is not determined by these logs: it depends on the friction law's form, which "
                    f"the logs do not pin down (the friction refitted with a Stribeck exponent of {lo:g} and {hi:g} "
                    f"instead of the paper's 2 moves it by {moves}; "
                    f"with the exponent 2 ± {fam['exponent_sd']:.2g}, a friction-law error of "
                    f"{s_law / abs(theta[i]):.0%} against a statistical {se_stat_all[i] / abs(theta[i]):.1%}). The "
                    f"friction force F(v) over the logs' speeds is determined (see below); to determine '{k}', add a "
                    f"log that moves the piston over a wider range of speeds in {side} (pneumaopt design proposes "
                    f"one), or keep '{k}' fixed.")
                continue
            if not partners and abs(bias.get(k, 0.0)) > se_stat_all[i]:
                warns.append(
                    f"parameter '{k}' is not determined by these logs: the fit model's own approximations (the "
                    f"friction branch at reversals without a rest) shift it by {abs(bias[k]) / abs(theta[i]):.0%}, "
                    f"more than the data's statistical error ({se_stat_all[i] / abs(theta[i]):.1%}); "
                    + (f"the value is corrected for that shift, but only to within its size. "
                       if k in form.get("corrected", ()) else "the value is not corrected (the shift is too large "
                       "to be a first-order correction). ")
                    + f"Add a log whose strokes end in rests (pneumaopt design proposes one), or keep '{k}' fixed.")
                continue
            why = (f"relative standard error {rel:.0%}" if np.isfinite(rel) else "no information") if not partners \
                else f"correlation > {MAX_CORR} with {', '.join(partners)}"
            warns.append(f"parameter '{k}' is not identified by these logs ({why}); keep it fixed or add "
                         f"experiments that excite it.")
    for a, b_, c in pairs:
        ia, ib = free_keys.index(a), free_keys.index(b_)
        warns.append(f"parameters '{a}' and '{b_}' are correlated {c:+.3f} in these logs: each is determined "
                     f"(±{rel_all[ia]:.1%} and ±{rel_all[ib]:.1%}, errors that include their trade-off), but the "
                     f"logs separate them less well than either from the rest: an error in one comes with "
                     f"{'the same' if c > 0 else 'the opposite'} error in the other, and fixing one at a wrong value "
                     f"moves the other. An experiment that excites them apart would separate them.")
    bad = {row["log"]: row["ratio"] for row in misfit["logs"] if row["ratio"] > MISFIT_WARN}
    if bad:
        scaled = sorted(((x, k) for k, x in misfit["scale_by_key"].items() if x > 1.2 and k in free_keys), reverse=True)
        # a key whose error the misfit scales by more than MISFIT_WARN is named undetermined: its
        # value is the model's compromise between what the logs show, not the plant's.  So is a key
        # that a log the model does not explain informs at all, even when its share there is small:
        # the plant departs from the model in every log, and only some show it.  (The check plant
        # with a 3e-11 kg/(s Pa) chamber leak, 22 s logs: the clamped valve test 1.9 times its
        # noise, the free run 1.07; c_fill's curvature 99.85 % from the free run, its error scaled
        # by 1.07 only, and c_fill 1.1 % off at 4.6 of its errors)
        named = [k for k in free_keys if k not in unident and (misfit["scale_by_key"].get(k, 1.0) > MISFIT_WARN
                                                              or misfit["worst_ratio_by_key"].get(k, 1.0) > MISFIT_WARN)]
        unident.extend(named)
        warns.append(
            "the fit model does not explain " + ", ".join(f"'{n}'" for n in bad) + " to its sensors' noise (pressure "
            "residuals " + ", ".join(f"{x:.1f}" for x in bad.values()) + " times the noise the log itself shows): the "
            "plant departs from the model (a friction with dynamics, another chamber law, a leak, a sagging supply, a "
            "sensor chain unlike the declared one), and its keys can be biased beyond their statistical errors; the "
            "errors are scaled by that ratio"
            + (" (" + ", ".join(f"{k} x{x:.1f}" for x, k in scaled[:6]) + ")" if scaled else "")
            + (f"; named undetermined: {', '.join(named)}" if named else "")
            + ". Check the plant file's fixed values and the bench's sensor chain; treat the values as those of the "
              "model that best reproduces these logs, not as the plant's.")
    if form.get("reason") and form["applied"]:
        warns.append(f"model-form: {form['reason']}; the standard errors include the bias's size. The logs excite "
                     f"the fit model where it departs from the plant's law: add a log whose strokes end in rests "
                     f"(pneumaopt design proposes one) or fix the keys named undetermined.")
    elif form.get("reason"):
        warns.append(f"the fit model's own bias was not estimated ({form['reason']}); the standard errors are "
                     f"statistical only, and on motion with many reversals without a rest the +y friction can "
                     f"be off by several of them.")
    # -- profile likelihoods of the chosen keys
    profiles = []
    if profile:
        from .profile import centre, profile_keys
        t0 = time.perf_counter()
        vc = {k: float(x) for k, x in zip(free_keys, cov_info["var_curv"])}
        vr = {k: float(x) for k, x in zip(free_keys, cov_info["var_robust"])}
        profiles = centre(profile_keys(prob, w, profile, stderr, vc, vr, priors),
                          dict(zip(free_keys, (float(x) for x in theta))), stderr)
        timings["profile_s"] = time.perf_counter() - t0
        for row in profiles:
            if row["note"]:
                warns.append(f"profile of '{row['key']}': {row['note']}.")
            for side in ("lower", "upper"):
                if row[f"{side}_open"]:
                    warns.append(f"profile of '{row['key']}': the 95 % interval has no {side} end within "
                                 f"{len(row['grid']) - sum(row['refined'])} grid points (to {row['grid'][0 if side == 'lower' else -1]:.4g}"
                                 f"); the data do not bound it on that side: keep it fixed, give it a prior "
                                 f"([fit.prior]) or add an experiment that excites it (pneumaopt design).")
    # -- combinations the logs do not determine (principal directions of the relative covariance)
    names = list(free_keys) + ([LAG_KEY] if prob.fit_lag else []) + ([DELAY_KEY] if prob.fit_delay else [])
    cov_si = cov_s * np.outer(prob.scale, prob.scale)
    # (the sensor delay, whose value can be 0, relative to a sampling period)
    ref = np.array(theta, dtype=float)
    if prob.fit_delay:
        ref[prob.i_delay] = prob.Ts
    combos = poor_combinations(cov_si, names, ref)
    speeds = np.concatenate([e.velocity()[e.usable & ~e.rest] for e in exps if not e.locked] or [np.zeros(0)])
    # (the friction band: the keys' covariance without the friction-law term, whose curves are
    # judged each with its own law)
    cov_si_b = cov_nolaw * np.outer(prob.scale, prob.scale)
    bands = friction_bands(fitted, list(free_keys), cov_si_b[:nk, :nk], speeds, law if law.get("applied") else None)
    undetermined = []
    for c in combos:
        text = describe(c, bands)
        undetermined.append(dict(c, message=text))
        if len(c["keys"]) > 1 or c["keys"][0] not in unident:
            warns.append(text)
    if not prob.fit_lag and any(e.has_pressures for e in exps):
        sensor.update(_residual_lag(prob, w, declared))
        if sensor.get("undeclared_lag"):
            warns.append(sensor["undeclared_lag"])
    # -- validation with the exact simulator
    say("validation replay with the exact simulator")
    t0 = time.perf_counter()
    val, runs = validate(fitted, exps, sensor.get("fitted_cutoff_hz"))
    timings["validation_s"] = time.perf_counter() - t0
    # a fit that does not explain the data is not a success, whatever IPOPT says
    worst = max(((x, row["name"], sig) for row in val for sig, x in row["nrmse"].items()
                 if x is not None and np.isfinite(x)), default=(0.0, "", ""))
    not_explained = worst[0] > MAX_NRMSE or not all(row["success"] for row in val)
    wall = time.perf_counter() - t_all
    timings["total_s"] = wall
    warns += sensor.pop("warnings")
    nit = int(stats.get("iter_count", -1))
    msg = (f"fitted {len(free_keys)} parameters from {len(exps)} log(s) in {nit} IPOPT iterations "
           f"({status})")
    if not success:
        msg = f"the fit did not converge ({status} after {nit} iterations); the result is the last iterate"
        if worst[0] > MAX_NRMSE:  # and it does not explain the data either: the likelier cause to check
            msg += (f", and its exact-simulator replay of '{worst[1]}' misses {worst[2]} by NRMSE {worst[0]:.0%} "
                    f"of its range (more than {MAX_NRMSE:.0%}): check the log's units and columns (absolute "
                    f"pressures in Pa, pa of chamber A, position in m), the plant's fixed values and the valve "
                    f"wiring")
    elif not_explained:
        success = False
        msg = (f"the fit does not explain the data: the exact-simulator replay of '{worst[1]}' misses "
               f"{worst[2]} by NRMSE {worst[0]:.0%} of its range (more than {MAX_NRMSE:.0%}), although IPOPT "
               f"stopped with {stats.get('return_status')}. Check the log's units (absolute pressures in Pa, "
               f"position in m), the plant's fixed values (supply pressure, areas, stroke) and the valve "
               f"wiring; the files hold the last iterate") if worst[0] > MAX_NRMSE else \
            "the fit does not explain the data: the exact-simulator replay of a log failed"
    cost = float(prob.value(w)[0])
    prov = provenance(
        "pneumaopt identify",
        method="equation-error starts, delay grid search, multiple shooting (IPOPT), Gauss-Newton "
               "standard errors; validation with the exact simulator",
        plant=str(fp.source), free=list(free_keys), status=status, iterations=nit,
        cost=cost, logs=[dict(_file_id(e), read_as=h) for e, h in zip(exps, log_how)],
        fit_options={k: (v if np.isfinite(v) else str(v)) if isinstance(v, float) else v
                     for k, v in dataclasses.asdict(options).items() if k not in ("verbose", "threads")},
        start={k: float(est0[k]) for k in free_keys},
        stages=stages, sensor={k: v for k, v in sensor.items() if v is not None and k not in ("lag_corr", "delay_corr")},
        nrmse={row["name"]: {s: round(x, 6) for s, x in row["nrmse"].items()
                             if x is not None and np.isfinite(x)} for row in val})
    ratio = [vr / vc for vr, vc in zip(cov_info["var_robust"], cov_info["var_curv"])
             if np.isfinite(vr) and np.isfinite(vc) and vc > 0 and vr > 0]
    if ratio:  # how much less a sample told than white noise would (pneumaopt design uses it)
        prov["stderr_inflation"] = float(np.median(ratio))
    if profiles:
        prov["profile_95"] = {r["key"]: {side: (r[side] if r[side] is not None else "unbounded")
                                         for side in ("lower", "upper")} for r in profiles}
    if priors:
        share = {k: float(x) for k, x in zip(free_keys, cov_info["prior_share"])}
        prov["prior"] = {k: {"mean": m, "sd": sd, "share": round(share[k], 6)} for k, (m, sd) in priors.items()}
        prov["held_by_prior"] = [k for k in free_keys if k in priors and share[k] > PRIOR_HOLDS]
        prov["method"] += "; MAP estimate with Gaussian priors on " + ", ".join(k for k in free_keys if k in priors)
    prov["model_form"] = {k: v for k, v in form.items() if k not in ("names",)}
    prov["friction_law"] = {k: v for k, v in law.items() if k not in ("directions", "stderr_before")}
    misfit_out = {k: v for k, v in misfit.items() if k != "scale"}
    prov["misfit"] = misfit_out
    if law.get("applied"):
        prov["method"] += ("; the friction keys refitted with Stribeck exponents of "
                           + " and ".join(f"{d:g}" for d in law["exponents"] if d != 2.0)
                           + f", their spread over an exponent of 2 +- {law['prior_sd']:g} at most (less where the "
                           "logs' profile over the exponent is curved) counted as a "
                           "friction-law standard error ([uncertainty] = sqrt(statistical^2 + model_form^2 + "
                           "friction_law^2))")
    if form["applied"]:
        prov["method"] += ("; the fit model's bias estimated by refitting the exact simulator's noise-free replay "
                           "with the fitted parameters, the estimate corrected by it and |bias| counted as a "
                           "model-form standard error ([uncertainty] = sqrt(statistical^2 + model_form^2))")
    if info.get("delay_grid_samples") is not None:
        prov["delay_grid_samples"] = info["delay_grid_samples"]
    word = "converged" if success else ("not explained" if not_explained else "not converged")
    return IdentificationResult(success=success, status=word, message=msg,
                                solver_status=status, params=fitted, free=free_keys,
                                x={k: float(v) for k, v in zip(free_keys, theta)},
                                start={k: float(est0[k]) for k in free_keys}, stderr=stderr, corr=corr,
                                unidentified=unident, warnings=warns, validation=val, cost=cost, nit=nit,
                                wall_s=wall, timings=timings, options=options, replays=runs, experiments=exps,
                                provenance=prov, stderr_white=stderr_white, notices=notices, profiles=profiles,
                                stderr_curv={k: float(np.sqrt(x)) for k, x in zip(free_keys, cov_info["var_curv"])},
                                sensor=sensor, stderr_blocks=se_blocks, cov_scaled=cov_s,
                                undetermined_combinations=undetermined, friction_bands=bands,
                                stderr_stat={k: float(se_stat_all[i]) for i, k in enumerate(free_keys)},
                                model_form=form, friction_law=law,
                                misfit=misfit_out)


def _worst_nrmse(rows) -> float:
    """The largest validation NRMSE of any signal of any log (inf when a replay failed)."""
    if not all(row["success"] for row in rows):
        return math.inf
    return max((x for row in rows for x in row["nrmse"].values() if x is not None and np.isfinite(x)), default=0.0)


def _apply_model_form(prob: MultipleShooting, theta, b, cov_s, se_all, binfo):
    """The estimate corrected by the fit model's bias ``b`` (plant keys; clipped to their bounds),
    the covariance with ``b·bᵀ`` added (scaled; the combinations and the friction bands are judged
    on it), the total standard errors ``√(SE² + b²)`` and the record of it
    (:mod:`identification.modelform`).  The correlations stay the data's: ``b·bᵀ`` alone would make
    every key the bias dominates correlate ±1 with the others, which says nothing about the logs."""
    names = binfo["names"]
    npk = prob.np_
    raw = np.asarray(theta, dtype=float).copy()
    new = raw.copy()
    # a shift of more than half the value is not a correction to first order, and a key the logs do
    # not determine (statistical error above half its value) has no bias to speak of: such a key
    # keeps its estimate (and is named undetermined, its error then exceeding half its value)
    ok = (np.abs(b[:npk]) <= MAX_REL_SE * np.abs(raw[:npk])) & (se_all[:npk] <= MAX_REL_SE * np.abs(raw[:npk]))
    b_s = b / prob.scale
    # the others' correction given that the refused keys stay: the shift the data prefer with those
    # held, -b_f + Σ_fr Σ_rr⁻¹ b_r (the conditional mean of a Gaussian centred on -b).  Correcting a
    # key alone while its partner along a valley stays moves the estimate off the valley: on the
    # check plant's 12 s free run (Stribeck exponent 1.8, friction keys, fc_neg and cv_neg correlated
    # beyond 0.99) the bias had cv_neg -87 % (refused) and fc_neg +12.7 %, and fc_neg corrected alone
    # made the exact-simulator replay miss the log by 10 % (0.3 % uncorrected); given cv_neg, fc_neg's
    # correction is about nothing
    shift = -b_s[:npk].copy()
    r = np.flatnonzero(~ok)
    f = np.flatnonzero(ok)
    if r.size and f.size:
        C = 0.5 * (cov_s + cov_s.T)[:npk, :npk]
        shift[f] += C[np.ix_(f, r)] @ np.linalg.lstsq(C[np.ix_(r, r)], b_s[r], rcond=1e-12)[0]
    shift[r] = 0.0
    new[:npk] = np.where(ok, np.clip(raw[:npk] + shift * prob.scale[:npk], prob.bounds[:npk, 0], prob.bounds[:npk, 1]),
                         raw[:npk])
    cov = cov_s + np.outer(b_s, b_s)
    se_tot = np.sqrt(se_all ** 2 + b ** 2)
    form = {"applied": True, "corrected": [k for k, c in zip(names[:npk], ok) if c],
            "bias": {k: float(x) for k, x in zip(names, b)},
            "correction": {k: float(x) for k, x in zip(names[:npk], new[:npk] - raw[:npk])},
            "stderr_model": {k: float(abs(x)) for k, x in zip(names, b)},
            "stderr_statistical": {k: float(x) for k, x in zip(names, se_all)},
            "uncorrected": {k: float(x) for k, x in zip(names[:npk], raw[:npk])},
            **{k: v for k, v in binfo.items() if k != "names"}}
    return new, cov, se_tot, form


def _friction_law(prob: MultipleShooting, w, priors, cov_s, se_all, se_stat_all, var_curv):
    """The covariance (scaled) and the standard errors with the friction-law term added, and its
    record (:mod:`identification.frictionlaw`); the estimate is left as it is.  The profile over the
    exponent is scaled as the reported statistical errors are: per direction, κ is the median over
    its friction keys of their reported statistical variance over their curvature-only one."""
    vc = np.asarray(var_curv)[: prob.np_]
    kappa = {}
    for side, keys in frictionlaw.DIRECTIONS.items():
        ratio = [se_stat_all[i] ** 2 / vc[i] for i, k in enumerate(prob.free)
                 if k in keys and np.isfinite(vc[i]) and vc[i] > 0 and np.isfinite(se_stat_all[i])]
        if ratio:
            kappa[side] = float(np.median(ratio))
    lin, quad, info = frictionlaw.estimate(prob, w, priors, kappa)
    if lin is None:
        return cov_s, se_all, {"applied": False, **info}
    sd_law = np.hypot(lin, quad)
    a_s, q_s = lin / prob.scale, quad / prob.scale
    cov = cov_s + np.outer(a_s, a_s) + np.outer(q_s, q_s)
    info["stderr_before"] = {k: float(se_all[i]) for i, k in enumerate(prob.free) if k in info["stderr_law"]}
    return cov, np.sqrt(se_all ** 2 + sd_law ** 2), info


#: the pressures' residual RMS over the log's own sensor noise above which the fit model is said
#: not to explain a log (a warning; the scale of the errors is applied from a ratio of 1 on), and
#: the scale of a key's errors above which the key is named undetermined.  On
#: the check plant's 22 s logs (identification.altplant, seed 0): 1.08 (clamped valve test) and
#: 1.04 (free piston) with the paper's equations; with LuGre friction 1.80 and 3.68
MISFIT_WARN = 1.5
#: a log informs a key when it holds more than this share of the key's curvature (the key is then
#: named undetermined when that log is not explained, whatever its share: see _misfit)
MISFIT_INFORMS = 1e-6
#: the residuals are compared with the log's noise, but never with less than this [Pa]: the fit model
#: itself stays within 12-80 Pa RMS of the exact simulator over its 20 ms intervals (README), which
#: the model-form step accounts for; a noise-free log would otherwise read as a misfit of that
MISFIT_NOISE_FLOOR = 100.0


def noise_sd(x: np.ndarray) -> float:
    """The white-noise standard deviation of a sampled signal from its own second differences (the
    median absolute deviation of ``x[k+1] − 2x[k] + x[k−1]``, whose sd is ``σ·√6`` for white noise;
    a signal smooth at the sampling rate, such as a pressure behind a low-pass, adds little to most
    of them).  On the check plant's logs: 808-825 Pa for a noise of 800 Pa."""
    x = np.asarray(x, dtype=float)
    if x.size < 5:
        return float("nan")
    d = x[2:] - 2.0 * x[1:-1] + x[:-2]
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / np.sqrt(6.0))


def _misfit(prob: MultipleShooting, w: np.ndarray, curv_by_exp: dict) -> dict:
    """How well the fit model explains each log's pressures: the ratio ``R`` of the fit's pressure
    residuals' RMS (the weighted samples of the multiple-shooting fit) to the log's own sensor
    noise (:func:`noise_sd`, independent of any model), and the scale of each key's errors.

    The block sandwich counts the residuals' size but takes them for noise that averages out from
    block to block.  Residuals well above the sensors' own noise are not noise: the model cannot
    follow the plant (a friction with dynamics, another chamber law, a leak, a sagging supply), and
    what they do to the estimate does not average out.  The errors of each key are scaled by the
    ratio of the logs that inform it, ``√(Σ_l s_l·max(1, R_l)²)`` with ``s_l`` log ``l``'s share
    of the key's curvature (the scale factor of Birge 1932, as the Particle Data Group applies it
    to measurements that disagree; 1 for a log its model explains).  A heuristic, and the
    benchmark (``bench/results_identification.json``, ``check_data``) measures what it covers."""
    r, _, _ = prob.residuals(w)
    ratio, rms, noise = {}, {}, {}  # (the noise compared with no less than MISFIT_NOISE_FLOOR)
    for j, e in enumerate(prob.exps):
        if not e.has_pressures:
            continue
        m = prob.ie == j
        wt = prob.wt[m][:, :, 1:]
        rr = r[m][:, :, 1:][wt > 0] / wt[wt > 0]  # [Pa]
        sig = float(np.nanmean([noise_sd(e.pa), noise_sd(e.pb)]))
        if rr.size < 100 or not np.isfinite(sig):
            continue
        rms[j] = float(np.sqrt(np.mean(rr ** 2)))
        noise[j] = sig
        ratio[j] = rms[j] / max(sig, MISFIT_NOISE_FLOOR)
    npk = prob.nf
    curv = {j: np.maximum(np.asarray(dg, dtype=float)[:npk], 0.0) for j, dg in curv_by_exp.items()}
    tot = np.zeros(npk)
    acc = np.zeros(npk)
    for j, dg in curv.items():
        tot += dg
        acc += dg * max(1.0, ratio.get(j, 1.0)) ** 2
    ok = (tot > 0) & np.isfinite(tot) & np.isfinite(acc)
    scale = np.sqrt(np.divide(acc, tot, out=np.ones(npk), where=ok))
    # the worst ratio among the logs that inform each key at all
    worst = np.ones(npk)
    for j, dg in curv.items():
        share = np.divide(dg, tot, out=np.zeros(npk), where=ok)
        worst = np.where(share > MISFIT_INFORMS, np.maximum(worst, ratio.get(j, 1.0)), worst)
    names = list(prob.free) + ([LAG_KEY] if prob.fit_lag else []) + ([DELAY_KEY] if prob.fit_delay else [])
    return {"logs": [{"log": prob.exps[j].name, "ratio": round(ratio[j], 4), "rms_pa": round(rms[j], 2),
                      "noise_pa": round(noise[j], 2)} for j in ratio],
            "scale": scale, "scale_by_key": {k: float(x) for k, x in zip(names, scale)},
            "worst_ratio_by_key": {k: float(x) for k, x in zip(names, worst)}}


def _windows_of(prob: MultipleShooting) -> list[np.ndarray]:
    """The shooting intervals of each window (consecutive intervals share a node)."""
    out, cur = [], [0]
    for q in range(1, prob.n_int):
        if prob.ia[q] == prob.ib[q - 1]:
            cur.append(q)
        else:
            out.append(np.array(cur))
            cur = [q]
    out.append(np.array(cur))
    return out


def _pinv_sym(A: np.ndarray, rcond: float = 1e-10) -> np.ndarray:
    """Pseudo-inverse of a symmetric positive semi-definite matrix (directions the data do not
    inform, such as the position of a locked piston, are left out)."""
    lam, V = np.linalg.eigh(0.5 * (A + A.T))
    keep = lam > rcond * max(lam.max(), 0.0)
    return (V[:, keep] / lam[keep]) @ V[:, keep].T


def _covariance(prob: MultipleShooting, w: np.ndarray, block_s: float = COV_BLOCK_S, blocks=None):
    """Standard errors [SI] and correlations of the free parameters at ``w``; also the purely
    statistical ("white-noise") standard errors.

    The node states are eliminated window by window: the continuity Jacobians chain each
    interval's sensitivities into the derivative of every residual with respect to the window's
    initial state ``z0`` and the parameters ``θ`` (condensing, as single shooting would see them),
    and the window's ``z0`` is then eliminated by its Schur complement.  This gives the
    Gauss–Newton matrix ``S`` of ``θ`` alone.

    * White-noise errors: ``s²·S⁻¹``, with ``s²`` the weighted residual sum of squares over its
      degrees of freedom.  They hold when the residuals are independent: they are not (the
      pressure sensor's low-pass correlates neighbouring samples, and what the model leaves out
      persists for many samples), and they come out 10–20× too small.
    * Reported errors: the sandwich ``S⁻¹ B S⁻¹`` with ``B = Σ_b g_b g_bᵀ`` summed over blocks of
      ``block_s`` seconds, ``g_b`` a block's score (its residuals' gradient with respect to ``θ``,
      the window's initial state eliminated), and the loss's own curvature ``ρ''`` in ``S``
      (the cluster-robust covariance of an M-estimator).  Correlation inside a block is kept,
      between blocks ignored; blocks of 0.5 s span the slowest residual correlation of the shipped
      logs (a pressure offset left after a valve event) several times.
    """
    d = prob.derivatives(w)
    nf, N = prob.nf, prob.options.interval
    Jy, r, W, re, We = d["Jy"], d["r"], d["W"], d["re"], d["We"]
    Ge, Gt = d["Ge"], d["Gt"]
    curv = W ** 3  # rho'' of the soft-L1 loss (1/s^3; rho'/r = 1/s)
    curv_e = We ** 3
    end_of = {int(nd): i for i, nd in enumerate(prob.ends)}
    per_block = max(1, int(round(block_s / (N * prob.Ts))))
    S_white = np.zeros((nf, nf))
    S_rob = np.zeros((nf, nf))
    scores = []
    curv_by_exp: dict = {}  # per log the diagonal of its windows' share of S_rob
    r2 = 0.0
    n_win = 0
    for qs in _windows_of(prob):
        n_win += 1
        T = np.zeros((6, 6 + nf))
        T[:, :6] = np.eye(6)
        A_w = np.zeros((6 + nf, 6 + nf))
        C_w = np.zeros((6 + nf, 6 + nf))
        g_ints = []
        g_cur = np.zeros(6 + nf)
        for j, q in enumerate(qs):
            Jq = Jy[q].reshape(N * 3, 6 + nf)
            Jr = Jq[:, :6] @ T
            Jr[:, 6:] += Jq[:, 6:]
            wq, cq, rq = W[q].ravel(), curv[q].ravel(), r[q].ravel()
            A_w += Jr.T @ (wq[:, None] * Jr)
            C_w += Jr.T @ (cq[:, None] * Jr)
            g_cur += Jr.T @ (wq * rq)
            r2 += float(np.sum(wq * rq * rq))
            T = np.concatenate([-Ge[q] @ T[:, :6], -Ge[q] @ T[:, 6:] - Gt[q]], axis=1)
            last = j == len(qs) - 1
            if last and int(prob.ib[q]) in end_of:
                i = end_of[int(prob.ib[q])]
                sel = [0, 4 if prob.filt_end[i] else 2, 5 if prob.filt_end[i] else 3]
                for s_i, c in enumerate(sel):
                    dd = prob.wt_end[i, s_i] * Z_SCALE[c]
                    if dd == 0.0:
                        continue
                    row = dd * T[c]
                    A_w += We[i, s_i] * np.outer(row, row)
                    C_w += curv_e[i, s_i] * np.outer(row, row)
                    g_cur += row * We[i, s_i] * re[i, s_i]
                    r2 += float(We[i, s_i] * re[i, s_i] ** 2)
            g_ints.append(g_cur)
            g_cur = np.zeros(6 + nf)
        P = _pinv_sym(A_w[:6, :6])
        S_white += A_w[6:, 6:] - A_w[6:, :6] @ P @ A_w[:6, 6:]
        Pc = _pinv_sym(C_w[:6, :6])
        K = C_w[6:, :6] @ Pc
        S_win = C_w[6:, 6:] - K @ C_w[:6, 6:]
        S_rob += S_win
        j_exp = int(prob.ie[qs[0]])
        curv_by_exp[j_exp] = curv_by_exp.get(j_exp, 0.0) + np.diag(S_win).copy()
        scores.append(np.array([g[6:] - K @ g[:6] for g in g_ints]))  # per interval, z0 eliminated
    dof = max(prob.n_res - nf - 6 * n_win, 1)
    s2 = r2 / dof

    def inv(M):
        try:
            return np.linalg.inv(0.5 * (M + M.T))
        except np.linalg.LinAlgError:
            return np.full((nf, nf), np.inf)

    # priors (a MAP fit): the prior precision P joins the curvature, and the prior counts as one
    # more observation of the key whose score has variance P (so a key the data leave free comes
    # out with its prior's sd, a key the data determine with the sandwich of the data)
    P = np.diag(prob.prior_prec)
    C_white = inv(S_white / s2 + P) if np.any(P) else s2 * inv(S_white)
    Si = inv(S_rob + P)

    def sandwich(per):
        g = np.concatenate([np.add.reduceat(sc, np.arange(0, len(sc), per), axis=0) for sc in scores])
        with np.errstate(invalid="ignore", over="ignore"):  # inf where the matrix is singular
            return Si @ (g.T @ g + P) @ Si

    C = sandwich(per_block)
    if blocks is not None:  # the sandwich for other block lengths [s] (for the caller's checks)
        blocks.update({b: sandwich(max(1, int(round(b / (N * prob.Ts))))) for b in blocks})

    def se_corr(Cs):
        Cs = 0.5 * (Cs + Cs.T)
        diag = np.diag(Cs)
        se_s = np.sqrt(np.where(diag > 0, diag, np.inf))
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = Cs / np.outer(se_s, se_s)
        corr = np.where(np.isfinite(corr), corr, 0.0)
        np.fill_diagonal(corr, 1.0)
        return se_s * prob.scale, corr

    se, corr = se_corr(C)
    se_white, _ = se_corr(C_white)
    # the prior's share of each key's information: the posterior variance over the prior's (1 when
    # the data add nothing, → 0 when they determine the key); and the curvature-only variances
    # (the profile likelihood's scale, see identification.profile)
    share = np.clip(np.diag(C) * prob.prior_prec, 0.0, 1.0)
    info = {"prior_share": share, "var_curv": np.diag(Si) * prob.scale ** 2,
            "var_robust": np.diag(C) * prob.scale ** 2, "cov": 0.5 * (C + C.T),
            "curv_by_exp": curv_by_exp}
    return se, corr, se_white, info
