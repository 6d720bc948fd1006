"""The closed-loop contract every controller passes, on its paper's plant and on the other one
(the checks are :mod:`pneumaopt.testing.controllers`, parametrized here over the registry)."""
from __future__ import annotations

import pytest

from pneumaopt.controllers.base import REGISTRY
from pneumaopt.params import load_plant
from pneumaopt.testing.controllers import (check_quarter_stroke_step, check_settings_round_trip,
                                           check_unknown_setting_rejected)

#: settings where the paper's defaults do not meet the contract, with the measured reason.
#: * DVMPC's horizons are the NOMAD-tuned values of the 0.6 m qi2019 cylinder: one 32 ms block (61 ms
#:   for DVMPC1) of a full mode moves the 0.1 m lin2021 piston by ~17 mm, so with the defaults DVMPC2
#:   ends 4.6 mm and DVMPC1 7 mm short on lin2021 (no sequence of such blocks gets closer); shorter
#:   blocks, scaled to the smaller, faster cylinder, restore it.
#: * The PID gains of Lin et al. 2021 (kp 0.22 on the error in mm) were tuned on a bench several times slower
#:   than the lin2021 model: in the model they saturate the PWM duty beyond 4.5 mm (DS beyond 2 mm)
#:   while the piston travels 5-16 mm per 20 ms period, a limit cycle of -23.6..+17.3 mm (PID-PWM) and
#:   -6.7..+3.2 mm (PID-DS) on lin2021 and -7.2..+10.3 mm (PID-PWM) on qi2019.  Gains scaled to the
#:   model's speed (lower kp, no integral term, or more derivative action on the heavier qi2019) settle.
CONTRACT_SETTINGS = {
    ("dvmpc1", "lin2021"): {"n_p": 25},
    ("dvmpc2", "lin2021"): {"n_delta": 8},
    ("pid-pwm", "lin2021"): {"kp": 0.05, "ki": 0.0, "kd": 0.0},
    ("pid-ds", "lin2021"): {"kp": 0.1, "ki": 0.0},
    ("pid-pwm", "qi2019"): {"kd": 0.02},
}
_DS_ON_QI = ("qi2019's balance pressure of a chamber with both valves open sits on the printed flow law's "
             "jump at 0.53*Ps = 3.18e5 Pa, above which filling is 17x slower; T_r <= 13 ms then adds only "
             "~8 kPa (4 N) to the charged chamber, far inside the 54/48 N static friction band: the piston "
             "never moves (measured: 0.0 mm travel, error 150 mm after 3 s), whatever the gains")
CONTRACT_XFAIL = {
    ("smc-ds", "qi2019"): _DS_ON_QI,
    ("pid-ds", "qi2019"): _DS_ON_QI,
    ("relay", "lin2021"): "the relay baseline (not a seed controller) closes both chambers in its dead band; on "
                          "the frictionless lin2021 cylinder the trapped air then pushes the piston towards its "
                          "pressure balance and the relay limit-cycles (measured 4.9-9.4 mm for bands 1-1.5 mm "
                          "and leads 10-80 ms)",
}


#: the MI-MPC reference takes about a second per control step (tests/test_mimpc.py runs it on a
#: short run); the 3 s contract would take an hour
OFFLINE = {"mimpc"}


#: settings variants that run the contract too, as (controller, settings): DVMPC over the seven modes
VARIANTS = {"dvmpc1-7modes": ("dvmpc1", {"modes": 7}), "dvmpc2-7modes": ("dvmpc2", {"modes": 7})}


def _cases():
    for name in sorted(set(REGISTRY) - OFFLINE) + sorted(VARIANTS):
        for plant in ("qi2019", "lin2021"):
            reason = CONTRACT_XFAIL.get((name, plant))
            marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
            yield pytest.param(name, plant, marks=marks, id=f"{name}-{plant}")


@pytest.mark.parametrize("name, plant", list(_cases()))
def test_quarter_stroke_step_ends_within_2_mm(name, plant):
    base, extra = VARIANTS.get(name, (name, {}))
    check_quarter_stroke_step(base, load_plant(plant), {**CONTRACT_SETTINGS.get((base, plant), {}), **extra})


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_settings_round_trip_through_toml(name):
    check_settings_round_trip(name)


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_unknown_setting_is_rejected_with_a_suggestion(name):
    check_unknown_setting_rejected(name)
