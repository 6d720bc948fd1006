"""Profile-likelihood intervals (identification.profile): the interval ends are found by refits
between the bracketing grid points, not by interpolating across a wall, and the figure says what
it shows (the key's unit, refits that did not converge).  Analytic profiles stand in for the refits:
the procedure is the same, and a dense evaluation of the same function is the oracle."""
from __future__ import annotations

import numpy as np
import pytest

from identification import profile as P
from identification.profile import CHI2_95, ProfilePoint, centre, profile_points
from identification.report import profile_figure, unit_text
from pneumaopt.params import Qi2019Parameters

K_HAT, SE = 23.0, 2.0


def _profile(lam, bad=lambda v: False):
    """evaluate() for profile_points from a profile λ(k); counts the refits; ``bad`` marks values
    whose refit "did not converge"."""
    calls = []

    def evaluate(v, warm):
        calls.append(v)
        return ProfilePoint(v, float(lam(v)), "Maximum_Iterations_Exceeded" if bad(v) else "Solve_Succeeded",
                            not bad(v), warm=warm)
    return evaluate, calls


def _dense_ends(lam):
    """The first crossings of the threshold outwards from the estimate on a grid of 1e-4 SE."""
    d = np.linspace(0.0, 8.0, 80001) * SE
    up = d[np.argmax(np.array([lam(K_HAT + x) for x in d]) >= CHI2_95)]
    down = d[np.argmax(np.array([lam(K_HAT - x) for x in d]) >= CHI2_95)]
    return K_HAT - down, K_HAT + up


def _interpolated(row, side):
    """The end the grid alone gives (linear in the signed root between the bracketing grid points)."""
    g = np.array([v for v, r in zip(row["grid"], row["refined"]) if not r])
    s = np.array([x for x, r in zip(row["stat"], row["refined"]) if not r])
    c = int(np.flatnonzero(g == K_HAT)[0])
    t = np.sqrt(CHI2_95)
    idx = range(c - 1, -1, -1) if side < 0 else range(c + 1, g.size)
    prev = c
    for j in idx:
        if s[j] >= CHI2_95:
            a, b = np.sqrt(s[prev]), np.sqrt(s[j])
            return g[prev] + (g[j] - g[prev]) * (t - a) / (b - a)
        prev = j


def steep(v):
    """Quadratic near the estimate; above k̂ + 1.6 SE a refit on another branch (λ ×100, a jump);
    below k̂ − 1 SE a wall rising 1000-fold per standard error (continuous)."""
    d = (v - K_HAT) / SE
    if d > 1.6:
        return 100.0 * d * d
    if d < -1.0:
        return 1000.0 ** (-d - 1.0)
    return d * d


def test_ends_in_steep_regions_are_refined_to_the_dense_evaluation():
    evaluate, calls = _profile(steep)
    row = profile_points(evaluate, K_HAT, SE, 0.0, 100.0, None)
    lo, hi = _dense_ends(steep)                 # k̂ - 1.1949 SE, k̂ + 1.6 SE
    tol = P.END_TOL_SE * SE / 2 + 1e-4 * SE                  # the stated tolerance (+ the dense grid's step)
    assert not row["lower_open"] and not row["upper_open"]
    assert row["lower"] == pytest.approx(lo, abs=tol) and row["upper"] == pytest.approx(hi, abs=tol), (row, lo, hi)
    # the grid alone put both ends far off: interpolation across the wall (0.16 and 0.55 SE)
    assert abs(_interpolated(row, -1) - lo) > 0.1 * SE and abs(_interpolated(row, 1) - hi) > 0.5 * SE
    # the final brackets hold the true ends and are within the tolerance
    for name, end in (("lower", lo), ("upper", hi)):
        a, b = sorted(row[f"{name}_bracket"])
        assert a - 1e-4 * SE <= end <= b + 1e-4 * SE and b - a <= P.END_TOL_SE * SE
    # the refits are part of the profile, marked as such; every point converged here
    n_grid = sum(not r for r in row["refined"]) - 1          # the estimate is no refit
    assert len(calls) == n_grid + sum(row["refined"])
    assert 2 <= sum(row["refined"]) <= 2 * P.MAX_REFINE and all(row["converged"]) and row["note"] == ""
    assert row["grid"] == sorted(row["grid"])


