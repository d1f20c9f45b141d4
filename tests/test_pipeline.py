import cv2
import numpy as np
import pytest

from conftest import synthetic_pair
from helpers import fresh_python
from woolview.core.config import preset
from woolview.core.errors import Cancelled, TooFewMatchesError
from woolview.core.progress import CancelToken
from woolview.core.types import Matches
from woolview.deform import SplineBlend, layer_of, model_of
from woolview.demo import _truth_from_pair, BundledSample, evaluate_on_sample
from woolview.io import pair_from_arrays
from woolview.pipeline import OPTIONAL_STAGES, STAGES, register


@pytest.fixture(scope="module")
def sparse_results():
    out = {}
    for seed in (0, 1, 2):
        sp = synthetic_pair(seed)
        out[seed] = (sp, register(sp.image_pair(), preset("sparse")))
    return out


def test_map_contract(sparse_results):
    sp, r = sparse_results[0]
    h, w = sp.shape
    assert r.map_x.shape == (h, w) and r.map_y.shape == (h, w)
    assert r.map_x.dtype == np.float32 and r.map_y.dtype == np.float32
    assert np.isnan(r.map_x[~r.before_mask]).all()
    assert np.isfinite(r.map_x[r.before_mask]).all()
    assert r.removed.dtype == bool and not r.removed[~r.before_mask].any()
    warped = r.warped_after(sp.after)
    assert warped.shape == sp.before.shape
    kept = sp.before_mask & ~sp.removed & r.before_mask
    diff = np.abs(warped[kept].astype(int) - sp.before[kept].astype(int)).mean()
    assert diff < 12, diff
    # register fills in the confidence map (a plain fit does not)
    c = r.confidence
    assert c.dtype == np.float32 and c.shape == (h, w)
    assert np.isnan(c[~r.before_mask]).all() and (c[r.before_mask] >= 0).all()
    assert (c[r.before_mask] <= 1).all() and np.median(c[r.before_mask & ~r.removed]) > 0.5
    assert set(r.stages["confidence"]) >= {"median", "skirting_line_low_fraction"}
    assert "confidence" in r.timings and "confidence" in r.summary()["stages"]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sparse_finds_the_skirting_line(sparse_results, seed):
    sp, r = sparse_results[seed]
    scores = evaluate_on_sample(r, BundledSample(sp.image_pair(), _truth_from_pair(sp)))
    sl, mk, mp = scores["skirting_line_px"], scores["marker_error_px"], scores["map_error_px"]
    print(f"seed {seed}: line median {sl['median']:.2f} p90 {sl['p90']:.2f}; markers mean "
          f"{mk['mean']:.2f}; map mean {mp['mean']:.2f}; removed IoU {scores['removed_iou']:.3f}")
    assert sl["median"] < 5.0
    assert sl["p90"] < 12.0
    assert mk["mean"] < 2.0
    assert mp["mean"] < 1.5
    assert scores["removed_iou"] > 0.7


def test_sparse_beats_rigid_on_the_sample(sparse_results):
    sp, sparse = sparse_results[0]
    rigid = register(sp.image_pair(), preset("rigid"))
    truth = BundledSample(sp.image_pair(), _truth_from_pair(sp))
    s, r = evaluate_on_sample(sparse, truth), evaluate_on_sample(rigid, truth)
    assert s["map_error_px"]["mean"] < 0.5 * r["map_error_px"]["mean"]
    assert s["skirting_line_px"]["median"] < r["skirting_line_px"]["median"]


@pytest.mark.parametrize("deform", ["ed", "tps", "affine", "none"])
def test_every_deformation_runs_through_the_pipeline(deform):
    sp = synthetic_pair(1)
    r = register(sp.image_pair(), preset("sparse", deform__method=deform))
    assert np.isfinite(r.map_x[r.before_mask]).all()
    assert set(r.timings) >= ({"segment", "deform", "map", "skirting"})
    if deform == "none":
        assert len(r.putative) == 0
        np.testing.assert_allclose(r.map_x[r.before_mask],
                                   np.nonzero(r.before_mask)[1].astype(np.float32))


