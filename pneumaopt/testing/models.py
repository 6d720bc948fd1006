"""The plant-model contract: physics every registered plant model (:data:`pneumaopt.models.REGISTRY`)
obeys, checked through its symbolic flows and through the simulator.

The parameter set of a model is ``pneumaopt.params.MODELS[name]()`` (its defaults) unless given.
Tolerances: the simulator integrates with RK4 at 0.1 ms, so an invariant of the ODE holds to its
truncation error (1e-6 relative over 0.5 s); a settled pressure is compared with the model's own
balance within 0.5 % (the sampled valve timing keeps a residual ripple).
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import brentq

from ..models import GAMMA, LAMINAR_RATIO, get_model
from ..params import MODELS, PlantParameters
from ..simulation import Simulator


def default_parameters(name: str) -> PlantParameters:
    """The default parameter set of plant model ``name``."""
    return MODELS[name]()


def flows(params: PlantParameters, p_chamber: float) -> list[float]:
    """The model's four valve mass flows [kg/s] with both chambers at ``p_chamber`` (mid-stroke, at rest)."""
    m = get_model(params.MODEL)
    out = m.flows([params.stroke / 2, 0.0, p_chamber, p_chamber], params.to_vector())
    return [float(v) for v in out]


def check_flow_signs(params: PlantParameters) -> None:
    """Supply valves flow into a chamber below supply (and out above it), exhaust valves out of a chamber
    above atmosphere; through the laminar band near equal pressures the flow is continuous through zero."""
    ps, p0 = params.p_supply, params.p_atm
    for P in np.linspace(0.4 * p0, 1.5 * ps, 97):
        m1, m2, m3, m4 = flows(params, P)
        assert np.sign(m1) == np.sign(ps - P) and np.sign(m3) == np.sign(ps - P), (params.MODEL, P)
        assert np.sign(m2) == np.sign(P - p0) and np.sign(m4) == np.sign(P - p0), (params.MODEL, P)
    eps = ps * (1 - LAMINAR_RATIO) / 10
    below, above = flows(params, ps - eps)[0], flows(params, ps + eps)[0]
    assert abs(below + above) < 1e-3 * abs(below), (params.MODEL, below, above)


def check_closed_valves_conserve_p_v_gamma(params: PlantParameters) -> None:
    """Without friction and with every valve closed, the piston oscillates and each chamber keeps
    p·V^γ (adiabatic), to the integrator's truncation error."""
    params = params.frictionless()
    L = params.stroke
    res = Simulator(params).run(np.full(500, 3), x0=[0.4 * L, 0.0, 2.0e5, 1.2e5])  # 0.5 s, all closed
    y, pa, pb = res.x[:, 0], res.x[:, 2], res.x[:, 3]
    assert np.ptp(y) > 0.05 * L and y.min() > 0 and y.max() < L, "it oscillates, never at a stop"
    va = params.area_a * y + params.v_dead_a
    vb = params.area_b * (L - y) + params.v_dead_b
    for inv in (pa * va ** GAMMA, pb * vb ** GAMMA):
        assert np.max(np.abs(inv / inv[0] - 1)) < 1e-6, (params.MODEL, np.max(np.abs(inv / inv[0] - 1)))


def check_supply_never_exceeded(params: PlantParameters) -> None:
    """A locked chamber on the supply alone rises monotonically towards the supply pressure, never
    above it, and the other chamber is untouched."""
    cmd = np.zeros((3000, 4), dtype=int)
    cmd[:, 0] = 1  # v1 alone: supply -> A
    res = Simulator(params).run(cmd, locked=True)
    pa = res.x[:, 2]
    assert np.all(pa <= params.p_supply)
    assert np.all(np.diff(pa) >= 0)
    assert abs(pa[-1] / params.p_supply - 1) < 1e-3, (params.MODEL, pa[-1])
    assert np.all(res.x[:, 3] == params.p_atm)


def balance_pressure(params: PlantParameters) -> float:
    """Where the model's inflow from the supply equals its outflow to the exhaust (chamber B, both
    valves open), by bracketing between atmosphere and supply."""
    ps, p0 = params.p_supply, params.p_atm
    return brentq(lambda P: flows(params, P)[2] - flows(params, P)[3], p0 * (1 + 1e-9), ps * (1 - 1e-9), xtol=1e-6)


def check_equilibrium(params: PlantParameters, *, seconds: float = 2.0) -> float:
    """A locked chamber B with its supply and exhaust valves open settles at the model's own
    :func:`balance_pressure` (within 0.5 %) and stays there; returns the settled pressure [Pa]."""
    n = int(round(seconds / 1e-3))
    cmd = np.zeros((n, 4), dtype=int)
    cmd[:, 2] = cmd[:, 3] = 1  # v3 (supply -> B) and v4 (B -> exhaust)
    res = Simulator(params).run(cmd, locked=True)
    pb_end = float(res.x[-1, 3])
    own = balance_pressure(params)
    assert abs(pb_end / own - 1) < 5e-3, (params.MODEL, pb_end, own)
    assert np.all(res.x[:, 0] == res.x[0, 0]), "the piston is locked"
    return pb_end
