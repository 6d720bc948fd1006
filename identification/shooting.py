"""The fit's forward model: the plant's symbolic CasADi model integrated the way the simulator
integrates it (classical RK4 sub-steps of ``h = Ts/substeps`` inside each sampling period — the fit
uses 5 by default, the simulator 10 — valves opening by their open fractions, the pressure-sensor
low-pass riding along), with three changes that make the output differentiable in the parameters:

* **Open fractions as functions of the delays.**  A valve is open at ``t`` when its command was on
  at ``t − τ_open`` and at ``t − τ_close`` (docs/design.md §3.3), i.e. on the union over command pulse pairs
  ``(i, j)`` of ``[s_i + τ_open, e_i + τ_open) ∩ [s_j + τ_close, e_j + τ_close)``.  The share of a
  sub-step the valve is open is the sum of these intervals' overlaps with the sub-step — a
  piecewise-linear function of ``τ_open`` and ``τ_close``, equal to
  :func:`pneumaopt.valves.open_fractions` for every delay (tested).  Per sample the data hold, for
  each valve, a 0/1 *base* (a pulse that covers the whole sample for every delay within the fit's
  bounds) and up to ``K`` *slots* (pulse pairs relative to the sample, in sub-steps) for the pairs
  whose shifted intervals can meet inside the sample (see :func:`pulse_data`).
* **Friction branch from the data, with a stick law.**  The exact law switches between its two
  moving branches at ``v = 0`` and holds a resting piston in its static band.  Where the data show
  the direction of motion ``d`` (:attr:`~identification.experiments.Experiment.direction`: +1 / −1,
  also while the piston speeds up from a rest, slows down into one, or rests) the fit uses that
  branch of the model's ``friction_moving`` with the acceleration
  ``a = d·max(d·a_d, −d·v/τ)``, ``a_d = (F_net − F_d(v))/M``, :data:`STOP_TAU` ``τ`` = 0.3 ms: a
  piston at rest stays exactly at rest until its net force exceeds the static friction in
  direction ``d`` (the model's own breakaway, whatever the data's encoder shows), it starts at the
  static friction, and the last 0.3 ms of an approach to a stop end exponentially instead of in a
  switch (continuous, so IPOPT converges: with a switch the trajectories jumped with the
  parameters and it did not).  Around a reversal without a rest (``d`` = 0) the branches are
  blended by ``(1 + tanh(v / v_eps))/2``, ``v_eps`` = 5 mm/s by default
  (:class:`~identification.problem.FitOptions`); the blend is stiff near ``v = 0`` (slope
  ``(fs_pos + fs_neg) / (2 v_eps)``), and 5 mm/s keeps RK4 at the fit's ``h = 0.2 ms`` inside its
  stability region for the masses of both papers (``h·slope/M`` ≈ 1 for qi2019 at 2.14 kg).  The
  blend everywhere gave a breakaway friction of only ``(fs_pos − fs_neg)/2`` at ``v = 0``: the
  piston then left every rest too fast (10 mm/s too fast after 20 ms on the shipped logs), which
  biased Coulomb friction by 12 % and drove a viscous coefficient to zero.
* **Smooth flow-law branches** (plants whose flow laws jump, such as qi2019 at the choke ratio):
  each valve's flow on the two branches of a jump pressure ``s`` (the model's ``valve_flows`` with
  the branch fixed by its ``sel`` argument) is blended across ``s`` with the weight
  ``σ = (1 + tanh((p − s) / w))/2``.  The blend is *harmonic*,
  ``m = 1 / ((1 − σ)/m₁ + σ/m₂)`` (:func:`harmonic_blend`): a pressure driven across the band then
  takes the same time as across the exact jump, because ``∫ dp / m`` gains on one side of ``s``
  what it loses on the other (σ − ½ is odd).  The arithmetic blend ``(1 − σ)·m₁ + σ·m₂`` passes
  the band too fast when the flow drops ×17 (qi2019's choke jump) and left the chamber pressure
  ~0.8 kPa ahead of the exact simulator after every crossing.  The half-width is
  ``w = √((δ·s)² + (κ·h)²·(ṗ₁² + ṗ₂²))``: at least :data:`FLOW_BLEND` ``δ = 2e-3`` of the jump
  pressure (±0.6 kPa at qi2019's 318 kPa) and, with ``κ`` =
  :attr:`~identification.problem.FitOptions.flow_rate_blend` > 0 (by default :data:`RATE_BLEND`
  ``κ = 0.3``, the value the figures below are for; 0 turns the term off), at least ``κ`` sub-steps of the chamber's pressure
  rate on the faster of the two branches (``ṗ₁``, ``ṗ₂``: the model's chamber equations with each
  branch's flows).  The band must be as wide as the sub-steps cross it: a chamber near its end of stroke fills through the choke ratio at up to ~25 kPa per
  sub-step (15 cm³ at y = 20 mm), 20 times the fixed band, and across that band the flow drops
  ×14: with the fixed band alone the largest ``h·|∂ṗ/∂p|`` in it is 1.5 at mid-stroke but 7.6,
  15 and 30 at 50, 20 and 5 mm from the stop (qi2019, fill valve open, h = 0.2 ms), beyond RK4's
  stability limit 2.8, and the sub-steps stepped across the band unstably.  The state after such
  a crossing was then a non-monotone, wildly varying function of whatever moved the crossing in
  time: the pressure 16 ms after a clamped chamber's fill swung by up to 1.6 kPa between opening
  delays 5 µs apart, and on the check plant's 12 s free run (:mod:`identification.altplant`) the
  continuity defect of an interval through a crossing at 50 kPa/ms swung by 1.6 kPa (and back)
  within a fifth of a sub-step of ``τ_open``; IPOPT's linearisations were wrong there by the whole defect, and
  the 13-key fit of the 22 s check logs cycled (period 6, objective ±1 %, defects 0.4-2.6e-3
  scaled) to its 60-iteration cap, its friction stage too (period 4, objective ±0.08).  With the
  rate term ``h·|∂ṗ/∂p|`` stays below 1.6 at every position, the end pressure moves with the delay
  at the slow side's rate and smoothly (tested), and those fits converge in 8-11 iterations.  The
  rate term moves the fit model little from the exact simulator: over 20 ms intervals started on
  its states (test_fit_model_follows_the_exact_simulator), 13 and 72 Pa RMS
  (max 147 and 401 Pa) on the open- and closed-loop logs, against 10 and 64 Pa (120 and 357 Pa)
  with the fixed band alone; ``κ = 1`` gave 83 and 127 Pa RMS, max 1.1 kPa (a pressure that turns
  inside so wide a band lingers there).  Away from the jumps the flows equal the model's to
  rounding.  What it changes elsewhere: on the shipped 30 s bench logs (the exact simulator's) the
  13-key fit converges in 7 iterations, with tau_open and tau_close correlated 0.997 and each
  within its error of the truth (a pair so correlated with both errors small is named as a pair,
  both keys determined: ``identification.fit.CORRELATED_REL_SE``); on the check plant's 12 s free
  run with a Stribeck exponent of 1.8 (friction keys) the uncorrected +y keys come within 2.1
  statistical errors of the truth (fs_pos +0.6 %, fc_pos -0.6 %, cv_pos +7 %, against +0.15 %,
  -2.7 %, +30 % with the fixed band): much of the +y bias the model-form step
  (:mod:`identification.modelform`) corrected was this integrator's.
* **The −y friction valley.**  The fit of the check plant's 12 s free run (noise-free, no
  departure, the valve keys known, friction keys free) puts cv_neg far below the truth and fc_neg
  above it, along their valley (correlation −0.999): cv_neg −74 %, fc_neg +10.5 % with the
  defaults (``δ = 2e-3``, ``κ = 0.3``, 5 sub-steps), −100 % (its bound) and +15.8 % with the fixed
  band alone.  It is the fit model's optimum, not where IPOPT stopped (from a start at +1.7 %,
  with the objective-settled stop off, Solve_Succeeded in 20 iterations at the same −74 %), and
  not the noise's (noise seeds 0-2 of the 22 s logs within 0.3 % of each other, while the reported
  error is 45-64 %: the block sandwich takes the model's systematic residuals for noise, which is
  what covers it).  A chamber whose pressure lingers at a jump (its flow and the piston's
  compression or expansion balanced across it) sits inside the blend, off the jump by about the
  band's width, where the exact law holds it on the jump; on this valley a few hundred pascals
  are enough.  Measured: the fixed band ``δ`` 5e-4 / 1e-4 / 2e-5 with ``κ = 0.3``: cv_neg −49 /
  −46 / −46 % (fc_neg +6.4 / +5.9 / +5.9 %); with ``δ`` 2e-5 and 10 sub-steps (the rate term's
  width halved) −34 % (+4.5 %), ``κ = 0.15`` −50 %; ``δ`` 2e-3 with 10 sub-steps −71 %; the band
  widened by the branches' difference of pressure rate (leaving out the volume change both share)
  −78 %; a friction blend ``v_eps`` of 2 mm/s −73 %; a stop time constant of 0.1 ms −72 %.  So the
  blend's width accounts for about half of it, and −34 % is left at the narrowest band and the
  finer sub-step; the rest is not found.  Not changed here: the reported errors cover it and the
  keys are named (the coverage benchmark, ``check_data_coverage``).

Everything else (volumes, flow laws, forces, the filter) is the plant model's own expressions.
"""
from __future__ import annotations

