"""The gaps' stretch (woolview.deform.gap_stretch): beside the tear, wool that no
correspondence holds is carried on further from where its nearest correspondence went."""

import numpy as np
import pytest

from woolview.core.config import ConfigError, RegistrationConfig, preset
from woolview.core.types import Matches
from woolview.deform import GapStretch, fit_affine, layer_of, model_of, stretch_gaps
from woolview.deform.gap_stretch import NODE_PX, RAMP_PX
from woolview.fitting import fit_and_map, map_wool

H, W = 240, 480
SHIFT = np.array([6.0, -2.0])
AFTER = np.ones((H, W + 200), bool)  # an after fleece that holds every stretched place


def _setup(x_support=200.0, x_removed=360):
    """A translated fleece whose correspondences stop at ``x_support`` and whose wool
    right of ``x_removed`` is gone."""
    yy, xx = np.mgrid[4:H:8, 4:x_support:8]
    p = np.column_stack([xx.ravel(), yy.ravel()]).astype(np.float64)
    model = fit_affine(p, p + SHIFT)
    mask = np.ones((H, W), bool)
    removed = np.zeros((H, W), bool)
    removed[:, x_removed:] = True
    k = NODE_PX
    map_x, map_y = model.dense_map((H, W), mask, scale=k)
    return p, model, mask, removed[::k, ::k], map_x, map_y


def test_points_beyond_the_support_are_carried_stretch_times_as_far():
    p, model, mask, removed, mx, my = _setup()
    gap = stretch_gaps(model, p, mx, my, removed, AFTER, stretch=1.5, support_px=16.0,
                       band_px=250.0)
    assert isinstance(gap, GapStretch) and model_of(gap) is model
    # straight right of the last column of correspondences (x = 196), well inside the band
    probe = np.array([[260.0, 124.0], [300.0, 124.0]])
    d = probe[:, 0] - 196.0
    expected = model.transform(probe) + np.column_stack([0.5 * (d - 16.0), np.zeros(2)])
    got = gap.transform(probe)
    np.testing.assert_allclose(got[:, 0], expected[:, 0], atol=0.3)
    # across, the nearest correspondences of the nodes around lie above and below (ties
    # between rows 8 px apart): the smoothed direction leans by under a pixel
    np.testing.assert_allclose(got[:, 1], expected[:, 1], atol=1.0)
    # held wool is where the model put it (more than the smoothing's reach, three
    # SMOOTH_PX, inside the support's edge at x = 196 + 16)
    held = np.array([[100.0, 100.0], [180.0, 60.0]])
    np.testing.assert_allclose(gap.transform(held), model.transform(held), atol=1e-3)
    edge = np.array([[204.0, 60.0]])  # at the edge the smoothing brings a little of it
    gone = np.array([[400.0, 124.0]])  # removed wool stays where the model put it
    np.testing.assert_allclose(gap.transform(gone), model.transform(gone), atol=1e-6)
    assert 0.0 < gap.transform(edge)[0, 0] - model.transform(edge)[0, 0] < 1.0
    assert gap.notes["stretch"] == 1.5 and gap.notes["stretched_fraction"] > 0.3


def test_kept_wool_is_stretched_no_further_than_the_after_fleece():
    p, model, mask, removed, mx, my = _setup()
    after = np.zeros((H, W), bool)
    after[:, :380] = True  # the plain map takes the kept wool (x < 360) to x < 366
    gap = stretch_gaps(model, p, mx, my, removed, after, stretch=1.75, support_px=16.0,
                       band_px=250.0)
    ys, xs = np.mgrid[8:H - 8:8, 0:356:4]
    kept = np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float64)
    moved = gap.transform(kept)
    assert moved[:, 0].max() < 380.5  # bilinear between nodes on the fleece: within a px
    assert moved[:, 0].max() > 375.0  # pressed up against the edge
    unbounded = stretch_gaps(model, p, mx, my, removed, AFTER, stretch=1.75, support_px=16.0,
                             band_px=250.0)
    assert unbounded.transform(kept)[:, 0].max() > 400.0


