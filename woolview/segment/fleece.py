"""Fleece segmentation: a clean binary mask of the fleece in one photograph.

The rig photographs a tan/orange fleece (warm light) on either a dark
background or a blue cloth.  Fleece pixels are told apart by colour at a
reduced resolution, cleaned (largest component, enclosed holes filled) and
brought back to full resolution with a smooth boundary.

Dark background
    A pixel is a candidate when it is brighter than an Otsu threshold on
    log-brightness (dark cloth and shadows against everything lit).
Blue background
    A pixel is a candidate when it is not blue-dominated (Otsu threshold on
    ``(B - max(R, G)) / V``) and not black.

In both cases candidates must also be saturated: the rig's metal bars and
rails are lit by the same warm light but are far less saturated than wool
(saturation about 0.45 against about 0.7 at a quarter resolution), so an Otsu
cut on the candidates' saturation, held within a band relative to their
median, removes them. Lit wool can be as pale as the bars (a highlight, white
tips); a region the cut removed is given back when the fleece rings it almost
wholly (9/10 of the pixels around it), which a bar crossing or touching the
fleece never is. On generated pairs a pale highlight at the fleece's edge left
a notch the hole filling could not close.

Photos without colour
    A grey photo (a 2-D array, or RGB with equal channels, as a grey file
    loads) or one with almost no colour has no saturation to cut on: its fleece
    is found by brightness alone on the dark background, as for a 2-D array
    (bars are then only excluded by being separate from the fleece). On the
    shared rig photos turned grey this gives the colour mask back (IoU 0.94 to
    0.999); a local-contrast (texture) cut in place of the saturation cut was
    tried and did worse (IoU 0.87 to 0.97), as wool in shadow is smooth too.
"""

from __future__ import annotations

import cv2
import numpy as np

from woolview.core.errors import ConfigError, EmptyMaskError

__all__ = ["BACKGROUNDS", "detect_background", "mask_boundary", "refine_edge", "segment_fleece"]

BACKGROUNDS = ("auto", "dark", "blue")
"""Accepted values of the ``background`` argument of :func:`segment_fleece`."""

# Brightness (0-255) limits for the Otsu threshold of the dark background and the
# black floor under which nothing counts as wool.
_DARK_V_RANGE = (15.0, 100.0)
_BLACK_FLOOR = 15.0
# The saturation cut is held within this band, relative to the candidates' median
# saturation (wool dominates the candidates, so the median is the wool's).
_SAT_BAND = (0.5, 0.8)
# A region the saturation cut removed is given back when at least this share of
# the pixels around it is fleece.
_ENCLOSED_SHARE = 0.9
_BLUE_T_RANGE = (-0.1, 0.3)
# Fraction of the border ring that must be blue for "auto" to pick "blue".
_BLUE_BORDER_FRACTION = 0.3
# A photo whose lit pixels have a median saturation (0-255) below this has no colour
# to segment by (wool under warm light: about 180; a grey file: 0).
_COLOURLESS_SAT = 20.0
# A fleece smaller than this fraction of the image is "nothing found".
_MIN_FLEECE_FRACTION = 0.002
# Pre-smoothing of the colour features, in full-resolution pixels (the area
# averaging of the downscaling already does most of the denoising; more blur moves
# the boundary outwards, since the brightness threshold is low).
_FEATURE_SIGMA = 2.0


