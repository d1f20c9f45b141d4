"""Tests of woolview.segment: synthetic fleeces, argument checks, and the real dataset."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from woolview.core.errors import ConfigError, EmptyMaskError
from woolview.segment import detect_background, mask_boundary, segment_fleece

DATASET = Path(__file__).resolve().parents[1].parent / "shared" / "fleece_dataset"

# Colours measured on the real rig photographs (warm light): wool, and a metal rail
# lit by the same light (as bright as wool but much less saturated).
WOOL_RGB = np.array([160.0, 88.0, 46.0])
RAIL_RGB = np.array([194.0, 148.0, 112.0])
DARK_RGB = np.array([11.0, 7.0, 5.0])
BLUE_RGB = np.array([35.0, 70.0, 165.0])


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def _n_components(mask: np.ndarray) -> int:
    return cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)[0] - 1


def _blob(shape: tuple[int, int], centre: tuple[float, float], radius: float) -> np.ndarray:
    """An irregular star-convex blob, bool mask."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    dx, dy = xx - centre[0], yy - centre[1]
    theta = np.arctan2(dy, dx)
    r = radius * (1.0 + 0.15 * np.sin(3 * theta) + 0.08 * np.cos(5 * theta + 1.0))
    return np.hypot(dx, dy) < r


def _texture(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """Multiplicative wool-like brightness texture, roughly 0.4-1.3."""
    fine = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), 1.5)
    coarse = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), 8.0)
    t = 0.85 + 0.135 * fine / fine.std() + 0.12 * coarse / coarse.std()
    return np.clip(t, 0.4, 1.3)


def _compose(
    rng: np.random.Generator, fleece: np.ndarray, background_rgb: np.ndarray, noise: float = 3.0
) -> np.ndarray:
    """Textured wool where ``fleece`` is set, noisy flat background elsewhere (float RGB)."""
    shape = fleece.shape
    img = np.empty(shape + (3,), np.float64)
    img[:] = background_rgb
    img[fleece] = (WOOL_RGB * _texture(rng, shape)[..., None])[fleece]
    img += rng.normal(0.0, noise, img.shape)
    return img


def _to_u8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _dark_scene() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tan blob on a dark noisy background, touching a bright vertical rail on its right."""
    rng = np.random.default_rng(1)
    shape = (400, 800)
    truth = _blob(shape, (380.0, 200.0), 150.0)
    rail = np.zeros(shape, bool)
    right = int(np.nonzero(truth.any(axis=0))[0].max())
    rail[:, right - 10 : right + 30] = True  # the rail overlaps the blob's right tip
    truth &= ~rail
    img = _compose(rng, truth, DARK_RGB)
    # A rail shaded across its width, as a lit cylinder-like extrusion.
    shade = np.linspace(0.7, 1.15, rail.sum(axis=1)[0])
    img[rail] = (RAIL_RGB * np.tile(shade, shape[0])[:, None]) + rng.normal(0, 3, (rail.sum(), 3))
    return _to_u8(img), truth, rail


@pytest.fixture(scope="module")
def dark_scene() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return _dark_scene()


def test_dark_background_blob_with_rail(dark_scene):
    img, truth, rail = dark_scene
    mask = segment_fleece(img)
    assert mask.shape == truth.shape and mask.dtype == bool
    assert _iou(mask, truth) > 0.97
    assert mask[rail].mean() < 0.01
    assert _n_components(mask) == 1
    np.testing.assert_array_equal(mask, segment_fleece(img, background="dark"))


def test_pale_wool_open_to_the_background_is_kept(dark_scene):
    img, truth, rail = dark_scene
    ys, xs = np.nonzero(truth)
    top = int(ys.min())
    cx = int(xs[ys == top].mean())
    yy, xx = np.mgrid[0 : truth.shape[0], 0 : truth.shape[1]]
    # a patch of wool as pale as the rail, open to the background through a 12 px neck
    pale = truth & ((np.hypot(xx - cx, yy - (top + 60)) < 36)
                    | ((np.abs(xx - cx) < 6) & (yy < top + 60)))
    shaded = img.astype(np.float64)
    shaded[pale] = RAIL_RGB * _texture(np.random.default_rng(5), truth.shape)[pale][:, None]
    mask = segment_fleece(_to_u8(shaded))
    assert mask[pale].mean() > 0.99
    assert mask[rail].mean() < 0.01
    assert _iou(mask, truth) > 0.99


def test_blue_background_blob():
    rng = np.random.default_rng(2)
    shape = (360, 720)
    truth = _blob(shape, (340.0, 180.0), 130.0)
    img = _to_u8(_compose(rng, truth, BLUE_RGB, noise=5.0))
    assert detect_background(img) == "blue"
    mask = segment_fleece(img)
    assert _iou(mask, truth) > 0.97
    assert _n_components(mask) == 1
    np.testing.assert_array_equal(mask, segment_fleece(img, background="blue"))


def test_blue_background_rail_excluded():
    rng = np.random.default_rng(7)
    shape = (360, 720)
    truth = _blob(shape, (340.0, 180.0), 130.0)
    right = int(np.nonzero(truth.any(axis=0))[0].max())
    img = _compose(rng, truth, BLUE_RGB, noise=5.0)
    img[:, right - 10 : right + 30] = RAIL_RGB + rng.normal(0, 3, (shape[0], 40, 3))
    truth[:, right - 10 :] = False
    mask = segment_fleece(_to_u8(img))
    assert _iou(mask, truth) > 0.97
    assert not mask[:, right - 4 :].any()


def _border_scene() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A fleece spanning top to bottom, an enclosed dark hole, and a notch at the top."""
    rng = np.random.default_rng(3)
    h, w = 400, 800
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    left = 220 + 30 * np.sin(yy / 45.0)
    right = 600 + 25 * np.cos(yy / 60.0)
    body = (xx > left) & (xx < right)
    hole = np.hypot(xx - 420, yy - 210) < 45
    notch = (np.abs(xx - 400) < 40) & (yy < 90)  # dark gap open to the top border
    truth = body & ~notch
    img = _to_u8(_compose(rng, body & ~notch & ~hole, DARK_RGB))
    return img, truth, hole, notch


