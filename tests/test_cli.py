"""Tests of the command line (pneumaopt.cli, docs/design.md §10): replay, plot, plant files, bad input.

The CLI is called in-process (``main(argv)``) for speed; one test runs it as a subprocess to check
the exit status and stderr a shell sees.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pneumaopt.cli import main
from pneumaopt.logs import read_log
from pneumaopt.params import load_plant
from pneumaopt.simulation import Simulator

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = ROOT / "data" / "multistep_commands.csv"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# A comment and a blank line come first, so the header is line 3 and data row k is line 4 + k:
# every line number asserted below counts comments, blanks and the header.
PREAMBLE = "# hand-written command file\n\n"
HEADER_LINE = 3


def _line(k: int) -> int:
    """File line of data row k (0-based) under PREAMBLE."""
    return HEADER_LINE + 1 + k


def _csv(header: str, rows: list[str], preamble: str = PREAMBLE) -> str:
    return preamble + header + "\n" + "".join(r + "\n" for r in rows)


def run(argv) -> int:
    """``main(argv)``, with argparse's SystemExit (``--help``) turned into its exit status."""
    try:
        return main([str(a) for a in argv])
    except SystemExit as exc:
        return 0 if exc.code is None else exc.code


def one_line(err: str) -> str:
    """The single line of ``err`` (asserts there is exactly one, newline-terminated)."""
    assert err.endswith("\n"), repr(err)
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def replay_argv(commands, out, *extra, plant="qi2019"):
    return ["replay", "--plant", plant, "--commands", commands, "--out", out, *extra]


