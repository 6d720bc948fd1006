"""``pneumaopt simulate`` and ``pneumaopt compare``: the JSON contract, controller configs, the
mass-mismatch rule (the controller keeps the nominal model), bad input, files, failed runs, and the
comparison tables on reduced subsets.  Short scenarios (``step30``, 2 s) keep the file fast."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from pneumaopt import cli, run as run_module
from pneumaopt.compare import run_table2, run_table3
from pneumaopt.published import TABLE2_PAPER, TABLE3_PAPER
from pneumaopt.results import jsonable
from pneumaopt.run import require_controllers, run_scenario
from pneumaopt.controllers import REGISTRY, load_controller
from pneumaopt.errors import ConfigError
from pneumaopt.logs import read_log
from pneumaopt.metrics import METRIC_KEYS
from pneumaopt.params import load_plant
from pneumaopt.scenarios import get_scenario
from pneumaopt.sensors import IDEAL, SensorModel
from pneumaopt.simulation import Simulator

LIN = load_plant("lin2021")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SIMULATE_KEYS = {"metrics", "timing", "controller", "plant", "scenario", "mass", "status", "success"}
TIMING_KEYS = {"step_us_median", "step_us_p99", "step_us_max"}


def _library_run(controller_params, plant_params, scenario="step30", controller="smc3", sensors=IDEAL):
    """A closed-loop run built by hand: the controller from ``controller_params``, the simulator
    from ``plant_params`` — the oracle the command line is compared with."""
    sc = get_scenario(scenario)
    ctrl = load_controller(controller).build(controller_params)
    return Simulator(plant_params, sensors=sensors).run_closed_loop(
        ctrl, lambda t: sc.reference(t, plant_params), sc.duration, y0=sc.initial_position(plant_params))


def _main_json(capsys, *argv):
    rc = cli.main(["simulate", *argv, "--json"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    return json.loads(out)


def _main_error(capsys, *argv):
    rc = cli.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def _same_metrics(doc_metrics, lib_metrics):
    """JSON metrics equal the library's exactly (same run; JSON floats round-trip), NaN as null."""
    assert set(doc_metrics) == set(METRIC_KEYS)
    for k in METRIC_KEYS:
        v = lib_metrics[k]
        assert doc_metrics[k] == (None if np.isnan(v) else v), k


