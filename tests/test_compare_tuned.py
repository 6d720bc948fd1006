"""``pneumaopt compare --tuned`` end to end on a small budget, and its bad requests."""
from __future__ import annotations

import json

import pytest

from pneumaopt.cli import main as run
from pneumaopt.controllers.base import load_controller
from tuning.compare import JOBS, SPACES, job_text
from tuning.job import parse_job


def test_every_tuned_controller_has_a_valid_job():
    for table, spec in JOBS.items():
        for label in spec["controllers"]:
            job = parse_job(job_text(table, label, budget=5, backend="random"), where=label)
            assert job.names == tuple(f[0] for f in SPACES[label]) and job.evaluations == 5
            assert job.constraints[0].metric == spec["constraint"][0]
    # the seven-mode DVMPC2 row tunes DVMPC2 with modes = 7 fixed
    assert parse_job(job_text("table2", "dvmpc2-7", budget=5, backend="random"), where="x").fixed["modes"] == 7


def test_compare_tuned_end_to_end_on_a_small_budget(tmp_path, capsys):
    out = tmp_path / "cmp"
    # exit 1: with the paper's settings PID-DS and PID-PWM do not settle on step30 (flagged runs,
    # pneumaopt.flags); every failure is such a flag, none a diverged run
    assert run(["compare", "--table", "lin2021", "--tuned", "--budget", "6", "--backend", "random",
                "--out", str(out), "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    failed = [r for r in doc["tables"]["table3_lin2021"]["rows"] if not r["success"]]
    assert failed and all(r["flags"] and r["run_status"] != "diverged" for r in failed)
    rows = doc["tables"]["table3_lin2021"]["rows"]
    assert {r["controller"] for r in rows} == set(JOBS["table3"]["controllers"])
    settings = [r["settings"] for r in rows]
    assert settings.count("defaults") == 4 and "tuned" in settings
    for r in rows:
        if r["settings"] == "tuned":  # its tuned config was written, and it is not the default
            cfg = load_controller(out / "tuned" / "table3" / f"{r['controller']}.toml")
            assert cfg.settings != load_controller(r["controller"]).settings
            assert (out / "tuning" / "table3" / r["controller"] / "journal.jsonl").exists()
    assert (out / "table3_lin2021_tuned.csv").exists()
    claims = [o["claim"] for o in doc["tables"]["table3_lin2021"]["orderings"]]
    assert "SMC-DS overshoots less than MBC7" in claims and "MBC7 switches less than SMC-DS" in claims


@pytest.mark.parametrize("argv, needle", [
    (["--budget", "0"], "--budget"),
    ([], "--out"),
])
def test_compare_tuned_bad_requests_exit_2_with_one_line(tmp_path, capsys, argv, needle):
    extra = ["--out", str(tmp_path / "o")] if needle != "--out" else []
    assert run(["compare", "--table", "lin2021", "--tuned", *argv, *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err


def test_compare_tuned_on_a_shared_pool_gives_the_jobs_one_after_the_other(tmp_path):
    """--workers 2 runs every job at once on one shared pool (tuning.compare module doc); the tuned
    settings, every journal and every metric equal those of the jobs run one after the other."""
    from tuning.compare import compare_tuned

    timing = ("wall_s", "throughput", "step_us_median", "step_us_p99", "step_us_max")
    outs = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        res = compare_tuned("lin2021", out=out, budget=4, backend="nomad", workers=workers)
        rows = res.tables["table3_lin2021"].rows.drop(columns=list(timing))
        tuned = {p.name: load_controller(p).settings for p in sorted((out / "tuned").rglob("*.toml"))}
        journals = {p.parent.name: sorted((r["index"], r["key"], r["status"], r.get("objective"))
                                          for r in map(json.loads, p.read_text().splitlines()))
                    for p in sorted((out / "tuning").rglob("journal.jsonl"))}
        outs[workers] = (rows, tuned, journals)
    (rows1, tuned1, journals1), (rows2, tuned2, journals2) = outs[1], outs[2]
    assert tuned1 == tuned2 and tuned1 and journals1 == journals2 and len(journals1) == 4
    assert all(len(j) == 4 for j in journals1.values())
    assert rows1.equals(rows2), rows1.compare(rows2)
