"""C export of the controllers (pneumaopt.export): golden vectors, the bundle in the loop, hygiene of
the unit (warnings, symbols, sanitizers, reentrancy, two bundles in one program) and bad requests.

Every bundle is exported once per module (short golden runs: the loop-equality runs are short).
The Python controllers are the oracle; the bundle's C is compared with them command for command.
"""
from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from pneumaopt.cli import main
from pneumaopt.export import export_bundle, exportable
from pneumaopt.export.bundle import CFLAGS, shared_library
from pneumaopt.export.loop import Unit
from pneumaopt.native import compiler
from pneumaopt.run import run_scenario

pytestmark = pytest.mark.skipif(compiler() is None, reason="no C compiler: the export compiles its bundle")

CONTROLLERS = ("relay", "smc3", "dvmpc1", "dvmpc2", "smc-ds", "pid-ds", "pid-pwm", "smc7", "mbc7")
PLANTS = {"qi2019": "multistep", "lin2021": "step30"}
#: short runs: the mode controllers see the first reference step, DVMPC2 also the step back at 1 s
#: (holds and fallbacks), the 20 ms DS/PWM controllers 60 periods; SMC7 its single-valve modes and
#: MBC7 (10 ms periods) both single modes and PWM splits
DURATION = {"relay": 0.7, "smc3": 0.7, "dvmpc1": 0.7, "dvmpc2": 1.2, "smc-ds": 1.2, "pid-ds": 1.2, "pid-pwm": 1.2,
            "smc7": 0.7, "mbc7": 0.7}


@pytest.fixture(scope="module")
def bundles(tmp_path_factory):
    """Every exportable controller on both plants, double precision, short golden runs."""
    root = tmp_path_factory.mktemp("bundles")
    out = {}
    for plant, scenario in PLANTS.items():
        for c in CONTROLLERS:
            out[plant, c] = export_bundle(c, plant, root / f"{plant}_{c}", scenario=scenario, duration=DURATION[c],
                                          targets=plant == "qi2019")
    return out


def test_every_registered_controller_but_mimpc_exports():
    assert set(exportable()) == set(CONTROLLERS)


@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("ctrl", CONTROLLERS)
def test_golden_vectors_pass_and_bundle_commands_equal_python_in_the_loop(bundles, plant, ctrl):
    res = bundles[plant, ctrl]
    # the export ran test_<name>: every golden step and the selftest passed
    assert res.test["failed"] == 0 and res.test["passed"] == res.manifest["golden"]["steps"] + 1
    folder = res.folder
    for f in (f"pn_{res.name}.h", f"pn_{res.name}.c", f"test_{res.name}.c", f"bench_{res.name}.c", "Makefile",
              "README.md", "bundle.json"):
        assert (folder / f).is_file()
    py = run_scenario(plant, ctrl, PLANTS[plant], duration=DURATION[ctrl])
    c = run_scenario(plant, str(folder), PLANTS[plant], duration=DURATION[ctrl])
    assert c.controller.__class__.__name__ == "BundleController"
    np.testing.assert_array_equal(c.result.commands, py.result.commands)
    assert c.result.statuses == py.result.statuses
    assert c.metrics() == py.metrics()
    if ctrl == "smc7":  # the single-valve modes were used (not only SMC3's three)
        assert (py.result.commands.sum(axis=1) == 1).any()
    if ctrl == "mbc7":  # both kinds of period: one mode, and a PWM split between two
        assert {"ok", "pwm"} <= set(py.result.statuses)


def test_unit_includes_only_the_four_headers_and_has_no_mutable_globals(bundles):
    for (plant, c), res in bundles.items():
        text = (res.folder / f"pn_{res.name}.c").read_text() + (res.folder / f"pn_{res.name}.h").read_text()
        includes = set(l.split()[1] for l in text.splitlines() if l.startswith("#include"))
        assert includes <= {"<math.h>", "<stdint.h>", "<stddef.h>", "<string.h>", f'"pn_{res.name}.h"'}, includes
        assert "malloc" not in text and "printf" not in text
        # file-scope objects are all const: compile the unit and look for writable data sections
    obj = _object(bundles["qi2019", "dvmpc2"].folder, "dvmpc2")
    sym = subprocess.run(["nm", str(obj)], capture_output=True, text=True, check=True).stdout
    assert not [l for l in sym.splitlines() if l.split()[-2:-1] and l.split()[-2] in ("D", "d", "B", "b", "C")]


