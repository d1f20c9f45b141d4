"""Tests of coloured-marker detection and before -> after marker matching."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from woolview.core.errors import DatasetError, ImageMismatchError
from woolview.io.dataset import DatasetPair, find_pairs
from woolview.markers import (
    COLOURS,
    MarkerCorrespondences,
    Markers,
    detect_markers,
    draw_markers,
    load_marker_truth,
    match_markers,
)
from woolview.markers.unmarked import marker_shift, unmarked_truth

DATASET = Path(__file__).resolve().parents[1].parent / "shared" / "fleece_dataset"

# Head colours (RGB) as the rig's warm light renders them, measured on the dataset.
HEADS = {
    "red": (255, 60, 21),
    "orange": (255, 181, 57),
    "yellow": (255, 242, 74),
    "green": (27, 54, 32),
    "blue": (51, 77, 103),
    "purple": (83, 35, 47),
    "white": (255, 255, 220),
    "pink": (255, 229, 164),
}
PINK_RIM = (220, 40, 30)

# The rig's wool colour from shadow to highlight (RGB at evenly spaced brightness).
WOOL_CURVE = np.array(
    [[30, 20, 14], [75, 42, 25], [137, 77, 44], [203, 121, 72], [232, 156, 87],
     [253, 195, 112], [255, 220, 135], [255, 236, 172]],
    np.float32,
)


def _wool_colour(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0) * (len(WOOL_CURVE) - 1)
    i = np.minimum(t.astype(int), len(WOOL_CURVE) - 2)
    f = (t - i)[..., None]
    return WOOL_CURVE[i] * (1 - f) + WOOL_CURVE[i + 1] * f


def _wool(shape: tuple[int, int], rng: np.random.Generator, avoid: np.ndarray) -> np.ndarray:
    """Textured tan wool with bright cream strands and locks (its own highlights)."""
    h, w = shape
    fine = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 2.5)
    coarse = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 25.0)
    t = 0.55 + 0.1 * fine / fine.std() + 0.15 * coarse / coarse.std()
    for _ in range(70):
        x0, y0 = rng.uniform(0, w), rng.uniform(0, h)
        angle, length = rng.uniform(0, np.pi), rng.uniform(15, 50)
        if np.min(np.hypot(*(avoid - (x0, y0)).T)) < 60:
            continue
        end = (int(x0 + length * np.cos(angle)), int(y0 + length * np.sin(angle)))
        cv2.line(t, (int(x0), int(y0)), end, float(rng.uniform(0.85, 1.0)),
                 int(rng.integers(2, 5)), cv2.LINE_AA)
    for _ in range(20):
        x0, y0 = rng.uniform(0, w), rng.uniform(0, h)
        if np.min(np.hypot(*(avoid - (x0, y0)).T)) < 40:
            continue
        axes = (int(rng.uniform(5, 14)), int(rng.uniform(3, 8)))
        cv2.ellipse(t, (int(x0), int(y0)), axes, rng.uniform(0, 180), 0, 360, 1.0, -1,
                    cv2.LINE_AA)
    img = _wool_colour(t) + rng.normal(0, 2.0, (h, w, 3))
    return np.clip(img, 0, 255).astype(np.uint8)


def _ellipse(img: np.ndarray, xy: np.ndarray, axes: tuple[float, float], angle: float,
             rgb: tuple[int, int, int]) -> None:
    """Anti-aliased filled ellipse (a head seen edge-on), ``angle`` in degrees."""
    ss, r = 8, max(axes)
    x0, y0 = int(np.floor(xy[0] - r - 2)), int(np.floor(xy[1] - r - 2))
    n = int(2 * r + 5)
    yy, xx = np.mgrid[0 : n * ss, 0 : n * ss]
    dx = x0 + (xx + 0.5) / ss - 0.5 - xy[0]
    dy = y0 + (yy + 0.5) / ss - 0.5 - xy[1]
    c, s = np.cos(np.radians(angle)), np.sin(np.radians(angle))
    u, v = (c * dx + s * dy) / axes[0], (-s * dx + c * dy) / axes[1]
    cover = (u * u + v * v <= 1).astype(np.float32).reshape(n, ss, n, ss).mean(axis=(1, 3))
    patch = img[y0 : y0 + n, x0 : x0 + n].astype(np.float32)
    mixed = patch * (1 - cover[..., None]) + cover[..., None] * np.array(rgb, np.float32)
    img[y0 : y0 + n, x0 : x0 + n] = np.clip(mixed + 0.5, 0, 255).astype(np.uint8)


def _disc(img: np.ndarray, xy: np.ndarray, r: float, rgb: tuple[int, int, int]) -> None:
    """Anti-aliased filled disc at a sub-pixel centre (pixel centres at integers)."""
    _ellipse(img, xy, (r, r), 0.0, rgb)


def _scene(seed: int, n: int = 24, shape: tuple[int, int] = (400, 640)):
    """Marker image, clean image, true centres, colours and radii."""
    rng = np.random.default_rng(seed)
    names = list(HEADS)
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = rng.uniform([30, 30], [shape[1] - 30, shape[0] - 30])
        if all(np.hypot(*(p - q)) > 45 for q in pts):
            pts.append(p)
    xy = np.array(pts)
    colours = np.array([names[i % len(names)] for i in range(n)])
    radius = rng.uniform(5, 8, n)
    clean = _wool(shape, rng, xy)
    image = clean.copy()
    for p, c, r in zip(xy, colours, radius):
        if c == "pink":  # a pale head with a red rim
            _disc(image, p, r, PINK_RIM)
            _disc(image, p, r - 1.5, HEADS[c])
        else:
            _disc(image, p, r, HEADS[c])
    return image, clean, xy, colours, radius


def _check_detections(found: Markers, xy: np.ndarray, colours: np.ndarray) -> None:
    dist, idx = cKDTree(found.xy).query(xy)
    assert np.all(dist < 0.5), f"centroid errors {np.round(dist, 2)}"
    assert list(found.colour[idx]) == list(colours)
    assert len(found) == len(xy), "false positives"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_detect_with_clean_image(seed: int) -> None:
    image, clean, xy, colours, radius = _scene(seed)
    found = detect_markers(image, clean=clean)
    _check_detections(found, xy, colours)
    assert np.all((found.confidence > 0) & (found.confidence <= 1))
    _, idx = cKDTree(found.xy).query(xy)
    assert np.all(np.abs(found.radius[idx] - radius) < 1.5)


def test_detect_with_clean_image_shifted() -> None:
    # placing pins moves the wool: the clean photograph need not line up exactly
    image, clean, xy, colours, _ = _scene(3)
    shifted = cv2.warpAffine(clean, np.float32([[1, 0, 2.5], [0, 1, -1.5]]),
                             clean.shape[1::-1], borderMode=cv2.BORDER_REFLECT)
    _check_detections(detect_markers(image, clean=shifted), xy, colours)


@pytest.mark.parametrize("seed", [0, 1])
def test_detect_by_colour_alone(seed: int) -> None:
    # without a clean image, white heads look like the wool's own highlights and
    # are not claimed; every saturated head is found and no highlight is taken
    image, _, xy, colours, _ = _scene(seed)
    found = detect_markers(image)
    keep = colours != "white"
    _check_detections(found, xy[keep], colours[keep])


def test_no_markers_on_plain_wool() -> None:
    image, clean, _, _, _ = _scene(4)
    assert len(detect_markers(clean)) == 0
    assert len(detect_markers(clean, clean=clean)) == 0


def test_mask_limits_detections() -> None:
    image, clean, xy, _, _ = _scene(5)
    half = image.shape[1] // 2
    mask = np.zeros(image.shape[:2], bool)
    mask[:, :half] = True
    found = detect_markers(image, clean=clean, mask=mask)
    assert np.all(found.xy[:, 0] < half + 2)
    dist, _ = cKDTree(found.xy).query(xy[xy[:, 0] < half - 10])
    assert np.all(dist < 0.5)


def test_detect_rejects_bad_input() -> None:
    image, clean, _, _, _ = _scene(0)
    with pytest.raises(ImageMismatchError):
        detect_markers(image[..., 0])
    with pytest.raises(ImageMismatchError):
        detect_markers(image, clean=clean[:-1])
    with pytest.raises(ImageMismatchError):
        detect_markers(image, mask=np.ones((3, 3), bool))


def test_clean_image_of_another_scene_falls_back_to_colour() -> None:
    image, _, xy, colours, _ = _scene(0)
    other, _, _, _, _ = _scene(7)
    with pytest.warns(UserWarning, match="same scene"):
        found = detect_markers(image, clean=other)
    dist, _ = cKDTree(found.xy).query(xy[colours != "white"])
    assert np.all(dist < 0.5)


def test_leaning_heads_are_found_with_a_clean_image() -> None:
    # a pin leaning where the wool was dragged shows its head edge-on, 3-4 times as
    # long as wide; with the clean photo its colours are plainly new
    rng = np.random.default_rng(11)
    xy = np.array([[80.0 + 120 * i, 100.0 + 200 * j] for j in range(2) for i in range(5)])
    names = np.array(["red", "green", "blue", "purple", "orange"] * 2)
    clean = _wool((400, 640), rng, xy)
    image = clean.copy()
    for p, c, k in zip(xy, names, range(len(xy))):
        _ellipse(image, p, (9.0, 2.6), 30.0 * k, HEADS[c])
    found = detect_markers(image, clean=clean)
    dist, idx = cKDTree(found.xy).query(xy)
    assert np.all(dist < 1.5), np.round(dist, 2)
    assert list(found.colour[idx]) == list(names)
    assert len(found) == len(xy)


def _cloth_edge_scene(seed: int):
    """Wool on the left, the rig's black cloth from x = 400 on (a tear's bared edge)."""
    rng = np.random.default_rng(seed)
    clean = _wool((300, 640), rng, np.array([[392.0, 60.0], [392.0, 150.0], [392.0, 240.0]]))
    cloth = np.clip(rng.normal(18, 3, (300, 240, 3)), 0, 255).astype(np.uint8)
    clean[:, 400:] = cloth
    return clean


def test_heads_beside_the_bared_cloth_are_found_and_glints_are_not() -> None:
    clean = _cloth_edge_scene(12)
    image = clean.copy()
    heads = {"red": np.array([392.0, 60.0]), "green": np.array([392.0, 150.0])}
    for c, p in heads.items():
        _disc(image, p, 6.5, HEADS[c])
    # the rig's glints beside the cloth are white, and stay unclaimed there
    _disc(image, np.array([392.0, 240.0]), 6.5, (255, 255, 245))
    found = detect_markers(image, clean=clean)
    assert sorted(found.colour) == ["green", "red"]
    for c, p in heads.items():
        assert np.hypot(*(found.xy[found.colour == c][0] - p)) < 1.0


def test_relaxed_tests_leave_heads_cut_by_the_border() -> None:
    rng = np.random.default_rng(13)
    # edge-on heads lying along the border, half of each outside the photo
    xy = np.array([[200.0, 398.5], [400.0, 0.5], [0.5, 200.0]])
    clean = _wool((400, 640), rng, xy)
    padded = cv2.copyMakeBorder(clean, 20, 20, 20, 20, cv2.BORDER_REFLECT)
    for p, angle in zip(xy, (0.0, 0.0, 90.0)):
        _ellipse(padded, p + 20, (9.0, 4.5), angle, HEADS["green"])
    image = np.ascontiguousarray(padded[20:-20, 20:-20])
    # a head half outside the photo: its shape and ring say little, its centroid is off
    assert len(detect_markers(image, clean=clean)) == 0


# ---------------------------------------------------------------------------
# matching


def _random_markers(rng: np.random.Generator, n: int, shape=(1000, 2400)) -> Markers:
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = rng.uniform([100, 100], [shape[1] - 100, shape[0] - 100])
        if all(np.hypot(*(p - q)) > 60 for q in pts):
            pts.append(p)
    colours = rng.choice([c for c in COLOURS if c != "navy"], n)
    return Markers(np.array(pts), colours, np.ones(n), np.full(n, 6.0))


def test_match_under_affine_with_removed_markers() -> None:
    rng = np.random.default_rng(0)
    before = _random_markers(rng, 60)
    t = np.array([[1.02, 0.03, 35.0], [-0.02, 0.99, -20.0]])
    moved = before.xy @ t[:, :2].T + t[:, 2] + rng.normal(0, 0.7, before.xy.shape)
    removed = np.zeros(len(before), bool)
    removed[rng.choice(len(before), 10, replace=False)] = True
    # after: the kept markers in shuffled order, plus two strays seen only after
    keep = np.nonzero(~removed)[0]
    order = rng.permutation(len(keep))
    strays = np.array([[50.0, 40.0], [2350.0, 960.0]])
    after = Markers(
        np.vstack([moved[keep][order], strays]),
        np.concatenate([before.colour[keep][order], ["red", "blue"]]),
    )
    corr = match_markers(before, after)
    assert isinstance(corr, MarkerCorrespondences)
    assert np.array_equal(corr.removed, removed)
    assert np.all(np.isnan(corr.after_xy[removed]))
    expected = np.full(len(before), -1)
    expected[keep[order]] = np.arange(len(keep))
    assert np.array_equal(corr.after_index, expected)
    assert set(corr.after_unmatched.tolist()) == {len(keep), len(keep) + 1}
    mapped = before.xy @ corr.transform[:, :2].T + corr.transform[:, 2]
    assert np.abs(mapped - (before.xy @ t[:, :2].T + t[:, 2])).max() < 1.0
    summary = corr.summary()
    assert summary["n_matched"] == 50 and summary["n_removed"] == 10


def test_match_follows_smooth_nonrigid_motion() -> None:
    # a swirl that moves markers by up to ~120 px, far beyond any global transform
    rng = np.random.default_rng(1)
    before = _random_markers(rng, 55)
    x, y = before.xy.T
    after_xy = np.column_stack([
        x + 120 * np.sin(y / 400.0) * (x / 2400.0),
        y + 80 * np.sin(x / 500.0),
    ])
    corr = match_markers(before, Markers(after_xy, before.colour))
    assert corr.n_matched == len(before)
    np.testing.assert_allclose(corr.after_xy, after_xy)


def test_match_tolerates_look_alike_colour_swaps() -> None:
    rng = np.random.default_rng(2)
    before = _random_markers(rng, 40)
    after_colour = before.colour.copy()
    after_colour[before.colour == "orange"] = "yellow"
    corr = match_markers(before, Markers(before.xy + [5.0, -3.0], after_colour))
    assert corr.n_matched == len(before)


def test_match_empty() -> None:
    corr = match_markers(Markers.empty(), Markers.empty())
    assert len(corr) == 0 and corr.n_matched == 0
    one = Markers([[10.0, 10.0]], ["red"])
    corr = match_markers(one, Markers.empty())
    assert corr.removed.tolist() == [True]


def test_draw_markers() -> None:
    image, clean, _, _, _ = _scene(0)
    found = detect_markers(image, clean=clean)
    out = draw_markers(image, found)
    assert out.shape == image.shape and out.dtype == np.uint8
    assert not np.array_equal(out, image)
    corr = match_markers(found, found)
    for side in ("before", "after"):
        assert draw_markers(image, corr, side=side).shape == image.shape


def test_marker_truth_needs_marker_photos(tmp_path: Path) -> None:
    dp = DatasetPair("f", "00", tmp_path / "00_00.png", tmp_path / "00_02.png")
    with pytest.raises(DatasetError, match="marker photo is missing"):
        load_marker_truth(dp)


# ---------------------------------------------------------------------------
# real dataset


def _need_dataset() -> None:
    if not (DATASET / "fleece02" / "00_00_markers.png").is_file():
        pytest.skip(f"dataset not found at {DATASET}")


@pytest.mark.dataset
@pytest.mark.parametrize(
    ("fleece", "step"),
    [
        ("fleece02", 0),  # little motion
        ("fleece01", 0),  # the after clean image is missing (00_02.png)
        ("fleece03", 2),  # strong non-rigid motion, 150 px and more
    ],
)
def test_dataset_pair(fleece: str, step: int) -> None:
    _need_dataset()
    dp = next(p for p in find_pairs(DATASET / fleece) if int(p.step) == step)
    corr = load_marker_truth(dp)
    n_after = len(corr.after)
    assert 45 <= len(corr) <= 70 and 45 <= n_after <= 70
    assert corr.n_matched / len(corr) > 0.85
    assert np.all(np.isfinite(corr.after_xy[corr.matched]))


@pytest.mark.dataset
def test_truth_of_a_jpeg_dataset_loads_through_its_own_paths(tmp_path: Path) -> None:
    """The loader reads the files the discovered pair names, whatever their format."""
    _need_dataset()
    import cv2

    from woolview.io.dataset import discover_dataset

    folder = tmp_path / "fleece02"
    folder.mkdir()
    for stem in ("00_00", "00_02", "00_00_markers", "00_02_markers"):
        img = cv2.imread(str(DATASET / "fleece02" / f"{stem}.png"))
        cv2.imwrite(str(folder / f"{stem}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    (dp,) = discover_dataset(tmp_path)
    assert dp.before_markers.suffix == ".jpg"
    jpeg = load_marker_truth(dp)
    png = load_marker_truth(next(p for p in find_pairs(DATASET / "fleece02") if p.step == "00"))
    assert abs(len(jpeg) - len(png)) <= 3 and jpeg.n_matched >= 0.9 * png.n_matched


def test_marker_truth_from_photos_in_memory() -> None:
    """Marker photos already in memory (the app's resized ones) give the same truth."""
    image, clean, _, _, _ = _scene(0)
    dp = DatasetPair("f", "00", None, None)
    corr = load_marker_truth(dp, clean=(clean, clean), marked=(image, image))
    assert len(corr) >= 10 and corr.n_matched == len(corr)
    np.testing.assert_allclose(corr.after_xy, corr.before_xy, atol=1e-6)


def _shifted(image: np.ndarray, shift: tuple[float, float]) -> np.ndarray:
    """``image`` whose content at x lies at x + shift."""
    h, w = image.shape[:2]
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return cv2.remap(image, gx - np.float32(shift[0]), gy - np.float32(shift[1]),
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def test_marker_shift_finds_how_the_wool_moved_under_the_pins() -> None:
    """The unmarked photo is the marker photo's wool moved by a known shift: each marker
    moves by it (the pin, missing from the unmarked photo, does not pull it)."""
    image, clean, xy, _, _ = _scene(1)
    inner = (xy[:, 0] > 40) & (xy[:, 0] < 600) & (xy[:, 1] > 40) & (xy[:, 1] < 360)
    got = marker_shift(image, _shifted(clean, (3.4, -2.2)), xy[inner])
    assert got.reliable.all()
    err = np.hypot(*(got.shift - (3.4, -2.2)).T)
    assert np.median(err) < 0.3 and err.max() < 0.8, np.round(err, 2)
    still = marker_shift(image, clean, xy[inner])
    assert np.median(np.hypot(*still.shift.T)) < 0.2
    none = marker_shift(image, clean, np.full((2, 2), np.nan))
    assert not none.reliable.any() and np.isnan(none.shift).all()
    with pytest.raises(ValueError, match="differs|px"):
        marker_shift(image, clean[:-8], xy)


def test_unmarked_truth_moves_both_ends_and_keeps_removed_markers() -> None:
    image, clean, xy, colours, _ = _scene(2)
    inner = (xy[:, 0] > 40) & (xy[:, 0] < 600) & (xy[:, 1] > 40) & (xy[:, 1] < 360)
    xy, colours = xy[inner], colours[inner]
    removed = np.zeros(len(xy), bool)
    removed[:3] = True
    after_xy = np.where(removed[:, None], np.nan, xy)
    truth = MarkerCorrespondences(xy, after_xy, colours, removed, np.empty(0, int))
    moved, kept = unmarked_truth(truth, (image, image),
                                 (_shifted(clean, (2.0, 1.0)), _shifted(clean, (-3.0, 0.5))))
    assert kept.all() and len(moved) == len(truth)
    assert moved.removed[:3].all() and np.isnan(moved.after_xy[:3]).all()
    np.testing.assert_allclose(moved.before_xy - xy, np.tile((2.0, 1.0), (len(xy), 1)), atol=0.8)
    seen = ~removed
    np.testing.assert_allclose(moved.after_xy[seen] - xy[seen],
                               np.tile((-3.0, 0.5), (seen.sum(), 1)), atol=0.8)
    assert list(moved.colour) == list(colours)
