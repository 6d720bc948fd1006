"""What the figures show: a log's error panel, chamber and supply legends, what ran in the title,
hints for mm and bar; the convergence plot's ticks, unit and constraint panels (and how far a run
with no feasible point stayed); the compare figures' labels, error panels and visible curves."""
from __future__ import annotations

import json

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg

from pneumaopt.logs import Log
from pneumaopt.plotting import log_figure, magnitude_hints


def _log(scale_y=1.0, scale_p=1.0, ps=True, meta=None):
    t = np.arange(300) * 1e-3
    cols = {"t": t, "mode": np.where(t < 0.1, 1, 3), "y": scale_y * (0.2 + 0.05 * np.tanh(10 * t)),
            "pa": scale_p * (3e5 + 1e4 * np.sin(t)), "pb": scale_p * np.full_like(t, 2.5e5),
            "y_ref": scale_y * np.full_like(t, 0.25)}
    if ps:
        cols["ps"] = scale_p * np.full_like(t, 6e5)
    return Log.from_columns(cols, meta=meta or {})


def _texts(fig) -> str:
    FigureCanvasAgg(fig).draw()
    out = [t.get_text() for t in fig.findobj(lambda a: hasattr(a, "get_text"))]
    return "\n".join(x for x in out if x)


def test_a_log_figure_has_an_error_panel_chamber_legends_and_what_ran_in_its_title():
    meta = {"controller": "smc3", "settings": json.dumps({"omega": 86.9, "xi": 1.77}), "plant": "qi2019",
            "mass_kg": "2.14", "scenario": "multistep", "duration_s": "1.0", "sensors": "bench", "seed": "3",
            "status": "not settled (mean speed 9 mm/s > 5 mm/s)"}
    fig = log_figure(_log(meta=meta), title="run.csv")
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert labels == ["position [mm]", "error [mm]", "pressure [bar abs]", "valve on"]
    err = fig.axes[1].lines[0].get_ydata()
    assert err[0] == pytest.approx((0.25 - 0.2) * 1e3)                     # y_ref - y in mm
    text = _texts(fig)
    for needle in ("chamber A (pa)", "chamber B (pb)", "supply (ps)", "smc3 (omega 86.9, xi 1.77)",
                   "plant qi2019, 2.14 kg", "scenario multistep (1 s)", "sensors bench (seed 3)", "status: not settled"):
        assert needle in text, needle
    assert "hint" not in text
    no_supply = _texts(log_figure(_log(ps=False)))
    assert "supply (ps)" not in no_supply and "chamber A (pa)" in no_supply


def test_numbers_in_other_units_get_a_hint():
    for scale_y, scale_p, keys, needle in ((1e3, 1.0, ["y"], "look like mm"), (1.0, 1e-5, ["p"], "look like bar"),
                                           (1.0, 1e-3, ["p"], "look like kPa"), (1.0, 1.0, [], "")):
        hints = magnitude_hints(_log(scale_y, scale_p))
        assert sorted(hints) == keys and (not keys or needle in hints[keys[0]])
    log = _log(1e3, 1e-5)
    hints = magnitude_hints(log)
    text = _texts(log_figure(log))
    assert "hint: " + hints["y"] in text and "hint: " + hints["p"] in text


def test_plot_command_says_the_hint_on_stderr(tmp_path, capsys):
    from pneumaopt.cli import main
    from pneumaopt.logs import write_log
    path = write_log(tmp_path / "mm.csv", {k: getattr(_log(1e3), k) for k in ("t", "y", "pa", "pb")}
                     | {"mode": np.where(_log().t < 0.1, 1, 3)})
    assert main(["plot", str(path), "--out", str(tmp_path / "f.png")]) == 0
    err = capsys.readouterr().err
    assert err.startswith(f"warning: {path}: positions up to ") and "look like mm" in err


# ---- the convergence figure --------------------------------------------------------------------------
def _records(feasible: bool):
    recs = []
    for i in range(12):
        sps = 10.0 + i if feasible else 20.0 + abs(i - 7)
        recs.append({"index": i, "status": "ok", "feasible": sps <= 15, "objective": 0.05 * (i + 1) ** 1.5,
                     "violation": max(0.0, sps - 15) / 15, "constraints": {"max(sps) <= 15": sps},
                     "x": {"omega": 50.0 + i, "xi": 1.0, "epsilon": 5e-4}, "wall_s": 0.1, "reason": ""})
    return recs


def _job(tmp_path):
    from test_tuning_helpers import smc3_job
    from tuning import load_job
    return load_job(smc3_job(tmp_path, extra='\n[objective]\nmetric = "itae"\n\n[[constraint]]\nmetric = "sps"\nmax = 15.0\n'))


def test_convergence_figure_ticks_unit_and_constraint_panel(tmp_path):
    from tuning.export import convergence_figure
    fig = convergence_figure(_job(tmp_path), _records(feasible=True))
    FigureCanvasAgg(fig).draw()
    top, cons = fig.axes
    assert top.get_ylabel() == "mean itae [s*mm]" and top.get_yscale() == "log"
    labels = [t.get_text() for t in top.get_yticklabels() if t.get_text()]
    assert labels and all("10^" not in x and "$" not in x for x in labels)   # plain numbers, not 10^x
    assert all(float(t.get_text().replace("\u2212", "-")).is_integer() for t in cons.get_xticklabels() if t.get_text())
    assert cons.get_ylabel() == "max sps [1/s]" and cons.get_xlabel() == "evaluation"
    assert any(line.get_ydata()[0] == 15.0 for line in cons.lines if len(set(line.get_ydata())) == 1)  # the bound
    assert "closest" not in _texts(fig)


def test_convergence_figure_without_a_feasible_point_says_how_far_off(tmp_path):
    from tuning.export import convergence_figure
    text = _texts(convergence_figure(_job(tmp_path), _records(feasible=False)))
    assert "no feasible point" in text
    assert "closest: 20 at evaluation 7, 5 1/s past the bound (33 %)" in text


# ---- the compare figures ------------------------------------------------------------------------------
def test_compare_figure_labels_every_panel_and_keeps_every_curve_visible(tmp_path, monkeypatch):
    from pneumaopt import atomic
    from pneumaopt.compare import _figure
    from pneumaopt.run import run_scenario
    runs = [run_scenario("lin2021", c, "step30", duration=0.3) for c in ("smc-ds", "pid-ds", "pid-pwm")]
    made = []
    monkeypatch.setattr(atomic, "save_figure", lambda fig, path, **k: made.append(fig))
    _figure([("step30", runs), ("again", runs)], tmp_path / "f.png", "title")
    axes = made[0].axes
    assert [a.get_xlabel() for a in axes] == ["time [s]"] * 4                 # every panel, not only the last
    assert [a.get_ylabel() for a in axes[:2]] == ["position [mm]", "error y_ref - y [mm]"]
    ctrl = [ln for ln in axes[0].lines if ln.get_label() != "reference"]
    assert [ln.get_label() for ln in ctrl] == ["SMC-DS", "PID-DS", "PID-PWM"]
    widths = [ln.get_linewidth() for ln in ctrl]
    assert widths == sorted(widths, reverse=True) and len(set(widths)) == 3   # the first drawn is the widest
    assert len({str(ln.get_linestyle()) for ln in ctrl}) == 3
    err = axes[1].lines[0].get_ydata()
    assert err[0] == pytest.approx((runs[0].result.y_ref[0] - runs[0].result.y[0]) * 1e3)