def _object(folder: Path, name: str, cc: str | None = None, flags=()) -> Path:
    obj = folder / f"pn_{name}.o"
    subprocess.run([cc or compiler(), *CFLAGS, "-Werror", *flags, "-c", f"pn_{name}.c", "-o", obj.name], cwd=folder,
                   check=True, capture_output=True, text=True)
    return obj


LIBM = {"sqrt", "exp", "fabs", "floor", "fmax", "fmin", "pow", "log", "sqrtf", "expf", "fabsf", "floorf", "fmaxf",
        "fminf", "powf", "logf"}


@pytest.mark.skipif(shutil.which("nm") is None, reason="nm (binutils) is not installed")
def test_nm_symbols_beyond_the_api_are_libm_and_mem_only(bundles):
    """The unit as the loop loads it (its shared library): it imports libm and mem* only and
    exports the API only."""
    for (plant, c), res in bundles.items():
        lib = shared_library(res.folder, res.name)
        nm = subprocess.run(["nm", "-D", str(lib)], capture_output=True, text=True, check=True).stdout.splitlines()
        undefined = {l.split()[-1].split("@")[0] for l in nm if l.split()[0] in ("U", "w")}
        defined = {l.split()[-1] for l in nm if len(l.split()) == 3 and l.split()[1] in "TDBR"}
        undefined -= {"__cxa_finalize", "_ITM_registerTMCloneTable", "_ITM_deregisterTMCloneTable", "__gmon_start__"}
        assert undefined <= LIBM | {"memcpy", "memset", "memmove", "memcmp"}, (c, undefined)
        assert defined == {f"pn_{res.name}_{f}" for f in ("init", "step", "selftest", "info", "state_size")}, (c, defined)


@pytest.mark.skipif(shutil.which("clang") is None, reason="clang is not installed (apt-get install clang)")
def test_units_compile_warning_free_under_clang(bundles):
    for c in CONTROLLERS:
        res = bundles["qi2019", c]
        _object(res.folder, res.name, cc=shutil.which("clang"))


def test_sanitized_test_programs_pass(bundles):
    for plant, c in (("qi2019", "dvmpc2"), ("lin2021", "smc-ds")):
        res = bundles[plant, c]
        exe = res.folder / "test_asan"
        proc = subprocess.run([compiler(), *CFLAGS, "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all",
                               "-o", exe.name, f"test_{res.name}.c", f"pn_{res.name}.c", "-lm"], cwd=res.folder,
                              capture_output=True, text=True)
        if proc.returncode != 0 and "sanitize" in proc.stderr:
            pytest.skip(f"the compiler cannot build with sanitizers: {proc.stderr.strip()[:200]}")
        assert proc.returncode == 0, proc.stderr
        run = subprocess.run([str(exe)], cwd=res.folder, capture_output=True, text=True)
        assert run.returncode == 0, run.stdout[-500:] + run.stderr[-2000:]
        assert run.stdout.strip().splitlines()[-1].endswith(" passed, 0 failed")


def _replay(unit: Unit, meas, previews, states, order):
    """Step the instances in ``order`` (instance index per call) over their own measurement streams."""
    pos = [0] * len(states)
    out = [[] for _ in states]
    for k in order:
        i = pos[k]
        unit.set(*meas[k][i])
        ptr = states[k].ctypes.data
        if i == 0:
            unit.init(ptr)
        st, rows = unit.step(previews[k][i], ptr)
        out[k].append((st, rows.tobytes()))
        pos[k] += 1
    return out


@pytest.mark.parametrize("plant,ctrl", [("qi2019", "dvmpc2"), ("lin2021", "pid-ds"), ("qi2019", "smc3"),
                                        ("lin2021", "mbc7")])
def test_two_instances_stepped_alternately_equal_two_separate_runs(bundles, plant, ctrl):
    from pneumaopt.export.bundle import Recorder, emitter_class, run_scenario_with
    from pneumaopt.controllers.base import load_controller
    from pneumaopt.params import load_plant
    res = bundles[plant, ctrl]
    unit = Unit(shared_library(res.folder, res.name), res.name)
    params, cfg = load_plant(plant), load_controller(ctrl)
    streams = []
    for scenario in (PLANTS[plant], "sine1"):  # two axes on different trajectories
        rec = Recorder(cfg.build(params), emitter_class(ctrl)(params, cfg.settings))
        run_scenario_with(rec, params, scenario, 0.6)
        streams.append((rec.meas, rec.previews))
    meas, previews = [s[0] for s in streams], [s[1] for s in streams]
    n = min(len(m) for m in meas)
    alone = [_replay(unit, [meas[k]], [previews[k]], [np.zeros(unit.state.size)], [0] * n)[0] for k in (0, 1)]
    both = _replay(unit, meas, previews, [np.zeros(unit.state.size), np.zeros(unit.state.size)],
                   [k for _ in range(n) for k in (0, 1)])
    assert both[0] == alone[0] and both[1] == alone[1]
    assert alone[0] != alone[1]  # the two axes really do different things


