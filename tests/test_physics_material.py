"""Material and solver parameters: defaults, bounds, JSON in and out."""

import json

import pytest

from woolview.core.errors import ConfigError
from woolview.physics.material import (
    MaterialParams,
    SimulationParams,
    load_params,
    material_params,
    parse_params,
)


def test_defaults_are_valid_and_derived_values_consistent():
    m = MaterialParams()
    assert m.shear_modulus == pytest.approx(m.youngs_modulus / (2 * (1 + m.poisson_ratio)))
    e, nu = m.youngs_modulus, m.poisson_ratio
    assert m.lame_lambda(plane_stress=True) == pytest.approx(e * nu / (1 - nu**2))
    assert m.lame_lambda(plane_stress=False) == pytest.approx(e * nu / ((1 + nu) * (1 - 2 * nu)))
    stiffer = m.model_copy(update={"fibre_scale": 4 * m.fibre_scale})
    assert stiffer.wave_speed(plane_stress=True) > m.wave_speed(plane_stress=True)
    # every field says what it is and in which unit
    for name, info in MaterialParams.model_fields.items():
        assert info.description, name


@pytest.mark.parametrize("key,value,match", [
    ("youngs_modulus", -5.0, "youngs_modulus"),
    ("youngs_modulus", 0.0, "youngs_modulus"),
    ("poisson_ratio", 0.5, "poisson_ratio"),
    ("density", -1.0, "density"),
    ("sigma_crit", 0.0, "sigma_crit"),
    ("alpha", -1.5, "alpha"),
    ("residual", 1.0, "residual"),
    ("eta", 0.0, "eta"),
])
def test_out_of_bounds_values_raise_config_error(key, value, match):
    with pytest.raises(ConfigError, match=match):
        material_params(**{key: value})
    with pytest.raises(ConfigError, match=match):
        parse_params({"material": {key: value}})


def test_unknown_keys_and_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="stiffnes"):
        parse_params({"material": {"stiffnes": 3.0}})
    with pytest.raises(ConfigError, match="not found"):
        load_params(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ConfigError, match="not valid JSON"):
        load_params(bad)
    arr = tmp_path / "arr.json"
    arr.write_text("[1, 2]")
    with pytest.raises(ConfigError, match="JSON object"):
        load_params(arr)


def test_json_round_trip_and_flat_material_file(tmp_path):
    p = SimulationParams(material=MaterialParams(youngs_modulus=1234.0),
                         solver={"cfl": 0.2, "hold_time": 0.0})
    path = tmp_path / "p.json"
    path.write_text(p.model_dump_json())
    assert load_params(path) == p
    flat = tmp_path / "flat.json"  # what a material fit writes
    flat.write_text(json.dumps({"youngs_modulus": 900.0, "sigma_crit": 120.0}))
    q = load_params(flat)
    assert q.material.youngs_modulus == 900.0 and q.material.sigma_crit == 120.0
    assert q.solver == SimulationParams().solver


def test_shipped_files_match_the_code():
    from pathlib import Path

    from woolview.physics.pull import load_pull

    root = Path(__file__).resolve().parents[1] / "resources"
    assert load_params(root / "physics_params.json") == SimulationParams()
    pull = load_pull(root / "physics_pull_example.json")
    pull.check_inside((1028, 2464))  # a pull for the rig's 2464 x 1028 photos
