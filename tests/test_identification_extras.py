"""identify's metadata flags and clamp recognition, priors (MAP), profile likelihoods, the report's
figures, and the design of the next experiment (design -> run on a plant the fit model did not
make -> refit)."""
from __future__ import annotations

import json
from functools import lru_cache

import numpy as np
import pytest

from identification import identify
from identification.experiments import clamp_evidence
from identification.make_data import make_openloop_log, make_valve_log, truth
from pneumaopt.cli import main
from pneumaopt.logs import Log, read_log, write_log
from pneumaopt.params import load_plant, read_plant
from pneumaopt.sensors import SensorModel
from pneumaopt.simulation import Simulator

VALVE = ("c_fill", "c_dis", "c_choked", "tau_open", "tau_close")
NEG = ("fs_neg", "fc_neg", "cv_neg", "vs_neg")


def _bad(capsys, argv):
    code = main(argv)
    err = capsys.readouterr().err.strip()
    return code, err


@lru_cache(maxsize=None)
def _valve_cols(duration=1.2, seed=31):
    return make_valve_log(truth(), duration, seed)


def _bare_valve_log(tmp_path, name="bare.csv"):
    """A clamped valve test with no metadata at all (as a user's bench export)."""
    cols, _ = _valve_cols()
    return write_log(tmp_path / name, cols)


# ---- metadata on the command line and clamped pistons found in the data ------------------------------
def test_clamped_log_found_without_metadata_with_a_cutoff_profile_and_report(tmp_path, capsys):
    # A 1.2 s clamped valve test (exact simulator, bench sensors: 95 Hz low-pass) with no metadata:
    # recognised as clamped from the data (the position never moves while the pressure force
    # reaches ~160 N, above the 1.5 x 81 N a plausible friction of the preset holds), its cut-off
    # from --pressure-cutoff.  The valve keys then come out right (a free-piston or unfiltered
    # reading of the same log does not give them: the fs 205 N and delays 1-2 ms off).
    log = _bare_valve_log(tmp_path)
    out, rep = tmp_path / "fit.toml", tmp_path / "rep"
    code = main(["identify", "--plant", "qi2019", "--log", str(log), "--free", "valve", "--pressure-cutoff", "95",
                 "--profile", "c_fill", "--out", str(out), "--report", str(rep), "--json"])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    doc = json.loads(cap.out)
    assert len(doc["notices"]) == 1 and "bare.csv" in doc["notices"][0] and " N " in doc["notices"][0]
    assert "clamped" in doc["notices"][0] and "notice:" in cap.err and "bare.csv" in cap.err
    how = read_plant(out).provenance["logs"][0]["read_as"]
    assert how["locked"] == "detected" and how["cutoff_hz"] == 95.0 and how["cutoff_from"] == "--pressure-cutoff"
    T = truth()
    for k in ("c_fill", "c_dis", "c_choked"):
        assert abs(doc["x"][k] / getattr(T, k) - 1) < 0.05, k
    for k in ("tau_open", "tau_close"):
        assert abs(doc["x"][k] - getattr(T, k)) < 0.3e-3, k
    # the profile: c_fill is well determined, so the profile is quadratic and its 95 % interval is
    # the reported error's +-1.96 SE (the sandwich scaling; the unscaled likelihood ratio would be
    # sqrt(var_robust/var_curv) ~ 4x narrower here)
    (prof,) = doc["profiles"]
    assert prof["key"] == "c_fill" and not prof["lower_open"] and not prof["upper_open"]
    se = doc["stderr"]["c_fill"]
    assert prof["lower"] < doc["x"]["c_fill"] < prof["upper"]
    assert abs((prof["upper"] - prof["lower"]) / (2 * 1.959964 * se) - 1) < 0.1
    assert prof["scale_factor"] < 0.5  # the robust errors differ from the curvature ones
    # the ends come from refits between the bracketing grid points (nearly quadratic here: few), each
    # within the stated tolerance of the threshold or of a narrow bracket; the unit is the key's
    assert prof["unit"] == "(m*kg)^0.5" and 2 <= sum(prof["refined"]) <= 2 * 4, prof
    assert len(prof["converged"]) == len(prof["grid"]) == len(prof["stat"])
    for side in ("lower", "upper"):
        a, b = sorted(prof[f"{side}_bracket"])
        assert a <= prof[side] <= b
        near = [s for g, s in zip(prof["grid"], prof["stat"]) if g == prof[side]]
        assert (near and abs(np.sqrt(near[0]) - np.sqrt(prof["threshold"])) <= 0.01) or b - a <= 0.05 * se
    names = {p.split("/")[-1] for p in doc["written"]["report"]}
    assert {"fit_bare.png", "edges_bare.png", "profile_c_fill.png", "validation.csv"} <= names
    assert "friction.png" not in names  # no friction key was fitted