def test_a_quadratic_profile_needs_one_refit_per_end_and_gives_196_se():
    evaluate, calls = _profile(lambda v: ((v - K_HAT) / SE) ** 2)
    row = profile_points(evaluate, K_HAT, SE, 0.0, 100.0, None)
    assert row["lower"] == pytest.approx(K_HAT - 1.959964 * SE, abs=1e-5)   # 1e-5: the 1.959964 printed
    assert row["upper"] == pytest.approx(K_HAT + 1.959964 * SE, abs=1e-5)
    # the secant in sqrt(λ) is exact here: one refit per end, after the grid's 1, 2 and 3 SE (λ 9
    # beyond 1.5 x 3.84 ends a side)
    assert sum(row["refined"]) == 2 and len(calls) == 2 * 3 + 2


def test_non_converged_refits_are_marked_and_an_end_resting_on_one_is_named():
    quad = lambda v: ((v - K_HAT) / SE) ** 2          # noqa: E731
    evaluate, _ = _profile(quad, bad=lambda v: v > K_HAT + 1.5 * SE)
    row = profile_points(evaluate, K_HAT, SE, 0.0, 100.0, None)
    flags = dict(zip(row["grid"], row["converged"]))
    assert not flags[K_HAT + 2 * SE] and flags[K_HAT - 2 * SE] and flags[K_HAT]
    assert "upper end rests on a refit that did not converge" in row["note"]
    assert "lower end" not in row["note"] and "did not converge (marked in the profile)" in row["note"]


def test_an_end_beyond_the_bound_is_open():
    evaluate, _ = _profile(lambda v: 0.01 * ((v - K_HAT) / SE) ** 2)
    row = profile_points(evaluate, K_HAT, SE, K_HAT - 3 * SE, 100.0, None)
    assert row["lower_open"] and row["lower"] is None and row["lower_bracket"] is None
    assert row["upper_open"] and row["upper"] is None                 # λ 0.64 at 8 SE: never crossed
    assert row["grid"][0] == K_HAT - 3 * SE and row["grid"][-1] == K_HAT + P.MAX_STEPS * SE
    assert not any(row["refined"])


def test_the_profile_figure_carries_the_keys_unit_and_marks_what_it_shows():
    evaluate, _ = _profile(steep, bad=lambda v: v <= K_HAT - 2 * SE)
    row = {"key": "cv_neg", "unit": Qi2019Parameters.meta("cv_neg")["unit"], "value": K_HAT, "stderr": SE,
           "threshold": CHI2_95, "quadratic": [0, 0], **profile_points(evaluate, K_HAT, SE, 0.0, 100.0, None)}
    fig = profile_figure(row)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "cv_neg [N·s/m]" and "[SI]" not in ax.get_xlabel()
    labels = [ln.get_label() for ln in ax.get_lines()]
    assert any("did not converge" in lab for lab in labels) and any("refining an interval end" in lab for lab in labels)
    # no line across the wall above k̂ + 1.6 SE: the drawn profile is broken there
    (line,) = [ln for ln in ax.get_lines() if ln.get_label().startswith("profile")]
    x = np.asarray(line.get_xdata(), dtype=float)
    gap = np.flatnonzero(np.isnan(x))
    assert any(x[j - 1] <= K_HAT + 1.6 * SE <= x[j + 1] for j in gap)
    assert unit_text("kg/(Pa*s)") == "kg/(Pa·s)" and unit_text("m^2") == "m²" and unit_text("(m*kg)^0.5") == "(m·kg)^½"


def test_centre_moves_the_brackets_with_the_ends():
    rows = [{"key": "fc_neg", "value": 88.1, "grid": [86.0, 88.1], "stat": [4.0, 0.0], "lower": 86.2,
             "upper": None, "lower_bracket": [86.3, 86.1], "upper_bracket": None, "quadratic": [0, 0]}]
    (a,) = centre(rows, {"fc_neg": 91.5}, {"fc_neg": 1.0})
    assert a["lower"] == pytest.approx(89.6) and a["lower_bracket"] == pytest.approx([89.7, 89.5])
    assert a["upper_bracket"] is None
