"""Marker truth moved onto the unmarked photos.

A pair is registered on its unmarked photos (``SS_00.png -> SS_02.png``) and scored
against markers found in two other photos (``SS_00_markers.png``,
``SS_02_markers.png``). Between a photo and its marker twin the wool moves a little:
the table rolls (a shift of the whole fleece, up to 11 px on the shared dataset) and
pushing the pins in shifts the wool around them. A perfect registration of the
unmarked photos is then wrong by the difference of the two shifts.

:func:`unmarked_truth` moves every marker onto its unmarked photo by the optical flow
of the wool around it: a DIS flow from the marker photo to the unmarked photo, its
median over a ring around the marker (the pin itself is missing from the unmarked
photo, so the flow on it means nothing), kept only where the flow is consistent
forwards and backwards. The result is a second, cleaner truth for the same markers;
the markers' photos stay the ground truth of the evaluation protocol.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

import cv2
import numpy as np

from .match import MarkerCorrespondences

__all__ = ["MarkerShift", "marker_shift", "unmarked_truth"]

FLOW_SCALE = 2
"""The flow is computed at 1/2 resolution (the shifts are a few px, the wool's texture
is fine)."""
RING_PX = (12.0, 32.0)
"""Inner and outer radius (full-resolution px) of the ring of wool around a marker
whose flow moves it."""
CONSISTENT_PX = 1.0
"""A ring pixel counts where the forward and backward flows agree to this (px)."""
MIN_CONSISTENT = 0.25
"""A marker is moved only when at least this share of its ring is consistent."""


@dataclass(frozen=True)
class MarkerShift:
    """Where markers' wool lies in the unmarked photo.

    Attributes
    ----------
    shift : (N, 2) float64
        Unmarked position minus marker-photo position, px (NaN where unreliable).
    reliable : (N,) bool
        Enough of the ring had a consistent flow.
    """

    shift: np.ndarray
    reliable: np.ndarray


def _grey_small(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    grey = image if image.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(image),
                                                       cv2.COLOR_RGB2GRAY)
    return cv2.resize(grey, size, interpolation=cv2.INTER_AREA)


def _flow(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    return dis.calc(a, b, None)


def marker_shift(marked: np.ndarray, clean: np.ndarray, xy: np.ndarray) -> MarkerShift:
    """The shift of the wool at each marker from its marker photo to the unmarked one.

    Parameters
    ----------
    marked, clean : (H, W[, 3]) uint8
        The photo with markers and the same scene without them.
    xy : (N, 2)
        Marker positions in ``marked`` (NaN rows give NaN).

    Returns
    -------
    MarkerShift

    Raises
    ------
    ValueError
        The two photos differ in size.
    """
    if marked.shape[:2] != clean.shape[:2]:
        raise ValueError(f"the marker photo is {marked.shape[1]} x {marked.shape[0]} px and "
                         f"the unmarked photo {clean.shape[1]} x {clean.shape[0]} px")
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    h, w = marked.shape[:2]
    s = FLOW_SCALE
    size = (max(w // s, 8), max(h // s, 8))
    g_marked, g_clean = _grey_small(marked, size), _grey_small(clean, size)
    fwd = _flow(g_marked, g_clean)
    bwd = _flow(g_clean, g_marked)
    # forward-backward disagreement, at the small scale: fwd(p) + bwd(p + fwd(p))
    gx, gy = np.meshgrid(np.arange(size[0], dtype=np.float32),
                         np.arange(size[1], dtype=np.float32))
    back = cv2.remap(bwd, gx + fwd[..., 0], gy + fwd[..., 1], cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)
    fb = np.hypot(*(fwd + back).transpose(2, 0, 1)) * s

    inner, outer = (r / s for r in RING_PX)
    r = int(np.ceil(outer))
    oy, ox = np.mgrid[-r:r + 1, -r:r + 1]
    dist = np.hypot(ox, oy)
    ring = (dist >= inner) & (dist <= outer)
    ox, oy = ox[ring], oy[ring]

    n = len(xy)
    shift = np.full((n, 2), np.nan)
    reliable = np.zeros(n, bool)
    finite = np.isfinite(xy).all(axis=1)
    if not finite.any():
        return MarkerShift(shift, reliable)
    c = xy[finite] / s
    px = np.rint(c[:, :1] + ox[None, :]).astype(int)
    py = np.rint(c[:, 1:] + oy[None, :]).astype(int)
    inside = (px >= 0) & (px < size[0]) & (py >= 0) & (py < size[1])
    px, py = np.clip(px, 0, size[0] - 1), np.clip(py, 0, size[1] - 1)
    good = inside & (fb[py, px] <= CONSISTENT_PX)
    flow = fwd[py, px].astype(np.float64) * s  # (M, K, 2)
    flow[~good] = np.nan
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rings: dropped below
        med = np.nanmedian(flow, axis=1)
    ok = good.mean(axis=1) >= MIN_CONSISTENT
    idx = np.flatnonzero(finite)
    shift[idx[ok]] = med[ok]
    reliable[idx[ok]] = True
    return MarkerShift(shift, reliable)


def unmarked_truth(truth: MarkerCorrespondences, marked: tuple[np.ndarray, np.ndarray],
                   clean: tuple[np.ndarray, np.ndarray]) -> tuple[MarkerCorrespondences,
                                                                   np.ndarray]:
    """The pair's marker truth with every marker moved onto the unmarked photos.

    Parameters
    ----------
    truth : MarkerCorrespondences
        Found in the marker photos (:func:`~woolview.markers.load_marker_truth`).
    marked : (before_markers, after_markers) arrays
    clean : (before, after) arrays
        The unmarked photos the registration runs on, each the size of its twin.

    Returns
    -------
    (MarkerCorrespondences, kept)
        The moved truth, holding only the markers whose shifts are reliable (for a
        removed marker, the before shift alone), and ``kept`` (N,) bool: which rows
        of ``truth`` it holds.
    """
    before = marker_shift(marked[0], clean[0], truth.before_xy)
    removed = np.asarray(truth.removed, bool)
    after_xy = np.asarray(truth.after_xy, np.float64)
    after = marker_shift(marked[1], clean[1], np.where(removed[:, None], np.nan, after_xy))
    kept = before.reliable & (removed | after.reliable)
    moved_after = np.where(removed[:, None], np.nan, after_xy + np.nan_to_num(after.shift))
    index = np.flatnonzero(kept)
    out = replace(
        truth,
        before_xy=(truth.before_xy + before.shift)[index],
        after_xy=moved_after[index],
        colour=truth.colour[index],
        removed=removed[index],
        before_index=truth.before_index[index],
        after_index=truth.after_index[index],
    )
    return out, kept
