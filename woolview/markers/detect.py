"""Detection of coloured pin-head markers in fleece photographs.

Markers are small saturated discs (pinheads, about 8-20 px across at the rig's
0.54 mm/px) pushed into the wool. Two sources of evidence are used:

* with ``clean`` (the same scene photographed without markers) the evidence is
  the part of the marker image that the clean image cannot explain: the clean
  image is aligned by a coarse optical flow (placing pins moves the wool a few
  pixels) and a pixel counts only by how far its Lab colour lies outside the
  colour range of the aligned clean image in a small window around it, so wool
  that merely shifted a little produces no evidence;
* without it, the evidence is how far a pixel's chromaticity lies from the
  wool's colour locus (the curve of the typical ``a*, b*`` at each lightness,
  fitted on the image itself), measured in units of the wool's own spread there.

Compact blobs of evidence are then measured with connected components,
classified into colour classes and given a confidence. Sub-pixel centroids come
from each pixel's coverage by the head (a linear mix of head and clean colour)
when the clean image is given, else from a soft threshold of the evidence.
Everything is vectorised over the blobs; a 2464 x 1028 photograph takes about
0.25 s.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, fields

import cv2
import numpy as np
from scipy.spatial import cKDTree

from ..core.errors import ImageMismatchError

COLOURS: tuple[str, ...] = (
    "red",
    "orange",
    "yellow",
    "green",
    "blue",
    "navy",
    "purple",
    "pink",
    "white",
)
"""Colour classes a marker can receive."""

_COLOUR_DTYPE = "<U8"


@dataclass
class Markers:
    """Coloured markers found in one image.

    Attributes
    ----------
    xy : (M, 2) float64
        Sub-pixel centroids ``(x, y)`` in pixels.
    colour : (M,) str
        Colour class of each marker, one of :data:`COLOURS` ("" when unknown:
        such markers match only each other).
    confidence : (M,) float64
        How sure the detector is that this is a marker, in ``[0, 1]``.
    radius : (M,) float64
        Radius in pixels of the disc of equal area.
    """

    xy: np.ndarray
    colour: np.ndarray = field(default=None)  # type: ignore[assignment]
    confidence: np.ndarray = field(default=None)  # type: ignore[assignment]
    radius: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        self.xy = np.asarray(self.xy, dtype=np.float64).reshape(-1, 2)
        n = len(self.xy)
        self.colour = (
            np.full(n, "", dtype=_COLOUR_DTYPE)
            if self.colour is None
            else np.asarray(self.colour, dtype=_COLOUR_DTYPE).reshape(-1)
        )
        self.confidence = (
            np.ones(n) if self.confidence is None else np.asarray(self.confidence, np.float64)
        ).reshape(-1)
        self.radius = (
            np.full(n, np.nan) if self.radius is None else np.asarray(self.radius, np.float64)
        ).reshape(-1)
        if not (len(self.colour) == len(self.confidence) == len(self.radius) == n):
            raise ValueError("colour, confidence and radius must have one entry per marker")

    def __len__(self) -> int:
        return len(self.xy)

    def subset(self, index: np.ndarray) -> "Markers":
        """Markers selected by a boolean mask or an index array."""
        return Markers(
            self.xy[index], self.colour[index], self.confidence[index], self.radius[index]
        )

    @staticmethod
    def empty() -> "Markers":
        return Markers(np.empty((0, 2)))


# ---------------------------------------------------------------------------
# evidence maps

_W_L, _W_AB = 0.5, 2.0  # lightness is cheap on wool (highlights), chroma is not
_RANGE_RADIUS = 3  # px of wool motion the clean image may explain locally
_FLOW_SCALE = 4  # optical flow is computed at 1/4 resolution: markers vanish there
# Share of the image the aligned clean image may leave unexplained (evidence > 20).
# Markers and the wool they disturb leave about 1 %; a clean image of another
# scene (a later skirting step, another fleece) leaves 3 % and more.
_MAX_UNEXPLAINED = 0.03


def _to_lab(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2Lab)


def _align(clean: np.ndarray, image: np.ndarray) -> np.ndarray:
    """Warp ``clean`` onto ``image`` with a coarse DIS optical flow."""
    s = _FLOW_SCALE
    h, w = image.shape[:2]
    small = (max(w // s, 8), max(h // s, 8))
    grey = [
        cv2.resize(cv2.cvtColor(im, cv2.COLOR_RGB2GRAY), small, interpolation=cv2.INTER_AREA)
        for im in (image, clean)
    ]
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    flow = dis.calc(grey[0], grey[1], None)
    flow = cv2.resize(flow, (w, h), interpolation=cv2.INTER_LINEAR)
    flow[..., 0] *= w / small[0]
    flow[..., 1] *= h / small[1]
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return cv2.remap(
        clean, gx + flow[..., 0], gy + flow[..., 1], cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )


def _weighted_norm(d: np.ndarray) -> np.ndarray:
    return np.sqrt((_W_L * d[..., 0]) ** 2 + (_W_AB * d[..., 1]) ** 2 + (_W_AB * d[..., 2]) ** 2)


def _difference_evidence(lab: np.ndarray, clean_lab: np.ndarray) -> np.ndarray:
    """Lab distance of each pixel to the colour range of the clean image around it."""
    k = cv2.getStructuringElement(
        cv2.MORPH_ELLIPSE, (2 * _RANGE_RADIUS + 1, 2 * _RANGE_RADIUS + 1)
    )
    hi = cv2.dilate(clean_lab, k).astype(np.float32)
    lo = cv2.erode(clean_lab, k).astype(np.float32)
    x = lab.astype(np.float32)
    excess = np.maximum(np.maximum(x - hi, lo - x), 0.0)
    return _weighted_norm(excess)


def _bin_quantiles(
    keys: np.ndarray, values: np.ndarray, qs: tuple[float, ...]
) -> tuple[list[np.ndarray], np.ndarray]:
    """Quantiles of uint8 ``values`` per uint8 ``key`` and the count per key."""
    hist = np.bincount(keys.astype(np.int64) * 256 + values, minlength=256 * 256)
    hist = hist.reshape(256, 256)
    counts = hist.sum(1)
    cdf = np.cumsum(hist, 1)
    return [(cdf < q * counts[:, None] + 0.5).sum(1).astype(np.float64) for q in qs], counts


def _wool_locus(
    lab: np.ndarray, mask: np.ndarray | None, *, spread: bool = False
) -> tuple[np.ndarray, ...]:
    """Typical ``a`` and ``b`` (8-bit Lab) of the image at each lightness 0..255.

    Markers cover a tiny part of a photograph, so the median colour per lightness
    is the wool's (or the background's, where it is dark); levels with too few
    pixels take the value of the nearest populated level. With ``spread`` also
    returns the robust spread (IQR / 1.35, mean of ``a`` and ``b``) per lightness.
    """
    sel = lab.reshape(-1, 3) if mask is None else lab[mask]
    step = max(1, len(sel) // 400_000)
    sel = sel[::step]
    (qa25, med_a, qa75), n = _bin_quantiles(sel[:, 0], sel[:, 1], (0.25, 0.5, 0.75))
    (qb25, med_b, qb75), _ = _bin_quantiles(sel[:, 0], sel[:, 2], (0.25, 0.5, 0.75))
    # a lightness level counts only where it holds a real share of the image: a
    # few heads of one colour must not become the "wool" of their own level
    good = n >= max(20, 2e-4 * len(sel))
    levels = np.arange(256)
    if good.sum() < 2:
        flat = (np.full(256, 128.0), np.full(256, 128.0))
        return flat + (np.full(256, 4.0),) if spread else flat

    def curve(v: np.ndarray) -> np.ndarray:
        c = np.interp(levels, levels[good], v[good])
        return np.convolve(np.pad(c, 4, mode="edge"), np.ones(9) / 9, mode="valid")

    loc = (curve(med_a), curve(med_b))
    if not spread:
        return loc
    sd = np.maximum(curve((qa75 - qa25 + qb75 - qb25) / 2 / 1.35), 2.0)
    return loc + (sd,)


def _locus_distance(lab: np.ndarray, locus: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Chromatic distance (8-bit a, b) of Lab colours (M, 3) from the wool locus."""
    lab = np.asarray(lab, np.float64).reshape(-1, 3)
    L8 = np.clip(np.rint(lab[:, 0]), 0, 255).astype(int)
    return np.hypot(lab[:, 1] - locus[0][L8], lab[:, 2] - locus[1][L8])