def test_profiles_are_centred_on_the_reported_estimate():
    # With the model-form step the reported fc_neg was 91.5 but its profile's minimum and interval
    # stayed at the uncorrected optimum 88.1 (check plant, 3 s free run): the profile moves with the
    # correction; a key the step did not move keeps its profile as it was.
    from identification.profile import centre
    rows = [{"key": "fc_neg", "value": 88.1, "grid": [86.0, 88.1, 90.2], "stat": [1.0, 0.0, 1.0],
             "lower": 84.0, "upper": None, "quadratic": [0.0, 0.0]},
            {"key": "fs_pos", "value": 60.0, "grid": [59.0, 60.0], "stat": [1.0, 0.0],
             "lower": 58.0, "upper": 62.0, "quadratic": [58.04, 61.96]}]
    out = centre(rows, {"fc_neg": 91.5, "fs_pos": 60.0}, {"fc_neg": 5.3, "fs_pos": 1.0})
    a, b = out
    assert a["model_form_shift"] == pytest.approx(3.4) and a["value"] == 91.5
    assert a["grid"] == pytest.approx([89.4, 91.5, 93.6]) and a["lower"] == pytest.approx(87.4) and a["upper"] is None
    assert a["quadratic"] == pytest.approx([91.5 - 1.959964 * 5.3, 91.5 + 1.959964 * 5.3])
    assert b["model_form_shift"] == 0.0 and b["grid"] == [59.0, 60.0] and b["quadratic"] == [58.04, 61.96]


def test_report_edges_are_ones_where_the_pressure_moves():
    # The edge zoom showed "v2 opens" onto chamber A already at atmosphere: flat noise, nothing of
    # the delay.  Edges are now picked where the chamber's pressure moves, openings (tau_open) and
    # closings (tau_close).  Chamber A: v2 opens at 100 ms onto P0 (flat), v1 opens at 300 ms and
    # fills until v1 closes at 400 ms; chamber B flat throughout.
    from types import SimpleNamespace
    from identification.report import edge_times
    n = 700
    valves = np.zeros((n, 4), dtype=np.int8)
    valves[100:200, 1] = 1
    valves[300:400, 0] = 1
    pa = np.full(n, 1e5)
    pa[304:404] = 1e5 + 3e3 * np.arange(100)  # +3 kPa/ms after tau_open, until tau_close
    pa[404:] = pa[403]
    e = SimpleNamespace(valves=valves, Ts=1e-3, pa=pa, pb=np.full(n, 1e5), has_pressures=True)
    assert edge_times(e) == [(300, 0, True), (400, 0, False)]