def test_hole_filled_when_fleece_touches_borders():
    img, truth, hole, notch = _border_scene()
    mask = segment_fleece(img)
    assert mask[0].any() and mask[-1].any()
    assert _iou(mask, truth) > 0.97
    assert mask[hole].all()
    # The notch reaches the border, so it is not a hole; smoothing may round its corners.
    notch_core = cv2.erode(notch.astype(np.uint8), np.ones((15, 15), np.uint8)) > 0
    assert not mask[notch_core].any()
    assert mask[notch].mean() < 0.1
    assert _n_components(mask) == 1


def test_min_hole_area_keeps_large_holes():
    img, truth, hole, _ = _border_scene()
    kept = segment_fleece(img, min_hole_area=0.5 * hole.sum())
    assert kept[hole].mean() < 0.1
    filled = segment_fleece(img, min_hole_area=2.0 * hole.sum())
    assert filled[hole].all()


def test_speckles_removed(dark_scene):
    img, truth, rail = dark_scene
    img = img.copy()
    rng = np.random.default_rng(4)
    # Bright tan specks in the background, away from the blob.
    for x, y in rng.integers([20, 20], [150, 380], size=(15, 2)):
        img[y : y + 4, x : x + 4] = WOOL_RGB.astype(np.uint8)
    mask = segment_fleece(img)
    assert _n_components(mask) == 1
    assert not mask[:, :150].any()
    assert _iou(mask, truth) > 0.97


def test_grey_input():
    rng = np.random.default_rng(5)
    shape = (400, 800)
    truth = _blob(shape, (400.0, 200.0), 150.0)
    rgb = _to_u8(_compose(rng, truth, DARK_RGB))
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    mask = segment_fleece(grey)
    assert mask.shape == shape
    assert _iou(mask, truth) > 0.97
    assert _n_components(mask) == 1


def test_rgb_without_colour_is_segmented_like_grey():
    """A grey file loads as three equal channels: no saturation to cut on (issue 11)."""
    rng = np.random.default_rng(5)
    shape = (400, 800)
    truth = _blob(shape, (400.0, 200.0), 150.0)
    grey = cv2.cvtColor(_to_u8(_compose(rng, truth, DARK_RGB)), cv2.COLOR_RGB2GRAY)
    expanded = np.repeat(grey[:, :, None], 3, axis=2)
    mask = segment_fleece(expanded)
    np.testing.assert_array_equal(mask, segment_fleece(grey))
    assert _iou(mask, truth) > 0.97
    with pytest.raises(ConfigError, match="no colour"):
        segment_fleece(expanded, background="blue")


