"""After wool other wool has matched already (woolview.dense.taken)."""

import numpy as np

from woolview.dense.taken import TAKEN_COUNT, taken_by_others, taken_elsewhere


def _sheet(origin=(0.0, 0.0), shift=(0.0, 0.0), n=6, step=10.0):
    g = np.stack(np.meshgrid(np.arange(n), np.arange(n)), -1).reshape(-1, 2) * step
    before = g + origin
    return before, before + shift


def test_a_place_other_wool_shows_is_taken():
    tb, ta = _sheet(origin=(300.0, 0.0), shift=(-300.0, 0.0))  # wool from 300 px away
    b = np.array([[25.0, 25.0], [400.0, 400.0]])
    a = np.array([[27.0, 24.0], [400.0, 400.0]])  # on that wool; nowhere near it
    np.testing.assert_array_equal(taken_elsewhere(b, a, tb, ta, 48.0), [True, False])
    # the same place, shown by the match's own wool (or wool beside it), is not taken
    ob, oa = _sheet(origin=(5.0, 0.0))
    assert not taken_elsewhere(b[:1], a[:1], ob, oa, 48.0).any()
    # nor with fewer correspondences than the count, or none
    assert not taken_elsewhere(b, a, tb[: TAKEN_COUNT - 1], ta[: TAKEN_COUNT - 1], 48.0).any()
    assert taken_elsewhere(np.zeros((0, 2)), np.zeros((0, 2)), tb, ta, 48.0).shape == (0,)
    # 0 px: nothing lies within it
    assert not taken_elsewhere(b, a, tb, ta, 0.0).any()


def test_a_set_judges_each_match_by_the_others():
    kb, ka = _sheet(origin=(300.0, 0.0), shift=(-300.0, 0.0))
    before = np.vstack([kb, [[25.0, 25.0]]])
    after = np.vstack([ka, [[27.0, 24.0]]])  # the last one claims the kept wool's place
    got = taken_by_others(before, after, 48.0)
    assert got[-1] and not got[:-1].any()
    # a second match of the same before wool is no other wool: it is among the 8 nearest
    # of the first, so neither counts as taken (a cluster of wrong matches stays)
    twin_b = np.vstack([before, [[35.0, 25.0]]])
    twin_a = np.vstack([after, [[36.0, 30.0]]])
    assert not taken_by_others(twin_b, twin_a, 48.0).any()
    assert not taken_by_others(before[:TAKEN_COUNT], after[:TAKEN_COUNT], 48.0).any()


def test_the_growth_drops_only_its_own_added_matches_that_claim_taken_wool():
    from woolview.dense.growth import _Front

    kb, ka = _sheet(origin=(300.0, 0.0), shift=(-300.0, 0.0))
    front = _Front(kb, ka)  # the sparse matches
    ob, oa = _sheet(origin=(600.0, 0.0), n=3)
    b = np.vstack([ob, [[25.0, 25.0]]])
    a = np.vstack([oa, [[27.0, 24.0]]])
    front.add(b, a, np.linspace(0.8, 0.9, len(b)), np.arange(len(b) * 6, dtype=np.float32)
              .reshape(len(b), 6))
    assert front.drop_taken(48.0) == 1
    assert front.n_added == len(b) - 1 and len(front.inl_b) == len(kb) + len(b) - 1
    np.testing.assert_array_equal(front.inl_b[len(kb):], ob)
    np.testing.assert_allclose(front.prob, np.linspace(0.8, 0.9, len(b))[:-1])
    assert front.inputs.shape == (len(b) - 1, 6) and front.inputs[-1, 0] == (len(b) - 2) * 6
    assert front.tree.n == len(front.inl_b)
    assert front.drop_taken(48.0) == 0
