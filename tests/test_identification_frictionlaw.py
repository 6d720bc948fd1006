"""The uncertainty due to the friction law's form (identification.frictionlaw) on logs of a plant
whose friction law is not the fit model's: the check plant (identification.altplant) with a
Stribeck exponent of 1.5 instead of the paper's 2."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from identification import FitOptions, identify
from identification import altplant as A
from identification import frictionlaw
from identification.shooting import StribeckLaw
from pneumaopt.errors import ModelError
from pneumaopt.models import get_model

NEG = ("fs_neg", "fc_neg", "cv_neg", "vs_neg")
FRICTION = ("fs_pos", "fc_pos", "cv_pos", "vs_pos") + NEG


def _named(res, k):
    return k in res.unidentified or any(k in c["keys"] for c in res.undetermined_combinations)


def test_the_family_law_is_the_check_plants_law():
    # the fit model's friction with another exponent against the check plant's separately written
    # NumPy law with that exponent (same formula, other code: rounding only)
    T = A.truth()
    P = {k: float(getattr(T, k)) for k in T.keys()}
    v = ca.SX.sym("v")
    p = get_model("qi2019")
    for d in (1.5, 2.25):
        law = StribeckLaw(p, (d, d))
        plant = A.AltPlant(T, A.Departures(stribeck_exponent=d))
        for side in (1, -1):
            f = ca.Function("f", [v], [law.friction_moving(v, side, P)])
            for speed in (0.01, 0.2, 0.42, 0.9):
                assert float(f(side * speed)) == pytest.approx(plant._branch(side * speed, side), rel=1e-12, abs=1e-12)
    # the paper's exponent is the model's own law
    f2 = ca.Function("f", [v], [StribeckLaw(p, (2.0, 2.0)).friction_moving(v, -1, P) - p.friction_moving(v, -1, P)])
    assert abs(float(f2(-0.3))) < 1e-12
    with pytest.raises(ModelError):
        StribeckLaw(get_model("lin2021"), (1.5, 1.5))
    with pytest.raises(ModelError):
        StribeckLaw(p, (1.0, 2.0))


@pytest.fixture(scope="module")
def fit():
    # the 8 friction keys (the valve keys known) from the check plant's 8 s free-piston run of random
    # 5-120 ms mode blocks, most reversals without a rest, through the declared 95 Hz filter, 800 Pa
    # noise and a 0.01 mm encoder, with a Stribeck exponent of 1.5
    T = A.truth()
    free = A.check_logs("declared", valve_s=0.5, free_s=8.0, departures=A.Departures(stribeck_exponent=1.5))[1]
    return T, identify(T, [free], "friction")


def test_the_truth_lies_within_three_reported_errors_or_the_key_is_named(fit):
    T, res = fit
    assert res.success, res.message
    law = res.friction_law
    assert law["applied"] and set(law["stderr_law"]) == set(FRICTION)
    form = res.model_form
    # without the friction-law term (statistical and model-form errors only) the -y friction misses
    # the truth by far (measured: vs_neg -29 % with 3.2 %, fs_neg -0.9 % with 0.31 %, neither named)
    before = {k: np.hypot(res.stderr_stat[k], form["bias"][k]) for k in FRICTION}
    assert max(abs(res.x[k] - getattr(T, k)) / before[k] for k in NEG) > 5.0
    # with it, every friction key is within 3 reported errors of the truth, or named undetermined
    # (measured: fs_neg -0.9 % with 1.2 %, vs_neg -29 % with 21 %, named)
    for k in FRICTION:
        t = getattr(T, k)
        assert abs(res.x[k] - t) <= 3.0 * res.stderr[k] or _named(res, k), \
            (k, res.x[k], t, res.stderr[k], before[k], law["stderr_law"][k])
        assert res.stderr[k] == pytest.approx(np.sqrt(before[k] ** 2 + law["stderr_law"][k] ** 2), rel=1e-12)
    # the estimate is not moved by the step (the file's plant has the paper's law)
    assert res.x == pytest.approx({k: form["uncorrected"][k] - form["bias"][k] if k in form["corrected"]
                                   else form["uncorrected"][k] for k in FRICTION}, rel=1e-9)
    # not everything is undetermined: the static friction of both directions is determined
    assert not _named(res, "fs_pos") and not _named(res, "fs_neg")


def test_what_is_determined_is_said(fit):
    T, res = fit
    law = res.friction_law
    # the law's form moves the -y Coulomb, viscous and Stribeck keys along the valley in which F(v)
    # hardly changes: the keys are named, the band F(v) over the logs' speeds stays narrow
    band = {b["direction"]: b for b in res.friction_bands}["-y"]
    assert band["force_stderr_law_n"] < 2.0, band  # measured 0.22 N
    by_law = [k for k in NEG if _named(res, k)
              and law["stderr_law"][k] > max(res.stderr_stat[k], abs(res.model_form["bias"][k]))]
    assert {"fc_neg", "vs_neg"} <= set(by_law), by_law  # measured: fc_neg, cv_neg, vs_neg
    text = " ".join(res.warnings)
    assert "only the friction F(v) on -0." in text
    # the truth's F(v) (with its own exponent) lies within the band's errors over those speeds
    lo, hi = band["speeds_m_s"]
    v = np.linspace(lo, hi, 9)
    from identification.identifiability import friction_force
    P = {k: float(getattr(res.params, k)) for k in res.params.keys()}
    Pt = {k: float(getattr(T, k)) for k in T.keys()}
    miss = np.abs(friction_force(P, v, "-y") - friction_force(Pt, v, "-y", 1.5))
    assert miss.max() <= 3.0 * band["force_stderr_n"], (miss, band)
    # the record in the fitted file
    doc = res.to_dict()
    assert doc["friction_law"]["applied"] and doc["friction_law"]["exponents"] == list(frictionlaw.FAMILY)


def test_the_step_can_be_skipped():
    T = A.truth()
    free = A.check_logs("declared", valve_s=0.5, free_s=0.5, seed=37)[1]
    from identification.experiments import experiment_from_log
    e = experiment_from_log(free, stroke=T.stroke)
    assert frictionlaw.applies("qi2019", ("vs_neg",), [e])
    assert not frictionlaw.applies("qi2019", ("fs_pos", "fc_pos"), [e])  # no Stribeck velocity free
    assert not frictionlaw.applies("lin2021", ("damping",), [e])
    assert FitOptions().friction_law and not FitOptions(friction_law=False).friction_law