def test_smooth_radius_and_scale_options(dark_scene):
    img, truth, _ = dark_scene
    options = ({"smooth_radius": 0.0}, {"smooth_radius": 10.0}, {"scale": 0.5}, {"scale": 1.0})
    for kwargs in options:
        assert _iou(segment_fleece(img, **kwargs), truth) > 0.96, kwargs


def test_all_black_raises():
    with pytest.raises(EmptyMaskError, match="no fleece"):
        segment_fleece(np.zeros((300, 500, 3), np.uint8))
    with pytest.raises(EmptyMaskError):
        segment_fleece(np.zeros((300, 500), np.uint8))


def test_bad_input_raises():
    img = np.zeros((100, 200, 3), np.uint8)
    with pytest.raises(ValueError, match="uint8"):
        segment_fleece(img.astype(np.float32))
    with pytest.raises(ValueError, match="shape"):
        segment_fleece(np.zeros((100, 200, 4), np.uint8))
    with pytest.raises(ValueError, match="shape"):
        segment_fleece(np.zeros((100,), np.uint8))
    with pytest.raises(ValueError, match="background"):
        segment_fleece(img, background="green")
    with pytest.raises(ValueError, match="scale"):
        segment_fleece(img, scale=0.0)
    with pytest.raises(ValueError, match="RGB"):
        segment_fleece(img[..., 0], background="blue")


def test_mask_boundary():
    mask = np.zeros((100, 200), bool)
    mask[20:61, 30:121] = True
    mask[80:90, 150:160] = True
    contours = mask_boundary(mask)
    assert len(contours) == 2
    big = contours[0]
    assert big.ndim == 2 and big.shape[1] == 2 and big.dtype == np.float64
    np.testing.assert_array_equal(big.min(axis=0), [30, 20])
    np.testing.assert_array_equal(big.max(axis=0), [120, 60])
    assert mask_boundary(np.zeros((10, 10), bool)) == []
    with pytest.raises(ValueError):
        mask_boundary(np.zeros((2, 3, 4), bool))


# ---------------------------------------------------------------------------
# Real photographs (2464 x 1028). Observed on all 29 SS_00/SS_02 images: mask area
# fraction 0.547-0.776, nothing in the rail columns 2345-2415, one component.

REAL_IMAGES = ["fleece00/00_00.png", "fleece02/01_02.png", "fleece04/02_02.png"]
RAIL_COLUMNS = slice(2345, 2415)


