"""The reachable-set bound of the DVMPC search (docs/dvmpc7.md): the plants' flow and friction bounds,
the boxes against predicted trajectories under arbitrary valve openings, and the exactness of the
search where it prunes on the certificate — states built so that constraint (38) is just attainable
or just unattainable, against enumeration, on the fast and the reference path, for both plants."""
from __future__ import annotations

import dataclasses
import itertools

import casadi as ca
import numpy as np
import pytest

from pneumaopt.controllers.predictor import (COUPLE_MAX, COUPLE_PIECES, REACH_CONSTANTS, CompiledSearch, ReferenceSearch,
                                             SearchProblem, _horizon_fn, reach_bound, reach_constants, searcher,
                                             shut_chambers)
from pneumaopt.controllers.dvmpc2 import DVMPC2Settings
from pneumaopt.models import get_model
from pneumaopt.params import load_plant
from pneumaopt.valves import MODE_SETS, VALVE_TABLE, mode_switches

from test_seven_modes import score_enumeration

PLANTS = ("qi2019", "lin2021")
S = DVMPC2Settings()


def _bounds(name):
    params = load_plant(name)
    c = np.array(reach_constants(name)(params.to_vector())).ravel()
    return params, dict(zip(REACH_CONSTANTS[9:], c[9:]))


def _flow_bound_violations(name, b, n=4001):
    """The flow bounds ``b`` (reach_constants' names) against every mode's net flows into either chamber
    on a dense grid of pressures (0 .. 1.6 Ps, dense around the laws' jumps): the general bounds for every
    pattern, m_in_dis for the discharging valve alone, no outflow up to p_fill_rev for the filling valve
    alone.  Returns the violations found (``n`` points of the even grid)."""
    params = load_plant(name)
    model, p = get_model(name), params.to_vector()
    ps, p0 = params.p_supply, params.p_atm
    grid = np.unique(np.concatenate([np.linspace(0.0, 1.6 * ps, n), [0.53 * ps, p0 / 0.53, p0, ps],
                                     0.53 * ps * (1 + np.linspace(-1e-3, 1e-3, 41)),
                                     p0 / 0.53 * (1 + np.linspace(-1e-3, 1e-3, 41))]))
    bad = []
    for pc in grid:
        m1, m2, m3, m4 = (float(v) for v in model.flows([0.3 * params.stroke, 0.0, pc, pc], p))
        for mode in MODE_SETS[7]:
            u = VALVE_TABLE[mode]
            # into chamber A, into chamber B, with which of the chamber's valves the mode opens (fill, discharge)
            for net, (fill, dis) in ((u[0] * m1 - u[1] * m2, (u[0], u[1])), (u[2] * m3 - u[3] * m4, (u[2], u[3]))):
                ok = [net <= b["m_in"], pc < b["p_in"] or net <= b["m_in_hi"], -net <= b["kappa"] * pc * (1 + 1e-12),
                      pc > b["p_out"] or -net <= b["kappa_lo"] * pc * (1 + 1e-12),
                      fill or net <= b["m_in_dis"], dis or pc > b["p_fill_rev"] or -net <= 0.0]
                if not all(ok):
                    bad.append((pc, mode, ok))
    return bad


@pytest.mark.parametrize("name", PLANTS)
def test_one_valve_flow_bounds_hold_and_wrong_ones_are_caught(name):
    """m_in_dis and p_fill_rev (checked on the dense grid with the others above) are not vacuous (below the
    general inflow bound, up to the supply), and a discharging valve claimed to let nothing in, or a
    filling valve claimed to let nothing out up to 1.2 Ps, is caught by the grid check"""
    _, b = _bounds(name)
    params = load_plant(name)
    assert 0.0 < b["m_in_dis"] < b["m_in"] and b["p_fill_rev"] >= params.p_supply
    assert _flow_bound_violations(name, dict(b, m_in_dis=0.0), n=401)
    assert _flow_bound_violations(name, dict(b, p_fill_rev=1.2 * params.p_supply), n=401)


