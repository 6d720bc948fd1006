"""The journal: torn last lines are repaired, finished points are served on resume, a changed
problem in the same folder is refused."""
from __future__ import annotations

import json

import pytest

from pneumaopt.errors import ConfigError, DataError
from tuning import parse_job, tune
from tuning.journal import Journal

from test_tuning_helpers import BAD_JOB, bad_blackbox, journal_records


def _job(backend="nomad", evaluations=24):
    return parse_job(BAD_JOB.format(backend=backend, evaluations=evaluations).replace("start = 0.7", "start = 0.5"))


def test_torn_last_line_is_repaired_and_the_job_continues(tmp_path):
    job = _job()
    ref = tune(job, tmp_path / "ref", evaluator=bad_blackbox, progress=False, plot=False)
    out = tmp_path / "torn"
    partial = _job(evaluations=10)
    tune(partial, out, evaluator=bad_blackbox, progress=False, plot=False)
    path = out / "journal.jsonl"
    lines = path.read_bytes().splitlines(keepends=True)
    assert len(lines) == 10
    path.write_bytes(b"".join(lines[:7]) + lines[7][: len(lines[7]) // 2])     # a write cut by a kill
    j = Journal(path)
    assert "torn" in j.repaired and len(j) == 7
    j.close()
    assert path.read_bytes() == b"".join(lines[:7])
    path.write_bytes(b"".join(lines[:7]) + lines[7][:-1])                      # complete JSON, no newline
    res = tune(job, out, evaluator=bad_blackbox, progress=False, plot=False)
    assert res.repaired and res.served == 7 and res.evaluated == ref.evaluations - 7
    assert journal_records(out / "journal.jsonl") == journal_records(tmp_path / "ref" / "journal.jsonl")
    assert res.best["x"] == ref.best["x"]


def test_damage_before_the_last_line_is_an_error(tmp_path):
    path = tmp_path / "journal.jsonl"
    path.write_text('{"index": 0, "key": "a"}\nnot json\n{"index": 1, "key": "b"}\n')
    with pytest.raises(DataError, match="line 2"):
        Journal(path)


def test_resume_serves_finished_points_and_repeats_none(tmp_path):
    calls = tmp_path / "calls.txt"
    out = tmp_path / "out"
    first = tune(_job(evaluations=12), out, evaluator=bad_blackbox, progress=False, plot=False)
    assert first.evaluated == 12
    again = tune(_job(evaluations=12), out, evaluator=bad_blackbox, progress=False, plot=False)
    assert again.evaluated == 0 and again.served == 12             # nothing run twice
    more = tune(_job(evaluations=20), out, evaluator=bad_blackbox, progress=False, plot=False)
    assert more.evaluated == 8 and more.served == 12               # a larger budget continues the search
    fresh = tune(_job(evaluations=20), tmp_path / "fresh", evaluator=bad_blackbox, progress=False, plot=False)
    assert journal_records(out / "journal.jsonl") == journal_records(tmp_path / "fresh" / "journal.jsonl")
    assert not calls.exists()


def test_changed_problem_in_same_folder_is_refused(tmp_path):
    out = tmp_path / "out"
    tune(_job(evaluations=4), out, evaluator=bad_blackbox, progress=False, plot=False)
    other = parse_job(BAD_JOB.format(backend="random", evaluations=4))
    with pytest.raises(ConfigError, match="different tuning job"):
        tune(other, out, evaluator=bad_blackbox, progress=False, plot=False)