def segment_fleece(
    image: np.ndarray,
    *,
    background: str = "auto",
    scale: float = 0.25,
    min_hole_area: float | None = None,
    smooth_radius: float = 4.0,
    edge_band: float = 6.0,
) -> np.ndarray:
    """Segment the fleece in a photograph.

    Parameters
    ----------
    image : (H, W, 3) or (H, W) uint8
        RGB photograph, or a grey one: 2-D, or RGB without colour (brightness
        only, on a dark background: bars are then not excluded by colour, only
        by being separate from the fleece).
    background : {"auto", "dark", "blue"}
        Kind of background; ``"auto"`` decides from the image border (blue
        when a large part of it is blue, dark otherwise; grey images are dark).
    scale : float
        Working resolution relative to the image, in ``(0, 1]``.
    min_hole_area : float, optional
        Holes inside the fleece are filled unless their area (full-resolution
        pixels) is at least this; ``None`` fills every enclosed hole.  Background
        that reaches the image border is never a hole, even where the fleece
        touches the border.
    smooth_radius : float
        Gaussian smoothing of the boundary, in full-resolution pixels (0 for
        none beyond the upsampling).
    edge_band : float
        Half width, in full-resolution pixels, of the band around the boundary in
        which the edge is placed again at full resolution (see
        :func:`refine_edge`); 0 keeps the reduced-resolution boundary.

    Returns
    -------
    (H, W) bool
        One connected fleece region.

    Raises
    ------
    ValueError
        Wrong dtype, shape or argument.
    ConfigError
        ``background="blue"`` for an RGB photo without colour.
    EmptyMaskError
        Nothing fleece-like was found.
    """
    _check_image(image)
    if background not in BACKGROUNDS:
        raise ValueError(f"background must be one of {BACKGROUNDS}, got {background!r}")
    if not 0.0 < scale <= 1.0:
        raise ValueError(f"scale must be in (0, 1], got {scale}")
    if smooth_radius < 0:
        raise ValueError(f"smooth_radius must be >= 0, got {smooth_radius}")
    if min_hole_area is not None and min_hole_area < 0:
        raise ValueError(f"min_hole_area must be >= 0 or None, got {min_hole_area}")
    if not 0 <= edge_band <= 64:
        raise ValueError(f"edge_band must be in [0, 64], got {edge_band}")

    height, width = image.shape[:2]
    small = _downscale(image, scale)
    grey = small.ndim == 2
    if grey and background == "blue":
        raise ValueError("background='blue' needs an RGB image, got a grey one")
    kind = background
    if kind == "auto":
        kind = "dark" if grey else detect_background(small)

    sigma = _FEATURE_SIGMA * scale
    if grey:
        candidates = _dark_candidates(_smooth(small, sigma), None)
    else:
        value, sat = _colour_features(small, sigma)
        if _colourless(value, sat):
            if background == "blue":
                raise ConfigError("segment.background='blue' needs a colour photo, and this "
                                  "one has no colour; use 'auto' or 'dark'")
            kind = "dark"
            candidates = _dark_candidates(value, None)
        elif kind == "dark":
            candidates = _dark_candidates(value, sat)
        else:
            candidates = _blue_candidates(value, sat, _blueness(small, sigma))

    mask = _largest_component(candidates)
    if mask.sum() < _MIN_FLEECE_FRACTION * mask.size:
        raise EmptyMaskError(
            f"no fleece found: the largest {kind}-background foreground region covers "
            f"{mask.mean():.2%} of the image (need {_MIN_FLEECE_FRACTION:.1%}); "
            "is the image blank, or is background= wrong?"
        )
    hole_area = None if min_hole_area is None else min_hole_area * scale * scale
    mask = _fill_holes(mask, hole_area)
    full = _upsample(mask, (height, width), smooth_radius * scale, hole_area)
    if edge_band > 0:
        feature = image if grey else _edge_feature(image, kind)
        full = refine_edge(feature, full, band=edge_band, min_hole_area=min_hole_area)
    return full


