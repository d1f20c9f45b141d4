"""The app's re-solve engine (plain Python, no Qt): exact display maps, warm-started
re-solves, solver rebuilds when the handles change, and cancellation."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from woolview.app.solve import SolveEngine, SolveRequest, display_scale
from woolview.core.config import preset
from woolview.core.errors import Cancelled, TooFewMatchesError
from woolview.core.types import ImagePair
from woolview.deform import model_of
from woolview.fitting import map_wool

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data"


@lru_cache(maxsize=1)
def _registered():
    from woolview.io import load_pair
    from woolview.pipeline import register

    pair = load_pair(SAMPLE / "before.png", SAMPLE / "after.png")
    return pair, register(pair, preset("sparse"))


def _request(result, gen=1, preview=False, shift=(0.0, 0.0), index=0):
    m = result.matches
    after = m.after_xy.copy()
    after[index] += shift
    return SolveRequest(gen, m.before_xy.copy(), after, m.before_xy.copy(), after.copy(), preview)


def test_display_scale():
    assert display_scale((514, 1232), 16) == 1
    assert display_scale((1028, 2464), 16, max_side=700) == 4  # a drag's preview of fleece00
    assert display_scale((1028, 2464), 16) == 2
    assert display_scale((1028, 2464), 12) == 2
    assert display_scale((3000, 6000), 16) == 8  # 6000/4 > 1400, and 5 does not divide 16


def test_display_map_is_the_full_map_subsampled():
    pair, result = _registered()
    big = ImagePair(np.repeat(np.repeat(pair.before, 2, 0), 2, 1),
                    np.repeat(np.repeat(pair.after, 2, 0), 2, 1))
    # the same registration viewed as a 2x image: masks, mesh and map scaled by 2
    import dataclasses

    mesh = model_of(result.deformation).mesh
    from woolview.deform import ARAPDeformation

    deform2 = ARAPDeformation(dataclasses.replace(mesh, spacing=mesh.spacing * 2,
                                                  vertices=mesh.vertices * 2),
                              model_of(result.deformation).deformed * 2)
    bm = np.repeat(np.repeat(result.before_mask, 2, 0), 2, 1)
    r2 = dataclasses.replace(result, deformation=deform2, before_mask=bm,
                             after_mask=np.repeat(np.repeat(result.after_mask, 2, 0), 2, 1))
    engine = SolveEngine(big, r2, max_side=1400)
    assert engine.scale == 2
    small = map_wool(deform2, bm, r2.after_mask, scale=engine.scale)
    fx, fy = deform2.dense_map(big.shape, bm)
    assert small.map_x.shape == fx[::2, ::2].shape
    np.testing.assert_array_equal(small.map_x, fx[::2, ::2])
    np.testing.assert_array_equal(small.map_y, fy[::2, ::2])
    full = map_wool(deform2, bm, r2.after_mask)
    # the preview's removed wool is the full one seen at half resolution, up to its edge
    assert np.mean(small.removed != full.removed[::2, ::2]) < 0.005


def test_move_resolves_warm_and_add_rebuilds():
    pair, result = _registered()
    engine = SolveEngine(pair, result)
    out = engine.solve(_request(result, preview=True, shift=(10.0, 0.0)))
    assert out.preview and not out.rebuilt and out.result is None
    # a preview is mapped coarser than the display (1/2 for the 1232 px sample) and has
    # no residuals; its line is in full-resolution pixels all the same
    assert engine.scale == 1 and engine.preview_scale == out.scale == 2
    assert out.warped.shape[:2] == (257, 616) and out.removed.any() and out.lines
    assert len(out.residual) == 0
    assert out.iterations <= 2
    full = engine.solve(_request(result, gen=2, shift=(10.0, 0.0)))
    assert not full.preview and full.result is not None
    from woolview.skirting import distance_between_lines

    assert np.median(distance_between_lines(out.lines, full.lines)) < 2.0  # full-res pixels
    assert full.result.deformation is engine.deformation
    p = result.matches.before_xy[:1]
    q0 = result.deformation.transform(p)[0]
    q1 = full.result.deformation.transform(p)[0]
    assert q1[0] > q0[0] + 1.0
    assert full.result.putative is result.putative  # the pipeline's matches are kept
    assert len(full.residual) == len(result.matches)

    m = result.matches
    req = SolveRequest(3, np.vstack([m.before_xy, [[600.0, 250.0]]]),
                       np.vstack([m.after_xy, [[620.0, 250.0]]]),
                       m.before_xy, m.after_xy, False)
    added = engine.solve(req)
    assert added.rebuilt and model_of(engine.deformation).solver.n_handles == len(m) + 1


def test_too_few_handles_and_cancel():
    pair, result = _registered()
    engine = SolveEngine(pair, result)
    m = result.matches
    with pytest.raises(TooFewMatchesError):
        engine.solve(SolveRequest(1, m.before_xy[:2], m.after_xy[:2], m.before_xy, m.after_xy))
    with pytest.raises(Cancelled):
        engine.solve(_request(result, shift=(5.0, 5.0)), cancel=lambda: True)


def test_output_from_result_matches_the_result():
    pair, result = _registered()
    engine = SolveEngine(pair, result)
    out = engine.output_from_result(result)
    assert out.result is result and np.array_equal(out.removed, result.removed)
    m = result.matches
    expected = np.linalg.norm(result.deformation.transform(m.before_xy) - m.after_xy, axis=1)
    np.testing.assert_array_equal(out.residual, expected)
    assert np.median(out.residual) < 2.0  # the deformation was fitted to these matches


def test_non_mesh_models_are_refitted():
    from woolview.pipeline import register

    pair, _ = _registered()
    rigid = register(pair, preset("rigid"))
    engine = SolveEngine(pair, rigid)
    assert not engine.is_arap
    out = engine.solve(_request(rigid, preview=True, shift=(3.0, 0.0)))
    assert out.rebuilt and out.warped.shape[:2] == (257, 616)
    full = engine.solve(_request(rigid, gen=2, shift=(3.0, 0.0)))
    assert full.result is not None and full.result.deformation.name == "affine"


def test_final_solves_place_the_spline_as_the_run_did():
    """A re-solve blends the spline with the run's photometric disagreement, so an edit
    does not change where the spline takes over by itself."""
    import dataclasses

    from woolview.fitting import fit

    pair, result = _registered()
    h, w = pair.shape
    bad = np.full((h // 2, w // 2), 0.1, np.float32)
    bad[:, : w // 4] = 8.0  # the flow disagrees on the left half of the fleece
    run = fit(pair, result.matches, result.config, masks=(result.before_mask, result.after_mask),
              disagreement=bad)
    assert run.disagreement is bad
    plain = fit(pair, result.matches, result.config, masks=(result.before_mask, result.after_mask))
    with_flow = run.deformation.notes["blended_fraction"]
    assert with_flow > plain.deformation.notes["blended_fraction"] + 0.05
    engine = SolveEngine(pair, dataclasses.replace(result, deformation=run.deformation,
                                                   disagreement=bad))
    out = engine.solve(_request(result))
    assert out.result.disagreement is bad
    assert out.result.deformation.notes["blended_fraction"] == pytest.approx(with_flow, abs=0.01)


def test_a_refit_and_a_reopened_project_place_the_spline_as_the_run_did(tmp_path):
    """The app's re-fit (Ctrl+Shift+R, and the re-fit of a reopened project) fits the
    table with the run's flow disagreement, which the project keeps."""
    import dataclasses

    from woolview import project as pj
    from woolview.app import jobs
    from woolview.app.session import Session
    from woolview.core.tables import MatchTable
    from woolview.fitting import fit

    pair, result = _registered()
    h, w = pair.shape
    bad = np.full((h // 2, w // 2), 0.1, np.float32)
    bad[:, : w // 4] = 8.0
    masks = (result.before_mask, result.after_mask)
    run = dataclasses.replace(
        fit(pair, result.matches, result.config, masks=masks, disagreement=bad),
        putative=result.putative, inliers=result.inliers)
    session = Session(pair, result.config, MatchTable.from_result(run), result=run)
    assert session.disagreement is bad
    share = run.deformation.notes["blended_fraction"]

    refitted = jobs.refit(pair, session.matches, session.config, disagreement=session.disagreement)
    assert refitted.disagreement is bad
    assert refitted.deformation.notes["blended_fraction"] == pytest.approx(share, abs=1e-9)
    plain = jobs.refit(pair, session.matches, session.config)
    assert plain.deformation.notes["blended_fraction"] < share - 0.05

    path = pj.save_project(tmp_path / "p", session.to_project())
    back = pj.load_project(path)
    assert back.flow_disagreement.shape == (-(-h // 4), -(-w // 4))  # the cells the fit reads
    reopened = Session(pair, back.config, back.matches, saved_disagreement=back.flow_disagreement)
    assert reopened.disagreement is back.flow_disagreement
    again = jobs.refit(pair, reopened.matches, reopened.config, disagreement=reopened.disagreement)
    assert np.array_equal(again.map_x, refitted.map_x, equal_nan=True)
    assert np.array_equal(again.map_y, refitted.map_y, equal_nan=True)
    # once the re-fit is the session's result, its disagreement goes on to the next save
    reopened.result = again
    assert reopened.disagreement is back.flow_disagreement


def test_a_saved_flow_disagreement_must_fit_the_photos():
    from woolview.app.project_fields import clean_disagreement

    cells = np.zeros((257, 616), np.float32)
    assert clean_disagreement(None, (1028, 2464)) == (None, [])
    assert clean_disagreement(cells, (1028, 2464))[0] is cells
    assert clean_disagreement(np.zeros((514, 1232), np.float32), (1028, 2464))[0] is not None
    for shape in ((1028, 2464), (514, 1232)):  # another pair's, or photos resized
        got, why = clean_disagreement(np.zeros((300, 300), np.float32), shape)
        assert got is None and "does not fit" in why[0] and "without it" in why[0]
    got, why = clean_disagreement(cells, (257 * 2, 616 * 2 // 3))
    assert got is None and len(why) == 1
