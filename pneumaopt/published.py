"""The papers' published numbers, as data with their source.

Qi, Bone & Zhang (2019) Table 2 (SMC3, DVMPC1, DVMPC2 on the rodless cylinder at three masses) and
Lin et al. (2021) Table 3 (SMC-DS, PID-DS, PID-PWM on the single-rod cylinder), with Lin et al.'s
sine-tracking errors and the SMC-DS settings they were obtained with.  They are the papers'
**experiments** (Table 2: means of five runs on the bench; Table 3: means of 20 tests) except the
0.2 Hz sine, which is Lin et al.'s simulation (§3.4).  :mod:`pneumaopt.compare` prints them beside
the simulation; nothing else reads them.
"""
from __future__ import annotations

import types
from typing import Any, Mapping

#: source of :data:`TABLE2_PAPER`
TABLE2_SOURCE = ("Qi, Bone & Zhang 2019, Table 2 'Experimental results': bench experiments on the "
                 "rodless cylinder, averages of five runs, multistep reference (Fig. 3), controllers tuned at "
                 "the nominal 2.14 kg")

#: Qi, Bone & Zhang (2019) Table 2: (controller, total mass [kg]) -> SPS [1/s], RMSE [mm], ITAE [s*mm], SSE [mm], OS [mm]
TABLE2_PAPER: Mapping[tuple[str, float], Mapping[str, float]] = types.MappingProxyType({
    ("smc3", 2.14): {"sps": 7.75, "rmse": 64.7, "itae": 15.81, "sse": 0.876, "os": 8.02},
    ("dvmpc1", 2.14): {"sps": 22.08, "rmse": 51.3, "itae": 7.98, "sse": 1.145, "os": 4.16},
    ("dvmpc2", 2.14): {"sps": 5.70, "rmse": 32.2, "itae": 2.95, "sse": 0.578, "os": 3.78},
    ("smc3", 3.36): {"sps": 7.80, "rmse": 63.3, "itae": 16.99, "sse": 1.637, "os": 12.56},
    ("dvmpc1", 3.36): {"sps": 25.43, "rmse": 51.0, "itae": 9.07, "sse": 1.778, "os": 8.71},
    ("dvmpc2", 3.36): {"sps": 7.25, "rmse": 32.3, "itae": 3.81, "sse": 1.172, "os": 8.11},
    ("smc3", 0.95): {"sps": 7.20, "rmse": 60.9, "itae": 11.71, "sse": 0.326, "os": 1.92},
    ("dvmpc1", 0.95): {"sps": 36.23, "rmse": 48.5, "itae": 6.78, "sse": 0.968, "os": 0.67},
    ("dvmpc2", 0.95): {"sps": 5.15, "rmse": 26.7, "itae": 2.34, "sse": 0.782, "os": 1.03},
})

#: the metrics of Table 2, in the paper's column order
TABLE2_METRICS = ("sps", "rmse", "itae", "sse", "os")

#: source of :data:`TABLE3_PAPER`
TABLE3_SOURCE = ("Lin et al. 2021, Table 3: bench experiments on the single-rod cylinder, averages "
                 "of 20 step tests (Fig. 10), total mass 1.2 kg, settings of §5.1")

#: Lin et al. (2021) Table 3 (step30): controller -> rise time [s], overshoot [%], SSE [mm]
TABLE3_PAPER: Mapping[str, Mapping[str, float]] = types.MappingProxyType({
    "smc-ds": {"rise": 0.31, "os_pct": 0.83, "sse": 0.18},
    "pid-ds": {"rise": 0.35, "os_pct": 3.33, "sse": 0.25},
    "pid-pwm": {"rise": 0.36, "os_pct": 5.57, "sse": 0.28},
})

#: the step metrics of Table 3, in the paper's row order
TABLE3_METRICS = ("rise", "os_pct", "sse")

#: Lin et al.'s (2021) sine numbers: (controller, scenario) -> values [mm] and where they come from
SINE_PAPER: Mapping[tuple[str, str], Mapping[str, Any]] = types.MappingProxyType({
    ("smc-ds", "sine02"): {"max_abs_e": 2.54, "mean_abs_e": 0.97,
                           "note": "Lin et al. 2021, §3.4, simulation (Fig. 7), sigma = 150"},
    ("smc-ds", "sine1"): {"mean_abs_e": 1.68,
                          "note": "Lin et al. 2021, §5.2, experiment (Fig. 12), 0.2 Hz then 1 Hz wave, §5.2 settings"},
})

#: the SMC-DS settings Lin et al. (2021) used for its sines (§3.4: sigma = 150; §5.2)
SINE_PAPER_SETTINGS: Mapping[str, tuple[str, Mapping[str, float]]] = types.MappingProxyType({
    "sine02": ("paper §3.4 (sigma=150)", {"sigma": 150.0}),
    "sine1": ("paper §5.2 (sigma=28, eps=4.5, k=55, e_min=2 mm)",
              {"sigma": 28.0, "eps": 4.5, "k": 55.0, "e_min": 0.002}),
})
