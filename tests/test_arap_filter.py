"""Tests of the ARAP rigidity outlier filter (thesis eq. 3.2, Algorithm 1)."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from woolview.core.errors import Cancelled, ConfigError, TooFewMatchesError
from woolview.core.progress import CancelToken
from woolview.filtering.arap import (
    arap_filter,
    local_rotations,
    rigidity_residuals,
)

# The package exports the function under the module's name, so fetch the module itself.
arap_module = importlib.import_module("woolview.filtering.arap")

W, H = 2464.0, 1028.0


# --------------------------------------------------------------------------- helpers


def smooth_warp(p: np.ndarray, stretch: float = 0.3) -> np.ndarray:
    """A bend, a 30% band stretch, a 30% local bump stretch, then a small rotation."""
    x, y = p[:, 0], p[:, 1]
    c, s = 0.6 * W, 150.0
    band = np.tanh((x - c) / s)  # d/dx = 1/s at the centre: stretch * s * band / s
    x2 = x + stretch * s * band
    cx, cy, sb = 0.3 * W, 0.5 * H, 120.0
    g = np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * sb**2))
    x2 = x2 + stretch * (x - cx) * g
    y2 = y + stretch * (y - cy) * g + 80.0 * np.sin(np.pi * x / W)
    a = np.deg2rad(4.0)
    xc, yc = x2 - W / 2, y2 - H / 2
    return np.column_stack(
        [np.cos(a) * xc - np.sin(a) * yc + W / 2 + 15, np.sin(a) * xc + np.cos(a) * yc + H / 2]
    )


def synthetic_matches(n, outlier_frac, noise=1.0, seed=0, warp=smooth_warp):
    """Before points in a fleece-like ellipse, warped, noisy, with uniform outliers."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 2 * np.pi, n)
    r = np.sqrt(rng.uniform(0, 1, n))
    f1 = np.column_stack([W / 2 + 0.45 * W * r * np.cos(t), H / 2 + 0.45 * H * r * np.sin(t)])
    f2 = warp(f1) + rng.normal(0, noise, (n, 2))
    outlier = np.zeros(n, bool)
    outlier[rng.permutation(n)[: int(round(outlier_frac * n))]] = True
    f2[outlier] = rng.uniform([0, 0], [W, H], (outlier.sum(), 2))
    return f1, f2, ~outlier


def precision_recall(inliers, truth):
    tp = np.count_nonzero(inliers & truth)
    return tp / max(np.count_nonzero(inliers), 1), tp / np.count_nonzero(truth)