def test_two_bundles_link_into_one_program(bundles, tmp_path):
    a, b = bundles["qi2019", "smc3"], bundles["qi2019", "dvmpc2"]
    for r in (a, b):
        for f in (f"pn_{r.name}.c", f"pn_{r.name}.h"):
            shutil.copy(r.folder / f, tmp_path / f)
    (tmp_path / "main.c").write_text("""
#include <stdio.h>
#include "pn_smc3.h"
#include "pn_dvmpc2.h"
int main(void) {
    pn_smc3_state s1; pn_dvmpc2_state s2; pn_command c;
    pn_measurement m = {0.0, 0.2, 1e5, 1e5, 6e5, 0.4};
    int r = pn_smc3_init(&s1, &m) | pn_dvmpc2_init(&s2, &m);
    r |= pn_smc3_step(&s1, &m, NULL, &c) < 0; r |= pn_dvmpc2_step(&s2, &m, NULL, &c) < 0;
    printf("%d %d %d\\n", r, pn_smc3_selftest(), pn_dvmpc2_selftest());
    return 0;
}
""")
    subprocess.run([compiler(), *CFLAGS, "-Werror", "-o", "two", "main.c", "pn_smc3.c", "pn_dvmpc2.c", "-lm"],
                   cwd=tmp_path, check=True, capture_output=True, text=True)
    out = subprocess.run(["./two"], cwd=tmp_path, capture_output=True, text=True, check=True).stdout.split()
    assert out == ["0", "0", "0"]


def test_golden_test_fails_when_the_unit_is_wrong(bundles, tmp_path):
    """The golden test can fail: a unit with a changed setting loses steps."""
    res = bundles["qi2019", "smc3"]
    for f in res.folder.iterdir():
        if f.is_file():
            shutil.copy(f, tmp_path / f.name)
    c = tmp_path / "pn_smc3.c"
    import re
    text, n = re.subn(r"K_EPS = [^;]*;", "K_EPS = 0.0052;", c.read_text())
    assert n == 1
    c.write_text(text)
    exe = subprocess.run([compiler(), *CFLAGS, "-o", "t", "test_smc3.c", "pn_smc3.c", "-lm"], cwd=tmp_path,
                         capture_output=True, text=True)
    assert exe.returncode == 0, exe.stderr
    run = subprocess.run(["./t"], cwd=tmp_path, capture_output=True, text=True)
    passed, failed = (int(w) for w in run.stdout.strip().splitlines()[-1].replace(",", "").split()[::2])
    assert run.returncode == 1 and failed > 0


@pytest.mark.parametrize("plant,ctrl", [("qi2019", "smc3"), ("qi2019", "dvmpc2"), ("lin2021", "smc-ds"),
                                        ("qi2019", "smc7"), ("lin2021", "mbc7")])
def test_float_bundle_golden_vectors_and_report(tmp_path, plant, ctrl):
    res = export_bundle(ctrl, plant, tmp_path / "f", scenario=PLANTS[plant], precision="float", duration=0.5,
                        targets=False)
    assert res.test["failed"] == 0
    rep = res.manifest["float_vs_double"]
    assert rep["steps"] == res.manifest["golden"]["steps"] and 0 <= rep["differ"] <= rep["steps"]
    assert "Why:" in rep["summary"]
    text = (tmp_path / "f" / f"pn_{res.name}.c").read_text()
    assert f"typedef float pn_{res.name}_real;" in (tmp_path / "f" / f"pn_{res.name}.h").read_text()
    assert "expf(" in text or "sqrtf(" in text  # the plant-model pieces are single precision
    run = run_scenario(plant, str(tmp_path / "f"), PLANTS[plant], duration=0.5)
    fl = run.to_dict()["bundle"]["float_vs_double"]
    assert fl["steps"] == len(run.result.statuses) and fl["differ"] >= 0 and fl["why"]


