"""Physics correspondences (thesis fig. 5.1): particles of a simulated pull become
``physics`` matches near the tear; the ``physics`` preset through ``register``; the shipped
fitted material; and ``woolview fit-material`` on a tiny fit."""

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("warp")
pytest.importorskip("cma")

from conftest import synthetic_pair as sample_pair  # noqa: E402
from test_physics_simulate import PULL, synthetic_pair  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from woolview.core.config import preset  # noqa: E402
from woolview.core.types import Matches  # noqa: E402
from woolview.fitting import fit  # noqa: E402
from woolview.physics import RegistrationArrays, parse_pull  # noqa: E402
from woolview.physics.correspond import (  # noqa: E402
    load_material,
    local_stretch,
    physics_correspondences,
    region_pull,
    shipped_material_path,
)
from woolview.physics.material import SimulationParams, load_params  # noqa: E402
from woolview.pipeline import register  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FAST = SimulationParams(solver={"hold_time": 0.05})


def test_local_stretch_of_known_deformations():
    rng = np.random.default_rng(0)
    rest = rng.uniform(0, 100, (400, 2))
    inner = np.nonzero(np.all((rest > 20) & (rest < 80), axis=1))[0]
    stretched = rest * [1.3, 1.0]
    np.testing.assert_allclose(local_stretch(rest, stretched, inner), 1.3, rtol=1e-9)
    a = np.deg2rad(35.0)
    rot = rest @ np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]]) + [50.0, -7.0]
    np.testing.assert_allclose(local_stretch(rest, rot, inner), 1.0, rtol=1e-9)
    alone = local_stretch(rest, rest, inner[:3], radius=1e-3)  # no neighbour that close
    assert np.isnan(alone).all()


@pytest.fixture(scope="module")
def tiny():
    """The simulator tests' ellipse with its right cap cut off; registration matches on
    the left half only, so the torn edge has none (as on real fleeces)."""
    before, after, inside, cut = synthetic_pair()
    ys, xs = np.nonzero(inside & ~cut)
    pick = np.nonzero(xs < 180)[0][::40]
    b = np.column_stack([xs[pick], ys[pick]]).astype(float)
    reg = RegistrationArrays(cut, inside, inside & ~cut, b, b + [10.0, 0.0])
    return before, reg


def _tiny_run(tiny, **kw):
    before, reg = tiny
    args = dict(params=FAST, particles=1500, mm_per_px=2.0, clusters=30, pull=parse_pull(PULL),
                band_px=100.0, min_stretch=0.0, max_damage=1.0, max_travel=1.0, gap_px=15.0,
                spacing_px=6.0)
    args.update(kw)
    return physics_correspondences(before, reg, **args)


def test_particles_near_the_tear_become_physics_matches(tiny):
    from scipy import ndimage
    from scipy.spatial import cKDTree

    _, reg = tiny
    raw = _tiny_run(tiny, anchor_k=0)
    m = raw.matches
    assert len(m) > 20 and set(m.origin) == {"physics"} and (m.weight == 1.0).all()
    dist = ndimage.distance_transform_edt(~reg.removed)
    b = np.round(m.before_xy).astype(int)
    assert (dist[b[:, 1], b[:, 0]] <= 100.0).all()
    d, _ = cKDTree(reg.before_xy).query(m.before_xy)
    assert (d > 15.0).all()  # none where a registration match lies near
    a = np.round(m.after_xy).astype(int)
    assert reg.after_mask[a[:, 1], a[:, 0]].all()
    # unanchored: the after points are the simulated positions of those particles
    sim = raw.simulation
    _, idx = cKDTree(sim.rest_px).query(m.before_xy)
    np.testing.assert_allclose(sim.positions_px(-1)[idx], m.after_xy, atol=1e-9)
    # anchoring adds the registration's motion the simulation lacks (10 px to the right)
    anch = _tiny_run(tiny, anchor_k=4)
    ra = {tuple(p): q for p, q in zip(raw.matches.before_xy, raw.matches.after_xy)}
    shift = np.array([q - ra[tuple(p)] for p, q in zip(anch.matches.before_xy, anch.matches.after_xy)
                      if tuple(p) in ra])
    assert len(shift) > 10 and 3.0 < np.median(shift[:, 0]) < 10.5
    counts = raw.info["counts"]
    assert counts["particles"] >= counts["near_tear"] >= counts["kept"] == len(m)
    tight = _tiny_run(tiny, anchor_k=0, min_stretch=0.5)
    assert len(tight.matches) < len(m)  # the stretch threshold selects


def test_region_pull_holds_the_whole_piece(tiny):
    _, reg = tiny
    pull = region_pull(reg, speed=0.2, inset_px=4.0, m_per_px=0.002)
    assert 2 <= len(pull.grippers) <= 16 and pull.notes["model"] == "region"
    cut = reg.removed
    for g in pull.grippers:
        x, y = g.position
        assert cut[int(y), int(x)]  # every disc on the removed piece
    assert len({g.direction for g in pull.grippers}) == 1
    assert pull.notes["grippers"][0]["core_covered"] > 0.5


@pytest.fixture(scope="module")
def material_file(tmp_path_factory):
    """Weak wool: the held piece tears off and leaves the fleece behind (the defaults'
    wool is strong enough to drag the sample's whole fleece along)."""
    path = tmp_path_factory.mktemp("material") / "material.json"
    path.write_text(SimulationParams(material={"sigma_crit": 50.0},
                                     solver={"hold_time": 0.05}).model_dump_json())
    return path