def test_locked_flag_and_contradicting_metadata(tmp_path, capsys):
    from identification.fit import _load_logs
    from identification.problem import FitOptions
    P = load_plant("qi2019")
    bare = _bare_valve_log(tmp_path)
    exps, notices, how = _load_logs([str(bare)], P, True, FitOptions(), locked=[str(bare)])
    assert exps[0].locked and not notices and how[0]["locked"] == "--locked"
    assert exps[0].cutoff_hz == 0.0 and how[0]["cutoff_from"] == "none declared"
    # a free piston's log: never taken as clamped, and --locked on it is bad input
    cols, meta = make_openloop_log(truth(), 1.0, 7)
    meta.pop("locked", None)
    free = write_log(tmp_path / "free.csv", cols, meta={"pressure_cutoff_hz": "95"})
    assert clamp_evidence(Log.from_columns(cols), P) is None
    code, err = _bad(capsys, ["identify", "--plant", "qi2019", "--log", str(free), "--locked", str(free),
                              "--out", str(tmp_path / "x.toml")])
    assert code == 2 and "free.csv" in err and "moves by" in err and len(err.splitlines()) == 1
    # '# locked: true' on a log whose piston moves
    moving = write_log(tmp_path / "moving.csv", cols, meta={"locked": "true"})
    code, err = _bad(capsys, ["identify", "--plant", "qi2019", "--log", str(moving), "--out", str(tmp_path / "x.toml")])
    assert code == 2 and "moving.csv" in err and "locked: true" in err and len(err.splitlines()) == 1
    # --locked naming a file that is not a --log; '# locked: false' given as --locked
    code, err = _bad(capsys, ["identify", "--plant", "qi2019", "--log", str(bare), "--locked", "other.csv",
                              "--out", str(tmp_path / "x.toml")])
    assert code == 2 and "other.csv" in err and "not one of the --log" in err
    said_free = write_log(tmp_path / "said_free.csv", _valve_cols()[0], meta={"locked": "false"})
    code, err = _bad(capsys, ["identify", "--plant", "qi2019", "--log", str(said_free), "--locked", str(said_free),
                              "--out", str(tmp_path / "x.toml")])
    assert code == 2 and "locked: false" in err
    code, err = _bad(capsys, ["identify", "--plant", "qi2019", "--log", str(bare), "--pressure-cutoff", "-5",
                              "--out", str(tmp_path / "x.toml")])
    assert code == 2 and "--pressure-cutoff" in err
    # a piston resting against the chamber-A stop with the pressure pushing it there is not clamped
    n = 300
    at_stop = Log.from_columns({"t": np.arange(n) * 1e-3, "mode": np.full(n, 2), "y": np.zeros(n),
                                "pa": np.full(n, 1e5), "pb": np.full(n, 6e5)})
    assert clamp_evidence(at_stop, P) is None
    pushed_off = Log.from_columns({"t": np.arange(n) * 1e-3, "mode": np.full(n, 1), "y": np.zeros(n),
                                   "pa": np.full(n, 6e5), "pb": np.full(n, 1e5)})
    ev = clamp_evidence(pushed_off, P)
    assert ev is not None and ev["force_n"] == pytest.approx(5e5 * P.area_a) and ev["limit_n"] == pytest.approx(121.5)


# ---- priors -------------------------------------------------------------------------------------------
def test_priors_make_a_map_fit_and_provenance_names_the_held_keys(tmp_path):
    # For a quadratic objective a Gaussian prior on one key moves its estimate to the precision-
    # weighted mean of the data's estimate (curvature variance var_c) and the prior's mean: a prior
    # of sd = sqrt(var_c) centred 2 sd above the estimate lands 1 sd above it.  A prior far tighter
    # than the data holds its key (tau_close at a wrong 1.0 ms against the data's 1.3 ms).
    cols, meta = _valve_cols()
    log = Log.from_columns(cols, meta=meta, path="valve.csv")
    free = identify("qi2019", [log], "valve")
    # the report's figure of a clamped log has no (empty) position panel: pa, pb and their residuals
    from identification.report import fit_figure
    fig = fit_figure(free.experiments[0], free.replays[0], free.validation[0])
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert len(labels) == 4 and not any(lb.startswith("y") for lb in labels), labels
    sc = free.stderr_curv["c_fill"]
    mu = free.x["c_fill"] + 2 * sc
    one = identify("qi2019", [log], "valve", prior={"c_fill": (mu, sc)})
    assert one.success and one.provenance["held_by_prior"] == []
    assert abs(one.x["c_fill"] - (free.x["c_fill"] + sc)) < 0.15 * sc, (one.x["c_fill"], free.x["c_fill"], sc)
    res = identify("qi2019", [log], "valve", prior={"c_fill": (mu, 1e-3), "tau_close": (1.0e-3, 1e-7)})
    assert res.success, res.message
    assert abs(res.x["c_fill"] / free.x["c_fill"] - 1) < 0.01  # a vague prior: the data decide
    assert abs(res.x["tau_close"] - 1.0e-3) < 2e-7
    assert res.stderr["tau_close"] == pytest.approx(1e-7, rel=0.05)  # the prior's sd: the data add nothing
    prov = res.provenance
    assert prov["held_by_prior"] == ["tau_close"] and set(prov["prior"]) == {"c_fill", "tau_close"}
    out = tmp_path / "map.toml"
    out.write_text(res.to_toml())
    assert read_plant(out).provenance["held_by_prior"] == ["tau_close"]


