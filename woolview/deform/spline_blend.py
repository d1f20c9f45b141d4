"""Where a fit is unsure, the map follows a local thin-plate spline through the
correspondences instead of the deformation model.

An as-rigid-as-possible map continues the wool's motion rigidly into places its
correspondences do not hold: the gaps between matches near the tear, and stretches
where the matches disagree with the fitted cells (wool that stretched, bunched or
slid further than its neighbours). There the correspondences' own trend says more:
a thin-plate spline through the nearest :data:`NEIGHBOURS` of them (one per
:data:`THIN_PX` cell; :func:`~woolview.deform.local_tps.local_thin_plate_spline`)
carries their stretch on instead of stopping it.

The blend weight is ``1 - c / LOW`` for a fit confidence ``c`` below ``LOW``
(:data:`~woolview.deform.support.LOW_CONFIDENCE`: support times agreement, times the
photometric consistency where the refinement measured it, :mod:`woolview.deform.support`),
0 above, and it falls linearly from 1 to 0 between :data:`REACH_PX` and twice that
distance from the nearest correspondence, so that far from every match (deep in
removed wool) the map is the model's again rather than a spline's extrapolation.
The blended map is ``model + weight * (spline - model)``; the correction is
evaluated on nodes :data:`NODE_PX` apart and interpolated bilinearly, the same for
:meth:`SplineBlend.transform` and :meth:`SplineBlend.dense_map`.

Measured on the 15 shared pairs (``woolview eval`` with each fleece's dense classifier
trained without it; docs/accuracy.md gives the command): ``dense`` moved-marker p90 23.9 ->
21.7 px as found and 21.8 -> 18.2 px on the unmarked photos, the median unchanged
(9.1, 5.1 -> 5.2 px); ``sparse`` (its filter then judging matches by 8 neighbours)
49.9 -> 48.8 and 47.7 -> 43.4 px; generated pairs unchanged.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from .base import Deformation
from .corrected import CorrectedDeformation
from .local_tps import local_thin_plate_spline
from .support import CELL_PX, LOW_CONFIDENCE, fit_support, flow_consistency

__all__ = ["NEIGHBOURS", "NODE_PX", "REACH_PX", "THIN_PX", "SplineBlend", "blend_spline"]

NEIGHBOURS = 32
"""Correspondences each spline evaluation is fitted to."""
THIN_PX = 8.0
"""One correspondence per cell of this size goes into the spline (the first of the
cell's, in the correspondences' order: sparse matches before dense ones)."""
REACH_PX = 64.0
"""Up to this distance from the nearest correspondence the blend weight is whole; at
twice it, 0."""
NODE_PX = 16
"""Spacing of the nodes the correction is evaluated on, px."""


class SplineBlend(CorrectedDeformation):
    """A deformation model whose map follows a local spline where the fit is unsure.

    Built by :func:`blend_spline`. ``model`` is the fitted deformation (an ARAP one
    keeps its solver for warm starts: :func:`~woolview.deform.model_of`).

    Attributes
    ----------
    model : Deformation
    correction : (2, ny, nx) float32
        ``weight * (spline - model)`` at nodes :attr:`node_px` apart, x then y.
    node_px : int
    notes : dict
        ``nodes`` where the spline was evaluated, ``blended_fraction`` of the fleece
        with a weight above 0 (before any flat nodes are left out), ``flat_nodes`` left
        to the model because their nearest correspondences lie nearly on one line (less
        than ``THIN_PX / 2`` across it), and ``skipped`` (why there is no correction)
        when none was made.
    """

    layer = "spline"

    def dense_map(self, shape, mask=None, *, scale: int = 1, step: int = 4):
        map_x, map_y = self.model.dense_map(shape, mask, scale=scale, step=step)
        if not self.correction.any():
            return map_x, map_y
        h, w = map_x.shape
        k = int(scale)
        # bilinear between nodes is separable: rows, then columns, as two matrix products
        _, ny, nx = self.correction.shape
        ry = _interpolation_matrix(np.arange(h) * (k / self.node_px), ny)
        rx = _interpolation_matrix(np.arange(w) * (k / self.node_px), nx)

        def add(out: np.ndarray, c: np.ndarray) -> None:
            out += (ry @ c @ rx.T).astype(np.float32)

        with ThreadPoolExecutor(max_workers=2) as pool:  # NumPy lets go of the GIL
            for f in [pool.submit(add, out, c) for out, c in
                      zip((map_x, map_y), self.correction.astype(np.float64))]:
                f.result()
        return map_x, map_y


def _interpolation_matrix(g: np.ndarray, n: int) -> np.ndarray:
    """``(len(g), n)`` weights of linear interpolation at node coordinates ``g`` (as
    :meth:`SplineBlend._correction_at` weighs them)."""
    i0 = np.clip(np.floor(g).astype(np.int64), 0, n - 2)
    f = np.clip(g - i0, 0.0, 1.0)
    m = np.zeros((len(g), n))
    rows = np.arange(len(g))
    m[rows, i0] = 1.0 - f
    m[rows, i0 + 1] += f
    return m


def blend_spline(model: Deformation, before_xy: np.ndarray, after_xy: np.ndarray,
                 before_mask: np.ndarray, *, disagreement: np.ndarray | None = None,
                 removed: np.ndarray | None = None, neighbours: int = NEIGHBOURS,
                 low: float = LOW_CONFIDENCE, reach_px: float = REACH_PX,
                 thin_px: float = THIN_PX, node_px: int = NODE_PX) -> SplineBlend:
    """:class:`SplineBlend` of a fitted model and the correspondences it was fitted to.

    Parameters
    ----------
    model : Deformation
        Fitted to ``before_xy -> after_xy``.
    before_xy, after_xy : (N, 2) float
        The correspondences with a weight above 0, in the order the fit had them.
    before_mask : (H, W) bool
        The before fleece: the correction is evaluated at nodes within ``node_px`` of it.
    disagreement : float array, optional
        The photometric refinement's forward-backward flow disagreement: with it the
        fit confidence also has the photometric term
        (:func:`~woolview.deform.support.flow_consistency`).
    removed : bool array, optional
        The model's removed wool (full resolution or on the support cells), for that term.
    neighbours, low, reach_px, thin_px, node_px
        See the module constants.

    Returns
    -------
    SplineBlend
        With no correction (``notes["skipped"]`` says why) when fewer than
        ``neighbours`` cells hold a correspondence, when the fit is sure everywhere, or
        when the correspondences nearest some unsure place lie on one line.
    """
    mask = np.asarray(before_mask, bool)
    h, w = mask.shape
    p = np.asarray(before_xy, np.float64).reshape(-1, 2)
    q = np.asarray(after_xy, np.float64).reshape(-1, 2)
    ny, nx = -(-h // node_px) + 1, -(-w // node_px) + 1
    correction = np.zeros((2, ny, nx), np.float32)
    residuals = np.linalg.norm(model.transform(p) - q, axis=1) if len(p) else np.zeros(0)
    support = fit_support((h, w), p, residuals, step=CELL_PX)
    confidence = support.confidence
    if disagreement is not None:
        confidence = confidence * flow_consistency(disagreement, (h, w), step=CELL_PX,
                                                   removed=removed)
    weight = (np.clip(1.0 - confidence / low, 0.0, 1.0)
              * np.clip(2.0 - support.distance / reach_px, 0.0, 1.0))
    _, first = np.unique(np.floor(p / thin_px).astype(np.int64), axis=0, return_index=True)
    first = np.sort(first)
    if len(first) < neighbours:
        return SplineBlend(model, correction, node_px, {
            "nodes": 0, "blended_fraction": 0.0,
            "skipped": f"{len(first)} correspondence cells, fewer than the spline's "
                       f"{neighbours} neighbours"})
    gy, gx = np.mgrid[0:ny, 0:nx]
    nodes = np.column_stack([gx.ravel(), gy.ravel()]).astype(np.float64) * node_px
    s = support.step
    ci = np.clip((nodes // s).astype(np.int64), 0, [weight.shape[1] - 1, weight.shape[0] - 1])
    node_w = weight[ci[:, 1], ci[:, 0]]
    near_fleece = _near(mask, nodes, node_px)
    use = (node_w > 0) & near_fleece
    on_fleece = np.zeros(weight.shape, bool)
    centres = mask[s // 2::s, s // 2::s]
    on_fleece[:centres.shape[0], :centres.shape[1]] = centres
    fleece_w = weight[on_fleece]
    notes = {"nodes": int(use.sum()),
             "blended_fraction": round(float(np.mean(fleece_w > 0)) if fleece_w.size else 0.0, 4)}
    if not use.any():
        return SplineBlend(model, correction, node_px, {**notes, "skipped": "the fit is sure "
                                                        "everywhere"})
    flat_sets = _flat_neighbourhoods(p[first], nodes[use], neighbours, thin_px / 2)
    if flat_sets.any():
        keep = np.flatnonzero(use)
        use[keep[flat_sets]] = False
        notes["flat_nodes"] = int(flat_sets.sum())
        notes["nodes"] = int(use.sum())
        if not use.any():
            return SplineBlend(model, correction, node_px, notes)
    at = nodes[use]
    try:
        moved = at + local_thin_plate_spline(p[first], q[first] - p[first], at, neighbours)
    except np.linalg.LinAlgError:
        # some node's nearest correspondences lie on one line: no plane fits them
        return SplineBlend(model, correction, node_px, {
            **notes, "nodes": 0, "skipped": "the correspondences near some unsure place lie "
                                            "on one line, so no spline fits them"})
    delta = (moved - model.transform(at)) * node_w[use, None]
    flat = correction.reshape(2, -1)
    flat[:, use] = delta.T
    return SplineBlend(model, correction, node_px, notes)


def _flat_neighbourhoods(points: np.ndarray, nodes: np.ndarray, k: int,
                         min_spread: float) -> np.ndarray:
    """Whether the ``k`` points nearest each node spread less than ``min_spread`` px (a
    standard deviation) across their main direction: nearly on one line, where a
    spline's plane is ill-determined and its values run away."""
    from scipy.spatial import cKDTree

    if len(nodes) == 0:
        return np.zeros(0, bool)
    _, idx = cKDTree(points).query(nodes, k=min(k, len(points)))
    near = points[idx.reshape(len(nodes), -1)]
    d = near - near.mean(axis=1, keepdims=True)
    sxx, syy = (d[..., 0] ** 2).mean(axis=1), (d[..., 1] ** 2).mean(axis=1)
    sxy = (d[..., 0] * d[..., 1]).mean(axis=1)
    smallest = 0.5 * (sxx + syy) - np.sqrt(0.25 * (sxx - syy) ** 2 + sxy ** 2)
    return np.sqrt(np.maximum(smallest, 0.0)) < min_spread


def _near(mask: np.ndarray, nodes: np.ndarray, radius: int) -> np.ndarray:
    """Whether each node lies within ``radius`` px (a square) of the mask."""
    r = int(radius)
    grown = cv2.dilate(mask.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8))
    h, w = mask.shape
    xi = np.clip(nodes[:, 0].astype(np.int64), 0, w - 1)
    yi = np.clip(nodes[:, 1].astype(np.int64), 0, h - 1)
    return grown[yi, xi] > 0
