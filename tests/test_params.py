"""Parameter sets: presets, plant files, validation, TOML round trips, the CasADi vector order."""
from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pneumaopt.errors import ConfigError
from pneumaopt.params import (MODELS, Lin2021Parameters, Qi2019Parameters, load_plant, preset_path,
                              read_plant)
from pneumaopt.params.base import parse_plant_toml


def test_presets_are_the_cited_values():
    q = load_plant("qi2019")
    # Qi, Bone & Zhang 2019, Table 1 exactly as printed
    assert (q.area_a, q.area_b, q.stroke, q.mass, q.temperature) == (4.91e-4, 4.91e-4, 0.6, 2.14, 293.0)
    assert (q.p_supply, q.p_atm, q.tau_open, q.tau_close) == (6e5, 1e5, 0.004, 0.001)
    assert (q.c_fill, q.c_dis, q.c_choked) == (1.7e-6, 6.1e-9, 2.65e-8)
    assert (q.fs_pos, q.fs_neg, q.fc_pos, q.fc_neg) == (54, 48, 81, 78)
    assert (q.cv_pos, q.cv_neg, q.vs_pos, q.vs_neg) == (7.9, 23, 0.37, 0.36)
    lin = load_plant("lin2021")
    assert (lin.area_a, lin.area_b, lin.stroke, lin.mass, lin.damping) == (4.53e-4, 4.03e-4, 0.1, 1.2, 46.0)
    assert (lin.cs_rho, lin.b_crit, lin.p_supply, lin.tau_open, lin.tau_close) == (3.4e-9, 0.528, 3e5, 0.005, 0.002)
    assert lin.f_ext == pytest.approx(-lin.p_atm * (lin.area_a - lin.area_b), rel=1e-12)  # same algebra


@pytest.mark.parametrize("name", sorted(MODELS))
def test_shipped_preset_file_matches_the_dataclass(name):
    cls = MODELS[name]
    doc = tomllib.loads(preset_path(name).read_text())
    assert doc["model"] == name
    assert doc["parameters"] == cls().to_dict()


@pytest.mark.parametrize("cls", [Qi2019Parameters, Lin2021Parameters])
def test_every_field_has_unit_and_source(cls):
    for key in cls.keys():
        meta = cls.meta(key)
        assert meta["unit"] and meta["source"] and meta["doc"], key


def test_vector_order_is_the_field_order_and_round_trips():
    q = load_plant("qi2019")
    vec = q.to_vector()
    assert vec.shape == (len(Qi2019Parameters.keys()),)
    assert Qi2019Parameters.keys()[:3] == ("area_a", "area_b", "stroke")
    assert vec[Qi2019Parameters.index("mass")] == 2.14
    assert Qi2019Parameters.from_vector(vec) == q
    with pytest.raises(ConfigError, match="23 entries"):
        Qi2019Parameters.from_vector(vec[:-1])


def test_preset_typo_suggests_the_close_match():
    with pytest.raises(ConfigError, match="Did you mean 'qi2019'"):
        load_plant("qi2091")


def test_plant_file_keys_left_out_take_the_preset(tmp_path):
    f = tmp_path / "heavy.toml"
    f.write_text('model = "qi2019"\n[parameters]\nmass = 3.36\n')
    p = load_plant(f)
    assert p.mass == 3.36 and p.fc_pos == 81.0
    assert read_plant(str(f)).source == str(f)


@pytest.mark.parametrize("text, match", [
    ('model = "qi2019"\n[parameters]\nmas = 3.0\n', "unknown parameter 'mas'.*Did you mean 'mass'"),
    ('model = "qi2091"\n', "unknown model.*Did you mean 'qi2019'"),
    ('[parameters]\nmass = 1.0\n', "missing 'model'"),
    ('model = "qi2019"\n[parameters]\nmass = -1.0\n', "'mass'.*must be > 0"),
    ('model = "qi2019"\n[parameters]\nmass = "heavy"\n', "'mass'.*must be a number"),
    ('model = "qi2019"\n[parameters]\nmass = nan\n', "'mass'.*finite"),
    ('model = "qi2019"\n[parameters]\np_supply = 0.9e5\n', "p_supply.*must exceed p_atm"),
    ('model = "lin2021"\n[parameters]\nb_crit = 1.2\n', "b_crit.*< 1"),
    ('model = "qi2019"\n[parameters\nmass = 1\n', "not valid TOML"),
    ('model = "qi2019"\nextra = 1\n', "unknown top-level key 'extra'"),
    ('model = "qi2019"\n[uncertainty]\nmas = 0.1\n', "unknown key 'mas' in \\[uncertainty\\].*'mass'"),
])
def test_bad_plant_files_give_clear_errors(tmp_path, text, match):
    f = tmp_path / "plant.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=match) as info:
        load_plant(f)
    assert str(f) in str(info.value)


def test_missing_plant_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_plant(tmp_path / "nope.toml")


def test_fitted_tables_are_kept(tmp_path):
    p = load_plant("qi2019").replace(c_fill=1.8e-6)
    text = p.to_toml(uncertainty={"c_fill": 1e-8}, provenance={"fitted_by": "pneumaopt identify"})
    f = tmp_path / "fit.toml"
    f.write_text(text)
    pf = read_plant(f)
    assert pf.parameters == p and pf.uncertainty == {"c_fill": 1e-8}
    assert pf.provenance["fitted_by"] == "pneumaopt identify"


def _values(cls):
    """A hypothesis strategy of valid parameter dicts for ``cls``."""
    fields = {}
    for key in cls.keys():
        meta = cls.meta(key)
        low = meta["low"]
        if low is None:
            fields[key] = st.floats(-1e3, 1e3, allow_nan=False)
        else:
            lo = max(low, 1e-12) if meta["strict"] else low
            fields[key] = st.floats(lo, lo + 1e6, allow_nan=False, allow_infinity=False)
    return st.fixed_dictionaries(fields)


@pytest.mark.parametrize("cls", [Qi2019Parameters, Lin2021Parameters])
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_toml_round_trip_property(cls, data):
    values = data.draw(_values(cls))
    values["p_supply"] = values["p_atm"] + abs(values["p_supply"]) + 1.0
    if cls is Lin2021Parameters:
        values["b_crit"] = min(values["b_crit"], 0.99)
    p = cls(**values)
    back = parse_plant_toml(p.to_toml(), where="memory", registry=MODELS).parameters
    assert back == p  # bit-exact: TOML floats are written with full precision
    assert np.array_equal(back.to_vector(), p.to_vector())
    assert all(math.isfinite(v) for v in back.to_vector())
