"""The photometric refinement (woolview.refine.flow) on generated pairs with exact truth."""

import numpy as np
import pytest

from woolview.core.config import RefineConfig, preset
from woolview.core.errors import Cancelled, ConfigError
from woolview.refine import flow_refinement, kept_wool
from woolview.synthetic import make_sample_pair


@pytest.fixture(scope="module")
def sample():
    return make_sample_pair(3, size=(600, 300))


def _offset_map(sp, dx=3.0, dy=-2.0):
    """The true map, wrong by a smooth few pixels (what a registration leaves)."""
    h, w = sp.map_x.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    mx = sp.map_x + dx * np.cos(xx / 150.0)
    my = sp.map_y + dy * np.sin(yy / 90.0)
    return (np.where(sp.before_mask, mx, np.nan).astype(np.float32),
            np.where(sp.before_mask, my, np.nan).astype(np.float32))


def _truth_at(sp, xy):
    ix, iy = np.rint(xy).astype(int).T
    return np.column_stack([sp.map_x[iy, ix], sp.map_y[iy, ix]])


def test_correspondences_correct_the_map(sample):
    mx, my = _offset_map(sample)
    out = flow_refinement(sample.before, sample.after, sample.before_mask, sample.after_mask,
                          mx, my, config=RefineConfig(scale=1.0, spacing=8))
    m = out.matches
    assert len(m) > 200 and set(m.origin) == {"dense"}
    truth = _truth_at(sample, m.before_xy)
    ix, iy = np.rint(m.before_xy).astype(int).T
    before = np.hypot(mx[iy, ix] - truth[:, 0], my[iy, ix] - truth[:, 1])
    after = np.linalg.norm(m.after_xy - truth, axis=1)
    assert np.median(before) > 2.0
    assert np.median(after) < 0.5 * np.median(before)
    assert ((m.score > 0) & (m.score <= 1)).all() and (m.weight == 1.0).all()


def test_removed_wool_gets_no_correspondence(sample):
    mx, my = _offset_map(sample, 0.0, 0.0)
    out = flow_refinement(sample.before, sample.after, sample.before_mask, sample.after_mask,
                          mx, my, config=RefineConfig(spacing=4, margin_px=3))
    ix, iy = np.rint(out.matches.before_xy).astype(int).T
    assert not sample.removed[iy, ix].any()
    assert sample.after_mask[np.rint(out.matches.after_xy[:, 1]).astype(int),
                             np.rint(out.matches.after_xy[:, 0]).astype(int)].all()
    kept = kept_wool(sample.before_mask, sample.after_mask, mx, my, 3)
    assert not (kept & sample.removed).any() and kept.sum() > 0.8 * (
        sample.before_mask & ~sample.removed).sum()
    assert np.isnan(out.disagreement_at(mx.shape)[sample.removed]).all()


def test_the_flow_across_the_tear_is_left_out(sample):
    """Beside the tear the before photo has wool and the after photo none; the flow
    there drags the wool beside it back from the tear, so it is left out."""
    import cv2

    mx, my = _offset_map(sample, 0.0, 0.0)
    near_tear = cv2.distanceTransform((~sample.removed).astype(np.uint8), cv2.DIST_L2, 5)

    def near_errors(cfg):
        m = flow_refinement(sample.before, sample.after, sample.before_mask, sample.after_mask,
                            mx, my, config=cfg).matches
        ix, iy = np.rint(m.before_xy).astype(int).T
        err = np.linalg.norm(m.after_xy - _truth_at(sample, m.before_xy), axis=1)
        return near_tear[iy, ix], err

    assert RefineConfig().removed_margin_px == 24
    d0, e0 = near_errors(RefineConfig(spacing=4, removed_margin_px=0))
    d, e = near_errors(RefineConfig(spacing=4))
    assert np.percentile(e0[d0 < 30], 90) > 1.0
    assert d.min() > 20 and np.percentile(e[d < 30], 90) < 0.6
    assert np.median(e) < 0.1


def test_an_exact_map_stays_put_and_repeats(sample):
    mx, my = _offset_map(sample, 0.0, 0.0)
    args = (sample.before, sample.after, sample.before_mask, sample.after_mask, mx, my)
    a = flow_refinement(*args)
    b = flow_refinement(*args)
    np.testing.assert_array_equal(a.matches.after_xy, b.matches.after_xy)
    truth = _truth_at(sample, a.matches.before_xy)
    assert np.median(np.linalg.norm(a.matches.after_xy - truth, axis=1)) < 0.5
    s = a.summary()
    assert s["matches"] == len(a.matches) and 0 < s["trusted_fraction"] <= 1


