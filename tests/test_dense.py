"""The sparse-to-dense stage (woolview.dense): features, model files, growth, seeds."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import synthetic_pair
from woolview.core.config import DenseConfig, preset
from woolview.core.errors import Cancelled, ConfigError
from woolview.core.progress import CancelToken
from woolview.core.types import Matches
from woolview.dense import (
    MLPEnsemble,
    MLPWeights,
    classifier_info,
    coverage_mask,
    densify,
    input_vector,
    load_weights,
    neighbour_residuals,
    save_weights,
    shipped_weights_path,
)
from woolview.eval.metrics import sample_map

# half-resolution synthetic pairs (1232 x 514): lengths are half the rig defaults
HALF_RES = dict(grid_step=6, cover_radius=8.0, bin_size=4, search_radius=16, search_step=2,
                seed_spacing=10.0, seed_radius=80, seed_step=4, seed_bin_size=6)


def half_res(**more) -> "RegistrationConfig":  # noqa: F821
    return preset("dense").with_overrides({f"dense.{k}": v for k, v in {**HALF_RES, **more}.items()})


def _rot(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


# --------------------------------------------------------------------------- features


def test_rigid_neighbourhood_has_zero_residual():
    rng = np.random.default_rng(1)
    d1 = rng.uniform(0, 500, (20, 2))
    n1 = d1[:, None, :] + rng.normal(0, 30, (20, 5, 2))
    r = _rot(0.4)
    t = np.array([40.0, -25.0])
    d2 = d1 @ r.T + t
    n2 = n1 @ r.T + t
    res, dist = neighbour_residuals(d1, d2, n1, n2)
    np.testing.assert_allclose(res, 0.0, atol=1e-9)
    x = input_vector(np.zeros(20), d1, d2, n1, n2)
    assert x.shape == (20, 6)
    np.testing.assert_allclose(x[:, 1:], 0.0, atol=1e-6)


def test_residuals_are_ordered_nearest_first():
    d1 = np.zeros(2)
    n1 = np.array([[50.0, 0], [10.0, 0], [0, 30.0], [-20.0, 0], [0, -40.0]])
    n2 = n1.copy()
    n2[0] += [0, 9.0]  # the farthest neighbour is wrong by 9 px
    res, dist = neighbour_residuals(d1, d1, n1, n2)
    np.testing.assert_allclose(dist, [10, 20, 30, 40, 50])
    assert np.argmax(res) == 4
    # with the trimmed fit, the other neighbours keep (almost) zero residual
    assert res[:4].max() < 0.5 < 8.0 < res[4]


def test_displaced_outlier_has_larger_residuals():
    rng = np.random.default_rng(2)
    d1 = rng.uniform(100, 400, (50, 2))
    n1 = d1[:, None, :] + rng.normal(0, 20, (50, 5, 2))
    r = _rot(-0.2)
    d2 = d1 @ r.T + 5
    n2 = n1 @ r.T + 5 + rng.normal(0, 0.5, (50, 5, 2))
    inl = input_vector(np.full(50, 0.2), d1, d2, n1, n2)
    shifted = d2 + rng.normal(0, 1, (50, 2)) * 12
    out = input_vector(np.full(50, 0.2), d1, shifted, n1, n2)
    assert (out[:, 1:].mean(1) > inl[:, 1:].mean(1)).mean() > 0.95
    assert np.all((out[:, 1:] >= 0) & (out[:, 1:] < 1))


# --------------------------------------------------------------------------- model files


def _random_weights(n_inputs: int = 6, seed: int = 0, meta: dict | None = None) -> MLPWeights:
    rng = np.random.default_rng(seed)
    layers = [(rng.normal(0, 0.5, (8, n_inputs)).astype(np.float32), rng.normal(0, 0.1, 8).astype(np.float32)),
              (rng.normal(0, 0.5, (2, 8)).astype(np.float32), rng.normal(0, 0.1, 2).astype(np.float32))]
    return MLPWeights(layers, rng.normal(0, 1, n_inputs).astype(np.float32),
                      rng.uniform(0.5, 2, n_inputs).astype(np.float32), meta or {"k": n_inputs - 1})


def test_model_file_round_trip_needs_no_pickle(tmp_path):
    w = _random_weights(meta={"k": 5, "residual_scale": 12.0})
    path = save_weights(tmp_path / "m.npz", w)
    with np.load(path, allow_pickle=False) as data:  # plain arrays and text only
        assert str(data["format"]) == "woolview-dense-mlp/2"
    back = load_weights(path)
    assert back.meta == {"k": 5, "residual_scale": 12.0}
    x = np.random.default_rng(1).normal(0, 1, (50, 6)).astype(np.float32)
    np.testing.assert_array_equal(back.predict_proba(x), w.predict_proba(x))


def test_ensemble_file_round_trip_gives_the_members_mean(tmp_path):
    members = [_random_weights(seed=s) for s in (1, 2, 3)]
    ens = MLPEnsemble(members, {"k": 5, "residual_scale": 12.0, "members": 3})
    path = save_weights(tmp_path / "e.npz", ens)
    with np.load(path, allow_pickle=False) as data:
        assert str(data["format"]) == "woolview-dense-mlp/3" and int(data["members"]) == 3
    back = load_weights(path)
    assert isinstance(back, MLPEnsemble) and len(back.members) == 3
    assert back.meta == ens.meta and back.n_inputs == 6
    x = np.random.default_rng(4).normal(0, 1, (40, 6)).astype(np.float32)
    each = np.stack([m.predict_proba(x) for m in members])
    np.testing.assert_allclose(back.predict_proba(x), each.mean(0), rtol=1e-5, atol=1e-6)
    # the members disagree, so the mean is none of them
    assert np.abs(each - each.mean(0)).max() > 0.05
    # members of different widths are evaluated one by one
    wide = _random_weights(seed=4)
    wide.layers = [(np.vstack([w, w[:3]]) if i == 0 else np.hstack([w, w[:, :3]]),
                    np.concatenate([b, b[:3]]) if i == 0 else b)
                   for i, (w, b) in enumerate(wide.layers)]
    mixed = MLPEnsemble([members[0], wide], {"k": 5})
    np.testing.assert_allclose(mixed.predict_proba(x),
                               (members[0].predict_proba(x) + wide.predict_proba(x)) / 2,
                               rtol=1e-12)


def test_ensemble_members_must_take_the_same_inputs(tmp_path):
    with pytest.raises(ValueError, match="different numbers of inputs"):
        MLPEnsemble([_random_weights(6), _random_weights(7, meta={"k": 6})])
    with pytest.raises(ValueError, match="at least one member"):
        MLPEnsemble([])
    path = save_weights(tmp_path / "e.npz", MLPEnsemble([_random_weights(seed=1),
                                                         _random_weights(seed=2)], {"k": 5}))
    with np.load(path, allow_pickle=False) as data:
        arrays = {f: data[f] for f in data.files}
    arrays["m1_mean"] = arrays["m1_mean"][:5]  # a member with another width: damaged
    np.savez(path, **arrays)
    with pytest.raises(ConfigError, match="damaged"):
        load_weights(path)
    arrays["members"] = np.array(0)
    np.savez(path, **arrays)
    with pytest.raises(ConfigError, match="0 members"):
        load_weights(path)


def test_a_file_that_is_no_archive_is_refused_without_pickle_advice(tmp_path):
    path = tmp_path / "notes.npz"
    path.write_text("# some notes, not a model\n")
    with pytest.raises(ConfigError, match="it is not an .npz archive") as err:
        load_weights(path)
    assert "pickle" not in str(err.value)


@pytest.mark.parametrize("damage", ["truncated", "foreign", "meta", "shapes", "torch"])
def test_damaged_model_files_give_a_clear_error(tmp_path, damage):
    path = save_weights(tmp_path / "m.npz", _random_weights())
    if damage == "truncated":
        path.write_bytes(path.read_bytes()[:100])
    elif damage == "foreign":
        np.savez(path, a=np.zeros(3))
    elif damage == "meta":
        w = _random_weights()
        arrays = {"format": np.array("woolview-dense-mlp/2"), "meta": np.array("[1, 2]"),
                  "mean": w.mean, "std": w.std, "w0": w.layers[0][0], "b0": w.layers[0][1],
                  "w1": w.layers[1][0], "b1": w.layers[1][1]}
        np.savez(path, **arrays)
    elif damage == "shapes":
        w = _random_weights()
        w.layers[1] = (w.layers[1][0][:, :5], w.layers[1][1])
        save_weights(path, w)
    else:
        path = tmp_path / "m.pt"
        path.write_bytes(b"PK\x03\x04 old torch file")
    with pytest.raises(ConfigError):
        load_weights(path)


def test_shipped_model_is_package_data_and_loads():
    path = shipped_weights_path()
    assert path.is_file() and path.parent.name == "resources" and path.parent.parent.name == "woolview"
    w = load_weights()
    assert w.n_inputs == DenseConfig().k + 1 and path.stat().st_size < 1_000_000
    assert set(w.meta["trained_on"]) >= {"fleece00", "fleece04"}


# --------------------------------------------------------------------------- growth


@pytest.fixture(scope="module")
def dense_run():
    from woolview.pipeline import register

    sp = synthetic_pair(0)
    pair = sp.image_pair()
    r = register(pair, "sparse")
    cfg = half_res()
    calls = []
    res = densify(pair, r.before_mask, r.after_mask, r.matches, config=cfg,
                  progress=lambda stage, f: calls.append((stage, f)))
    return sp, r, cfg.dense, res, calls


@pytest.mark.filterwarnings("ignore:dense model was trained")
def test_densify_adds_accurate_matches_outside_coverage(dense_run):
    sp, r, cfg, res, calls = dense_run
    m = res.matches
    assert res.accepted == len(m) > 200
    assert res.candidates >= res.accepted
    assert set(m.origin) == {"dense"}
    truth = sample_map(sp.map_x, sp.map_y, m.before_xy)
    err = np.linalg.norm(truth - m.after_xy, axis=1)
    precision = float(np.mean(err <= 3.0))
    assert precision > 0.97, f"precision {precision:.3f}"  # ~0.99 on seeds 0-3
    # no added match inside the sparse coverage, all inside the before fleece
    covered, _ = coverage_mask(r.matches.before_xy, sp.shape, cfg.cover_radius)
    b = np.rint(m.before_xy).astype(int)
    assert not covered[b[:, 1], b[:, 0]].any()
    assert r.before_mask[b[:, 1], b[:, 0]].all()
    # probabilities pass the threshold (seeds: theirs); progress reported for the stage
    assert np.all(m.score >= min(cfg.threshold, cfg.seed_threshold))
    assert 1 <= len(res.seeds) <= cfg.seed_rounds
    assert res.summary()["seeds"] == sum(s["seeds"] for s in res.seeds)
    about = res.summary()["classifier"]  # what judged the candidates, for report.json
    assert about == {"model": "shipped", **classifier_info(load_weights())}
    assert about["members"] >= 1 and "fleece00" in about["trained_on"]
    assert res.summary()["seeds_taken"] == sum(s["taken"] for s in res.seeds)
    assert calls[0] == ("dense", 0.0) and calls[-1] == ("dense", 1.0)


@pytest.mark.filterwarnings("ignore:dense model was trained")
def test_densify_cancel():
    from woolview.pipeline import register

    sp = synthetic_pair(0)
    pair = sp.image_pair()
    r = register(pair, "sparse")
    token = CancelToken()
    token.cancel()
    with pytest.raises(Cancelled):
        densify(pair, r.before_mask, r.after_mask, r.matches, config=half_res(), cancel=token)
    # cancelled mid-run, between batches
    seen = []

    def stop() -> bool:
        seen.append(1)
        return len(seen) > 3

    with pytest.raises(Cancelled):
        densify(pair, r.before_mask, r.after_mask, r.matches, config=half_res(batch_size=50),
                cancel=stop)


def test_config_rejects_unknown_fields_and_wrong_k(tmp_path):
    from pydantic import ValidationError

    with pytest.raises(ValidationError):
        DenseConfig(grid_stepp=4)
    path = save_weights(tmp_path / "k3.npz", _random_weights(4, meta={"k": 3}))
    sp = synthetic_pair(0)
    with pytest.raises(ConfigError, match="k=3"):
        densify(sp.image_pair(), sp.before_mask, sp.after_mask,
                Matches(np.zeros((10, 2)), np.zeros((10, 2))),
                config=preset("dense", dense__model_path=path))


# --------------------------------------------------------------------------- seeds


def test_spread_out_keeps_one_point_per_cell():
    from woolview.dense.seeds import spread_out

    a = np.stack(np.meshgrid(np.arange(0, 50, 10), np.arange(0, 50, 10)), -1).reshape(-1, 2)
    sub = spread_out(a, 20)
    assert len(sub) == 9 and len(np.unique(np.floor(a[sub] / 20), axis=0)) == 9
    assert len(spread_out(np.zeros((0, 2)), 5)) == 0


def _seed_case(after_of, tau: float = 0.5, **kwargs):
    import cv2

    from woolview.dense.descriptors import describe, descriptor_field
    from woolview.dense.seeds import wide_seeds

    rng = np.random.default_rng(3)
    tex = cv2.GaussianBlur(rng.uniform(0, 255, (260, 420)).astype(np.float32), (0, 0), 2.0)
    before = np.repeat(tex[..., None], 3, 2).astype(np.uint8)
    pts = np.stack(np.meshgrid(np.arange(120, 220, 12), np.arange(90, 170, 12)), -1).reshape(-1, 2)
    desc = describe(descriptor_field(before, 6), pts)
    after = after_of(before, rng)
    return pts, wide_seeds(descriptor_field(after, 6), desc, pts.astype(float), pts.astype(float),
                           np.ones(after.shape[:2], bool), load_weights(),
                           radius=100, step=4, ratio=0.9, filter_k=8, tau=tau, k=5,
                           threshold=0.5, residual_scale=12.0, **kwargs)


def test_wide_seeds_find_a_flap_that_slid_far():
    shift = np.array([70, -12])
    pts, res = _seed_case(lambda b, rng: np.roll(b, (shift[1], shift[0]), axis=(0, 1)))
    # the prediction is 71 px off: far outside the growth's window, inside the seed window
    assert len(res.index) >= 0.8 * len(pts) and res.searched == len(pts)
    np.testing.assert_allclose(res.after_xy - pts[res.index], np.tile(shift, (len(res.index), 1)),
                               atol=2.0)
    assert (res.prob >= 0.5).all() and res.inputs.shape == (len(res.index), 6)


def test_wide_seeds_reject_unrelated_wool():
    pts, res = _seed_case(lambda b, rng: rng.uniform(0, 255, b.shape).astype(np.uint8))
    assert len(res.index) <= 0.1 * len(pts)


def test_wide_seeds_leave_after_wool_that_other_wool_already_took():
    """Removed wool's wrong candidates land on kept after wool that has its own matches."""
    shift = np.array([70, -12])
    slide = lambda b, rng: np.roll(b, (shift[1], shift[0]), axis=(0, 1))  # noqa: E731
    pts, free = _seed_case(slide, taken_px=48.0)
    assert len(free.index) >= 0.8 * len(pts) and free.taken == 0
    # the flap's after place already shows before wool 200 px to the right
    place = (pts + shift).astype(float)
    other = (place + [200.0, 0.0], place + [3.0, 2.0])
    _, res = _seed_case(slide, taken=other, taken_px=48.0)
    assert len(res.index) == 0 and res.rigid == free.rigid and res.taken == len(free.index)
    _, off = _seed_case(slide, taken=other, taken_px=0.0)
    np.testing.assert_array_equal(off.index, free.index)
    # matches of the flap's own wool take nothing from it
    own = (pts.astype(float) + [4.0, 0.0], place + [4.0, 0.0])
    _, same = _seed_case(slide, taken=own, taken_px=48.0)
    np.testing.assert_array_equal(same.index, free.index)
    # matches of other wool beside the flap's edge take only the seeds beside them
    ys = np.arange(place[:, 1].min() - 20, place[:, 1].max() + 20, 10.0)
    beside_a = np.stack([np.full(len(ys), place[:, 0].min() - 30), ys], 1)
    beside = (beside_a + [-150.0, 0.0], beside_a)
    _, res = _seed_case(slide, taken=beside, taken_px=48.0)
    clear = np.linalg.norm(free.after_xy[:, None] - beside_a[None], axis=2).min(1) > 48
    assert clear.sum() >= 0.5 * len(free.index)
    assert set(free.index[clear]) <= set(res.index) < set(free.index)


