"""``pneumaopt import`` (pneumaopt.importer): bench exports in, every unit and layout option through
the command line, jitter and gaps, a round trip through a foreign layout, bad mappings.

The reference data are a slice of a shipped synthetic log (made by the simulator, not by the code
under test); the foreign files are written here by hand-rolled formatting, independent of the
importer.  Tolerances are the rounding of the foreign text (stated per test) or, where the export
writes full ``repr`` precision, 1e-12 relative (one unit conversion in floating point).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from data.make_twincat_export import twincat_text
from pneumaopt.cli import main
from pneumaopt.importer import ImportSettings, import_log, load_schema
from pneumaopt.logs import VALVE_COLUMNS, Log, read_log

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data"
PSI = 0.45359237 * 9.80665 / 0.0254 ** 2  # Pa, from the definition of the pound-force per square inch


@pytest.fixture(scope="module")
def ref() -> Log:
    """400 rows of the shipped open-loop log, plus a velocity column."""
    full = read_log(DATA / "bench_openloop.csv")
    cols = {k: v[:400] for k, v in full.to_columns().items()}
    cols["v"] = np.gradient(cols["y"], cols["t"])
    return Log.from_columns(cols, meta={"from": "bench_openloop.csv"})


def run(argv, capsys):
    code = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def one_line(err: str) -> str:
    assert err.endswith("\n") and err.count("\n") == 1 and "Traceback" not in err, err
    return err.strip()


# -- writing foreign files (independent of the importer) ------------------------------------------
_SCALE = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "m": 1.0, "mm": 1e-3, "um": 1e-6, "m/s": 1.0, "mm/s": 1e-3,
          "Pa": 1.0, "kPa": 1e3, "MPa": 1e6, "bar": 1e5, "psi": PSI}


def to_unit(x_si: np.ndarray, unit: str, p_atm: float = 101325.0) -> np.ndarray:
    if unit.endswith("_g"):
        return (x_si - p_atm) / _SCALE[unit[:-2]]
    return x_si / _SCALE[unit]


def foreign(path: Path, cols: dict, *, names: dict | None = None, delimiter=",", decimal=".", preamble=(),
            fmt=repr, quote=False, trailing="") -> Path:
    names = names or {}
    header = [names.get(k, k) for k in cols]
    def cell(v):
        text = fmt(float(v)) if not isinstance(v, (int, np.integer)) else str(int(v))
        if decimal == ",":
            text = text.replace(".", ",")
        return f'"{text}"' if quote else text
    rows = [delimiter.join(cell(v) for v in row) + trailing for row in zip(*cols.values())]
    path.write_text("".join(p + "\n" for p in preamble) + delimiter.join(header) + trailing + "\n"
                    + "\n".join(rows) + "\n", encoding="utf-8")
    return path


def si_columns(log: Log) -> dict:
    return {"t": log.t, "mode": log.mode, **{v: log.valves[:, k] for k, v in enumerate(VALVE_COLUMNS)},
            "y": log.y, "v": log.v, "pa": log.pa, "pb": log.pb}


# -- units ---------------------------------------------------------------------------------------------
UNIT_CASES = [("t", u) for u in ("s", "ms", "us")] + [("y", u) for u in ("m", "mm", "um")] + \
    [("v", u) for u in ("m/s", "mm/s")] + \
    [("pa", u) for u in ("Pa", "kPa", "MPa", "bar", "psi", "Pa_g", "kPa_g", "MPa_g", "bar_g", "psi_g")]


@pytest.mark.parametrize("key,unit", UNIT_CASES)
def test_every_unit_through_the_cli(tmp_path, capsys, ref, key, unit):
    cols = si_columns(ref)
    p_atm = 98000.0  # not the default: --p-atm must be used
    cols[key] = to_unit(cols[key], unit, p_atm)
    raw = foreign(tmp_path / "raw.csv", cols)
    out = tmp_path / "log.csv"
    code, _, err = run(["import", raw, "--out", out, "--unit", f"{key}={unit}", "--p-atm", p_atm], capsys)
    assert code == 0, err
    got = read_log(out)
    want = getattr(ref, key)
    # full repr precision in the export: one conversion each way, 1e-12 relative; the gauge offset
    # adds 1e-12 of p_atm absolute
    np.testing.assert_allclose(getattr(got, key), want, rtol=1e-12, atol=1e-12 * p_atm)
    for other in ("t", "y", "pa", "pb"):
        if other != key:
            assert np.array_equal(getattr(got, other), getattr(ref, other))
    assert np.array_equal(got.valves, ref.valves) and np.array_equal(got.mode, ref.mode)
    assert f"{key}={key} [{unit}]" in got.meta["source-mapping"]


def test_unknown_unit_and_a_unit_of_the_wrong_kind(tmp_path, capsys, ref):
    raw = foreign(tmp_path / "raw.csv", si_columns(ref))
    code, _, err = run(["import", raw, "--out", tmp_path / "o.csv", "--unit", "pa=bar_G"], capsys)
    line = one_line(err)
    assert code == 2 and f"pneumaopt import {raw}: unknown pressure unit 'bar_G'" in line and "Did you mean 'bar_g'?" in line
    assert "Pa|kPa|MPa|bar|psi" in line
    code, _, err = run(["import", raw, "--out", tmp_path / "o.csv", "--unit", "t=mm"], capsys)
    line = one_line(err)
    assert code == 2 and "unknown time unit 'mm'" in line and "s|ms|us" in line
    code, _, err = run(["import", raw, "--out", tmp_path / "o.csv", "--unit", "mode=1"], capsys)
    assert code == 2 and "'mode' takes no unit" in one_line(err)
    assert not (tmp_path / "o.csv").exists()


# -- layout options ------------------------------------------------------------------------------
NAMES = {"t": "Time [ms]", "mode": "Betriebsart", "y": "Pos (mm)", "v": "Vel", "pa": "P A", "pb": "P B",
         "v1": "DO1", "v2": "DO2", "v3": "DO3", "v4": "DO4"}


def _mapped_flags():
    flags = []
    for k in ("t", "v1", "v2", "v3", "v4", "y", "pa", "pb"):
        flags += ["--column", f"{k}={NAMES[k]}"]
    return flags + ["--unit", "t=ms", "--unit", "y=mm", "--unit", "pa=kPa", "--unit", "pb=kPa"]


def _foreign_cols(ref):
    cols = {"t": ref.t * 1e3, **{v: ref.valves[:, k] for k, v in enumerate(VALVE_COLUMNS)},
            "y": ref.y * 1e3, "pa": ref.pa / 1e3, "pb": ref.pb / 1e3, "Kanal 9": np.full(ref.n, 21.5)}
    return cols


@pytest.mark.parametrize("delimiter,flag,decimal,quote", [(";", ";", ",", False), ("\t", "tab", ".", False),
                                                           (",", ",", ".", True), ("|", "|", ".", False)])
def test_delimiters_decimal_marks_and_quoted_fields(tmp_path, capsys, ref, delimiter, flag, decimal, quote):
    raw = foreign(tmp_path / "raw.csv", _foreign_cols(ref), names=NAMES, delimiter=delimiter, decimal=decimal,
                  quote=quote, fmt=lambda x: f"{x:.9f}", trailing=delimiter if delimiter == ";" else "")
    out = tmp_path / "log.csv"
    code, _, err = run(["import", raw, "--out", out, *_mapped_flags(), "--delimiter", flag, "--decimal", decimal],
                       capsys)
    assert code == 0, err
    got = read_log(out)
    # 9 decimals of ms / mm / kPa: half a unit of the last place
    np.testing.assert_allclose(got.t, ref.t, rtol=0, atol=0.5e-12 + 1e-15)
    np.testing.assert_allclose(got.y, ref.y, rtol=0, atol=0.5e-12 + 1e-15)
    np.testing.assert_allclose(got.pa, ref.pa, rtol=0, atol=0.5e-6 + 1e-9)
    assert np.array_equal(got.valves, ref.valves) and got.mode is None
    assert got.meta["source-unmapped"] == "Kanal 9" and "Kanal 9" not in got.columns


def test_preamble_found_header_and_header_row(tmp_path, capsys, ref):
    pre = ["LabVIEW Measurement", "Operator;Anna: night shift", "", "# rig: B7", "Time [ms];x;y"]
    raw = foreign(tmp_path / "raw.csv", _foreign_cols(ref), names=NAMES, delimiter=";", preamble=pre)
    out = tmp_path / "log.csv"
    # the fifth preamble line has the right delimiter but not every mapped name: it is not the header
    code, text, err = run(["import", raw, "--out", out, *_mapped_flags(), "--delimiter", ";"], capsys)
    assert code == 0, err
    lines = out.read_text().splitlines()
    assert "# source-preamble: LabVIEW Measurement" in lines
    assert "# source-preamble: Operator;Anna: night shift" in lines
    assert "# source-preamble: Time [ms];x;y" in lines
    got = read_log(out)
    assert got.meta["rig"] == "B7" and got.meta["source-header-line"] == "6"
    assert got.meta["source"] == str(raw) and len(got.meta["source-sha256"]) == 64
    assert "header on line 6" in text
    # --header-row names it; a wrong one is refused with the names that line has
    code, _, err = run(["import", raw, "--out", out, *_mapped_flags(), "--delimiter", ";", "--header-row", "6"], capsys)
    assert code == 0, err
    code, _, err = run(["import", raw, "--out", tmp_path / "x.csv", *_mapped_flags(), "--delimiter", ";",
                        "--header-row", "5"], capsys)
    line = one_line(err)
    assert code == 2 and "line 5" in line and "'DO1'" in line and "not found" in line


def test_schema_file_and_flags_override_it(tmp_path, capsys, ref):
    raw = foreign(tmp_path / "raw.csv", _foreign_cols(ref), names=NAMES, delimiter=";", decimal=",")
    schema = tmp_path / "bench.toml"
    schema.write_text('delimiter = ";"\ndecimal = ","\npressure_cutoff = 40.0\n[columns]\n'
                      + "".join(f'{k} = "{NAMES[k]}"\n' for k in ("t", "v1", "v2", "v3", "v4", "y", "pa", "pb"))
                      + '[units]\nt = "ms"\ny = "mm"\npa = "kPa"\npb = "kPa"\n')
    out = tmp_path / "log.csv"
    code, _, err = run(["import", raw, "--schema", schema, "--out", out], capsys)
    assert code == 0, err
    a = read_log(out)
    np.testing.assert_allclose(a.pa, ref.pa, rtol=1e-12)
    assert a.meta["pressure_cutoff_hz"] == "40" and "locked" not in a.meta
    # flags override the schema key by key: pb read from another column in other units
    cols = _foreign_cols(ref)
    cols["P B bar"] = ref.pb / 1e5
    raw2 = foreign(tmp_path / "raw2.csv", cols, names=NAMES, delimiter=";", decimal=",")
    code, _, err = run(["import", raw2, "--schema", schema, "--out", out, "--column", "pb=P B bar", "--unit", "pb=bar",
                        "--pressure-cutoff", "95"], capsys)
    assert code == 0, err
    b = read_log(out)
    np.testing.assert_allclose(b.pb, ref.pb, rtol=1e-12)
    assert b.meta["pressure_cutoff_hz"] == "95"
    assert "pb=P B bar [bar]" in b.meta["source-mapping"] and "P B" in b.meta["source-unmapped"]


def test_encodings(tmp_path, capsys, ref):
    cols = {"t": ref.t, "mode": ref.mode, "y": ref.y, "Temperatur [°C]": np.full(ref.n, 20.5)}
    text = foreign(tmp_path / "u.csv", cols).read_text(encoding="utf-8")
    (tmp_path / "w.csv").write_bytes(text.encode("cp1252"))
    code, _, err = run(["import", tmp_path / "w.csv", "--out", tmp_path / "o.csv"], capsys)
    line = one_line(err)
    assert code == 2 and "not utf-8 text" in line and "--encoding cp1252" in line
    code, _, err = run(["import", tmp_path / "w.csv", "--out", tmp_path / "o.csv", "--encoding", "cp1252"], capsys)
    assert code == 0, err
    assert read_log(tmp_path / "o.csv").meta["source-unmapped"] == "Temperatur [°C]"
    (tmp_path / "b.csv").write_bytes("\ufeff".encode() + text.encode())  # a byte-order mark
    code, _, err = run(["import", tmp_path / "b.csv", "--out", tmp_path / "o.csv"], capsys)
    assert code == 0, err


def test_bad_schema_keys(tmp_path, capsys, ref):
    raw = foreign(tmp_path / "raw.csv", si_columns(ref))
    schema = tmp_path / "s.toml"
    schema.write_text('delimeter = ";"\n')
    code, _, err = run(["import", raw, "--schema", schema, "--out", tmp_path / "o.csv"], capsys)
    assert code == 2 and "unknown key 'delimeter'" in one_line(err) and "'delimiter'" in err


def test_the_shipped_schema_reads_the_shipped_logs_bit_identical(ref):
    settings = load_schema(DATA / "schema_pneumaopt.toml")
    for name in ("bench_valve_locked.csv", "bench_openloop.csv"):
        res = import_log(DATA / name, settings)
        got, want = res.pieces[0].log, read_log(DATA / name)
        a, b = got.to_columns(), want.to_columns()
        assert list(a) == list(b) and all(np.array_equal(a[k], b[k]) for k in a)
        assert {k: got.meta[k] for k in want.meta} == want.meta  # the source's own metadata is kept


# -- time grid -------------------------------------------------------------------------------------
def _jittered(ref, seed=1, amp=0.3e-3):
    rng = np.random.default_rng(seed)
    stamps = ref.t + rng.uniform(-amp, amp, ref.n)
    stamps[0] = ref.t[0]
    return stamps


def test_jitter_is_refused_without_resample_and_gridded_with_it(tmp_path, capsys, ref):
    stamps = _jittered(ref)
    lin = 0.2 + 0.05 * stamps  # a linear signal: linear interpolation must reproduce it exactly
    cols = si_columns(ref)
    cols.update(t=stamps, y=lin)
    raw = foreign(tmp_path / "raw.csv", cols)
    out = tmp_path / "log.csv"
    code, _, err = run(["import", raw, "--out", out], capsys)
    line = one_line(err)
    assert code == 2 and "not uniform" in line and "--resample 0.001" in line and "line " in line
    code, text, err = run(["import", raw, "--out", out, "--resample", "0.001"], capsys)
    assert code == 0, err
    got = read_log(out)
    assert np.allclose(np.diff(got.t), 1e-3, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.y, 0.2 + 0.05 * got.t, rtol=0, atol=1e-14)
    # commands: with the jitter (<= 0.3 ms) below half a period, every row keeps its own slot, so
    # the commands come back exactly as they were on the uniform grid
    n = got.n
    assert got.t[0] == 0.0 and n >= ref.n - 1  # the last stamp may come early: its grid time is not inside
    assert np.array_equal(got.mode, ref.mode[:n]) and np.array_equal(got.valves, ref.valves[:n])
    jitter = np.max(np.abs(np.diff(stamps) - np.median(np.diff(stamps))))
    assert f"largest jitter {jitter:.3g} s" in text
    assert got.meta["resampled"].endswith(f"largest jitter {jitter:.3g} s")


def test_gaps_are_errors_unless_split(tmp_path, capsys, ref):
    keep = np.r_[0:150, 170:260, 300:400]  # gaps of 20 ms and 40 ms (> 5 DT)
    cols = {k: v[keep] for k, v in si_columns(ref).items()}
    raw = foreign(tmp_path / "raw.csv", cols)
    out = tmp_path / "log.csv"
    code, _, err = run(["import", raw, "--out", out, "--resample", "0.001"], capsys)
    line = one_line(err)
    # data row 150 of the file is line 152 (header on line 1)
    assert code == 2 and "line 152" in line and "gap" in line and "--split-gaps" in line and "2 gaps" in line
    code, text, err = run(["import", raw, "--out", out, "--resample", "0.001", "--split-gaps"], capsys)
    assert code == 0, err
    assert not out.exists()
    parts = [read_log(tmp_path / f"log_{k}.csv") for k in (1, 2, 3)]
    assert [p.n for p in parts] == [150, 90, 100]
    assert parts[1].t[0] == pytest.approx(0.170) and parts[2].t[-1] == pytest.approx(0.399)
    assert np.array_equal(parts[1].y, ref.y[170:260])
    assert parts[1].meta["source-lines"].startswith("152-241")
    assert text.count("gap of") == 2


# -- a round trip through a foreign layout ----------------------------------------------------------
def test_round_trip_through_the_twincat_layout(tmp_path, capsys, ref):
    raw = tmp_path / "export.csv"
    raw.write_text(twincat_text(ref, jitter=0.0), encoding="utf-8", newline="")
    out = tmp_path / "back.csv"
    code, _, err = run(["import", raw, "--schema", DATA / "schema_twincat.toml", "--out", out], capsys)
    assert code == 0, err
    got = read_log(out)
    # the export rounds: t to 1e-3 ms, y to 1e-4 mm, gauge pressure to 1e-5 bar; half of each
    np.testing.assert_allclose(got.t, ref.t, rtol=0, atol=0.5e-6 + 1e-12)
    np.testing.assert_allclose(got.y, ref.y, rtol=0, atol=0.5e-7 + 1e-12)
    np.testing.assert_allclose(got.pa, ref.pa, rtol=0, atol=0.5 + 1e-6)
    np.testing.assert_allclose(got.pb, ref.pb, rtol=0, atol=0.5 + 1e-6)
    assert np.array_equal(got.valves, ref.valves)
    assert np.max(np.abs(got.pa - ref.pa)) > 0.01  # the rounding is really there (the check can fail)


def test_shipped_export_is_reproducible_and_imports_to_its_source(tmp_path, capsys):
    source = read_log(DATA / "bench_openloop.csv")
    assert twincat_text(source, source="data/bench_openloop.csv").encode() == \
        (DATA / "bench_export_twincat.csv").read_bytes()
    out = tmp_path / "bench.csv"
    flags = ["--delimiter", ";", "--decimal", ",", "--column", "t=Zeit [ms]", "--unit", "t=ms",
             "--column", "y=Position [mm]", "--unit", "y=mm", "--column", "pa=Druck A [bar]", "--unit", "pa=bar_g",
             "--column", "pb=Druck B [bar]", "--unit", "pb=bar_g", "--p-atm", "100000", "--resample", "0.001",
             "--pressure-cutoff", "95", "--plant", "qi2019"] + \
        sum((["--column", f"v{k}=DO_V{k}"] for k in (1, 2, 3, 4)), [])
    code, _, err = run(["import", DATA / "bench_export_twincat.csv", "--out", out, *flags], capsys)
    assert code == 0, err
    got = read_log(out)
    by_schema = import_log(DATA / "bench_export_twincat.csv", load_schema(DATA / "schema_twincat.toml")).pieces[0].log
    assert np.array_equal(by_schema.pa, got.pa)  # the README's flags and the schema say the same
    i0 = int(round(got.t[0] / 1e-3))
    sl = slice(i0, i0 + got.n)
    # against the source, sampled at the grid: interpolating a 1-kPa-noise signal across a
    # jittered stamp and back costs at most a fraction of a sample step
    assert np.max(np.abs(got.y - source.y[sl])) < 2e-5
    assert np.sqrt(np.mean((got.pa - source.pa[sl]) ** 2)) < 500.0
    assert np.array_equal(got.valves, source.valves[sl])  # the jitter (0.2 ms) is below half a period
    from identification.experiments import experiment_from_log  # identify takes it
    experiment_from_log(got, stroke=0.6)


# -- bad mappings ------------------------------------------------------------------------------------
def test_unknown_source_column_suggests_the_closest(tmp_path, capsys, ref):
    raw = foreign(tmp_path / "raw.csv", _foreign_cols(ref), names=NAMES, delimiter=";", preamble=["Export"])
    flags = _mapped_flags()
    flags[flags.index("t=Time [ms]")] = "t=Time[ms]"
    code, _, err = run(["import", raw, "--out", tmp_path / "o.csv", *flags, "--delimiter", ";"], capsys)
    line = one_line(err)
    assert code == 2 and str(raw) in line and "line 2" in line and "column 'Time[ms]'" in line
    assert "Did you mean 'Time [ms]'?" in line and "--column t='Time [ms]'" in line
    # the wrong delimiter: the header is found nowhere, and the message says which delimiter fits
    code, _, err = run(["import", raw, "--out", tmp_path / "o.csv", *_mapped_flags()], capsys)
    line = one_line(err)
    assert code == 2 and "--delimiter ';'" in line


def test_unknown_log_column(tmp_path, capsys, ref):
    raw = foreign(tmp_path / "raw.csv", si_columns(ref))
    code, _, err = run(["import", raw, "--out", tmp_path / "o.csv", "--column", "pA=pa"], capsys)
    line = one_line(err)
    assert code == 2 and "unknown log column 'pA'" in line and "Did you mean 'pa'?" in line


def test_mode_column_with_a_4(tmp_path, capsys, ref):
    cols = {"t": ref.t, "mode": ref.mode.copy(), "y": ref.y}
    cols["mode"][7] = 4
    raw = foreign(tmp_path / "raw.csv", cols, names={"mode": "Modus"})
    code, _, err = run(["import", raw, "--out", tmp_path / "o.csv", "--column", "mode=Modus"], capsys)
    line = one_line(err)
    # header line 1, data row 7 on line 9
    assert code == 2 and f"{raw}, line 9, column 'Modus'" in line and "(got '4')" in line
    assert "1, 2 or 3" in line and "--column v1=" in line


def test_pressures_that_come_out_nonpositive(tmp_path, capsys, ref):
    cols = si_columns(ref)
    cols["pa"] = to_unit(cols["pa"], "bar_g")  # gauge readings, declared absolute below
    raw = foreign(tmp_path / "raw.csv", cols, fmt=lambda x: f"{x:.5f}")
    code, _, err = run(["import", raw, "--out", tmp_path / "o.csv", "--unit", "pa=bar"], capsys)
    line = one_line(err)
    k = int(np.flatnonzero(np.round(cols["pa"], 5) <= 0)[0])
    assert code == 2 and f"line {k + 2}, column 'pa'" in line and "Pa absolute after conversion from bar" in line
    assert "--unit pa=bar_g" in line
    assert not (tmp_path / "o.csv").exists()


def test_non_numbers_and_decimal_marks(tmp_path, capsys, ref):
    cols = si_columns(ref)
    raw = foreign(tmp_path / "raw.csv", cols, delimiter=";", decimal=",", fmt=lambda x: f"{x:.6f}")
    code, _, err = run(["import", raw, "--out", tmp_path / "o.csv", "--delimiter", ";"], capsys)
    line = one_line(err)
    assert code == 2 and "line 2" in line and "--decimal ','" in line
    code, _, err = run(["import", raw, "--out", tmp_path / "o.csv", "--delimiter", ",", "--decimal", ","], capsys)
    assert code == 2 and "both ','" in one_line(err)


def test_locked_is_recorded_and_refused_when_the_piston_moves(tmp_path, capsys, ref):
    locked = read_log(DATA / "bench_valve_locked.csv")
    raw = foreign(tmp_path / "locked.csv", {k: v[:300] for k, v in locked.to_columns().items()})
    code, _, err = run(["import", raw, "--out", tmp_path / "o.csv", "--locked"], capsys)
    assert code == 0, err
    assert read_log(tmp_path / "o.csv").meta["locked"] == "true"
    raw = foreign(tmp_path / "raw.csv", si_columns(ref))  # the piston starts to move at row 18
    code, _, err = run(["import", raw, "--out", tmp_path / "o.csv", "--locked"], capsys)
    line = one_line(err)
    assert code == 2 and "--locked, but the position moves" in line and "column 'y'" in line


def test_output_validated_against_the_plant_before_it_replaces_the_file(tmp_path, capsys, ref):
    out = tmp_path / "log.csv"
    out.write_text("old\n")
    cols = si_columns(ref)
    cols["y"] = cols["y"] + 0.4  # beyond the lin2021 stroke of 0.1 m
    raw = foreign(tmp_path / "raw.csv", cols)
    code, _, err = run(["import", raw, "--out", out, "--plant", "lin2021"], capsys)
    line = one_line(err)
    assert code == 2 and "would be refused" in line and "outside the stroke" in line
    assert out.read_text() == "old\n" and sorted(p.name for p in tmp_path.iterdir()) == ["log.csv", "raw.csv"]


def test_settings_are_validated():
    with pytest.raises(Exception, match="mapped twice"):
        ImportSettings(columns={"pa": "P", "pb": "P"})
    with pytest.raises(Exception, match="--resample must be a positive"):
        ImportSettings(resample=0.0)
    with pytest.raises(Exception, match="--p-atm is the atmospheric pressure in Pa"):
        ImportSettings(p_atm=1.01325)
    with pytest.raises(Exception, match="--delimiter must be one character"):
        ImportSettings(delimiter=";;")


# -- refusals of the strict reader point to the import ------------------------------------------------
def _refusal(path, **kw) -> str:
    from pneumaopt.errors import LogError
    with pytest.raises(LogError) as err:
        read_log(path, **kw)
    text = str(err.value)
    assert "\n" not in text and str(path) in text
    return text


def test_foreign_layouts_are_refused_with_the_import_that_fits(tmp_path, ref):
    cols = si_columns(ref)
    semi = foreign(tmp_path / "semi.csv", cols, delimiter=";", decimal=",")
    text = _refusal(semi)
    assert "decimal commas" in text and f'"pneumaopt import {semi} --out LOG --delimiter \';\' --decimal \',\'"' in text
    pre = foreign(tmp_path / "pre.csv", cols, preamble=["Exported by LabVIEW", "Operator,me"])
    text = _refusal(pre)
    assert f'"pneumaopt import {pre} --out LOG --header-row 3"' in text and "preamble" in text
    names = {"t": "Time", "y": "Position", "mode": "Mode", "pa": "Pressure A", "pb": "Pressure B"}
    named = foreign(tmp_path / "named.csv", {k: cols[k] for k in ("t", "mode", "y", "pa", "pb")}, names=names)
    text = _refusal(named)
    assert "--column t=Time --column y=Position --column mode=Mode --column pa='Pressure A' " \
           "--column pb='Pressure B'" in text
    jit = foreign(tmp_path / "jit.csv", {**cols, "t": _jittered(ref)})
    text = _refusal(jit)
    assert "not uniform" in text and "--resample 0.001" in text
    mm = foreign(tmp_path / "mm.csv", {**cols, "y": cols["y"] * 1e3})
    text = _refusal(mm, stroke=0.6)
    assert "outside the stroke" in text and f'"pneumaopt import {mm} --out LOG --unit y=mm"' in text
    gauge = foreign(tmp_path / "gauge.csv", {**cols, "pa": cols["pa"] - 101325.0})
    text = _refusal(gauge)
    assert "gauge" in text and "--unit pa=Pa_g --p-atm 101325" in text
    # a refusal that is not about the layout does not advertise the import
    bad = foreign(tmp_path / "bad.csv", {**cols, "mode": np.where(np.arange(ref.n) == 5, 4, cols["mode"])})
    assert "pneumaopt import" not in _refusal(bad)


def test_a_log_in_bar_is_refused_by_identify_not_fitted(tmp_path, capsys, ref):
    cols = si_columns(ref)
    bar = foreign(tmp_path / "bar.csv", {**cols, "pa": cols["pa"] / 1e5, "pb": cols["pb"] / 1e5})
    code, _, err = run(["identify", "--plant", "qi2019", "--log", bar, "--free", "valve", "--out",
                        tmp_path / "fit.toml"], capsys)
    line = one_line(err)
    assert code == 2 and "look like bar" in line and "--unit pa=bar" in line and "far below one atmosphere" in line
    assert not (tmp_path / "fit.toml").exists()


@pytest.mark.parametrize("unit", ["bar", "kPa", "MPa", "psi", "bar_g", "kPa_g", "psi_g"])
def test_the_unit_a_pressure_column_looks_like(ref, unit):
    from pneumaopt.logs import check_plausible, guess_pressure_unit
    from pneumaopt.params import load_plant
    plant = load_plant("qi2019")
    # the whole open-loop run (up to 3.7 bar abs): gauge scales are told apart by how close the run
    # comes to the supply, so a short slice would be ambiguous
    full = read_log(DATA / "bench_openloop.csv").pa
    assert guess_pressure_unit(to_unit(full, unit, plant.p_atm), plant.p_atm, plant.p_supply) == unit
    values = to_unit(ref.pa, unit, plant.p_atm)
    if not unit.endswith("_g"):  # (gauge readings at rest are <= 0: the reader refuses them first)
        with pytest.raises(Exception, match=f"look like {unit}"):
            check_plausible(Log.from_columns({**si_columns(ref), "pa": values}), plant=plant)


def test_pressures_far_above_the_supply(ref):
    from pneumaopt.errors import LogError
    from pneumaopt.logs import check_plausible
    from pneumaopt.params import load_plant
    plant = load_plant("qi2019")
    cols = si_columns(ref)
    with pytest.raises(LogError, match=r"x the plant's supply"):
        check_plausible(Log.from_columns({**cols, "pb": cols["pb"] * 10}), plant=plant)
    notes = check_plausible(Log.from_columns({**cols, "pb": np.r_[cols["pb"][:-1], 1.0e6]}), plant=plant)
    assert len(notes) == 1 and "1.67 x the plant's supply" in notes[0]


def test_the_shipped_logs_and_plants_pass_the_magnitude_rules():
    from pneumaopt.logs import check_plausible
    from pneumaopt.params import load_plant
    from pneumaopt.params.base import check_magnitudes
    plant = load_plant("qi2019")
    for name in ("bench_valve_locked.csv", "bench_openloop.csv", "bench_closedloop.csv"):
        assert check_plausible(read_log(DATA / name, stroke=plant.stroke), plant=plant) == []
    for spec in ("qi2019", "lin2021", DATA / "qi2019.toml", DATA / "lin2021.toml", DATA / "truth_bench.toml"):
        p = load_plant(spec)
        for mass in (0.95, 1.25, 2.14, 3.25, 3.36, 5.25):  # every mass variant of the two papers
            check_magnitudes(p.replace(mass=mass), "test")


@pytest.mark.parametrize("key,value,looks", [("mass", 3360, "grams: 3360 g = 3.36 kg"), ("stroke", 600, "mm: 600 mm = 0.6 m"),
                                             ("area_a", 491, "mm²: 491 mm² = 0.000491 m²"), ("p_atm", 1.0, "bar"),
                                             ("p_supply", 6, "bar: write 600000 Pa")])
def test_a_plant_file_in_other_units_is_refused(tmp_path, capsys, key, value, looks):
    plant = tmp_path / "plant.toml"
    plant.write_text(f'model = "qi2019"\n[parameters]\n{key} = {value}\n')
    code, _, err = run(["simulate", "--plant", plant, "--controller", "smc3", "--duration", "0.01"], capsys)
    line = one_line(err)
    assert code == 2 and str(plant) in line and key in line and f"looks like {looks}" in line


def test_a_mass_in_grams_on_the_command_line(capsys):
    code, _, err = run(["simulate", "--plant", "qi2019", "--controller", "smc3", "--mass", "3360", "--duration", "0.01"],
                       capsys)
    assert code == 2 and "3.36 kg" in one_line(err)
