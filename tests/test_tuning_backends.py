"""One job contract over every backend: an objective that fails, returns NaN or hangs on part of
the domain still gives a finite, feasible best point; failures are recorded, never NaN."""
from __future__ import annotations

import json
import math

import pytest

from tuning import BACKENDS, parse_job, tune

from test_tuning_helpers import BAD_JOB, bad_blackbox


@pytest.mark.parametrize("backend", BACKENDS)
def test_failing_objective_gives_finite_feasible_best(tmp_path, backend):
    job = parse_job(BAD_JOB.format(backend=backend, evaluations=40))
    res = tune(job, tmp_path / "out", evaluator=bad_blackbox, progress=False, plot=False)
    assert res.success, res.message
    assert math.isfinite(res.objective) and res.objective < 1.5
    assert res.constraints["max(sps) <= 15"] <= 15.0
    lines = (tmp_path / "out" / "journal.jsonl").read_text().splitlines()
    recs = [json.loads(line) for line in lines]                       # strict JSON: no NaN anywhere
    assert len(recs) == res.evaluations <= 40
    assert sorted(r["index"] for r in recs) == list(range(len(recs)))
    assert len({r["key"] for r in recs}) == len(recs)                 # no point evaluated twice
    for r in recs:
        assert r["status"] in ("ok", "failed")
        if r["status"] == "failed":
            assert r["reason"] and r["objective"] is None and not r["feasible"]
        else:
            assert math.isfinite(r["objective"])
    reasons = " ".join(r["reason"] for r in recs)
    assert res.failed >= 1 and ("RuntimeError" in reasons or "not finite" in reasons or "timeout" in reasons)


def test_hang_is_timed_out_in_worker_processes(tmp_path):
    """A hanging task has its worker process killed and replaced; the job goes on."""
    job = parse_job(BAD_JOB.format(backend="random", evaluations=12))
    res = tune(job, tmp_path / "out", workers=2, evaluator=bad_blackbox, progress=False, plot=False)
    recs = [json.loads(line) for line in (tmp_path / "out" / "journal.jsonl").read_text().splitlines()]
    hung = [r for r in recs if "timeout" in r["reason"]]
    assert hung, "the seeded sample holds points with xi > 0.85"
    assert all(r["x"]["xi"] > 0.85 for r in hung)
    assert res.success and len(recs) == 12


def test_nomad_integer_variables_stay_integer(tmp_path, capfd):
    text = """[plant]\npreset = "qi2019"\n[controller]\nname = "dvmpc1"\n[[free]]\nname = "n_p"\nlow = 1\nhigh = 40\nstart = 20\n
[backend]\nname = "nomad"\nseed = 0\n[budget]\nevaluations = 15\n"""
    res = tune(parse_job(text), tmp_path / "out", evaluator="test_tuning_helpers:bad_blackbox_np", progress=False, plot=False)
    recs = [json.loads(line) for line in (tmp_path / "out" / "journal.jsonl").read_text().splitlines()]
    assert all(isinstance(r["x"]["n_p"], int) for r in recs)
    assert res.best["x"]["n_p"] == 7
    assert capfd.readouterr().out == ""          # NOMAD's notices stay off stdout (it belongs to --json)
