"""Honest errors on logs of a plant that is not the fit model (identification.altplant with its
documented departures), and the misfit test the errors rest on."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter

from identification import FitOptions, identify
from identification import altplant as A
from identification.fit import MISFIT_WARN, noise_sd


def _named(res, k):
    return k in res.unidentified or any(k in c["keys"] for c in res.undetermined_combinations)


def test_the_noise_of_a_filtered_pressure_is_read_from_the_signal_itself():
    # a pressure behind a 95 Hz first-order low-pass (steps of 1-4 bar every 20-400 ms, 1 kHz) with
    # 800 Pa of white noise after the filter: the second differences' MAD gives the noise within
    # 5 %, whatever the steps; without the noise, far less than it
    rng = np.random.Generator(np.random.PCG64(5))
    steps = np.repeat(rng.uniform(1e5, 5e5, 60), rng.integers(20, 400, 60))
    a = 1.0 - np.exp(-2 * np.pi * 95.0 * 1e-3)
    p = lfilter([a], [1.0, a - 1.0], steps, zi=[(1.0 - a) * steps[0]])[0]
    assert noise_sd(p + rng.normal(0.0, 800.0, p.size)) == pytest.approx(800.0, rel=0.05)
    assert noise_sd(p) < 100.0
    assert np.isnan(noise_sd(np.zeros(3)))
