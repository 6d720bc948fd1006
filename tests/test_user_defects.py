"""Small defects a new user runs into, each checked where it showed: replay's start position,
the label of a shortened run, tune's output folder, --seed without noise, the messages of --mass 0
and of a resumed job that differs, the provenance's job path, --seconds, the units of step times,
the controllers named in --help and the README, and tuned points on a bound."""
from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest

from pneumaopt.cli import build_parser, main
from pneumaopt.logs import read_log

ROOT = Path(__file__).resolve().parent.parent
COMMANDS = ROOT / "data" / "multistep_commands.csv"


def _err(capsys) -> str:
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


# ---- replay: the command file's start position ---------------------------------------------------
def test_replay_starts_where_the_command_file_says_and_logs_it(tmp_path):
    out = tmp_path / "r.csv"
    assert main(["replay", "--plant", "qi2019", "--commands", str(COMMANDS), "--out", str(out)]) == 0
    log = read_log(out)
    assert read_log(COMMANDS, require=()).meta["y0_m"] == "0.2"
    assert log.y[0] == 0.2 and log.meta["y0_m"] == "0.2" and log.meta["y0_from"] == "command file"
    assert main(["replay", "--plant", "qi2019", "--commands", str(COMMANDS), "--y0", "0.25", "--out", str(out)]) == 0
    assert read_log(out).y[0] == 0.25 and read_log(out).meta["y0_from"] == "--y0"


@pytest.mark.parametrize("value", ["0.2 m", "0.9"])
def test_replay_bad_start_metadata_is_located(tmp_path, capsys, value):
    text = COMMANDS.read_text().replace("# y0_m: 0.2", f"# y0_m: {value}")
    cmd = tmp_path / "cmd.csv"
    cmd.write_text(text)
    line_no = next(i for i, ln in enumerate(text.splitlines(), 1) if ln.startswith("# y0_m"))
    assert main(["replay", "--plant", "qi2019", "--commands", str(cmd), "--out", str(tmp_path / "o.csv")]) == 2
    line = _err(capsys)
    assert f"line {line_no}" in line and "y0_m" in line and repr(value) in line and "--y0" in line


