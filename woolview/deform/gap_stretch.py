"""Wool near the tear that no correspondence holds stretches on instead of moving rigidly.

Beside the tear the correspondences stop short of the removed wool, and a fitted map
carries the last ones' motion on rigidly (or, with the spline blend, their trend) into
the gap. But the wool there was dragged along by the piece pulled off it: on the rig's
pairs the map falls short of the markers in that gap, by more the further a marker lies
from the last correspondence (``benchmarks/errors_by_edge.py``, "Where the moved markers'
errors point" in docs/accuracy.md), and on generated pairs the wool at the skirting line
stretched by a third. So within :attr:`~woolview.core.config.DeformConfig.tear_gap_band_px`
of the removed wool, a before point ``x`` more than ``support_px`` from its nearest
correspondence ``p`` is carried ``stretch`` times as far from where ``p`` went::

    g'(x) = g(x) + (stretch - 1) * (d - support_px) / d * (g(x) - g(p)),   d = |x - p|

with ``g`` the fitted map. The factor fades out smoothly over :data:`RAMP_PX` past the
band, and the added displacement is smoothed (a Gaussian of :data:`SMOOTH_PX`, weighted
to the fleece) so that the map has no seams where the nearest correspondence changes.
Kept wool is stretched no further than the after fleece's edge: where the stretched
place of a node the map keeps lies off the after fleece (or within :data:`EDGE_MARGIN_PX`
of its edge), the node goes the largest part of its way (in sixteenths) that stays on
it, so the wool bunches at the edge instead of being counted as removed, and the wool
up to ``spread_px`` inwards of it gives up as much of its stretch, so that it does not pile
up there (many before pixels on one after pixel: streaks in the warped after photo); the
wool the map removes stays where the map put it. The removed wool and the skirting line are
then the map's own (on generated pairs, whose removed wool the map already finds, an
unbounded stretch took the skirting line 1 px into the kept wool). The correction is
evaluated on nodes :data:`NODE_PX` apart and interpolated bilinearly, the same for
:meth:`GapStretch.transform` and :meth:`GapStretch.dense_map`.

With a sparse preset's few matches nearly every place is a gap and this overshoots;
it suits the dense correspondences of ``dense`` (docs/accuracy.md, "Wool in the tear's
gap stretches").
"""

from __future__ import annotations

import cv2
import numpy as np

from .base import Deformation
from .corrected import CorrectedDeformation

__all__ = ["EDGE_MARGIN_PX", "LADDER", "NODE_PX", "RAMP_PX", "SMOOTH_PX", "GapStretch",
           "stretch_gaps"]

NODE_PX = 4
"""Spacing of the nodes the added displacement is evaluated on, px."""
SMOOTH_PX = 8.0
"""Standard deviation of the Gaussian that smooths the added displacement, px."""
RAMP_PX = 50.0
"""Past the band the stretch fades out (a smoothstep) over this many px."""
LADDER = 16
"""A kept node that the stretch would take off the after fleece goes the largest of
``1/LADDER, 2/LADDER, ...`` of its way whose every step stays on it."""
EDGE_MARGIN_PX = 3
"""... and at least this far inside the after fleece's edge."""


