"""The result convention (pneumaopt.results): status tables, the solver-success helper, plain data."""
import json

import casadi as ca
import numpy as np
import pytest

from identification.design import DesignResult
from identification.fit import IdentificationResult
from pneumaopt.compare import CompareResult, TableResult
from pneumaopt.export.bundle import ExportResult
from pneumaopt.importer import ImportResult
from pneumaopt.controllers.mimpc import MinlpResult
from pneumaopt.errors import PneumaOptError
from pneumaopt.gap import METHODS, GapReport
from pneumaopt.results import Result, StatusTable, jsonable, solver_succeeded
from pneumaopt.run import RunResult, run_scenario
from pneumaopt.simulation import SimResult
from tuning.runner import TuneResult

RESULTS = (SimResult, RunResult, TableResult, CompareResult, GapReport, MinlpResult, IdentificationResult, TuneResult,
           DesignResult, ExportResult, ImportResult)


def test_status_table_words_success_and_unknown_words():
    table = StatusTable("thing", {"ok": (True, "done"), "broken": (False, "it broke")})
    assert list(table) == ["ok", "broken"] and table["broken"] == "it broke"
    assert table.success("ok") and not table.success("broken")
    assert table.words(success=False) == ("broken",)
    table.add("no motion", False, "the piston never moved")
    assert table.words() == ("ok", "broken", "no motion") and not table.success("no motion")
    with pytest.raises(PneumaOptError, match="'gone' is not in its status table .*ok, broken, no motion"):
        table.success("gone")


@pytest.mark.parametrize("cls", RESULTS, ids=lambda c: c.__name__)
def test_every_result_class_has_a_status_table_to_dict_and_format(cls):
    assert issubclass(cls, Result) and isinstance(cls.STATUS, StatusTable) and len(cls.STATUS) >= 2
    assert cls.STATUS.words(success=True)                   # at least one word is a success
    assert cls.to_dict is not Result.to_dict and cls.format is not Result.format


def _nlp(lower: float):
    """min (x - 1)^2 subject to x >= lower (lower > 3 with x <= 3 is infeasible)."""
    x = ca.MX.sym("x")
    solver = ca.nlpsol("s", "ipopt", {"x": x, "f": (x - 1) ** 2, "g": x},
                       {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes", "max_iter": 50}})
    solver(x0=0.0, lbx=-10.0, ubx=3.0, lbg=lower, ubg=np.inf)
    return solver.stats()


def test_solver_succeeded_on_real_ipopt_solves():
    good, bad = _nlp(0.0), _nlp(5.0)
    assert good["return_status"] == "Solve_Succeeded" and solver_succeeded(good)
    assert bad["return_status"] != "Solve_Succeeded" and not solver_succeeded(bad)
    # the words IPOPT and Bonmin use when CasADi's flag is missing
    assert solver_succeeded({"return_status": "Solved_To_Acceptable_Level"}) and solver_succeeded({"return_status": "SUCCESS"})
    assert not solver_succeeded({"return_status": "Maximum_Iterations_Exceeded"}) and not solver_succeeded({})


def test_a_run_follows_the_convention():
    run = run_scenario("qi2019", "smc3", "step30", duration=0.2)
    doc = run.to_dict()
    assert (doc["success"], doc["status"], doc["message"]) == (True, "ok", run.message)
    assert sum(doc["statuses"].values()) == run.result.compute_s.size  # per-step tallies, not the status
    json.dumps(jsonable(doc), allow_nan=False)
    sim = run.result.to_dict()
    assert sim["status"] == "ok" and sim["n_valid"] == sim["samples"] == run.result.t.size == 200
    assert "ok" in run.result.format() and run.format().startswith("smc3")


def _row(failed: bool):
    entry = {"seq": [1, 2], "cost": 1.0, "feasible": True, "time_s": 0.01, "status": "x", "failed": False, "gap": 0.0}
    return {m: {**entry, "failed": failed and m == "mb_bonmin"} for m in METHODS}


def test_gap_report_counts_failed_solves_without_failing():
    clean, failing = GapReport([_row(False)] * 2, {"plant": "qi2019", "scenario": "multistep"}), \
        GapReport([_row(False), _row(True)], {"plant": "qi2019", "scenario": "multistep"})
    assert clean.status == "ok" and failing.status == "solver failures" and failing.success
    doc = failing.to_dict()
    assert doc["methods"]["mb_bonmin"]["failures"] == 1 and "1 failed solve" in doc["message"]


def test_minlp_result_words():
    unsolved = MinlpResult((3,), 2.0, False, 0, True, status="not solved", solver_status="Infeasible_Problem_Detected")
    assert not unsolved.success and unsolved.to_dict()["solver_status"] == "Infeasible_Problem_Detected"
    assert MinlpResult((1,), 1.0, True, 0, True, status="solved without lyapunov").success
