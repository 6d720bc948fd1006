"""Job files: validation with clear errors (exit status 2), the shipped jobs, the coordinates."""
from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given, settings, strategies as st

from pneumaopt.cli import main
from pneumaopt.errors import ConfigError
from tuning import load_job, parse_job
from tuning.job import Free

from test_tuning_helpers import SMC3_JOB

DATA = Path(__file__).resolve().parent.parent / "data"
GOOD = SMC3_JOB.format(scenario="step30", backend="nomad", seed=0, evaluations=10)


def test_good_job_defaults():
    job = parse_job(GOOD)
    assert job.names == ("omega", "xi", "epsilon")
    assert job.free[0].start == 86.9 and job.free[2].log          # start: the default setting
    assert [c.label for c in job.constraints] == ["max(sps) <= 15"]  # §9 default
    assert job.objective == "itae" and job.aggregate == "mean"


def test_integer_type_follows_the_setting():
    text = """[plant]\npreset = "qi2019"\n[controller]\nname = "dvmpc2"\n[[free]]\nname = "n_delta"\nlow = 8\nhigh = 40\n
[[free]]\nname = "lambda1"\nlow = 0.001\nhigh = 0.1\nlog = true\n"""
    job = parse_job(text)
    assert job.free[0].integer and not job.free[1].integer
    assert job.free[0].from_unit(0.51) == float(round(8 + 0.51 * 32))


@pytest.mark.parametrize("edit, message", [
    (("[budget]", "[budgett]"), "Did you mean 'budget'"),
    (("evaluations = 10", "evaluation = 10"), "Did you mean 'evaluations'"),
    (("low = 20.0", "low = 400.0"), "low <= high must hold"),
    (("name = \"omega\"", "name = \"omegaa\""), "not a setting of controller 'smc3'. Did you mean 'omega'"),
    (("name = \"nomad\"", "name = \"nomadd\""), "unknown backend 'nomadd'"),
    (("[budget]", "[objective]\nmetric = \"itea\"\n[budget]"), "unknown metric 'itea'"),
    (("[budget]", "[[constraint]]\nmetric = \"spss\"\nmax = 15.0\n[budget]"), "unknown metric 'spss'"),
    (("log = true", "log = true\ntype = \"integer\""), "setting 'epsilon' of 'smc3' is real"),
    (("name = \"step30\"", "name = \"multistepp\""), "unknown scenario"),
])
def test_bad_job_files_exit_2(tmp_path, capsys, edit, message):
    text = GOOD.replace(*edit, 1)
    assert text != GOOD
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        load_job(path)
    assert main(["tune", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message.split(".")[0] in err and str(path) in err
    assert not (tmp_path / "o").exists()


def test_integer_bounds_must_be_whole():
    text = """[plant]\npreset = "qi2019"\n[controller]\nname = "dvmpc1"\n[[free]]\nname = "n_p"\nlow = 10.5\nhigh = 80\n"""
    with pytest.raises(ConfigError, match="whole number"):
        parse_job(text)


def test_missing_job_file_exit_2(tmp_path):
    assert main(["tune", str(tmp_path / "nope.toml")]) == 2


@pytest.mark.parametrize("name", ["smc3", "dvmpc1", "dvmpc2", "smc-ds", "pid-pwm"])
def test_shipped_jobs_parse(name):
    job = load_job(DATA / f"job_{name}.toml")
    assert job.controller == name and job.free and job.evaluations <= 400


@settings(max_examples=200, deadline=None)
@given(low=st.floats(1e-6, 1e3), span=st.floats(1e-3, 1e3), u=st.floats(0.0, 1.0), log=st.booleans())
def test_unit_coordinates_round_trip(low, span, u, log):
    f = Free("x", low, low + span, low, log=log)
    x = f.from_unit(u)
    assert f.low <= x <= f.high
    assert math.isclose(f.to_unit(x), u, abs_tol=1e-9)   # exp/log round trip in double precision
