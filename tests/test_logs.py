"""Tests of pneumaopt.logs: the strict CSV reader, the lossless writer and the Log object."""
from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pneumaopt import load_plant
from pneumaopt.errors import DataError, LogError
from pneumaopt.logs import (COLUMN_ORDER, MODE_VALVES, Log, modes_to_valves, read_log, valves_to_modes,
                            write_log)

# Two comment lines and a blank line come first, so the header is line 4 and data row k is line 4 + k:
# every line number asserted below counts comments, blanks and the header.
PREAMBLE = "# plant: qi2019\n# operator: test bench\n\n"
HEADER_LINE = 4


def _write(tmp_path, text, name="log.csv", encoding="utf-8"):
    path = tmp_path / name
    path.write_bytes(text.encode(encoding) if isinstance(text, str) else text)
    return path


def _csv(header, rows, preamble=PREAMBLE):
    return preamble + header + "\n" + "".join(r + "\n" for r in rows)


def _rows_ok(n=5, dt=0.001):
    return [f"{k * dt!r},{1 + k % 3},{0.1 + 0.01 * k!r},{2e5 + k!r},{3e5 - k!r}" for k in range(n)]


def _error(path, **kwargs) -> LogError:
    with pytest.raises(LogError) as info:
        read_log(path, **kwargs)
    err = info.value
    assert str(path) in str(err)
    assert err.path == str(path)
    return err


def _data_line(k):
    """File line of data row k (0-based) under PREAMBLE."""
    return HEADER_LINE + 1 + k


# ------------------------------------------------------------------------------------------------
# valid files
# ------------------------------------------------------------------------------------------------
def test_read_valid_mode_file(tmp_path):
    path = _write(tmp_path, _csv("t,mode,y,pa,pb", _rows_ok(6)))
    log = read_log(path, stroke=0.6, require=("y", "pa", "pb"))
    assert log.n == 6
    assert log.period == pytest.approx(1e-3, rel=1e-12)  # same algebra
    assert log.duration == pytest.approx(5e-3, rel=1e-12)
    assert log.has_pressures
    assert log.mode.tolist() == [1, 2, 3, 1, 2, 3]
    assert log.valves.dtype == np.int8 and log.valves.shape == (6, 4)
    assert log.valves.tolist() == [list(MODE_VALVES[m]) for m in [1, 2, 3, 1, 2, 3]]
    assert log.y[2] == 0.1 + 0.01 * 2
    assert log.ps is None and log.y_ref is None and log.v is None
    assert log.meta == {"plant": "qi2019", "operator": "test bench"}
    assert log.path == str(path)
    assert log.columns == ("t", "mode", "v1", "v2", "v3", "v4", "y", "pa", "pb")


def test_mode_to_valves_derivation():
    # the three modes of the papers, then the four single-valve modes (v1, v4, v2, v3 alone)
    assert MODE_VALVES == {1: (1, 0, 0, 1), 2: (0, 1, 1, 0), 3: (0, 0, 0, 0),
                           4: (1, 0, 0, 0), 5: (0, 0, 0, 1), 6: (0, 1, 0, 0), 7: (0, 0, 1, 0)}
    v = modes_to_valves([1, 2, 3, 3])
    assert v.dtype == np.int8
    assert v.tolist() == [[1, 0, 0, 1], [0, 1, 1, 0], [0, 0, 0, 0], [0, 0, 0, 0]]
    assert valves_to_modes(v).tolist() == [1, 2, 3, 3]
    assert valves_to_modes([1, 0, 0, 1]) == 1
    assert valves_to_modes([[1, 0, 1, 0], [0, 0, 0, 0]]) is None  # both supplies open: not a mode
    with pytest.raises(DataError, match="mode must be 1, 2 or 3"):
        modes_to_valves([1, 4])
    with pytest.raises(DataError, match="0 .closed. or 1 .open."):
        valves_to_modes([[1, 0, 0, 2]])
    with pytest.raises(DataError, match="shape"):
        valves_to_modes([1, 0, 0])