def test_wool_inwards_of_held_wool_gives_up_its_stretch_too():
    """With ``spread_px`` the wool just inwards of the held wool is stretched less, so the
    held wool does not pile up at the edge: the map stays ordered and spaced there."""
    p, model, mask, removed, mx, my = _setup()
    after = np.zeros((H, W), bool)
    after[:, :380] = True
    kw = dict(stretch=1.75, support_px=16.0, band_px=250.0)
    piled = stretch_gaps(model, p, mx, my, removed, after, **kw)
    spread = stretch_gaps(model, p, mx, my, removed, after, spread_px=32.0, **kw)
    inwards = np.array([[284.0, 124.0]])  # its own stretched place is on the after fleece
    full = piled.transform(inwards)[0, 0] - model.transform(inwards)[0, 0]
    less = spread.transform(inwards)[0, 0] - model.transform(inwards)[0, 0]
    assert full == pytest.approx(0.75 * (284.0 - 196.0 - 16.0), abs=0.5)
    assert 0.0 < less < full - 5.0
    row = np.column_stack([np.arange(200.0, 356.0, 4.0), np.full(39, 124.0)])
    xs = spread.transform(row)[:, 0]
    assert xs.max() < 380.5 and np.all(np.diff(xs) > 0.5)  # no two places run together
    assert np.diff(piled.transform(row)[:, 0]).min() < 0.5  # where the piled ones do


def test_the_stretch_fades_out_past_the_band():
    p, model, mask, removed, mx, my = _setup(x_support=100.0, x_removed=440)
    gap = stretch_gaps(model, p, mx, my, removed, AFTER, stretch=2.0, support_px=16.0,
                       band_px=150.0)
    far = np.array([[440.0 - 150.0 - RAMP_PX - 30.0, 120.0]])  # past band and ramp
    near = np.array([[440.0 - 100.0, 120.0]])
    np.testing.assert_allclose(gap.transform(far), model.transform(far), atol=1e-3)
    assert gap.transform(near)[0, 0] - model.transform(near)[0, 0] > 100.0


def test_dense_map_and_transform_agree():
    p, model, mask, removed, mx, my = _setup()
    gap = stretch_gaps(model, p, mx, my, removed, AFTER, stretch=1.75, support_px=16.0,
                       band_px=250.0)
    map_x, map_y = gap.dense_map((H, W), mask)
    ys, xs = np.mgrid[0:H:7, 0:W:11]
    pts = np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float64)
    got = np.column_stack([map_x[ys.ravel(), xs.ravel()], map_y[ys.ravel(), xs.ravel()]])
    np.testing.assert_allclose(got, gap.transform(pts), atol=1e-3)
    # a preview scale samples the same map
    px, py = gap.dense_map((H, W), mask, scale=4)
    np.testing.assert_allclose(px, map_x[::4, ::4], atol=1e-3)


def test_a_correspondence_mapped_nowhere_stretches_nothing_and_spoils_nothing():
    p, model, mask, removed, mx, my = _setup()

    class Holed(type(model)):
        """The model, but one correspondence (the last) is mapped nowhere."""

        def transform(self, xy):
            out = model.transform(xy)
            out[np.all(np.isclose(xy, p[-1]), axis=1)] = np.nan
            return out

    holed = Holed.__new__(Holed)
    holed.__dict__.update(model.__dict__)
    gap = stretch_gaps(holed, p, mx, my, removed, AFTER, stretch=1.5, support_px=16.0,
                       band_px=250.0)
    assert np.isfinite(gap.correction).all() and gap.correction.any()


@pytest.mark.parametrize("stretch, removed_any, points, why", [
    (1.0, True, True, "the stretch is 1"),
    (1.5, False, True, "no wool is removed"),
    (1.5, True, False, "there is no correspondence"),
])
def test_nothing_to_stretch(stretch, removed_any, points, why):
    p, model, mask, removed, mx, my = _setup()
    gap = stretch_gaps(model, p if points else np.zeros((0, 2)), mx, my,
                       removed if removed_any else np.zeros_like(removed), AFTER,
                       stretch=stretch,
                       support_px=16.0, band_px=250.0)
    assert gap.notes["skipped"] == why and not gap.correction.any()
    probe = np.array([[300.0, 100.0]])
    np.testing.assert_array_equal(gap.transform(probe), model.transform(probe))


