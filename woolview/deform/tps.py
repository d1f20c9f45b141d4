"""Thin-plate spline deformation (smoothing spline over the matches)."""

from __future__ import annotations

import numpy as np
from scipy.interpolate import RBFInterpolator

from ..core.errors import TooFewMatchesError
from .base import Deformation


class TPSDeformation(Deformation):
    """A thin-plate spline of the displacement field."""

    name = "tps"

    def __init__(self, interpolator: RBFInterpolator, controls: np.ndarray) -> None:
        self.interpolator = interpolator
        self.controls = controls

    def transform(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        out = np.empty_like(xy)
        for start in range(0, len(xy), 200_000):
            sl = slice(start, start + 200_000)
            out[sl] = xy[sl] + self.interpolator(xy[sl])
        return out

    def dense_map(self, shape, mask=None, *, scale: int = 1, step: int = 8):
        return super().dense_map(shape, mask, scale=scale, step=max(step, scale))


def _thin_out(xy: np.ndarray, max_points: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of at most ``max_points`` points spread evenly (one per grid bin)."""
    if len(xy) <= max_points:
        return np.arange(len(xy))
    span = np.ptp(xy, axis=0).max() + 1.0
    bins = int(np.sqrt(max_points))
    while True:
        cell = span / bins
        key = np.floor((xy - xy.min(axis=0)) / cell).astype(np.int64)
        order = rng.permutation(len(xy))
        _, first = np.unique(key[order, 0] * 100_003 + key[order, 1], return_index=True)
        if len(first) <= max_points or bins < 2:
            return np.sort(order[first])[:max_points]
        bins = int(bins * 0.9)


def fit_tps(
    before_xy: np.ndarray,
    after_xy: np.ndarray,
    *,
    smoothing: float = 10.0,
    weights: np.ndarray | None = None,
    max_controls: int = 2000,
    seed: int = 0,
) -> TPSDeformation:
    """Fit a smoothing thin-plate spline to the match displacements.

    Parameters
    ----------
    smoothing : float
        Regularisation (0 interpolates the matches exactly).
    weights : (N,), optional
        Positive per-match weights: a match of weight ``w`` is smoothed with
        ``smoothing / w`` (default 1 for all).
    max_controls : int
        The dense solve is cubic in the number of controls; larger match sets
        are thinned to an even spatial spread of this many.
    """
    src = np.asarray(before_xy, dtype=np.float64).reshape(-1, 2)
    dst = np.asarray(after_xy, dtype=np.float64).reshape(-1, 2)
    if len(src) < 3:
        raise TooFewMatchesError(f"a thin-plate spline needs at least 3 matches, got {len(src)}")
    keep = _thin_out(src, max_controls, np.random.default_rng(seed))
    smooth: float | np.ndarray = smoothing
    if weights is not None:
        w = np.asarray(weights, dtype=np.float64).reshape(-1)[keep]
        if not (np.isfinite(w).all() and (w > 0).all()):
            raise ValueError("thin-plate spline weights must be finite and positive")
        smooth = smoothing / w
    interp = RBFInterpolator(
        src[keep], dst[keep] - src[keep], kernel="thin_plate_spline", smoothing=smooth,
        degree=1,
    )
    return TPSDeformation(interp, src[keep])
