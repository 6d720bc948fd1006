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
    # the statistical errors alone miss the truth: the fit model's bias on such motion (measured,
    # the uncorrected estimate: fs_pos +0.15 % with a statistical error of 0.15 %, fc_pos -2.7 % with
    # 0.27 %, cv_pos +30 % with 2.8 %, vs_pos -3.9 % with 1.9 %) ...
    raw = form["uncorrected"]
    assert max(abs(raw[k] - getattr(T, k)) / res.stderr_stat[k] for k in POS) > 4.0
    # ... the corrected estimate with the model-form term covers it, or the key is named (measured:
    # fs_pos +0.17 % with 0.15 %, fc_pos -1.1 % with 1.7 %, vs_pos -2.1 % with 2.7 %, cv_pos +6.8 %
    # with 24 % and named)
    for k in POS:
        t = getattr(T, k)
        assert abs(res.x[k] - t) <= 3.0 * res.stderr[k] or _named(res, k), \
            (k, res.x[k], t, res.stderr[k], res.stderr_stat[k], form["bias"][k])
    for k in FRICTION:
        assert res.stderr[k] == pytest.approx(np.hypot(res.stderr_stat[k], form["bias"][k]), rel=1e-12)
        assert res.x[k] == pytest.approx(raw[k] - form["bias"][k], rel=1e-9)  # (inside its bounds here)
    # the correction goes towards the truth where the bias is large (+y viscous and Stribeck keys)
    big = [k for k in POS if abs(form["bias"][k]) > 3.0 * res.stderr_stat[k]]
    assert big
    err_raw = sum(abs(raw[k] / getattr(T, k) - 1.0) for k in big)
    err_new = sum(abs(res.x[k] / getattr(T, k) - 1.0) for k in big)
    assert err_new < 0.7 * err_raw, (big, err_raw, err_new)  # measured 0.24 (fc_pos, cv_pos)


def test_the_fitted_file_carries_the_model_form_term(fit, tmp_path):
    T, res = fit
    out = tmp_path / "fitted.toml"
    out.write_text(res.to_toml())
    pf = read_plant(out)
    for k in FRICTION:
        assert pf.uncertainty[k] == pytest.approx(res.stderr[k], rel=1e-12)
    mf = pf.provenance["model_form"]
    assert mf["applied"] is True and set(mf["corrected"]) == set(res.free)
    for k in FRICTION:
        assert mf["stderr_model"][k] == pytest.approx(abs(res.model_form["bias"][k]), rel=1e-12)
        assert mf["stderr_statistical"][k] == pytest.approx(res.stderr_stat[k], rel=1e-12)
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