# ---- simulate --duration: what ran, not the scenario's length --------------------------------------
def test_a_shortened_run_is_labelled_by_what_ran(tmp_path, capsys):
    out = tmp_path / "run.csv"
    assert main(["simulate", "--plant", "qi2019", "--controller", "smc3", "--duration", "0.2", "--json",
                 "--out", str(out)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["duration"] == 0.2 and doc["scenario_duration"] == 4.0
    meta = read_log(out).meta
    assert meta["duration_s"] == "0.2" and meta["scenario_duration_s"] == "4.0"
    assert main(["simulate", "--plant", "qi2019", "--controller", "smc3", "--duration", "0.2"]) == 0
    text = capsys.readouterr().out
    assert "scenario multistep (first 0.2 s of 4 s)" in text and "(4 s)" not in text
    step = re.search(r"controller step\s+median (\S+ \S+), p99 (\S+ \S+), max (\S+ \S+) over", text)
    assert step and all(re.fullmatch(r"[\d.]+ (us|ms|s)", g) for g in step.groups())


def test_step_times_read_in_sensible_units():
    from pneumaopt.run import step_time_text
    assert step_time_text(41.23) == "41.2 us"
    assert step_time_text(3.86e5) == "386 ms"          # the MI-MPC step that printed as "3.86e+05 us"
    assert step_time_text(4.6e6) == "4.6 s"
    assert step_time_text(float("nan")) == "-"
    import pandas as pd
    from pneumaopt.compare import _format_timing
    text = _format_timing(pd.DataFrame([{"controller": "mimpc", "steps": 50, "step_us_median": 3.86e5,
                                         "step_us_p99": 2.1e6, "step_us_max": 4.6e6, "throughput": 0.002}]))
    assert "386 ms" in text and "2.1 s" in text and "e+0" not in text      # the compare table too


# ---- --seed without noise, --mass 0 ------------------------------------------------------------------
@pytest.mark.parametrize("argv", [
    ["simulate", "--plant", "qi2019", "--controller", "smc3", "--seed", "1"],
    ["replay", "--plant", "qi2019", "--commands", str(COMMANDS), "--out", "unused.csv", "--seed", "1"],
    ["compare", "--table", "qi2019", "--seed", "1"]])
def test_seed_without_bench_sensors_is_bad_input(capsys, argv):
    assert main(argv) == 2
    line = _err(capsys)
    assert "--seed 1 has no effect with --sensors ideal" in line and "--sensors bench" in line


def test_mass_zero_message_has_no_nested_quotes(capsys):
    assert main(["simulate", "--plant", "qi2019", "--controller", "smc3", "--mass", "0"]) == 2
    assert _err(capsys) == "error: the moving mass of scenario 'multistep' [kg] must be > 0, got 0.0."


# ---- tune: the output folder, --seconds, resume mismatch, provenance, bounds ------------------------
JOB = """
[plant]
preset = "qi2019"
[controller]
name = "smc3"
[[free]]
name = "omega"
low = 0.5
high = 1.0
start = 0.8
[[free]]
name = "xi"
low = 0.0
high = 1.0
start = 0.6
[objective]
metric = "itae"
[[constraint]]
metric = "sps"
max = 15.0
[backend]
name = "{backend}"
seed = {seed}
[budget]
evaluations = {evaluations}
"""


def bowl(task):
    """A test-only objective, least at omega 0.3 (below the job's lower bound 0.5) and xi 0.3."""
    w, x = task["settings"]["omega"], task["settings"]["xi"]
    return {"itae": 1.0 + (w - 0.3) ** 2 + (x - 0.3) ** 2, "sps": 40.0 * x}


def _job(tmp_path, backend="random", seed=0, evaluations=3, name="job.toml") -> Path:
    path = tmp_path / name
    path.write_text(JOB.format(backend=backend, seed=seed, evaluations=evaluations))
    return path


@pytest.mark.parametrize("kind", ["file", "foreign folder"])
def test_tune_out_that_is_not_a_tuning_folder_is_refused(tmp_path, capsys, kind):
    out = tmp_path / "out"
    if kind == "file":
        out.write_text("not a folder")
    else:
        out.mkdir()
        (out / "notes.txt").write_text("mine")
    assert main(["tune", str(_job(tmp_path)), "--out", str(out)]) == 2
    line = _err(capsys)
    assert ("is a file" in line) if kind == "file" else ("not empty (notes.txt)" in line and "no job.json" in line)
    assert (out.read_text() == "not a folder") if kind == "file" else sorted(p.name for p in out.iterdir()) == ["notes.txt"]


@pytest.mark.parametrize("seconds", ["-1", "0", "nan"])
def test_tune_seconds_must_be_positive(tmp_path, capsys, seconds):
    assert main(["tune", str(_job(tmp_path)), "--out", str(tmp_path / "o"), "--seconds", seconds]) == 2
    assert "--seconds must be a positive number of seconds" in _err(capsys)
    assert not (tmp_path / "o").exists()


def test_resume_mismatch_names_the_setting_and_provenance_has_the_absolute_job(tmp_path, monkeypatch):
    from pneumaopt.errors import ConfigError
    from tuning import load_job, tune
    monkeypatch.chdir(tmp_path)
    _job(tmp_path, seed=0)
    res = tune(load_job("job.toml"), "out", evaluator=bowl, progress=False, plot=False)
    from pneumaopt.controllers.base import load_controller
    prov = load_controller(tmp_path / "out" / "tuned.toml").provenance
    assert prov["job"] == str((tmp_path / "job.toml").resolve()) and os.path.isabs(prov["job"])
    assert res.success
    _job(tmp_path, seed=1, name="other.toml")
    with pytest.raises(ConfigError, match=r"differs in seed 0 vs 1 \(the folder's vs this job's\)"):
        tune(load_job("other.toml"), "out", evaluator=bowl, progress=False, plot=False)


def test_tuned_point_on_a_bound_is_named_with_the_advice(tmp_path):
    from pneumaopt.controllers.base import load_controller
    from tuning import load_job, tune
    res = tune(load_job(_job(tmp_path, backend="nomad", evaluations=20)), tmp_path / "out", evaluator=bowl,
               progress=False, plot=False)
    assert res.best["x"]["omega"] == 0.5 and 0.2 < res.best["x"]["xi"] < 0.375
    assert res.on_bound == [{"name": "omega", "side": "lower", "bound": 0.5, "value": 0.5}]   # xi is inside
    assert "on a bound: omega at its lower bound 0.5" in res.format() and "widen this bound" in res.format()
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["on_bound"][0]["name"] == "omega" and "widen" in summary["bound_advice"]
    text = (tmp_path / "out" / "tuned.toml").read_text()
    assert text.startswith("# NOTE: tuned on a bound of the search range: omega at its lower bound 0.5")
    prov = load_controller(tmp_path / "out" / "tuned.toml").provenance
    assert prov["on_bound"] == ["omega at its lower bound 0.5"] and "widen" in prov["bound_advice"]


def test_no_bound_note_for_an_interior_point(tmp_path):
    from tuning.export import on_bounds
    from tuning import load_job
    job = load_job(_job(tmp_path))
    assert on_bounds(job, {"omega": 0.7, "xi": 0.3}) == []
    assert [h["side"] for h in on_bounds(job, {"omega": 0.7, "xi": 0.9995})] == ["upper"]


# ---- every controller in --help and the README -------------------------------------------------------
def test_every_registered_controller_is_named_in_help_and_readme():
    from pneumaopt.controllers.base import REGISTRY
    helptext = " ".join(build_parser("simulate")._subparsers._group_actions[0].choices["simulate"].format_help().split())
    readme = (ROOT / "README.md").read_text()
    for name in REGISTRY:
        assert re.search(rf"\b{re.escape(name)}\b", helptext), name
        assert f"`{name}`" in readme, name


# ---- a config tuned on another plant -------------------------------------------------------------
def test_a_config_from_another_plant_is_warned_about_on_stderr_and_in_json(tmp_path, capsys):
    from tuning import load_job, tune
    tune(load_job(_job(tmp_path, evaluations=2)), tmp_path / "out", evaluator=bowl, progress=False, plot=False)
    tuned = str(tmp_path / "out" / "tuned.toml")
    heavy = tmp_path / "heavy.toml"
    heavy.write_text('model = "qi2019"\n[parameters]\nmass = 3.36\n')
    run = ["simulate", "--controller", tuned, "--scenario", "step30", "--duration", "0.05"]
    assert main(run + ["--plant", "qi2019", "--json"]) == 0          # the plant it was tuned on: silent
    captured = capsys.readouterr()
    assert captured.err == "" and json.loads(captured.out)["warnings"] == []
    assert main(run + ["--plant", str(heavy), "--json"]) == 0
    captured = capsys.readouterr()
    line = _err_of(captured.err)
    assert line.startswith(f"warning: controller config {tuned} was tuned on plant 'qi2019' (sha256 ")
    assert "its parameters differ: mass 2.14 vs 3.36" in line and "max(sps) <= 15 with" in line
    assert json.loads(captured.out)["warnings"] == [line[len("warning: "):]]
    assert main(run + ["--plant", "lin2021"]) == 0
    captured = capsys.readouterr()
    assert "the model differs (qi2019 vs lin2021)" in _err_of(captured.err)
    assert "  warning: controller config" in captured.out             # the text summary says it too


def _err_of(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


# ---- make_data: its options are not folder names -------------------------------------------------
def test_make_data_help_and_bad_options_write_nothing(tmp_path, monkeypatch, capsys):
    # `python -m identification.make_data --help` wrote the shipped logs into a folder "--help"
    from identification.make_data import main as make_data
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        make_data(["--help"])
    assert e.value.code == 0 and "usage:" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        make_data(["--bogus"])
    assert e.value.code == 2 and "--bogus" in _err(capsys)
    assert list(tmp_path.iterdir()) == []