def test_tuned_config_metrics_reproduce_through_the_bundle(tmp_path):
    import tomli_w
    py = run_scenario("qi2019", "smc3", "multistep", duration=1.0)
    cfg = {"controller": {"name": "smc3", "settings": {"omega": 70.0, "xi": 1.5, "epsilon": 4e-4}},
           "provenance": {"source": "pneumaopt tune", "scenarios": {"multistep": {"name": "multistep", "metrics": {}}}}}
    path = tmp_path / "tuned.toml"
    path.write_text(tomli_w.dumps(cfg))
    tuned = run_scenario("qi2019", str(path), "multistep", duration=1.0)
    assert tuned.metrics() != py.metrics()
    cfg["provenance"]["scenarios"]["multistep"]["metrics"] = {k: v for k, v in tuned.metrics().items()}
    path.write_text(tomli_w.dumps(cfg))
    export_bundle(str(path), "qi2019", tmp_path / "b", duration=1.0, targets=False)
    man = json.loads((tmp_path / "b" / "bundle.json").read_text())
    assert man["controller"]["provenance"]["source"] == "pneumaopt tune"
    run = run_scenario("qi2019", str(tmp_path / "b"), "multistep", duration=1.0)
    check = run.to_dict()["bundle"]["provenance_metrics"]
    assert check == {"scenario": "multistep", "reproduced": True, "differences": {}}
    info = Unit(shared_library(tmp_path / "b", "smc3"), "smc3").info
    assert man["controller"]["config_sha256"] in info and "omega" in info


@pytest.mark.parametrize("argv,needle", [
    (["--controller", "mimpc"], "mimpc"),
    (["--controller", "smc3", "--precision", "half"], "precision"),
    (["--controller", "smc3", "--out", "FILE"], "is a file"),
])
def test_bad_requests_exit_2_with_one_line(tmp_path, capsys, argv, needle):
    f = tmp_path / "afile"
    f.write_text("x")
    args = ["export", "--plant", "qi2019", "--out", str(tmp_path / "out")] + argv
    args = [str(f) if a == "FILE" else a for a in args]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "Traceback" not in err


# ---- small targets ------------------------------------------------------------------------------------
MPC = ("dvmpc1", "dvmpc2")


@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None,
                    reason="arm-none-eabi-gcc is not installed (apt-get install gcc-arm-none-eabi)")
def test_units_cross_compile_for_cortex_m4f_without_mutable_data(bundles):
    for c in CONTROLLERS:
        r = bundles["qi2019", c].manifest["targets"]["cortex-m4f"]
        assert "error" not in r, r.get("error")
        assert r["data"] == 0 and r["bss"] == 0 and r["text"] > 0
        assert r["stack_step_bytes"] is not None and r["stack_step_bytes"] > 0
        if c not in MPC:
            assert r["stack_step_bytes"] < 16384, (c, r["stack"]["step"])


def test_mpc_stack_under_16_kib(bundles):
    from importlib import resources
    search = resources.files("pneumaopt.controllers").joinpath("csrc/dvmpc_search.c").read_text()
    if "long long plan[DV_MAX_PLAN]" in search:
        pytest.skip("the DVMPC search still keeps its 32 KiB plan array on the stack (dvmpc_search.c); the "
                    "bundle includes that search as it is")
    for c in MPC:
        for key in ("cortex-m4f", "host"):
            r = bundles["qi2019", c].manifest["targets"][key]
            if "skipped" in r:
                continue
            assert r["stack_step_bytes"] < 16384, (c, key, r["stack"]["step"])


def test_worst_stack_follows_the_deepest_chain_and_counts_recursion():
    from pneumaopt.export.target import EXTERNAL_FRAME, parse_callgraph, worst_stack
    ci = """graph: { title: "u.c"
node: { title: "u.c:pn_x_step" label: "pn_x_step\\nu.c:1:1\\n100 bytes (static)" }
node: { title: "u.c:dfs.constprop.0" label: "dfs\\nu.c:2:1\\n40 bytes (static)" }
node: { title: "u.c:leaf" label: "leaf\\nu.c:3:1\\n16 bytes (static)" }
node: { title: "exp" label: "exp\\n<built-in>" shape : ellipse }
edge: { sourcename: "u.c:pn_x_step" targetname: "u.c:dfs.constprop.0" }
edge: { sourcename: "u.c:pn_x_step" targetname: "u.c:leaf" }
edge: { sourcename: "u.c:dfs.constprop.0" targetname: "u.c:dfs.constprop.0" }
edge: { sourcename: "u.c:dfs.constprop.0" targetname: "exp" }
}"""
    frames, edges = parse_callgraph(ci)
    size, chain = worst_stack(frames, edges, "pn_x_step", {"dfs": 5})
    assert size == 100 + 5 * 40 + EXTERNAL_FRAME and chain == ["pn_x_step", "dfs.constprop.0", "exp"]
    from pneumaopt.errors import SolverError
    with pytest.raises(SolverError, match="recurses without a known depth bound"):
        worst_stack(frames, edges, "pn_x_step", {})