def test_progress_reports_every_stage():
    sp = synthetic_pair(0)
    seen = []
    register(sp.image_pair(), "sparse", progress=lambda s, f: seen.append((s, f)))
    stages = [s for s, _ in seen]
    for stage in STAGES:
        assert (stage in stages) == (stage not in OPTIONAL_STAGES), stage
    assert all(0.0 <= f <= 1.0 for _, f in seen)
    assert stages.index("segment") < stages.index("filter") < stages.index("skirting")


def test_cancel_stops_the_run():
    sp = synthetic_pair(0)
    token = CancelToken()

    def progress(stage, fraction):
        if stage == "filter":
            token.cancel()

    with pytest.raises(Cancelled):
        register(sp.image_pair(), "sparse", progress=progress, cancel=token)
    with pytest.raises(Cancelled):
        register(sp.image_pair(), "sparse", cancel=lambda: True)


def test_unrelated_photos_give_too_few_matches():
    a = synthetic_pair(0).before
    rng = np.random.default_rng(0)
    b = np.zeros_like(a)
    b[100:400, 300:900] = rng.integers(120, 200, (300, 600, 3), dtype=np.uint8)
    b = np.ascontiguousarray(b)
    with pytest.raises(TooFewMatchesError):
        register(pair_from_arrays(a, b), "sparse")


def test_registration_repeats_exactly():
    sp = synthetic_pair(1)
    a = register(sp.image_pair(), "sparse")
    b = register(sp.image_pair(), "sparse")
    np.testing.assert_array_equal(a.putative.before_xy, b.putative.before_xy)
    np.testing.assert_array_equal(a.inliers, b.inliers)
    np.testing.assert_array_equal(a.map_x, b.map_x)


@pytest.mark.filterwarnings("ignore:dense model was trained")  # half-resolution cells
@pytest.mark.parametrize("method", ["ed", "tps", "affine"])
def test_dense_preset_honours_the_configured_model(method):
    """The dense matches are fitted by the model the configuration names, and the report
    says which model that was."""
    from woolview.core.config import preset

    sp = synthetic_pair(0)
    cfg = preset("dense").with_overrides({
        "deform.method": method, "dense.grid_step": 6, "dense.cover_radius": 8.0,
        "dense.bin_size": 4, "dense.search_radius": 16, "dense.search_step": 2,
        "dense.seed_rounds": 0})
    r = register(sp.image_pair(), cfg)
    assert model_of(r.deformation).name == method
    # the presets' spline blend, then the stretch into the gaps beside the tear
    assert r.summary()["deformation"] == f"{method}+spline+gap"
    assert r.summary()["spline_blend"] == layer_of(r.deformation, SplineBlend).notes
    assert r.summary()["gap_stretch"] == r.deformation.notes
    assert len(r.dense_matches) > 0
    assert set(r.correspondences.origin) == {"sparse", "dense"}
    assert r.confidence is not None and "refine" in r.stages  # with the flow term


def test_dense_without_a_model_is_a_config_error():
    from woolview.core.config import preset
    from woolview.core.errors import ConfigError

    with pytest.raises(ConfigError, match="densify needs deform.method"):
        preset("dense", deform__method="none")