def test_valve_file_keeps_mode_none_and_derives_modes(tmp_path):
    rows = ["0,1,0,0,1,0.1", "0.001,0,1,1,0,0.1", "0.002,0,0,0,0,0.1"]
    log = read_log(_write(tmp_path, _csv("t,v1,v2,v3,v4,y", rows)))
    assert log.mode is None
    assert log.modes.tolist() == [1, 2, 3]
    rows = ["0,1,0,1,0,0.1", "0.001,0,1,1,0,0.1"]  # a non-mode pattern is a valid valve log
    log = read_log(_write(tmp_path, _csv("t,v1,v2,v3,v4,y", rows), name="pwm.csv"))
    assert log.mode is None and log.modes is None
    assert log.valves[0].tolist() == [1, 0, 1, 0]


def test_mode_file_derives_valves_and_both_agreeing_is_valid(tmp_path):
    rows = ["0,1,1,0,0,1,0.1", "0.001,2,0,1,1,0,0.1", "0.002,3.0,0,0,0,0,0.1"]
    log = read_log(_write(tmp_path, _csv("t,mode,v1,v2,v3,v4,y", rows)))
    assert log.mode.tolist() == [1, 2, 3]
    assert log.valves.tolist() == [[1, 0, 0, 1], [0, 1, 1, 0], [0, 0, 0, 0]]


def test_extra_columns_are_kept_and_metadata_parsed(tmp_path):
    text = ("# title: step test\n# free text without a colon\n# url: http://example.org/a:b\n"
            "t,mode,y,temperature,v_open1\n0,1,0.1,293.5,0\n# a comment between rows\n"
            "0.001,1,0.2,294,1\n")
    log = read_log(_write(tmp_path, text))
    assert list(log.extra) == ["temperature", "v_open1"]
    assert log.extra["temperature"].tolist() == [293.5, 294.0]
    assert log.meta == {"title": "step test", "url": "http://example.org/a:b"}
    out = write_log(tmp_path / "back.csv", log)
    assert read_log(out) == log


def test_require_empty_allows_command_files_without_position(tmp_path):
    log = read_log(_write(tmp_path, _csv("t,mode", ["0,1", "0.01,2", "0.02,3"])), require=())
    assert log.y is None and log.mode.tolist() == [1, 2, 3]


def test_crlf_bom_spaces_and_blank_lines_are_accepted(tmp_path):
    text = "\ufeff# a: 1\r\nt, mode, y\r\n0, 1, 0.1\r\n\r\n0.001, 2, 0.2\r\n"
    log = read_log(_write(tmp_path, text))
    assert log.y.tolist() == [0.1, 0.2] and log.meta == {"a": "1"}
    # line numbers count CRLF lines and blank lines
    bad = "t,mode,y\r\n0,1,0.1\r\n\r\n0.001,2,oops\r\n"
    assert _error(_write(tmp_path, bad, name="bad.csv")).line == 4


def test_stroke_from_plant_preset(tmp_path):
    path = _write(tmp_path, _csv("t,mode,y", ["0,1,0", "0.001,1,0.6"]))
    assert read_log(path, stroke=load_plant("qi2019").stroke).n == 2


# ------------------------------------------------------------------------------------------------
# bad files: one test per rule
# ------------------------------------------------------------------------------------------------
def test_missing_file(tmp_path):
    err = _error(tmp_path / "nope.csv")
    assert err.line is None and err.column is None
    assert "file not found" in str(err) and "Check the path" in str(err)


def test_directory_is_not_a_file(tmp_path):
    err = _error(tmp_path)
    assert "is a directory" in str(err) and "CSV log file" in str(err)


def test_unreadable_file(tmp_path, monkeypatch):
    path = _write(tmp_path, _csv("t,mode,y", ["0,1,0.1", "0.001,1,0.1"]))

    def deny(self):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(type(path), "read_bytes", deny)
    err = _error(path)
    assert "cannot be read" in str(err) and "Permission denied" in str(err) and "permissions" in err.fix


def test_not_utf8(tmp_path):
    text = _csv("t,mode,y", ["0,1,0.1", "0.001,1,0.1"]).replace("test bench", "b\xe9nch")
    err = _error(_write(tmp_path, text, encoding="latin-1"))
    assert err.line == 2  # the comment line with the Latin-1 byte
    assert "not UTF-8" in err.rule and "0xe9" in err.rule
    assert "Save the file as UTF-8" in err.fix