@pytest.mark.parametrize("name", PLANTS)
def test_flow_and_friction_bounds_hold_on_dense_grids(name):
    params, b = _bounds(name)
    model, p = get_model(name), params.to_vector()
    assert _flow_bound_violations(name, b) == []
    fsp, fsn = model.static_band(model.P)
    f = ca.Function("f", [model.p, model.x], [model.friction_moving(model.x[1], 1, model.P),
                                                                 -model.friction_moving(model.x[1], -1, model.P),
                                                                 fsp, fsn])
    vs = np.concatenate([np.geomspace(1e-9, 10.0, 400), np.linspace(1e-3, 2.0, 2000)])
    vs.sort()
    prev = None
    for v in vs:
        fp, _, sp, sn = (float(a) for a in f(p, [0, v, 0, 0]))
        _, fn, _, _ = (float(a) for a in f(p, [0, -v, 0, 0]))
        assert fp >= b["f_lo_pos"] and fn >= b["f_lo_neg"] and sp >= b["f_lo_pos"] and sn >= b["f_lo_neg"]
        if prev is not None:  # the slopes the velocity step's monotonicity rests on
            dv = v - prev[0]
            assert fp - prev[1] <= b["slope_pos"] * dv * (1 + 1e-9) + 1e-12
            assert fn - prev[2] <= b["slope_neg"] * dv * (1 + 1e-9) + 1e-12
        prev = (v, fp, fn)
    assert 1e-3 * max(b["slope_pos"], b["slope_neg"]) < params.mass  # the friction law is used at 1 ms
    # the bounds are not vacuous: the certificate has something to work with
    assert b["m_in_hi"] <= b["m_in"] < np.inf and b["f_lo_pos"] > -np.inf


def _states(name, n, seed):
    """random states over the plant's stroke and pressure range, previews of steps of either sign"""
    params = load_plant(name)
    rng = np.random.default_rng(seed)
    L, ps, p0 = params.stroke, params.p_supply, params.p_atm
    out = []
    for _ in range(n):
        y = rng.uniform(0.05, 0.95) * L
        x0 = np.array([y, rng.uniform(-1.0, 1.0) * (L / 0.6), rng.uniform(p0, ps), rng.uniform(p0, ps)])
        out.append(x0)
    return params, out


def _problem(params, x0, target, n_moves, n_delta, v_threshold=S.v_threshold, jump_at=None, hist=(3, 3, 3, 3)):
    np_ = n_moves * n_delta
    jump_at = np_ // 3 if jump_at is None else jump_at
    yref = np.where(np.arange(1, np_ + 1) > jump_at, target, float(x0[0]))
    e0, ed0 = (float(x0[0]) - float(x0[0])) * 1e3, -float(x0[1]) * 1e3
    return SearchProblem(n_moves, n_delta, 4, 1, 1e-3, S.lambda1, S.lambda2, S.d, v_threshold, True, True,
                         np.asarray(x0, dtype=float), np.array(hist), yref, e0 * e0 + S.d * ed0 * ed0,
                         float(target), 0.0, 7)


