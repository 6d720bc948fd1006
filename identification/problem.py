"""The output-error problem by multiple shooting, solved with IPOPT (``casadi.nlpsol("ipopt")``).

Decision variables: the free parameters (scaled by their starting values) and the state at every
shooting node (``z = [y, v, pa, pb, pa_f, pb_f]``, scaled).  Each window of usable samples
(:meth:`~identification.experiments.Experiment.windows`) is cut into intervals of ``interval``
samples; the state at a node is integrated over its interval by the fit's forward model
(:mod:`identification.shooting`) and must equal the next node's state (continuity constraints).
Residuals: measured minus modelled ``y``, ``pa``, ``pb`` at every fitted sample, each divided by its
scale (``sigma_y``, ``sigma_p``), under the soft-L1 loss ``ρ(r) = 2c²(√(1 + (r/c)²) − 1)`` with
``c = loss_scale``: quadratic for small residuals, linear for outliers and sensor dropouts.

IPOPT's Hessian is the Gauss–Newton matrix ``Jᵀ diag(ρ'(r)/r) J`` of the residuals (the curvature
of the continuity constraints is left out, as in generalised Gauss–Newton).  The integration and
its sensitivities run in compiled code (:func:`pneumaopt.native.compile_functions`) on two threads;
IPOPT sees them through CasADi callbacks with exact sparsity.
"""
from __future__ import annotations

import dataclasses
import threading
from concurrent.futures import ThreadPoolExecutor

import casadi as ca
import numpy as np

from pneumaopt import interrupt
from pneumaopt.errors import DataError, ModelError
from pneumaopt.native import compile_functions

from .experiments import Experiment
from .shooting import RATE_BLEND, SENS_EXTRA, SENS_KEYS, StepKey, kernel_functions, motion_data, pulse_data

#: IPOPT iterations of the node states alone (FitOptions.nodes_first)
NODES_FIRST_ITER = 4
#: state scales of the decision variables [m, m/s, Pa × 4]
Z_SCALE = np.array([0.1, 0.1, 1e5, 1e5, 1e5, 1e5])
#: name of the pressure-sensor lag among the fitted quantities (not a plant parameter)
LAG_KEY = "sensor_lag"
#: bounds of the fitted sensor lag [s]: 0.1 ms keeps RK4 at h = 0.2 ms stable (h/τ = 2 < 2.78);
#: 20 ms is an 8 Hz filter, slower than any pressure sensor chain worth fitting through
LAG_BOUNDS = (1e-4, 2e-2)
#: continuity defects (scaled: 1e-5 is 1 Pa, 1 µm, 1 µm/s; the sensor noise is ~1e3 Pa and the
#: encoder step 10 µm) below which the objective-change tests (FitOptions.obj_change_tol,
#: FitOptions.obj_settled) may stop IPOPT.  At the optimum of logs from another plant the
#: iterates' defects alternated between 1e-12 and 1.3e-8 (steps of 1e-2 in the weakly determined
#: node states across the kinks of the stick law) with the objective constant to 1e-10: with 1e-8
#: here three such iterations in a row never came, and IPOPT ran to its iteration cap at the
#: optimum.  Across a kink inside an interval (FitOptions.obj_settled) the defects alternate
#: between 3.5e-6 and 6.9e-6: the Newton steps cannot take them lower, being second order in steps
#: that do not shrink
ACCEPTABLE_DEFECT = 1e-5
#: name of the pressure sensors' fitted fractional delay among the fitted quantities
DELAY_KEY = "sensor_delay"
#: IPOPT options of a re-fit warm-started next to its answer (the profiles, the model-form and the
#: friction-law steps): a start next to the solution needs no large barrier
WARM_START = {"mu_init": 1e-6, "bound_push": 1e-9, "bound_frac": 1e-9}
#: bounds of the fitted fractional delay [sampling periods]: the model's pressures are read
#: between the neighbouring samples (see sensor_weights), where the interpolation is exact at both ends
DELAY_BOUNDS_SAMPLES = (-1.0, 1.0)


def sensor_weights(N: int, f: float):
    """The fractional delay of the modelled pressures: ``(A, dA)``, (N, N + 1) matrices such that
    ``A @ X`` are the samples ``m − f`` (m = 0 … N − 1) of a signal given at the interval's samples
    ``X_0 … X_N`` (the node and the states after each period) and ``dA`` its derivative in ``f``.

    Three-point Lagrange interpolation: centred on ``m`` (``m − 1, m, m + 1``) for ``m ≥ 1``, the
    one-sided ``0, 1, 2`` at the interval's first sample.  The weights are polynomials in ``f``, so
    the output is smooth in the delay (a linear interpolation has a kink at every whole sample, and
    an interpolation of the noisy measurements would bias the delay towards half samples, where
    interpolated noise is smallest).  Exact for ``f = −1, 0, 1`` (``f = 0``: ``A`` is the identity on
    the first N samples); for a pressure filtered at 95 Hz sampled at 1 kHz the phase error at
    ``f = ½`` is 0.02 ms at the cut-off."""
    A = np.zeros((N, N + 1))
    dA = np.zeros((N, N + 1))
    x = -f
    # first sample: points 0, 1, 2 at x
    A[0, 0:3] = (x - 1) * (x - 2) / 2, -x * (x - 2), x * (x - 1) / 2
    dA[0, 0:3] = -(2 * x - 3) / 2, (2 * x - 2), -(2 * x - 1) / 2
    m = np.arange(1, N)
    A[m, m - 1], A[m, m], A[m, m + 1] = f * (f + 1) / 2, 1 - f * f, -f * (1 - f) / 2
    dA[m, m - 1], dA[m, m], dA[m, m + 1] = (2 * f + 1) / 2, -2 * f, (2 * f - 1) / 2
    return A, dA


