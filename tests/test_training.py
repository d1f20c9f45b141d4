"""Training of the dense-match classifier (woolview.training; needs the train extra)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="training needs the train extra (PyTorch)")

from tests.conftest import synthetic_pair  # noqa: E402
from woolview.core.errors import Cancelled  # noqa: E402
from woolview.core.progress import CancelToken  # noqa: E402
from woolview.core.types import Matches  # noqa: E402
from woolview.dense import load_weights, save_weights  # noqa: E402
from woolview.training.dense import (  # noqa: E402
    KIND_INLIER,
    KIND_NOISY,
    KIND_OUTLIER,
    TrainingPair,
    build_training_set,
    roc_auc,
    roc_curve_plot,
    split_by_group,
    train_mlp,
)
from woolview.training.mlp import DenseMLP, module_of, weights_of  # noqa: E402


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


def test_ensemble_training_trains_one_mlp_per_seed():
    from woolview.dense import MLPEnsemble
    from woolview.training.dense import _train_classifier

    X, y, groups = _separable(2000, 3)
    kw = dict(val_fleeces=["f1"], epochs=4, lr=3e-3, batch=100, seed=5)
    ens, hist = _train_classifier(X, y, groups, members=3, **kw)
    assert isinstance(ens, MLPEnsemble) and ens.meta["seeds"] == [5, 6, 7]
    singles = [train_mlp(X, y, groups, **{**kw, "seed": s})[0] for s in (5, 6, 7)]
    val = groups == "f1"
    each = np.stack([m.predict_proba(X[val]) for m in singles])
    np.testing.assert_allclose(hist["val_scores"], each.mean(0), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(ens.predict_proba(X[val]), each.mean(0), rtol=1e-4, atol=1e-6)
    assert hist["val_auc"] == pytest.approx(roc_auc(y[val], each.mean(0)))
    assert len(hist["member_aucs"]) == 3
    one, _ = _train_classifier(X, y, groups, members=1, **kw)
    np.testing.assert_allclose(one.predict_proba(X[val]), each[0], rtol=1e-4, atol=1e-6)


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


def test_trained_module_round_trips_through_a_model_file(tmp_path):
    torch.manual_seed(0)
    model = DenseMLP(6)
    model.set_normalisation(np.random.default_rng(0).normal(2.0, 3.0, (100, 6)))
    path = save_weights(tmp_path / "m.npz", weights_of(model, {"k": 5, "residual_scale": 12.0}))
    w = load_weights(path)
    assert w.meta["n_inputs"] == 6 and w.meta["hidden"] == [64, 64] and w.meta["k"] == 5
    x = np.random.default_rng(1).normal(0, 1, (50, 6)).astype(np.float32)
    np.testing.assert_allclose(w.predict_proba(x), model.predict_proba(x), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(module_of(w).predict_proba(x), model.predict_proba(x), rtol=1e-5,
                               atol=1e-7)


def test_cancel_inside_a_pair_stops_the_training_set(monkeypatch):
    """A cancel while a pair registers stops the whole build instead of skipping the pair."""
    import woolview.training.dense as td
    from woolview.io.dataset import DatasetPair

    def cancelled(dp, **kw):
        raise Cancelled("run cancelled")

    monkeypatch.setattr(td, "training_pair", cancelled)
    pair = DatasetPair("fleeceA", "00", None, None, before_markers="b.png", after_markers="a.png")
    with pytest.raises(Cancelled):
        build_training_set([pair, pair])


def test_training_pair_takes_the_truth_moved_onto_the_unmarked_photos(tmp_path):
    """``truth="unmarked"`` gives the same markers where the marker photos are their
    unmarked photos with pins painted on (the generated dataset); an unknown truth is
    refused before any work."""
    from helpers import write_synthetic_dataset

    from woolview.core.errors import WoolviewError
    from woolview.io.dataset import discover_dataset
    from woolview.training.dense import train_dense_model, training_pair

    dp = discover_dataset(write_synthetic_dataset(tmp_path / "ds"))[0]
    found = training_pair(dp)
    moved = training_pair(dp, truth="unmarked")
    assert len(moved.markers_before) >= 0.9 * len(found.markers_before)
    d = np.linalg.norm(moved.markers_before[:, None] - found.markers_before[None], axis=2)
    assert np.median(d.min(axis=1)) < 0.5
    with pytest.raises(WoolviewError, match="unknown truth"):
        training_pair(dp, truth="elsewhere")
    with pytest.raises(WoolviewError, match="unknown truth"):
        train_dense_model(tmp_path / "ds", tmp_path / "m.npz", truth="elsewhere")
