"""Tests of pneumaopt.plotting.plot_log."""
from __future__ import annotations

import matplotlib
import numpy as np
import pytest

from pneumaopt.errors import DataError
from pneumaopt.logs import Log, read_log, write_log
from pneumaopt.plotting import _valve_spans, plot_log

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _log(n=400, pressures=True):
    t = np.arange(n) * 1e-3
    mode = np.where(t < 0.1, 1, np.where(t < 0.25, 3, 2))
    kw = dict(pa=2e5 + 1e5 * np.sin(t), pb=2e5 - 5e4 * np.sin(t), ps=np.full(n, 6e5)) if pressures else {}
    return Log(t=t, mode=mode, y=0.3 + 0.01 * np.sin(10 * t), y_ref=np.where(t < 0.2, 0.3, 0.31),
               meta={"title": "test run"}, **kw)


def test_png_is_written(tmp_path):
    backend = matplotlib.get_backend()
    out = plot_log(_log(), tmp_path / "run.png", title="a title")
    assert out == tmp_path / "run.png"
    data = out.read_bytes()
    assert len(data) > 1000
    assert data[:8] == PNG_MAGIC
    assert matplotlib.get_backend() == backend  # the global backend is left alone


def test_pdf_and_svg(tmp_path):
    pdf = plot_log(_log(pressures=False), tmp_path / "run.PDF")
    assert pdf.read_bytes()[:5] == b"%PDF-"
    svg = plot_log(_log(), tmp_path / "run.svg")
    assert b"<svg" in svg.read_bytes()[:1000]


def test_plot_a_log_read_from_file(tmp_path):
    path = write_log(tmp_path / "log.csv", _log(50))
    out = plot_log(read_log(path), tmp_path / "log.png")
    assert out.read_bytes()[:8] == PNG_MAGIC


@pytest.mark.parametrize("name", ["run.txt", "run", "run.csv", "run.jpeg"])
def test_bad_suffix(tmp_path, name):
    with pytest.raises(DataError, match="unsupported figure format") as info:
        plot_log(_log(), tmp_path / name)
    assert ".png, .pdf, .svg" in str(info.value)
    assert not (tmp_path / name).exists()


def test_missing_directory_and_bad_log(tmp_path):
    with pytest.raises(DataError, match="does not exist"):
        plot_log(_log(), tmp_path / "nope" / "run.png")
    with pytest.raises(DataError, match="needs a Log"):
        plot_log({"t": [0, 1]}, tmp_path / "run.png")


def test_valve_spans_follow_the_row_semantics():
    t = np.array([0.0, 0.1, 0.2, 0.3])
    # on in rows 1-2: from t[1] to t[3]; on in the last row: one period past t[-1]
    spans = _valve_spans(t, np.array([0, 1, 1, 0]), 0.1)
    assert spans == [(0.1, pytest.approx(0.2, abs=1e-15))]
    spans = _valve_spans(t, np.array([1, 0, 0, 1]), 0.1)
    assert spans[0] == (0.0, 0.1) and spans[1][0] == 0.3 and spans[1][1] == pytest.approx(0.1, abs=1e-15)
    assert _valve_spans(t, np.zeros(4, dtype=np.int8), 0.1) == []