# ------------------------------------------------------------------------------------------------
# replay on the shipped command file
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def shipped_replay(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "replay.csv"
    assert run(replay_argv(COMMANDS, out, "--y0", "0.2")) == 0
    return out


def test_replay_columns_times_and_library_agreement(shipped_replay):
    cmd = read_log(COMMANDS, require=())
    text = shipped_replay.read_text()
    header = next(line for line in text.splitlines() if not line.startswith("#"))
    assert header.split(",") == ["t", "mode", "v1", "v2", "v3", "v4", "y", "v", "pa", "pb", "y_ref"]
    log = read_log(shipped_replay, stroke=0.6, require=("y", "pa", "pb"))
    assert np.array_equal(log.t, cmd.t)  # the command file's times, bit for bit
    assert np.array_equal(log.mode, cmd.mode) and np.array_equal(log.valves, cmd.valves)
    assert np.array_equal(log.y_ref, cmd.y_ref)  # carried over
    res = Simulator(load_plant("qi2019")).run(cmd.mode, y0=0.2)
    # same algebra (same kernel, floats written with repr): 1e-12
    np.testing.assert_allclose(log.y, res.y, rtol=1e-12, atol=0)
    np.testing.assert_allclose(log.pa, res.pa, rtol=1e-12, atol=0)
    np.testing.assert_allclose(log.pb, res.pb, rtol=1e-12, atol=0)
    np.testing.assert_allclose(log.v, res.x[:, 1], rtol=1e-12, atol=1e-15)
    assert log.y[0] == 0.2 and log.pa[0] == log.pb[0] == 1e5  # at rest at --y0, chambers at P0
    assert np.ptp(log.y) > 0.1  # the piston really moved
    assert log.meta["model"] == "qi2019" and log.meta["sensors"] == "ideal" and log.meta["locked"] == "false"


def test_replay_default_start_is_mid_stroke(tmp_path, capsys):
    cmd = tmp_path / "cmd.csv"
    cmd.write_text(_csv("t,mode", [f"{k * 1e-3!r},3" for k in range(20)]))
    out = tmp_path / "out.csv"
    assert run(replay_argv(cmd, out)) == 0
    log = read_log(out)
    assert np.all(log.y == 0.3)  # L/2 of qi2019, all valves closed, at rest
    assert capsys.readouterr().err == ""


def test_replay_locked_keeps_position(tmp_path):
    out = tmp_path / "locked.csv"
    assert run(replay_argv(COMMANDS, out, "--y0", "0.2", "--locked")) == 0
    log = read_log(out)
    assert np.all(log.y == 0.2) and np.all(log.v == 0.0)  # frozen exactly, not approximately
    assert log.pa.max() > 3e5 and log.pb.max() > 3e5  # the valves still act on the chambers
    assert log.meta["locked"] == "true"


def test_replay_bench_sensors_are_seeded(tmp_path):
    a, b, c = tmp_path / "a.csv", tmp_path / "b.csv", tmp_path / "c.csv"
    for out, seed in ((a, 3), (b, 3), (c, 4)):
        assert run(replay_argv(COMMANDS, out, "--y0", "0.2", "--sensors", "bench", "--seed", seed)) == 0
    assert a.read_bytes() == b.read_bytes()  # seeded runs repeat exactly
    la, lc = read_log(a), read_log(c)
    assert not np.array_equal(la.pa, lc.pa)  # the seed is used
    steps = la.y / 1e-5
    # 0.01 mm encoder: k * 1e-5 in floating point, so y / 1e-5 is an integer to rounding
    np.testing.assert_allclose(steps, np.round(steps), rtol=0, atol=1e-6)
    assert la.meta["sensors"] == "bench"


# ------------------------------------------------------------------------------------------------
# plant files and plant names
# ------------------------------------------------------------------------------------------------
def test_replay_with_plant_file(tmp_path, shipped_replay):
    plant = tmp_path / "heavy.toml"
    plant.write_text('model = "qi2019"\n\n[parameters]\nmass = 3.36\n')
    out = tmp_path / "heavy.csv"
    assert run(replay_argv(COMMANDS, out, "--y0", "0.2", plant=plant)) == 0
    heavy, preset = read_log(out), read_log(shipped_replay)
    assert heavy.meta["plant"] == str(plant)
    assert np.max(np.abs(heavy.y - preset.y)) > 1e-3  # a heavier piston moves differently
    res = Simulator(load_plant(plant)).run(read_log(COMMANDS, require=()).mode, y0=0.2)
    np.testing.assert_allclose(heavy.y, res.y, rtol=1e-12, atol=0)  # same algebra


def test_plant_file_with_unknown_key(tmp_path, capsys):
    plant = tmp_path / "typo.toml"
    plant.write_text('model = "qi2019"\n[parameters]\nmas = 3.36\n')
    out = tmp_path / "out.csv"
    assert run(replay_argv(COMMANDS, out, plant=plant)) == 2
    line = one_line(capsys.readouterr().err)
    assert str(plant) in line and "'mas'" in line and "Did you mean 'mass'?" in line
    assert not out.exists()


def test_plant_file_with_unknown_model(tmp_path, capsys):
    plant = tmp_path / "model.toml"
    plant.write_text('model = "qi2091"\n[parameters]\nmass = 3.36\n')
    assert run(replay_argv(COMMANDS, tmp_path / "out.csv", plant=plant)) == 2
    line = one_line(capsys.readouterr().err)
    assert str(plant) in line and "Did you mean 'qi2019'?" in line


def test_unknown_preset_name(tmp_path, capsys):
    out = tmp_path / "out.csv"
    assert run(replay_argv(COMMANDS, out, plant="qi2109")) == 2
    line = one_line(capsys.readouterr().err)
    assert "'qi2109'" in line and "Did you mean 'qi2019'?" in line
    assert not out.exists()


def test_missing_plant_file(tmp_path, capsys):
    assert run(replay_argv(COMMANDS, tmp_path / "out.csv", plant=tmp_path / "nope.toml")) == 2
    line = one_line(capsys.readouterr().err)
    assert "nope.toml" in line and "does not exist" in line


def test_start_outside_stroke(tmp_path, capsys):
    assert run(replay_argv(COMMANDS, tmp_path / "out.csv", "--y0", "0.7")) == 2
    line = one_line(capsys.readouterr().err)
    assert "0.7" in line and "outside the stroke" in line


# ------------------------------------------------------------------------------------------------
# bad logs: every rule of the format, through replay and through plot
# ------------------------------------------------------------------------------------------------
_OK2 = ["0,1", "0.001,2"]

# id: (file text, line or None, column or None, words of the rule)
BAD_LOGS = {
    "missing-t": (_csv("time,mode", _OK2), HEADER_LINE, "t", "missing required column 't'"),
    "missing-commands": (_csv("t,y", ["0,0.1", "0.001,0.1"]), HEADER_LINE, "mode",
                         "need 'mode' or all of 'v1', 'v2', 'v3', 'v4'"),
    "missing-valve-columns": (_csv("t,v1,v2", ["0,1,0", "0.001,1,0"]), HEADER_LINE, "v3", "found only 'v1', 'v2'"),
    "incomplete-valves-next-to-mode": (_csv("t,mode,v1", ["0,1,1", "0.001,1,1"]), HEADER_LINE, "v2",
                                       "incomplete valve columns"),
    "duplicated-column": (_csv("t,mode,pa,mode", ["0,1,1e5,1", "0.001,1,1e5,1"]), HEADER_LINE, "mode",
                          "duplicated column name"),
    "empty-column-name": (_csv("t,mode,", ["0,1,", "0.001,1,"]), HEADER_LINE, None, "header field 3 of 3 is empty"),
    "non-numeric": (_csv("t,mode,pa", ["0,1,1e5", "0.001,1,1e5", "0.002,one,1e5"]), _line(2), "mode",
                    "not a number"),
    "number-with-unit": (_csv("t,mode,pa", ["0,1,1e5", "0.001,1,2 bar"]), _line(1), "pa", "not a number"),
    "empty-cell": (_csv("t,mode,pa", ["0,1,1e5", "0.001,1,"]), _line(1), "pa", "empty cell"),
    "wrong-field-count": (_csv("t,mode", ["0,1", "0.001,1,7", "0.002,1"]), _line(1), None,
                          "wrong number of fields: expected 2"),
    "nan": (_csv("t,mode,pa", ["0,1,1e5", "0.001,1,1e5", "0.002,1,nan"]), _line(2), "pa", "not a finite number"),
    "inf": (_csv("t,mode,pb", ["0,1,1e5", "0.001,1,inf"]), _line(1), "pb", "not a finite number"),
    "overflow": (_csv("t,mode", ["0,1", "1e400,1"]), _line(1), "t", "not a finite number"),
    "repeated-time": (_csv("t,mode", ["0,1", "0.001,1", "0.001,1", "0.002,1"]), _line(2), "t",
                      "time must strictly increase"),
    "decreasing-time": (_csv("t,mode", ["0,1", "0.001,1", "0.0005,1"]), _line(2), "t", "time must strictly increase"),
    "non-uniform-time": (_csv("t,mode", ["0,1", "0.001,1", "0.002,1", "0.0031,1", "0.0041,1"]), _line(3), "t",
                         "time step is not uniform"),
    "mode-4": (_csv("t,mode", ["0,1", "0.001,2", "0.002,4"]), _line(2), "mode", "mode must be 1, 2 or 3"),
    "mode-0": (_csv("t,mode", ["0,0", "0.001,2"]), _line(0), "mode", "mode must be 1, 2 or 3"),
    "mode-not-integer": (_csv("t,mode", ["0,1", "0.001,2.5"]), _line(1), "mode", "mode is not an integer"),
    "valve-2": (_csv("t,v1,v2,v3,v4", ["0,1,0,0,1", "0.001,0,2,1,0"]), _line(1), "v2",
                "valve command must be 0 (closed) or 1 (open)"),
    "valve-negative": (_csv("t,v1,v2,v3,v4", ["0,1,0,0,1", "0.001,0,1,1,-1"]), _line(1), "v4",
                       "valve command must be 0 (closed) or 1 (open)"),
    "mode-and-valves-disagree": (_csv("t,mode,v1,v2,v3,v4", ["0,1,1,0,0,1", "0.001,2,1,0,0,1"]), _line(1), "mode",
                                 "'mode' and 'v1'..'v4' disagree"),
    "zero-pressure": (_csv("t,mode,pa,pb", ["0,1,2e5,2e5", "0.001,1,2e5,0"]), _line(1), "pb",
                      "pressure must be > 0 Pa (absolute)"),
    "gauge-pressure": (_csv("t,mode,pa,pb", ["0,1,-1500,2e4", "0.001,1,3e4,2e4"]), _line(0), "pa",
                       "pressure must be > 0 Pa (absolute)"),
    "negative-supply": (_csv("t,mode,ps", ["0,1,6e5", "0.001,1,-6e5"]), _line(1), "ps",
                        "pressure must be > 0 Pa (absolute)"),
    "empty-file": ("", None, None, "file is empty"),
    "comments-only": (PREAMBLE, None, None, "file has no header row"),
    "header-only": (_csv("t,mode", []), HEADER_LINE, None, "no data rows after the header"),
    "one-row": (_csv("t,mode", ["0,1"]), _line(0), None, "only 1 data row"),
    "decimal-comma-semicolons": (_csv("t;mode;pa", ["0;1;1,5e5", "0,001;1;1,5e5"]), _line(0), None,
                                 "decimal commas found"),
    "decimal-comma-commas": (_csv("t,mode", ["0,000,1", "0,001,1", "0,002,2"]), _line(0), None,
                             "decimal commas found"),
    "decimal-comma-quoted": (_csv("t,mode", ['"0,000",1', '"0,001",1']), _line(0), None, "decimal commas found"),
    "semicolon-separator": (_csv("t;mode", ["0;1", "1;1"]), HEADER_LINE, None, "fields are separated by ';'"),
    "utf16": ("utf16", 1, None, "UTF-16"),
}
# positions are checked against the plant's stroke (0.6 m for qi2019): replay only
STROKE_LOGS = {
    "position-beyond-stroke": (_csv("t,mode,y", ["0,1,0.3", "0.001,1,0.7"]), _line(1), "y",
                               "position outside the stroke [0, 0.6] m"),
    "negative-position": (_csv("t,mode,y", ["0,1,-0.01", "0.001,1,0.3"]), _line(0), "y",
                          "position outside the stroke [0, 0.6] m"),
    "position-in-mm": (_csv("t,mode,y", ["0,1,300", "0.001,1,301"]), _line(0), "y", "divide them by 1000"),
    "reference-beyond-stroke": (_csv("t,mode,y_ref", ["0,1,0.3", "0.001,1,0.61"]), _line(1), "y_ref",
                                "position outside the stroke [0, 0.6] m"),
}


def _write_bad(tmp_path, name, text) -> Path:
    path = tmp_path / f"{name}.csv"
    if text == "utf16":
        path.write_bytes(_csv("t,mode", _OK2).encode("utf-16"))
    else:
        path.write_text(text, encoding="utf-8")
    return path


def _check_located(line: str, path: Path, lineno, column, rule):
    assert line.startswith("error: ")
    assert rule in line
    where = str(path)
    if lineno is not None:
        where += f", line {lineno}"
    if column is not None:
        where += f", column '{column}'"
    assert f"{where}:" in line, line  # file, line and column, in this order, before the rule
    if lineno is None:
        assert ", line " not in line
    if column is None:
        assert ", column '" not in line


@pytest.mark.parametrize("name", list(BAD_LOGS) + list(STROKE_LOGS))
def test_replay_rejects_bad_command_file(tmp_path, capsys, name):
    text, lineno, column, rule = {**BAD_LOGS, **STROKE_LOGS}[name]
    bad = _write_bad(tmp_path, name, text)
    out = tmp_path / "out.csv"
    assert run(replay_argv(bad, out)) == 2
    captured = capsys.readouterr()
    _check_located(one_line(captured.err), bad, lineno, column, rule)
    assert captured.out == ""
    assert not out.exists()


@pytest.mark.parametrize("name", list(BAD_LOGS))
def test_plot_rejects_bad_log(tmp_path, capsys, name):
    text, lineno, column, rule = BAD_LOGS[name]
    bad = _write_bad(tmp_path, name, text)
    out = tmp_path / "fig.png"
    assert run(["plot", bad, "--out", out]) == 2
    captured = capsys.readouterr()
    _check_located(one_line(captured.err), bad, lineno, column, rule)
    assert captured.out == ""
    assert not out.exists()


def test_plot_does_not_check_positions_against_a_stroke(tmp_path):
    path = _write_bad(tmp_path, "far", STROKE_LOGS["position-beyond-stroke"][0])
    assert run(["plot", path, "--out", tmp_path / "far.png"]) == 0


@pytest.mark.parametrize("command", ["replay", "plot"])
def test_missing_log_file(tmp_path, capsys, command):
    path = tmp_path / "nope.csv"
    argv = replay_argv(path, tmp_path / "out.csv") if command == "replay" else ["plot", path, "--out",
                                                                                 tmp_path / "fig.png"]
    assert run(argv) == 2
    line = one_line(capsys.readouterr().err)
    assert f"{path}: file not found" in line


# ------------------------------------------------------------------------------------------------
# plot
# ------------------------------------------------------------------------------------------------
def test_plot_writes_png(tmp_path, shipped_replay, capsys):
    out = tmp_path / "sub" / "replay.png"  # the output directory is created
    assert run(["plot", shipped_replay, "--out", out]) == 0
    data = out.read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > 10_000
    assert capsys.readouterr().err == ""


def test_plot_a_command_file_without_measurements(tmp_path):
    out = tmp_path / "commands.png"
    assert run(["plot", COMMANDS, "--out", out]) == 0
    assert out.read_bytes()[:8] == PNG_MAGIC


def test_plot_unsupported_format(tmp_path, shipped_replay, capsys):
    assert run(["plot", shipped_replay, "--out", tmp_path / "fig.jpg"]) == 2
    line = one_line(capsys.readouterr().err)
    assert "fig.jpg" in line and ".png" in line


# ------------------------------------------------------------------------------------------------
# the parser: help, missing command, unknown options
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("argv, words", [
    (["--help"], ["replay", "plot", "--version"]),
    (["replay", "--help"], ["--plant", "--commands", "--y0", "--locked", "--sensors", "ideal", "bench", "--seed",
                            "--max-step", "--out"]),
    (["plot", "--help"], ["log", "--out"]),
])
def test_help(capsys, argv, words):
    assert run(argv) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: pneumaopt")
    for w in words:
        assert w in out, w


def test_missing_subcommand(capsys):
    assert run([]) == 2
    line = one_line(capsys.readouterr().err)
    assert "a command is required" in line and "replay" in line and "plot" in line


@pytest.mark.parametrize("argv, words", [
    (["replay", "--plant", "qi2019", "--commands", COMMANDS, "--out", "x.csv", "--bogus"], ["--bogus"]),
    (["--bogus"], ["--bogus"]),
    (["simulat"], ["simulat", "replay"]),
    (["replay", "--plant", "qi2019"], ["--commands", "--out", "required"]),
    (["replay", "--plant", "qi2019", "--commands", COMMANDS, "--out", "x.csv", "--sensors", "perfect"],
     ["--sensors", "perfect"]),
    (["replay", "--plant", "qi2019", "--commands", COMMANDS, "--out", "x.csv", "--y0", "middle"], ["--y0", "middle"]),
    (["replay", "--plant", "qi2019", "--commands", COMMANDS, "--out", "x.csv", "--max-step", "0"], ["--max-step"]),
    (["replay", "--plant", "qi2019", "--commands", COMMANDS, "--out", "x.csv", "--max-step", "nan"],
     ["--max-step"]),
    (["plot", COMMANDS], ["--out", "required"]),
])
def test_bad_arguments(tmp_path, monkeypatch, capsys, argv, words):
    monkeypatch.chdir(tmp_path)  # nothing may be written, even by mistake, outside tmp_path
    assert run(argv) == 2
    captured = capsys.readouterr()
    line = one_line(captured.err)
    assert line.startswith("error: ")
    for w in words:
        assert w in line, w
    assert not (tmp_path / "x.csv").exists()


def test_version(capsys):
    assert run(["--version"]) == 0
    assert capsys.readouterr().out.startswith("pneumaopt ")


# ------------------------------------------------------------------------------------------------
# failed runs and output paths
# ------------------------------------------------------------------------------------------------
def test_diverged_run_exits_1_and_keeps_the_samples_before(tmp_path, capsys):
    plant = tmp_path / "feather.toml"
    plant.write_text('model = "qi2019"\n[parameters]\nmass = 1e-9\n')  # far too stiff for h = 0.1 ms
    out = tmp_path / "out.csv"
    assert run(replay_argv(COMMANDS, out, "--y0", "0.2", plant=plant)) == 1
    line = one_line(capsys.readouterr().err)
    assert "diverged" in line and str(out) in line
    log = read_log(out)
    assert f"the {log.n} samples before it" in line
    assert 2 <= log.n < read_log(COMMANDS, require=()).n
    assert np.array_equal(log.t, read_log(COMMANDS, require=()).t[:log.n])
    assert "diverged" in log.meta["status"]


def test_unstable_run_with_negative_pressures_is_a_failed_run(tmp_path, capsys):
    plant = tmp_path / "leaky.toml"
    plant.write_text('model = "qi2019"\n[parameters]\nc_fill = 1e3\n')  # RK4 at h = 0.1 ms is unstable
    out = tmp_path / "out.csv"
    code = run(replay_argv(COMMANDS, out, "--y0", "0.2", plant=plant))
    line = one_line(capsys.readouterr().err)
    assert "<log>" not in line and "gauge" not in line
    assert code == 1 and out.exists()


def test_negative_seed_is_bad_input(tmp_path, capsys):
    code = run(replay_argv(COMMANDS, tmp_path / "out.csv", "--sensors", "bench", "--seed", "-1"))
    assert code == 2
    line = one_line(capsys.readouterr().err)
    assert "--seed" in line or "seed" in line


@pytest.mark.parametrize("command", ["replay", "plot"])
def test_output_directory_that_cannot_be_created(tmp_path, capsys, shipped_replay, command):
    blocker = tmp_path / "file.txt"
    blocker.write_text("not a directory\n")
    argv = (replay_argv(COMMANDS, blocker / "sub" / "out.csv") if command == "replay"
            else ["plot", shipped_replay, "--out", blocker / "sub" / "fig.png"])
    assert run(argv) == 2
    line = one_line(capsys.readouterr().err)
    assert str(blocker) in line


def test_output_path_that_is_a_directory(tmp_path, capsys):
    assert run(replay_argv(COMMANDS, tmp_path)) == 2
    line = one_line(capsys.readouterr().err)
    assert str(tmp_path) in line and "cannot write" in line and "folder" in line


# ------------------------------------------------------------------------------------------------
# as a shell sees it
# ------------------------------------------------------------------------------------------------
def test_subprocess_bad_input_exit_status_and_stderr(tmp_path):
    bad = _write_bad(tmp_path, "mode4", BAD_LOGS["mode-4"][0])
    out = tmp_path / "out.csv"
    proc = subprocess.run([sys.executable, "-m", "pneumaopt.cli", *map(str, replay_argv(bad, out))],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stdout == ""
    line = one_line(proc.stderr)
    _check_located(line, bad, _line(2), "mode", "mode must be 1, 2 or 3")
    assert not out.exists()


def test_identify_flow_rate_blend_reaches_the_fit_options(monkeypatch, tmp_path, capsys):
    # the option is passed to the fit (FitOptions.flow_rate_blend), by default FitOptions' own (0.3);
    # 0 turns it off; a negative value is exit 2
    import identification.cli as icli
    seen = []

    class Stop(Exception):
        pass

    def fake_identify(plant, logs, free, options=None, **kw):
        seen.append(options.flow_rate_blend)
        raise Stop

    monkeypatch.setattr(icli, "identify", fake_identify)
    base = ["identify", "--plant", "qi2019", "--log", str(tmp_path / "a.csv"), "--out", str(tmp_path / "f.toml")]
    for extra, want in (([], 0.3), (["--flow-rate-blend", "0"], 0.0), (["--flow-rate-blend", "0.15"], 0.15)):
        with pytest.raises(Stop):
            main(base + extra)
        assert seen[-1] == want
    from identification import FitOptions
    assert FitOptions().flow_rate_blend == 0.3
    assert main(base + ["--flow-rate-blend", "-0.1"]) == 2
    assert "expected a number of sub-steps >= 0" in capsys.readouterr().err