def test_utf16_is_not_utf8(tmp_path):
    err = _error(_write(tmp_path, _csv("t,mode,y", ["0,1,0.1", "0.001,1,0.1"]), encoding="utf-16"))
    assert "UTF-16" in err.rule and "UTF-8" in err.fix


def test_empty_file(tmp_path):
    err = _error(_write(tmp_path, ""))
    assert err.line is None
    assert err.rule == "file is empty"
    assert "header row" in err.fix and "2 data rows" in err.fix


def test_comments_only_file(tmp_path):
    err = _error(_write(tmp_path, PREAMBLE))
    assert "no header row" in err.rule and "only comment" in err.rule
    assert "header row" in err.fix


def test_header_only(tmp_path):
    err = _error(_write(tmp_path, _csv("t,mode,y", [])))
    assert err.line == HEADER_LINE
    assert "no data rows" in err.rule
    assert "at least 2 data rows" in err.fix and "sampling period" in err.fix


def test_single_data_row(tmp_path):
    err = _error(_write(tmp_path, _csv("t,mode,y", ["0,1,0.1"])))
    assert err.line == _data_line(0)
    assert "only 1 data row" in err.rule and "at least 2" in err.rule and "sampling period" in err.rule
    assert "at least 2 samples" in err.fix


def test_missing_required_columns_are_named_with_the_file_columns(tmp_path):
    path = _write(tmp_path, _csv("t,mode,Y,extra", ["0,1,0.1,0", "0.001,1,0.1,0"]))
    err = _error(path, require=("y", "pa", "pb"))
    assert err.line == HEADER_LINE and err.column == "y"
    assert "missing required columns 'y', 'pa', 'pb'" in err.rule
    assert "the file has 't', 'mode', 'Y', 'extra'" in err.rule
    assert "Add the columns" in err.fix and "case-sensitive" in err.fix and "valve fits" in err.fix


def test_missing_time_column(tmp_path):
    err = _error(_write(tmp_path, _csv("time,mode,y", ["0,1,0.1", "0.001,1,0.1"])))
    assert err.column == "t" and "missing required column 't'" in err.rule


def test_missing_command_columns(tmp_path):
    err = _error(_write(tmp_path, _csv("t,v1,v2,y", ["0,1,0,0.1", "0.001,1,0,0.1"])))
    assert err.line == HEADER_LINE and err.column == "v3"
    assert "need 'mode' or all of 'v1', 'v2', 'v3', 'v4'" in err.rule and "found only 'v1', 'v2'" in err.rule
    assert "Add a 'mode' column" in err.fix and "'v3', 'v4'" in err.fix


def test_incomplete_valve_columns_next_to_mode(tmp_path):
    err = _error(_write(tmp_path, _csv("t,mode,v1,y", ["0,1,1,0.1", "0.001,1,1,0.1"])))
    assert err.line == HEADER_LINE and err.column == "v2"
    assert "incomplete valve columns" in err.rule and "all four valve columns" in err.fix


def test_header_that_is_a_data_row(tmp_path):
    err = _error(_write(tmp_path, _csv("0,1,0.1", ["0.001,1,0.1"])))
    assert err.line == HEADER_LINE and "missing required column" in err.rule
    assert "must be the header row" in err.fix


def test_duplicated_column_names(tmp_path):
    err = _error(_write(tmp_path, _csv("t,mode,y,pa,y", ["0,1,0.1,1e5,0.1", "0.001,1,0.1,1e5,0.1"])))
    assert err.line == HEADER_LINE and err.column == "y"
    assert "duplicated column name" in err.rule and "field 3 and field 5" in err.rule
    assert "Rename or remove one" in err.fix


def test_empty_column_name(tmp_path):
    err = _error(_write(tmp_path, _csv("t,mode,y,", ["0,1,0.1,", "0.001,1,0.1,"])))
    assert err.line == HEADER_LINE and "header field 4 of 4 is empty" in err.rule
    assert "trailing" in err.fix


def test_wrong_number_of_fields(tmp_path):
    rows = _rows_ok(5)
    rows[3] = rows[3] + ",7"
    err = _error(_write(tmp_path, _csv("t,mode,y,pa,pb", rows)))
    assert err.line == _data_line(3) and err.column is None
    assert "wrong number of fields: expected 5" in err.rule and "got 6" in err.rule
    assert err.value == rows[3]
    assert "exactly one value per header column" in err.fix