def test_prior_bad_input(tmp_path, capsys):
    log = _bare_valve_log(tmp_path)
    plant = tmp_path / "p.toml"
    plant.write_text('model = "qi2019"\n[fit.prior]\nfs_pos = { mean = 60.0, sd = 5.0 }\n')
    code, err = _bad(capsys, ["identify", "--plant", str(plant), "--log", str(log), "--free", "valve",
                              "--out", str(tmp_path / "x.toml")])
    assert code == 2 and "fs_pos" in err and "not free" in err and len(err.splitlines()) == 1
    assert "p.toml" in err  # the file the prior came from
    for body, what in (("c_fill = { mean = 2e-6 }", "exactly one of"), ("c_fill = { mean = 2e-6, sd = -1.0 }", "> 0"),
                       ("c_fil = { mean = 2e-6, sd = 1e-7 }", "Did you mean 'c_fill'"),
                       ("c_fill = { mean = 2e-6, sdd = 1e-7 }", "unknown field 'sdd'")):
        plant.write_text(f'model = "qi2019"\n[fit.prior]\n{body}\n')
        code, err = _bad(capsys, ["identify", "--plant", str(plant), "--log", str(log), "--free", "valve",
                                  "--out", str(tmp_path / "x.toml")])
        assert code == 2 and what in err and len(err.splitlines()) == 1, err
    plant.write_text('model = "qi2019"\n[fit.prior]\nc_fill = { mean = 2e-6, rel_sd = 0.1 }\n')
    from identification.groups import read_fit_plant
    assert read_fit_plant(str(plant)).prior == {"c_fill": (2e-6, pytest.approx(2e-7))}
    code, err = _bad(capsys, ["identify", "--plant", "qi2019", "--log", str(log), "--free", "valve",
                              "--profile", "fs_pos", "--out", str(tmp_path / "x.toml")])
    assert code == 2 and "--profile" in err and "fs_pos" in err


# ---- experiment design ----------------------------------------------------------------------------------
def _earlier_modes(n, seed=5):
    """+y pulses, each followed by a -y pulse too short to break the piston away: the logs never
    show the piston moving in -y, so the -y friction is undetermined."""
    rng = np.random.default_rng(seed)
    modes = []
    while len(modes) < n:
        modes += [1] * int(rng.integers(15, 40)) + [3] * int(rng.integers(150, 300))
        modes += [2] * int(rng.integers(8, 14)) + [3] * int(rng.integers(150, 300))
    return np.array(modes[:n], dtype=np.int64)


def test_design_criteria_each_do_best_on_their_own_criterion(tmp_path, capsys):
    # The 8 friction keys of the shipped truth with 30 % standard errors, 2 s from mid-stroke, by
    # each criterion (pneumaopt design --criterion D|E|A): three different sequences, and each
    # scores best on its own criterion of the three (measured: log det 111.47 / 107.06 / 109.96;
    # smallest eigenvalue 346 / 517 / 390; trace of the inverse 2.97e-3 / 2.74e-3 / 2.67e-3 for
    # the D / E / A designs).  A criterion computed wrongly (E on the largest eigenvalue, A on the
    # trace of S instead of its inverse, a criterion ignored) would not give this ordering.
    T = truth()
    keys = ("fs_pos", "fc_pos", "cv_pos", "vs_pos") + NEG
    plant = tmp_path / "fitted.toml"
    plant.write_text(T.to_toml() + "\n[uncertainty]\n" + "".join(f"{k} = {0.3 * getattr(T, k)!r}\n" for k in keys))
    docs, modes = {}, {}
    for c in "DEA":
        code = main(["design", "--plant", str(plant), "--free", "friction", "--duration", "2", "--criterion", c,
                     "--out", str(tmp_path / f"{c}.csv"), "--json"])
        cap = capsys.readouterr()
        assert code == 0, cap.err
        docs[c] = json.loads(cap.out)
        modes[c] = read_log(tmp_path / f"{c}.csv", require=()).mode
        assert docs[c]["criterion"]["letter"] == c
    for a_, b_ in (("D", "E"), ("D", "A"), ("E", "A")):
        assert not np.array_equal(modes[a_], modes[b_]), (a_, b_)
    after = {c: docs[c]["criterion"]["after"] for c in "DEA"}
    assert after["D"]["log_det"] > max(after["E"]["log_det"], after["A"]["log_det"])
    assert after["E"]["lambda_min"] > max(after["D"]["lambda_min"], after["A"]["lambda_min"])
    assert after["A"]["trace_inv"] < min(after["D"]["trace_inv"], after["E"]["trace_inv"])
    # the criteria as reported are the ones of the predicted errors: tr S^-1 is the sum of the
    # squared relative errors after (the keys' relative units are their values here)
    rel = docs["A"]["rel_stderr_after"]
    assert sum(rel[k] ** 2 for k in keys) == pytest.approx(after["A"]["trace_inv"], rel=1e-6)
    assert docs["E"]["criterion"]["search"]["kept_power"] in (10.0, 3.0, 1.0)
    code, err = _bad(capsys, ["design", "--plant", str(plant), "--free", "friction", "--duration", "2",
                              "--criterion", "G", "--out", str(tmp_path / "g.csv")])
    assert code == 2 and "--criterion" in err and "'G'" in err and len(err.splitlines()) == 1


