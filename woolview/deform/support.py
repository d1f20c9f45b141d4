"""How well a fitted map is held by its correspondences, on a coarse grid.

Two things a fit knows about itself, per before pixel, both in [0, 1]:

* **support**: how far the pixel is from the nearest correspondence. Far from every
  correspondence the map is the deformation model's guess: ``exp(-(d / SUPPORT_PX)^2)``;
* **agreement**: how well the correspondences near the pixel agree with the map
  fitted to all of them. The fit residual ``|map(before) - after|`` of each
  correspondence, averaged with a Gaussian of ``RESIDUAL_RADIUS_PX`` around the
  pixel (correspondences that disagree with their neighbours, a fold or a slid flap
  the model could not follow): ``exp(-r / RESIDUAL_PX)``.

and, where the photometric refinement measured it, the **photometric consistency**
of the warped after photo with the before photo (:func:`flow_consistency`). Their
product is the registration's confidence (:mod:`woolview.refine.confidence`), and it
says where the spline blend (:mod:`woolview.deform.spline_blend`) takes over from the
model. They vary over tens of pixels, so they are computed on cells of ``step`` px.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["CELL_PX", "FLOW_EDGE_PX", "FLOW_PX", "LOW_CONFIDENCE", "RESIDUAL_PX",
           "RESIDUAL_RADIUS_PX", "SUPPORT_PX", "FitSupport", "disagreement_cells", "fit_support",
           "flow_consistency", "smooth_mean", "upsample_cells"]

CELL_PX = 4
"""Cell size the terms are computed on by default, px: the spline blend, the registration
confidence and a project's saved flow disagreement all use it, so that the saved cells
give the fit's own values."""
SUPPORT_PX = 40.0
"""Distance to the nearest correspondence at which the support falls to 1/e."""
RESIDUAL_PX = 4.0
"""Local mean fit residual at which the agreement falls to 1/e, px."""
RESIDUAL_RADIUS_PX = 24.0
"""Gaussian radius (sigma) over which residuals and flow disagreement are averaged, px."""
LOW_CONFIDENCE = 0.5
"""Below this the registration is not sure: the overlay draws such skirting-line
stretches apart and the app can flag them."""
FLOW_PX = 1.5
"""Local mean forward-backward flow disagreement at which the consistency falls to 1/e, px."""
FLOW_EDGE_PX = 40.0
"""The flow's disagreement this close to removed wool is not used (see
:mod:`woolview.refine.confidence`; measured at the refinement's default half resolution)."""


@dataclass(frozen=True)
class FitSupport:
    """Support and agreement of a fit on cells of ``step`` px.

    Cell ``(i, j)`` covers the full-resolution pixels ``[j step, (j + 1) step) x
    [i step, (i + 1) step)``; its value belongs to the cell's centre.

    Attributes
    ----------
    step : int
    distance : (hs, ws) float32
        Distance from the cell to the nearest correspondence, px (inf: none).
    confidence : (hs, ws) float32
        Support times agreement, in [0, 1].
    """

    step: int
    distance: np.ndarray
    confidence: np.ndarray


