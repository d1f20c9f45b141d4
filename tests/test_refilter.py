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


def test_too_few_pruned_matches_leave_the_inliers_as_they_are():
    b, a, _, _ = _flap_scene(1)
    inliers = np.ones(len(b), bool)
    inliers[:5] = False
    assert np.array_equal(refilter_pruned(b, a, inliers, k=8, tau=0.5), inliers)
    with pytest.raises(ValueError, match="the same matches"):
        refilter_pruned(b, a, inliers[:-1], k=8, tau=0.5)


def test_only_the_sparse_preset_filters_its_pruned_matches_again():
    assert preset("sparse").filter.pruned_rounds == 1
    assert preset("dense").filter.pruned_rounds == 0
    assert preset("physics").filter.pruned_rounds == 0