DENSE_SMALL = {"dense.grid_step": 6, "dense.cover_radius": 8.0, "dense.bin_size": 4,
               "dense.search_radius": 16, "dense.search_step": 2, "dense.seed_rounds": 0}


@pytest.mark.filterwarnings("ignore:dense model was trained")  # half-resolution cells
def test_physics_preset_through_register(material_file):
    sp = sample_pair(0)
    pair = sp.image_pair()
    cfg = preset("physics").with_overrides({
        **DENSE_SMALL, "physics.material_path": str(material_file), "physics.particles": 1500,
        "physics.clusters": 60, "physics.min_stretch": 0.0, "physics.band_px": 150.0,
        "physics.gap_px": 5.0})
    seen = []
    r = register(pair, cfg, progress=lambda s, f: seen.append(s))
    st = r.stages["physics"]
    n = len(r.correspondences.of_origin("physics"))
    assert n == st["matches"] > 0, st
    assert set(r.correspondences.origin) == {"sparse", "dense", "physics"}
    assert st["material"] == str(material_file) and st["pull"]["source"] == "inferred"
    assert "physics" in seen and seen.index("dense") < seen.index("physics") < seen.index("deform")
    assert "physics" in r.timings and r.summary()["counts"]["correspondences_by_origin"]["physics"] == n
    # the result is the fit of its own correspondences, physics ones included
    again = fit(pair, r.correspondences, r.config)
    np.testing.assert_array_equal(again.map_x, r.map_x)
    # the user may drop the physics matches like any other: a zero weight removes them
    dropped = fit(pair, Matches(r.correspondences.before_xy, r.correspondences.after_xy,
                                r.correspondences.score, r.correspondences.origin,
                                np.where(r.correspondences.origin == "physics", 0.0,
                                         r.correspondences.weight)), r.config)
    plain = fit(pair, r.correspondences.of_origin("sparse", "dense"), r.config)
    np.testing.assert_array_equal(dropped.map_x, plain.map_x)


def test_the_shipped_material_loads_from_the_package():
    path = shipped_material_path()
    assert path.parent.name == "resources" and path.parent.parent.name == "woolview"
    params = load_material()
    assert params == load_params(path)
    card = json.loads((path.parent / "physics_material_card.json").read_text())
    assert card["command"].startswith("woolview fit-material ")
    assert card["material"] == "physics_material.json" and card["pairs"]
    for name, value in card["best"]["params"].items():
        assert getattr(params.material, name) == pytest.approx(value)
    pc = preset("physics").physics
    s = card["settings"]
    assert (pc.particles, pc.pull_speed, pc.pull_model, pc.clusters) == (
        s["particles"], s["pull_speed"], s["pull_model"], s["clusters"])
    # the README's evaluation scores fleece02-04 with it: it must never have seen them
    assert not {p.split("/")[0] for p in card["pairs"]} & {"fleece02", "fleece03", "fleece04"}


def test_cli_fit_material_tiny_fit_and_resume(tmp_path):
    from woolview.cli import app

    runner = CliRunner()
    out = tmp_path / "m.json"
    args = ["fit-material", str(ROOT / "sample_data"), "-o", str(out), "--generations", "1",
            "--popsize", "2", "--particles", "600", "--preset", "sparse", "--pull-speed", "0.3",
            "--hold-time", "0.05", "--clusters", "40", "--fit-params", "youngs_modulus,sigma_crit",
            "--workers", "0", "--best-frames", "2", "-q"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    params = load_params(out)
    work = tmp_path / "m_fit"
    assert sorted(p.name for p in work.iterdir()) == [
        "best", "card.json", "cases", "history.csv", "loss.png", "state.json"]
    rows = (work / "history.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 and rows[0].startswith("generation,candidate,loss,ok,youngs_modulus")
    card = json.loads((work / "card.json").read_text())
    assert card["best"]["params"]["youngs_modulus"] == pytest.approx(params.material.youngs_modulus)
    assert card["seconds"]["tasks"] == 3 and card["pairs"] == ["sample_data"]
    assert json.loads((work / "best" / "report.json").read_text())["simulation"]["particles"] > 500
    first = out.read_text()
    again = runner.invoke(app, args)  # resumes: nothing left to simulate, the same material
    assert again.exit_code == 0 and out.read_text() == first
    assert json.loads((work / "card.json").read_text())["seconds"]["tasks"] == 3
    bad = runner.invoke(app, [*args[:2], "--exclude", "sample_data", *args[2:]])
    assert bad.exit_code == 2 and "no training pair left" in bad.output


def test_cli_fit_material_prepare_only_writes_cases_and_no_fit(tmp_path):
    from woolview.cli import app
    from woolview.physics.fit import load_case

    out = tmp_path / "m.json"
    res = CliRunner().invoke(app, ["fit-material", str(ROOT / "sample_data"), "-o", str(out),
                                   "--preset", "sparse", "--particles", "600", "--prepare-only",
                                   "-q"])
    assert res.exit_code == 0, res.output
    work = tmp_path / "m_fit"
    assert sorted(p.name for p in work.iterdir()) == ["cases"] and not out.exists()
    (case_file,) = (work / "cases").iterdir()
    assert str(case_file) in res.output.replace("\n", "")
    case = load_case(case_file)
    assert case.name == "sample_data" and len(case.before_xy) > 0 and case.removed.any()
