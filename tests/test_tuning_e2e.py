"""End to end on the real closed-loop simulation: a small SMC3 job improves on its start, its
export re-simulates to the recorded metrics exactly, serial / local-parallel / Dask runs give the
same journal, and a job killed with SIGKILL resumes to the uninterrupted result."""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pneumaopt.cli import main
from pneumaopt.controllers.base import load_controller
from tuning import load_job, tune

from test_tuning_helpers import journal_records, smc3_job

ROOT = Path(__file__).resolve().parent.parent


def test_smc3_job_improves_and_export_reproduces(tmp_path, capsys):
    # multistep: the paper's start point (omega 86.9, xi 1.77, eps 0.52 mm) switches 16.5 1/s here,
    # infeasible for SPS <= 15; the job must find a feasible point with a lower ITAE
    path = smc3_job(tmp_path, scenario="multistep", backend="nomad", seed=0, evaluations=16)
    out = tmp_path / "out"
    assert main(["tune", str(path), "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    start, best = summary["start"], summary["best"]
    assert start["status"] == "ok" and start["x"] == {"omega": 86.9, "xi": 1.77, "epsilon": 5.2e-4}
    assert best["objective"] < start["objective"]
    assert best["constraints"]["max(sps) <= 15"] <= 15.0
    for name in ("journal.jsonl", "history.csv", "convergence.png", "tuned.toml", "summary.json"):
        assert (out / name).is_file()
    config = load_controller(out / "tuned.toml")
    assert config.name == "smc3" and config.provenance["job_sha256"] == load_job(path).text_hash
    assert config.provenance["evaluations"] == 16 and config.provenance["backend"] == "nomad"
    # the export runs as is and gives the recorded metrics exactly (deterministic simulation)
    assert main(["simulate", "--plant", "qi2019", "--controller", str(out / "tuned.toml"),
                 "--scenario", "multistep", "--json"]) == 0
    sim = json.loads(capsys.readouterr().out)
    assert sim["metrics"] == best["metrics"]["multistep"]
    assert sim["metrics"]["sps"] <= 15.0


def _strip(recs):
    return [{k: v for k, v in r.items() if k not in ("wall_s", "worker")} for r in recs]


def test_serial_parallel_and_dask_give_the_same_journal(tmp_path):
    distributed = pytest.importorskip("distributed")
    path = smc3_job(tmp_path, scenario="step30", backend="nomad", seed=2, evaluations=10)
    job = load_job(path)
    serial = tune(job, tmp_path / "serial", progress=False, plot=False)
    parallel = tune(job, tmp_path / "parallel", workers=2, progress=False, plot=False)
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=None) as cluster:
        dask = tune(job, tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False, plot=False)
    a, b, c = (journal_records(tmp_path / d / "journal.jsonl") for d in ("serial", "parallel", "dask"))
    assert len(a) == 10 and a == b == c
    assert serial.best["x"] == parallel.best["x"] == dask.best["x"]
    workers = {w for r in journal_records(tmp_path / "parallel" / "journal.jsonl", drop=()) for w in r["worker"]}
    assert str(os.getpid()) not in " ".join(workers)       # ran in the worker processes


def test_sigkill_at_a_random_evaluation_then_resume(tmp_path):
    path = smc3_job(tmp_path, scenario="step30", backend="nomad", seed=4, evaluations=14)
    ref = tmp_path / "ref"
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    cmd = [sys.executable, "-m", "pneumaopt.cli", "tune", str(path), "--json"]
    done = subprocess.run(cmd + ["--out", str(ref)], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    kill_at = random.Random(os.getpid()).randint(1, 12)       # a random evaluation
    out = tmp_path / "killed"
    proc = subprocess.Popen(cmd + ["--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    journal = out / "journal.jsonl"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if journal.exists() and journal.read_bytes().count(b"\n") >= kill_at:
            break
        time.sleep(0.01)
    assert proc.poll() is None, "the job finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(30)
    proc.stdout.close()
    proc.stderr.close()
    before = journal.read_bytes().count(b"\n")
    assert kill_at <= before < 14
    again = subprocess.run(cmd + ["--out", str(out)], capture_output=True, text=True, env=env, timeout=300)
    assert again.returncode == 0, again.stderr
    summary = json.loads(again.stdout)
    assert summary["served"] == before and summary["evaluated"] == 14 - before
    recs = journal_records(journal, drop=())
    assert sorted(r["index"] for r in recs) == list(range(14))      # each finished evaluation once
    assert len({r["key"] for r in recs}) == 14
    assert _strip(recs) == _strip(journal_records(ref / "journal.jsonl", drop=()))
    assert summary["best"] == json.loads(done.stdout)["best"]


@pytest.mark.parametrize("backend", ["random", "nomad"])
def test_sigterm_stops_cleanly_and_resumes(tmp_path, backend):
    path = smc3_job(tmp_path, scenario="step30", backend=backend, seed=5, evaluations=10)
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    cmd = [sys.executable, "-m", "pneumaopt.cli", "tune", str(path), "--out", str(tmp_path / "out"), "--json"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    journal = tmp_path / "out" / "journal.jsonl"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if journal.exists() and journal.read_bytes().count(b"\n") >= 3:
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "interrupted" in err.decode()
    assert not (tmp_path / "out" / "tuned.toml").exists()    # never a config from an interrupted search
    data = journal.read_bytes()
    assert data.endswith(b"\n")                              # no torn line after a SIGTERM
    n = data.count(b"\n")
    again = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert again.returncode == 0, again.stderr
    summary = json.loads(again.stdout)
    assert summary["served"] == n and summary["evaluations"] == 10
