"""Error measures against ground truth (markers, true maps, masks, lines)."""

from __future__ import annotations

import numpy as np
from scipy import ndimage


def sample_map(map_x: np.ndarray, map_y: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear lookup of a dense before->after map at before points ``(N, 2)``.

    Near the fleece border, where some of a point's four neighbours lie outside
    the map (NaN), the finite ones are re-weighted; a point is scored when they
    carry at least half of its bilinear weight (it lies on the fleece side of
    the border) and is NaN otherwise (outside the before fleece: unscored,
    counted as ``undefined`` by :func:`woolview.eval.summarise`).
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    coords = np.vstack([xy[:, 1], xy[:, 0]])
    out = np.empty_like(xy)
    valid = np.isfinite(map_x) & np.isfinite(map_y)
    w = ndimage.map_coordinates(valid.astype(np.float64), coords, order=1, mode="nearest")
    for k, m in enumerate((map_x, map_y)):
        filled = np.where(valid, m, 0.0)
        v = ndimage.map_coordinates(filled, coords, order=1, mode="nearest")
        out[:, k] = np.where(w >= 0.5, v / np.maximum(w, 1e-12), np.nan)
    return out


def point_error(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Euclidean distance per row (NaN where either is NaN)."""
    return np.linalg.norm(np.asarray(predicted) - np.asarray(truth), axis=1)


def error_stats(err: np.ndarray) -> dict[str, float]:
    """mean / median / p90 / max / count of the finite values."""
    e = np.asarray(err, dtype=np.float64)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {"n": 0, "mean": float("nan"), "median": float("nan"), "p90": float("nan"),
                "max": float("nan")}
    return {
        "n": int(e.size),
        "mean": float(e.mean()),
        "median": float(np.median(e)),
        "p90": float(np.percentile(e, 90)),
        "max": float(e.max()),
    }


def map_error(map_x: np.ndarray, map_y: np.ndarray, true_x: np.ndarray, true_y: np.ndarray,
              region: np.ndarray | None = None) -> np.ndarray:
    """Per-pixel end-point error of a dense map against the true map, over ``region``."""
    sel = np.isfinite(true_x) & np.isfinite(map_x)
    if region is not None:
        sel &= np.asarray(region, dtype=bool)
    return np.hypot(map_x[sel] - true_x[sel], map_y[sel] - true_y[sel])


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1 when both are empty)."""
    a = np.asarray(a, dtype=bool)
    b = np.asarray(b, dtype=bool)
    union = np.logical_or(a, b).sum()
    if union == 0:
        return 1.0
    return float(np.logical_and(a, b).sum() / union)