def test_fit_and_map_stretches_the_final_fit_only():
    """The setting wraps the final map (its removed wool found again from it), and
    leaves a quick preview (``stretch=False``) and a setting of 1 alone."""
    yy, xx = np.mgrid[4:H:8, 4:200:8]
    p = np.column_stack([xx.ravel(), yy.ravel()]).astype(np.float64)
    before_mask = np.zeros((H, W), bool)
    before_mask[20:220, 20:460] = True
    p = p[before_mask[p[:, 1].astype(int), p[:, 0].astype(int)]]
    q = p + SHIFT
    after_mask = np.zeros((H, W), bool)
    after_mask[20:220, 20:380] = True  # the wool beyond x ~ 374 was pulled off
    matches = Matches(p, q)
    cfg = preset("sparse").with_overrides({"deform.method": "affine",
                                           "deform.unsure_spline": False})
    plain, wool = fit_and_map(matches, before_mask, after_mask, cfg)
    gap_cfg = cfg.with_overrides({"deform.tear_gap_stretch": 1.5})
    gap, gap_wool = fit_and_map(matches, before_mask, after_mask, gap_cfg)
    assert isinstance(gap, GapStretch) and not isinstance(plain, GapStretch)
    assert layer_of(gap, GapStretch) is gap and layer_of(plain, GapStretch) is None
    # the kept wool is carried on but bunches at the after fleece's edge: it stays on the
    # after fleece and the removed wool stays where the plain map put it (to a pixel)
    probe = np.array([[300.0, 120.0], [360.0, 120.0], [372.0, 120.0]])
    moved = gap.transform(probe)
    assert moved[0, 0] - plain.transform(probe)[0, 0] > 30.0
    assert np.all(moved[:, 0] <= 379.5) and np.all(np.diff(moved[:, 0]) > 0)
    first_removed = [np.argmax(w.removed[120]) for w in (wool, gap_wool)]
    assert abs(first_removed[1] - first_removed[0]) <= 1
    assert 0.0 < gap.notes["held_at_edge"] < 1.0
    expected = map_wool(gap, before_mask, after_mask, gap_cfg.skirting)
    np.testing.assert_array_equal(gap_wool.removed, expected.removed)
    preview, _ = fit_and_map(matches, before_mask, after_mask, gap_cfg, stretch=False)
    assert not isinstance(preview, GapStretch)


def test_simulated_correspondences_leave_the_gap_stretched():
    """A simulated correspondence in the gap is fitted but does not hold the wool there
    (``deform.support_origins``): the gap stretches as if it were not there."""
    yy, xx = np.mgrid[4:H:8, 4:200:8]
    p = np.column_stack([xx.ravel(), yy.ravel()]).astype(np.float64)
    before_mask = np.zeros((H, W), bool)
    before_mask[20:220, 20:460] = True
    p = p[before_mask[p[:, 1].astype(int), p[:, 0].astype(int)]]
    after_mask = np.zeros((H, W), bool)
    after_mask[20:220, 20:380] = True
    sim = np.array([[300.0, 100.0], [300.0, 140.0], [320.0, 120.0]])
    observed = Matches(p, p + SHIFT)
    both = Matches.concatenate([observed, Matches(sim, sim + SHIFT, origin="physics")])
    cfg = preset("sparse").with_overrides({"deform.method": "affine",
                                           "deform.unsure_spline": False,
                                           "deform.tear_gap_stretch": 1.5})
    alone, _ = fit_and_map(observed, before_mask, after_mask, cfg)
    held, _ = fit_and_map(both, before_mask, after_mask, cfg)
    np.testing.assert_allclose(held.correction, alone.correction, atol=1e-4)
    support = cfg.with_overrides({"deform.support_origins": ["sparse", "physics"]})
    off, _ = fit_and_map(both, before_mask, after_mask, support)
    probe = np.array([[305.0, 120.0]])
    plain = off.model.transform(probe)
    assert abs(off.transform(probe) - plain).max() < 2.0
    assert held.transform(probe)[0, 0] - plain[0, 0] > 30.0


def test_setting_is_validated():
    with pytest.raises((ConfigError, ValueError)):
        RegistrationConfig().with_overrides({"deform.tear_gap_stretch": 0.5})
    assert preset("sparse").deform.tear_gap_stretch == 1.0