def test_too_few_fields(tmp_path):
    rows = _rows_ok(5)
    rows[1] = "0.001,2,0.11,200001.0"
    err = _error(_write(tmp_path, _csv("t,mode,y,pa,pb", rows)))
    assert err.line == _data_line(1) and "expected 5" in err.rule and "got 4" in err.rule


def test_non_numeric_cell(tmp_path):
    rows = _rows_ok(5)
    rows[2] = "0.002,3,0.12 m,200002.0,299998.0"
    rows[4] = "0.004,2,abc,200004.0,299996.0"
    err = _error(_write(tmp_path, _csv("t,mode,y,pa,pb", rows)))
    assert err.line == _data_line(2) and err.column == "y" and err.value == "0.12 m"
    assert err.rule == "not a number"
    assert "plain numbers in SI units" in err.fix and "'.' as the decimal separator" in err.fix


def test_non_numeric_first_row_over_columns(tmp_path):
    rows = _rows_ok(5)
    rows[3] = "0.003,x,0.13,200003.0,299997.0"
    rows[2] = "0.002,3,0.12,200002.0,high"
    err = _error(_write(tmp_path, _csv("t,mode,y,pa,pb", rows)))
    assert err.line == _data_line(2) and err.column == "pb" and err.value == "high"


def test_underscore_numbers_are_rejected(tmp_path):
    err = _error(_write(tmp_path, _csv("t,mode,y", ["0,1,0.1", "0.001,1,1_0"])))
    assert err.line == _data_line(1) and err.column == "y" and err.value == "1_0"
    assert err.rule == "not a number"


def test_empty_cell(tmp_path):
    err = _error(_write(tmp_path, _csv("t,mode,y,pa,pb", ["0,1,0.1,1e5,1e5", "0.001,1,,1e5,1e5"])))
    assert err.line == _data_line(1) and err.column == "y" and err.value == ""
    assert "empty cell" in err.rule and "missing values are not allowed" in err.fix


@pytest.mark.parametrize("text", ["nan", "NaN", "inf", "-inf", "1e400"])
def test_nan_and_inf_cells(tmp_path, text):
    rows = _rows_ok(4)
    rows[2] = f"0.002,3,0.12,{text},299998.0"
    err = _error(_write(tmp_path, _csv("t,mode,y,pa,pb", rows)))
    assert err.line == _data_line(2) and err.column == "pa" and err.value == text
    assert "not a finite number" in err.rule and "cut the run" in err.fix


def test_non_increasing_time(tmp_path):
    rows = ["0,1,0.1", "0.001,1,0.1", "0.002,1,0.1", "0.002,1,0.1", "0.003,1,0.1"]
    err = _error(_write(tmp_path, _csv("t,mode,y", rows)))
    assert err.line == _data_line(3) and err.column == "t" and err.value == "0.002"
    assert "time must strictly increase" in err.rule and f"on line {_data_line(2)}" in err.rule
    assert "Sort the rows by time" in err.fix


def test_decreasing_time(tmp_path):
    rows = ["0,1,0.1", "0.001,1,0.1", "0.0005,1,0.1"]
    err = _error(_write(tmp_path, _csv("t,mode,y", rows)))
    assert err.line == _data_line(2) and "strictly increase" in err.rule


def test_non_uniform_time(tmp_path):
    times = [0.0, 0.001, 0.002, 0.003, 0.0041, 0.0051, 0.0061]  # 10 % late step at row 4
    rows = [f"{t!r},1,0.1" for t in times]
    err = _error(_write(tmp_path, _csv("t,mode,y", rows)))
    assert err.line == _data_line(4) and err.column == "t" and err.value == "0.0041"
    assert "time step is not uniform" in err.rule
    assert "dt = 0.0011 s" in err.rule and "expected 0.001 s" in err.rule and "1 %" in err.rule
    assert "uniform time grid" in err.fix


def test_jitter_within_one_percent_is_accepted(tmp_path):
    times = [0.0, 0.001, 0.002005, 0.003, 0.004]  # 0.5 % jitter
    read_log(_write(tmp_path, _csv("t,mode,y", [f"{t!r},1,0.1" for t in times])))


