"""Marker error of a registration against marker ground truth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .metrics import error_stats, sample_map

MM_PER_PX = 0.54
"""Pixel size of the rig's camera at the fleece (mm)."""

MOVED_PX = 20.0
"""Markers whose true displacement exceeds this are "moved"."""

FAR_MOVED_PX = 150.0
"""Markers whose true displacement exceeds this moved "far" (wool that slid or turned far:
the long tail of the error)."""

EDGE_BAND_PX = 50.0
"""Markers whose after position lies within this of the after-fleece edge are in the
"edge band", where the wool stretched and the skirting line is decided."""


@dataclass
class MarkerErrors:
    """Per-marker results of one method on one pair.

    Attributes
    ----------
    before_xy, after_xy : (N, 2)
        Ground truth of the markers seen in both images.
    predicted : (N, 2)
        The method's map at ``before_xy`` (NaN where the map is undefined).
    error : (N,) px
    displacement : (N,) px
        True displacement of each marker.
    removed_truth, removed_predicted : (M,) bool
        For every before marker: removed according to the truth / lies in the
        method's removed mask.
    edge_distance : (N,) px or None
        Distance of each after marker to the after-fleece edge (0 outside the
        after fleece); None when no after mask was given.
    confidence : (N,) or None
        The registration's confidence (:mod:`woolview.refine.confidence`) at each
        marker's before position (NaN outside its before fleece); None for methods
        without one (peers, identity).
    """

    before_xy: np.ndarray
    after_xy: np.ndarray
    predicted: np.ndarray
    error: np.ndarray
    displacement: np.ndarray
    removed_truth: np.ndarray
    removed_predicted: np.ndarray
    edge_distance: np.ndarray | None = None
    confidence: np.ndarray | None = None

    @property
    def moved(self) -> np.ndarray:
        return self.displacement > MOVED_PX

    @property
    def far_moved(self) -> np.ndarray:
        """Markers whose true displacement exceeds :data:`FAR_MOVED_PX`."""
        return self.displacement > FAR_MOVED_PX

    @property
    def near_edge(self) -> np.ndarray:
        """Markers within :data:`EDGE_BAND_PX` of the after-fleece edge (none without a mask)."""
        if self.edge_distance is None:
            return np.zeros(len(self.error), bool)
        return self.edge_distance <= EDGE_BAND_PX

    def removed_precision_recall(self) -> tuple[float, float]:
        return precision_recall(self.removed_predicted, self.removed_truth)