def test_register_is_the_fit_of_its_own_correspondences():
    """register = matching + filtering + fit: fitting its correspondences again (from a
    saved project, say) gives the very same registration."""
    from woolview.fitting import fit

    sp = synthetic_pair(1)
    pair = sp.image_pair()
    r = register(pair, "sparse")
    again = fit(pair, r.correspondences, r.config)
    for a, b in ((again.map_x, r.map_x), (again.map_y, r.map_y), (again.removed, r.removed)):
        np.testing.assert_array_equal(a, b)
    assert len(again.skirting_line) == len(r.skirting_line)
    # a zero weight takes a correspondence out of the fit, a larger one pulls harder
    c = r.correspondences
    w = np.ones(len(c))
    w[: len(c) // 2] = 0.0
    half = fit(pair, Matches(c.before_xy, c.after_xy, c.score, c.origin, w), r.config,
               masks=(r.before_mask, r.after_mask))
    ref = fit(pair, c.subset(slice(len(c) // 2, None)), r.config,
              masks=(r.before_mask, r.after_mask))
    np.testing.assert_allclose(half.map_x, ref.map_x, atol=1e-3, equal_nan=True)


def test_cells_near_the_tear_stretch_in_a_second_fit():
    """Generated wool stretches by a third at the skirting line: rigid cells fall short
    there and push the line into the removed wool; the second fit, with the cells near
    the removed wool free to stretch (deform.tear_stretch_px), places it."""
    from woolview.eval import mask_iou

    sp = synthetic_pair(12)
    pair = sp.image_pair()
    truth = BundledSample(pair, _truth_from_pair(sp))
    rigid = register(pair, preset("sparse").with_overrides({"deform.tear_stretch_px": 0}))
    stretched = register(pair, "sparse")
    assert stretched.config.deform.tear_stretch_px > 0
    zone = model_of(stretched.deformation).solver.stretch
    assert zone is not None and 0 < zone.mean() < 0.5
    assert model_of(rigid.deformation).solver.stretch is None
    line = {k: evaluate_on_sample(r, truth)["skirting_line_px"]["median"]
            for k, r in (("rigid", rigid), ("stretched", stretched))}
    iou = {k: mask_iou(r.removed, sp.removed) for k, r in (("rigid", rigid), ("stretched", stretched))}
    print(line, iou)
    assert line["stretched"] < 0.7 * line["rigid"]
    assert iou["stretched"] > iou["rigid"] + 0.01
    # kept wool far from the tear keeps the same map
    near = cv2.dilate(sp.removed.astype(np.uint8), np.ones((201, 201), np.uint8)).astype(bool)
    far = sp.before_mask & ~near
    diff = np.hypot(stretched.map_x - rigid.map_x, stretched.map_y - rigid.map_y)[far]
    assert np.nanmedian(diff) < 0.3


def test_pipeline_imports_only_the_first_stages_and_names_the_fit_stages():
    """Importing the pipeline loads neither SciPy nor numba (a caller may import those on
    another thread while the first stages run); its stage list ends with the fit's."""
    from woolview.fitting import FIT_STAGES
    from woolview.pipeline import STAGES

    assert STAGES[-len(FIT_STAGES) + 1:] == FIT_STAGES[1:]
    code = ("import sys, woolview.pipeline, woolview.outputs; "
            "print(sorted(m for m in ('scipy', 'numba', 'skimage', 'woolview.fitting') "
            "if m in sys.modules))")
    assert fresh_python(code) == ["[]"]


def test_a_sparse_registration_loads_neither_numba_nor_scipy_interpolate():
    """The ARAP filter is plain Python and NumPy: a ``sparse`` registration (and the
    command's helper thread, :func:`woolview.pipeline.preload`) leaves numba unloaded,
    which costs a fresh process about 0.45 s of a core; ``dense`` preloads its loops.
    The spline blend solves its local splines itself (woolview.deform.local_tps), so
    ``scipy.interpolate`` and the ``scipy.optimize`` it imports (0.12-0.15 s of a core)
    stay unloaded, though the blend runs."""
    code = (
        "import sys\n"
        "from woolview.core.config import preset\n"
        "from woolview.pipeline import preload, register\n"
        "from woolview.synthetic import make_sample_pair\n"
        "pair = make_sample_pair(0)\n"
        "preload(preset('sparse'))\n"
        "r = register(pair.image_pair(), preset('sparse'))\n"
        "print(type(r.deformation).__name__, r.deformation.notes['nodes'] > 0)\n"
        "print(sorted(m for m in ('numba', 'scipy.interpolate', 'scipy.optimize') "
        "if m in sys.modules))\n"
        "preload(preset('dense'))\n"
        "print('numba' in sys.modules)\n"
    )
    assert fresh_python(code) == ["SplineBlend", "True", "[]", "True"]


def test_the_dense_loops_preloaded_are_the_ones_a_dense_registration_calls():
    """``woolview.dense._kernels.load_kernels`` calls each compiled loop with the argument
    types the dense stage passes: a registration afterwards adds no specialisation (one
    more would be compiled, or loaded, a second time)."""
    code = (
        "from woolview.dense import _kernels as K\n"
        "from woolview.core.config import preset\n"
        "from woolview.pipeline import register\n"
        "from woolview.synthetic import make_sample_pair\n"
        "K.load_kernels()\n"
        "before = (len(K.window_distances.signatures), len(K.orientation_split.signatures))\n"
        "r = register(make_sample_pair(0).image_pair(), preset('dense'))\n"
        "assert r.stages['dense']\n"
        "print(*before, len(K.window_distances.signatures), len(K.orientation_split.signatures))\n"
    )
    assert fresh_python(code) == ["1", "1", "1", "1"]