def test_rigidity_filters_off_with_tau_zero():
    """``post_filter_tau=0`` is documented as off: the seeds' filter is left out too."""
    shift = np.array([70, -12])
    slide = lambda b, rng: np.roll(b, (shift[1], shift[0]), axis=(0, 1))  # noqa: E731
    pts, res = _seed_case(slide)
    _, off = _seed_case(slide, tau=0.0)
    assert off.rigid == off.distinctive >= res.rigid
    np.testing.assert_allclose(off.after_xy - pts[off.index],
                               np.tile(shift, (len(off.index), 1)), atol=2.0)


def test_saving_a_model_is_atomic(tmp_path, monkeypatch):
    """A save that fails half-way leaves the previous model byte for byte, and no stray file."""
    import os

    path = save_weights(tmp_path / "m.npz", _random_weights(seed=1))
    before = path.read_bytes()

    def broken(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken)
    with pytest.raises(OSError, match="disk full"):
        save_weights(path, _random_weights(seed=2))
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.npz"]


def test_inference_imports_no_torch():
    import subprocess
    import sys

    code = ("import sys; sys.modules['torch'] = None\n"
            "from woolview.dense import load_weights, densify\n"
            "import woolview.pipeline, woolview.fitting\n"
            "assert load_weights().n_inputs == 6\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr


def _turned_image(image: np.ndarray, degrees: float) -> tuple[np.ndarray, np.ndarray]:
    """``image`` turned by ``degrees`` about its centre (x towards y), and the 2 x 3 map."""
    import cv2

    h, w = image.shape[:2]
    th = np.radians(degrees)
    m = np.zeros((2, 3))
    m[:, :2] = _rot(th)
    centre = np.array([w / 2.0, h / 2.0])
    m[:, 2] = centre - m[:, :2] @ centre
    return cv2.warpAffine(image, m, (w, h), flags=cv2.INTER_CUBIC), m


def test_turned_descriptors_match_the_upright_ones_of_turned_wool():
    from woolview.dense.descriptors import describe, describe_turned, descriptor_field

    sp = synthetic_pair(0)
    image = sp.before
    f = descriptor_field(image, 4)
    pts = np.argwhere(sp.before_mask[150:350, 450:750])[::97][:, ::-1] + [450.0, 150.0]
    np.testing.assert_allclose(describe_turned(f, pts, 0.0), describe(f, pts), atol=1e-6)
    for degrees in (-40.0, 25.0, 90.0):
        turned, m = _turned_image(image, degrees)
        q = pts @ m[:, :2].T + m[:, 2]
        upright = describe(descriptor_field(turned, 4), q)
        dist_turned = np.linalg.norm(describe_turned(f, pts, np.radians(degrees)) - upright, axis=1)
        dist_plain = np.linalg.norm(describe(f, pts) - upright, axis=1)
        assert np.median(dist_turned) < 0.5 * np.median(dist_plain), degrees


@pytest.mark.filterwarnings("ignore:dense model was trained")
def test_densify_turns_descriptors_with_wool_that_rotated():
    from woolview.core.types import ImagePair
    from woolview.pipeline import register

    sp = synthetic_pair(0)
    after, m = _turned_image(sp.before, 30.0)
    import cv2

    after_mask = cv2.warpAffine(sp.before_mask.astype(np.uint8), m, sp.before_mask.shape[::-1],
                                flags=cv2.INTER_NEAREST) > 0
    pair = ImagePair(sp.before, after, name="turned")
    r = register(pair, "sparse")
    runs = {}
    for turn in (180.0, 10.0):
        res = densify(pair, r.before_mask, after_mask, r.matches, config=half_res(turn_deg=turn))
        truth = res.matches.before_xy @ m[:, :2].T + m[:, 2]
        err = np.linalg.norm(truth - res.matches.after_xy, axis=1)
        runs[turn] = (len(err), float(np.mean(err <= 3.0)))
    (n_upright, _), (n_turned, precision) = runs[180.0], runs[10.0]
    assert precision > 0.97
    assert n_turned > 1.5 * n_upright, runs


def test_neighbour_angle_only_where_the_neighbours_agree():
    from woolview.dense.growth import TURN_MAX_RMS, _local_rigid

    rng = np.random.default_rng(4)
    n1 = rng.uniform(-20, 20, (2, 5, 2)) + 100.0
    rot = _rot(np.radians(25.0))
    n2 = (n1 - 100.0) @ rot.T + 300.0
    n2[1, 0] += (30.0, -25.0)  # one wrong neighbour match
    d1 = np.full((2, 2), 100.0)
    centres, angle = _local_rigid(d1, n1, n2)
    np.testing.assert_allclose(centres[0], [300.0, 300.0], atol=1e-9)
    np.testing.assert_allclose(np.degrees(angle[0]), 25.0, atol=1e-9)
    assert angle[1] == 0.0 and TURN_MAX_RMS < 10.0


# --------------------------------------------------------------------------- the search loop


@pytest.fixture(scope="module")
def search_case():
    """An after descriptor field, before descriptors from another photo, window centres
    partly off the photo and an allowed mask with holes."""
    from woolview.dense.candidates import _valid, window_offsets
    from woolview.dense.descriptors import describe, descriptor_field

    rng = np.random.default_rng(7)
    after = (rng.random((120, 160, 3)) * 255).astype(np.uint8)
    field = descriptor_field(after, bin_size=4)
    other = descriptor_field((rng.random((120, 160, 3)) * 255).astype(np.uint8), bin_size=4)
    desc = describe(other, rng.integers(10, 110, (37, 2)).astype(np.float64))
    centres = np.column_stack([rng.integers(-10, 170, 37), rng.integers(-10, 130, 37)])
    window = window_offsets(12, 2)
    allowed = rng.random((120, 160)) < 0.8
    pos = centres[:, None, :] + window[None]
    return field, desc.astype(np.float32), centres.astype(np.int64), window, allowed, \
        pos, _valid(pos, allowed)


def test_search_loop_gives_the_numpy_distances(search_case):
    from woolview.dense.candidates import _distances, window_distances

    field, desc, centres, window, allowed, pos, valid = search_case
    got = window_distances(field, desc, centres, window, allowed)
    want = _distances(field, desc, pos, valid)
    assert got.shape == want.shape == (37, len(window))
    assert np.array_equal(np.isinf(got), np.isinf(want)) and np.isfinite(got).mean() > 0.5
    np.testing.assert_allclose(got[np.isfinite(got)], want[np.isfinite(want)], atol=2e-6)


def test_search_loop_same_bits_on_any_number_of_threads(search_case):
    """Rows go to numba's threads; one thread, all of them, and four callers at once
    (one search at a time: :func:`woolview.dense._kernels.search`) give the same
    bits."""
    from concurrent.futures import ThreadPoolExecutor

    import numba

    from woolview.dense.candidates import window_distances

    field, desc, centres, window, allowed = search_case[:5]
    every = window_distances(field, desc, centres, window, allowed)
    n = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        one = window_distances(field, desc, centres, window, allowed)
    finally:
        numba.set_num_threads(n)
    assert np.array_equal(one, every)
    with ThreadPoolExecutor(4) as pool:
        runs = list(pool.map(lambda _: window_distances(field, desc, centres, window, allowed),
                             range(8)))
    assert all(np.array_equal(r, every) for r in runs)


def test_concurrent_searches_on_numbas_fallback_thread_pool():
    """numba's ``workqueue`` pool (the one left where neither TBB nor OpenMP loads) ends
    the process when two threads enter it at once; the search lets one in at a time,
    so eight searches from four threads finish there, each with the lone search's bits."""
    import os

    from tests.helpers import fresh_python

    code = (
        "import numpy as np, numba\n"
        "from concurrent.futures import ThreadPoolExecutor\n"
        "from woolview.dense import _kernels as K\n"
        "rng = np.random.default_rng(0)\n"
        "args = (rng.random((60, 90, 8), dtype=np.float32),\n"
        "        rng.integers(-6, 7, (16, 2)).astype(np.int64),\n"
        "        rng.random(16).astype(np.float32), rng.random((300, 128), dtype=np.float32),\n"
        "        np.column_stack([rng.integers(0, 90, 300), rng.integers(0, 60, 300)]),\n"
        "        np.column_stack([np.repeat(np.arange(-4, 5, 2), 5),\n"
        "                         np.tile(np.arange(-4, 5, 2), 5)]).astype(np.int64),\n"
        "        np.ones((60, 90), np.bool_))\n"
        "ref = K.search(*args)\n"
        "with ThreadPoolExecutor(4) as pool:\n"
        "    runs = list(pool.map(lambda _: K.search(*args), range(8)))\n"
        "print(numba.threading_layer(), all(np.array_equal(r, ref) for r in runs))\n"
    )
    env = {**os.environ, "NUMBA_THREADING_LAYER": "workqueue", "NUMBA_NUM_THREADS": "2"}
    assert fresh_python(code, env) == ["workqueue", "True"]


def test_distinctive_compares_the_chosen_candidate_with_the_others():
    from woolview.dense.candidates import distinctive

    inf = np.inf
    e = np.array([[0.30, 0.60, 0.70],   # clearly best: passes
                  [0.50, 0.52, 0.90],   # a look-alike place beside it: fails
                  [0.60, 0.40, inf],    # the classifier chose the second: judged against 0.40
                  [0.45, inf, inf],     # nothing else in the window: passes
                  [inf, inf, inf]])     # no candidate at all: fails
    chosen = np.array([0, 0, 0, 0, 0])
    assert distinctive(e, chosen, 0.9).tolist() == [True, False, False, True, False]
    assert distinctive(e, np.array([0, 0, 1, 0, 0]), 0.9).tolist() == \
        [True, False, True, True, False]
    # ratio 1 is off: every finite choice passes
    assert distinctive(e, chosen, 1.0).tolist() == [True, True, True, True, False]
    assert distinctive(np.zeros((0, 3)), np.zeros(0, int), 0.9).shape == (0,)


@pytest.mark.filterwarnings("ignore:dense model was trained")
def test_growth_ratio_takes_no_place_among_look_alikes(dense_run):
    """Where the wool's look repeats every 8 px (in both photos), the search window holds
    several places as alike as the true one: without the ratio test the growth took 3
    of them there, all wrong; with it, none. Elsewhere it grows as before."""
    from woolview.core.types import ImagePair

    sp, r, _, _, _ = dense_run
    x0, x1, y0, y1 = 146, 302, 219, 373  # where the growth adds most matches on this pair
    clean = sp.image_pair()
    before, after = clean.before.copy(), clean.after.copy()
    for image in (before, after):
        zone = image[y0:y1, x0:x1].copy()
        image[y0:y1, x0:x1] = zone[:, np.arange(x1 - x0) % 8]
    pair = ImagePair(before, after)
    grown = {ratio: densify(pair, r.before_mask, r.after_mask, r.matches,
                            config=half_res(growth_ratio=ratio)) for ratio in (1.0, 0.9)}
    runs = {ratio: g.matches for ratio, g in grown.items()}
    assert grown[1.0].summary()["not_distinctive"] == 0 < grown[0.9].not_distinctive
    wrong, inside = {}, {}
    for ratio, m in runs.items():
        err = np.linalg.norm(sample_map(sp.map_x, sp.map_y, m.before_xy) - m.after_xy, axis=1)
        b = m.before_xy
        inside[ratio] = (b[:, 0] > x0) & (b[:, 0] < x1) & (b[:, 1] > y0) & (b[:, 1] < y1)
        wrong[ratio] = int((inside[ratio] & (err > 3.0)).sum())
    assert wrong[1.0] > 0 and wrong[0.9] == 0, wrong  # fooled without the ratio test
    assert (~inside[0.9]).sum() >= 0.97 * (~inside[1.0]).sum()
    with pytest.raises(ConfigError):
        preset("dense").with_overrides({"dense.growth_ratio": 0.0})