@dataclasses.dataclass(frozen=True)
class FitOptions:
    """Settings of the output-error fit (SI units).

    substeps    : RK4 sub-steps per sampling period in the fit model (the simulator uses 10; 5 halves
                  the cost and changes the trajectories by far less than the sensor noise)
    interval    : samples per shooting interval
    v_eps       : blend width of the smooth friction law [m/s] (see :mod:`identification.shooting`)
    sigma_y     : residual scale of the position [m]
    sigma_p     : residual scale of the pressures [Pa]
    loss_scale  : soft-L1 threshold in residual scales (inf: plain least squares)
    end_margin  : samples closer than this to an end stop are not fitted [m]
    rest_detection : find the rests in the data (they set the friction direction that follows them)
    max_iter    : IPOPT iterations
    tol         : IPOPT tolerance
    obj_change_tol : IPOPT also stops ("solved to acceptable level") after three iterations in a row
                  that change the objective by less than this, relative, with the continuity
                  defects below :data:`ACCEPTABLE_DEFECT` (scaled).  Near the optimum ``δᵀSδ = 2(f − f*)``, so a relative
                  excess ``ε`` leaves the parameters ``√(n·ε)`` white-noise standard errors from the
                  optimum (``n`` residuals): 1e-8 with 9e4 residuals is 0.03 of a standard error.
                  The Gauss–Newton iterations converge linearly, and this saves the last ~10 of them
    obj_settled : the same test with an absolute change: three iterations in a row that change the
                  objective (``½Σr²`` in the residual scales) by less than this, with the defects
                  below :data:`ACCEPTABLE_DEFECT`, also stop IPOPT ("solved to acceptable level";
                  0 or ``obj_change_tol`` 0: off).  The fit model is not smooth everywhere: the
                  stick law's ``max`` (:func:`identification.shooting.smooth_rhs`) is taken at each
                  RK4 stage, so an interval's end state has a kink in the parameters where a
                  breakaway or an arrival at a rest moves across a sub-step (the exact law's
                  trajectories are continuously differentiable there; the discretised ones are
                  not).  When the optimum lies on such a kink, each side's linearisation points
                  across it and IPOPT cycles between two points with full steps, accepted
                  alternately for a lower objective and for lower defects: on a 4 s check-plant
                  run through a discrete sensor filter, 0.0053 apart in the objective (5810.43),
                  0.15 white-noise standard errors apart in the Gauss–Newton metric (``√(δᵀSδ)``),
                  for 150 iterations.  0.01 is ½·0.14²: a step whose objective change is that of
                  0.14 standard errors along a parabola.  Applied as the relative tolerance
                  ``obj_settled / max(1, f₀)`` (``f₀`` the starting objective): not looser than this
                  absolute change wherever the objective has come below its start.  It does not
                  stop cycles that move more, and should not: the friction stage of the check
                  plant's 22 s logs cycled by 0.03-0.08 in the objective (defects to 3.4e-6) and
                  the joint fit by 50-300 (±1 %, defects 0.4-2.6e-3), both caused by RK4 stepping
                  unstably across a flow-law blend narrower than a sub-step's pressure change
                  (``flow_rate_blend``, :mod:`identification.shooting`)
    sensor_lag  : also fit the time constant ``τ_s`` [s] of the logs' first-order pressure filter
                  (one for all logs that declare a filter, started at ``1/(2π·cut-off)``; in the
                  joint fit of logs that include a free piston, whose motion tells a sensor lag
                  from a valve delay): a bench's
                  chain is never exactly the declared filter (a discrete or second-order filter, a
                  cut-off off by 30 %, a converter delay), and the fit's delays and friction were
                  biased by the mismatch (see :mod:`identification.fit`)
    sensor_delay : estimate a pure delay of the pressure signals from the force balance of the
                  free-piston logs (:func:`identification.starts.pressure_delay_estimate`) and
                  fit the pressures that many whole samples later; with ``sensor_lag``, the
                  rest of the delay (−1 … +1 sample, :data:`DELAY_KEY`) is fitted with the lag
                  (beyond whole samples undone, when it is ``identification.fit.REST_MIN`` of a
                  sample or more or the clamped logs' lag is not the declared filter's): a discrete
                  first-order filter at the sampling rate leads its analog version by about half a
                  sample, and a second-order one reads as a lag and a delay that is not a whole
                  number of samples
    nodes_first : before the parameters move, fit the node states alone (4 IPOPT iterations) with the
                  parameters held at their starts: the first parameter step then starts from continuous trajectories
                  that follow the data, not from node velocities differentiated from the position
                  (from those, friction starts 10-20 % off sent a Coulomb friction to zero)
    model_form  : estimate the fit model's own bias (its friction-branch approximations at reversals
                  without a rest) by refitting the exact simulator's noise-free replay of the logs,
                  report the corrected estimate and count the bias as a model-form standard error
                  (:mod:`identification.modelform`); only where it matters: a stick-slip friction key
                  free and a log with the piston free
    friction_law : estimate the uncertainty due to the friction law's form: the friction keys refitted
                  under other Stribeck exponents, the spread counted as a friction-law standard
                  error (:mod:`identification.frictionlaw`); only for qi2019 with a Stribeck velocity
                  free and a log with the piston free
    flow_rate_blend : the flow-law blends span at least this many RK4 sub-steps of the chamber's
                  pressure rate (the default 0.3, :data:`identification.shooting.RATE_BLEND`, keeps
                  RK4 stable across qi2019's choke jump near the stroke ends, where the 13-key fit
                  of the check plant's 22 s logs otherwise cycles to its iteration cap; 0: the fixed
                  ±0.4 % of the jump pressure alone, as before; see :mod:`identification.shooting`)
    threads     : worker threads for the integration
    verbose     : print IPOPT's iteration log
    """

    substeps: int = 5
    interval: int = 20
    v_eps: float = 5e-3
    sigma_y: float = 1e-4
    sigma_p: float = 1e3
    loss_scale: float = 3.0
    end_margin: float = 5e-3
    rest_detection: bool = True
    max_iter: int = 60
    tol: float = 1e-8
    obj_change_tol: float = 1e-8
    obj_settled: float = 1e-2
    sensor_lag: bool = True
    sensor_delay: bool = True
    nodes_first: bool = True
    model_form: bool = True
    friction_law: bool = True
    flow_rate_blend: float = RATE_BLEND
    threads: int = 2
    verbose: bool = False


