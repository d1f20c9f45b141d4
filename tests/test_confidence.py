"""The per-pixel registration confidence (woolview.refine.confidence), its line figures,
the dashed overlay and the register outputs that carry it, on generated pairs with
exact truth."""

import hashlib
import io
import json
import zipfile

import numpy as np
import pytest

from woolview.core.config import preset
from woolview.core.types import ImagePair, Matches
from woolview.fitting import fit
from woolview.outputs import MANIFEST, RESULT_FILES, load_result, save_result
from woolview.refine import (
    LOW_CONFIDENCE,
    confidence_map,
    confidence_summary,
    line_confidence,
    registration_confidence,
)
from woolview.synthetic import make_sample_pair
from woolview.viz import draw_confidence, draw_overlay
from woolview.viz.draw import UNSURE_COLOUR


@pytest.fixture(scope="module")
def sample():
    return make_sample_pair(3, size=(600, 300))


def _true_matches(sp, step=12, keep=None):
    """Correspondences on a grid of kept wool, placed by the true map."""
    h, w = sp.before_mask.shape
    yy, xx = np.mgrid[step // 2:h:step, step // 2:w:step]
    sel = sp.before_mask[yy, xx] & ~sp.removed[yy, xx]
    if keep is not None:
        sel &= keep[yy, xx]
    xs, ys = xx[sel], yy[sel]
    after = np.column_stack([sp.map_x[ys, xs], sp.map_y[ys, xs]]).astype(np.float64)
    return Matches(np.column_stack([xs, ys]).astype(np.float64), after)


def _disc(shape, centre, radius):
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    return (xx - centre[0]) ** 2 + (yy - centre[1]) ** 2 <= radius ** 2


def _kept_centre(sp, margin=60):
    """A kept-wool pixel at least ``margin`` px from removed wool and the fleece's edge."""
    import cv2

    kept = (sp.before_mask & ~sp.removed).astype(np.uint8)
    dist = cv2.distanceTransform(kept, cv2.DIST_L2, 5)
    y, x = np.unravel_index(np.argmax(dist), dist.shape)
    assert dist[y, x] >= margin
    return int(x), int(y)


def test_exact_correspondences_are_sure_and_nan_outside_the_fleece(sample):
    conf = confidence_map(sample.before_mask, sample.map_x, sample.map_y, _true_matches(sample))
    assert conf.dtype == np.float32 and conf.shape == sample.before_mask.shape
    assert np.isnan(conf[~sample.before_mask]).all()
    inside = conf[sample.before_mask]
    assert np.isfinite(inside).all() and inside.min() >= 0.0 and inside.max() <= 1.0
    kept = sample.before_mask & ~sample.removed
    assert np.median(conf[kept]) > 0.9


def test_lower_far_from_correspondences(sample):
    c = _kept_centre(sample)
    hole = _disc(sample.before_mask.shape, c, 70)
    conf = confidence_map(sample.before_mask, sample.map_x, sample.map_y,
                          _true_matches(sample, keep=~hole))
    assert conf[c[1], c[0]] < 0.2  # 70 px from the nearest correspondence
    ring = _disc(sample.before_mask.shape, c, 140) & ~_disc(sample.before_mask.shape, c, 100)
    ring &= sample.before_mask & ~sample.removed
    assert np.median(conf[ring]) > 0.85
    # no correspondence at all: nothing is supported
    none = confidence_map(sample.before_mask, sample.map_x, sample.map_y, Matches.empty())
    assert (none[sample.before_mask] == 0).all()


def test_lower_where_correspondences_disagree(sample):
    m = _true_matches(sample)
    c = _kept_centre(sample)
    near = np.hypot(*(m.before_xy - c).T) < 40
    rng = np.random.default_rng(1)
    planted = m.after_xy.copy()
    planted[near] += rng.normal(0, 1, (near.sum(), 2)) * 15 + 20  # outliers, off the map
    bad = Matches(m.before_xy, planted)
    conf = confidence_map(sample.before_mask, sample.map_x, sample.map_y, bad)
    clean = confidence_map(sample.before_mask, sample.map_x, sample.map_y, m)
    assert near.sum() > 20
    assert conf[c[1], c[0]] < 0.1 < 0.9 < clean[c[1], c[0]]
    far = ~_disc(sample.before_mask.shape, c, 150) & sample.before_mask & ~sample.removed
    np.testing.assert_allclose(conf[far], clean[far], atol=0.02)
    # rows of weight 0 (rejected) do not count against the map
    ignored = confidence_map(sample.before_mask, sample.map_x, sample.map_y, bad,
                             weights=np.where(near, 0.0, 1.0))
    assert ignored[c[1], c[0]] > conf[c[1], c[0]]


def test_flow_disagreement_lowers_it_only_where_measured(sample):
    m = _true_matches(sample)
    h, w = sample.before_mask.shape
    c = _kept_centre(sample)
    half = np.full((h // 2, w // 2), 0.2, np.float32)  # at the flow's half resolution
    half[sample.removed[::2, ::2]] = np.nan
    half[_disc(half.shape, (c[0] / 2, c[1] / 2), 25)] = 4.0  # flows that disagree
    conf = confidence_map(sample.before_mask, sample.map_x, sample.map_y, m, disagreement=half)
    base = confidence_map(sample.before_mask, sample.map_x, sample.map_y, m)
    assert conf[c[1], c[0]] < 0.2 and base[c[1], c[0]] > 0.9
    # removed wool (NaN: not measured) keeps the other terms
    deep = np.argwhere(sample.removed)
    y, x = deep[len(deep) // 2]
    assert conf[y, x] == pytest.approx(base[y, x], abs=0.05)

    # along removed wool the flow disagrees whatever the map (the after photo has no wool
    # there): given the removed mask, that band is not used
    import cv2

    from woolview.refine.confidence import FLOW_EDGE_PX

    near = cv2.distanceTransform((~sample.removed).astype(np.uint8), cv2.DIST_L2, 5)
    band = (near > 0) & (near < 25)
    edge = np.where(band[::2, ::2], 20.0, half).astype(np.float32)
    hit = confidence_map(sample.before_mask, sample.map_x, sample.map_y, m, disagreement=edge)
    spared = confidence_map(sample.before_mask, sample.map_x, sample.map_y, m,
                            disagreement=edge, removed=sample.removed)
    ring = band & sample.before_mask & (near > 8)
    assert np.median(hit[ring]) < 0.1 and np.median(spared[ring]) > 0.8 and FLOW_EDGE_PX > 25
    np.testing.assert_allclose(spared[c[1], c[0]], conf[c[1], c[0]], atol=0.02)

    # the disagreement on the cells the confidence reads it on (as a project keeps it)
    # gives the same confidence, to the bit
    from woolview.deform.support import disagreement_cells

    cells = disagreement_cells(edge, (h, w))
    assert cells.shape == (-(-h // 4), -(-w // 4)) and disagreement_cells(cells, (h, w)) is cells
    for removed in (None, sample.removed):
        again = confidence_map(sample.before_mask, sample.map_x, sample.map_y, m,
                               disagreement=cells, removed=removed)
        first = confidence_map(sample.before_mask, sample.map_x, sample.map_y, m,
                               disagreement=edge, removed=removed)
        assert np.array_equal(again, first, equal_nan=True)


def test_line_confidence_per_vertex():
    h, w = 200, 300
    conf = np.full((h, w), np.nan, np.float32)
    conf[20:180, 20:280] = 0.9
    conf[20:180, 150:280] = 0.2
    removed = np.zeros((h, w), bool)
    removed[100:180, 20:280] = True
    conf[removed] = 0.0  # removed wool: no correspondence there
    line = np.column_stack([np.arange(30, 271, 20), np.full(13, 100.0)])
    other = np.array([[60.0, 60.0], [240.0, 60.0]])
    got = line_confidence(conf, [line, other], removed=removed)
    assert [len(v) for v in got] == [13, 2]
    left, right = got[0][line[:, 0] < 130], got[0][line[:, 0] > 170]
    np.testing.assert_allclose(left, 0.9, atol=1e-4)  # the kept side only
    np.testing.assert_allclose(right, 0.2, atol=1e-4)
    np.testing.assert_allclose(got[1], [0.9, 0.2], atol=1e-4)
    # without the removed mask the zeros of the removed side pull it down
    assert (line_confidence(conf, [line])[0][line[:, 0] < 130] < 0.7).all()
    # a vertex with no kept wool near it is unsure
    assert line_confidence(conf, [np.array([[5.0, 5.0], [6.0, 5.0]])])[0].tolist() == [0.0, 0.0]
    s = confidence_summary(conf, np.isfinite(conf), removed, [line])
    assert s["low"] == LOW_CONFIDENCE and 0.4 < s["skirting_line_low_fraction"] < 0.6


def test_line_confidence_is_the_disk_mean_of_kept_wool():
    """Each vertex: the mean of the finite, not removed confidence within the radius's
    disk (cv2's ellipse element), written out pixel by pixel; at the photo's border
    too, with repeated and fractional vertices and an empty polyline."""
    import cv2

    rng = np.random.default_rng(4)
    h, w, r = 60, 90, 5
    conf = rng.random((h, w)).astype(np.float32)
    conf[rng.random((h, w)) < 0.3] = np.nan
    removed = rng.random((h, w)) < 0.2
    lines = [np.array([[0.0, 0.0], [0.4, 0.6], [89.0, 59.0], [45.2, 30.7], [45.2, 30.7]]),
             np.empty((0, 2)), rng.random((40, 2)) * [w + 10, h + 10] - 5]
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)).astype(bool)
    kept = np.isfinite(conf) & ~removed
    got = line_confidence(conf, lines, removed=removed, radius=r)
    assert [len(v) for v in got] == [5, 0, 40]
    for line, values in zip(lines, got):
        for (x, y), v in zip(line, values):
            cx, cy = min(max(int(np.rint(x)), 0), w - 1), min(max(int(np.rint(y)), 0), h - 1)
            total, n = 0.0, 0
            for dy in range(-r, r + 1):
                for dx in range(-r, r + 1):
                    yy, xx = cy + dy, cx + dx
                    if disk[dy + r, dx + r] and 0 <= yy < h and 0 <= xx < w and kept[yy, xx]:
                        total += float(conf[yy, xx])
                        n += 1
            assert v == pytest.approx(total / n if n else 0.0, abs=1e-6)


def _magenta(img):
    r, g, b = (img[..., k].astype(int) for k in range(3))
    return (r > 170) & (b > 170) & (g < 90)


def test_overlay_dashes_unsure_stretches_only():
    h, w = 240, 400
    before = np.full((h, w, 3), 128, np.uint8)
    removed = np.zeros((h, w), bool)
    removed[:100] = True
    line = np.column_stack([np.linspace(20, 380, 37), np.full(37, 100.0)])
    sure = np.full(37, 0.9)
    plain = draw_overlay(before, removed, [line])
    assert not _magenta(plain).any()
    same = draw_overlay(before, removed, [line], line_confidence=[sure], low_confidence=0.5)
    np.testing.assert_array_equal(same, plain)

    conf = sure.copy()
    conf[line[:, 0] > 200] = 0.3  # the right part unsure
    img = draw_overlay(before, removed, [line], line_confidence=[conf], low_confidence=0.5)
    band = _magenta(img[90:111])
    cols = np.flatnonzero(band.any(axis=0))
    assert cols.size and cols.min() >= 190 and cols.max() <= 390
    # dashed: along the unsure stretch magenta alternates with gaps
    on = band[:, 205:375].any(axis=0)
    assert 0.3 < on.mean() < 0.7
    # a legend tells what the dashes mean (bottom left), and only then
    assert _magenta(img[h - 40:]).any() and not _magenta(same[h - 40:]).any()
    # a threshold below every vertex draws no dash
    low = draw_overlay(before, removed, [line], line_confidence=[conf], low_confidence=0.2)
    assert not _magenta(low).any()
    assert tuple(UNSURE_COLOUR) == (255, 0, 255)


def test_draw_confidence_colours():
    before = np.full((10, 30, 3), 100, np.uint8)
    conf = np.full((10, 30), np.nan, np.float32)
    conf[:, 10:20] = 0.0
    conf[:, 20:] = 1.0
    img = draw_confidence(before, conf)
    assert img.shape == before.shape and img.dtype == np.uint8
    assert (img[:, :10] == 35).all()  # background darkened
    r, g = img[..., 0].astype(int), img[..., 1].astype(int)
    assert (r[:, 10:20] > 150).all() and (g[:, 10:20] < 60).all()  # red: unsure
    assert (g[:, 20:] > 150).all() and (r[:, 20:] < 60).all()  # green: sure
    removed = np.zeros((10, 30), bool)
    removed[:, 10:20] = True  # unsure by construction: drawn as the background
    img = draw_confidence(before, conf, removed=removed)
    assert (img[:, :20] == 35).all() and (img[:, 20:, 1] > 150).all()


@pytest.fixture(scope="module")
def fitted(sample):
    """A plain fit of exact correspondences (no confidence, as the app's re-fit)."""
    pair = ImagePair(sample.before, sample.after, name="synthetic")
    result = fit(pair, _true_matches(sample, step=16), preset("sparse"))
    assert result.confidence is None
    return pair, result


def test_registration_confidence_of_a_fit(sample, fitted):
    _, result = fitted
    conf = registration_confidence(result)
    assert np.isnan(conf[~result.before_mask]).all()
    kept = result.before_mask & ~result.removed
    assert np.median(conf[kept]) > 0.8

    # a fit given the refinement's flow disagreement (a re-solve or re-fit of a refined
    # run) keeps its photometric term without the refinement at hand
    import dataclasses

    h, w = result.before_mask.shape
    flow = np.full((h // 2, w // 2), 0.1, np.float32)
    flow[:, : w // 4] = 6.0
    refitted = dataclasses.replace(result, disagreement=flow)
    with_flow = registration_confidence(refitted)
    from types import SimpleNamespace

    expected = registration_confidence(result, refinement=SimpleNamespace(disagreement=flow))
    assert np.array_equal(with_flow, expected, equal_nan=True)
    left = kept.copy()
    left[:, w // 3:] = False
    assert np.median(with_flow[left]) < 0.1 < np.median(conf[left])


def _npz_without(path, name):
    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist() if n != f"{name}.npy"}
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for n, data in members.items():
            z.writestr(n, data)
    path.write_bytes(buf.getvalue())


def _fingerprint(path):
    data = path.read_bytes()
    return {"bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def test_outputs_carry_the_confidence_and_format_1_still_loads(fitted, tmp_path):
    pair, result = fitted
    paths = save_result(result, pair, tmp_path / "new")
    assert result.confidence is None and "confidence" not in result.stages  # left as it was
    assert paths["confidence"].name == "confidence.png" and paths["confidence"].stat().st_size
    loaded = load_result(tmp_path / "new")
    assert loaded.manifest["format"] == 2
    conf = loaded.arrays["confidence"]
    assert conf.dtype == np.float16 and conf.shape == result.before_mask.shape
    assert np.isnan(conf[~result.before_mask]).all()
    inside = conf[result.before_mask].astype(np.float32)
    np.testing.assert_allclose(inside, registration_confidence(result)[result.before_mask],
                               atol=1e-3)
    stage = loaded.report["stages"]["confidence"]
    assert set(stage) == {"median", "low", "kept_low_fraction", "skirting_line_low_fraction"}

    # a folder of format 1 (written before the confidence existed) still loads
    out = tmp_path / "new"
    (out / "confidence.png").unlink()
    _npz_without(out / "registration.npz", "confidence")
    manifest = json.loads((out / MANIFEST).read_text())
    manifest["format"] = 1
    manifest["files"] = {n: _fingerprint(out / n) for n in RESULT_FILES.values()
                         if n != "confidence.png"}
    (out / MANIFEST).write_text(json.dumps(manifest))
    old = load_result(out)
    assert "confidence" not in old.arrays and "confidence" not in old.paths
    assert old.arrays["map_x"].shape == result.before_mask.shape

    # format 2 promises the array: a format-2 folder without it is refused
    manifest["format"] = 2
    manifest["files"]["confidence.png"] = {"bytes": 0, "sha256": ""}
    (out / "confidence.png").write_bytes(b"")
    manifest["files"]["confidence.png"] = _fingerprint(out / "confidence.png")
    (out / MANIFEST).write_text(json.dumps(manifest))
    from woolview.core.errors import IncompleteResultError

    with pytest.raises(IncompleteResultError, match="lacks confidence"):
        load_result(out)


def test_eval_splits_moved_markers_by_confidence():
    """eval's per-marker confidence: results.csv columns, markers.csv, a summary line."""
    import csv

    from woolview.eval.markers_error import MarkerErrors, confidence_split, marker_errors
    from woolview.eval.runner import Evaluation, PairRun, markers_csv, results_csv, summary_markdown

    # marker_errors samples the confidence at each kept before marker
    conf = np.full((50, 80), np.nan, np.float32)
    conf[:, :40], conf[:, 40:70] = 0.2, 0.9
    mx, my = (a.astype(np.float32) for a in np.meshgrid(np.arange(80), np.arange(50)))

    class Truth:
        before_xy = np.array([[10.0, 10.0], [50.0, 20.0], [75.0, 5.0], [30.0, 30.0]])
        after_xy = before_xy + [30.0, 0.0]
        removed = np.array([False, False, False, True])

    me = marker_errors(mx, my, np.zeros((50, 80), bool), Truth, confidence=conf)
    np.testing.assert_allclose(me.confidence[:2], [0.2, 0.9])
    assert len(me.confidence) == 3 and np.isnan(me.confidence[2])  # outside the fleece

    def run(pair, method, errors, confidence):
        n = len(errors)
        xy = np.column_stack([np.arange(n) * 10.0 + 5, np.full(n, 20.0)])
        m = MarkerErrors(xy, xy, xy, np.asarray(errors, float), np.full(n, 40.0),
                         np.zeros(0, bool), np.zeros(0, bool),
                         confidence=None if confidence is None else np.asarray(confidence, float))
        return PairRun(pair, method, True, 1.0, markers=m)

    runs = [run("fleece00/00", "dense", [20, 30, 4, 6], [0.1, 0.3, 0.8, np.nan]),
            run("fleece00/01", "dense", [10, 2], [0.4, 0.95]),
            run("fleece00/00", "dis", [5, 5], None)]
    ev = Evaluation(["dense", "dis"], runs, {}, {})
    split = confidence_split([r.markers for r in runs], LOW_CONFIDENCE)
    assert (split["low_n"], split["low_median_px"], split["high_n"], split["high_median_px"]) == (
        3, 20.0, 2, 3.0)
    rows = list(csv.DictReader(io.StringIO(results_csv(ev))))
    assert rows[0]["moved_low_conf_n"] == "2" and rows[0]["moved_low_conf_median_px"] == "25.0"
    assert rows[0]["moved_high_conf_n"] == "1" and rows[0]["moved_high_conf_median_px"] == "4.0"
    assert rows[2]["moved_low_conf_n"] == ""  # a peer has no confidence
    per_marker = list(csv.DictReader(io.StringIO(markers_csv(ev))))
    assert len(per_marker) == 8
    assert per_marker[0]["confidence"] == "0.1" and per_marker[3]["confidence"] == ""
    assert per_marker[-1]["method"] == "dis" and per_marker[-1]["confidence"] == ""
    md = summary_markdown(ev)
    line = next(ln for ln in md.splitlines() if ln.startswith("- dense: moved markers"))
    assert "< 0.5: 3, median 20.0 px" in line and "the others: 2, median 3.0 px" in line
    assert "(median ratio 6.7)" in line and "- dis:" not in md
