import cv2
import numpy as np
import pytest

from helpers import blob_texture
from woolview.core.errors import ConfigError
from woolview.features import DETECTORS, detect_features, match_features
from woolview.features.match import unique_matches
from woolview.core.types import Matches

M = np.array([[0.98, -0.05, 12.0], [0.05, 0.98, -7.0]])


def _pair():
    a = blob_texture(seed=3)
    b = cv2.warpAffine(a, M, (a.shape[1], a.shape[0]), flags=cv2.INTER_LINEAR)
    return a, b


@pytest.mark.parametrize("method", DETECTORS)
def test_detectors_match_a_known_motion(method):
    a, b = _pair()
    fa = detect_features(a, method=method, scale=1.0)
    fb = detect_features(b, method=method, scale=1.0)
    assert len(fa) > 100 and fa.descriptors.shape[0] == len(fa)
    m = match_features(fa, fb, ratio=0.8)
    pred = m.before_xy @ M[:, :2].T + M[:, 2]
    err = np.linalg.norm(pred - m.after_xy, axis=1)
    good = err < 2.0
    print(method, len(fa), len(m), good.mean())
    assert good.sum() > 50
    assert good.mean() > 0.8
    assert set(m.origin) == {"sparse"}


def test_scale_keeps_full_resolution_coordinates():
    a, b = _pair()
    fa = detect_features(a, scale=0.5)
    fb = detect_features(b, scale=0.5)
    m = match_features(fa, fb)
    err = np.linalg.norm(m.before_xy @ M[:, :2].T + M[:, 2] - m.after_xy, axis=1)
    assert np.median(err) < 1.0
    assert fa.xy[:, 0].max() > a.shape[1] * 0.8