def kabsch_svd(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched Kabsch: rotations R (n, 2, 2) minimising sum_j ||a_j - R b_j||^2.

    ``a``, ``b`` are (n, m, 2) edge vectors; the reflection check forces det R = +1.
    """
    h = np.einsum("nmi,nmj->nij", b, a)  # sum_j b_j a_j^T
    u, _, vt = np.linalg.svd(h)
    v, ut = vt.transpose(0, 2, 1), u.transpose(0, 2, 1)
    fix = np.zeros((len(a), 2, 2))
    fix[:, 0, 0] = 1.0
    fix[:, 1, 1] = np.where(np.linalg.det(v @ ut) < 0, -1.0, 1.0)
    return v @ fix @ ut


def reference_residuals(f1, f2, neighbours):
    """Eq. 3.2 written out: one Kabsch SVD and an explicit edge sum per node."""
    out = np.zeros(len(f1))
    for i in range(len(f1)):
        js = [j for j in neighbours[i] if j >= 0 and np.any(f1[i] != f1[j])]
        if not js:
            continue
        a = (f1[i] - f1[js])[None]
        b = (f2[i] - f2[js])[None]
        rot = kabsch_svd(a, b)[0]
        for aj, bj in zip(a[0], b[0]):
            out[i] += np.sum((aj - rot @ bj) ** 2) / np.sum(aj**2)
    return out


def reference_arap_filter(f1, f2, k, tau):
    """Algorithm 1 the slow, obvious way: fresh kNN and all residuals every step."""
    n = len(f1)
    alive = np.ones(n, bool)
    residual_at_prune = np.zeros(n)
    order = []
    converged = False
    while True:
        idx = np.flatnonzero(alive)
        p = f1[idx]
        d2 = ((p[:, None, :] - p[None, :, :]) ** 2).sum(-1)
        d2[d2 == 0] = np.inf  # the point itself and duplicates are no neighbours
        local = np.argsort(d2, axis=1, kind="stable")[:, :k]
        ok = np.take_along_axis(d2, local, axis=1) < np.inf
        a = np.where(ok[..., None], p[:, None, :] - p[local], 0.0)
        b = np.where(ok[..., None], f2[idx][:, None, :] - f2[idx][local], 0.0)
        rot = kabsch_svd(a, b)
        err = ((a - np.einsum("nij,nmj->nmi", rot, b)) ** 2).sum(-1)
        length2 = np.where(ok, (a**2).sum(-1), 1.0)
        res = np.where(ok, err / length2, 0.0).sum(1)
        residual_at_prune[idx] = res
        if len(idx) < k + 1:
            break
        worst = int(np.argmax(res))  # lowest index on ties
        if res[worst] < tau:
            converged = True
            break
        alive[idx[worst]] = False
        order.append(idx[worst])
    return alive, residual_at_prune, np.array(order, dtype=np.intp), converged


# --------------------------------------------------------------------------- tests


def test_rotation_equals_kabsch_svd():
    rng = np.random.default_rng(1)
    n, m = 300, 8
    f1 = rng.uniform(0, 100, (n, 2))
    angle = rng.uniform(-np.pi, np.pi)
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    f2 = f1 @ rot.T + rng.normal(0, 8.0, (n, 2))
    # A third of the after points mirrored: Kabsch must still return proper rotations.
    f2[: n // 3, 0] *= -1
    neighbours = rng.integers(0, n, (n, m))
    neighbours[neighbours == np.arange(n)[:, None]] = -1
    ours = local_rotations(f1, f2, neighbours)
    j = np.where(neighbours >= 0, neighbours, 0)
    valid = (neighbours >= 0)[..., None]
    a = np.where(valid, f1[:, None] - f1[j], 0.0)
    b = np.where(valid, f2[:, None] - f2[j], 0.0)
    ref = kabsch_svd(a, b)
    np.testing.assert_allclose(ours, ref, atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(ours), 1.0, atol=1e-12)
    # Unconstrained SVD would pick a reflection for the mirrored nodes.
    u, _, vt = np.linalg.svd(np.einsum("nmi,nmj->nij", b, a))
    assert (np.linalg.det(vt.transpose(0, 2, 1) @ u.transpose(0, 2, 1))[: n // 3] < 0).any()


def test_rigidity_residuals_match_written_out_formula():
    f1, f2, _ = synthetic_matches(150, 0.3, seed=2)
    rng = np.random.default_rng(2)
    neighbours = rng.integers(-1, 150, (150, 6))
    np.testing.assert_allclose(
        rigidity_residuals(f1, f2, neighbours), reference_residuals(f1, f2, neighbours),
        rtol=1e-10, atol=1e-12,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("seed", "k", "tau", "outlier_frac"),
    [(0, 8, 0.5, 0.3), (1, 8, 0.5, 0.6), (2, 4, 0.5, 0.4), (3, 6, 2.0, 0.5), (4, 8, 0.05, 0.5)],
)
def test_fast_filter_prunes_like_reference(seed, k, tau, outlier_frac):
    f1, f2, _ = synthetic_matches(200, outlier_frac, seed=seed)
    alive, res, order, converged = reference_arap_filter(f1, f2, k, tau)
    result = arap_filter(f1, f2, k=k, tau=tau)
    np.testing.assert_array_equal(result.prune_order, order)
    np.testing.assert_array_equal(result.inliers, alive)
    np.testing.assert_allclose(result.residuals, res, rtol=1e-9, atol=1e-12)
    assert result.converged == converged
    assert result.iterations == len(order)


def test_fast_filter_with_exhausted_candidate_lists(monkeypatch):
    # One candidate per neighbour: every replacement takes the brute-force refill path.
    monkeypatch.setattr(arap_module, "_CANDIDATES_PER_NEIGHBOUR", 1)
    f1, f2, _ = synthetic_matches(200, 0.5, seed=5)
    alive, res, order, converged = reference_arap_filter(f1, f2, 8, 0.5)
    result = arap_filter(f1, f2, k=8, tau=0.5)
    np.testing.assert_array_equal(result.prune_order, order)
    np.testing.assert_allclose(result.residuals, res, rtol=1e-9, atol=1e-12)


def test_stops_with_fewer_than_k_plus_one_nodes():
    rng = np.random.default_rng(6)
    f1 = rng.uniform(0, 500, (60, 2))
    f2 = rng.uniform(0, 500, (60, 2))  # nothing is consistent
    alive, res, order, converged = reference_arap_filter(f1, f2, 8, 1e-6)
    result = arap_filter(f1, f2, k=8, tau=1e-6)
    assert not result.converged and not converged
    assert result.n_inliers == 8
    np.testing.assert_array_equal(result.prune_order, order)
    np.testing.assert_array_equal(result.inliers, alive)
    np.testing.assert_allclose(result.residuals, res, rtol=1e-9, atol=1e-12)


def test_residuals_are_eq_3_2_on_the_final_graph():
    f1, f2, _ = synthetic_matches(2000, 0.5, seed=7)
    result = arap_filter(f1, f2)
    nb = result.neighbours
    kept = result.inliers
    assert np.all(kept[nb[kept]]), "kept nodes must only have kept neighbours"
    # the pruning loop's residuals and the vectorised ones are the same arithmetic
    np.testing.assert_array_equal(result.residuals, rigidity_residuals(f1, f2, nb))
    np.testing.assert_allclose(result.residuals, reference_residuals(f1, f2, nb),
                               rtol=1e-9, atol=1e-12)
    assert result.residuals[kept].max() < result.tau
    assert len(set(result.prune_order.tolist())) == result.iterations == (~kept).sum()


@pytest.mark.parametrize("outlier_frac", [0.3, 0.45, 0.6])
def test_non_rigid_warp_with_outliers(outlier_frac):
    f1, f2, truth = synthetic_matches(2000, outlier_frac, noise=1.0, seed=8)
    result = arap_filter(f1, f2)
    precision, recall = precision_recall(result.inliers, truth)
    print(
        f"non-rigid warp, {outlier_frac:.0%} outliers: precision {precision:.4f} "
        f"recall {recall:.4f} ({result.iterations} pruned)"
    )
    assert precision >= 0.95
    assert recall >= 0.9


def test_rigid_motion_with_outliers():
    angle = np.deg2rad(25.0)
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])

    def rigid(p):
        return p @ rot.T + [40.0, -75.0]

    f1, f2, truth = synthetic_matches(1500, 0.5, noise=0.5, seed=9, warp=rigid)
    result = arap_filter(f1, f2)
    precision, recall = precision_recall(result.inliers, truth)
    print(f"rigid motion, 50% outliers: precision {precision:.4f} recall {recall:.4f}")
    assert precision >= 0.98
    assert recall >= 0.9
    # Exact rigid motion and no outliers: nothing to prune, residuals vanish.
    clean = arap_filter(f1, rigid(f1))
    assert clean.iterations == 0 and clean.converged and clean.inliers.all()
    assert clean.residuals.max() < 1e-20


def test_equal_residuals_prune_the_lower_index_first():
    # Two outliers mirrored about the grid's centre line have residuals equal to the
    # bit; Algorithm 1 takes the first of them, as the reference's argmax does.
    xs, ys = np.meshgrid(np.arange(10) * 10.0, np.arange(8) * 10.0)
    f1 = np.column_stack([xs.ravel(), ys.ravel()])
    f2 = f1.copy()
    left, right = 3 * 10 + 2, 3 * 10 + 7  # (20, 30) and (70, 30): mirrored about x = 45
    f2[left] += (15.0, 0.0)
    f2[right] -= (15.0, 0.0)
    initial = rigidity_residuals(f1, f2, arap_module._candidates(f1, 8)[0][:, :8])
    assert initial[left] == initial[right] == initial.max()
    alive, res, order, converged = reference_arap_filter(f1, f2, 8, 0.5)
    result = arap_filter(f1, f2, k=8, tau=0.5)
    np.testing.assert_array_equal(result.prune_order, order)
    assert list(result.prune_order[:2]) == [left, right]
    np.testing.assert_array_equal(result.inliers, alive)
    assert result.converged and converged


def test_scale_invariance():
    f1, f2, _ = synthetic_matches(1000, 0.4, seed=10)
    a = arap_filter(f1, f2)
    b = arap_filter(10.0 * f1, 10.0 * f2)
    np.testing.assert_array_equal(a.inliers, b.inliers)
    np.testing.assert_array_equal(a.prune_order, b.prune_order)
    np.testing.assert_allclose(a.residuals, b.residuals, rtol=1e-9)


def test_duplicate_before_points():
    f1, f2, truth = synthetic_matches(500, 0.2, seed=11)
    good = np.flatnonzero(truth)[:40]
    # The same keypoint matched twice to the same place (SIFT's extra orientations),
    # and once more to a random place.
    f1d = np.concatenate([f1, f1[good], f1[good]])
    f2d = np.concatenate([f2, f2[good], np.random.default_rng(11).uniform(0, W, (40, 2))])
    result = arap_filter(f1d, f2d)
    assert np.isfinite(result.residuals).all()
    assert result.inliers[500:540].mean() > 0.9
    assert not result.inliers[540:].any()
    # Zero-length edges are never used.
    nb = result.neighbours
    own = np.repeat(np.arange(len(f1d))[:, None], nb.shape[1], axis=1)
    used = nb >= 0
    assert np.all(np.any(f1d[own[used]] != f1d[nb[used]], axis=1))


def test_progress_and_chunked_cancel(monkeypatch):
    f1, f2, _ = synthetic_matches(1000, 0.5, seed=12)
    whole = arap_filter(f1, f2)
    monkeypatch.setattr(arap_module, "_CHUNK_STEPS", 7)
    calls = []
    chunked = arap_filter(f1, f2, progress=lambda stage, frac: calls.append((stage, frac)))
    np.testing.assert_array_equal(chunked.prune_order, whole.prune_order)
    fracs = [f for _, f in calls]
    assert {s for s, _ in calls} == {"filter"}
    assert fracs[0] == 0.0 and fracs[-1] == 1.0 and fracs == sorted(fracs)
    assert len(fracs) > whole.iterations // 7

    token = CancelToken()
    token.cancel()
    with pytest.raises(Cancelled):
        arap_filter(f1, f2, cancel=token)

    checks = []

    def cancel_on_fifth_check():
        checks.append(1)
        return len(checks) >= 5

    with pytest.raises(Cancelled):
        arap_filter(f1, f2, cancel=cancel_on_fifth_check)
    assert len(checks) == 5


def test_too_few_and_bad_input():
    rng = np.random.default_rng(13)
    with pytest.raises(TooFewMatchesError):
        arap_filter(rng.random((8, 2)), rng.random((8, 2)), k=8)
    with pytest.raises(TooFewMatchesError):
        arap_filter(np.zeros((0, 2)), np.zeros((0, 2)))
    same = np.tile([[10.0, 20.0]], (50, 1))
    with pytest.raises(TooFewMatchesError):
        arap_filter(same, rng.random((50, 2)))
    assert arap_filter(rng.random((9, 2)), rng.random((9, 2)), k=8).n_inliers >= 8
    with pytest.raises(ValueError):
        arap_filter(rng.random((20, 2)), rng.random((19, 2)))
    with pytest.raises(ValueError):
        arap_filter(np.full((20, 2), np.nan), rng.random((20, 2)))
    with pytest.raises(ConfigError):
        arap_filter(rng.random((20, 2)), rng.random((20, 2)), tau=0.0)
    with pytest.raises(ConfigError):
        arap_filter(rng.random((20, 2)), rng.random((20, 2)), k=0)
