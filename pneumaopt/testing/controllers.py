"""The controller contract: every registered controller (:data:`pneumaopt.controllers.base.REGISTRY`)."""
from __future__ import annotations

from typing import Mapping

import numpy as np

from ..controllers.base import ControllerConfig, controller_class, parse_controller_toml
from ..errors import ConfigError
from ..params import PlantParameters
from ..simulation import Simulator


def check_quarter_stroke_step(name: str, params: PlantParameters, settings: "Mapping[str, float] | None" = None,
                              *, duration: float = 3.0, tolerance_mm: float = 2.0) -> None:
    """A step from mid-stroke to three quarters of the stroke ends within ``tolerance_mm`` over the
    last 100 ms of ``duration`` s (not just the last sample), with on/off commands, four valves and
    one status per controller step."""
    L = params.stroke
    cls = controller_class(name)
    ctrl = cls(params, cls.settings_cls.from_dict(dict(settings or {})))
    res = Simulator(params).run_closed_loop(ctrl, lambda t: np.full_like(t, 0.75 * L), duration, y0=0.5 * L)
    assert res.success, f"{name} on {params.MODEL}: {res.message}"
    err_mm = np.abs(res.y_ref - res.y)[-100:] * 1e3
    assert err_mm.max() < tolerance_mm, f"{name} on {params.MODEL}: error up to {err_mm.max():.2f} mm at the end"
    assert res.commands.dtype.kind in "iu" and np.isin(res.commands, (0, 1)).all()
    assert res.commands.shape[1] == 4
    assert len(res.statuses) == res.compute_s.size > 0


def check_settings_round_trip(name: str) -> None:
    """A changed value of every setting (one at a time: cross-field rules may forbid some) survives
    a trip through a controller TOML exactly, with its provenance."""
    cls = controller_class(name)
    default = cls.settings_cls()
    changed = {k: (v + 1 if isinstance(v, int) else v * 1.25 + 1e-3) for k, v in default.to_dict().items()}
    variants = [default]
    for key, value in changed.items():
        try:
            variants.append(default.replace(**{key: value}))
        except ConfigError:
            pass
    assert len(variants) > 1, f"{name}: no setting can be changed"
    for s in variants:
        cfg = ControllerConfig(name, s, {"note": "round trip"})
        back = parse_controller_toml(cfg.to_toml(), where="memory")
        assert back.name == name and back.settings == s and back.provenance == {"note": "round trip"}


def check_unknown_setting_rejected(name: str) -> None:
    """A misspelt setting is a :class:`ConfigError` that suggests the right name."""
    cls = controller_class(name)
    key = cls.settings_cls.keys()[0]
    try:
        cls.settings_cls.from_dict({key + "x": 1.0})
    except ConfigError as exc:
        assert "Did you mean" in str(exc), f"{name}: {exc}"
    else:
        raise AssertionError(f"{name}: the unknown setting {key + 'x'!r} was accepted")
