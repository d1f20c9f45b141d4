"""The spline blend (woolview.deform.spline_blend): where a fit is unsure, the map follows
a local thin-plate spline through the correspondences."""

import pickle

import numpy as np
import pytest

from woolview.core.config import preset
from woolview.core.types import Matches
from woolview.deform import (
    ARAPDeformation,
    SplineBlend,
    blend_spline,
    fit_affine,
    model_of,
)
from woolview.deform.spline_blend import NEIGHBOURS, REACH_PX
from woolview.deform.support import fit_support
from woolview.fitting import fit_and_map, fit_deformation
from woolview.refine import confidence_map, registration_confidence

H, W = 300, 480


def _grid(step=8, x1=W, mask=None):
    yy, xx = np.mgrid[step // 2:H:step, step // 2:x1:step]
    pts = np.column_stack([xx.ravel(), yy.ravel()]).astype(np.float64)
    if mask is not None:
        pts = pts[mask[pts[:, 1].astype(int), pts[:, 0].astype(int)]]
    return pts


def _stretch(xy):
    """Wool that stretches more and more to the right: a rigid model cannot follow it."""
    out = np.asarray(xy, np.float64).copy()
    out[:, 0] += 0.0009 * np.maximum(out[:, 0] - 120.0, 0.0) ** 2
    out[:, 1] += 4.0
    return out


def test_an_affine_motion_gains_nothing():
    """A thin-plate spline reproduces an affine motion, so a model that fits one already
    gets no correction anywhere, even far from its correspondences."""
    mask = np.ones((H, W), bool)
    p = _grid(x1=300)  # nothing to the right of x = 300
    a = np.array([[1.02, 0.05], [-0.03, 0.98]])
    q = p @ a.T + [7.0, -3.0]
    model = fit_affine(p, q)
    blend = blend_spline(model, p, q, mask)
    assert blend.notes["nodes"] > 0  # the unsupported right-hand side is evaluated
    assert np.abs(blend.correction).max() < 1e-6
    probe = np.array([[350.0, 100.0], [10.0, 10.0], [299.5, 150.5]])
    np.testing.assert_allclose(blend.transform(probe), model.transform(probe), atol=1e-6)


def test_follows_the_stretch_where_the_model_cannot():
    mask = np.ones((H, W), bool)
    p = _grid()
    hole = (np.abs(p[:, 0] - 400) < 24) & (np.abs(p[:, 1] - 150) < 24)
    p = p[~hole]
    q = _stretch(p)
    model = fit_affine(p, q, kind="rigid")
    blend = blend_spline(model, p, q, mask)
    assert isinstance(blend, SplineBlend) and blend.notes["blended_fraction"] > 0.2
    # between the correspondences and in the hole, where the rigid fit is far off
    yy, xx = np.mgrid[20:H - 20:5, 300:W - 20:5]
    probe = np.column_stack([xx.ravel(), yy.ravel()]).astype(np.float64) + 0.5
    truth = _stretch(probe)
    err_model = np.linalg.norm(model.transform(probe) - truth, axis=1)
    err_blend = np.linalg.norm(blend.transform(probe) - truth, axis=1)
    assert np.median(err_model) > 10.0
    assert np.median(err_blend) < 0.2 * np.median(err_model)
    in_hole = (np.abs(probe[:, 0] - 400) < 16) & (np.abs(probe[:, 1] - 150) < 16)
    assert err_blend[in_hole].max() < 0.25 * err_model[in_hole].min()
    # the one rigid motion fits neither end: the blend puts both where the wool went
    ends = np.array([[60.0, 150.0], [100.0, 60.0], [460.0, 200.0]])
    assert (np.linalg.norm(model.transform(ends) - _stretch(ends), axis=1) > 10).all()
    np.testing.assert_allclose(blend.transform(ends), _stretch(ends), atol=0.5)


def test_far_from_every_correspondence_the_map_is_the_model():
    mask = np.ones((H, W), bool)
    p = _grid(x1=200)
    q = _stretch(p)
    model = fit_affine(p, q, kind="rigid")
    blend = blend_spline(model, p, q, mask)
    support = fit_support((H, W), p, np.zeros(len(p)))
    far = np.array([[470.0, 150.0], [460.0, 20.0]])
    cells = (far // support.step).astype(int)
    assert (support.distance[cells[:, 1], cells[:, 0]] > 2 * REACH_PX + 16).all()
    np.testing.assert_allclose(blend.transform(far), model.transform(far), atol=1e-9)
    near = np.array([[230.0, 150.0]])  # 30 px beyond the last correspondence
    assert np.linalg.norm(blend.transform(near) - model.transform(near)) > 1.0


def test_dense_map_is_the_transform_at_every_pixel():
    yy, xx = np.mgrid[0:H, 0:W]
    mask = ((xx - 240) / 220.0) ** 2 + ((yy - 150) / 130.0) ** 2 < 1
    p = _grid(mask=mask)
    q = _stretch(p)
    blend = blend_spline(fit_affine(p, q, kind="rigid"), p, q, mask)
    map_x, map_y = blend.dense_map((H, W), mask)
    assert np.isnan(map_x[~mask]).all() and np.isnan(map_y[~mask]).all()
    ys, xs = np.nonzero(mask)
    got = blend.transform(np.column_stack([xs, ys]).astype(np.float64))
    np.testing.assert_allclose(map_x[mask], got[:, 0], atol=1e-3)
    np.testing.assert_allclose(map_y[mask], got[:, 1], atol=1e-3)
    sx, sy = blend.dense_map((H, W), mask, scale=3)
    np.testing.assert_allclose(sx, map_x[::3, ::3], atol=1e-3)
    np.testing.assert_allclose(sy, map_y[::3, ::3], atol=1e-3)


def test_too_few_correspondences_leave_the_model_and_say_so():
    mask = np.ones((H, W), bool)
    p = _grid(step=40)[: NEIGHBOURS - 1]
    q = _stretch(p)
    model = fit_affine(p, q, kind="rigid")
    blend = blend_spline(model, p, q, mask)
    assert "fewer than" in blend.notes["skipped"]
    assert not blend.correction.any()
    probe = _grid(step=17)
    np.testing.assert_array_equal(blend.transform(probe), model.transform(probe))


def test_correspondences_on_one_line_leave_the_model_and_say_so():
    """Manual handles along one line (the app) have no plane for a spline to fit."""
    mask = np.ones((H, W), bool)
    p = np.column_stack([np.linspace(20, 460, 40), np.full(40, 150.0)])
    q = _stretch(p)
    model = fit_affine(p, q, kind="rigid")
    blend = blend_spline(model, p, q, mask)
    assert blend.notes["nodes"] == 0 and blend.notes["flat_nodes"] > 0
    assert not blend.correction.any()
    # nearly on one line the spline's plane runs away (millions of px): left to the model
    rng = np.random.default_rng(0)
    for jitter in (1e-6, 1e-3, 1.0):
        pj = p + np.column_stack([np.zeros(40), rng.normal(0, jitter, 40)])
        b = blend_spline(fit_affine(pj, _stretch(pj), kind="rigid"), pj, _stretch(pj), mask)
        assert b.notes["nodes"] == 0 and not b.correction.any()
    # a real spread of matches beside such a line still gets its spline
    wide = _grid(step=8, x1=240)
    both = np.vstack([wide, p[p[:, 0] > 300]])
    b = blend_spline(fit_affine(both, _stretch(both), kind="rigid"), both, _stretch(both), mask)
    assert b.notes["nodes"] > 0
    on_line = p[p[:, 0] > 320]
    err = np.linalg.norm(b.transform(on_line) - _stretch(on_line), axis=1)
    assert err.max() < 2.0


def test_the_photometric_term_widens_the_blend():
    mask = np.ones((H, W), bool)
    p = _grid()
    q = p * 1.01 + [3.0, -2.0]  # the model fits it: sure everywhere without the flow
    model = fit_affine(p, q, kind="affine")
    plain = blend_spline(model, p, q, mask)
    assert plain.notes["blended_fraction"] < 0.05
    bad = np.full((H // 2, W // 2), 0.1, np.float32)
    bad[:, :60] = 8.0  # the flow disagrees on the left quarter only
    both = blend_spline(model, p, q, mask, disagreement=bad)
    assert both.notes["blended_fraction"] > plain.notes["blended_fraction"] + 0.1
    removed = np.zeros((H, W), bool)
    removed[:, :90] = True  # ... all of it within 40 px of removed wool: not used there
    beside = blend_spline(model, p, q, mask, disagreement=bad, removed=removed)
    assert beside.notes["blended_fraction"] == pytest.approx(plain.notes["blended_fraction"])


def test_pickles():
    mask = np.ones((H, W), bool)
    p = _grid()
    q = _stretch(p)
    blend = blend_spline(fit_affine(p, q, kind="rigid"), p, q, mask)
    again = pickle.loads(pickle.dumps(blend))
    probe = _grid(step=13) + 0.3
    np.testing.assert_array_equal(again.transform(probe), blend.transform(probe))
    assert again.name == "rigid+spline"


def _arap_case():
    yy, xx = np.mgrid[0:H, 0:W]
    mask = ((xx - 240) / 225.0) ** 2 + ((yy - 150) / 140.0) ** 2 < 1
    p = _grid(step=12, mask=mask)
    return mask, Matches(p, _stretch(p))


def test_fit_and_map_blends_final_solves_not_previews():
    mask, m = _arap_case()
    on = preset("sparse").with_overrides({"deform.unsure_spline": True, "deform.tear_stretch_px": 0})
    final, wool = fit_and_map(m, mask, mask, on)
    assert isinstance(final, SplineBlend) and isinstance(final.model, ARAPDeformation)
    mx, my = final.dense_map((H, W), mask)
    np.testing.assert_array_equal(wool.map_x, mx)
    preview, _ = fit_and_map(m, mask, mask, on, stretch=False)
    assert isinstance(preview, ARAPDeformation)
    off, _ = fit_and_map(m, mask, mask, on.with_overrides({"deform.unsure_spline": False}))
    assert isinstance(off, ARAPDeformation)
    # a blend warm-starts the next fit on its model's factorised system
    again = fit_deformation(m, mask, on, warm_start=final)
    assert isinstance(again, ARAPDeformation)
    assert again.solver.shares_system(model_of(final).solver)


def test_confidence_measures_the_model_beneath_a_blend():
    mask, m = _arap_case()
    cfg = preset("sparse").with_overrides({"deform.unsure_spline": True})
    from woolview.core.types import ImagePair
    from woolview.fitting import fit

    rgb = np.zeros((H, W, 3), np.uint8)
    result = fit(ImagePair(rgb, rgb), m, cfg, masks=(mask, mask))
    assert isinstance(result.deformation, SplineBlend)
    model = model_of(result.deformation)
    res = np.linalg.norm(model.transform(m.before_xy) - m.after_xy, axis=1)
    expected = confidence_map(mask, result.map_x, result.map_y, m, removed=result.removed,
                              residuals=res)
    got = registration_confidence(result)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(expected))
    np.testing.assert_allclose(got[mask], expected[mask])
    # measured on the blended map instead, the stretch would look followed
    on_map = confidence_map(mask, result.map_x, result.map_y, m, removed=result.removed)
    assert np.nanmean(on_map) > np.nanmean(got)


def test_simulated_correspondences_are_fitted_but_do_not_hold_the_wool():
    """Rows of an origin outside ``deform.support_origins`` (by default the simulation's)
    join the fit but not the spline or the confidence: the wool beside them stays unsure."""
    from woolview.core.types import ImagePair
    from woolview.fitting import fit

    mask, m = _arap_case()
    sim = m.before_xy[:, 0] > 330
    origin = np.where(sim, "physics", "dense")
    labelled = Matches(m.before_xy, m.after_xy, origin=origin)
    cfg = preset("sparse").with_overrides({"deform.method": "affine", "deform.unsure_spline": True})
    assert cfg.deform.support_origins == ["sparse", "dense", "manual"]
    rgb = np.zeros((H, W, 3), np.uint8)
    held = fit(ImagePair(rgb, rgb), labelled, cfg, masks=(mask, mask))
    every = fit(ImagePair(rgb, rgb), labelled, cfg.with_overrides(
        {"deform.support_origins": ["dense", "physics"]}), masks=(mask, mask))
    # one fit, two splines: the simulation's rows moved the model as much as any other
    model = model_of(held.deformation)
    np.testing.assert_allclose(model.transform(m.before_xy),
                               model_of(every.deformation).transform(m.before_xy))
    expected = blend_spline(model, m.before_xy[~sim], m.after_xy[~sim], mask)
    np.testing.assert_array_equal(held.deformation.correction, expected.correction)
    assert not np.array_equal(held.deformation.correction, every.deformation.correction)
    # the confidence counts only the rows that hold the wool
    res = np.linalg.norm(model.transform(m.before_xy[~sim]) - m.after_xy[~sim], axis=1)
    want = confidence_map(mask, held.map_x, held.map_y, labelled.subset(~sim),
                          removed=held.removed, residuals=res)
    got = registration_confidence(held)
    np.testing.assert_allclose(got[mask], want[mask])
    right = mask & (np.arange(W)[None, :] > 360)
    assert np.nanmean(got[right]) < 0.5 * np.nanmean(registration_confidence(every)[right])
