"""Tests of the second ARAP filter round over the pruned matches."""

from __future__ import annotations

import numpy as np
import pytest

from woolview.core.config import preset
from woolview.filtering import arap_filter, refilter_pruned


def _flap_scene(seed: int = 0):
    """Static wool (1,500 matches) with one flap of 12 matches that slid 120 px as a
    whole, thinly matched (the flap's look changed) beside densely matched wool, and
    60 random wrong matches."""
    rng = np.random.default_rng(seed)
    wool = rng.random((1700, 2)) * [2000, 1000]
    outside = ~((wool[:, 0] > 1500) & (wool[:, 0] < 1700) & (wool[:, 1] > 500)
                & (wool[:, 1] < 650))
    wool = wool[outside][:1500]
    flap = np.array([1500.0, 500.0]) + rng.random((12, 2)) * [200, 150]
    before = np.vstack([wool, flap])
    after = before + rng.normal(0, 0.3, before.shape)
    after[len(wool):] += [120.0, -10.0]
    wrong_b = rng.random((60, 2)) * [2000, 1000]
    wrong_a = rng.random((60, 2)) * [2000, 1000]
    is_flap = np.r_[np.zeros(len(wool), bool), np.ones(len(flap), bool), np.zeros(60, bool)]
    is_wrong = np.r_[np.zeros(len(before), bool), np.ones(60, bool)]
    return np.vstack([before, wrong_b]), np.vstack([after, wrong_a]), is_flap, is_wrong


def test_a_slid_flap_comes_back_and_wrong_matches_do_not():
    b, a, is_flap, is_wrong = _flap_scene()
    first = arap_filter(b, a, k=8, tau=0.5).inliers
    assert first[is_flap].sum() <= 4, "the scene must have the flap pruned by the filter"
    out = refilter_pruned(b, a, first, k=8, tau=0.5)
    assert (out | ~first).all() and out[first].all()  # a superset
    assert out[is_flap].sum() >= 10
    assert out[is_wrong].sum() <= 2
    assert np.array_equal(refilter_pruned(b, a, first, k=8, tau=0.5, rounds=0), first)


def test_a_few_pruned_matches_scattered_over_the_fleece_are_no_group():
    # densely matched wool, and the eleven matches the first round pruned on a generated
    # pair at 2464 x 1028 (before position, motion): nine right ones and, first, two in
    # wool the handler removed, matched some 200 px away to wool that stayed
    pruned_b = np.array([[216.1, 601.3], [410.5, 178.9], [451.0, 467.5], [1130.9, 456.9],
                         [1263.6, 390.1], [1547.1, 204.4], [1635.7, 674.6], [1694.0, 314.1],
                         [1810.9, 459.0], [1865.4, 521.5], [2028.0, 778.6]])
    motion = np.array([[187.0, -139.3], [177.0, 75.5], [-40.6, 2.2], [-8.3, -11.3],
                       [-15.3, -9.7], [-27.3, -18.7], [3.6, -17.4], [-17.2, -34.6],
                       [-15.2, -27.9], [8.8, -14.6], [5.3, -25.7]])
    rng = np.random.default_rng(3)
    wool = [100, 150] + rng.random((3200, 2)) * [2000, 500]  # a match every 18 px or so
    b = np.vstack([wool, pruned_b])
    a = np.vstack([wool + rng.normal(0, 0.3, wool.shape), pruned_b + motion])
    first = np.r_[np.ones(len(wool), bool), np.zeros(len(pruned_b), bool)]
    wrong = len(wool) + np.array([0, 1])
    unlimited = refilter_pruned(b, a, first, k=5, tau=0.5, reach=0)
    assert unlimited[wrong].all(), "the scene must show what an unlimited reach takes back"
    assert np.array_equal(refilter_pruned(b, a, first, k=5, tau=0.5), first)


def test_too_few_pruned_matches_leave_the_inliers_as_they_are():
    b, a, _, _ = _flap_scene(1)
    inliers = np.ones(len(b), bool)
    inliers[:5] = False
    assert np.array_equal(refilter_pruned(b, a, inliers, k=8, tau=0.5), inliers)
    with pytest.raises(ValueError, match="the same matches"):
        refilter_pruned(b, a, inliers[:-1], k=8, tau=0.5)


def test_only_the_sparse_preset_filters_its_pruned_matches_again():
    assert preset("sparse").filter.pruned_rounds == 1
    assert preset("sparse").filter.pruned_reach == 24.0
    assert preset("dense").filter.pruned_rounds == 0
    assert preset("physics").filter.pruned_rounds == 0
