"""The fit model's own bias (identification.modelform) on logs of a plant that is not the fit model:
the check plant (identification.altplant) with a documented departure, a reversal-heavy free-piston
run."""
from __future__ import annotations

import numpy as np
import pytest

from identification import FitOptions, identify
from identification import altplant as A
from identification import modelform
from pneumaopt.params import read_plant

FRICTION = ("fs_pos", "fs_neg", "fc_pos", "fc_neg", "cv_pos", "cv_neg", "vs_pos", "vs_neg")
#: the keys the fit model's approximations bias on such motion (the exact simulator's logs show it)
POS = ("fs_pos", "fc_pos", "cv_pos", "vs_pos")
#: the departure: a Stribeck exponent of 1.8 instead of the fit model's 2.  (The model-form step
#: estimates the fit model's bias against the exact law; a plant whose friction law is another one
#: biases the fit in ways it cannot see: at an exponent of 1.5 fs_pos came out 1.2 % high with an
#: error of 0.2 %, and the -y keys of 4 s logs 7-20 % off at 2-8 of their errors even at 1.8, which
#: is why they are not asserted here; bench/bench_identification.py --check-data measures both.)
DEPARTURE = A.Departures(stribeck_exponent=1.8)


def _named(res, k):
    return k in res.unidentified or any(k in c["keys"] for c in res.undetermined_combinations)


@pytest.fixture(scope="module")
def fit():
    # the 8 friction keys (the valve keys known) from the check data's 12 s free-piston run of random
    # 5-120 ms mode blocks, most reversals without a rest, through the declared 95 Hz filter, 800 Pa
    # noise and a 0.01 mm encoder (a shorter run leaves the +y friction undetermined anyway: with 4
    # or 8 s the fit without the step names the biased keys too)
    T = A.truth()
    free = A.check_logs("declared", valve_s=0.5, free_s=12.0, departures=DEPARTURE)[1]
    # (without the friction-law step, whose term test_identification_frictionlaw checks)
    return T, identify(T, [free], "friction", options=FitOptions(friction_law=False))


def test_the_truth_lies_within_three_reported_errors_or_the_key_is_named(fit):
    T, res = fit
    assert res.success, res.message
    form = res.model_form
    assert form["applied"] and set(form["bias"]) >= set(FRICTION)
    raw = form["uncorrected"]
    # the fit model's flow-law blends span the RK4 sub-steps' pressure change (FitOptions.
    # flow_rate_blend): the uncorrected +y keys come within 3 statistical errors (measured: fs_pos
    # +0.62 % with 0.30 %, fc_pos -0.63 % with 0.64 %, cv_pos +7.2 % with 6.3 %, vs_pos +2.2 % with
    # 3.4 %; with the fixed band cv_pos was +30 % with 2.8 %, 10 errors away: that +y bias was the
    # integrator's, stepping unstably across the choke jump)
    assert max(abs(raw[k] - getattr(T, k)) / res.stderr_stat[k] for k in POS) < 3.0
    # the bias along the -y valley (fc_neg, cv_neg correlated -0.999) is cv_neg -87 %, more than half
    # its value: cv_neg is not corrected, and the others get the shift the data prefer with it held
    # (fc_neg's about nothing beside its bias of +12.7 %; corrected alone, it made the exact-simulator
    # replay miss the log by 10 % and the whole correction was refused)
    assert set(form["corrected"]) == set(FRICTION) - {"cv_neg"}, form["corrected"]
    assert abs(form["correction"]["fc_neg"]) < 0.1 * abs(form["bias"]["fc_neg"])  # measured 0.08 / 12.7 %
    for k in FRICTION:
        assert res.stderr[k] == pytest.approx(np.hypot(res.stderr_stat[k], form["bias"][k]), rel=1e-12)
        assert res.x[k] == pytest.approx(raw[k] + form["correction"][k], rel=1e-9)  # (inside its bounds here)
    assert form["correction"]["cv_neg"] == 0.0
    # the corrected parameters explain the log (exact-simulator replay; measured y 0.11 %, 0.19 %
    # uncorrected) and the truth lies within three reported errors of them (measured z 0.61,
    # -0.59, 0.20, -0.36) or the key is named
    assert res.validation[0]["nrmse"]["y"] < 0.005
    for k in POS:
        t = getattr(T, k)
        assert abs(res.x[k] - t) <= 3.0 * res.stderr[k] or _named(res, k), \
            (k, res.x[k], t, res.stderr[k], res.stderr_stat[k], form["bias"][k])
    # ... and the correction goes towards the truth on the +y keys (measured: the relative errors'
    # sum 10.6 % -> 5.4 %)
    err_raw = sum(abs(raw[k] / getattr(T, k) - 1.0) for k in POS)
    err_new = sum(abs(res.x[k] / getattr(T, k) - 1.0) for k in POS)
    assert err_new < 0.7 * err_raw, (err_raw, err_new)


