"""The sparse-to-dense stage (woolview.dense): features, training data, MLP, growth."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.conftest import synthetic_pair
from woolview.core.errors import Cancelled
from woolview.core.progress import CancelToken
from woolview.core.types import Matches
from woolview.dense import (
    DEFAULT_MODEL_PATH,
    KIND_INLIER,
    KIND_NOISY,
    KIND_OUTLIER,
    DenseConfig,
    DenseMLP,
    TrainingPair,
    build_training_set,
    coverage_mask,
    densify,
    input_vector,
    kabsch_rotation,
    load_model,
    load_weights,
    neighbour_residuals,
    roc_auc,
    roc_curve_plot,
    save_model,
    split_by_group,
    train_mlp,
    weights_of,
)
from woolview.dense.model import FORMAT
from woolview.eval.metrics import sample_map

# half-resolution synthetic pairs (1232 x 514): lengths are half the rig defaults
HALF_RES = dict(grid_step=6, cover_radius=8.0, bin_size=4, search_radius=16, search_step=2,
                seed_spacing=10.0, seed_radius=80, seed_step=4, seed_bin_size=6)


def _rot(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


# --------------------------------------------------------------------------- features


def test_kabsch_recovers_rotation_and_is_proper():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(7, 4, 2))
    thetas = rng.uniform(-np.pi, np.pi, 7)
    dst = np.einsum("nij,nkj->nki", np.stack([_rot(t) for t in thetas]), src)
    rot = kabsch_rotation(src, dst)
    np.testing.assert_allclose(rot, np.stack([_rot(t) for t in thetas]), atol=1e-12)
    # a mirrored set has no proper rotation onto it: det stays +1
    mirrored = src * np.array([1.0, -1.0])
    np.testing.assert_allclose(np.linalg.det(kabsch_rotation(src, mirrored)), 1.0, atol=1e-12)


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


# --------------------------------------------------------------------------- training data


def _training_pair(seed: int, group: str, n: int = 400) -> TrainingPair:
    """Sparse matches taken from the true map (exact), markers from the sample."""
    sp = synthetic_pair(seed)
    rng = np.random.default_rng(seed)
    kept = sp.before_mask & ~sp.removed
    ys, xs = np.nonzero(kept)
    pick = rng.choice(len(xs), n, replace=False)
    b = np.column_stack([xs[pick], ys[pick]]).astype(np.float64)
    a = np.column_stack([sp.map_x[ys[pick], xs[pick]], sp.map_y[ys[pick], xs[pick]]])
    m = sp.markers
    ok = ~m.removed
    return TrainingPair(f"{group}/00", group, sp.before, sp.after, sp.before_mask,
                        sp.after_mask, Matches(b, a), m.before_xy[ok], m.after_xy[ok])


@pytest.fixture(scope="module")
def training_set():
    pairs = [_training_pair(0, "fleeceA"), _training_pair(1, "fleeceB")]
    return build_training_set(pairs, k=5, seed=0, bin_size=4, max_points=300,
                              return_kinds=True)


def test_training_set_has_three_kinds_with_labels(training_set):
    X, y, groups, kinds = training_set
    assert X.shape == (len(y), 6) and X.dtype == np.float32
    assert set(np.unique(kinds)) == {KIND_INLIER, KIND_OUTLIER, KIND_NOISY}
    assert np.all(y[kinds == KIND_INLIER] == 1)
    assert np.all(y[kinds == KIND_NOISY] == 1)
    assert np.all(y[kinds == KIND_OUTLIER] == 0)
    # balanced: as many outliers as inliers and noisy inliers together (a few dropped)
    assert abs((y == 0).sum() - (y == 1).sum()) <= 0.05 * len(y)
    # inliers have small residuals, noisy ones exactly one large residual
    inl = X[kinds == KIND_INLIER, 1:]
    noisy = X[kinds == KIND_NOISY, 1:]
    out = X[kinds == KIND_OUTLIER, 1:]
    assert np.median(inl.max(1)) < np.median(noisy.max(1))
    assert np.median(np.sort(noisy, 1)[:, -2]) < 2 * np.median(np.sort(inl, 1)[:, -2]) + 0.02
    assert np.median(out.mean(1)) > 2 * np.median(inl.mean(1))
    assert set(groups) == {"fleeceA", "fleeceB"}


def test_training_set_is_deterministic():
    pairs = [_training_pair(0, "fleeceA", n=100)]
    a = build_training_set(pairs, seed=3, bin_size=4)
    b = build_training_set(pairs, seed=3, bin_size=4)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_split_is_by_fleece(training_set):
    _, _, groups, _ = training_set
    val, train_g, val_g = split_by_group(groups, ["fleeceB"])
    assert val_g == ["fleeceB"] and train_g == ["fleeceA"]
    assert not set(groups[val]) & set(groups[~val])
    val, train_g, val_g = split_by_group(groups, None)  # default: last fifth, at least one
    assert len(val_g) == 1 and not set(train_g) & set(val_g)
    with pytest.raises(ValueError):
        split_by_group(groups, ["fleeceZ"])


# --------------------------------------------------------------------------- MLP


def _separable(n: int, seed: int):
    rng = np.random.default_rng(seed)
    y = rng.integers(0, 2, n)
    X = rng.normal(0, 1, (n, 6)).astype(np.float32)
    X[:, 0] += np.where(y == 1, -1.5, 1.5)
    X[:, 1:] += np.where(y == 1, -1.0, 1.0)[:, None]
    groups = np.where(np.arange(n) < n * 0.7, "f0", "f1")
    return X, y, groups


def test_tiny_training_learns_separable_problem():
    X, y, groups = _separable(3000, 0)
    model, hist = train_mlp(X, y, groups, val_fleeces=["f1"], epochs=8, lr=3e-3, batch=100,
                            seed=0)
    assert hist["val_fleeces"] == ["f1"] and hist["train_fleeces"] == ["f0"]
    assert hist["n_train"] + hist["n_val"] == len(y)
    assert hist["val_auc"] > 0.9
    assert len(hist["train_loss"]) == 8 and hist["train_loss"][-1] < hist["train_loss"][0]
    # reproducible with the same seed
    model2, _ = train_mlp(X, y, groups, val_fleeces=["f1"], epochs=8, lr=3e-3, batch=100,
                          seed=0)
    for p, q in zip(model.parameters(), model2.parameters()):
        torch.testing.assert_close(p, q)


def test_train_cancel():
    X, y, groups = _separable(500, 1)
    token = CancelToken()
    token.cancel()
    with pytest.raises(Cancelled):
        train_mlp(X, y, groups, val_fleeces=["f1"], epochs=3, cancel=token)


def test_roc_auc_and_plot(tmp_path):
    y = np.array([0, 0, 1, 1])
    assert roc_auc(y, np.array([0.1, 0.4, 0.35, 0.8])) == pytest.approx(0.75)
    assert roc_auc(y, np.array([0.1, 0.2, 0.3, 0.4])) == pytest.approx(1.0)
    path = tmp_path / "roc.png"
    auc = roc_curve_plot(y, np.array([0.1, 0.4, 0.35, 0.8]), path)
    assert auc == pytest.approx(0.75)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_model_round_trip_weights_only(tmp_path):
    torch.manual_seed(0)
    model = DenseMLP(6)
    model.set_normalisation(np.random.default_rng(0).normal(2.0, 3.0, (100, 6)))
    path = save_model(model, tmp_path / "m.pt", {"k": 5, "residual_scale": 12.0})
    blob = torch.load(path, weights_only=True)
    assert blob["format"] == FORMAT and blob["meta"]["k"] == 5
    loaded, meta = load_model(path)
    assert meta["n_inputs"] == 6 and meta["hidden"] == [64, 64]
    x = np.random.default_rng(1).normal(0, 1, (50, 6)).astype(np.float32)
    np.testing.assert_allclose(loaded.predict_proba(x), model.predict_proba(x), rtol=1e-6)
    np.testing.assert_allclose(weights_of(loaded).predict_proba(x), model.predict_proba(x),
                               rtol=1e-4, atol=1e-6)


def test_shipped_model_loads():
    if not DEFAULT_MODEL_PATH.is_file():
        pytest.skip("resources/dense_mlp.pt is not present")
    w = load_weights(DEFAULT_MODEL_PATH)
    assert w.n_inputs == DenseConfig().k + 1
    assert DEFAULT_MODEL_PATH.stat().st_size < 1_000_000


# --------------------------------------------------------------------------- growth


@pytest.fixture(scope="module")
def dense_run():
    from woolview.pipeline import register

    if not DEFAULT_MODEL_PATH.is_file():
        pytest.skip("resources/dense_mlp.pt is not present")
    sp = synthetic_pair(0)
    pair = sp.image_pair()
    r = register(pair, "sparse")
    cfg = DenseConfig(**HALF_RES)
    calls = []
    res = densify(pair, r.before_mask, r.after_mask, r.matches, r.deformation, cfg,
                  progress=lambda stage, f: calls.append((stage, f)))
    return sp, r, cfg, res, calls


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
    assert calls[0] == ("dense", 0.0) and calls[-1] == ("dense", 1.0)
    # the re-fitted deformation follows the added matches
    fit = np.linalg.norm(res.deformation.transform(m.before_xy) - m.after_xy, axis=1)
    assert np.median(fit) < 2.0


@pytest.mark.filterwarnings("ignore:dense model was trained")
def test_densify_cancel():
    from woolview.pipeline import register

    if not DEFAULT_MODEL_PATH.is_file():
        pytest.skip("resources/dense_mlp.pt is not present")
    sp = synthetic_pair(0)
    pair = sp.image_pair()
    r = register(pair, "sparse")
    token = CancelToken()
    token.cancel()
    with pytest.raises(Cancelled):
        densify(pair, r.before_mask, r.after_mask, r.matches, r.deformation,
                DenseConfig(**HALF_RES), cancel=token)
    # cancelled mid-run, between batches
    seen = []

    def stop() -> bool:
        seen.append(1)
        return len(seen) > 3

    with pytest.raises(Cancelled):
        densify(pair, r.before_mask, r.after_mask, r.matches, r.deformation,
                DenseConfig(**HALF_RES, batch_size=50), cancel=stop)


def test_config_rejects_unknown_fields_and_wrong_k(tmp_path):
    from pydantic import ValidationError

    with pytest.raises(ValidationError):
        DenseConfig(grid_stepp=4)
    torch.manual_seed(0)
    path = save_model(DenseMLP(4), tmp_path / "k3.pt", {"k": 3})
    sp = synthetic_pair(0)
    from woolview.core.errors import ConfigError

    with pytest.raises(ConfigError):
        densify(sp.image_pair(), sp.before_mask, sp.after_mask,
                Matches(np.zeros((10, 2)), np.zeros((10, 2))), None,
                DenseConfig(model_path=path))


# --------------------------------------------------------------------------- seeds


def test_spread_out_keeps_one_point_per_cell():
    from woolview.dense.seeds import spread_out

    a = np.stack(np.meshgrid(np.arange(0, 50, 10), np.arange(0, 50, 10)), -1).reshape(-1, 2)
    sub = spread_out(a, 20)
    assert len(sub) == 9 and len(np.unique(np.floor(a[sub] / 20), axis=0)) == 9
    assert len(spread_out(np.zeros((0, 2)), 5)) == 0


def _seed_case(after_of):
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
                           np.ones(after.shape[:2], bool), load_weights(DEFAULT_MODEL_PATH),
                           radius=100, step=4, ratio=0.9, filter_k=8, tau=0.5, k=5,
                           threshold=0.5, residual_scale=12.0)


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
