"""How sure a pooled figure is: whole pairs drawn again (woolview.eval.bootstrap)."""

import numpy as np
import pytest

from woolview.eval.bootstrap import interval, pair_bootstrap, pair_draws, paired_difference
from woolview.eval.markers_error import MarkerErrors
from woolview.eval.runner import Evaluation, PairRun, summary_markdown


def _pairs(offsets, n=30, seed=0):
    rng = np.random.default_rng(seed)
    return [off + rng.normal(0.0, 1.0, n) for off in offsets]


def test_draws_are_whole_pairs_and_repeat_with_the_seed():
    d = pair_draws(5, draws=100, seed=3)
    assert d.shape == (100, 5) and d.min() >= 0 and d.max() <= 4
    assert np.array_equal(d, pair_draws(5, draws=100, seed=3))
    assert not np.array_equal(d, pair_draws(5, draws=100, seed=4))
    with pytest.raises(ValueError, match="no pairs"):
        pair_draws(0)


def test_the_interval_holds_the_figure_and_is_a_point_for_identical_pairs():
    values = _pairs(np.linspace(5.0, 15.0, 12))
    lo, hi = pair_bootstrap(values, 50)
    assert lo < np.median(np.concatenate(values)) < hi
    same = [np.arange(10.0)] * 6
    assert pair_bootstrap(same, 90) == pytest.approx((np.percentile(np.arange(10.0), 90),) * 2)


def test_pairs_that_differ_widen_the_interval():
    """The markers of a pair move together: the same errors regrouped so that every
    pair holds a bit of each give a much narrower interval than pairs that differ."""
    apart = _pairs(np.linspace(0.0, 20.0, 10))
    mixed = np.concatenate(apart)
    np.random.default_rng(1).shuffle(mixed)
    together = list(mixed.reshape(10, -1))
    lo_a, hi_a = pair_bootstrap(apart, 50)
    lo_t, hi_t = pair_bootstrap(together, 50)
    assert hi_a - lo_a > 3 * (hi_t - lo_t)


def test_unscored_markers_are_left_out():
    values = _pairs([3.0, 8.0, 5.0, 9.0])
    with_nan = [np.append(v, [np.nan, np.inf]) for v in values]
    assert pair_bootstrap(with_nan, 90) == pair_bootstrap(values, 90)
    assert np.isnan(pair_bootstrap([np.array([np.nan])] * 3)).all()


def test_a_change_shared_by_every_pair_is_exact():
    values = _pairs(np.linspace(5.0, 25.0, 8))
    assert paired_difference([v + 2.0 for v in values], values, 50) == pytest.approx((2.0, 2.0))
    # the pairs' own spread cancels: a small change against big differences between pairs
    lo, hi = paired_difference([v + 0.5 for v in values], values, 90)
    assert 0.0 < lo <= hi
    with pytest.raises(ValueError, match="3 pairs against 2"):
        paired_difference(values[:3], values[:2])


def test_interval_of_samples():
    assert interval(np.arange(101.0), 0.9) == pytest.approx((5.0, 95.0))
    assert np.isnan(interval(np.array([np.nan]))).all()


def _run(pair, method, errors):
    n = len(errors)
    xy = np.column_stack([np.arange(n, dtype=float), np.zeros(n)])
    me = MarkerErrors(xy, xy, xy, np.asarray(errors, float), np.full(n, 40.0),
                      np.zeros(0, bool), np.zeros(0, bool))
    return PairRun(pair, method, True, 1.0, markers=me)


def test_summary_gives_the_intervals_and_the_change_against_the_first_method():
    values = _pairs(np.linspace(5.0, 15.0, 6), n=20)
    runs = [_run(f"f/{i:02d}", "ref", v) for i, v in enumerate(values)]
    runs += [_run(f"f/{i:02d}", "new", v + 3.0) for i, v in enumerate(values)]
    md = summary_markdown(Evaluation(["ref", "new"], runs, {}, {}))
    assert "### How sure the pooled figures are (95 % intervals, pairs drawn again)" in md
    ref_row = next(ln for ln in md.splitlines() if ln.startswith("| ref | 6 |"))
    new_row = next(ln for ln in md.splitlines() if ln.startswith("| new | 6 |"))
    cells = [c.strip() for c in new_row.split("|")[1:-1]]
    assert cells[4] == "+3.0 [+3.0, +3.0]" and cells[5] == "+3.0 [+3.0, +3.0]"
    median = np.median(np.concatenate(values)) + 3.0
    assert cells[2].startswith(f"{median:.1f} [")
    assert ref_row.endswith("| - | - |")
    one_pair = summary_markdown(Evaluation(["ref"], runs[:1], {}, {}))
    assert "How sure" not in one_pair


def test_pooled_figures_carry_their_intervals_and_the_console_shows_them():
    from woolview.cli import _with_interval

    values = _pairs(np.linspace(5.0, 15.0, 6), n=20)
    ev = Evaluation(["ref"], [_run(f"f/{i:02d}", "ref", v) for i, v in enumerate(values)], {}, {})
    pooled = ev.pooled("ref")
    assert pooled["moved_median_interval_px"] == list(pair_bootstrap(values, 50))
    assert pooled["moved_p90_interval_px"] == list(pair_bootstrap(values, 90))
    lo, hi = pooled["moved_median_interval_px"]
    assert _with_interval(pooled, "median") == (
        f"{pooled['moved_median_px']:6.1f} px [{lo:.1f}, {hi:.1f}]")
    one = Evaluation(["ref"], [_run("f/00", "ref", values[0])], {}, {}).pooled("ref")
    assert "moved_median_interval_px" not in one
    assert _with_interval(one, "p90") == f"{one['moved_p90_px']:6.1f} px"


def test_each_draws_figure_is_numpys_percentile_of_its_pairs():
    from woolview.eval.bootstrap import _pooled

    rng = np.random.default_rng(1)
    for trial in range(60):
        values = [rng.random(rng.integers(0, 30)) * 20 for _ in range(rng.integers(1, 8))]
        for v in values:
            if len(v) and rng.random() < 0.3:
                v[0] = np.nan
        draws = pair_draws(len(values), 40, trial)
        q = (50.0, 90.0, 10.0, 0.0, 100.0)[trial % 5]
        for row, got in zip(draws, _pooled(values, draws, q)):
            pooled = np.concatenate([values[i] for i in row])
            pooled = pooled[np.isfinite(pooled)]
            assert got == pytest.approx(np.percentile(pooled, q)) if len(pooled) else np.isnan(got)
