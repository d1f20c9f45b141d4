"""Global rigid, similarity and affine models fitted by least squares."""

from __future__ import annotations

import numpy as np

from ..core.errors import ConfigError, TooFewMatchesError
from ..core.geometry import best_rotation
from .base import Deformation

KINDS = ("rigid", "similarity", "affine")


class AffineDeformation(Deformation):
    """``x_after = A @ x_before + t`` for a (2, 3) matrix ``[A | t]``."""

    def __init__(self, matrix: np.ndarray, kind: str = "affine") -> None:
        self.matrix = np.asarray(matrix, dtype=np.float64).reshape(2, 3)
        self.kind = kind
        self.name = kind

    def transform(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return xy @ self.matrix[:, :2].T + self.matrix[:, 2]


def fit_affine(
    before_xy: np.ndarray,
    after_xy: np.ndarray,
    *,
    kind: str = "affine",
    weights: np.ndarray | None = None,
) -> AffineDeformation:
    """Weighted least-squares global transform.

    Parameters
    ----------
    kind : {"rigid", "similarity", "affine"}
        Rigid and similarity use the Umeyama closed form (reflections excluded).
    """
    src = np.asarray(before_xy, dtype=np.float64).reshape(-1, 2)
    dst = np.asarray(after_xy, dtype=np.float64).reshape(-1, 2)
    need = 3 if kind == "affine" else 2
    if kind not in KINDS:
        raise ConfigError(f"unknown global model {kind!r}; choose one of {', '.join(KINDS)}")
    if len(src) < need:
        raise TooFewMatchesError(f"a {kind} fit needs at least {need} matches, got {len(src)}")
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    mu_s = w @ src
    mu_d = w @ dst
    s = src - mu_s
    d = dst - mu_d
    if kind == "affine":
        sw = s * w[:, None]
        cov = sw.T @ s
        if abs(np.linalg.det(cov)) < 1e-9 * max(1.0, np.trace(cov)) ** 2:
            raise TooFewMatchesError("matches are collinear; an affine fit is undetermined")
        a = np.linalg.solve(cov, sw.T @ d).T
    else:
        r = best_rotation(s, d, weights=w)
        if kind == "similarity":
            var = (w * (s**2).sum(axis=1)).sum()
            scale = float((w * ((r @ s.T).T * d).sum(axis=1)).sum() / max(var, 1e-12))
            a = scale * r
        else:
            a = r
    t = mu_d - a @ mu_s
    return AffineDeformation(np.column_stack([a, t]), kind=kind)
