"""How sure the registration is, per before pixel.

Three things a registration knows about itself make a confidence in [0, 1]:

* **support**: how far the pixel is from the nearest correspondence (with a weight
  above 0). Far from every correspondence the map is the deformation model's
  guess: ``exp(-(d / SUPPORT_PX)^2)``;
* **agreement**: how well the correspondences near the pixel agree with the map
  fitted to all of them. The fit residual ``|map(before) - after|`` of each
  correspondence, averaged with a Gaussian of ``RESIDUAL_RADIUS_PX`` around the
  pixel (correspondences that disagree with their neighbours, a fold or a slid
  flap the model could not follow): ``exp(-r / RESIDUAL_PX)``;
* **photometric consistency** (when the refinement ran): the forward-backward
  disagreement of the optical flow between the before photo and the warped after
  photo, averaged alike: ``exp(-(e / FLOW_PX)^2)``. Removed wool and the fleece's
  edge band have no flow measurement and keep the other two terms, and so does kept
  wool within :data:`FLOW_EDGE_PX` of removed wool: the after photo has no wool
  there, so the flow's patches that straddle the skirting line disagree whatever the
  map (on generated pairs warped by their exact map the disagreement is 5-30 px within
  20 px of removed wool and at the interior's 0.03 px from 40 px on).

The confidence is their product, NaN outside the before fleece. Removed wool has no
correspondence (it is not in the after photo), so it is unsure by construction.

Measured on the 15 shared pairs (dense preset, each fleece's dense classifier trained
without it; the constants above were set by hand, and :data:`FLOW_EDGE_PX` on
generated pairs, none tuned on these pairs), with ``woolview eval
../shared/fleece_dataset -o OUT --methods dense --held-out-models lofo/dense_mlp.npz``
(``summary.md``, "Registration confidence at the moved markers"; per marker in
``markers.csv``): of the 331 moved markers (> 20 px) the 145 where the confidence is
below :data:`LOW_CONFIDENCE` have a median error of 12.9 px (mean 20.4), the other 186
7.3 px (mean 8.4): 1.8 times. Over all 825 markers: 163 below, median 12.7 px, against
662 at 5.6 px. The registration is least sure at the skirting line itself, where the
dense correspondences stop short of the tear: 60-100 % of the line (median 83 % per
pair) is below :data:`LOW_CONFIDENCE` and drawn dashed, against 4-40 % of the kept wool
(median 14 %). The 41 markers within 50 px of the line do have a median error of
12.1 px against 6.1 px for the others (the 30 of them below :data:`LOW_CONFIDENCE`
12.2 px, the 11 above 9.8 px): the dashes are right to warn, but on these photos they
cover most of the line rather than single out its worst stretches.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

from ..core.types import Matches
from ..deform.corrected import model_of
from ..deform.support import (
    CELL_PX,
    FLOW_EDGE_PX,
    FLOW_PX,
    LOW_CONFIDENCE,
    RESIDUAL_PX,
    RESIDUAL_RADIUS_PX,
    SUPPORT_PX,
    fit_support,
    flow_consistency,
    upsample_cells,
)

if TYPE_CHECKING:
    from ..fitting import RegistrationResult
    from .flow import FlowRefinement

__all__ = ["FLOW_EDGE_PX", "FLOW_PX", "LINE_RADIUS_PX", "LOW_CONFIDENCE", "RESIDUAL_PX",
           "RESIDUAL_RADIUS_PX", "SUPPORT_PX", "confidence_map", "confidence_summary",
           "line_confidence", "registration_confidence"]

LINE_RADIUS_PX = 16.0
"""A skirting-line vertex takes the mean confidence of the kept wool this close to it."""



def confidence_map(
    before_mask: np.ndarray,
    map_x: np.ndarray,
    map_y: np.ndarray,
    correspondences: Matches,
    *,
    weights: np.ndarray | None = None,
    disagreement: np.ndarray | None = None,
    removed: np.ndarray | None = None,
    residuals: np.ndarray | None = None,
) -> np.ndarray:
    """Per-pixel confidence of a registration (see the module docstring).

    Parameters
    ----------
    before_mask : (H, W) bool
    map_x, map_y : (H, W) float32
        The registration's before -> after map (NaN outside the before fleece).
    correspondences : Matches
        What the deformation was fitted to.
    weights : (N,), optional
        Each correspondence's effective weight (rows at 0 are left out); default
        the rows' own weights.
    disagreement : (h, w) float32, optional
        Forward-backward flow disagreement in full-resolution px, NaN where not
        measured, at the full or any reduced resolution
        (:attr:`FlowRefinement.disagreement`).
    removed : (H, W) bool, optional
        Removed wool: the disagreement within :data:`FLOW_EDGE_PX` of it is left out.
    residuals : (M,) float, optional
        The fit residual of each correspondence with a weight above 0, in order
        (default: measured on ``map_x``, ``map_y``).

    Returns
    -------
    (H, W) float32
        In [0, 1]; NaN outside the before fleece.
    """
    before_mask = np.asarray(before_mask, bool)
    h, w = before_mask.shape
    k = CELL_PX
    wts = correspondences.weight if weights is None else np.asarray(weights, np.float64)
    use = wts > 0
    pts = correspondences.before_xy[use]
    res = (_residuals(map_x, map_y, pts, correspondences.after_xy[use]) if residuals is None
           else np.asarray(residuals, np.float64))
    conf = fit_support((h, w), pts, res, step=k).confidence

    if disagreement is not None:
        conf = conf * flow_consistency(disagreement, (h, w), step=k, removed=removed)

    full = upsample_cells(conf, k, (h, w))
    return np.where(before_mask, np.clip(full, 0.0, 1.0), np.nan).astype(np.float32)


def _residuals(map_x: np.ndarray, map_y: np.ndarray, before_xy: np.ndarray,
               after_xy: np.ndarray) -> np.ndarray:
    """``|map(before) - after|`` per correspondence (bilinear; NaN off the map)."""
    if len(before_xy) == 0:
        return np.zeros(0)
    n = len(before_xy)
    # remap's maps must stay under SHRT_MAX rows and columns: lay the points out in rows
    cols = min(n, 1024)
    rows = -(-n // cols)
    pts = np.zeros((rows * cols, 2), np.float32)
    pts[:n] = np.asarray(before_xy, np.float32).reshape(-1, 2)
    pts = pts.reshape(rows, cols, 2)
    got = np.column_stack([
        cv2.remap(np.asarray(m, np.float32), pts[..., 0], pts[..., 1], cv2.INTER_LINEAR,
                  borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan).ravel()[:n]
        for m in (map_x, map_y)])
    return np.linalg.norm(got - after_xy, axis=1)


def registration_confidence(result: "RegistrationResult", *,
                            refinement: "FlowRefinement | None" = None) -> np.ndarray:
    """:func:`confidence_map` of a registration result.

    The agreement term measures the fitted model's residuals: under a spline blend
    (:class:`woolview.deform.SplineBlend`) those of the model beneath it, so the
    confidence still says where the model could not follow the correspondences (and
    where the spline took over). Only the correspondences that hold the wool count
    (:func:`woolview.fitting.support_weights`): a simulated one does not make the wool
    beside it sure.

    Parameters
    ----------
    result : RegistrationResult
        Its map, fleece mask and correspondences (with their effective weights).
    refinement : FlowRefinement, optional
        The photometric refinement of the same registration, for the consistency term;
        without it the flow disagreement the result was fitted with
        (``result.disagreement``: a re-solve or re-fit of a refined run keeps it).
    """
    from ..fitting import support_weights

    weights = support_weights(result.correspondences, result.config)
    residuals = None
    model = model_of(result.deformation)
    if model is not result.deformation:
        # the fit's own agreement: a spline blend follows the correspondences by design
        use = weights > 0
        residuals = np.linalg.norm(model.transform(result.correspondences.before_xy[use])
                                   - result.correspondences.after_xy[use], axis=1)
    return confidence_map(
        result.before_mask, result.map_x, result.map_y, result.correspondences,
        weights=weights,
        disagreement=result.disagreement if refinement is None else refinement.disagreement,
        removed=result.removed, residuals=residuals)


def line_confidence(confidence: np.ndarray, lines: list[np.ndarray], *,
                    removed: np.ndarray | None = None, radius: float = LINE_RADIUS_PX
                    ) -> list[np.ndarray]:
    """The confidence at every vertex of each skirting-line polyline.

    The line is where kept wool meets removed wool, and removed wool has no
    correspondence at all (it is not in the after photo), so the confidence right on
    the line says little about where the line is. What places it is the kept wool
    beside it: each vertex gets the mean confidence of the kept wool (not in
    ``removed``) within ``radius`` px; 0 where there is none.

    Parameters
    ----------
    confidence : (H, W) float, NaN outside the before fleece
    lines : list of (K, 2) ``(x, y)`` polylines
    removed : (H, W) bool, optional
    radius : float, px
    """
    h, w = confidence.shape
    if not lines:
        return []
    conf = np.asarray(confidence, np.float32)
    kept = np.isfinite(conf)
    if removed is not None:
        kept &= ~np.asarray(removed, bool)
    r = max(1, int(round(radius)))
    # The disk's sums are taken at the line's pixels alone (a few thousand), not over
    # the whole photo: both planes padded by r, each disk pixel an offset into them.
    width = w + 2 * r
    values = np.zeros((h + 2 * r, width), np.float32)
    values[r:r + h, r:r + w] = np.where(kept, conf, 0.0)
    counts = np.zeros((h + 2 * r, width), np.float32)
    counts[r:r + h, r:r + w] = kept
    dy, dx = np.nonzero(cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    xy = [np.clip(np.rint(np.asarray(line).reshape(-1, 2)).astype(np.int64), 0, [w - 1, h - 1])
          for line in lines]
    at = np.concatenate(xy)
    pixels, which = np.unique(at[:, 1] * width + at[:, 0], return_inverse=True)
    window = pixels[:, None] + (dy * width + dx)
    num = values.ravel()[window].sum(axis=1, dtype=np.float64)
    den = counts.ravel()[window].sum(axis=1, dtype=np.float64)
    local = np.where(den > 0.5, num / np.maximum(den, 1.0), 0.0).astype(np.float32)[which]
    return np.split(local, np.cumsum([len(v) for v in xy])[:-1])


def confidence_summary(confidence: np.ndarray, before_mask: np.ndarray, removed: np.ndarray,
                       lines: list[np.ndarray], low: float = LOW_CONFIDENCE) -> dict:
    """Figures of a confidence map for ``report.json``: the median over the fleece, the
    share of kept wool and of the skirting line (:func:`line_confidence`) below ``low``."""
    before_mask = np.asarray(before_mask, bool)
    removed = np.asarray(removed, bool)
    conf = np.nan_to_num(confidence[before_mask], nan=0.0)
    kept = np.nan_to_num(confidence[before_mask & ~removed], nan=0.0)
    parts = line_confidence(confidence, lines, removed=removed)
    on_line = np.concatenate(parts) if parts else np.zeros(0, np.float32)

    def share(v: np.ndarray) -> float:
        return round(float(np.mean(v < low)), 4) if v.size else 0.0

    return {
        "median": round(float(np.median(conf)), 4) if conf.size else 0.0,
        "low": low,
        "kept_low_fraction": share(kept),
        "skirting_line_low_fraction": share(on_line),
    }