def refine_edge(
    feature: np.ndarray,
    mask: np.ndarray,
    *,
    band: float = 6.0,
    sigma: float = 12.0,
    tip_radius: int = 2,
    min_contrast: float = 12.0,
    min_hole_area: float | None = None,
) -> np.ndarray:
    """Place a mask's edge where the image is halfway between fleece and background.

    A reduced-resolution cut lies outside the wool's true edge (partly covered
    pixels average above a low threshold, and fibre tips poking out widen it), by
    1 to 1.7 px on generated pairs, where the edge is known; on the rig photos
    this moves the edge inwards by 0.5 to 2 px. Within ``band`` px of the edge a
    pixel of the mask stays fleece where the (lightly smoothed) feature is above
    halfway between the local fleece and background levels: the feature's
    Gaussian-weighted means (``sigma`` px) over the fleece and the background more
    than ``band`` px from the edge. Fibre tips thinner than ``2 * tip_radius + 1``
    px are then opened away. The edge only moves inwards: nothing outside the
    mask is added, so an object beside the fleece (a rail as bright as wool)
    cannot join it. Where the fleece level is not above the background level by
    ``min_contrast`` (0-255 units), or one of them has no support nearby, the
    mask is left as it is.

    Parameters
    ----------
    feature : (H, W) uint8
        A channel in which the fleece is brighter than the background: brightness
        on a dark background, 255 - blueness on a blue one.
    mask : (H, W) bool
        The fleece mask to refine.

    Returns
    -------
    (H, W) bool
        One connected, hole-free region (holes of at least ``min_hole_area`` px
        kept, as in :func:`segment_fleece`), unchanged outside the band.
    """
    f = np.ascontiguousarray(feature, dtype=np.uint8)
    m8 = np.ascontiguousarray(mask, dtype=np.uint8)
    r = max(1, int(round(band)))
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    core_in = cv2.erode(m8, disk, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    grown = cv2.dilate(m8, disk, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    near = cv2.subtract(grown, core_in)  # 1 within the band of the edge
    if not cv2.countNonZero(near):
        return np.asarray(mask, bool)
    level_in, support_in = _local_level(f, core_in, sigma)
    level_out, support_out = _local_level(f, 1 - grown, sigma)
    threshold = 0.5 * (level_in + level_out)
    ok = (support_in > 0.02) & (support_out > 0.02) & (level_in - level_out >= min_contrast)
    # NaN where the mask is left as it is: no feature value is above it
    threshold[~ok] = np.nan
    h, w = f.shape
    threshold = cv2.resize(threshold, (w, h), interpolation=cv2.INTER_LINEAR)
    fs = cv2.GaussianBlur(f, (0, 0), 0.7).astype(np.float32)
    dark = cv2.compare(fs, threshold, cv2.CMP_LE)  # 255 below halfway (never on NaN)
    drop = cv2.bitwise_and(dark, dark, mask=near)
    out = cv2.bitwise_and(m8, m8, mask=cv2.bitwise_not(drop))
    if tip_radius > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * tip_radius + 1,) * 2)
        opened = cv2.morphologyEx(out, cv2.MORPH_OPEN, k)
        # open only where the edge was placed again (the band, with contrast)
        placed = cv2.bitwise_and(near, (~np.isnan(threshold)).view(np.uint8))
        out = np.where(placed.view(bool), opened, out)
    out = _largest_component(out.view(bool))
    if not out.any():
        return np.asarray(mask, bool)
    return _fill_holes(out, min_hole_area)


def _edge_feature(rgb: np.ndarray, kind: str) -> np.ndarray:
    """The full-resolution channel :func:`refine_edge` cuts on (fleece above
    background): brightness on a dark background, 255 - blueness on a blue one."""
    if kind == "blue":
        return 255 - _blueness(rgb, 0.0)
    return np.ascontiguousarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)[..., 2])