def _colour_evidence(lab: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """Evidence from colour alone: how far (in wool spreads) a pixel's chromaticity
    lies from the wool locus at its lightness, and compact bright spots.

    Scaled to read like the difference evidence (markers about 40-150).
    """
    loc_a, loc_b, sd = _wool_locus(lab, mask, spread=True)
    L = lab[..., 0]
    da = lab[..., 1].astype(np.float32) - loc_a.astype(np.float32)[L]
    db = lab[..., 2].astype(np.float32) - loc_b.astype(np.float32)[L]
    # in dark wool everything is grey and the spread small: dark heads stand out
    # by as many spreads as bright ones, though by fewer Lab units
    return 8.0 * np.sqrt(da * da + db * db) / sd.astype(np.float32)[L]


# ---------------------------------------------------------------------------
# blobs


@dataclass
class _Blobs:
    xy: np.ndarray
    area: np.ndarray
    peak: np.ndarray
    elong: np.ndarray
    inner_lab: np.ndarray
    rim_redness: np.ndarray
    rim_lab: np.ndarray
    top_lab: np.ndarray  # (M, _TOP, 3): colours of the strongest evidence pixels


_TOP = 5


def _blobs(
    evidence: np.ndarray,
    lab: np.ndarray,
    *,
    peak_threshold: float,
    low_threshold: float,
    mask: np.ndarray | None,
    max_diameter: float,
) -> _Blobs:
    """Compact blobs of evidence and their region properties (vectorised)."""
    smooth1 = cv2.GaussianBlur(evidence, (0, 0), 1.0)
    smooth2 = cv2.GaussianBlur(evidence, (0, 0), 2.0)
    local_max = cv2.dilate(smooth2, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 9)))
    peaks = (smooth2 >= local_max) & (smooth2 > peak_threshold)
    if mask is not None:
        peaks &= mask
    # each pixel is judged against the strongest blob nearby, so dim markers and
    # bright ones both get a region of about their true size; the opening cuts
    # the thin bridges to wool that moved next to a head
    near_peak = cv2.dilate(smooth2, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (15, 15)))
    region = (smooth1 > np.maximum(low_threshold, 0.5 * near_peak)).astype(np.uint8)
    region = cv2.morphologyEx(region, cv2.MORPH_OPEN,
                              cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3)))
    n, labels = cv2.connectedComponents(region, connectivity=8)
    py, px = np.nonzero(peaks)
    keep = np.zeros(n, bool)
    keep[labels[py, px]] = True
    keep[0] = False
    ys, xs = np.nonzero(keep[labels])
    ids, inv = np.unique(labels[ys, xs], return_inverse=True)
    m = len(ids)
    z = np.empty((0,))
    if m == 0:
        e3 = np.empty((0, 3))
        return _Blobs(np.empty((0, 2)), z, z, z, e3, z, e3, np.empty((0, _TOP, 3)))

    # the strongest point of each blob; pixels far from it belong to something
    # else (a strand of moved wool) and are left out of every measurement
    s2 = smooth2[ys, xs].astype(np.float64)
    peak = np.full(m, -np.inf)
    np.maximum.at(peak, inv, s2)
    at_peak = np.nonzero(s2 >= peak[inv])[0]
    first = np.full(m, -1)
    first[inv[at_peak[::-1]]] = at_peak[::-1]
    pkx, pky = xs[first].astype(np.float64), ys[first].astype(np.float64)
    near = np.hypot(xs - pkx[inv], ys - pky[inv]) <= max_diameter / 2 + 2
    ys, xs, inv = ys[near], xs[near], inv[near]

    def total(v: np.ndarray) -> np.ndarray:
        return np.bincount(inv, weights=v, minlength=m)

    w = smooth1[ys, xs].astype(np.float64)
    xs_f, ys_f = xs.astype(np.float64), ys.astype(np.float64)
    area = np.bincount(inv, minlength=m).astype(np.float64)
    sw = total(w)
    cx, cy = total(w * xs_f) / sw, total(w * ys_f) / sw
    dx, dy = xs_f - cx[inv], ys_f - cy[inv]
    sxx, syy, sxy = total(dx * dx) / area, total(dy * dy) / area, total(dx * dy) / area
    tr, det = sxx + syy, sxx * syy - sxy * sxy
    disc = np.sqrt(np.maximum(tr * tr / 4 - det, 0))
    l1, l2 = tr / 2 + disc, np.maximum(tr / 2 - disc, 1e-6)
    elong = np.sqrt(l1 / l2)

    r_eq = np.sqrt(area / np.pi)
    px_lab = lab[ys, xs].astype(np.float64)

    # the strongest evidence pixels of each blob, strongest first
    order = np.lexsort((-w, inv))
    start = np.searchsorted(inv[order], np.arange(m))
    rank = np.arange(len(order)) - start[inv[order]]
    sel = rank < _TOP
    top_lab = np.zeros((m, _TOP, 3))
    top_lab[inv[order][sel], rank[sel]] = px_lab[order][sel]
    n_top = np.minimum(area.astype(int), _TOP)
    for k in range(1, _TOP):  # small blobs: repeat their strongest pixel
        top_lab[n_top <= k, k] = top_lab[n_top <= k, 0]

    # plateau: typical evidence inside the head, robust to specular spots
    order_e = np.lexsort((w, inv))
    mid = np.searchsorted(inv[order_e], np.arange(m)) + (area // 2).astype(int)
    plateau = w[order_e][np.minimum(mid, len(order_e) - 1)]
    cx, cy = _refine_centroids(evidence, cx, cy, r_eq, plateau)
    inner_lab = _inner_colour(lab, cx, cy, r_eq)

    redness, rim_lab = _rim_redness(lab, cx, cy, r_eq)
    blobs = _Blobs(np.column_stack([cx, cy]), area, peak, elong, inner_lab, redness, rim_lab,
                   top_lab)
    return _select(blobs, 2 * r_eq <= max_diameter)


def _inner_colour(lab: np.ndarray, cx: np.ndarray, cy: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Mean 8-bit Lab of the image in the inner half-radius disc of each head.

    Taken from the image rather than from the blob, which may be a ring (a pale
    head's evidence can sit in its rim) or have holes (the cross on a white head).
    Saturated grey specular pixels say nothing about a head's colour unless the
    head itself is that bright (white and pink heads are).
    """
    h, w = lab.shape[:2]
    if len(cx) == 0:
        return np.empty((0, 3))
    rad = int(np.ceil(0.5 * r.max())) + 1
    off = np.arange(-rad, rad + 1, dtype=np.float64)
    gx = np.rint(cx)[:, None, None] + off[None, None, :]
    gy = np.rint(cy)[:, None, None] + off[None, :, None]
    px = lab[np.clip(gy, 0, h - 1).astype(int), np.clip(gx, 0, w - 1).astype(int)]
    px = px.astype(np.float64)
    inside = np.hypot(gx - cx[:, None, None], gy - cy[:, None, None]) <= np.maximum(
        0.5 * r, 1.5)[:, None, None]
    inside &= (gx >= 0) & (gx < w) & (gy >= 0) & (gy < h)
    grey = np.abs(px[..., 1] - 128) + np.abs(px[..., 2] - 128) < 20
    use = inside & ~((px[..., 0] > 245) & grey)
    few = use.sum(axis=(1, 2)) < 3
    use[few] = inside[few]
    cnt = np.maximum(use.sum(axis=(1, 2)), 1)[:, None]
    return (px * use[..., None]).sum(axis=(1, 2)) / cnt


def _refine_centroids(
    evidence: np.ndarray, cx: np.ndarray, cy: np.ndarray, r: np.ndarray, plateau: np.ndarray,
    iterations: int = 2,
) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel centroids from a soft mask of the raw evidence around each blob.

    Inside a head the evidence varies with the wool texture it hides, so an
    evidence-weighted centroid wanders; a soft threshold between 30 % and 70 % of
    the plateau gives every inner pixel the same weight and each edge pixel a
    weight that follows its anti-aliased coverage.
    """
    h, w = evidence.shape
    if len(cx) == 0:
        return cx, cy
    rad = int(np.ceil(r.max())) + 3
    off = np.arange(-rad, rad + 1, dtype=np.float64)
    for _ in range(iterations):
        x0, y0 = np.rint(cx), np.rint(cy)
        gx = x0[:, None, None] + off[None, None, :]
        gy = y0[:, None, None] + off[None, :, None]
        inside = (gx >= 0) & (gx < w) & (gy >= 0) & (gy < h)
        e = evidence[np.clip(gy, 0, h - 1).astype(int), np.clip(gx, 0, w - 1).astype(int)]
        lo, hi = 0.3 * plateau[:, None, None], 0.7 * plateau[:, None, None]
        wt = np.clip((e - lo) / np.maximum(hi - lo, 1e-6), 0.0, 1.0) * inside
        wt *= np.hypot(gx - cx[:, None, None], gy - cy[:, None, None]) <= r[:, None, None] + 2.5
        sw = wt.sum(axis=(1, 2))
        ok = sw > 0
        cx = np.where(ok, (wt * gx).sum(axis=(1, 2)) / np.maximum(sw, 1e-12), cx)
        cy = np.where(ok, (wt * gy).sum(axis=(1, 2)) / np.maximum(sw, 1e-12), cy)
    return cx, cy


def _coverage_centroids(
    image: np.ndarray, clean: np.ndarray, head_lab: np.ndarray, rim_lab: np.ndarray,
    two_tone: np.ndarray, cx: np.ndarray, cy: np.ndarray, r: np.ndarray,
    iterations: int = 2,
) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel centroids from the head's coverage of each pixel.

    With the aligned clean image ``C`` and the head's colour ``H`` each pixel is
    a mix ``I = C + a (H - C)``; its coverage ``a`` is the projection of ``I - C``
    on ``H - C``. Two-tone heads (pink: pale centre ``H``, red rim ``R``) mix as
    ``I = C + a (H - C) + b (R - C)``, solved per pixel, with coverage ``a + b``.
    Unlike an evidence threshold this does not lean towards the side where the
    head contrasts more with the wool around it. Pixels where head and wool look
    alike (difference below 20 in 8-bit RGB) carry no weight.
    """
    h, w = image.shape[:2]
    if len(cx) == 0:
        return cx, cy

    def rgb(lab_colours: np.ndarray) -> np.ndarray:
        u8 = np.clip(np.rint(lab_colours), 0, 255).astype(np.uint8)[:, None, :]
        return cv2.cvtColor(u8, cv2.COLOR_Lab2RGB)[:, 0, :].astype(np.float32)

    h1, h2 = rgb(head_lab)[:, None, None, :], rgb(rim_lab)[:, None, None, :]
    two = two_tone[:, None, None]
    rad = int(np.ceil(r.max())) + 3
    off = np.arange(-rad, rad + 1, dtype=np.float64)
    for _ in range(iterations):
        gx = np.rint(cx)[:, None, None] + off[None, None, :]
        gy = np.rint(cy)[:, None, None] + off[None, :, None]
        inside = (gx >= 0) & (gx < w) & (gy >= 0) & (gy < h)
        iy, ix = np.clip(gy, 0, h - 1).astype(int), np.clip(gx, 0, w - 1).astype(int)
        bg = clean[iy, ix].astype(np.float32)
        d = image[iy, ix].astype(np.float32) - bg
        u, v = h1 - bg, h2 - bg
        uu, vv, uv = (u * u).sum(-1), (v * v).sum(-1), (u * v).sum(-1)
        du, dv = (d * u).sum(-1), (d * v).sum(-1)
        single = du / np.maximum(uu, 1.0)
        det = uu * vv - uv * uv
        well_posed = det > 0.05 * np.maximum(uu * vv, 1.0)
        safe = np.where(well_posed, det, 1.0)
        pair = np.where(well_posed, ((vv * du - uv * dv) + (uu * dv - uv * du)) / safe, single)
        alpha = np.clip(np.where(two, pair, single), 0.0, 1.0)
        contrast = np.where(two, np.maximum(uu, vv), uu)
        alpha *= (contrast >= 20.0**2) & inside
        alpha *= np.hypot(gx - cx[:, None, None], gy - cy[:, None, None]) <= r[:, None, None] + 2.5
        sw = alpha.sum(axis=(1, 2))
        ok = sw > 0.5 * np.pi * r**2
        cx = np.where(ok, (alpha * gx).sum(axis=(1, 2)) / np.maximum(sw, 1e-12), cx)
        cy = np.where(ok, (alpha * gy).sum(axis=(1, 2)) / np.maximum(sw, 1e-12), cy)
    return cx, cy


def _ring_samples(
    img: np.ndarray, cx: np.ndarray, cy: np.ndarray, rad: np.ndarray, n: int = 16
) -> np.ndarray:
    """Pixels of ``img`` on a circle of radius ``rad[i]`` around each centre, (M, n, C)."""
    h, w = img.shape[:2]
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    x = np.clip(np.rint(cx[:, None] + rad[:, None] * np.cos(angles)), 0, w - 1).astype(int)
    y = np.clip(np.rint(cy[:, None] + rad[:, None] * np.sin(angles)), 0, h - 1).astype(int)
    return img[y, x]


def _rim_redness(
    lab: np.ndarray, cx: np.ndarray, cy: np.ndarray, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """How red the rim of each head is, and the rim's colour.

    Redness is the largest, over circles from just inside to just outside the
    head, of the 70th percentile of ``a - 128`` on the circle; the colour is the
    mean 8-bit Lab of the samples at or above that percentile on that circle.
    Pink heads are pale (often over-exposed) discs with a thin red rim, which may
    lie outside the blob of evidence and need not be circular (tilted heads).
    """
    r = np.maximum(r, 3.0)
    best = np.full(len(cx), -np.inf)
    colour = np.zeros((len(cx), 3))
    for rho in (0.8, 1.0, 1.25, 1.5, 1.8):
        px = _ring_samples(lab, cx, cy, rho * r).astype(np.float64)
        q = np.percentile(px[..., 1], 70, axis=1)
        better = q - 128 > best
        top = px[..., 1] >= q[:, None]
        mean = (px * top[..., None]).sum(axis=1) / np.maximum(top.sum(axis=1), 1)[:, None]
        best = np.where(better, q - 128, best)
        colour[better] = mean[better]
    return best, colour


def _novelty(
    colours_lab: np.ndarray, clean_lab: np.ndarray, cx: np.ndarray, cy: np.ndarray,
    radius: int = 16,
) -> np.ndarray:
    """How new each blob's colours are: distance (weighted Lab) from each of its
    colours ``(M, K, 3)`` to the closest colour of the clean image around it, the
    largest over the K colours. Wool that merely moved finds its colours nearby; a
    head does not."""
    if len(cx) == 0:
        return np.zeros(0)
    colours_lab = np.asarray(colours_lab, np.float32).reshape(len(cx), -1, 3)
    h, w = clean_lab.shape[:2]
    off = np.arange(-radius, radius + 1)
    x = np.clip(np.rint(cx)[:, None, None] + off[None, None, :], 0, w - 1).astype(int)
    y = np.clip(np.rint(cy)[:, None, None] + off[None, :, None], 0, h - 1).astype(int)
    win = clean_lab[y, x].astype(np.float32).reshape(len(cx), 1, -1, 3)
    dist = _weighted_norm(win - colours_lab[:, :, None, :])  # (M, K, window)
    # the 1st percentile, not the minimum: a single odd clean pixel proves nothing
    return np.percentile(dist, 1, axis=2).max(axis=1)


def _surround_wool(
    lab: np.ndarray, locus: tuple[np.ndarray, np.ndarray], cx: np.ndarray, cy: np.ndarray,
    r: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Fractions of a ring around each head that look like wool, and like the dark
    background.

    Pins are pushed into wool; a blob on the rig bars or the dark background is
    ringed by grey metal or black instead. A pin at the fleece's edge (beside the
    tear, where the skirting bared the cloth) is ringed by wool and black.
    """
    wool, dark = [], []
    for rho in (1.8, 2.4):
        px = _ring_samples(lab, cx, cy, rho * np.maximum(r, 3.0) + 2.0, n=24).astype(np.float64)
        L8 = px[..., 0].astype(int)
        d = np.hypot(px[..., 1] - locus[0][L8], px[..., 2] - locus[1][L8])
        wool.append((L8 >= 30) & (d <= 15))
        dark.append(L8 < 30)
    return np.concatenate(wool, axis=1).mean(axis=1), np.concatenate(dark, axis=1).mean(axis=1)


def _suppress_neighbours(xy: np.ndarray, r: np.ndarray, strength: np.ndarray) -> np.ndarray:
    """Keep mask: drop a blob that lies on or just beside a stronger one (its halo
    of disturbed wool, or a second peak of the same head). Heads are never this
    close to each other on the rig."""
    keep = strength >= 0
    if keep.sum() < 2:
        return keep
    pairs = cKDTree(xy).query_pairs(2 * float(r.max()) + 10.0, output_type="ndarray")
    if len(pairs) == 0:
        return keep
    i, j = pairs[:, 0], pairs[:, 1]
    close = np.hypot(*(xy[i] - xy[j]).T) < r[i] + r[j] + 10.0
    i, j = i[close], j[close]
    for k in np.argsort(-strength, kind="stable"):
        if keep[k]:
            keep[np.concatenate([j[i == k], i[j == k]])] = False
    return keep


def _select(b: _Blobs, keep: np.ndarray) -> _Blobs:
    return _Blobs(*(getattr(b, f.name)[keep] for f in fields(_Blobs)))


# ---------------------------------------------------------------------------
# colour classes


def _ramp(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """0 at ``lo``, 1 at ``hi`` (either order), linear between."""
    return np.clip((x - lo) / (hi - lo), 0.0, 1.0)


def _classify(
    inner_lab: np.ndarray,
    rim_redness: np.ndarray,
    locus: tuple[np.ndarray, np.ndarray],
    *,
    pale_on_locus: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Colour class and class confidence of each head.

    The class boxes were measured on the fleece dataset (warm rig light). Heads
    are told apart by hue angle, chroma and lightness of their inner disc, and
    by how far that colour lies from the wool locus at the same lightness; pale
    heads by their rim: pink heads are often over-exposed and keep a red rim.

    Parameters
    ----------
    inner_lab : (M, 3) float
        Mean OpenCV 8-bit Lab (L scaled to 0..255, a and b offset by 128) of the
        inner disc of each head.
    rim_redness : (M,) float
        See :func:`_rim_redness`.
    locus : (256,), (256,) arrays
        Wool ``a`` and ``b`` (8-bit) per 8-bit lightness.
    pale_on_locus : bool
        Accept white heads whose colour is that of over-exposed wool. Only safe
        when the blob is known to be new (difference evidence): a white head and a
        wool highlight both saturate to the same colour.

    Returns
    -------
    colour : (M,) str
        Class names from :data:`COLOURS`, or ``"wool"`` where the colour is that of
        plain wool or shadow (not a marker).
    score : (M,) float
        Confidence of the class in ``[0, 1]``: 1 well inside a class box, falling
        towards 0 at its edges.
    """
    inner_lab = np.asarray(inner_lab, np.float64).reshape(-1, 3)
    red = np.asarray(rim_redness, np.float64).reshape(-1)
    L = inner_lab[:, 0] / 2.55
    a = inner_lab[:, 1] - 128
    b = inner_lab[:, 2] - 128
    dist = _locus_distance(inner_lab, locus)
    c = np.hypot(a, b)
    h = np.degrees(np.arctan2(b, a)) % 360
    hr = np.where(h > 180, h - 360, h)  # purple and red sit either side of 0
    ramp = _ramp
    off_wool = ramp(dist, 6, 14)

    pale = (L >= 50) & (c < 50) & (((h >= 40) & (h < 130)) | (c < 12))
    rimmed = (red >= 37) & (red - a >= 8)
    # a specular patch can pull a red head's mean towards wool; its rim stays red
    vivid = (c >= 40) & (dist >= 8) | (c >= 35) & (red >= 42)
    yellowish = (h - 92) / 6 + (L - 88) / 6 > 0
    rules = [
        # (class, condition, score)
        ("pink", (pale & (a >= 14)) | ((L >= 50) & (c < 60) & (h >= 40) & (h < 130) & rimmed),
         np.minimum.reduce([
             ramp(L, 48, 58),
             np.maximum(np.minimum(ramp(red, 34, 42), ramp(red - a, 6, 14)), ramp(a, 10, 18)),
             # pinkish wool has the wool's colour; a pink head is paler, or red-rimmed
             np.maximum(ramp(dist, 5, 10), np.minimum(ramp(red, 34, 40), ramp(red - a, 8, 14))),
         ])),
        ("white", pale & (L >= 60) & (c < 45),
         np.minimum.reduce([ramp(L, 60, 70), ramp(c, 45, 35), ramp(red, 38, 30),
                            np.ones_like(L) if pale_on_locus else ramp(dist, 6, 12)])),
        ("red", vivid & (h >= 15) & (h < 60),
         np.minimum.reduce([ramp(h, 15, 25), ramp(h, 62, 56), ramp(c, 40, 50),
                            np.maximum(off_wool, ramp(red, 38, 46))])),
        ("orange", vivid & (h >= 60) & (h < 115) & ~yellowish,
         np.minimum.reduce([ramp(h, 56, 64), ramp(c, 42, 55), off_wool])),
        # bright cream wool reaches chroma 50 and yellow hues; yellow heads are
        # far more saturated
        ("yellow", vivid & (h >= 60) & (h < 115),
         np.minimum.reduce([ramp(L, 70, 80), ramp(c, 52, 64), off_wool])),
        ("purple", (c >= 8) & (c < 45) & (hr >= -30) & (hr < 28) & (L < 60),
         np.minimum.reduce([ramp(hr, -35, -25), ramp(hr, 30, 20), ramp(c, 8, 14), off_wool])),
        ("green",
         ((h >= 110) & (h < 210) & (c >= 5)) | ((h >= 80) & (h < 110) & (L < 30) & (c >= 6)),
         np.minimum.reduce([ramp(c, 5, 10), ramp(L, 75, 60), off_wool])),
        ("navy", (L < 22) & (b < -3) & (h >= 275) & (h < 345),
         np.minimum(ramp(-b, 3, 6), ramp(L, 24, 18))),
        ("blue", (h >= 210) & (h < 300) & (c >= 6),
         np.minimum.reduce([ramp(c, 6, 10), ramp(L, 80, 65), off_wool])),
    ]
    colour = np.full(len(L), "wool", dtype=_COLOUR_DTYPE)
    score = np.zeros(len(L))
    todo = np.ones(len(L), bool)
    for name, cond, sc in rules:
        hit = todo & cond
        colour[hit] = name
        score[hit] = sc[hit]
        todo &= ~hit
    return colour, score


def _hue_sector(inner_lab: np.ndarray) -> np.ndarray:
    """Coarse colour class from the hue angle alone (for heads mixed with wool)."""
    L = inner_lab[:, 0] / 2.55
    a, b = inner_lab[:, 1] - 128, inner_lab[:, 2] - 128
    h = np.degrees(np.arctan2(b, a)) % 360
    out = np.select(
        [np.hypot(a, b) < 2, L < 18, h < 15, h < 60, (h < 115) & (L < 85), h < 115, h < 210,
         h < 300],
        ["wool", "navy", "purple", "red", "orange", "yellow", "green", "blue"],
        "purple",
    )
    return out.astype(_COLOUR_DTYPE)


# ---------------------------------------------------------------------------
# public API


def detect_markers(
    image: np.ndarray,
    *,
    clean: np.ndarray | None = None,
    mask: np.ndarray | None = None,
    min_confidence: float = 0.3,
    min_diameter: float = 5.0,
    max_diameter: float = 32.0,
) -> Markers:
    """Find coloured pin-head markers in an RGB photograph.

    Parameters
    ----------
    image : (H, W, 3) uint8
        RGB photograph with markers.
    clean : (H, W, 3) uint8, optional
        The same scene without markers. When given, markers are found where the
        image differs from it in small compact blobs, which is much more reliable
        than colour alone; the clean image may be shifted by a few pixels.
    mask : (H, W) bool, optional
        Where markers may lie (e.g. the fleece mask); everything else is ignored.
    min_confidence : float
        Markers with a lower confidence are dropped.
    min_diameter, max_diameter : float
        Size range of a head, in pixels.

    Returns
    -------
    Markers
        Sorted by decreasing confidence.

    Notes
    -----
    The confidence multiplies how well the head's colour fits its class, the
    strength of the evidence, its shape (round, at least ``min_diameter``), how
    much of its surroundings is wool and, with a clean image, how new its colours
    are (absent from the clean image around it). With a clean image a coloured
    (not white or pink) head inside the photo may also be up to 3-4.5 times as long
    as wide (a leaning pin seen edge-on) and ringed by the dark background for up
    to half its surroundings (a pin at the fleece's torn edge). Without a clean image white
    heads are rarely found: they look like the wool's own over-exposed highlights.
    On the fleece dataset a run takes about 0.25 s per photograph with a clean
    image and 0.15 s without.
    """
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ImageMismatchError("detect_markers expects an RGB uint8 image (H, W, 3)")
    if mask is not None:
        mask = np.asarray(mask, bool)
        if mask.shape != image.shape[:2]:
            raise ImageMismatchError("the marker mask must have the image's height and width")
    lab = _to_lab(image)
    if clean is not None:
        clean = np.asarray(clean)
        if clean.shape != image.shape or clean.dtype != np.uint8:
            raise ImageMismatchError(
                "the clean image must be RGB uint8 of the same size as the marker image"
            )
        aligned = _align(clean, image)
        clean_lab = _to_lab(aligned)
        evidence = _difference_evidence(lab, clean_lab)
        peak_t, low_t = 20.0, 8.0
        unexplained = float((evidence > 20).mean())
        if unexplained > _MAX_UNEXPLAINED:
            warnings.warn(
                f"the clean image leaves {100 * unexplained:.1f} % of the marker image "
                "unexplained; it does not look like the same scene, so markers are "
                "found by colour alone",
                stacklevel=2,
            )
            clean = None
    if clean is None:
        evidence = _colour_evidence(lab, mask)
        peak_t, low_t = 30.0, 12.0
    blobs = _blobs(evidence, lab, peak_threshold=peak_t, low_threshold=low_t, mask=mask,
                   max_diameter=max_diameter)
    radius = np.sqrt(blobs.area / np.pi)
    locus = _wool_locus(lab, mask)
    colour, colour_score = _classify(blobs.inner_lab, blobs.rim_redness, locus,
                                     pale_on_locus=clean is not None)
    if clean is not None:
        cx, cy = _coverage_centroids(image, aligned, blobs.inner_lab, blobs.rim_lab,
                                     colour == "pink", blobs.xy[:, 0], blobs.xy[:, 1], radius)
        blobs.xy = np.column_stack([cx, cy])
    if clean is not None:
        mean_novelty = _novelty(blobs.inner_lab, clean_lab, blobs.xy[:, 0], blobs.xy[:, 1])
        # a head's mean colour can mix an over-exposed centre, a specular spot or
        # a red rim into a wool-like colour; its strongest pixels are still new
        novelty = np.maximum(mean_novelty, _novelty(
            blobs.top_lab, clean_lab, blobs.xy[:, 0], blobs.xy[:, 1]))
        # and a pink head's pale centre can be the colour of a wool highlight
        pink = colour == "pink"
        novelty[pink] = np.maximum(novelty[pink], _novelty(
            blobs.rim_lab[pink], clean_lab, blobs.xy[pink, 0], blobs.xy[pink, 1]))
        # a head seen edge-on or half hidden mixes with the wool around it and
        # fails the colour boxes, yet its mean colour is plainly new and off the
        # wool locus: name it by hue alone
        lost = (
            (colour == "wool") & (mean_novelty >= 28) & (blobs.area <= 350)
            & (blobs.inner_lab[:, 0] < 65 * 2.55)
            & (_locus_distance(blobs.inner_lab, locus) >= 5)
        )
        colour[lost] = _hue_sector(blobs.inner_lab[lost])
        colour_score[lost] = 0.5 * (colour[lost] != "wool")
        new = _ramp(novelty, 10, 25)
        # bright reflections on the rig change between shots too; they are white
        # and find white nearby in the clean image, a white head on wool does not
        new[colour == "white"] = _ramp(novelty[colour == "white"], 22, 35)
    else:
        new = np.ones(len(colour))
    strength = _ramp(blobs.peak, peak_t, 2.5 * peak_t)
    wool_around, dark_around = _surround_wool(lab, locus, blobs.xy[:, 0], blobs.xy[:, 1],
                                              radius)
    surround = _ramp(wool_around, 0.6, 0.85)
    elongation = _ramp(blobs.elong, 3.2, 2.2)
    if clean is not None:
        # A coloured head that is new against the clean photo may lean (seen edge-on,
        # as pins do where the handler dragged the wool) and may sit at the fleece's
        # edge beside the bared cloth. Pale heads keep the strict tests: the rig's
        # glints are white, often elongated, and lie beside the cloth too. So do
        # heads cut by the photo's border, whose shape and ring say little.
        h, w = image.shape[:2]
        m = radius + 1.0
        inside = ((blobs.xy[:, 0] >= m) & (blobs.xy[:, 0] <= w - 1 - m)
                  & (blobs.xy[:, 1] >= m) & (blobs.xy[:, 1] <= h - 1 - m))
        looser = ~np.isin(colour, ("wool", "white", "pink")) & inside
        elongation = np.where(looser, _ramp(blobs.elong, 4.5, 3.0), elongation)
        at_edge = np.minimum(_ramp(wool_around + dark_around, 0.6, 0.85),
                             _ramp(wool_around, 0.3, 0.45))
        surround = np.where(looser, np.maximum(surround, at_edge), surround)
    shape = np.minimum(elongation, _ramp(2 * radius, min_diameter - 1.0, min_diameter + 2.0))
    confidence = np.sqrt(colour_score) * (0.35 + 0.65 * strength) * shape * surround * new
    keep = (colour != "wool") & (confidence > 0)
    keep &= _suppress_neighbours(blobs.xy, radius, np.where(keep, confidence, -1.0))
    keep &= confidence >= min_confidence
    order = np.argsort(-confidence[keep], kind="stable")
    idx = np.nonzero(keep)[0][order]
    return Markers(blobs.xy[idx], colour[idx], confidence[idx], radius[idx])