import dataclasses
from functools import lru_cache

import casadi as ca
import numpy as np

from pneumaopt.errors import ModelError
from pneumaopt.models import PlantModel, get_model

#: default blend width of the smooth friction law [m/s] (FitOptions.v_eps)
V_EPS = 5e-3
#: relative half-width of the blend across a flow-law jump: at least this share of the jump pressure ... [1]
FLOW_BLEND = 2e-3
#: ... and, with FitOptions.flow_rate_blend, at least that many sub-steps of the chamber's pressure
#: rate on the faster branch; this value is the one measured in the module doc [1]
RATE_BLEND = 0.3
#: padding value of an unused pulse slot (sub-steps): far outside every sample
_FAR = 1e7


class _FixedFlows:
    """The plant model with its valve flows replaced by given expressions, so that the chamber
    equations are the model's own (:meth:`PlantModel.pressure_rates`)."""

    def __init__(self, model, flows):
        self._model, self._flows = model, flows

    def valve_flows(self, pa, pb, P, sel=None):
        return self._flows

    def volumes(self, y, P):
        return self._model.volumes(y, P)


#: time constant [s] of the last approach to a stop, and of the return of a motion against the
#: data's direction of motion (see smooth_rhs)
STOP_TAU = 3e-4


def motion_data(lock: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """The (2, N) per-sample motion inputs of the kernels: the hold flag (a locked-piston log) and
    the direction of motion (+1, −1, 0) of :func:`smooth_rhs`."""
    return np.stack([np.asarray(lock, dtype=float), np.asarray(direction, dtype=float)])


def harmonic_blend(m1, m2, sig):
    """``1 / ((1 − σ)/m₁ + σ/m₂)``: the flow whose reciprocal is blended (see the module doc); 0
    where both flows vanish (equal pressures: the blend's two branches are the same signed law)."""
    den = (1.0 - sig) * m2 + sig * m1
    ok = ca.fabs(den) > 1e-300
    return ca.if_else(ok, m1 * m2 / ca.if_else(ok, den, 1.0), 0.0)


def smooth_rhs(model, z, u, p, v_eps, motion, wc, order=(), h=0.0, rate_blend=0.0):
    """Right-hand side of the 6-state fit model ``z = [y, v, pa, pb, pa_f, pb_f]`` (SX).

    motion : ``(lock, d)``: lock 1 holds the piston (y and v frozen: a locked-piston log); ``d`` the
             data's direction of motion: ±1 that branch with the stick law, 0 the tanh blend of
             the two branches (see the module doc)
    wc     : filter cut-off [rad/s] (0: no filter)
    order  : the indices of the model's jump pressures in increasing order (see :func:`surface_order`).
    h, rate_blend : the RK4 sub-step [s] the right-hand side is integrated with and the share of it
             the flow-law blends span at least at the chamber's pressure rate (0: the fixed band
             alone; see the module doc)
    """
    P = {k: p[i] for i, k in enumerate(model.params_cls.keys())}
    x = z[:4]
    lock, d = motion[0], motion[1]
    v = x[1]
    fnet = model.net_force(x, P)
    # the branches once, shared by the blend (the model's friction_smooth, written out so that SX
    # does not build them twice: 25 % of the sensitivity kernel's time) and the stick law
    f_pos, f_neg = model.friction_moving(v, 1, P), model.friction_moving(v, -1, P)
    w = 0.5 * (1.0 + ca.tanh(v / v_eps))
    acc_blend = (fnet - (w * f_pos + (1.0 - w) * f_neg)) / P["mass"]
    f_d = ca.if_else(d > 0, f_pos, f_neg)
    acc_one = d * ca.fmax(d * (fnet - f_d) / P["mass"], -d * v / STOP_TAU)
    acc = ca.if_else(d == 0, acc_blend, acc_one)
    surfaces = model.flow_discontinuities(P)
    surfaces = [surfaces[i] for i in order]
    if surfaces:
        # selector values inside each band between consecutive jump pressures; the law's branch
        # follows the selector, its value the true pressures
        reps = [0.5 * surfaces[0]] + [ca.sqrt(surfaces[i] * surfaces[i + 1]) for i in range(len(surfaces) - 1)] \
            + [2.0 * surfaces[-1]]
        branch = [model.valve_flows(x[2], x[3], P, sel=(m, m)) for m in reps]
        if h > 0 and rate_blend > 0:
            # each branch's chamber pressure rates: a band crossed at the faster one spans rate_blend sub-steps
            rates = [PlantModel.pressure_rates(_FixedFlows(model, b), x, u, P) for b in branch]
        flows = []
        for v_idx in range(4):
            c = 0 if v_idx < 2 else 1  # v1, v2 serve chamber A; v3, v4 chamber B
            pc = x[2 + c]
            out = branch[0][v_idx]
            for j, s in enumerate(surfaces):
                width = FLOW_BLEND * s
                if h > 0 and rate_blend > 0:
                    width = ca.sqrt(width ** 2 + (rate_blend * h) ** 2 * (rates[j][c] ** 2 + rates[j + 1][c] ** 2))
                sig = 0.5 * (1.0 + ca.tanh((pc - s) / width))
                out = harmonic_blend(out, branch[j + 1][v_idx], sig)
            flows.append(out)
        dpa, dpb = PlantModel.pressure_rates(_FixedFlows(model, flows), x, u, P)
    else:
        dpa, dpb = model.pressure_rates(x, u, P)
    free = 1.0 - lock
    return ca.vertcat(free * x[1], free * acc, dpa, dpb, wc * (x[2] - z[4]), wc * (x[3] - z[5]))


def fractions_symbolic(D, m: int, to, tc, n_slots: int):
    """Open fractions (4,) of sub-step ``m`` of a sample from its pulse data ``D`` (see module doc);
    ``to``/``tc`` are the delays in sub-steps."""
    out = []
    w = 1 + 4 * n_slots
    for i in range(4):
        f = D[i * w]
        for j in range(n_slots):
            a, b, c, d = (D[i * w + 1 + 4 * j + q] - m for q in range(4))
            lo = ca.fmax(ca.fmax(a + to, c + tc), 0.0)
            hi = ca.fmin(ca.fmin(b + to, d + tc), 1.0)
            f = f + ca.fmax(hi - lo, 0.0)
        out.append(f)
    return ca.vertcat(*out)


@dataclasses.dataclass(frozen=True)
class StepKey:
    model: str
    Ts: float
    substeps: int
    n_slots: int
    v_eps: float
    order: tuple = ()
    #: the Stribeck exponents (+y, −y) of the fit model's friction law (qi2019's eq. 19: 2; others only
    #: for the friction-law step, :mod:`identification.frictionlaw`)
    stribeck: tuple = (2.0, 2.0)
    #: the flow-law blends' width in sub-steps of the pressure rate (FitOptions.flow_rate_blend; 0: off)
    rate_blend: float = 0.0


def surface_order(params) -> tuple:
    """Indices of the plant's flow-law jump pressures in increasing order, for its fixed values."""
    model = get_model(params.MODEL)
    s = model.flow_discontinuities(model.P)
    if not s:
        return ()
    f = ca.Function("s", [model.p], [ca.vertcat(*s)])
    vals = np.array(f(params.to_vector())).ravel()
    return tuple(int(i) for i in np.argsort(vals))


# ---- pulse data -------------------------------------------------------------------------------------
def pulses(commands: np.ndarray) -> list[np.ndarray]:
    """Per valve the command pulses as an (n, 2) array of start/end sample indices ``[s, e)``."""
    out = []
    c = np.asarray(commands, dtype=np.int8)
    for i in range(4):
        d = np.diff(np.concatenate(([0], c[:, i], [0])))
        s = np.flatnonzero(d > 0)
        e = np.flatnonzero(d < 0)
        # the last command holds to the end of the run: an open pulse at the end never closes
        e = np.where(e >= c.shape[0], 10 ** 9, e)
        out.append(np.stack([s, e], axis=1))
    return out


def pulse_data(commands: np.ndarray, substeps: int, to_range: tuple[float, float],
               tc_range: tuple[float, float], Ts: float, n_slots: int | None = None):
    """The per-sample pulse data ``D`` (nD × N) for delays within the given ranges [s].

    A valve is open at ``t`` when its command was on at ``t − τ_open`` and at ``t − τ_close``
    (docs/design.md §3.3): the open set is the union over pulse pairs ``(i, j)`` of
    ``[s_i + τ_open, e_i + τ_open) ∩ [s_j + τ_close, e_j + τ_close)`` (``i ≠ j`` happens when a gap
    is shorter than ``|τ_open − τ_close|``).  Each slot holds one pair ``(s_i, e_i, s_j, e_j)``
    relative to the sample start, in sub-steps; its share of a sub-step is piecewise linear in the
    delays.  Returns ``(D, n_slots)``; ``n_slots`` is the fewest slots that hold every sample's
    candidate pairs (or the given value, which must be enough)."""
    N = commands.shape[0]
    S = substeps
    h = Ts / S
    lo_o, hi_o = to_range[0] / h, to_range[1] / h
    lo_c, hi_c = tc_range[0] / h, tc_range[1] / h
    base = np.zeros((N, 4))
    cand = {}
    need = 0
    a = np.arange(N) * S  # sample starts in sub-steps
    for i, pl in enumerate(pulses(commands)):
        if pl.size == 0:
            continue
        s = pl[:, 0].astype(float) * S
        e = np.where(pl[:, 1] >= 10 ** 9, _FAR + N * S, pl[:, 1] * S).astype(float)
        # pulses whose shifted interval can meet sample k: s + lo < a + S and e + hi > a
        first_o = np.searchsorted(e + hi_o, a, side="right")
        last_o = np.searchsorted(s + lo_o, a + S, side="left")
        first_c = np.searchsorted(e + hi_c, a, side="right")
        last_c = np.searchsorted(s + lo_c, a + S, side="left")
        for k in np.flatnonzero((last_o > first_o) & (last_c > first_c)):
            io = range(first_o[k], last_o[k])
            ic = range(first_c[k], last_c[k])
            if len(io) == 1 and len(ic) == 1:
                po, pc = io[0], ic[0]
                if (s[po] + hi_o <= a[k] and e[po] + lo_o >= a[k] + S
                        and s[pc] + hi_c <= a[k] and e[pc] + lo_c >= a[k] + S):
                    base[k, i] = 1.0
                    continue
            pairs = [(s[p] - a[k], e[p] - a[k], s[q] - a[k], e[q] - a[k]) for p in io for q in ic]
            cand[(k, i)] = pairs
            need = max(need, len(pairs))
    K = max(need, 1) if n_slots is None else n_slots
    if need > K:
        raise ModelError(f"pulse data need {need} slots, {K} given.")
    w = 1 + 4 * K
    D = np.full((N, 4 * w), _FAR)
    for i in range(4):
        D[:, i * w] = base[:, i]
    for (k, i), pairs in cand.items():
        D[k, i * w + 1: i * w + 1 + 4 * len(pairs)] = np.asarray(pairs).ravel()
    return D.T.copy(), K


def fractions_numeric(D: np.ndarray, substeps: int, tau_open: float, tau_close: float, Ts: float,
                      n_slots: int) -> np.ndarray:
    """Open fractions (N·substeps, 4) that the fit model uses (for checks against the simulator)."""
    S = substeps
    h = Ts / S
    to, tc = tau_open / h, tau_close / h
    N = D.shape[1]
    w = 1 + 4 * n_slots
    out = np.zeros((N, S, 4))
    for m in range(S):
        for i in range(4):
            f = D[i * w].copy()
            for j in range(n_slots):
                a, b, c, d = (D[i * w + 1 + 4 * j + q] - m for q in range(4))
                lo = np.maximum(np.maximum(a + to, c + tc), 0.0)
                hi = np.minimum(np.minimum(b + to, d + tc), 1.0)
                f = f + np.maximum(hi - lo, 0.0)
            out[:, m, i] = f
    return out.reshape(N * S, 4)


class StribeckLaw:
    """The plant model with the Stribeck term of its moving friction raised to ``exponents``
    ``(δ₊, δ₋)`` instead of 2: ``±[Fc + (Fs − Fc)·exp(−(|v|/vs)^δ)] + Cv·v`` in each direction, the
    model's own law with its exponent argument (:func:`pneumaopt.models.qi2019.stribeck_friction`;
    every other law the model's own).  A law of the family the friction-law step refits under
    (:mod:`identification.frictionlaw`); for δ > 1 it is continuously differentiable at ``v = 0``."""

    def __init__(self, model, exponents):
        if model.name != "qi2019":
            raise ModelError(f"a Stribeck exponent other than 2 is a law of qi2019's friction, not of "
                             f"{model.name}'s.")
        exponents = tuple(float(d) for d in exponents)
        if len(exponents) != 2 or not all(d > 1.0 for d in exponents):
            raise ModelError(f"the Stribeck exponents (+y, -y) must exceed 1 (a smooth law at rest), got {exponents!r}.")
        self._model, self.exponents = model, exponents

    def __getattr__(self, name):
        return getattr(self._model, name)

    def friction_moving(self, v, direction, P):
        return self._model.friction_moving(v, direction, P, self.exponents[0 if direction > 0 else 1])


# ---- compiled kernels with forward sensitivities ------------------------------------------------------
#: sensitivity columns the kernels carry after SENS_KEYS: the pressure filter's cut-off ``wc``
SENS_EXTRA = 1
#: parameters whose sensitivities the kernels carry (every key some group can free), per model
SENS_KEYS = {
    "qi2019": ("c_fill", "c_dis", "c_choked", "tau_open", "tau_close", "fs_pos", "fs_neg", "fc_pos", "fc_neg",
               "cv_pos", "cv_neg", "vs_pos", "vs_neg", "v_dead_a", "v_dead_b", "mass"),
    "lin2021": ("cs_rho", "b_crit", "tau_open", "tau_close", "damping", "v_dead_a", "v_dead_b", "mass"),
}


@lru_cache(maxsize=None)
def kernel_functions(key: StepKey, n: int):
    """CasADi functions of ``n`` sampling periods from a node state:

    ``value(z0, p, D, motion, wc) -> Z`` (6×n states after each period) and
    ``sens(z0, p, D, motion, wc) -> Z, S`` with ``S`` (6·(7+m)×n) the derivative of each state with
    respect to ``[z0, p[SENS_KEYS], wc]`` (column-major 6×(7+m) per period; the last column is the
    pressure filter's cut-off, which the fit can estimate: :data:`SENS_EXTRA`).

    The sensitivities are the exact derivatives of the RK4 map (the variational equations
    discretised by the same stages), built from one small compiled right-hand side and its
    Jacobians, so the generated code stays small."""
    model = get_model(key.model)
    if tuple(key.stribeck) != (2.0, 2.0):
        model = StribeckLaw(model, key.stribeck)
    keys = model.params_cls.keys()
    idx = [keys.index(k) for k in SENS_KEYS[key.model]]
    m_s = len(idx) + SENS_EXTRA  # the filter cut-off is the last sensitivity column
    it_o, it_c = keys.index("tau_open"), keys.index("tau_close")
    S_ = key.substeps
    h = key.Ts / S_
    nD = 4 * (1 + 4 * key.n_slots)
    # -- SX pieces
    z, u, p = ca.SX.sym("z", 6), ca.SX.sym("u", 4), ca.SX.sym("p", len(keys))
    mo, wc = ca.SX.sym("motion", 2), ca.SX.sym("wc")
    D, msub = ca.SX.sym("D", nD), ca.SX.sym("m")
    f = smooth_rhs(model, z, u, p, key.v_eps, mo, wc, key.order, key.Ts / key.substeps, key.rate_blend)
    psel = ca.vertcat(*[p[i] for i in idx])
    rhs = ca.Function("fit_rhs", [z, u, p, mo, wc], [f]).expand()
    rhs_jac = ca.Function("fit_rhs_jac", [z, u, p, mo, wc],
                          [f, ca.jacobian(f, z), ca.jacobian(f, u),
                           ca.horzcat(ca.jacobian(f, psel), ca.jacobian(f, wc))]).expand()
    fr = fractions_symbolic(D, msub, p[it_o] / h, p[it_c] / h, key.n_slots)
    frac = ca.Function("fit_frac", [D, msub, p], [fr]).expand()
    frac_jac = ca.Function("fit_frac_jac", [D, msub, p],
                           [fr, ca.horzcat(ca.jacobian(fr, psel), ca.SX.zeros(4, SENS_EXTRA))]).expand()
    # -- one sub-step (MX, calling the SX pieces)
    zm, pm = ca.MX.sym("z", 6), ca.MX.sym("p", len(keys))
    Dm, mm, lm, wm = ca.MX.sym("D", nD), ca.MX.sym("m"), ca.MX.sym("motion", 2), ca.MX.sym("wc")
    Sm = ca.MX.sym("S", 6, 6 + m_s)
    uu = frac(Dm, mm, pm)
    k1 = rhs(zm, uu, pm, lm, wm)
    k2 = rhs(zm + 0.5 * h * k1, uu, pm, lm, wm)
    k3 = rhs(zm + 0.5 * h * k2, uu, pm, lm, wm)
    k4 = rhs(zm + h * k3, uu, pm, lm, wm)
    sub_val = ca.Function("fit_sub", [zm, pm, Dm, mm, lm, wm], [zm + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)])
    uu, du = frac_jac(Dm, mm, pm)
    zero = ca.MX.zeros(6, 6)
    ks, dks = [], []
    for c in (0.0, 0.5, 0.5, 1.0):
        zi = zm if not ks else zm + c * h * ks[-1]
        Si = Sm if not ks else Sm + c * h * dks[-1]
        fi, fz, fu, fp = rhs_jac(zi, uu, pm, lm, wm)
        ks.append(fi)
        dks.append(ca.mtimes(fz, Si) + ca.horzcat(zero, ca.mtimes(fu, du) + fp))
    zn = zm + (h / 6.0) * (ks[0] + 2 * ks[1] + 2 * ks[2] + ks[3])
    Sn = Sm + (h / 6.0) * (dks[0] + 2 * dks[1] + 2 * dks[2] + dks[3])
    sub_sens = ca.Function("fit_sub_sens", [zm, Sm, pm, Dm, mm, lm, wm], [zn, Sn])
    # -- one sampling period: S_ sub-steps, then a held piston ends at rest
    msteps = ca.DM(np.arange(S_)[None, :].astype(float))
    acc_v = sub_val.mapaccum(S_)
    Zv = acc_v(zm, ca.repmat(pm, 1, S_), ca.repmat(Dm, 1, S_), msteps, ca.repmat(lm, 1, S_), ca.repmat(wm, 1, S_))
    ze = Zv[:, -1]
    hold = ca.vertcat(1, 1.0 - lm[0], 1, 1, 1, 1)
    per_val = ca.Function("fit_period", [zm, pm, Dm, lm, wm], [ze * hold])
    acc_s = sub_sens.mapaccum("fit_sub_sens_acc", S_, 2)
    Zs, Sa = acc_s(zm, Sm, ca.repmat(pm, 1, S_), ca.repmat(Dm, 1, S_), msteps, ca.repmat(lm, 1, S_),
                   ca.repmat(wm, 1, S_))
    Se = Sa[:, -(6 + m_s):]
    per_sens = ca.Function("fit_period_sens", [zm, Sm, pm, Dm, lm, wm],
                           [Zs[:, -1] * hold, Se * ca.repmat(hold, 1, 6 + m_s)])
    # -- n periods
    z0 = ca.MX.sym("z0", 6)
    Dn, ln = ca.MX.sym("D", nD, n), ca.MX.sym("motion", 2, n)
    Z = per_val.mapaccum(n)(z0, ca.repmat(pm, 1, n), Dn, ln, ca.repmat(wm, 1, n))
    value = ca.Function(f"fit_value{n}", [z0, pm, Dn, ln, wm], [Z], ["z0", "p", "D", "motion", "wc"], ["Z"])
    S0 = ca.horzcat(ca.DM.eye(6), ca.DM.zeros(6, m_s))
    Zs, Ss = per_sens.mapaccum(f"fit_period_sens_acc{n}", n, 2)(z0, S0, ca.repmat(pm, 1, n), Dn, ln, ca.repmat(wm, 1, n))
    Sflat = ca.reshape(Ss, 6 * (6 + m_s), n)
    sens = ca.Function(f"fit_sens{n}", [z0, pm, Dn, ln, wm], [Zs, Sflat], ["z0", "p", "D", "motion", "wc"], ["Z", "S"])
    return value, sens, idx