def test_bad_input(sample):
    mx, my = _offset_map(sample)
    with pytest.raises(ConfigError, match="one shape"):
        flow_refinement(sample.before, sample.after, sample.before_mask, sample.after_mask,
                        mx[:-1], my[:-1])
    with pytest.raises(Cancelled):
        flow_refinement(sample.before, sample.after, sample.before_mask, sample.after_mask,
                        mx, my, cancel=lambda: True)
    with pytest.raises(ConfigError, match="refine needs"):
        preset("sparse", refine=True, deform__method="none")


def test_register_refines_and_stays_the_fit_of_its_correspondences(sample):
    from woolview.fitting import fit
    from woolview.pipeline import register, run_stages

    cfg = preset("sparse", refine=True)
    assert "refine" in run_stages(cfg) and "refine" not in run_stages(preset("sparse"))
    pair = sample.image_pair()
    r = register(pair, cfg)
    assert r.stages["refine"]["matches"] == int((r.correspondences.origin == "dense").sum()) > 0
    again = fit(pair, r.correspondences, r.config)
    np.testing.assert_array_equal(again.map_x, r.map_x)
    kept = sample.before_mask & ~sample.removed
    plain = register(pair, "sparse")
    err = lambda res: np.nanmedian(np.hypot(res.map_x - sample.map_x, res.map_y - sample.map_y)[kept])
    assert err(r) < err(plain)


def test_a_second_pass_measures_the_flow_again_and_stays_the_fit(sample):
    from woolview.fitting import fit
    from woolview.pipeline import register

    assert preset("dense").flow.passes == 2 and preset("sparse", refine=True).flow.passes == 1
    pair = sample.image_pair()
    one = register(pair, preset("sparse", refine=True))
    two = register(pair, preset("sparse", refine=True, flow__passes=2))
    # only the last pass's correspondences join the fit, and they are its fit
    assert two.stages["refine"]["matches"] == int((two.correspondences.origin == "dense").sum()) > 0
    assert len(two.correspondences) - two.stages["refine"]["matches"] == (
        len(one.correspondences) - one.stages["refine"]["matches"])
    np.testing.assert_array_equal(fit(pair, two.correspondences, two.config).map_x, two.map_x)
    assert not np.array_equal(two.map_x, one.map_x, equal_nan=True)
    kept = sample.before_mask & ~sample.removed
    err = lambda res: np.nanmedian(np.hypot(res.map_x - sample.map_x, res.map_y - sample.map_y)[kept])
    assert err(two) <= err(one) + 0.05
    assert two.stages["refine"]["median_residual_px"] <= one.stages["refine"]["median_residual_px"]
    with pytest.raises(ConfigError):
        preset("dense", flow__passes=0)


def test_more_points_than_remap_takes_in_one_row():
    import cv2

    from woolview.refine.confidence import _residuals
    from woolview.refine.flow import _bilinear

    rng = np.random.default_rng(0)
    image = rng.random((60, 80, 2)).astype(np.float32)
    xy = (rng.random((40_000, 2)) * [78.0, 58.0]).astype(np.float32)  # over SHRT_MAX points

    def one_row(im, part):  # what remap gives where one row still fits (< SHRT_MAX)
        p = part.reshape(-1, 1, 2)
        return cv2.remap(np.ascontiguousarray(im), p[..., 0], p[..., 1], cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE).reshape(len(part), -1)

    halves = (xy[:20_000], xy[20_000:])
    got = _bilinear(image, xy)
    assert got.shape == (40_000, 2)
    np.testing.assert_array_equal(got, np.concatenate([one_row(image, h) for h in halves]))
    assert _bilinear(image, xy[:0]).shape == (0, 2)
    # the residuals of correspondences whose after points are the maps' own values: 0
    mapped = np.column_stack([np.concatenate([one_row(image[..., c], h) for h in halves])[:, 0]
                              for c in (0, 1)])
    r = _residuals(image[..., 0], image[..., 1], xy, mapped.astype(np.float64))
    assert r.shape == (40_000,) and r.max() < 1e-6
    assert _residuals(image[..., 0], image[..., 1], xy[:3], mapped[:3] + [3.0, 4.0]) == (
        pytest.approx([5.0, 5.0, 5.0], abs=1e-5))