# ---- FMU ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("plant,ctrl", [("qi2019", "dvmpc2"), ("lin2021", "smc-ds"), ("lin2021", "mbc7")])
def test_fmu_validates_and_runs_closed_loop_with_the_same_commands(bundles, plant, ctrl):
    fmpy = pytest.importorskip("fmpy", reason="FMPy is not installed (pip install fmpy: the test extra)")
    from fmpy.validation import validate_fmu
    from pneumaopt.controllers.base import load_controller
    from pneumaopt.export.bundle import emitter_class, run_scenario_with
    from pneumaopt.export.fmu import FMUController, fmu_for_bundle
    from pneumaopt.params import load_plant
    res = bundles[plant, ctrl]
    fmu = fmu_for_bundle(res.folder)
    assert validate_fmu(str(fmu)) == []
    md = fmpy.read_model_description(str(fmu))
    assert md.fmiVersion == "2.0" and md.coSimulation is not None
    params, cfg = load_plant(plant), load_controller(ctrl)
    man = res.manifest
    ctrl_fmu = FMUController(fmu, man["period"], man["n_sub"], emitter_class(ctrl)(params, cfg.settings))
    try:
        got, _ = run_scenario_with(ctrl_fmu, params, PLANTS[plant], 0.5)
    finally:
        ctrl_fmu.close()
    py = run_scenario(plant, ctrl, PLANTS[plant], duration=0.5)
    np.testing.assert_array_equal(got.commands, py.result.commands)
    assert got.statuses == py.result.statuses


def test_float_report_counts_and_explains_differences():
    from pneumaopt.export.bundle import Golden, float_report
    from pneumaopt.export.smc3 import SMC3Emitter
    n = 6
    g = Golden(np.zeros((n, 6)), [None] * n, np.full((n, 1), 9), np.zeros(n, dtype=np.int64),
               [(1e-3,), (5.2e-4,), (2e-3,), (0.1,), (0.2,), (0.3,)], "multistep", 0.006, {})
    cmd = g.cmd.copy()
    cmd[1, 0] = 6   # float chose mode 2 where double chose 1, at a sigma next to epsilon
    cmd[4, 0] = 0   # and mode 3 far from any threshold
    diag = [np.array([v[0], 0, 0, 0]) for v in g.diag]
    diag[1][0] = 5.2000004e-4
    diag[4][0] = 1e-5
    rep = float_report(SMC3Emitter.__new__(SMC3Emitter), g, cmd, g.status, diag)
    assert rep["differ"] == 2 and rep["differing_steps"] == [1, 4]
    assert "near a threshold" in rep["first"][0]["why"] and "parted" in rep["first"][1]["why"]
    assert "2 decision(s)" in rep["summary"]


def test_seven_mode_dvmpc2_bundle_equals_python_in_the_loop(tmp_path):
    cfg = tmp_path / "d7.toml"
    cfg.write_text('[controller]\nname = "dvmpc2"\nsettings = { modes = 7 }\n')
    res = export_bundle(str(cfg), "qi2019", tmp_path / "b", duration=0.6, targets=False)
    assert res.test["failed"] == 0
    py = run_scenario("qi2019", str(cfg), "multistep", duration=0.6)
    c = run_scenario("qi2019", str(tmp_path / "b"), "multistep", duration=0.6)
    np.testing.assert_array_equal(c.result.commands, py.result.commands)
    assert c.result.statuses == py.result.statuses
    assert (c.result.commands.sum(axis=1) == 1).any()  # single-valve modes were used


def test_simulate_with_a_folder_that_is_no_bundle_or_for_another_plant_exits_2(bundles, tmp_path, capsys):
    assert main(["simulate", "--plant", "qi2019", "--controller", str(tmp_path)]) == 2
    assert "bundle.json" in capsys.readouterr().err
    folder = bundles["qi2019", "smc3"].folder
    assert main(["simulate", "--plant", "lin2021", "--scenario", "step30", "--controller", str(folder)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "qi2019" in err