def test_mode_outside_set(tmp_path):
    err = _error(_write(tmp_path, _csv("t,mode,y", ["0,1,0.1", "0.001,2,0.1", "0.002,4,0.1"])))
    assert err.line == _data_line(2) and err.column == "mode" and err.value == "4"
    assert "mode must be 1, 2 or 3" in err.rule and "3 = all closed" in err.fix


def test_mode_not_integer(tmp_path):
    err = _error(_write(tmp_path, _csv("t,mode,y", ["0,1,0.1", "0.001,1.5,0.1"])))
    assert err.line == _data_line(1) and err.column == "mode" and err.value == "1.5"
    assert "mode is not an integer" in err.rule and "Write the mode as 1, 2 or 3" in err.fix


def test_valve_outside_0_1(tmp_path):
    rows = ["0,1,0,0,1,0.1", "0.001,1,0,0,1,0.1", "0.002,0,1,5,0,0.1"]
    err = _error(_write(tmp_path, _csv("t,v1,v2,v3,v4,y", rows)))
    assert err.line == _data_line(2) and err.column == "v3" and err.value == "5"
    assert "valve command must be 0 (closed) or 1 (open)" in err.rule and "0 or 1" in err.fix


def test_mode_and_valves_disagree(tmp_path):
    rows = ["0,1,1,0,0,1,0.1", "0.001,2,0,1,1,0,0.1", "0.002,1,0,1,1,0,0.1"]
    err = _error(_write(tmp_path, _csv("t,mode,v1,v2,v3,v4,y", rows)))
    assert err.line == _data_line(2) and err.column == "mode" and err.value == "1"
    assert "'mode' and 'v1'..'v4' disagree" in err.rule and "1,0,0,1" in err.rule and "0,1,1,0" in err.rule
    assert "keep only one command representation" in err.fix


def test_gauge_pressure(tmp_path):
    rows = ["0,1,0.1,0,0", "0.001,1,0.1,-1500,20000", "0.002,1,0.1,30000,20000"]
    err = _error(_write(tmp_path, _csv("t,mode,y,pa,pb", rows)))
    assert err.line == _data_line(0) and err.column == "pa" and err.value == "0"
    assert "pressure must be > 0 Pa (absolute)" in err.rule
    assert "looks like gauge pressure; add the atmospheric pressure" in err.fix


def test_negative_supply_pressure(tmp_path):
    rows = ["0,1,0.1,1e5,1e5,5e5", "0.001,1,0.1,1e5,1e5,-5e5"]
    err = _error(_write(tmp_path, _csv("t,mode,y,pa,pb,ps", rows)))
    assert err.line == _data_line(1) and err.column == "ps" and err.value == "-5e5"
    assert "looks like gauge pressure" in err.fix


def test_isolated_zero_pressure_in_absolute_log(tmp_path):
    rows = _rows_ok(5)
    rows[3] = "0.003,1,0.13,200003.0,0"
    err = _error(_write(tmp_path, _csv("t,mode,y,pa,pb", rows)))
    assert err.line == _data_line(3) and err.column == "pb"
    assert "must be > 0" in err.rule and "sensor fault" in err.fix


def test_position_outside_stroke(tmp_path):
    rows = ["0,1,0.0", "0.001,1,-0.012", "0.002,1,0.02"]
    err = _error(_write(tmp_path, _csv("t,mode,y", rows)), stroke=0.1)
    assert err.line == _data_line(1) and err.column == "y" and err.value == "-0.012"
    assert "position outside the stroke [0, 0.1] m" in err.rule
    assert "chamber-A end" in err.fix and "mid-stroke coordinate is y - L/2" in err.fix
    assert "L/2 = 0.05 m" in err.fix


def test_position_in_mm(tmp_path):
    err = _error(_write(tmp_path, _csv("t,mode,y", ["0,1,300", "0.001,1,301"])), stroke=0.6)
    assert err.line == _data_line(0) and "divide them by 1000" in err.fix


def test_reference_outside_stroke(tmp_path):
    err = _error(_write(tmp_path, _csv("t,mode,y,y_ref", ["0,1,0.3,0.3", "0.001,1,0.3,0.7"])), stroke=0.6)
    assert err.line == _data_line(1) and err.column == "y_ref"


