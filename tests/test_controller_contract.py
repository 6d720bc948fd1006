"""The closed-loop contract every controller passes, on its paper's plant and on the other one."""
from __future__ import annotations

import numpy as np
import pytest

from pneumaopt.errors import ConfigError
from pneumaopt.controllers.base import REGISTRY, ControllerConfig, controller_class, parse_controller_toml
from pneumaopt.params import load_plant
from pneumaopt.simulation import Simulator

#: settings for a plant the controller's defaults were not tuned for.  DVMPC's horizons are the
#: NOMAD-tuned values of the 0.6 m qi2019 cylinder: one 32 ms block (61 ms for DVMPC1) of a full
#: mode moves the 0.1 m lin2021 piston by ~17 mm, so with the defaults DVMPC2 ends 4.6 mm and
#: DVMPC1 7 mm short on lin2021 (no sequence of such blocks gets closer).  Shorter blocks, scaled
#: to the smaller, faster cylinder, restore the contract.
OTHER_PLANT = {("dvmpc1", "lin2021"): {"n_p": 25}, ("dvmpc2", "lin2021"): {"n_delta": 8}}
CASES = [(name, plant) for name in sorted(REGISTRY) for plant in ("qi2019", "lin2021")]


@pytest.mark.parametrize("name, plant", CASES)
def test_quarter_stroke_step_ends_within_2_mm(name, plant):
    params = load_plant(plant)
    L = params.stroke
    cls = controller_class(name)
    settings = cls.settings_cls.from_dict(OTHER_PLANT.get((name, plant), {}))
    ctrl = cls(params, settings)
    res = Simulator(params).run_closed_loop(ctrl, lambda t: np.full_like(t, 0.75 * L), 3.0, y0=0.5 * L)
    assert res.success
    assert abs(res.x[-1, 0] - 0.75 * L) < 2e-3
    assert res.commands.dtype.kind in "iu" and np.isin(res.commands, (0, 1)).all()
    assert res.commands.shape[1] == 4
    assert len(res.statuses) == res.compute_s.size > 0


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_settings_round_trip_through_toml(name):
    cls = controller_class(name)
    default = cls.settings_cls()
    # a changed value of every setting survives the trip exactly
    changed = {k: (v + 1 if isinstance(v, int) else v * 1.25 + 1e-3) for k, v in default.to_dict().items()}
    variants = [default]
    for key, value in changed.items():  # one setting at a time (cross-field rules may forbid some)
        try:
            variants.append(default.replace(**{key: value}))
        except ConfigError:
            pass
    assert len(variants) > 1
    for s in variants:
        cfg = ControllerConfig(name, s, {"note": "round trip"})
        back = parse_controller_toml(cfg.to_toml(), where="memory")
        assert back.name == name and back.settings == s and back.provenance == {"note": "round trip"}


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_unknown_setting_is_rejected_with_a_suggestion(name):
    cls = controller_class(name)
    key = cls.settings_cls.keys()[0]
    with pytest.raises(ConfigError, match="Did you mean"):
        cls.settings_cls.from_dict({key + "x": 1.0})