class GapStretch(CorrectedDeformation):
    """A deformation whose map stretches on into the gaps beside the tear.

    Built by :func:`stretch_gaps`.

    Attributes
    ----------
    model : Deformation
        The deformation underneath (its own model, e.g. an ARAP fit, is
        :func:`~woolview.deform.model_of`'s).
    correction : (2, ny, nx) float32
        The added displacement at nodes :attr:`node_px` apart, x then y; node ``(i, j)``
        lies at before pixel ``(node_px * j, node_px * i)``.
    node_px : int
    notes : dict
        ``stretch``, ``stretched_fraction`` (of the before fleece moved by more than
        0.5 px), ``max_px`` (the largest added displacement), ``held_at_edge`` (the
        share of the stretched kept wool held back at the after fleece's edge), and
        ``skipped`` (why there is no correction) when none was made.
    """

    layer = "gap"

    def dense_map(self, shape, mask=None, *, scale: int = 1, step: int = 4):
        map_x, map_y = self.model.dense_map(shape, mask, scale=scale, step=step)
        if not self.correction.any():
            return map_x, map_y
        h, w = map_x.shape
        k = int(scale)
        _, ny, nx = self.correction.shape
        # bilinear between nodes, separable: gather two node rows per pixel row, then
        # two node columns per pixel column (the weights of _correction_at)
        y0, fy = self._weights(np.arange(h) * (k / self.node_px), ny)
        x0, fx = self._weights(np.arange(w) * (k / self.node_px), nx)
        for out, c in zip((map_x, map_y), self.correction.astype(np.float64)):
            rows = c[y0] * (1 - fy)[:, None] + c[y0 + 1] * fy[:, None]
            out += (rows[:, x0] * (1 - fx) + rows[:, x0 + 1] * fx).astype(np.float32)
        return map_x, map_y