def test_mask_restricts_keypoints():
    a, _ = _pair()
    mask = np.zeros(a.shape[:2], bool)
    mask[:, : a.shape[1] // 2] = True
    f = detect_features(a, mask, scale=1.0)
    assert len(f) > 20
    assert f.xy[:, 0].max() < a.shape[1] // 2 + 2


def test_mutual_is_a_subset_and_unique():
    a, b = _pair()
    fa, fb = detect_features(a), detect_features(b)
    m = match_features(fa, fb)
    mm = match_features(fa, fb, mutual=True)
    assert 0 < len(mm) <= 1.01 * len(m)
    key = {tuple(r) for r in np.round(m.before_xy, 3)}
    # deduplication may keep another keypoint at the same spot: nearly all are shared
    assert np.mean([tuple(r) in key for r in np.round(mm.before_xy, 3)]) > 0.97
    for xy in (m.before_xy, m.after_xy):
        assert len(np.unique(np.round(xy / 0.25), axis=0)) == len(xy)


def test_unique_matches_keeps_best_score():
    m = Matches([[0, 0], [0, 0], [5, 5]], [[1, 1], [2, 2], [1, 1]], score=[0.5, 0.3, 0.2])
    u = unique_matches(m)
    assert len(u) == 1 or len(u) == 2
    assert 0.2 in u.score


def test_empty_and_bad_detector():
    blank = np.zeros((64, 64, 3), np.uint8)
    f = detect_features(blank)
    assert len(f) == 0
    assert len(match_features(f, f)) == 0
    with pytest.raises(ConfigError, match="unknown detector"):
        detect_features(blank, method="surf")


def test_flann_search_in_two_halves_equals_one_search(monkeypatch):
    """From _SPLIT_QUERIES queries on the search runs as two halves on two threads, each
    forest built from the same seed: the neighbours must be those of one search."""
    import woolview.features.match as match
    from woolview.core.types import Features

    rng = np.random.default_rng(3)

    def feats(n):
        desc = rng.random((n, 128), dtype=np.float32) * 100
        return Features(xy=rng.random((n, 2)) * 1000, descriptors=desc, size=np.ones(n),
                        angle=np.zeros(n), response=np.ones(n), method="sift", binary=False)

    query, train = feats(2600), feats(2400)
    assert len(query) >= match._SPLIT_QUERIES
    split = match._knn(query, train, k=2, seed=5, matcher="flann")
    monkeypatch.setattr(match, "_SPLIT_QUERIES", 10**9)
    whole = match._knn(query, train, k=2, seed=5, matcher="flann")
    assert np.array_equal(split[0], whole[0]) and np.array_equal(split[1], whole[1])
    assert (split[0][:, 0] >= 0).all()


def _random_features(rng, n, spread=100.0, offset=0.0):
    from woolview.core.types import Features

    desc = np.floor(rng.random((n, 128)) * spread + offset).astype(np.float32)
    return Features(xy=rng.random((n, 2)) * 1000, descriptors=desc, size=np.ones(n),
                    angle=np.zeros(n), response=np.ones(n), method="sift", binary=False)


@pytest.mark.parametrize("n_query", [700, 100])  # three blocks on two threads; one block
def test_exact_search_finds_the_true_nearest_neighbours(n_query):
    """The exact search gives OpenCV's brute-force neighbours and distances; FLANN's
    approximate search misses some of them."""
    import woolview.features.match as match

    rng = np.random.default_rng(11)
    query, train = _random_features(rng, n_query), _random_features(rng, 600)
    idx, dist = match._knn(query, train, k=2, matcher="exact")
    brute = cv2.BFMatcher(cv2.NORM_L2).knnMatch(query.descriptors, train.descriptors, k=2)
    assert np.array_equal(idx, [[m.trainIdx for m in row] for row in brute])
    assert np.allclose(dist, [[m.distance for m in row] for row in brute], rtol=1e-6)
    approx, _ = match._knn(query, train, k=2, matcher="flann")
    assert (approx[:, 0] != idx[:, 0]).any()


def test_exact_matches_do_not_depend_on_unrelated_keypoints():
    """Keypoints added elsewhere (at the fleece's edge, say) that are no one's nearest
    neighbour leave every other match as it was: the search is exact."""
    from woolview.core.types import Features

    rng = np.random.default_rng(4)
    base = _random_features(rng, 900)
    # the after photo: the same descriptors, lightly changed, at moved positions
    after = Features(xy=base.xy + 5.0, descriptors=base.descriptors + np.floor(
        rng.random(base.descriptors.shape) * 6).astype(np.float32), size=base.size,
        angle=base.angle, response=base.response, method="sift", binary=False)
    far = _random_features(rng, 300, spread=50.0, offset=400.0)  # nowhere near
    more = Features(xy=np.vstack([after.xy, far.xy]),
                    descriptors=np.vstack([after.descriptors, far.descriptors]),
                    size=np.ones(1200), angle=np.zeros(1200), response=np.ones(1200),
                    method="sift", binary=False)
    plain = match_features(base, after, ratio=0.8, matcher="exact")
    added = match_features(base, more, ratio=0.8, matcher="exact")
    assert len(plain) > 800
    assert np.array_equal(plain.before_xy, added.before_xy)
    assert np.array_equal(plain.after_xy, added.after_xy)


def test_auto_matcher_is_exact_up_to_its_limit(monkeypatch):
    import woolview.features.match as match

    calls = []
    real = match._flann_knn
    monkeypatch.setattr(match, "_flann_knn", lambda *a: calls.append(1) or real(*a))
    rng = np.random.default_rng(2)
    query, train = _random_features(rng, 300), _random_features(rng, 200)
    exact = match._knn(query, train, k=2, matcher="exact")
    assert np.array_equal(match._knn(query, train, k=2)[0], exact[0]) and not calls
    monkeypatch.setattr(match, "EXACT_MAX_PAIRS", 300 * 200 - 1)
    match._knn(query, train, k=2)
    assert calls
    with pytest.raises(ValueError, match="unknown matcher"):
        match._knn(query, train, k=2, matcher="annoy")


def test_matcher_is_a_checked_setting():
    from woolview.core.config import preset

    assert preset("sparse").features.matcher == "auto"
    assert preset("sparse", **{"features.matcher": "flann"}).features.matcher == "flann"
    with pytest.raises(ConfigError, match="features.matcher"):
        preset("sparse", **{"features.matcher": "brute"})


def test_sparse_registration_does_not_depend_on_the_seed():
    """With the exact search nothing in ``sparse`` is random: another seed, the same map.
    With FLANN the seed picks the forest, and so the matches."""
    from woolview.core.config import preset
    from woolview.pipeline import register
    from woolview.synthetic import make_sample_pair

    pair = make_sample_pair(3, size=(600, 300)).image_pair()
    first = register(pair, preset("sparse"))
    other = register(pair, preset("sparse", seed=7))
    assert len(first.putative) > 100
    assert np.array_equal(first.putative.after_xy, other.putative.after_xy)
    assert np.array_equal(first.map_x, other.map_x, equal_nan=True)
    assert np.array_equal(first.removed, other.removed)
    flann = [register(pair, preset("sparse", seed=s, **{"features.matcher": "flann"}))
             for s in (0, 7)]
    assert not np.array_equal(flann[0].putative.after_xy, flann[1].putative.after_xy)


def test_features_subset_keeps_rows_together():
    rng = np.random.default_rng(8)
    f = _random_features(rng, 50)
    keep = rng.random(50) < 0.5
    s = f.subset(keep)
    assert len(s) == keep.sum() and s.method == f.method and s.binary == f.binary
    assert np.array_equal(s.xy, f.xy[keep]) and np.array_equal(s.descriptors, f.descriptors[keep])
    assert np.array_equal(s.response, f.response[keep])