class _Kernels:
    """Compiled value/sensitivity kernels, one set per worker thread."""

    _lock = threading.Lock()

    def __init__(self, key: StepKey, n: int, threads: int):
        value, sens, idx = kernel_functions(key, n)
        self.idx = idx
        with self._lock:
            law = "" if key.stribeck == (2.0, 2.0) else \
                "_d{:g}_{:g}".format(*key.stribeck).replace(".", "p")
            law += "" if not key.rate_blend else "_rb{:g}".format(key.rate_blend).replace(".", "p")
            self.sets = [compile_functions([value, sens], f"{key.model}_fit{key.substeps}_{n}_{key.n_slots}{law}")
                         for _ in range(max(1, threads))]


class MultipleShooting:
    """The multiple-shooting problem over several experiments (data; :meth:`solve` runs IPOPT).

    params   : the plant parameter set (fixed values and the starting point of the free ones)
    free     : keys of the free parameters
    bounds   : key -> (low, high) [SI]
    experiments : prepared logs
    prior    : key -> (mean, sd) [SI]: Gaussian priors on free keys, adding ``½((θ − mean)/sd)²``
               to the objective (a MAP estimate; the residuals are in their scales ``sigma_y``,
               ``sigma_p``, so the data term is ``½Σr²`` for small residuals); keys not free are ignored
    delay_ranges : key -> (low, high) [s] for a delay that is held but will be moved between solves
               (a profile over it, :mod:`identification.profile`): the pulse data then hold its range
    """

    def __init__(self, params, free, bounds, experiments: list[Experiment], options: FitOptions,
                 prior: dict | None = None, delay_ranges: dict | None = None,
                 lag: tuple[float, bool] | None = None, sensor_delay: tuple[float, bool] | None = None,
                 stribeck: tuple = (2.0, 2.0)):
        """``lag``: ``(τ_s, free)``, the first-order pressure filter of every log that declares one
        (:data:`LAG_KEY`, fitted after the plant keys when ``free``), or None for the logs' own
        declared cut-offs.  ``sensor_delay``: ``(d, free)`` or ``(d, free, (low, high))``, a
        fractional delay [s] of the same logs' modelled pressures (fitted within ``(low, high)`` [s]
        when given, within :data:`DELAY_BOUNDS_SAMPLES` of a sampling period at most) (:data:`DELAY_KEY`, after the lag; :func:`sensor_weights`), or
        None for none.  ``stribeck``: the Stribeck exponents (+y, −y) of the fit model's friction law
        (2, the plant's; others for the friction-law step, :mod:`identification.frictionlaw`)."""
        self.params = params
        self.stribeck = tuple(float(d) for d in stribeck)
        self.model = params.MODEL
        self.free = tuple(free)
        self.options = options
        self.keys = params.keys()
        self.p0 = params.to_vector()
        self.free_idx = np.array([self.keys.index(k) for k in self.free], dtype=int)
        sens_keys = SENS_KEYS[self.model]
        self.sens_col = np.array([sens_keys.index(k) for k in self.free], dtype=int)
        self.bounds = np.array([bounds[k] for k in self.free], dtype=float).reshape(-1, 2)
        self.scale = np.array([max(abs(params.to_dict()[k]), 1e-3 if k.startswith("tau") else 1e-12)
                               for k in self.free])
        # priors in the scaled parameters: mean and precision (0: no prior)
        prior = prior or {}
        self.prior_mean = np.array([prior[k][0] / s if k in prior else 0.0 for k, s in zip(self.free, self.scale)])
        self.prior_prec = np.array([(s / prior[k][1]) ** 2 if k in prior else 0.0
                                    for k, s in zip(self.free, self.scale)])
        self.np_ = len(self.free)  # plant keys; the sensor lag, then its delay (when free) follow in theta
        self.lag0 = None if lag is None else float(lag[0])
        self.fit_lag = lag is not None and bool(lag[1])
        if self.fit_lag:
            self.sens_col = np.append(self.sens_col, len(sens_keys))  # the wc column (SENS_EXTRA)
            self.bounds = np.vstack([self.bounds, LAG_BOUNDS])
            self.scale = np.append(self.scale, 1e-3)
            self.prior_mean = np.append(self.prior_mean, 0.0)
            self.prior_prec = np.append(self.prior_prec, 0.0)
        self.nk = self.np_ + int(self.fit_lag)  # the columns the kernels' sensitivities carry
        self.i_lag = self.np_ if self.fit_lag else None
        self.delay0 = None if sensor_delay is None else float(sensor_delay[0])
        self.fit_delay = sensor_delay is not None and bool(sensor_delay[1])
        self.i_delay = self.nk if self.fit_delay else None
        if self.fit_delay:
            Ts0 = experiments[0].Ts
            rng = np.array(DELAY_BOUNDS_SAMPLES) * Ts0
            if len(sensor_delay) > 2 and sensor_delay[2] is not None:  # a narrower range [s], within those
                rng = np.clip(np.asarray(sensor_delay[2], dtype=float), rng[0], rng[1])
            self.bounds = np.vstack([self.bounds, rng])
            self.scale = np.append(self.scale, 1e-3)
            self.prior_mean = np.append(self.prior_mean, 0.0)
            self.prior_prec = np.append(self.prior_prec, 0.0)
        Ts = {round(e.Ts, 12) for e in experiments}
        if len(Ts) != 1:
            raise DataError(f"all logs of one fit must share the sampling period; got {sorted(Ts)} s. Resample the "
                            f"logs to one period or fit them separately.")
        self.Ts = experiments[0].Ts
        self.exps = experiments
        N = options.interval
        lo = {"tau_open": self.bounds[self.free.index("tau_open")] if "tau_open" in self.free else (params.tau_open,) * 2,
              "tau_close": self.bounds[self.free.index("tau_close")] if "tau_close" in self.free else (params.tau_close,) * 2}
        for k, r in (delay_ranges or {}).items():
            if k in lo and k not in self.free:
                lo[k] = (float(r[0]), float(r[1]))
        # -- intervals, nodes, pulse data
        D_all, need = [], 1
        for e in experiments:
            D, K = pulse_data(e.valves, options.substeps, tuple(lo["tau_open"]), tuple(lo["tau_close"]), e.Ts)
            D_all.append(D)
            need = max(need, K)
        self.n_slots = int(2 ** np.ceil(np.log2(need))) if need > 2 else need
        from .shooting import surface_order
        self.key = StepKey(self.model, float(self.Ts), options.substeps, self.n_slots, float(options.v_eps),
                           surface_order(params), self.stribeck, float(options.flow_rate_blend))
        self.D = [pulse_data(e.valves, options.substeps, tuple(lo["tau_open"]), tuple(lo["tau_close"]), e.Ts,
                             self.n_slots)[0] for e in experiments]
        self.kern = _Kernels(self.key, N, options.threads)
        ia, ib, ie, ik = [], [], [], []  # node a, node b, experiment, first sample
        node_sample, node_exp, ends = [], [], []  # per node; window-end nodes
        for j, e in enumerate(experiments):
            for a, b in e.windows():
                m = (b - 1 - a) // N
                if m < 1:
                    continue
                first = len(node_sample)
                for q in range(m + 1):
                    node_sample.append(a + q * N)
                    node_exp.append(j)
                for q in range(m):
                    ia.append(first + q)
                    ib.append(first + q + 1)
                    ie.append(j)
                    ik.append(a + q * N)
                ends.append(first + m)
        if not ia:
            raise DataError("no shooting interval fits in the usable samples")
        self.ia, self.ib, self.ie, self.ik = (np.array(v, dtype=int) for v in (ia, ib, ie, ik))
        self.node_sample, self.node_exp = np.array(node_sample, dtype=int), np.array(node_exp, dtype=int)
        self.ends = np.array(ends, dtype=int)
        self.n_int, self.n_nodes = self.ia.size, self.node_sample.size
        self.nf = len(self.free) + int(self.fit_lag) + int(self.fit_delay)
        self.nw = self.nf + 6 * self.n_nodes
        # -- measurements and weights per interval sample (n_int, N, 3) and per end node (n_end, 3)
        self.meas = np.zeros((self.n_int, N, 3))
        self.wt = np.zeros((self.n_int, N, 3))
        self.motion = np.zeros((self.n_int, 2, N))
        self.Dint = np.zeros((self.n_int, self.D[0].shape[0], N))
        self.wc = np.zeros(self.n_int)
        self.filt = np.zeros(self.n_int, dtype=bool)
        for q in range(self.n_int):
            e, k = experiments[self.ie[q]], self.ik[q]
            sl = slice(k, k + N)
            self.meas[q, :, 0] = e.y[sl]
            self.wt[q, :, 0] = 1.0 / options.sigma_y
            if e.has_pressures:
                self.meas[q, :, 1], self.meas[q, :, 2] = e.pa[sl], e.pb[sl]
                self.wt[q, :, 1:] = 1.0 / options.sigma_p
            # a locked piston's measured position is fitted too: it fixes the chamber volumes
            # (unweighted, shifting y against the dead volumes left only their sum determined)
            self.motion[q] = motion_data(np.full(N, e.locked), e.direction[sl])
            self.Dint[q] = self.D[self.ie[q]][:, sl]
            self.filt[q] = e.cutoff_hz > 0
            self.wc[q] = 1.0 / self.lag0 if (self.lag0 is not None and self.filt[q]) else e.wc
        ne = self.ends.size
        self.meas_end = np.zeros((ne, 3))
        self.wt_end = np.zeros((ne, 3))
        self.filt_end = np.zeros(ne, dtype=bool)
        for i, nd in enumerate(self.ends):
            e, k = experiments[self.node_exp[nd]], self.node_sample[nd]
            self.meas_end[i, 0] = e.y[k]
            self.wt_end[i, 0] = 1.0 / options.sigma_y
            if e.has_pressures:
                self.meas_end[i, 1:] = e.pa[k], e.pb[k]
                self.wt_end[i, 1:] = 1.0 / options.sigma_p
            self.filt_end[i] = e.cutoff_hz > 0
            if self.delay0 is not None and self.filt_end[i]:
                self.wt_end[i, 1:] = 0.0  # a delayed pressure needs the samples after the window's end
        self.n_res = int(np.count_nonzero(self.wt)) + int(np.count_nonzero(self.wt_end))
        self._build_patterns()
        self._cache_v: tuple | None = None
        self._cache_s: tuple | None = None
        self.pool = ThreadPoolExecutor(max_workers=max(1, options.threads))

    # ---- variables ----------------------------------------------------------------------------
    def set_held(self, key: str, value: float) -> None:
        """Move a held (not free) parameter to ``value`` [SI] between solves (a profile)."""
        if key in self.free:
            raise ModelError(f"{key} is free in this problem; only a held parameter can be set between solves.")
        self.p0[self.keys.index(key)] = float(value)
        self._cache_v = self._cache_s = None

    def pvec(self, theta_s: np.ndarray) -> np.ndarray:
        p = self.p0.copy()
        p[self.free_idx] = theta_s[: self.np_] * self.scale[: self.np_]
        return p

    def lag_held(self, w: np.ndarray):
        """The ``lag`` argument of a problem over the same logs with this one's sensor lag at ``w``
        held (None when this one has none)."""
        if self.lag0 is None:
            return None
        return (float(w[self.i_lag] * self.scale[self.i_lag]) if self.fit_lag else self.lag0, False)

    def delay_held(self, w: np.ndarray):
        """The ``sensor_delay`` argument of a problem over the same logs with this one's sensor
        delay at ``w`` held (None when this one has none)."""
        if self.delay0 is None:
            return None
        return (self.delay_of(w[: self.nf]), False)

    def delay_of(self, theta_s: np.ndarray) -> float:
        """The fractional sensor delay [s] at the scaled parameters ``theta_s`` (0 without one)."""
        if self.fit_delay:
            return float(theta_s[self.i_delay] * self.scale[self.i_delay])
        return 0.0 if self.delay0 is None else self.delay0

    def wc_of(self, theta_s: np.ndarray) -> np.ndarray:
        """Per interval the filter cut-off [rad/s] at the scaled parameters ``theta_s``."""
        if not self.fit_lag:
            return self.wc
        return np.where(self.filt, 1.0 / (theta_s[self.i_lag] * self.scale[self.i_lag]), self.wc)

    def initial_nodes(self) -> np.ndarray:
        """Node states from the measurements: position, a smoothed velocity, the pressures."""
        Z = np.zeros((self.n_nodes, 6))
        vel = [e.velocity() for e in self.exps]
        for i in range(self.n_nodes):
            e, k = self.exps[self.node_exp[i]], self.node_sample[i]
            v = 0.0 if (e.locked or e.rest[k]) else vel[self.node_exp[i]][k]
            pa = e.pa[k] if e.has_pressures else self.params.p_atm
            pb = e.pb[k] if e.has_pressures else self.params.p_atm
            Z[i] = (e.y[k], v, pa, pb, pa, pb)
        return Z

    def pack(self, theta: np.ndarray, Z: np.ndarray) -> np.ndarray:
        return np.concatenate([theta / self.scale, (Z / Z_SCALE).ravel()])

    def unpack(self, w: np.ndarray):
        return w[: self.nf] * self.scale, w[self.nf:].reshape(self.n_nodes, 6) * Z_SCALE

    def w_bounds(self):
        lb = np.full(self.nw, -np.inf)
        ub = np.full(self.nw, np.inf)
        lb[: self.nf] = self.bounds[:, 0] / self.scale
        ub[: self.nf] = self.bounds[:, 1] / self.scale
        L = self.params.stroke
        zlo = np.array([-0.01 * L, -10.0, 0.05 * self.params.p_atm, 0.05 * self.params.p_atm,
                        0.05 * self.params.p_atm, 0.05 * self.params.p_atm])
        zhi = np.array([1.01 * L, 10.0] + [3.0 * self.params.p_supply] * 4)
        lb[self.nf:] = np.tile(zlo / Z_SCALE, self.n_nodes)
        ub[self.nf:] = np.tile(zhi / Z_SCALE, self.n_nodes)
        # a window's first node has no continuity constraint before it: where its log says the
        # piston is clamped or resting there, its velocity is 0 (the kernels hold a clamped one at 0
        # after every period, and a resting one starts from rest).  Left free, the first node of a
        # free run that starts at rest sat on the kink of the stick law at v = 0, and IPOPT cycled
        # to its iteration cap stepping its velocity across it (±30-50 mm/s, period 4, the friction
        # fit of the check plant's 12 s free run)
        first = np.ones(self.n_nodes, dtype=bool)
        first[self.ib] = False
        held = np.array([bool(self.exps[j].locked or self.exps[j].rest[k])
                         for j, k in zip(self.node_exp, self.node_sample)], dtype=bool) & first
        iv = self.nf + 6 * np.flatnonzero(held) + 1
        lb[iv] = ub[iv] = 0.0
        return lb, ub

    # ---- sparsity patterns --------------------------------------------------------------------
    def _build_patterns(self):
        nf = self.nf
        # constraint Jacobian: rows 6q..6q+5: theta (nf), node a (6), node b (6)
        rows, cols = [], []
        for q in range(self.n_int):
            r = 6 * q + np.arange(6)
            ca_ = np.concatenate([np.arange(nf), nf + 6 * self.ia[q] + np.arange(6), nf + 6 * self.ib[q] + np.arange(6)])
            rr, cc = np.meshgrid(r, ca_, indexing="ij")
            rows.append(rr.ravel())
            cols.append(cc.ravel())
        self._jg = self._pattern(np.concatenate(rows), np.concatenate(cols), 6 * self.n_int, self.nw)
        # Gauss–Newton Hessian (upper triangle): theta-theta, theta-node, node-node blocks
        rows, cols = [], []
        ti, tj = np.triu_indices(nf)
        rows.append(ti)
        cols.append(tj)
        for nd in range(self.n_nodes):
            c0 = nf + 6 * nd
            rr, cc = np.meshgrid(np.arange(nf), c0 + np.arange(6), indexing="ij")
            rows.append(rr.ravel())
            cols.append(cc.ravel())
            bi, bj = np.triu_indices(6)
            rows.append(c0 + bi)
            cols.append(c0 + bj)
        self._h = self._pattern(np.concatenate(rows), np.concatenate(cols), self.nw, self.nw)

    @staticmethod
    def _pattern(rows, cols, nr, nc):
        """CSC pattern of entries given in an order; returns (sparsity, permutation into CSC order)."""
        order = np.lexsort((rows, cols))
        r, c = rows[order], cols[order]
        colind = np.concatenate([[0], np.cumsum(np.bincount(c, minlength=nc))]).astype(int)
        sparsity = ca.Sparsity(nr, nc, colind.tolist(), r.astype(int).tolist())
        return sparsity, order

    # ---- evaluation ---------------------------------------------------------------------------
    def _run(self, w: np.ndarray, sens: bool):
        theta_s = w[: self.nf]
        p = self.pvec(theta_s)
        wc = self.wc_of(theta_s)
        Zn = w[self.nf:].reshape(self.n_nodes, 6) * Z_SCALE
        N = self.options.interval
        Zout = np.zeros((self.n_int, 6, N))
        Sout = np.zeros((self.n_int, 6 * (6 + len(SENS_KEYS[self.model]) + SENS_EXTRA), N)) if sens else None
        chunks = np.array_split(np.arange(self.n_int), len(self.kern.sets))

        def work(t):
            fv, fs = self.kern.sets[t]
            for q in chunks[t]:
                if sens:
                    Z, S = fs(Zn[self.ia[q]], p, self.Dint[q], self.motion[q], wc[q])
                    Zout[q], Sout[q] = Z, S
                else:
                    Zout[q] = fv(Zn[self.ia[q]], p, self.Dint[q], self.motion[q], wc[q])[0]

        list(self.pool.map(work, range(len(chunks))))
        return p, Zn, Zout, Sout

    def _weights(self, w=None):
        """:func:`sensor_weights` of the sensor delay at ``w`` (or the held one)."""
        d = self.delay_of(w[: self.nf]) if w is not None else (self.delay0 or 0.0)
        return sensor_weights(self.options.interval, d / self.Ts)

    def _outputs(self, Zn, Zout, w=None):
        """Modelled outputs (n_int, N, 3) and at the window ends (n_end, 3); ``w`` the variables
        (for a fitted sensor delay)."""
        N = self.options.interval
        X = np.concatenate([Zn[self.ia][:, :, None], Zout[:, :, : N - 1]], axis=2)  # (n_int, 6, N)
        if self.delay0 is None:
            fa, fb = X[:, 4], X[:, 5]
        else:  # the filtered pressures read the fractional delay earlier (sensor_weights)
            A, _ = self._weights(w)
            Xf = np.concatenate([Zn[self.ia][:, :, None], Zout], axis=2)  # (n_int, 6, N + 1)
            fa, fb = Xf[:, 4] @ A.T, Xf[:, 5] @ A.T
        pa = np.where(self.filt[:, None], fa, X[:, 2])
        pb = np.where(self.filt[:, None], fb, X[:, 3])
        Y = np.stack([X[:, 0], pa, pb], axis=2)
        Ze = Zn[self.ends]
        Ye = np.stack([Ze[:, 0], np.where(self.filt_end, Ze[:, 4], Ze[:, 2]),
                       np.where(self.filt_end, Ze[:, 5], Ze[:, 3])], axis=1)
        return Y, Ye

    def residuals(self, w: np.ndarray):
        """Scaled residuals (n_int, N, 3), (n_end, 3) and the continuity defects (n_int, 6)."""
        p, Zn, Zout, _ = self._run(w, False)
        Y, Ye = self._outputs(Zn, Zout, w)
        g = (Zn[self.ib] - Zout[:, :, -1]) / Z_SCALE
        return (Y - self.meas) * self.wt, (Ye - self.meas_end) * self.wt_end, g

    def loss(self, r):
        c = self.options.loss_scale
        if not np.isfinite(c):
            return 0.5 * r * r, np.ones_like(r)
        s = np.sqrt(1.0 + (r / c) ** 2)
        return c * c * (s - 1.0), 1.0 / s  # rho (scaled by 1/2), rho'(r)/r

    def prior_value(self, w: np.ndarray) -> float:
        """The priors' term of the objective, ``½Σ prec·(θ_s − mean_s)²``."""
        d = w[: self.nf] - self.prior_mean
        return float(0.5 * np.sum(self.prior_prec * d * d))

    def value(self, w: np.ndarray):
        key = w.tobytes()
        if self._cache_v is None or self._cache_v[0] != key:
            r, re, g = self.residuals(w)
            rho, _ = self.loss(r)
            rho_e, _ = self.loss(re)
            f = float(rho.sum() + rho_e.sum()) + self.prior_value(w)
            if not np.isfinite(f) or not np.isfinite(g).all():
                f, g = np.inf, np.nan_to_num(g, nan=1e10, posinf=1e10, neginf=-1e10)
            self._cache_v = (key, f, g.ravel())
        return self._cache_v[1], self._cache_v[2]

    def derivatives(self, w: np.ndarray):
        """Gradient, constraint Jacobian data and Gauss–Newton Hessian data at ``w`` (cached)."""
        key = w.tobytes()
        if self._cache_s is not None and self._cache_s[0] == key:
            return self._cache_s[1]
        nf, N = self.nf, self.options.interval
        p, Zn, Zout, Sout = self._run(w, True)
        m_s = len(SENS_KEYS[self.model]) + SENS_EXTRA
        S = Sout.reshape(self.n_int, 6, 6 + m_s, N, order="F")  # d state / d [z0, p_sens, wc]
        Sz = S[:, :, :6, :]  # (n_int, 6, 6, N)
        Sp = np.zeros((self.n_int, 6, nf, N))  # the sensor delay's column stays 0: it acts on outputs only
        Sp[:, :, : self.nk] = S[:, :, 6 + self.sens_col, :]
        if self.fit_lag:  # d/dτ_s = d/dwc · dwc/dτ_s, only where the log's filter is the fitted one
            tau = w[self.i_lag] * self.scale[self.i_lag]
            Sp[:, :, self.i_lag, :] *= np.where(self.filt, -1.0 / tau ** 2, 0.0)[:, None, None]
        # output Jacobians per interval sample and the next node: (n_int, N + 1, 6, 6 + nf) w.r.t.
        # [node a (scaled), theta (scaled)]
        Jx = np.zeros((self.n_int, N + 1, 6, 6 + nf))
        Jx[:, 0, :, :6] = np.eye(6)
        Jx[:, 1:, :, :6] = np.transpose(Sz, (0, 3, 1, 2))
        Jx[:, 1:, :, 6:] = np.transpose(Sp, (0, 3, 1, 2))
        colscale = np.concatenate([Z_SCALE, self.scale])
        Jx = Jx * colscale
        sel_a = np.where(self.filt[:, None], 4, 2)
        sel_b = np.where(self.filt[:, None], 5, 3)
        idx = np.arange(self.n_int)
        Jya, Jyb = Jx[idx, :N, sel_a[:, 0], :], Jx[idx, :N, sel_b[:, 0], :]
        if self.delay0 is not None:  # the filtered pressures through the delay's interpolation
            A, dA = self._weights(w)
            Xf = np.concatenate([Zn[self.ia][:, :, None], Zout], axis=2)  # (n_int, 6, N + 1)
            f = self.filt[:, None, None]
            Jya = np.where(f, np.matmul(A, Jx[:, :, 4, :]), Jya)  # (einsum "mj,qjc->qmc": 6x slower)
            Jyb = np.where(f, np.matmul(A, Jx[:, :, 5, :]), Jyb)
            if self.fit_delay:
                c = 6 + self.i_delay
                k = self.scale[self.i_delay] / self.Ts
                Jya[:, :, c] = np.where(self.filt[:, None], (Xf[:, 4] @ dA.T) * k, 0.0)
                Jyb[:, :, c] = np.where(self.filt[:, None], (Xf[:, 5] @ dA.T) * k, 0.0)
        Jy = np.stack([Jx[:, :N, 0, :], Jya, Jyb], axis=2)
        Jy = Jy * self.wt[:, :, :, None]  # (n_int, N, 3, 6+nf)
        Y, Ye = self._outputs(Zn, Zout, w)
        r = (Y - self.meas) * self.wt
        re = (Ye - self.meas_end) * self.wt_end
        _, W = self.loss(r)
        _, We = self.loss(re)
        Jf = Jy.reshape(self.n_int, N * 3, 6 + nf)
        rW = (r * W).reshape(self.n_int, N * 3)
        grad = np.zeros(self.nw)
        gq = np.matmul(rW[:, None, :], Jf)[:, 0, :]
        grad[:nf] += gq[:, 6:].sum(axis=0) + self.prior_prec * (w[:nf] - self.prior_mean)
        np.add.at(grad, nf + 6 * self.ia[:, None] + np.arange(6), gq[:, :6])
        # window-end nodes: outputs are selections of the node state
        Wl = W.reshape(self.n_int, N * 3)
        # (n_int, 6+nf, 6+nf); batched matrix products (BLAS), not einsum "qrc,qr,qrd->qcd", which
        # took 0.17 s of the 0.36 s of Python per evaluation on 22 s of logs (same sums to rounding)
        H = np.matmul((Jf * Wl[:, :, None]).transpose(0, 2, 1), Jf)
        Hnode = np.zeros((self.n_nodes, 6, 6))
        Htn = np.zeros((self.n_nodes, nf, 6))
        np.add.at(Hnode, self.ia, H[:, :6, :6])
        np.add.at(Htn, self.ia, H[:, 6:, :6])
        Htt = H[:, 6:, 6:].sum(axis=0) + np.diag(self.prior_prec)
        for i, nd in enumerate(self.ends):
            e_sel = [0, 4 if self.filt_end[i] else 2, 5 if self.filt_end[i] else 3]
            for s_i, c in enumerate(e_sel):
                d = self.wt_end[i, s_i] * Z_SCALE[c]
                grad[nf + 6 * nd + c] += re[i, s_i] * We[i, s_i] * d
                Hnode[nd, c, c] += We[i, s_i] * d * d
        # constraint Jacobian blocks: g = (z_b - F(z_a, p)) / Z_SCALE
        Ge = -(Sz[:, :, :, -1] * Z_SCALE[None, None, :]) / Z_SCALE[None, :, None]
        Gt = -(Sp[:, :, :, -1] * self.scale[None, None, :]) / Z_SCALE[None, :, None]
        blocks = np.concatenate([Gt, Ge, np.broadcast_to(np.eye(6), (self.n_int, 6, 6))], axis=2)
        jg_data = blocks.reshape(-1)[self._jg[1]]
        ti, tj = np.triu_indices(nf)
        bi, bj = np.triu_indices(6)
        parts = [Htt[ti, tj]]
        per_node = np.concatenate([Htn.reshape(self.n_nodes, -1), Hnode[:, bi, bj]], axis=1)
        parts.append(per_node.ravel())
        h_data = np.concatenate(parts)[self._h[1]]
        g = ((Zn[self.ib] - Zout[:, :, -1]) / Z_SCALE).ravel()
        rho, _ = self.loss(r)
        rho_e, _ = self.loss(re)
        f = float(rho.sum() + rho_e.sum()) + self.prior_value(w)
        out = dict(f=f, grad=grad, g=g, jg=jg_data, h=h_data, Jy=Jy, r=r, re=re, W=W, We=We, Ge=Ge, Gt=Gt)
        self._cache_s = (key, out)
        return out

    # ---- IPOPT --------------------------------------------------------------------------------
    def solve(self, theta0: np.ndarray, Z0: np.ndarray, nodes_first: bool = True, ipopt: dict | None = None):
        """Run IPOPT from ``theta0`` [SI] and node states ``Z0``; returns (theta, Z, stats, w).
        ``nodes_first`` False skips FitOptions.nodes_first (``Z0`` from an earlier fit); ``ipopt``:
        further IPOPT options (a warm start's smaller initial barrier)."""
        prob = self
        nw, ng = self.nw, 6 * self.n_int
        sp_jg, sp_h = self._jg[0], self._h[0]

        class Jac(ca.Callback):
            def __init__(s):
                ca.Callback.__init__(s)
                s.construct("ms_jac", {})

            def get_n_in(s): return 4
            def get_n_out(s): return 4
            def get_sparsity_in(s, i):
                return [ca.Sparsity.dense(nw, 1), ca.Sparsity(0, 1), ca.Sparsity.dense(1, 1),
                        ca.Sparsity.dense(ng, 1)][i]
            def get_sparsity_out(s, i):
                return [ca.Sparsity.dense(1, nw), ca.Sparsity(1, 0), sp_jg, ca.Sparsity(ng, 0)][i]
            def eval(s, arg):
                d = prob.derivatives(np.asarray(arg[0].full()).ravel())
                return [ca.DM(d["grad"][None, :]), ca.DM(1, 0), ca.DM(sp_jg, d["jg"]), ca.DM(ng, 0)]

        class FG(ca.Callback):
            def __init__(s):
                ca.Callback.__init__(s)
                s.construct("ms_fg", {})

            def get_n_in(s): return 2
            def get_n_out(s): return 2
            def get_sparsity_in(s, i): return [ca.Sparsity.dense(nw, 1), ca.Sparsity(0, 1)][i]
            def get_sparsity_out(s, i): return [ca.Sparsity.dense(1, 1), ca.Sparsity.dense(ng, 1)][i]
            def eval(s, arg):
                f, g = prob.value(np.asarray(arg[0].full()).ravel())
                return [ca.DM(f), ca.DM(g)]
            def has_jacobian(s): return True
            def has_jac_sparsity(s, oind, iind): return True
            def get_jac_sparsity(s, oind, iind, symmetric):
                if iind == 1:
                    return ca.Sparsity(1 if oind == 0 else ng, 0)
                return ca.Sparsity.dense(1, nw) if oind == 0 else sp_jg
            def get_jacobian(s, name, inames, onames, opts):
                jac = Jac()
                keep.append(jac)  # CasADi holds a reference only; the object must stay alive
                return jac

        class Hess(ca.Callback):
            def __init__(s):
                ca.Callback.__init__(s)
                s.construct("ms_hess", {})

            def get_n_in(s): return 4
            def get_n_out(s): return 1
            def get_sparsity_in(s, i):
                return [ca.Sparsity.dense(nw, 1), ca.Sparsity(0, 1), ca.Sparsity.dense(1, 1),
                        ca.Sparsity.dense(ng, 1)][i]
            def get_sparsity_out(s, i): return sp_h
            def eval(s, arg):
                d = prob.derivatives(np.asarray(arg[0].full()).ravel())
                return [ca.DM(sp_h, float(arg[2]) * d["h"])]

        keep: list = []
        fg, hs = FG(), Hess()
        x = ca.MX.sym("w", nw)
        out = fg(x, ca.MX(0, 1))
        opts = {"hess_lag": hs, "print_time": False,
                "ipopt": {"print_level": 5 if self.options.verbose else 0, "max_iter": self.options.max_iter,
                          "tol": self.options.tol,
                          # stop also once the objective has settled (see FitOptions.obj_change_tol)
                          "acceptable_tol": 1e20, "acceptable_obj_change_tol": self.options.obj_change_tol,
                          "acceptable_constr_viol_tol": ACCEPTABLE_DEFECT, "acceptable_iter": 3,
                          "mu_strategy": "adaptive", "sb": "yes", "nlp_scaling_method": "none",
                          "bound_relax_factor": 0.0, "honor_original_bounds": "yes",
                          "print_timing_statistics": "yes" if self.options.verbose else "no", **(ipopt or {})}}
        lb, ub = self.w_bounds()
        w0 = np.clip(self.pack(theta0, Z0), lb, ub)
        if self.options.nodes_first and nodes_first:
            # the node states alone first, the parameters held at their starts (see FitOptions)
            lbf, ubf = lb.copy(), ub.copy()
            lbf[: self.nf] = ubf[: self.nf] = w0[: self.nf]
            o1 = dict(opts, ipopt=dict(opts["ipopt"], max_iter=NODES_FIRST_ITER))
            first = ca.nlpsol("identify_nodes", "ipopt", {"x": x, "f": out[0], "g": out[1]}, o1)
            sol = first(x0=w0, lbx=lbf, ubx=ubf, lbg=0, ubg=0)
            interrupt.check()  # IPOPT returns "NonIpopt_Exception_Thrown" for Ctrl-C: an interrupt, not a result
            w1 = np.asarray(sol["x"]).ravel()
            if np.all(np.isfinite(w1)):
                w0 = np.clip(w1, lb, ub)
        o = self.options
        if o.obj_change_tol > 0 and o.obj_settled > 0 and "acceptable_obj_change_tol" not in (ipopt or {}):
            # the absolute objective change of FitOptions.obj_settled, relative to the start's
            f0 = self.value(w0)[0]
            if np.isfinite(f0):
                rel = max(o.obj_change_tol, o.obj_settled / max(1.0, f0))
                opts = dict(opts, ipopt=dict(opts["ipopt"], acceptable_obj_change_tol=rel))
        solver = ca.nlpsol("identify", "ipopt", {"x": x, "f": out[0], "g": out[1]}, opts)
        sol = solver(x0=w0, lbx=lb, ubx=ub, lbg=0, ubg=0)
        interrupt.check()
        w = np.asarray(sol["x"]).ravel()
        stats = solver.stats()
        theta, Z = self.unpack(w)
        return theta, Z, stats, w


