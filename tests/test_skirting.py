import json

import numpy as np
import pytest

from woolview.skirting import (
    distance_between_lines,
    from_geojson,
    line_length,
    removed_mask,
    skirting_line,
    to_geojson,
    warp_to_before,
)

H, W = 200, 300


def _identity():
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    return xx, yy


def _masks():
    before = np.zeros((H, W), bool)
    before[40:160, 50:250] = True
    after = before.copy()
    after[:, 180:] = False
    return before, after


def test_removed_is_the_part_mapped_outside_the_after_fleece():
    before, after = _masks()
    mx, my = _identity()
    mx[~before] = np.nan
    my[~before] = np.nan
    removed = removed_mask(before, after, mx, my, min_area=0, smooth_radius=0)
    truth = before & ~after
    assert np.abs(removed.astype(int) - truth).sum() <= 2 * 120
    assert not removed[~before].any()


def test_out_of_frame_wool_is_kept_where_the_after_fleece_reaches_that_edge():
    before, after = _masks()
    mx, my = _identity()
    mx = mx - 100.0  # the left of the fleece maps beyond the after frame
    for rule in ("edge", "kept"):
        removed = removed_mask(before, np.ones_like(after), mx, my, min_area=0, smooth_radius=0,
                               beyond_frame=rule)
        assert not removed.any()


def test_out_of_frame_wool_is_removed_where_the_after_photo_shows_background_there():
    before, _ = _masks()
    mx, my = _identity()
    mx[~before], my[~before] = np.nan, np.nan
    my = my - 100.0  # the top half of the fleece maps above the after frame
    after = np.zeros((H, W), bool)
    after[0:60, 50:150] = True  # the after fleece reaches the top edge only at x < 150
    removed = removed_mask(before, after, mx, my, min_area=0, smooth_radius=0)
    beyond = before & (my < 0)
    np.testing.assert_array_equal(removed[beyond], ~after[0][np.nonzero(beyond)[1]])
    assert not removed[~before].any()
    kept = removed_mask(before, after, mx, my, min_area=0, smooth_radius=0, beyond_frame="kept")
    assert not kept[beyond].any()
    np.testing.assert_array_equal(kept[~beyond], removed[~beyond])
    with pytest.raises(ValueError, match="beyond_frame"):
        removed_mask(before, after, mx, my, beyond_frame="left")


def test_skirting_line_follows_the_cut_and_excludes_the_fleece_edge():
    before, after = _masks()
    removed = before & ~after
    lines = skirting_line(before, removed)
    assert len(lines) == 1
    pts = lines[0]
    assert np.abs(pts[:, 0] - 179.5).max() < 1.0
    assert pts[:, 1].min() > 40 and pts[:, 1].max() < 159
    assert 110 < line_length(lines) < 121


def test_nothing_removed_gives_no_line():
    before, _ = _masks()
    assert skirting_line(before, np.zeros_like(before)) == []


def test_small_specks_are_dropped():
    before, after = _masks()
    mx, my = _identity()
    after2 = before.copy()
    after2[100:103, 100:103] = False
    removed = removed_mask(before, after2, mx, my, min_area=50)
    assert not removed.any()


def test_geojson_roundtrip_and_line_distance():
    lines = [np.array([[0.0, 0.0], [10.0, 0.0]]), np.array([[5.0, 5.0], [5.0, 9.5]])]
    gj = to_geojson(lines, {"pair": "x"})
    text = json.dumps(gj)
    back = from_geojson(text)
    assert len(back) == 2
    np.testing.assert_allclose(back[1], lines[1])
    assert gj["features"][0]["geometry"]["type"] == "MultiLineString"
    d = distance_between_lines(lines, [np.array([[0.0, 1.0], [10.0, 1.0]])])
    assert d.min() == 1.0


def test_warp_to_before_identity():
    img = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
    mx, my = _identity()
    out = warp_to_before(img, mx, my)
    np.testing.assert_array_equal(out, img)
    mx[0, 0] = np.nan
    assert (warp_to_before(img, mx, my)[0, 0] == 0).all()