def test_the_fitted_file_carries_the_model_form_term(fit, tmp_path):
    T, res = fit
    out = tmp_path / "fitted.toml"
    out.write_text(res.to_toml())
    pf = read_plant(out)
    for k in FRICTION:
        assert pf.uncertainty[k] == pytest.approx(res.stderr[k], rel=1e-12)
    mf = pf.provenance["model_form"]
    assert mf["applied"] is True and set(mf["corrected"]) == set(res.model_form["corrected"])
    for k in FRICTION:
        assert mf["stderr_model"][k] == pytest.approx(abs(res.model_form["bias"][k]), rel=1e-12)
        assert mf["stderr_statistical"][k] == pytest.approx(res.stderr_stat[k], rel=1e-12)
        assert mf["correction"][k] == pytest.approx(res.x[k] - mf["uncorrected"][k], rel=1e-9, abs=1e-12)
    assert "model-form" in pf.provenance["method"] and "model-form" in res.format()
    doc = res.to_dict()
    assert doc["model_form"]["applied"] and set(doc["stderr_stat"]) == set(res.free)


def test_where_the_step_applies():
    T = A.truth()
    runs = A.check_logs("declared", valve_s=0.5, free_s=0.5, seed=33)
    from identification.experiments import experiment_from_log
    locked, free = (experiment_from_log(x, stroke=T.stroke) for x in runs)
    assert modelform.applies(("fs_pos", "c_fill"), [locked, free])
    assert not modelform.applies(("fs_pos",), [locked])  # no free piston
    assert not modelform.applies(("c_fill", "tau_open", "mass"), [locked, free])  # no stick-slip key
    assert not modelform.applies(("damping",), [free])  # lin2021's viscous law has no branches
    assert FitOptions().model_form and not FitOptions(model_form=False).model_form


def test_the_command_line_can_skip_the_step(tmp_path, capsys):
    # identify --no-model-form --no-friction-law: the fit's errors are statistical only, and the JSON
    # says the steps were not made (a 1.5 s free-piston run of the check plant, friction free, the valve keys known)
    import json
    from pneumaopt.cli import main
    from pneumaopt.logs import write_log
    T = A.truth()
    plant = tmp_path / "plant.toml"
    plant.write_text(T.to_toml())
    free = A.check_logs("declared", valve_s=0.5, free_s=1.5, seed=37)[1]
    log = write_log(tmp_path / "free.csv", free.to_columns(), meta=dict(free.meta))
    code = main(["identify", "--plant", str(plant), "--log", str(log), "--free", "friction", "--no-model-form",
                 "--no-friction-law", "--out", str(tmp_path / "fit.toml"), "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert code in (0, 1) and doc["model_form"] == {"applied": False} and doc["friction_law"] == {"applied": False}
    assert doc["stderr"] == doc["stderr_stat"]
    assert "model_form" in read_plant(tmp_path / "fit.toml").provenance