def test_a_design_that_runs_out_of_safe_blocks_ends_short(tmp_path, capsys):
    # From 25 mm (allowed: 20 mm from the stop) every candidate block fails the design's internal
    # 30 mm margin, so after one hold of closed valves nothing can change.  The design ends there,
    # says so and how to go on, instead of padding the 1 s asked with closed valves (as it did in
    # the benchmark: 2.5 s of pulses, then 7.5 s of holds, reported as a 10 s design).
    T = truth()
    plant = tmp_path / "fitted.toml"
    plant.write_text(T.to_toml() + "\n[uncertainty]\n" + "".join(f"{k} = inf\n" for k in NEG))
    code = main(["design", "--plant", str(plant), "--free", ",".join(NEG), "--duration", "1", "--y0", "0.025",
                 "--out", str(tmp_path / "d.csv"), "--json"])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    doc = json.loads(cap.out)
    assert doc["status"] == "short" and doc["requested_s"] == 1.0 and doc["duration_s"] < 0.2
    assert "only" in doc["message"] and "design again" in doc["message"] and "notice:" in cap.err
    assert read_log(tmp_path / "d.csv", require=()).n == round(doc["duration_s"] * 1000)


def test_a_design_rations_the_worst_cases_spread_and_fills_the_time_asked(tmp_path, capsys):
    # The 8 friction keys of the shipped truth with 50 % standard errors, 3 s from 0.2 m.  Open
    # loop the runs with the friction off by its errors part with every stroke; a search that spends
    # the room at once has no safe block left: this design used to end short at 1.42 s.  Rationing
    # the spread of the checked runs over the time asked fills the 3 s.  The safety statement is
    # checked here on the exact simulator with corners built independently of the design code: the
    # nominal plant, every key at less / more friction (travel further / less far), and +y friction
    # less with -y friction more and the reverse (drift up / down) -- fs, fc, cv shifted down for
    # less friction; vs up, since this truth has fs < fc on both branches (a wider Stribeck dip).
    T = truth()
    keys = ("fs_pos", "fc_pos", "cv_pos", "vs_pos") + NEG
    plant = tmp_path / "fitted.toml"
    plant.write_text(T.to_toml() + "\n[uncertainty]\n" + "".join(f"{k} = {0.5 * getattr(T, k)!r}\n" for k in keys))
    code = main(["design", "--plant", str(plant), "--free", "friction", "--duration", "3", "--y0", "0.2",
                 "--out", str(tmp_path / "d.csv"), "--json"])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    doc = json.loads(cap.out)
    assert doc["status"] == "ok" and doc["duration_s"] == pytest.approx(3.0) and "notice:" not in cap.err
    modes = read_log(tmp_path / "d.csv", require=()).mode
    assert modes.size == 3000 and {1, 2} <= set(np.unique(modes))

    def less(k, s):  # the key shifted by s standard errors toward less friction
        return getattr(T, k) * (1 + 0.5 * s * (1 if k.startswith("vs") else -1))
    corners = [{}]
    for s in (1, -1):
        corners.append({k: less(k, s) for k in keys})  # travel further / less far
        corners.append({k: less(k, s if k.endswith("_pos") else -s) for k in keys})  # drift up / down
    ys = [Simulator(T.replace(**c)).run(modes, y0=0.2).x[:, 0] for c in corners]
    assert min(y.min() for y in ys) >= 0.02 and max(y.max() for y in ys) <= T.stroke - 0.02
    assert np.ptp(ys[0]) > 0.05  # the nominal piston does move
    assert all(doc["rel_stderr_after"][k] < 0.5 for k in keys)
    m = doc["margins"]
    assert min(m["predicted_lower_m"], m["predicted_upper_m"], m["exact_lower_m"], m["exact_upper_m"]) >= 0.02