def smooth_mean(values: np.ndarray, weights: np.ndarray, sigma: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """Normalised Gaussian convolution: the local weighted mean of ``values``, and the
    smoothed weights."""
    num = cv2.GaussianBlur((values * weights).astype(np.float32), (0, 0), sigma)
    den = cv2.GaussianBlur(weights.astype(np.float32), (0, 0), sigma)
    return num / np.maximum(den, 1e-6), den


def fit_support(shape: tuple[int, int], before_xy: np.ndarray, residuals: np.ndarray, *,
                step: int = CELL_PX) -> FitSupport:
    """Support and agreement of a fit (see the module docstring).

    Parameters
    ----------
    shape : (H, W)
        Of the full-resolution before photo.
    before_xy : (N, 2) float
        The correspondences the fit used (rows with a weight above 0).
    residuals : (N,) float
        ``|map(before) - after|`` of each; NaN rows (off the map) are left out of the
        agreement.
    step : int
        Cell size, px.

    Returns
    -------
    FitSupport
    """
    h, w = shape
    k = int(step)
    hs, ws = -(-h // k), -(-w // k)
    pts = np.asarray(before_xy, np.float64).reshape(-1, 2)
    res = np.asarray(residuals, np.float64).reshape(-1)
    if len(res) != len(pts):
        raise ValueError(f"{len(pts)} points but {len(res)} residuals")
    if len(pts):
        cells = np.clip(np.floor(pts / k).astype(np.int64), 0, [ws - 1, hs - 1])
        seeds = np.full((hs, ws), 255, np.uint8)
        seeds[cells[:, 1], cells[:, 0]] = 0
        dist = cv2.distanceTransform(seeds, cv2.DIST_L2, 5) * k
    else:
        cells = np.zeros((0, 2), np.int64)
        dist = np.full((hs, ws), np.inf, np.float32)
    conf = np.exp(-((dist / SUPPORT_PX) ** 2))
    ok = np.isfinite(res)
    if ok.any():
        acc_r = np.zeros((hs, ws), np.float32)
        acc_w = np.zeros((hs, ws), np.float32)
        np.add.at(acc_r, (cells[ok, 1], cells[ok, 0]), res[ok])
        np.add.at(acc_w, (cells[ok, 1], cells[ok, 0]), 1.0)
        mean_r, den = smooth_mean(acc_r / np.maximum(acc_w, 1e-6), acc_w, RESIDUAL_RADIUS_PX / k)
        conf = conf * np.where(den > 1e-4, np.exp(-mean_r / RESIDUAL_PX), 1.0)
    return FitSupport(k, dist.astype(np.float32), conf.astype(np.float32))


def upsample_cells(values: np.ndarray, step: int, shape: tuple[int, int]) -> np.ndarray:
    """Values on cells of ``step`` px, interpolated bilinearly to every pixel of ``shape``."""
    hs, ws = values.shape
    full = cv2.resize(np.asarray(values, np.float32), (ws * step, hs * step),
                      interpolation=cv2.INTER_LINEAR)
    return full[:shape[0], :shape[1]]


def disagreement_cells(disagreement: np.ndarray, shape: tuple[int, int], *,
                       step: int = CELL_PX) -> np.ndarray:
    """The flow's disagreement on cells of ``step`` px, as :func:`flow_consistency`
    reads it: the mean of each cell's measured pixels, NaN where under half were.

    Parameters
    ----------
    disagreement : (h, w) float
        In full-resolution px, NaN where not measured, at any resolution.
    shape : (H, W)
        Of the full-resolution before photo.
    step : int

    Returns
    -------
    (ceil(H / step), ceil(W / step)) float32
        ``disagreement`` itself (as float32) when it is already on those cells, so
        that :func:`flow_consistency` of the cells equals that of the raster.
    """
    h, w = shape
    k = int(step)
    hs, ws = -(-h // k), -(-w // k)
    d = np.asarray(disagreement, np.float32)
    if d.ndim != 2:
        raise ValueError(f"the flow disagreement must be a 2-D raster, got shape {d.shape}")
    if d.shape == (hs, ws):
        return d
    finite = np.isfinite(d)
    d = cv2.resize(np.where(finite, d, 0.0).astype(np.float32), (ws, hs),
                   interpolation=cv2.INTER_AREA)
    m = cv2.resize(finite.astype(np.float32), (ws, hs), interpolation=cv2.INTER_AREA)
    return np.where(m > 0.5, d / np.maximum(m, 1e-6), np.nan).astype(np.float32)


def flow_consistency(disagreement: np.ndarray, shape: tuple[int, int], *, step: int = CELL_PX,
                     removed: np.ndarray | None = None) -> np.ndarray:
    """Photometric consistency on cells of ``step`` px: ``exp(-(e / FLOW_PX)^2)`` of the
    local mean forward-backward flow disagreement ``e`` (a Gaussian of
    :data:`RESIDUAL_RADIUS_PX`), 1 where too little was measured.

    Parameters
    ----------
    disagreement : (h, w) float
        In full-resolution px, NaN where not measured, at the full or any reduced
        resolution (:attr:`woolview.refine.FlowRefinement.disagreement`).
    shape : (H, W)
        Of the full-resolution before photo.
    step : int
    removed : bool array, optional
        Removed wool, at full resolution or on the cells: the disagreement within
        :data:`FLOW_EDGE_PX` of it is left out (the after photo has no wool there).
    """
    h, w = shape
    k = int(step)
    hs, ws = -(-h // k), -(-w // k)
    d = disagreement_cells(disagreement, shape, step=k)
    if removed is not None and np.any(removed):
        gone = np.asarray(removed, bool)
        if gone.shape != (hs, ws):
            # a cell with any removed wool counts as removed
            padded = np.pad(gone, ((0, hs * k - h), (0, ws * k - w)))
            gone = padded.reshape(hs, k, ws, k).any(axis=(1, 3))
        near = cv2.distanceTransform((~gone).astype(np.uint8), cv2.DIST_L2, 5) * k
        d = np.where(near < FLOW_EDGE_PX, np.nan, d)
    measured = np.isfinite(d).astype(np.float32)
    mean_e, den = smooth_mean(np.nan_to_num(d, nan=0.0), measured, RESIDUAL_RADIUS_PX / k)
    return np.where(den > 0.2, np.exp(-((mean_e / FLOW_PX) ** 2)), 1.0).astype(np.float32)