def precision_recall(predicted: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Precision and recall of boolean predictions (NaN when undefined)."""
    predicted = np.asarray(predicted, bool)
    truth = np.asarray(truth, bool)
    tp = float((predicted & truth).sum())
    p = tp / predicted.sum() if predicted.any() else float("nan")
    r = tp / truth.sum() if truth.any() else float("nan")
    return p, r


def marker_errors(map_x: np.ndarray, map_y: np.ndarray, removed: np.ndarray, gt, *,
                  after_mask: np.ndarray | None = None,
                  confidence: np.ndarray | None = None,
                  after_edge: np.ndarray | None = None) -> MarkerErrors:
    """Compare a dense map and removed mask with marker correspondences ``gt``.

    ``gt`` is a :class:`woolview.markers.MarkerCorrespondences` (or anything with
    ``before_xy``, ``after_xy`` and ``removed``). With ``after_mask`` (the after
    fleece) each marker also gets its distance to the after-fleece edge, for the
    edge-band figures; with ``confidence`` (the registration's per-pixel map) the
    confidence at its before position (nearest pixel). ``after_edge`` is
    ``edge_distance(after_mask)`` where the caller has it already.
    """
    kept = ~np.asarray(gt.removed, bool)
    b = np.asarray(gt.before_xy, np.float64)[kept]
    a = np.asarray(gt.after_xy, np.float64)[kept]
    pred = sample_map(map_x, map_y, b)
    err = np.linalg.norm(pred - a, axis=1)
    h, w = removed.shape
    xy = np.round(np.asarray(gt.before_xy)).astype(int)
    inside = (xy[:, 0] >= 0) & (xy[:, 0] < w) & (xy[:, 1] >= 0) & (xy[:, 1] < h)
    rem_pred = np.zeros(len(xy), bool)
    rem_pred[inside] = removed[xy[inside, 1], xy[inside, 0]]
    edge = None
    if after_mask is not None or after_edge is not None:
        from ..segment import edge_distance

        dist = edge_distance(after_mask) if after_edge is None else after_edge
        ah, aw = dist.shape
        ax = np.clip(np.round(a[:, 0]).astype(int), 0, aw - 1)
        ay = np.clip(np.round(a[:, 1]).astype(int), 0, ah - 1)
        edge = dist[ay, ax].astype(np.float64)
    conf = None
    if confidence is not None:
        c = np.asarray(confidence, np.float32)
        bx, by = np.round(b[:, 0]).astype(int), np.round(b[:, 1]).astype(int)
        on = (bx >= 0) & (bx < c.shape[1]) & (by >= 0) & (by < c.shape[0])
        conf = np.full(len(b), np.nan)
        conf[on] = c[by[on], bx[on]]
    return MarkerErrors(b, a, pred, err, np.linalg.norm(a - b, axis=1), ~kept, rem_pred, edge,
                        conf)


def confidence_split(errors: list[MarkerErrors], low: float, *, moved_only: bool = True
                     ) -> dict[str, float]:
    """Error of the (moved) markers where the registration's confidence is below ``low``
    against the others: ``low_n``, ``low_median_px``, ``low_mean_px``, ``high_n``,
    ``high_median_px``, ``high_mean_px``. Markers without a confidence (NaN, or methods
    without one) are left out; all NaN / 0 when none has one."""
    sel = [e for e in errors if e.confidence is not None]
    pick = (lambda e: e.moved) if moved_only else (lambda e: np.ones(len(e.error), bool))
    err = np.concatenate([e.error[pick(e)] for e in sel]) if sel else np.empty(0)
    conf = np.concatenate([e.confidence[pick(e)] for e in sel]) if sel else np.empty(0)
    ok = np.isfinite(err) & np.isfinite(conf)
    out: dict[str, float] = {}
    for name, part in (("low", ok & (conf < low)), ("high", ok & (conf >= low))):
        s = error_stats(err[part])
        out[f"{name}_n"] = s["n"]
        out[f"{name}_median_px"] = s["median"]
        out[f"{name}_mean_px"] = s["mean"]
    return out


MISS_PX = 15.0
"""A moved marker whose error exceeds this is a "miss" for :func:`shortfall`."""


def shortfall(errors: list[MarkerErrors], *, miss_px: float = MISS_PX) -> dict[str, float]:
    """How the moved markers' errors lie against their true displacement.

    The error ``map(b) - a`` of each moved marker is split into its part along the
    true displacement ``a - b`` (negative: the map fell short of where the wool went)
    and across it. A registration that follows its correspondences but has none
    where the wool was dragged farthest falls short there.

    Returns
    -------
    dict
        ``n``, ``along_median_px`` and ``across_median_px`` (median of the signed
        along part and of the unsigned across part), ``reach_median`` (median of the
        predicted displacement along the true one over the true length, 1: all the
        way); the same for the misses (error > ``miss_px``) with ``miss_`` in front,
        and ``miss_short_fraction``, the share of misses that fell short by more than
        they went sideways. NaN where no marker qualifies.
    """
    parts = [(e.before_xy[e.moved], e.after_xy[e.moved], e.predicted[e.moved], e.error[e.moved])
             for e in errors]
    if parts:
        b, a, p, err = (np.concatenate([x[i] for x in parts]) for i in range(4))
    else:
        b = a = p = np.empty((0, 2))
        err = np.empty(0)
    ok = np.isfinite(err)
    b, a, p, err = b[ok], a[ok], p[ok], err[ok]
    true = a - b
    length = np.maximum(np.linalg.norm(true, axis=1), 1e-9)
    u = true / length[:, None]
    e = p - a
    along = (e * u).sum(axis=1)
    across = np.abs(e[:, 0] * u[:, 1] - e[:, 1] * u[:, 0])
    reach = ((p - b) * u).sum(axis=1) / length
    nan = float("nan")
    out: dict[str, float] = {}
    for prefix, sel in (("", np.ones(len(err), bool)), ("miss_", err > miss_px)):
        out[f"{prefix}n"] = int(sel.sum())
        out[f"{prefix}along_median_px"] = float(np.median(along[sel])) if sel.any() else nan
        out[f"{prefix}across_median_px"] = float(np.median(across[sel])) if sel.any() else nan
        out[f"{prefix}reach_median"] = float(np.median(reach[sel])) if sel.any() else nan
    miss = err > miss_px
    out["miss_short_fraction"] = (float(np.mean((-along[miss]) > across[miss]))
                                  if miss.any() else nan)
    return out


def summarise(errors: list[MarkerErrors]) -> dict[str, float]:
    """Pooled statistics over the markers of several pairs, px and mm.

    Keys ``n``, ``mean_px``, ``median_px``, ``p90_px`` (and ``_mm``) for all scored
    markers, the same with ``moved_`` (displacement > :data:`MOVED_PX`), ``far_``
    (> :data:`FAR_MOVED_PX`), ``edge_`` and ``edge_moved_`` (after position within
    :data:`EDGE_BAND_PX` of the after-fleece edge) in front."""
    err = np.concatenate([e.error for e in errors]) if errors else np.empty(0)
    moved = np.concatenate([e.error[e.moved] for e in errors]) if errors else np.empty(0)
    far = np.concatenate([e.error[e.far_moved] for e in errors]) if errors else np.empty(0)
    rp = np.concatenate([e.removed_predicted for e in errors]) if errors else np.empty(0, bool)
    rt = np.concatenate([e.removed_truth for e in errors]) if errors else np.empty(0, bool)
    edge_sel = [e for e in errors if e.edge_distance is not None]
    edge = np.concatenate([e.error[e.near_edge] for e in edge_sel]) if edge_sel else np.empty(0)
    edge_moved = (np.concatenate([e.error[e.near_edge & e.moved] for e in edge_sel])
                  if edge_sel else np.empty(0))
    out: dict[str, float] = {}
    for prefix, values in (("", err), ("moved_", moved), ("far_", far), ("edge_", edge),
                           ("edge_moved_", edge_moved)):
        s = error_stats(values)
        out[f"{prefix}n"] = s["n"]
        for k in ("mean", "median", "p90"):
            out[f"{prefix}{k}_px"] = s[k]
            out[f"{prefix}{k}_mm"] = s[k] * MM_PER_PX
    out["undefined"] = int(np.isnan(err).sum())
    out["moved_undefined"] = int(np.isnan(moved).sum())
    out["edge_undefined"] = int(np.isnan(edge).sum())
    p, r = precision_recall(rp, rt)
    out["removed_markers"] = int(rt.sum())
    out["removed_precision"] = p
    out["removed_recall"] = r
    return out