def test_design_determines_the_undetermined_keys(tmp_path, capsys):
    # The loop: a plant known but for the -y friction (the truth's other keys, the preset's -y
    # friction); a 2 s log that never moves the piston in -y (exact simulator, bench sensors);
    # identify --free fs_neg,fc_neg,cv_neg,vs_neg leaves them undetermined; pneumaopt design
    # proposes 2 s of modes; those run on the separately written check plant
    # (identification.altplant, its own integrator and sensor chain); the refit on both logs must
    # bring fs, fc within 10 % and cv, vs within 30 % of the truth.
    from identification import altplant as A
    T = truth()
    pre = load_plant("qi2019")
    plant = tmp_path / "plant.toml"
    plant.write_text(T.replace(**{k: getattr(pre, k) for k in NEG}).to_toml())
    modes = _earlier_modes(2000)
    r = Simulator(T, sensors=SensorModel.bench(5)).run(modes, y0=0.3)
    assert r.x[:, 1].min() > -1e-3  # never moves in -y
    cols = r.log_columns(include_true_velocity=False)
    cols["mode"] = modes
    early = write_log(tmp_path / "early.csv", cols, meta={"pressure_cutoff_hz": "95"})
    fitted = tmp_path / "fitted.toml"
    first = identify(str(plant), [early], ",".join(NEG))
    fitted.write_text(first.to_toml())
    assert set(first.unidentified) == set(NEG)
    # a design for keys that are not free in the fitted file is bad input
    code, err = _bad(capsys, ["design", "--plant", str(fitted), "--free", "friction", "--duration", "2",
                              "--out", str(tmp_path / "d.csv")])
    assert code == 2 and "fs_pos" in err and "not free" in err and len(err.splitlines()) == 1
    code = main(["design", "--plant", str(fitted), "--free", ",".join(NEG), "--duration", "2", "--out",
                 str(tmp_path / "design.csv"), "--json"])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    doc = json.loads(cap.out)
    from pneumaopt.logs import read_log
    cmds = read_log(tmp_path / "design.csv", require=())
    assert cmds.n == 2000 and set(np.unique(cmds.mode)) <= {1, 2, 3} and np.allclose(np.diff(cmds.t), 1e-3)
    # predicted at the undetermined fit's values (fs_neg 112 N, fc_neg 169 N, vs_neg 2.1 m/s: a flat
    # valley's point): every key gets a finite error, fs_neg and cv_neg a small one; fc_neg and vs_neg
    # stay collinear in that model (measured 0.01 %, 0.9 %, 716 %, 1079 %) though the refit below
    # determines them -- the prediction is only as good as the model it is made with
    assert all(doc["stderr_before"][k] is None for k in NEG)
    assert all(doc["stderr_after"][k] is not None and np.isfinite(doc["stderr_after"][k]) for k in NEG)
    assert doc["rel_stderr_after"]["fs_neg"] < 0.05 and doc["rel_stderr_after"]["cv_neg"] < 0.05
    m = doc["margins"]
    assert min(m["predicted_lower_m"], m["predicted_upper_m"], m["exact_lower_m"], m["exact_upper_m"]) >= 0.02
    run = A.AltPlant(T).run(cmds.mode, y0=doc["y0"])
    assert 0.02 <= run.y.min() and run.y.max() <= T.stroke - 0.02  # the check plant stays clear too
    second = Log.from_columns(run.sample(A.SensorChain("analog1", 95.0, seed=3)), meta={"pressure_cutoff_hz": "95"},
                              path="designed.csv")
    refit = identify(str(plant), [early, second], ",".join(NEG))
    assert refit.success, refit.message
    for k, tol in (("fs_neg", 0.10), ("fc_neg", 0.10), ("cv_neg", 0.30), ("vs_neg", 0.30)):
        assert abs(refit.x[k] / getattr(T, k) - 1) < tol, (k, refit.x[k], getattr(T, k))
    # the report's friction curve: the -y band from the refit's covariance, the +y branch held (no band)
    from identification.report import friction_band, write_report
    v = np.linspace(-0.5, -0.05, 10)
    F, s = friction_band(refit, v, -1)
    assert np.all(s > 0) and np.all(np.isfinite(F)) and np.all(F < 0)
    assert np.all(friction_band(refit, -v, 1)[1] == 0.0)
    names = {p.split("/")[-1] for p in write_report(refit, tmp_path / "rep")}
    assert {"friction.png", "fit_early.png", "fit_designed.png", "edges_designed.png"} <= names
