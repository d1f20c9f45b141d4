import json

import pytest

from woolview.core.config import PRESETS, RegistrationConfig, load_config, preset
from woolview.core.errors import ConfigError


def test_presets_name_the_thesis_variants():
    rigid = preset("rigid")
    assert (rigid.features.detector, rigid.filter.method, rigid.deform.method) == (
        "sift", "ransac", "affine")
    sparse = preset("sparse")
    assert (sparse.features.detector, sparse.filter.method, sparse.deform.method) == (
        "sift", "arap", "arap")
    assert set(PRESETS) >= {"rigid", "sparse"}


def test_the_flow_preset_is_sparse_with_one_refinement_pass_and_the_gaps_stretch():
    flow, sparse = preset("flow"), preset("sparse")
    assert flow.refine and not sparse.refine and flow.flow.passes == 1
    assert not flow.densify and not flow.simulate
    assert flow.model_dump(exclude={"preset", "refine", "deform"}) == sparse.model_dump(
        exclude={"preset", "refine", "deform"})
    gap = {"tear_gap_stretch", "tear_gap_spread_px"}
    assert flow.deform.model_dump(exclude=gap) == sparse.deform.model_dump(exclude=gap)
    assert sparse.deform.tear_gap_stretch == 1.0 and flow.deform.tear_gap_stretch == 1.5
    assert preset("dense").deform.tear_gap_stretch == 2.0


def test_the_physics_preset_is_dense_with_the_simulation():
    physics, dense = preset("physics"), preset("dense")
    assert physics.simulate and not dense.simulate
    assert physics.model_dump(exclude={"preset", "simulate"}) == dense.model_dump(
        exclude={"preset", "simulate"})
    assert physics.flow.passes == 2


def test_every_preset_has_its_help_in_the_app():
    from woolview.app.help_texts import PRESET_HELP

    assert set(PRESET_HELP) == set(PRESETS)


def test_overrides():
    cfg = preset("sparse", deform__method="ed", features__detector="kaze")
    assert cfg.deform.method == "ed" and cfg.features.detector == "kaze"
    assert cfg.filter.method == "arap"
    cfg2 = cfg.with_overrides({"filter.tau": 0.123})
    assert cfg2.filter.tau == 0.123
    assert cfg.filter.tau == preset("sparse").filter.tau


@pytest.mark.parametrize(
    "overrides,msg",
    [
        ({"deform.method": "magic"}, "deform.method"),
        ({"filter.k": 1}, "filter.k"),
        ({"deform.support_origins": ["gps"]}, "deform.support_origins"),
        ({"nosuch.key": 1}, "unknown configuration section"),
        ({"filter.nosuch": 1}, "unknown configuration key"),
    ],
)
def test_invalid_overrides(overrides, msg):
    with pytest.raises(ConfigError, match=msg):
        preset("sparse").with_overrides(overrides)


@pytest.mark.parametrize(
    "overrides,msg",
    [
        ({"filter.tau": float("inf")}, "finite"),
        ({"deform.tps_smoothing": float("nan")}, "finite"),
        ({"deform.handle_weight": 1e308}, "deform.handle_weight"),
        ({"deform.origin_weights": {"manual": 1e308}}, "origin weights"),
        ({"seed": -1}, "seed"),
        ({"seed": 2**63}, "seed"),
        ({"features.max_features": 2**31}, "max_features"),
        ({"skirting.smooth_radius": 10**6}, "smooth_radius"),
        ({"deform.ed_node_spacing": 1e300}, "ed_node_spacing"),
    ],
)
def test_numbers_are_finite_and_bounded(overrides, msg):
    """Values that used to pass and fail deep inside a stage (issue 11)."""
    with pytest.raises(ConfigError, match=msg):
        preset("sparse").with_overrides(overrides)


def test_json_infinity_is_refused(tmp_path):
    p = tmp_path / "c.json"
    p.write_text(preset("sparse").to_json().replace('"tau": 0.5', '"tau": Infinity'))
    with pytest.raises(ConfigError, match="filter.tau"):
        load_config(p)


def test_unknown_preset():
    with pytest.raises(ConfigError, match="unknown preset"):
        preset("fancy")


def test_json_roundtrip(tmp_path):
    cfg = preset("rigid", seed=3)
    p = tmp_path / "c.json"
    p.write_text(cfg.to_json())
    assert load_config(p) == cfg


def test_load_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ConfigError, match="not valid JSON"):
        load_config(bad)
    with pytest.raises(ConfigError, match="is a folder"):
        load_config(tmp_path)
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps({"deform": {"method": 3}}))
    with pytest.raises(ConfigError, match="deform.method"):
        load_config(wrong)
    arr = tmp_path / "arr.json"
    arr.write_text("[1, 2]")
    with pytest.raises(ConfigError, match="JSON object"):
        load_config(arr)


def test_default_config_is_sparse():
    assert RegistrationConfig().deform.method == "arap"


def test_a_partial_file_applies_over_its_preset(tmp_path):
    p = tmp_path / "c.json"
    p.write_text(json.dumps({"dense": {"threshold": 0.6}, "seed": 4}))
    cfg = load_config(p, "dense")
    assert cfg == preset("dense").with_overrides({"dense.threshold": 0.6, "seed": 4})
    assert cfg.preset == "dense" and cfg.densify and cfg.flow.passes == 2
    # without a preset named anywhere: the sparse preset, not the bare defaults
    assert load_config(p) == preset("sparse").with_overrides({"dense.threshold": 0.6, "seed": 4})
    assert load_config(p).filter.pruned_rounds == PRESETS["sparse"]["filter.pruned_rounds"]
    p.write_text(json.dumps({"preset": "rigid", "deform": {"method": "tps"}}))
    assert load_config(p) == preset("rigid").with_overrides({"deform.method": "tps"})
    assert load_config(p, "rigid").filter.method == "ransac"


def test_a_file_for_another_preset_is_refused(tmp_path):
    p = tmp_path / "c.json"
    p.write_text(preset("sparse").to_json())
    with pytest.raises(ConfigError, match="for preset 'sparse', not 'dense'"):
        load_config(p, "dense")
    assert load_config(p, "sparse") == preset("sparse")


def test_a_partial_file_keeps_the_checks(tmp_path):
    p = tmp_path / "c.json"
    p.write_text(json.dumps({"dense": {"threshold": 2.0}}))
    with pytest.raises(ConfigError, match="dense.threshold"):
        load_config(p, "dense")
    p.write_text(json.dumps({"dense": {"wobble": 1}}))
    with pytest.raises(ConfigError, match="wobble"):
        load_config(p, "dense")
    p.write_text(json.dumps({"preset": "custom", "seed": 1}))  # no known preset: the field defaults
    assert load_config(p).preset == "custom"
    p.write_text(json.dumps({"preset": ["dense"]}))
    with pytest.raises(ConfigError, match="preset"):
        load_config(p)