def test_positions_not_checked_without_stroke(tmp_path):
    assert read_log(_write(tmp_path, _csv("t,mode,y", ["0,1,-0.01", "0.001,1,0.7"]))).n == 2


def test_decimal_commas_semicolon_file(tmp_path):
    rows = ["0;1;0,100;101325", "0,001;1;0,101;101325"]
    err = _error(_write(tmp_path, _csv("t;mode;y;pa", rows)))
    assert err.line == _data_line(0)
    assert "decimal commas found" in err.rule
    assert "export with '.' as the decimal separator and ',' as the field separator" in err.fix


def test_semicolon_separator_without_decimal_commas(tmp_path):
    err = _error(_write(tmp_path, _csv("t;mode;y", ["0;1;1", "1;1;1"])))
    assert err.line == HEADER_LINE and "separated by ';'" in err.rule
    assert "',' as the field separator" in err.fix


def test_decimal_commas_comma_file(tmp_path):
    rows = ["0,000,1,0,100", "0,001,1,0,101", "0,002,2,0,102"]
    err = _error(_write(tmp_path, _csv("t,mode,y", rows)))
    assert err.line == _data_line(0) and err.column is None
    assert "decimal commas found" in err.rule
    assert "xport with '.' as the decimal separator and ',' as the field separator" in err.fix


def test_decimal_commas_quoted(tmp_path):
    err = _error(_write(tmp_path, _csv("t,mode,y", ['0,1,"0,1"', '"0,001",1,"0,1"'])))
    assert err.line == _data_line(0) and "decimal commas found" in err.rule
    assert "'.' as the decimal separator" in err.fix


def test_error_messages_are_distinct(tmp_path):
    """Each rule has its own wording (a catch-all message would fail this)."""
    cases = {
        "empty": "", "header": _csv("t,mode,y", []), "one": _csv("t,mode,y", ["0,1,0.1"]),
        "missing": _csv("t,mode", ["0,1", "1,1"]), "dup": _csv("t,mode,y,y", ["0,1,0,0", "1,1,0,0"]),
        "fields": _csv("t,mode,y", ["0,1,0", "1,1"]), "text": _csv("t,mode,y", ["0,1,0", "1,1,a"]),
        "nan": _csv("t,mode,y", ["0,1,0", "1,1,nan"]), "inc": _csv("t,mode,y", ["0,1,0", "0,1,0"]),
        "uniform": _csv("t,mode,y", ["0,1,0", "1,1,0", "3,1,0"]), "mode": _csv("t,mode,y", ["0,1,0", "1,7,0"]),
        "int": _csv("t,mode,y", ["0,1,0", "1,1.2,0"]),
        "valve": _csv("t,v1,v2,v3,v4,y", ["0,0,0,0,0,0", "1,0,0,0,3,0"]),
        "agree": _csv("t,mode,v1,v2,v3,v4,y", ["0,1,1,0,0,1,0", "1,3,1,0,0,1,0"]),
        "pressure": _csv("t,mode,y,pa", ["0,1,0,-1", "1,1,0,-1"]),
        "decimal": _csv("t;mode;y", ["0;1;0,5", "1;1;0,5"]),
    }
    rules = set()
    for name, text in cases.items():
        rules.add(_error(_write(tmp_path, text, name=f"{name}.csv")).rule.split(":")[0][:30])
    assert len(rules) == len(cases)


# ------------------------------------------------------------------------------------------------
# in-memory logs are validated by the same rules
# ------------------------------------------------------------------------------------------------
def test_log_construction_validates():
    t = np.arange(4) * 0.01
    with pytest.raises(LogError, match="time must strictly increase"):
        Log(t=np.array([0.0, 0.01, 0.01, 0.02]), mode=[1, 1, 1, 1])
    with pytest.raises(LogError, match="mode must be 1, 2 or 3"):
        Log(t=t, mode=[1, 2, 0, 1])
    with pytest.raises(LogError, match="has 3 values but 't' has 4"):
        Log(t=t, mode=[1, 2, 3, 1], y=[0.0, 0.1, 0.2])
    with pytest.raises(LogError, match="neither 'valves' nor 'mode'"):
        Log(t=t)
    with pytest.raises(LogError, match="at least 2 samples"):
        Log(t=[0.0], mode=[1])
    with pytest.raises(LogError, match="name of a standard column"):
        Log(t=t, mode=[1, 1, 1, 1], extra={"pa": np.ones(4)})
    with pytest.raises(LogError, match=r"pressure must be > 0 Pa \(absolute\) \(row 1\)"):
        Log(t=t, mode=[1, 1, 1, 1], pa=[1e5, -1.0, 1e5, 1e5])