def simulate_fit_model(params, valves, x0, *, Ts: float = 1e-3, cutoff_hz: float = 0.0, locked: bool = False,
                       direction: np.ndarray | None = None, options: FitOptions | None = None) -> np.ndarray:
    """The fit's own forward model over a whole command sequence (no rest holding, no end stops):
    the states ``z = [y, v, pa, pb, pa_f, pb_f]`` at every sample, shape (N, 6).  ``direction``
    (N,) is the friction direction per sample (:func:`~identification.shooting.smooth_rhs`; default
    0, the centred blend).  Noise-free logs made with it are what the fit can reproduce exactly when
    it is given the same directions (the recovery tests do)."""
    from .shooting import surface_order
    options = options or FitOptions()
    valves = np.asarray(valves, dtype=np.int8)
    n_all = valves.shape[0]
    D, K = pulse_data(valves, options.substeps, (params.tau_open,) * 2, (params.tau_close,) * 2, Ts)
    K = int(2 ** np.ceil(np.log2(K))) if K > 2 else K
    D, _ = pulse_data(valves, options.substeps, (params.tau_open,) * 2, (params.tau_close,) * 2, Ts, K)
    N = options.interval
    key = StepKey(params.MODEL, float(Ts), options.substeps, K, float(options.v_eps), surface_order(params),
                  rate_blend=float(options.flow_rate_blend))
    fv = _Kernels(key, N, 1).sets[0][0]
    p = params.to_vector()
    Z = np.zeros((n_all, 6))
    z = np.array([x0[0], x0[1], x0[2], x0[3], x0[2], x0[3]], dtype=float)
    d_all = np.zeros(n_all) if direction is None else np.asarray(direction, dtype=float)
    k = 0
    while k < n_all:
        m = min(N, n_all - k)
        motion = np.zeros((2, N))
        motion[0] = 1.0 if locked else 0.0
        motion[1, :m] = d_all[k:k + m]
        Dq = np.full((D.shape[0], N), 1e7)
        Dq[0::1 + 4 * K] = 0.0
        Dq[:, :m] = D[:, k:k + m]
        out = fv(z, p, Dq, motion, 2 * np.pi * cutoff_hz)[0]
        Z[k] = z
        Z[k + 1:k + m] = out[:, : m - 1].T
        z = out[:, m - 1]
        k += m
    return Z