def _bound_violations(name, patch=None, delays=False, shut_patch=None):
    """Any valve openings, changed at every sample (more than any mode sequence can do), from random
    states, with a reference step early in the horizon and one entering its last samples: the
    predicted states that leave the box of their step, the lower bounds of the cost (from sample 0,
    from mid-horizon, and the tail) above a trajectory's cost, and certified states with a trajectory
    that satisfies (38).  ``patch(bound)`` may alter the bound first (a deliberately broken one).
    Also counts where each refinement of docs/dvmpc7.md (Lemma 3's one-way velocity step and the
    pressures' least expansion and compression, Lemma 3b's coupled bound) is in force, so that the
    check exercises them.  ``delays``: a random history of seven-mode commands, the openings those of
    modes changed at every sample through the valve delays (docs/design.md's rule), and the bound told
    which chambers the history keeps shut within the opening delay (Lemma 3, ``shut_chambers``;
    ``shut_patch(shut)`` may alter that first)."""
    params, states = _states(name, 12, seed=11)
    # lin2021's 100 mm stroke is spanned by the boxes in ~35 samples: a shorter horizon there
    (n_moves, n_delta), p = ((2, 32) if name == "qi2019" else (1, 24)), params.to_vector()
    np_ = n_moves * n_delta
    horizon = _horizon_fn(name, np_).map(40)
    rng = np.random.default_rng(3)
    bad, active = [], {"certified": 0, "coupled": 0, "one_way": 0}
    if delays:
        active["shut"] = 0
    for k, x0 in enumerate(states):
        target = float(np.clip(x0[0] + rng.choice([-1, 1]) * rng.uniform(0.05, 0.4) * params.stroke, 0, params.stroke))
        hist = tuple(int(h) for h in rng.integers(1, 8, size=4)) if delays else (3, 3, 3, 3)
        pr = _problem(params, x0, target, n_moves, n_delta, jump_at=np_ // 3 if k % 2 else np_ - 3, hist=hist)
        bound = reach_bound(name, pr, p, window=COUPLE_MAX)  # the coupled bound from the horizon's start
        assert bound.friction is not None  # the friction law at the boxes' speeds, not the constant bound
        if patch is not None:
            patch(bound)
        shut = shut_chambers(0, lambda i: hist[len(hist) + i], pr.d_open, pr.d_close) if delays else None
        if shut is not None and shut_patch is not None:
            shut = shut_patch(shut)
        if shut is not None:
            active["shut"] += any(any(shut(t)) for t in range(pr.d_open))
        boxes = []
        cert, lb, _ = bound(x0, 0, 0, boxes=boxes, shut=shut)
        _, lb_mid, tail = bound(x0, 0, np_ // 2, i_tail=2 * np_ // 3, shut=shut)
        active["coupled"] += lb > reach_bound(name, pr, p, pieces=0)(x0, 0, 0, shut=shut)[1] * (1 + 1e-9)
        # a box moving one way: its speed keeps a sign, and its chambers expand or compress for sure
        active["one_way"] += any(b[2] > 0 or b[3] < 0 for b in boxes[1:])
        # openings: 38 random ones and the two extreme modes held (the box's corners are reached first)
        modes = np.concatenate([rng.integers(1, 8, size=(38, np_)), np.full((1, np_), 1), np.full((1, np_), 2)])
        if delays:  # through the valve delays from the history: what a completion's openings can be
            full = np.concatenate([np.tile(np.array(hist), (40, 1)), modes], axis=1)
            idx = len(hist) + np.arange(np_)
            U = np.concatenate([(VALVE_TABLE[f[idx - pr.d_open]] * VALVE_TABLE[f[idx - pr.d_close]]).T for f in full],
                               axis=1)
        else:
            U = np.concatenate([VALVE_TABLE[m].T for m in modes], axis=1)
        X = np.array(horizon(np.tile(x0[:, None], (1, 40)), U, np.tile(p[:, None], (1, 40)), np.full((1, 40), pr.ts)))
        X = X.reshape(4, 40, np_)
        for t, (ylo, yhi, vlo, vhi, pal, pah, pbl, pbh) in enumerate(boxes):
            lo, hi = np.array([ylo, vlo, pal, pbl]), np.array([yhi, vhi, pah, pbh])
            if not (np.all(X[:, :, t] >= lo[:, None]) and np.all(X[:, :, t] <= hi[:, None])):
                bad.append(("box", k, t))
        e = (np.asarray(pr.yref) - X[0]) * 1e3
        terms = e ** 2 + pr.lambda1 * np.arange(1, np_ + 1) * pr.ts * np.abs(e)
        for what, value, first in (("lb", lb, 0), ("lb_mid", lb_mid, np_ // 2), ("tail", tail, 2 * np_ // 3)):
            if not np.all(value <= terms[:, first:].sum(1)):
                bad.append((what, k))
        if cert:
            active["certified"] += 1
            ee, eed = (pr.yref_end - X[0, :, -1]) * 1e3, (pr.vref_end - X[1, :, -1]) * 1e3
            if not np.all(ee * ee + pr.d * eed * eed >= max(pr.v_now, pr.v_threshold)):
                bad.append(("certificate", k))
    return bad, active


@pytest.mark.parametrize("name", PLANTS)
def test_predicted_trajectories_stay_in_the_reachable_boxes(name):
    """Every predicted state lies in the box of its step, the lower bounds of the cost are below the
    cost, a certified state has no trajectory that satisfies (38) — with each refinement of the bound
    active on some of the states."""
    bad, active = _bound_violations(name)
    assert bad == []
    assert all(n > 0 for n in active.values()), active


def _no_rises(bound):
    """Lemma 3b without the later steps' rises: claims the terminal position is below every earlier one"""
    couple = bound.couple
    bound.couple = lambda w0, win, *a: couple(w0, [(lo, hi, 0.0, dn) for lo, hi, _, dn in win], *a)


def _slow_braking(bound):
    """Lemma 3's one-way step with 5 cm/s per step less braking than the largest force allows"""
    step = bound.velocity_step
    bound.velocity_step = lambda vhi, vlo, *a: (lambda r: (r[0], r[1] + 0.05 if vlo > 0 else r[1]))(step(vhi, vlo, *a))


def _fastest_expansion(bound):
    """the pressures' upper bounds crediting a chamber that every completion expands with three times
    its least expansion (as if the slowest completion moved three times as fast)"""
    p_up = bound.p_up
    bound.p_up = lambda ph, pl, gc, tv, tvx, shut=False: p_up(ph, pl, 3.0 * gc if gc < 0 else gc, tv, tvx, shut)


@pytest.mark.parametrize("broken", (_no_rises, _slow_braking, _fastest_expansion))
def test_a_broken_bound_is_caught_by_the_trajectories(broken):
    bad, _ = _bound_violations("qi2019", broken)
    assert bad, broken.__doc__


@pytest.mark.parametrize("name", PLANTS)
def test_the_boxes_hold_trajectories_through_the_valve_delays_with_shut_chambers(name):
    """Lemma 3 with the chambers the history keeps shut within the opening delay: trajectories whose
    openings follow the delay rule from a random seven-mode history stay in the boxes and above the
    bounds, with some chamber shut on some of the states."""
    bad, active = _bound_violations(name, delays=True)
    assert bad == []
    assert all(n > 0 for n in active.values()), active


def test_a_chamber_kept_shut_a_sample_too_long_is_caught():
    """the shut chambers of the history one sample beyond the opening delay (as if the valves opened
    d_open + 1 samples after their command): the trajectories leave the boxes"""
    def longer(shut):
        return lambda t: shut(t - 1) if t >= 1 else shut(t)
    bad, _ = _bound_violations("qi2019", delays=True, shut_patch=longer)
    assert bad


def _enumerate(name, pr, p):
    """every 7^Nm sequence through the horizon function (not the search's code), scored by
    test_seven_modes.score_enumeration; also the least V_end over all sequences"""
    np_ = pr.n_moves * pr.n_delta
    seqs = np.array(list(itertools.product(MODE_SETS[7], repeat=pr.n_moves)))
    full = np.concatenate([np.tile(np.asarray(pr.hist), (len(seqs), 1)), np.repeat(seqs, pr.n_delta, axis=1)], axis=1)
    idx = len(pr.hist) + np.arange(np_)
    U = VALVE_TABLE[full[:, idx - pr.d_open]] * VALVE_TABLE[full[:, idx - pr.d_close]]
    X = np.array(_horizon_fn(name, np_).map(len(seqs))(pr.x0, np.concatenate(list(U.transpose(0, 2, 1)), axis=1),
                                                         p, pr.ts)).reshape(4, len(seqs), np_)
    prev = np.concatenate([np.full((len(seqs), 1), pr.last_mode), seqs], axis=1)
    sw = np.array([sum(mode_switches(int(a), int(b)) for a, b in zip(r[:-1], r[1:])) for r in prev])
    ee, eed = (pr.yref_end - X[0, :, -1]) * 1e3, (pr.vref_end - X[1, :, -1]) * 1e3
    return score_enumeration(pr, seqs, X, sw), ee * ee + pr.d * eed * eed


def _edge_cases(name, n, n_moves, n_delta, seed):
    """States previewing a large reference step with V_threshold just above and just below the least
    V_end any sequence reaches — (38) attainable by a few sequences only, or by none — and between
    that least V_end and the one of the cheapest sequence, so that the cheapest feasible sequence is
    not the cheapest of all.  A certificate that claimed too much would miss the feasible sequences
    or prune the subtree of the cheapest feasible one."""
    params, states = _states(name, n, seed)
    p = params.to_vector()
    rng = np.random.default_rng(seed)
    out = []
    for k, x0 in enumerate(states):
        x0 = x0.copy()
        x0[1] *= 0.2
        sign = 1 if x0[0] < 0.5 * params.stroke else -1
        size = rng.uniform(0.1, 0.3) if k % 2 == 0 else rng.uniform(0.01, 0.04)  # unreachable or reachable
        target = float(x0[0] + sign * size * params.stroke)
        pr = _problem(params, x0, target, n_moves, n_delta, jump_at=rng.integers(0, n_moves * n_delta // 2))
        pr = dataclasses.replace(pr, v_now=0.0)
        (_, _, _, costs), v_end = _enumerate(name, dataclasses.replace(pr, v_threshold=0.0), p)
        vmin, vopt = float(v_end.min()), float(v_end[np.argmin(costs)])
        for vth in (vmin * (1 + 1e-6), vmin * (1 - 1e-6), np.sqrt(vmin * vopt)):
            out.append(dataclasses.replace(pr, v_threshold=vth))
    return params, out


def _check(res, brute):
    (seq, cost, feasible, costs) = brute
    assert res.cost == pytest.approx(cost, rel=1e-9)
    assert res.feasible == feasible and res.fallback == (not feasible) and not res.stopped
    assert res.seq == seq or np.sum(np.abs(costs - cost) <= 1e-9 * cost) > 1


@pytest.mark.parametrize("name", PLANTS)
def test_search_is_exact_where_38_is_just_attainable_or_just_not(name):
    params, cases = _edge_cases(name, 4, 3, 16, seed=5 if name == "qi2019" else 6)
    p = params.to_vector()
    fast, ref = searcher(name), ReferenceSearch(name)
    full = 7 + 49 + 343
    feasible = fallback = not_cheapest = 0
    pruned_on_certificate = 0
    for k, pr in enumerate(cases):
        brute, _ = _enumerate(name, pr, p)
        a = fast.solve(pr, p)
        _check(a, brute)
        not_cheapest += a.feasible and a.cost > brute[3].min() * (1 + 1e-9)
        feasible += a.feasible
        fallback += a.fallback
        if a.fallback:
            pruned_on_certificate += a.nodes < full  # without the certificate a fallback predicts all
        if k < 4:
            b = ref.solve(pr, p)
            assert (a.seq, a.nodes, a.fallback) == (b.seq, b.nodes, b.fallback)
            _check(b, brute)
    assert feasible > 0 and fallback > 0 and not_cheapest > 0 and pruned_on_certificate > 0


def test_the_paper_size_search_is_exact_on_a_previewed_step_and_prunes_it(tmp_path):
    """Nm 4, Ndelta 32 (2401 sequences): a state at rest previewing a 150 mm step, (38) unattainable,
    and the same with V_threshold just above the least V_end (a few sequences feasible)."""
    fast = searcher("qi2019")
    if not isinstance(fast, CompiledSearch):
        pytest.skip("no C compiler: the compiled search is not available")
    params = load_plant("qi2019")
    p = params.to_vector()
    pr = dataclasses.replace(_problem(params, np.array([0.2, 0.0, 3.0e5, 3.0e5]), 0.35, 4, 32, jump_at=30),
                             v_now=0.0)
    brute, v_end = _enumerate("qi2019", pr, p)
    vmin = float(v_end.min())
    a = fast.solve(pr, p)
    _check(a, brute)
    assert a.fallback and a.nodes < 2800 // 4  # the certificate prunes most of the 2800 blocks
    pr2 = dataclasses.replace(pr, v_threshold=vmin * (1 + 1e-6))
    b = fast.solve(pr2, p)
    _check(b, _enumerate("qi2019", pr2, p)[0])
    assert b.feasible


def test_the_paper_size_search_is_exact_where_the_coupled_bound_prunes():
    """Nm 4, Ndelta 32: the deepest searches of the multistep run are those at which a reference step
    enters the horizon's last samples.  States at rest and moving (towards the step and away from it),
    the step entering at the last sample or a few before: the answer is the enumeration's, and the
    coupled bound (Lemma 3b) prunes blocks that the boxes alone predict, on the same answer."""
    fast = searcher("qi2019")
    if not isinstance(fast, CompiledSearch):
        pytest.skip("no C compiler: the compiled search is not available")
    params = load_plant("qi2019")
    p = params.to_vector()
    cases = ((np.array([0.2, 0.0, 2.0e5, 1.2e5]), 0.3, 127), (np.array([0.4, 0.3, 2.5e5, 2.5e5]), 0.2, 120),
             (np.array([0.25, -0.2, 1.5e5, 3.0e5]), 0.45, 124))
    saved, fewer = fast.pieces, 0
    try:
        for x0, target, jump in cases:
            pr = dataclasses.replace(_problem(params, x0, target, 4, 32, jump_at=jump), v_now=0.0)
            brute, _ = _enumerate("qi2019", pr, p)
            fast.pieces = COUPLE_PIECES
            a = fast.solve(pr, p)
            fast.pieces = 0
            b = fast.solve(pr, p)
            _check(a, brute)
            assert (a.seq, a.cost) == (b.seq, b.cost) and a.nodes <= b.nodes
            fewer += a.nodes < b.nodes
    finally:
        fast.pieces = saved
    assert fewer > 0


def test_a_plant_that_replaces_a_law_the_proof_reads_gets_no_certificate(monkeypatch):
    from pneumaopt.controllers import predictor
    from pneumaopt.models.qi2019 import Qi2019Model

    class Stiffer(Qi2019Model):
        def volumes(self, y, P):  # not the law dv_reach bounds the pressures with
            va, vb = super().volumes(y, P)
            return 0.5 * va, 0.5 * vb

    monkeypatch.setattr(predictor, "get_model", lambda name: Stiffer() if name == "stiffer" else get_model(name))
    predictor.reach_constants.cache_clear()
    try:
        assert predictor.reach_constants("stiffer") is None and predictor.reach_constants("qi2019") is not None
    finally:
        predictor.reach_constants.cache_clear()


def test_the_hints_path_and_the_early_exit_change_no_decision():
    """The compiled search reuses the hint's predicted states on the hint's path and stops a child's
    reachable-set bound once its key reaches the pruning bound; the reference path does neither
    reuse, so equal answers and equal predicted blocks (at the paper's size, where the reuse is on)
    show that both change no decision.  Hints: the answer itself, the answer with its last block
    changed, a sequence far from it, on a previewed step ((38) unattainable) and on a move to a
    near target (feasible)."""
    fast = searcher("qi2019")
    if not isinstance(fast, CompiledSearch):
        pytest.skip("no C compiler: the compiled search is not available")
    params = load_plant("qi2019")
    p = params.to_vector()
    ref = ReferenceSearch("qi2019")
    # at rest, a 200 mm step entering the horizon's last sample: one of the deepest searches (200-291 blocks)
    step = dataclasses.replace(_problem(params, np.array([0.2, 0.0, 3.0e5, 3.0e5]), 0.4, 4, 32, jump_at=127),
                               v_now=0.0)
    near = _problem(params, np.array([0.2, 0.05, 3.2e5, 2.8e5]), 0.21, 4, 32, jump_at=0)
    seen, deepest = set(), 0
    for pr in (step, near):
        best = fast.solve(pr, p)
        last = best.seq[:3] + (1 + best.seq[3] % 7,)
        for hint in (best.seq, last, (6, 6, 6, 6)):
            q = dataclasses.replace(pr, hint=hint)
            a, b = fast.solve(q, p), ref.solve(q, p)
            assert (a.seq, a.nodes, a.fallback) == (b.seq, b.nodes, b.fallback), hint
            assert a.cost == pytest.approx(b.cost, rel=1e-9) and a.seq == best.seq
            seen.add(a.fallback)
            deepest = max(deepest, a.nodes)
    assert seen == {True, False} and deepest > 250