def test_log_is_frozen_and_read_only():
    log = Log(t=np.arange(3) * 0.1, mode=np.array([1, 2, 3]), y=np.zeros(3))
    with pytest.raises(Exception):
        log.y = np.ones(3)  # type: ignore[misc]
    with pytest.raises(ValueError):
        log.y[0] = 1.0
    assert log.mode.dtype == np.int64 and log.valves.dtype == np.int8


def test_from_columns_with_stroke_and_require():
    cols = {"t": [0.0, 0.1], "mode": [1, 2], "y": [0.0, 0.7]}
    with pytest.raises(LogError, match="position outside the stroke"):
        Log.from_columns(cols, stroke=0.6)
    with pytest.raises(LogError, match="missing required columns 'pa', 'pb'"):
        Log.from_columns(cols, require=("pa", "pb"))
    assert Log.from_columns(cols).y.tolist() == [0.0, 0.7]


# ------------------------------------------------------------------------------------------------
# writing and round trips
# ------------------------------------------------------------------------------------------------
def test_write_layout_and_exact_round_trip(tmp_path):
    rng = np.random.default_rng(7)
    n = 50
    cols = {"zz_extra": rng.normal(size=n), "y_ref": np.full(n, 0.3), "pb": rng.uniform(1e5, 6e5, n),
            "pa": rng.uniform(1e5, 6e5, n), "v": rng.normal(size=n), "y": rng.uniform(0, 0.6, n),
            "mode": rng.integers(1, 4, n), "t": 0.1 + np.arange(n) * 1e-3}
    path = write_log(tmp_path / "a.csv", cols, meta={"plant": "qi2019", "seed": 7})
    lines = path.read_text().splitlines()
    assert lines[:3] == ["# plant: qi2019", "# seed: 7", "t,mode,v1,v2,v3,v4,y,v,pa,pb,y_ref,zz_extra"]
    first = lines[3].split(",")
    assert first[1] in {"1", "2", "3"} and first[2] in {"0", "1"}  # integers as integers
    assert float(first[6]).hex() == cols["y"][0].hex()  # full precision
    log = read_log(path, stroke=0.6)
    assert log == Log.from_columns(cols, meta={"plant": "qi2019", "seed": "7"})
    for name in ("t", "y", "v", "pa", "pb", "y_ref"):
        assert getattr(log, name).tobytes() == np.asarray(cols[name], dtype=float).tobytes()
    assert log.extra["zz_extra"].tobytes() == cols["zz_extra"].tobytes()
    again = write_log(tmp_path / "b.csv", log)
    assert again.read_text() == path.read_text()
    assert tuple(COLUMN_ORDER) == ("t", "mode", "v1", "v2", "v3", "v4", "y", "v", "pa", "pb", "ps", "y_ref")


def test_write_valve_log_without_mode(tmp_path):
    valves = np.array([[1, 0, 1, 0], [0, 0, 0, 0], [0, 1, 0, 1]])
    log = Log(t=np.array([0.0, 0.5, 1.0]), valves=valves, y=np.array([0.1, 0.2, 0.3]))
    path = write_log(tmp_path / "v.csv", log)
    assert path.read_text().splitlines()[0] == "t,v1,v2,v3,v4,y"
    back = read_log(path)
    assert back == log and back.mode is None


def test_write_rejects_bad_input(tmp_path):
    log = Log(t=np.array([0.0, 0.5]), mode=[1, 2])
    with pytest.raises(DataError, match="directory .* does not exist"):
        write_log(tmp_path / "missing" / "a.csv", log)
    with pytest.raises(DataError, match="metadata key"):
        write_log(tmp_path / "a.csv", log, meta={"a:b": "c"})
    with pytest.raises(DataError, match="line break"):
        write_log(tmp_path / "a.csv", log, meta={"a": "b\nc"})
    with pytest.raises(DataError, match="needs a Log or a mapping"):
        write_log(tmp_path / "a.csv", [1, 2, 3])
    with pytest.raises(LogError, match="not a finite number"):
        write_log(tmp_path / "a.csv", {"t": [0.0, 1.0], "mode": [1, 1], "y": [0.0, float("nan")]})


