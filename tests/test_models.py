"""The symbolic plant models against the papers' formulas, and physical invariants of the simulator."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from pneumaopt.models import REGISTRY as MODEL_REGISTRY, get_model
from pneumaopt.params import load_plant
from pneumaopt.simulation import Simulator
from pneumaopt.testing import models as contract

QI = load_plant("qi2019")
LIN = load_plant("lin2021")


def _flows(params, p_chamber):
    m = get_model(params.MODEL)
    out = m.flows([params.stroke / 2, 0.0, p_chamber, p_chamber], params.to_vector())
    return [float(v) for v in out]


# ---- flow laws against the papers' equations ----------------------------------------------------
def _qi_fill(P, q=QI):  # Qi, Bone & Zhang 2019, eq. 16
    return q.c_choked * q.p_supply if q.p_supply > P / 0.53 else q.c_fill * np.sqrt(q.p_supply - P)


def _qi_dis(P, q=QI):  # Qi, Bone & Zhang 2019, eq. 17
    return q.c_choked * P if P > q.p_atm / 0.53 else q.c_dis * (P - q.p_atm)


def _iso(p_up, p_down, q=LIN):  # Lin et al. 2021, eq. 17 with T0/T = 1
    r = p_down / p_up
    if r <= q.b_crit:
        return q.cs_rho * p_up
    return q.cs_rho * p_up * np.sqrt(1 - ((r - q.b_crit) / (1 - q.b_crit)) ** 2)


@pytest.mark.parametrize("P", [1.0e5, 1.5e5, 1.9e5, 2.5e5, 3.17e5, 3.19e5, 4.5e5, 5.9e5])
def test_qi2019_flows_are_eqs_16_17(P):
    m1, m2, m3, m4 = _flows(QI, P)
    assert m1 == pytest.approx(_qi_fill(P), rel=1e-12)  # same algebra
    assert m3 == pytest.approx(_qi_fill(P), rel=1e-12)
    assert m2 == pytest.approx(_qi_dis(P), rel=1e-12, abs=1e-18)
    assert m4 == pytest.approx(_qi_dis(P), rel=1e-12, abs=1e-18)


def test_qi2019_keeps_the_printed_discontinuity_at_the_choke_ratio():
    below, above = _flows(QI, 0.53 * 6e5 * (1 - 1e-9))[0], _flows(QI, 0.53 * 6e5 * (1 + 1e-9))[0]
    assert below == pytest.approx(2.65e-8 * 6e5) and above == pytest.approx(1.7e-6 * np.sqrt(6e5 * 0.47), rel=1e-6)
    assert below / above > 10  # c_choked = 2.65e-8 as printed: a factor ~17 jump


@pytest.mark.parametrize("P", [1.05e5, 1.5e5, 2.0e5, 2.5e5, 2.9e5])
def test_lin2021_flows_are_eq_17(P):
    m1, m2, m3, m4 = _flows(LIN, P)
    assert m1 == pytest.approx(_iso(LIN.p_supply, P), rel=1e-12)
    assert m2 == pytest.approx(_iso(P, LIN.p_atm), rel=1e-12)
    assert (m3, m4) == (m1, m2)


# ---- the model contract (pneumaopt.testing.models), over every registered plant model ---------------
#: the clauses of the contract; a registered plant model must pass each
MODEL_CONTRACT = {
    "mass flow signs": contract.check_flow_signs,
    "closed valves without friction conserve p*V^gamma": contract.check_closed_valves_conserve_p_v_gamma,
    "a chamber on the supply approaches ps and never exceeds it": contract.check_supply_never_exceeded,
    "a chamber with both valves open settles at the model's balance": contract.check_equilibrium,
}


@pytest.mark.parametrize("clause", list(MODEL_CONTRACT))
@pytest.mark.parametrize("name", sorted(MODEL_REGISTRY))
def test_model_contract(name, clause):
    MODEL_CONTRACT[clause](contract.default_parameters(name))


def test_frictionless_zeroes_exactly_the_friction_parameters():
    for params in (QI, LIN):
        free = params.frictionless()
        changed = {k for k in params.keys() if getattr(free, k) != getattr(params, k)}
        assert changed == {k for k in params.FRICTION_KEYS if getattr(params, k) != 0}
        assert all(getattr(free, k) == 0.0 for k in params.FRICTION_KEYS)
    assert QI.FRICTION_KEYS == ("fs_pos", "fs_neg", "fc_pos", "fc_neg", "cv_pos", "cv_neg")
    assert LIN.FRICTION_KEYS == ("damping",)


def test_friction_is_eq_19():
    m = get_model("qi2019")
    p = QI.to_vector()
    Aa = QI.area_a

    def ff(v, pa=2e5, pb=2e5):
        return float(m.forces([0.3, v, pa, pb], p)[1])

    for v in (0.01, 0.2, 0.8):
        assert ff(v) == pytest.approx(81 + (54 - 81) * np.exp(-(v / 0.37) ** 2) + 7.9 * v, rel=1e-12)
        assert ff(-v) == pytest.approx(-(78 + (48 - 78) * np.exp(-(v / 0.36) ** 2)) - 23 * v, rel=1e-12)
    # at rest: holds the net force inside the band, breakaway force beyond it
    assert ff(0.0, pa=2e5 + 30 / Aa) == pytest.approx(30.0, rel=1e-9)
    assert ff(0.0, pa=2e5 - 30 / Aa) == pytest.approx(-30.0, rel=1e-9)
    assert ff(0.0, pa=2e5 + 100 / Aa) == 54.0
    assert ff(0.0, pa=2e5 - 100 / Aa) == -48.0


# ---- invariants of the simulated plant ----------------------------------------------------------
def test_lin2021_fixed_chamber_with_both_valves_open_settles_at_the_equilibrium():
    """Lin et al. 2021, §5.2: chamber B with its charging and discharging valves open: P_b = 2.431e5 Pa."""
    sim = Simulator(LIN)
    cmd = np.zeros((2000, 4), dtype=int)
    cmd[:, 2] = cmd[:, 3] = 1  # v3 (supply→B) and v4 (B→exhaust)
    res = sim.run(cmd, locked=True)
    pb_end = res.x[-1, 3]
    # the model's own equilibrium: inflow = outflow, from the model's flow function
    own = brentq(lambda P: _flows(LIN, P)[2] - _flows(LIN, P)[3], 1.5e5, 2.9e5, xtol=1e-6)
    # and from the printed eq. 17 (an oracle outside the code under test)
    printed = brentq(lambda P: _iso(LIN.p_supply, P) - _iso(P, LIN.p_atm), 1.5e5, 2.9e5, xtol=1e-6)
    assert own == pytest.approx(printed, rel=1e-9)
    assert own == pytest.approx(2.42e5, rel=2e-3)
    assert pb_end == pytest.approx(own, rel=5e-3)       # within 0.5 % of the model's equilibrium
    assert pb_end == pytest.approx(2.431e5, rel=1e-2)   # within 1 % of the paper's measurement
    assert np.ptp(res.x[-200:, 3]) < 1.0                # settled: < 1 Pa over the last 0.2 s
    assert np.all(res.x[:, 0] == res.x[0, 0])           # the piston is locked


def _at_rest_with_force(params, f_net):
    pb = 2.0e5
    pa = (f_net + pb * params.area_b - params.f_ext) / params.area_a
    return [0.3, 0.0, pa, pb]


@pytest.mark.parametrize("sign", [1, -1])
def test_stick_slip_band(sign):
    sim = Simulator(QI)
    band = QI.fs_pos if sign > 0 else QI.fs_neg
    inside = sim.run(np.full(300, 3), x0=_at_rest_with_force(QI, sign * (band - 0.01)))
    assert np.all(inside.x[:, 0] == 0.3) and np.all(inside.x[:, 1] == 0.0)  # exactly still
    outside = sim.run(np.full(300, 3), x0=_at_rest_with_force(QI, sign * (band + 0.01)))
    moved = outside.x[:, 0] - 0.3
    assert sign * moved[5] > 0 and np.all(sign * moved >= 0)


def test_end_stops_are_hard_and_inelastic():
    sim = Simulator(QI)
    modes = np.r_[np.full(800, 1), np.full(800, 2)]
    res = sim.run(modes, y0=0.5)
    y, v = res.x[:, 0], res.x[:, 1]
    assert y.min() >= 0 and y.max() <= QI.stroke
    at_stop = y == QI.stroke
    assert at_stop[:800].sum() > 100            # it reaches the stop and stays there
    assert np.all(v[at_stop] == 0.0)            # inelastic: no velocity at the stop
    assert y[-1] < QI.stroke - 0.05             # and leaves it when driven back


def test_locked_piston_does_not_move():
    res = Simulator(QI).run(np.full(200, 1), y0=0.3, locked=True)
    assert np.all(res.x[:, 0] == 0.3) and np.all(res.x[:, 1] == 0.0)
    assert res.x[-1, 2] > 3e5