@pytest.fixture(scope="module")
def real_masks() -> dict[str, np.ndarray]:
    if not DATASET.is_dir():
        pytest.skip(f"fleece dataset not found at {DATASET}")
    masks = {}
    for name in REAL_IMAGES:
        bgr = cv2.imread(str(DATASET / name), cv2.IMREAD_COLOR)
        if bgr is None:
            pytest.skip(f"cannot read {DATASET / name}")
        masks[name] = segment_fleece(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    return masks


@pytest.mark.dataset
@pytest.mark.parametrize("name", REAL_IMAGES)
def test_real_image_mask(real_masks, name):
    mask = real_masks[name]
    assert mask.shape == (1028, 2464)
    assert 0.5 < mask.mean() < 0.82
    assert mask[:, RAIL_COLUMNS].mean() < 1e-3
    assert _n_components(mask) == 1
    assert mask[-1].any()  # the fleece runs off the bottom of the frame
    contours = mask_boundary(mask)
    assert len(contours) == 1 and len(contours[0]) > 100


def _signed_edge_offset(mask: np.ndarray, truth: np.ndarray) -> float:
    """Mean signed distance (px) of ``mask``'s edge from ``truth``'s edge, > 0 outside,
    0 when both edges agree (the edge lies half a pixel beyond the centres of the
    mask's edge pixels)."""
    t8 = truth.astype(np.uint8)
    inside = cv2.distanceTransform(t8, cv2.DIST_L2, 5)
    outside = cv2.distanceTransform(1 - t8, cv2.DIST_L2, 5)
    signed = np.where(truth, 0.5 - inside, outside - 0.5) + 0.5
    edge = mask & ~cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    return float(np.mean(signed[edge]))


def _fuzzy_disc(rng: np.random.Generator, tips: int = 80) -> tuple[np.ndarray, np.ndarray]:
    """A wool disc whose edge is soft over ~2 px (the truth edge is its midpoint), with
    thin bright fibre tips poking up to 6 px out, on a dark background."""
    shape = (300, 400)
    yy, xx = np.mgrid[0:300, 0:400].astype(np.float64)
    r = np.hypot(xx - 200, yy - 150)
    alpha = np.clip((100.0 - r) / 2.0 + 0.5, 0, 1)
    tip_layer = np.zeros(shape, np.float32)
    for a in rng.uniform(0, 2 * np.pi, tips):
        p0 = (200 + 99 * np.cos(a), 150 + 99 * np.sin(a))
        p1 = (200 + 106 * np.cos(a + 0.02), 150 + 106 * np.sin(a + 0.02))
        cv2.line(tip_layer, tuple(int(round(v)) for v in p0), tuple(int(round(v)) for v in p1),
                 1.0, 1, cv2.LINE_AA)
    alpha = np.maximum(alpha, tip_layer)
    wool = WOOL_RGB * _texture(rng, shape)[..., None]
    img = wool * alpha[..., None] + DARK_RGB * (1 - alpha[..., None])
    img += rng.normal(0, 2.0, img.shape)
    return _to_u8(img), r < 100.0


def test_edge_placed_at_the_soft_edge_midpoint_without_fibre_tips():
    img, truth = _fuzzy_disc(np.random.default_rng(5))
    coarse = segment_fleece(img, edge_band=0)
    refined = segment_fleece(img)
    # the working-resolution cut lies outside the edge; the full-resolution one on it
    assert _signed_edge_offset(coarse, truth) > 1.0
    assert abs(_signed_edge_offset(refined, truth)) <= 0.5
    assert _iou(refined, truth) > _iou(coarse, truth)
    assert _iou(refined, truth) > 0.99
    assert _n_components(refined) == 1
    # the fibre tips are opened away: almost nothing is left more than 2 px outside
    far = cv2.distanceTransform((~truth).astype(np.uint8), cv2.DIST_L2, 5) > 2.0
    assert (coarse & far).sum() > 300
    assert (refined & far).sum() <= 10


def test_refine_edge_only_moves_the_edge_inwards_within_the_band(dark_scene):
    img, truth, _ = dark_scene
    from woolview.segment import refine_edge

    value = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)[..., 2]
    grown = cv2.dilate(truth.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    refined = refine_edge(value, grown, band=6.0)
    assert not (refined & ~grown).any()  # nothing added, the rail included
    assert _iou(refined, truth) > _iou(grown, truth)
    # pixels deeper than the band are never touched
    deep = cv2.distanceTransform(grown.astype(np.uint8), cv2.DIST_L2, 5) > 6.5
    assert refined[deep].all()
    # no contrast (a flat image): the mask comes back as it was
    flat = np.full(value.shape, 90, np.uint8)
    np.testing.assert_array_equal(refine_edge(flat, grown), grown)


def test_edge_band_is_checked():
    img, _ = _fuzzy_disc(np.random.default_rng(6), tips=0)
    with pytest.raises(ValueError, match="edge_band"):
        segment_fleece(img, edge_band=-1.0)
    with pytest.raises(ValueError, match="edge_band"):
        segment_fleece(img, edge_band=100.0)


def test_generated_pair_masks_have_no_edge_bias():
    from woolview.synthetic import make_sample_pair

    sp = make_sample_pair(7)
    for image, truth in ((sp.before, sp.before_mask), (sp.after, sp.after_mask)):
        coarse = segment_fleece(image, edge_band=0)
        refined = segment_fleece(image)
        assert _signed_edge_offset(coarse, truth) >= 1.0
        assert abs(_signed_edge_offset(refined, truth)) <= 0.5
        assert _iou(refined, truth) > _iou(coarse, truth) + 0.003