def _local_level(f: np.ndarray, where: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian-weighted mean of uint8 ``f`` over the pixels where uint8 ``where`` is 1,
    and the density of those pixels, both at a quarter resolution (float32)."""
    h, w = f.shape
    s = 0.25 if min(h, w) >= 64 else 1.0
    size = (max(1, round(w * s)), max(1, round(h * s)))
    num = cv2.resize(cv2.multiply(f, where, dtype=cv2.CV_32F), size, interpolation=cv2.INTER_AREA)
    den = cv2.resize(where.astype(np.float32), size, interpolation=cv2.INTER_AREA)
    num = cv2.GaussianBlur(num, (0, 0), sigma * s)
    den = cv2.GaussianBlur(den, (0, 0), sigma * s)
    return num / np.maximum(den, 1e-6), den


def detect_background(image: np.ndarray) -> str:
    """Guess the background kind from the image border.

    Parameters
    ----------
    image : (H, W, 3) uint8 or float RGB

    Returns
    -------
    {"dark", "blue"}
        ``"blue"`` when at least 30 % of a thin border ring is clearly blue.
    """
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        return "dark"
    h, w = img.shape[:2]
    k = max(1, round(0.02 * min(h, w)))
    strips = [img[:k], img[-k:], img[k:-k, :k], img[k:-k, -k:]]
    ring = np.concatenate([s.reshape(-1, 3) for s in strips]).astype(np.float32)
    value = ring.max(axis=1)
    blueness = (ring[:, 2] - ring[:, :2].max(axis=1)) / np.maximum(value, 1.0)
    blue = (blueness > 0.2) & (value > 40)
    return "blue" if blue.mean() >= _BLUE_BORDER_FRACTION else "dark"


def mask_boundary(mask: np.ndarray) -> list[np.ndarray]:
    """Outer contours of a mask.

    Parameters
    ----------
    mask : (H, W) bool or integer

    Returns
    -------
    list of (K, 2) float64
        One ``(x, y)`` polygon per outer contour (holes are ignored), largest
        first; empty when the mask is empty.
    """
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"mask must be 2-D, got shape {m.shape}")
    contours, _ = cv2.findContours(
        (m != 0).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
    )
    contours = sorted(contours, key=cv2.contourArea, reverse=True)
    return [c.reshape(-1, 2).astype(np.float64) for c in contours]


def _check_image(image: np.ndarray) -> None:
    if not isinstance(image, np.ndarray):
        raise ValueError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ValueError(f"image must be uint8, got {image.dtype}")
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise ValueError(f"image must be (H, W, 3) RGB or (H, W) grey, got shape {image.shape}")
    if min(image.shape[:2]) < 8:
        raise ValueError(f"image is too small to segment: shape {image.shape}")


def _downscale(image: np.ndarray, scale: float) -> np.ndarray:
    h, w = image.shape[:2]
    if scale >= 1.0:
        return image
    size = (max(8, round(w * scale)), max(8, round(h * scale)))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)


def _smooth(channel: np.ndarray, sigma: float) -> np.ndarray:
    if sigma < 0.3:
        return channel
    return cv2.GaussianBlur(channel, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)


def _colour_features(rgb: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed brightness ``max(R, G, B)`` and saturation, both uint8 0-255."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    value = np.ascontiguousarray(hsv[..., 2])
    sat = np.ascontiguousarray(hsv[..., 1])
    return _smooth(value, sigma), _smooth(sat, sigma)


def _colourless(value: np.ndarray, sat: np.ndarray) -> bool:
    """Whether the lit pixels of a photo are (almost) grey: no saturation to segment by."""
    lit = value > _BLACK_FLOOR
    if not lit.any():
        return False
    return _median(np.bincount(sat[lit], minlength=256)) < _COLOURLESS_SAT


def _blueness(rgb: np.ndarray, sigma: float) -> np.ndarray:
    """Smoothed ``(B - max(R, G)) / max(R, G, B)``, mapped from [-1, 1] to uint8 0-254."""
    img = rgb.astype(np.float32)
    warm = np.maximum(img[..., 0], img[..., 1])
    value = np.maximum(np.maximum(warm, img[..., 2]), 1.0)
    score = (img[..., 2] - warm) / value
    return _smooth(np.round(127.0 * (score + 1.0)).astype(np.uint8), sigma)


def _otsu(hist: np.ndarray) -> int:
    """Otsu threshold of a 256-bin histogram: class "above" is ``> threshold``."""
    p = hist.astype(np.float64)
    p /= max(p.sum(), 1.0)
    levels = np.arange(p.size, dtype=np.float64)
    w0 = np.cumsum(p)
    m0 = np.cumsum(p * levels)
    between = (m0[-1] * w0 - m0) ** 2 / np.maximum(w0 * (1.0 - w0), 1e-12)
    return int(np.argmax(between))


def _median(hist: np.ndarray) -> float:
    return float(np.searchsorted(np.cumsum(hist), 0.5 * hist.sum()))


# Maps brightness 0-255 to log(1 + v) scaled to 0-255, and a threshold on that
# scale back to brightness.
_LOG_LUT = np.round(np.log1p(np.arange(256.0)) / np.log(256.0) * 255.0).astype(np.uint8)
_LOG_INV = np.expm1(np.arange(256.0) / 255.0 * np.log(256.0))


def _dark_candidates(value: np.ndarray, sat: np.ndarray | None) -> np.ndarray:
    # Otsu on log-brightness: on a linear scale the wide spread of lit wool pulls
    # the threshold far up into the wool's own shadows.
    hist = np.bincount(cv2.LUT(value, _LOG_LUT).ravel(), minlength=256)
    t = float(np.clip(_LOG_INV[_otsu(hist)], *_DARK_V_RANGE))
    candidates = value > t
    if sat is not None:
        candidates = _saturation_cut(candidates, sat)
    return candidates


def _blue_candidates(value: np.ndarray, sat: np.ndarray, blueness: np.ndarray) -> np.ndarray:
    lit = value > _BLACK_FLOOR
    hist = np.bincount(blueness[lit], minlength=256)
    t = _otsu(hist) / 127.0 - 1.0 if lit.any() else 0.0
    t = float(np.clip(t, *_BLUE_T_RANGE))
    not_blue = lit & (blueness < 127.0 * (t + 1.0))
    kept = _saturation_cut(not_blue, sat)
    # Pixels that mix wool with blue cloth are greyish, so the saturation cut also
    # strips the fleece's rim: give back the not-blue pixels touching what it kept.
    near = cv2.dilate(kept.view(np.uint8), np.ones((3, 3), np.uint8)).view(bool)
    return kept | (not_blue & near)


def _saturation_cut(candidates: np.ndarray, sat: np.ndarray) -> np.ndarray:
    """Drop the candidates (bars, rails) much less saturated than the fleece."""
    hist = np.bincount(sat[candidates], minlength=256)
    if hist.sum() == 0:
        return candidates
    median = _median(hist)
    t = float(np.clip(_otsu(hist), _SAT_BAND[0] * median, _SAT_BAND[1] * median))
    kept = candidates & (sat > t)
    return _give_back_enclosed(candidates & ~kept, kept)


def _give_back_enclosed(cut: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """``kept`` with the regions of ``cut`` that its largest component all but rings."""
    n, labels = cv2.connectedComponents(cut.view(np.uint8), connectivity=8)
    if n <= 1:
        return kept
    fleece = _largest_component(kept)
    # each pixel next to a cut region, labelled with (the largest label of) that region
    near = cv2.dilate(labels.astype(np.float32), np.ones((3, 3), np.uint8)).astype(np.int32)
    ring = (labels == 0) & (near > 0)
    around = np.bincount(near[ring], minlength=n)
    on_fleece = np.bincount(near[ring], weights=fleece[ring], minlength=n)
    enclosed = on_fleece >= _ENCLOSED_SHARE * np.maximum(around, 1)
    enclosed[0] = False
    return kept | enclosed[labels]


def _largest_component(mask: np.ndarray) -> np.ndarray:
    n, labels, stats, _ = cv2.connectedComponentsWithStats(
        mask.astype(np.uint8), connectivity=8
    )
    if n <= 1:
        return np.zeros(mask.shape, bool)
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return labels == best


def _fill_holes(mask: np.ndarray, keep_area: float | None) -> np.ndarray:
    """Fill background regions that do not reach the image border.

    Regions of at least ``keep_area`` pixels stay holes (``None``: fill all).
    """
    if keep_area is None:
        # Flood the background from a one-pixel background frame: whatever the
        # flood cannot reach is enclosed by the fleece.
        framed = cv2.copyMakeBorder(
            (~mask).view(np.uint8), 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=1
        )
        cv2.floodFill(framed, None, (0, 0), 2, flags=4)
        return framed[1:-1, 1:-1] != 2
    n, labels, stats, _ = cv2.connectedComponentsWithStats(
        (~mask).view(np.uint8), connectivity=4
    )
    x, y = stats[:, cv2.CC_STAT_LEFT], stats[:, cv2.CC_STAT_TOP]
    w, h = stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]
    rows, cols = mask.shape
    enclosed = (x > 0) & (y > 0) & (x + w < cols) & (y + h < rows)
    enclosed &= stats[:, cv2.CC_STAT_AREA] < keep_area
    enclosed[0] = False  # label 0 is the fleece itself
    if not enclosed.any():
        return mask
    return mask | enclosed[labels]


def _upsample(
    mask: np.ndarray, shape: tuple[int, int], sigma: float, hole_area: float | None
) -> np.ndarray:
    """Smooth a reduced-resolution mask and bring it to ``shape`` (H, W)."""
    field = mask.astype(np.float32)
    if sigma > 0:
        field = cv2.GaussianBlur(field, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
    height, width = shape
    if field.shape != shape:
        field = cv2.resize(field, (width, height), interpolation=cv2.INTER_LINEAR)
    full = field > 0.5
    # Smoothing can pinch off a thin strand or close a tiny gap; restore the
    # single-component, hole-free contract at full resolution.
    n, labels = cv2.connectedComponents(full.view(np.uint8), connectivity=8)
    if n <= 1:
        raise EmptyMaskError("no fleece left after smoothing the mask; lower smooth_radius")
    if n > 2:
        best = 1 + int(np.argmax(np.bincount(labels.ravel(), minlength=n)[1:]))
        full = labels == best
    scale_sq = (height / mask.shape[0]) * (width / mask.shape[1])
    return _fill_holes(full, None if hole_area is None else hole_area * scale_sq)


def edge_distance(mask: np.ndarray) -> np.ndarray:
    """Distance of every mask pixel to the nearest pixel outside it (the image border
    counts as outside); 0 outside the mask.

    Parameters
    ----------
    mask : (H, W) bool

    Returns
    -------
    (H, W) float32, px
    """
    m = np.pad(np.asarray(mask, bool), 1).astype(np.uint8)
    return cv2.distanceTransform(m, cv2.DIST_L2, 5)[1:-1, 1:-1]