def _on(mask: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Whether after-image points ``(x, y)`` (NaN: nowhere) lie on ``mask``."""
    h, w = mask.shape
    ok = np.isfinite(x) & np.isfinite(y)
    xi = np.rint(np.where(ok, x, -1.0)).astype(np.int64)
    yi = np.rint(np.where(ok, y, -1.0)).astype(np.int64)
    ok &= (xi >= 0) & (yi >= 0) & (xi < w) & (yi < h)
    out = np.zeros(x.shape, bool)
    out[ok] = mask[yi[ok], xi[ok]]
    return out


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def stretch_gaps(
    deformation: Deformation,
    before_xy: np.ndarray,
    map_x: np.ndarray,
    map_y: np.ndarray,
    removed: np.ndarray,
    after_mask: np.ndarray,
    *,
    stretch: float,
    support_px: float,
    band_px: float,
    spread_px: float = 0.0,
    scale: int = NODE_PX,
    smooth_px: float = SMOOTH_PX,
    ramp_px: float = RAMP_PX,
) -> GapStretch:
    """:class:`GapStretch` of a deformation, from its map on every ``scale``-th pixel.

    Parameters
    ----------
    deformation : Deformation
    before_xy : (N, 2) float
        The correspondences it was fitted to (those with a weight above 0).
    map_x, map_y : (h, w) float
        ``deformation``'s map on every ``scale``-th before pixel (pixel ``(i, j)`` is
        before pixel ``(scale * i, scale * j)``), NaN outside the before fleece.
    removed : (h, w) bool
        The removed wool of that map.
    after_mask : (H, W) bool
        The after fleece, full resolution: kept wool is stretched no further than it.
    stretch : float
        1 leaves the map as it is.
    support_px, band_px
        A point this close to a correspondence is held by it; the stretch applies
        this close to the removed wool (then fades out over ``ramp_px``).
    spread_px : float
        The wool within this distance inwards of a node held at the after fleece's edge
        gives up as much of its stretch (a minimum filter, then a Gaussian of half the
        radius), so that held wool does not pile up at the edge; 0: only the held nodes.
    scale : int
        The spacing of ``map_x``'s pixels, px; the nodes of the correction.
    smooth_px, ramp_px
        See :data:`SMOOTH_PX` and :data:`RAMP_PX`.

    Returns
    -------
    GapStretch
        With no correction (``notes["skipped"]`` says why) when ``stretch`` is 1, no
        wool is removed or there is no correspondence.
    """
    map_x = np.asarray(map_x, np.float64)
    map_y = np.asarray(map_y, np.float64)
    h, w = map_x.shape
    k = int(scale)
    correction = np.zeros((2, h + 1, w + 1), np.float32)
    notes: dict = {"stretch": float(stretch)}
    p = np.asarray(before_xy, np.float64).reshape(-1, 2)
    removed = np.asarray(removed, bool)
    fleece = np.isfinite(map_x) & np.isfinite(map_y)
    skip = ("the stretch is 1" if stretch == 1.0 else "no wool is removed" if not removed.any()
            else "there is no correspondence" if len(p) == 0 else None)
    if skip is not None:
        return GapStretch(deformation, correction, k, {**notes, "skipped": skip})
    # the nearest correspondence of every node: the nearest seeded node, then its seed
    seed = np.full((h, w), -1, np.int64)
    cell = np.clip(np.rint(p[:, ::-1] / k).astype(np.int64), 0, [h - 1, w - 1])
    seed[cell[:, 0], cell[:, 1]] = np.arange(len(p))
    from scipy import ndimage as ndi

    _, (ni, nj) = ndi.distance_transform_edt(seed < 0, return_indices=True)
    nearest = seed[ni, nj]
    gy, gx = np.mgrid[0:h, 0:w] * float(k)
    d = np.hypot(gx - p[nearest, 0], gy - p[nearest, 1])
    went = deformation.transform(p)
    away = cv2.distanceTransform((~removed).astype(np.uint8), cv2.DIST_L2, 5) * k
    band = 1.0 - _smoothstep((away - band_px) / ramp_px)
    f = np.where(d > support_px, band * (stretch - 1.0) * (d - support_px) / np.maximum(d, 1e-9),
                 0.0)
    ex = f * (map_x - went[nearest, 0])
    ey = f * (map_y - went[nearest, 1])
    ok = fleece & (f > 0) & np.isfinite(ex) & np.isfinite(ey)  # a correspondence mapped nowhere
    weight = fleece.astype(np.float64)
    ex, ey = np.where(ok, ex, 0.0), np.where(ok, ey, 0.0)
    sigma = smooth_px / k
    total = cv2.GaussianBlur(weight, (0, 0), sigma)
    reach = total > 1e-3
    ex, ey = (np.where(reach, cv2.GaussianBlur(e, (0, 0), sigma) / np.where(reach, total, 1.0),
                       0.0) for e in (ex, ey))
    kept = fleece & ~removed
    # pressed right up to the edge, the pixels between two nodes would slip off it
    room = cv2.erode(np.asarray(after_mask, np.uint8), cv2.getStructuringElement(
        cv2.MORPH_ELLIPSE, (2 * EDGE_MARGIN_PX + 1, 2 * EDGE_MARGIN_PX + 1))).astype(bool)
    leaves = kept & ~_on(room, map_x + ex, map_y + ey)
    part = np.ones((h, w))
    if leaves.any():
        gx0, gy0, dx, dy = map_x[leaves], map_y[leaves], ex[leaves], ey[leaves]
        stays = np.ones(len(gx0), bool)
        best = np.zeros(len(gx0))
        for t in np.arange(1, LADDER + 1) / LADDER:
            stays &= _on(room, gx0 + t * dx, gy0 + t * dy)
            best[stays] = t
        part[leaves] = best
        # the wool inwards of a held node gives up as much of its stretch, so that the
        # held wool does not pile up at the edge (streaks in the warped after photo)
        if spread_px > 0:
            r = max(1, int(round(spread_px / k)))
            lo = cv2.erode(part.astype(np.float32), cv2.getStructuringElement(
                cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
            lo = cv2.GaussianBlur(lo.astype(np.float64), (0, 0), r / 2)
            part = np.minimum(part, lo)
    # the removed wool keeps its place: a pixel between a held node and a removed one
    # then moves part of the held node's way, not part of the removed node's flight
    part[removed] = 0.0
    correction[0, :h, :w] = ex * part
    correction[1, :h, :w] = ey * part
    correction[:, h, :w] = correction[:, h - 1, :w]
    correction[:, :, w] = correction[:, :, w - 1]
    size = np.hypot(correction[0, :h, :w], correction[1, :h, :w])[fleece]
    notes["stretched_fraction"] = round(float(np.mean(size > 0.5)) if size.size else 0.0, 4)
    notes["max_px"] = round(float(size.max()) if size.size else 0.0, 2)
    moved = kept & (np.hypot(ex, ey) > 0.5)
    notes["held_at_edge"] = round(float(np.mean(leaves[moved])) if moved.any() else 0.0, 4)
    return GapStretch(deformation, correction, k, notes)