def test_argument_checks(tmp_path):
    path = _write(tmp_path, _csv("t,mode,y", ["0,1,0.1", "0.001,1,0.1"]))
    with pytest.raises(DataError, match="stroke must be a finite number > 0"):
        read_log(path, stroke=-1.0)
    with pytest.raises(DataError, match="require must be a tuple"):
        read_log(path, require="y")


def test_read_30000_rows_is_fast(tmp_path):
    n = 30_000
    rng = np.random.default_rng(0)
    cols = {"t": np.arange(n) * 1e-3, "mode": rng.integers(1, 4, n), "y": rng.uniform(0, 0.6, n),
            "v": rng.normal(size=n), "pa": rng.uniform(1e5, 6e5, n), "pb": rng.uniform(1e5, 6e5, n),
            "ps": np.full(n, 6e5), "y_ref": np.full(n, 0.3)}
    path = write_log(tmp_path / "big.csv", cols)
    start = time.perf_counter()
    log = read_log(path, stroke=0.6, require=("y", "pa", "pb"))
    elapsed = time.perf_counter() - start
    assert log.n == n
    assert elapsed < 3.0, f"reading {n} rows took {elapsed:.2f} s"  # typically ~0.2 s
    # an error on the last row is still found and located
    text = path.read_text().splitlines()
    text[-1] = text[-1].replace(",", ",x", 1)
    bad = _write(tmp_path, "\n".join(text) + "\n", name="bigbad.csv")
    err = _error(bad)
    assert err.line == len(text) and err.column == "mode"


# ------------------------------------------------------------------------------------------------
# property: any valid log reads back bit-identical
# ------------------------------------------------------------------------------------------------
_finite = st.floats(allow_nan=False, allow_infinity=False)
_meta_text = st.text(st.characters(codec="utf-8", exclude_categories=("Cs", "Cc", "Zl", "Zp")),
                     min_size=1, max_size=12).map(str.strip).filter(bool)


@st.composite
def _logs(draw):
    n = draw(st.integers(2, 25))
    t0 = draw(st.floats(-100.0, 100.0))
    dt = draw(st.floats(1e-4, 1.0))
    t = t0 + np.arange(n) * dt
    kw = {}
    if draw(st.booleans()):
        kw["mode"] = np.array(draw(st.lists(st.integers(1, 3), min_size=n, max_size=n)))
        if draw(st.booleans()):
            kw["valves"] = modes_to_valves(kw["mode"])
    else:
        kw["valves"] = np.array(draw(st.lists(st.lists(st.integers(0, 1), min_size=4, max_size=4),
                                              min_size=n, max_size=n)))
    vec = lambda elems: np.array(draw(st.lists(elems, min_size=n, max_size=n)), dtype=float)  # noqa: E731
    for name in ("y", "v", "y_ref"):
        if draw(st.booleans()):
            kw[name] = vec(_finite)
    for name in ("pa", "pb", "ps"):
        if draw(st.booleans()):
            kw[name] = vec(st.floats(min_value=5e-324, max_value=1e300))
    names = draw(st.lists(st.from_regex(r"[A-Za-z_][A-Za-z0-9_.]{0,8}", fullmatch=True)
                          .filter(lambda s: s not in COLUMN_ORDER), max_size=3, unique=True))
    kw["extra"] = {name: vec(_finite) for name in names}
    kw["meta"] = draw(st.dictionaries(_meta_text.filter(lambda s: ":" not in s), _meta_text, max_size=3))
    return Log(t=t, **kw)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(log=_logs())
def test_round_trip_property(tmp_path, log):
    path = write_log(tmp_path / "prop.csv", log)
    back = read_log(path, require=())
    assert back == log
    assert back.t.tobytes() == log.t.tobytes()
    assert back.valves.tobytes() == log.valves.tobytes()
    assert (back.mode is None) == (log.mode is None)
    assert back.meta == log.meta and list(back.extra) == list(log.extra)