# ---- simulate: the JSON contract --------------------------------------------------------------------
def test_simulate_json_is_one_object_on_stdout_and_equals_a_library_run():
    # a subprocess, so that anything written to the stdout file descriptor (not only Python's) counts
    proc = subprocess.run([sys.executable, "-m", "pneumaopt.cli", "simulate", "--plant", "lin2021", "--controller",
                           "smc3", "--scenario", "sine1", "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    doc = json.loads(proc.stdout)            # the whole of stdout is one JSON object
    assert proc.stdout.strip().count("\n") == 0
    assert SIMULATE_KEYS <= set(doc) and TIMING_KEYS <= set(doc["timing"])
    assert doc["controller"]["name"] == "smc3"
    assert doc["controller"]["settings"] == load_controller("smc3").settings.to_dict()
    assert (doc["plant"], doc["scenario"], doc["mass"], doc["success"]) == ("lin2021", "sine1", LIN.mass, True)
    lib = _library_run(LIN, LIN, "sine1")
    _same_metrics(doc["metrics"], lib.metrics())
    assert doc["metrics"]["rise"] is None    # a sine has no step: NaN becomes null
    assert sum(doc["statuses"].values()) == lib.compute_s.size
    assert all(v > 0 for k, v in doc["timing"].items() if k in TIMING_KEYS)


def test_jsonable_turns_non_finite_numbers_into_null():
    doc = jsonable({"a": np.float64("nan"), "b": [np.inf, np.int64(3)], "c": np.bool_(True)})
    assert json.dumps(doc, allow_nan=False) == '{"a": null, "b": [null, 3], "c": true}'


def test_seeded_bench_runs_repeat_exactly(capsys):
    # sine1: SMC3 (tuned for qi2019) chatters on lin2021's step30 and is flagged "not settled" there
    argv = ("--plant", "lin2021", "--controller", "smc3", "--scenario", "sine1", "--sensors", "bench", "--seed", "7")
    first, second = _main_json(capsys, *argv), _main_json(capsys, *argv)
    assert first["metrics"] == second["metrics"]   # seeded: exact equality
    lib = _library_run(LIN, LIN, "sine1", sensors=SensorModel.bench(7))
    _same_metrics(first["metrics"], lib.metrics())


# ---- simulate: controller configs -------------------------------------------------------------------
def test_config_toml_settings_change_the_run(capsys, tmp_path):
    cfg = tmp_path / "soft.toml"
    cfg.write_text('[controller]\nname = "smc3"\nsettings = { omega = 40.0, xi = 1.0 }\n\n'
                   '[provenance]\njob = "hand-written"\n', encoding="utf-8")
    base = _main_json(capsys, "--plant", "lin2021", "--controller", "smc3", "--scenario", "sine1")
    tuned = _main_json(capsys, "--plant", "lin2021", "--controller", str(cfg), "--scenario", "sine1")
    assert tuned["controller"]["settings"]["omega"] == 40.0 and tuned["controller"]["settings"]["xi"] == 1.0
    assert tuned["controller"]["provenance"] == {"job": "hand-written"}
    assert tuned["metrics"]["itae"] != base["metrics"]["itae"]
    assert tuned["metrics"]["sps"] != base["metrics"]["sps"]


def test_unknown_setting_key_exits_2_with_a_suggestion(capsys, tmp_path):
    cfg = tmp_path / "typo.toml"
    cfg.write_text('[controller]\nname = "smc3"\n[controller.settings]\nomegaa = 40.0\n', encoding="utf-8")
    rc, out, err = _main_error(capsys, "simulate", "--plant", "lin2021", "--controller", str(cfg),
                               "--scenario", "step30", "--json")
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and "Did you mean 'omega'" in err and "typo.toml" in err


# ---- simulate: the mass-mismatch rule -----------------------------------------------------------------
def test_mass_changes_the_plant_but_not_the_controller_model(capsys):
    heavy = LIN.replace(mass=3.25)
    doc = _main_json(capsys, "--plant", "lin2021", "--controller", "smc3", "--scenario", "sine1", "--mass", "3.25")
    assert doc["mass"] == 3.25 and doc["model_mass"] == LIN.mass
    mismatch = _library_run(LIN, heavy, "sine1")        # controller on the nominal model, heavy plant
    _same_metrics(doc["metrics"], mismatch.metrics())
    matched = _library_run(heavy, heavy, "sine1")       # what a controller told the true mass would do
    nominal = _library_run(LIN, LIN, "sine1")
    assert mismatch.metrics()["itae"] != matched.metrics()["itae"]   # SMC3's model uses the mass
    assert mismatch.metrics()["itae"] != nominal.metrics()["itae"]   # and the plant is heavier


def test_run_scenario_records_both_masses():
    run = run_scenario("lin2021", "smc3", "step30", mass=5.25)
    assert (run.mass, run.model_mass) == (5.25, LIN.mass)
    assert run.controller.params.mass == LIN.mass and run.controller._mass == LIN.mass


# ---- simulate: bad input and failed runs -------------------------------------------------------------------
def test_scenario_outside_the_stroke_exits_2_with_one_line(capsys):
    rc, out, err = _main_error(capsys, "simulate", "--plant", "lin2021", "--controller", "smc3")  # multistep
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and "multistep" in err and "stroke" in err and "step30" in err


@pytest.mark.parametrize("argv, needle", [
    (["--controller", "smc33", "--scenario", "step30"], "Did you mean 'smc3'"),
    (["--controller", "smc3", "--scenario", "step31"], "Did you mean 'step30'"),
    (["--controller", "smc3", "--scenario", "step30", "--mass", "-1"], "mass"),
    (["--controller", "smc3", "--scenario", "step30", "--plot", "fig.jpg"], ".png"),
])
def test_bad_input_exits_2_with_one_line(capsys, argv, needle):
    rc, out, err = _main_error(capsys, "simulate", "--plant", "lin2021", *argv)
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and needle in err


def test_missing_controller_module_is_a_clear_error(capsys, monkeypatch):
    monkeypatch.setitem(REGISTRY, "ghost", "pneumaopt.controllers.ghost:Ghost")
    rc, out, err = _main_error(capsys, "simulate", "--plant", "lin2021", "--controller", "ghost",
                               "--scenario", "step30")
    assert rc == 2 and out == "" and err.count("\n") == 1
    assert "ghost" in err and "cannot be loaded" in err
    with pytest.raises(ConfigError, match="ghost"):
        require_controllers(["smc3", "ghost"])
    with pytest.raises(ConfigError, match="ghost"):
        run_table2(masses=(2.14,), controllers=("ghost",))


def test_diverged_run_exits_1_and_keeps_what_was_computed(capsys, monkeypatch, tmp_path):
    class Diverging(Simulator):
        """Makes the state non-finite from sample 700 on, as a diverged run leaves it."""

        def run_closed_loop(self, *args, **kwargs):
            res = super().run_closed_loop(*args, **kwargs)
            res.x[700:] = np.nan
            res.y[700:] = np.nan
            res.success, res.status, res.message = False, "diverged", self._diverged(0.7)
            return res

    monkeypatch.setattr(run_module, "Simulator", Diverging)
    out_csv = tmp_path / "run.csv"
    rc, out, err = _main_error(capsys, "simulate", "--plant", "lin2021", "--controller", "smc3", "--scenario",
                               "step30", "--out", str(out_csv), "--json")
    assert rc == 1 and err.count("\n") == 1 and "diverged" in err and str(out_csv) in err
    doc = json.loads(out)
    assert doc["success"] is False and all(v is None for v in doc["metrics"].values())
    log = read_log(out_csv)
    assert log.n == 700 and log.meta["status"].startswith("the simulation diverged")


# ---- simulate: files ----------------------------------------------------------------------------------------
def test_out_and_plot_files_are_valid(capsys, tmp_path):
    out_csv, out_png = tmp_path / "logs" / "run.csv", tmp_path / "figs" / "run.png"
    rc = cli.main(["simulate", "--plant", "lin2021", "--controller", "smc3", "--scenario", "sine1", "--mass", "1.8",
                   "--out", str(out_csv), "--plot", str(out_png)])
    text, err = capsys.readouterr()
    assert rc == 0 and err == ""
    assert "ITAE" in text and "s*mm" in text and "1.8 kg" in text     # the human summary, with units
    log = read_log(out_csv, stroke=LIN.stroke)
    lib = _library_run(LIN, LIN.replace(mass=1.8), "sine1")
    assert np.array_equal(log.y, lib.y) and np.array_equal(log.y_ref, lib.y_ref)
    assert np.array_equal(log.valves, lib.valves)
    for col in ("v", "pa", "pb"):
        assert getattr(log, col) is not None
    m = log.meta
    assert (m["plant"], m["controller"], m["scenario"], m["mass_kg"], m["controller_model_mass_kg"]) == \
        ("lin2021", "smc3", "sine1", "1.8", repr(LIN.mass))
    assert json.loads(m["settings"]) == load_controller("smc3").settings.to_dict()
    assert out_png.read_bytes()[:8] == PNG_MAGIC and out_png.stat().st_size > 1000


# ---- compare ---------------------------------------------------------------------------------------------
def test_table2_subset_writes_the_papers_columns_with_the_mass_mismatch(tmp_path):
    table = run_table2(masses=(3.36,), controllers=("smc3",), out=tmp_path)
    csv = tmp_path / "table2_qi2019.csv"
    rows = pd.read_csv(csv)
    for m in ("sps", "rmse", "itae", "sse", "os"):
        assert m in rows.columns and f"{m}_paper" in rows.columns
    row = rows.iloc[0]
    assert (row["controller"], row["mass_kg"], row["model_mass_kg"]) == ("smc3", 3.36, 2.14)
    for m, v in TABLE2_PAPER[("smc3", 3.36)].items():
        assert row[f"{m}_paper"] == v
    run = table.runs[0]
    assert run.controller.params.mass == 2.14 and run.result.metrics()["itae"] == row["itae"]
    assert {"step_us_median", "step_us_p99", "step_us_max", "throughput"} <= set(rows.columns)
    assert (tmp_path / "table2_qi2019.png").read_bytes()[:8] == PNG_MAGIC
    assert read_log(row["log"]).meta["mass_kg"] == "3.36"
    assert table.orderings == []            # DVMPC1/2 not run: no ordering to check
    assert "64.7" not in table.format() and "63.3" in table.format()   # the 3.36 kg paper row only


def test_table3_subset_reports_the_overshoot_ordering(tmp_path):
    table = run_table3(controllers=("smc-ds", "pid-pwm"), scenarios=("step30",), out=tmp_path)
    rows = pd.read_csv(tmp_path / "table3_lin2021.csv")
    for m in ("rise", "os_pct", "sse"):
        assert m in rows.columns and f"{m}_paper" in rows.columns
    assert list(rows["controller"]) == ["smc-ds", "pid-pwm"]
    assert list(rows["os_pct_paper"]) == [TABLE3_PAPER["smc-ds"]["os_pct"], TABLE3_PAPER["pid-pwm"]["os_pct"]]
    (o,) = table.orderings
    assert (o.better, o.worse, o.metric) == ("smc-ds", "pid-pwm", "os_pct")
    assert o.verdict in ("holds", "does not hold") and o.verdict in table.format()
    assert o.values == (table.runs[0].metrics()["os_pct"], table.runs[1].metrics()["os_pct"])


def test_compare_cli_json_on_lin2021(capsys, tmp_path):
    rc = cli.main(["compare", "--table", "lin2021", "--out", str(tmp_path), "--json"])
    out, err = capsys.readouterr()
    # PID-DS hunts and PID-PWM limit-cycles into the end stop on step30 (and hits it on sine02) with
    # the paper's settings: flagged runs, so the table is not a success (exit 1), and the rows say why
    assert rc == 1 and err.startswith("error: 3 run(s) failed, first: pid-ds on step30: not settled"), err
    doc = json.loads(out)
    table = doc["tables"]["table3_lin2021"]
    assert doc["success"] is False and list(doc["tables"]) == ["table3_lin2021"]
    flags = {(r["controller"], r["scenario"], r["settings"]): r["flags"] for r in table["rows"]}
    assert flags[("pid-pwm", "step30", "defaults")] == "end-stop contact; not settled"
    assert flags[("pid-ds", "step30", "defaults")] == "not settled" and flags[("smc-ds", "step30", "defaults")] == ""
    assert flags[("pid-pwm", "sine02", "defaults")] == "end-stop contact"
    assert all(r["success"] == (r["flags"] == "") for r in table["rows"])
    assert table["rows"][0]["sse"] is not None                 # a flagged run keeps its metrics
    scen = {(r["controller"], r["scenario"], r["settings"]) for r in table["rows"]}
    assert ("smc-ds", "sine02", "defaults") in scen and ("pid-pwm", "sine1", "defaults") in scen
    sine02 = next(r for r in table["rows"] if r["controller"] == "smc-ds" and r["scenario"] == "sine02")
    assert (sine02["max_abs_e_paper"], sine02["mean_abs_e_paper"]) == (2.54, 0.97)
    assert sine02["os_pct"] is None                       # NaN in a row becomes null
    assert {o["verdict"] for o in table["orderings"]} <= {"holds", "does not hold", "not evaluated"}
    assert {t["controller"] for t in table["timing"]} == {"smc-ds", "pid-ds", "pid-pwm"}
    assert (tmp_path / "table3_lin2021.csv").is_file() and (tmp_path / "table3_lin2021.png").is_file()
    assert len(list((tmp_path / "logs" / "table3_lin2021").glob("*.csv"))) == len(table["rows"])


def test_simulate_duration_runs_the_first_seconds_only(capsys):
    assert cli.main(["simulate", "--plant", "qi2019", "--controller", "smc3", "--duration", "0.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["timing"]["steps"] == 500 and out["timing"]["simulated_s"] == pytest.approx(0.5)
    full = run_scenario("qi2019", "smc3", "multistep")
    short = run_scenario("qi2019", "smc3", "multistep", duration=0.5)
    assert np.array_equal(short.result.x, full.result.x[:500])  # the same run, cut
    for bad in ("0", "9", "-1"):
        assert cli.main(["simulate", "--plant", "qi2019", "--controller", "smc3", "--duration", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "duration must be" in err[0]
