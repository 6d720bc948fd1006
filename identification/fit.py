"""``identify``: fit the free parameter groups of a plant from bench logs (DESIGN §8).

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
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from pneumaopt.errors import DataError, SolverError
from pneumaopt.logs import Log, check_plausible, read_log
from pneumaopt.sensors import SensorModel
from pneumaopt.simulation import Simulator

from .experiments import Experiment, experiment_from_log
from .groups import MOTION_KEYS, PRESSURE_KEYS, FitPlant, default_bounds, parse_free, read_fit_plant
from .problem import Z_SCALE, FitOptions, MultipleShooting
from .starts import friction_starts, valve_starts

#: block length [s] of the sandwich covariance (see _covariance)
COV_BLOCK_S = 0.5
#: relative standard error above which a parameter counts as not identified
MAX_REL_SE = 0.5
#: correlation magnitude above which a pair counts as not separately identified
MAX_CORR = 0.99
#: fewest samples with a valve open (valve group) / with the piston moving (friction group)
MIN_VALVE_SAMPLES = 100
MIN_MOVING_SAMPLES = 200


@dataclasses.dataclass
class IdentificationResult:
    """The outcome of :func:`identify` (attributes as scipy's ``OptimizeResult``).

    success, status, message : IPOPT converged; its return status; a sentence for people
    params       : the fitted parameter set
    free         : the fitted keys
    x            : key -> fitted value [SI]
    start        : key -> starting value [SI]
    stderr       : key -> standard error [SI] (block sandwich: robust to correlated residuals)
    stderr_white : key -> the purely statistical standard error (independent residuals assumed)
    corr         : (nf, nf) correlation matrix in ``free`` order
    unidentified : keys the data cannot pin down (relative SE > 50 % or |corr| > 0.99 with another)
    warnings     : sentences about the above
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

    def to_toml(self) -> str:
        """The fitted plant file: parameters, ``[uncertainty]`` and ``[provenance]``."""
        return self.params.to_toml(uncertainty=self.stderr, provenance=self.provenance)

    def summary(self) -> dict:
        """A JSON-ready summary."""
        return {"success": bool(self.success), "status": self.status, "message": self.message,
                "model": self.params.MODEL, "free": list(self.free), "x": self.x, "start": self.start,
                "stderr": self.stderr, "stderr_white": self.stderr_white,
                "rel_stderr": {k: (self.stderr[k] / abs(self.x[k]) if self.x[k] else None) for k in self.free},
                "corr": [[round(float(c), 6) for c in row] for row in self.corr],
                "unidentified": self.unidentified, "warnings": self.warnings, "validation": self.validation,
                "cost": self.cost, "nit": self.nit, "wall_s": self.wall_s, "timings": self.timings}


def nrmse(measured: np.ndarray, simulated: np.ndarray) -> float:
    """RMS error normalised by the measured range (0 = perfect, 1 = error as large as the signal's span)."""
    span = float(np.ptp(measured))
    if span <= 0:
        return float("nan")
    return float(np.sqrt(np.mean((simulated - measured) ** 2)) / span)


def replay(params, e: Experiment):
    """The log's commands through the exact simulator from the log's first measurement, with the
    log's pressure low-pass (no noise)."""
    pa0 = e.pa[0] if e.has_pressures else params.p_atm
    pb0 = e.pb[0] if e.has_pressures else params.p_atm
    y0 = min(max(e.y[0], 0.0), params.stroke)
    sim = Simulator(params, Ts=e.Ts, sensors=SensorModel(pressure_cutoff=e.cutoff_hz))
    return sim.run(e.valves, x0=np.array([y0, 0.0, pa0, pb0]), locked=e.locked)


def validate(params, experiments: Sequence[Experiment]):
    """Exact-simulator replay of each log; NRMSE of y, pa, pb per log."""
    rows, runs = [], []
    for e in experiments:
        r = replay(params, e)
        runs.append(r)
        row = {"name": e.name, "samples": e.n, "locked": e.locked, "success": bool(r.success),
               "nrmse": {"y": None if e.locked else nrmse(e.y, r.y),
                         "pa": nrmse(e.pa, r.pa) if e.has_pressures else None,
                         "pb": nrmse(e.pb, r.pb) if e.has_pressures else None}}
        rows.append(row)
    return rows, runs


def _load_logs(logs, stroke: float, need_pressures: bool, options: FitOptions, plant=None, notes=None):
    exps = []
    for item in logs:
        if isinstance(item, Experiment):
            exps.append(item)
            continue
        if isinstance(item, Log):
            log, name = item, item.path or f"log{len(exps) + 1}"
        else:
            log, name = read_log(item, stroke=stroke, require=("y",)), Path(item).name
        # magnitudes against the plant: a log in bar or mm is refused, not fitted to nonsense
        found = check_plausible(log, plant=plant, where=log.path or name)
        if notes is not None:
            notes.extend(found)
        if need_pressures and not log.has_pressures:
            raise DataError(f"log '{log.path or name}' has no chamber pressures 'pa' and 'pb', but the free "
                            f"parameters include valve or volume parameters, which only pressures inform. "
                            f"Log pa and pb, or fit only --free friction (or mass) with this log.")
        exps.append(experiment_from_log(log, stroke=stroke, end_margin=options.end_margin,
                                        rest_detection=options.rest_detection, name=name))
    if not exps:
        raise DataError("identify needs at least one --log.")
    Ts = {round(e.Ts, 12) for e in exps}
    if len(Ts) > 1:
        raise DataError(f"the logs have different sampling periods ({', '.join(f'{t:g} s' for t in sorted(Ts))}); "
                        f"fit logs of one sampling period together.")
    return exps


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


def _stage(params, keys, bounds, exps, options: FitOptions) -> dict | None:
    """A preliminary fit of ``keys`` alone on ``exps`` (the other keys held at ``params``);
    None when the logs cannot be cut into intervals or the fit returns non-finite values."""
    try:
        prob = MultipleShooting(params, keys, {k: bounds[k] for k in keys}, exps, options)
    except ValueError:
        return None
    th, Z, st, _ = prob.solve(np.array([getattr(params, k) for k in keys]), prob.initial_nodes())
    if not (np.all(np.isfinite(th)) and np.all(np.isfinite(Z))):
        return None
    return {"free": list(keys), "logs": [e.name for e in exps],
            "x": {k: float(np.clip(v, *bounds[k])) for k, v in zip(keys, th)},
            "status": str(st.get("return_status", "unknown")), "iterations": int(st.get("iter_count", -1)),
            "nodes": {id(e): Z[prob.node_exp == j] for j, e in enumerate(exps)}}


def _file_id(e: Experiment) -> dict:
    out = {"name": e.name, "samples": e.n}
    if e.log.path and Path(e.log.path).is_file():
        out["sha256"] = hashlib.sha256(Path(e.log.path).read_bytes()).hexdigest()
    return out


def identify(plant, logs, free: "str | Sequence[str]" = "valve,friction", *,
             options: FitOptions | None = None, start: dict | None = None) -> IdentificationResult:
    """Fit ``free`` (groups or keys, see :mod:`identification.groups`) of ``plant`` from ``logs``.

    plant   : preset name, plant TOML path (may carry ``[fit.start]``/``[fit.bounds]``), a
              :class:`~identification.groups.FitPlant` or a parameter set
    logs    : CSV paths, :class:`~pneumaopt.logs.Log` objects or prepared experiments
    start   : key -> starting value, overriding the equation-error estimates and ``[fit.start]``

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
    need_p = any(k in PRESSURE_KEYS for k in free_keys)
    log_notes: list[str] = []
    exps = _load_logs(logs, base.stroke, need_p, options, plant=base, notes=log_notes)
    _check_excitation(exps, free_keys, options)
    timings = {}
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
        t0 = time.perf_counter()
        for keys, sub in ((p_keys, [e for e in exps if e.locked] or exps),
                          (m_keys, [e for e in exps if not e.locked])):
            row = _stage(base.replace(**est), keys, bounds, sub, options)
            if row is not None:
                est.update(row["x"])
                nodes.update(row.pop("nodes"))
                stages.append(row)
        start_params = base.replace(**est)
        timings["stages_s"] = time.perf_counter() - t0
    # -- output error by multiple shooting
    t0 = time.perf_counter()
    try:
        prob = MultipleShooting(start_params, free_keys, bounds, exps, options)
    except ValueError as exc:
        raise DataError(f"the logs cannot be cut into shooting intervals: {exc}. Record longer runs away "
                        f"from the end stops.") from None
    timings["setup_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    theta0 = np.array([est[k] for k in free_keys])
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
    success = bool(stats.get("success", False)) or status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    fitted = base.replace(**{k: float(v) for k, v in zip(free_keys, theta)})
    # -- uncertainty
    t0 = time.perf_counter()
    se, corr, se_white = _covariance(prob, w)
    timings["covariance_s"] = time.perf_counter() - t0
    stderr = {k: float(s) for k, s in zip(free_keys, se)}
    stderr_white = {k: float(s) for k, s in zip(free_keys, se_white)}
    unident, warns = [], list(log_notes)
    for i, k in enumerate(free_keys):
        rel = se[i] / abs(theta[i]) if theta[i] != 0 else np.inf
        partners = [free_keys[j] for j in range(len(free_keys)) if j != i and abs(corr[i, j]) > MAX_CORR]
        if not np.isfinite(rel) or rel > MAX_REL_SE or partners:
            unident.append(k)
            why = (f"relative standard error {rel:.0%}" if np.isfinite(rel) else "no information") if not partners \
                else f"correlation > {MAX_CORR} with {', '.join(partners)}"
            warns.append(f"parameter '{k}' is not identified by these logs ({why}); keep it fixed or add "
                         f"experiments that excite it.")
    # -- validation with the exact simulator
    t0 = time.perf_counter()
    val, runs = validate(fitted, exps)
    timings["validation_s"] = time.perf_counter() - t0
    wall = time.perf_counter() - t_all
    timings["total_s"] = wall
    nit = int(stats.get("iter_count", -1))
    msg = (f"fitted {len(free_keys)} parameters from {len(exps)} log(s) in {nit} IPOPT iterations "
           f"({status})")
    if not success:
        msg = f"the fit did not converge ({status} after {nit} iterations); the result is the last iterate"
    cost = float(prob.value(w)[0])
    import pneumaopt
    prov = {"method": "equation-error starts, delay grid search, multiple shooting (IPOPT), Gauss-Newton "
                      "standard errors; validation with the exact simulator",
            "tool": f"pneumaopt identify {getattr(pneumaopt, '__version__', '')}".strip(),
            "plant": str(fp.source), "free": list(free_keys), "status": status, "iterations": nit,
            "cost": cost, "logs": [_file_id(e) for e in exps],
            "fit_options": {k: (v if np.isfinite(v) else str(v)) if isinstance(v, float) else v
                            for k, v in dataclasses.asdict(options).items() if k not in ("verbose", "threads")},
            "start": {k: float(est0[k]) for k in free_keys},
            "stages": stages,
            "nrmse": {row["name"]: {s: round(x, 6) for s, x in row["nrmse"].items()
                                    if x is not None and np.isfinite(x)} for row in val}}
    if info.get("delay_grid_samples") is not None:
        prov["delay_grid_samples"] = info["delay_grid_samples"]
    return IdentificationResult(success=success, status=status, message=msg, params=fitted, free=free_keys,
                                x={k: float(v) for k, v in zip(free_keys, theta)},
                                start={k: float(est0[k]) for k in free_keys}, stderr=stderr, corr=corr,
                                unidentified=unident, warnings=warns, validation=val, cost=cost, nit=nit,
                                wall_s=wall, timings=timings, options=options, replays=runs, experiments=exps,
                                provenance=prov, stderr_white=stderr_white)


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


def _covariance(prob: MultipleShooting, w: np.ndarray, block_s: float = COV_BLOCK_S):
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
    r2 = 0.0
    n_win = 0
    for qs in _windows_of(prob):
        n_win += 1
        T = np.zeros((6, 6 + nf))
        T[:, :6] = np.eye(6)
        A_w = np.zeros((6 + nf, 6 + nf))
        C_w = np.zeros((6 + nf, 6 + nf))
        g_blocks = []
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
            if (j + 1) % per_block == 0 or last:
                g_blocks.append(g_cur)
                g_cur = np.zeros(6 + nf)
        P = _pinv_sym(A_w[:6, :6])
        S_white += A_w[6:, 6:] - A_w[6:, :6] @ P @ A_w[:6, 6:]
        Pc = _pinv_sym(C_w[:6, :6])
        K = C_w[6:, :6] @ Pc
        S_rob += C_w[6:, 6:] - K @ C_w[:6, 6:]
        scores += [g[6:] - K @ g[:6] for g in g_blocks]
    dof = max(prob.n_res - nf - 6 * n_win, 1)
    s2 = r2 / dof

    def inv(M):
        try:
            return np.linalg.inv(0.5 * (M + M.T))
        except np.linalg.LinAlgError:
            return np.full((nf, nf), np.inf)

    C_white = s2 * inv(S_white)
    Si = inv(S_rob)
    B = np.einsum("bi,bj->ij", np.array(scores), np.array(scores)) if scores else np.zeros((nf, nf))
    C = Si @ B @ Si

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
    return se, corr, se_white
