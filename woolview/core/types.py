"""Plain data types passed between pipeline stages."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ORIGINS = ("sparse", "dense", "physics", "manual")
"""Where a correspondence came from; every :class:`Matches` row carries one."""


@dataclass(frozen=True)
class ImagePair:
    """A before/after photograph pair of one fleece, RGB uint8, same shape."""

    before: np.ndarray
    after: np.ndarray
    name: str = "pair"
    before_path: Path | None = None
    after_path: Path | None = None

    @property
    def shape(self) -> tuple[int, int]:
        """``(height, width)`` of both images."""
        return self.before.shape[:2]


@dataclass
class Features:
    """Keypoints and descriptors of one image.

    Attributes
    ----------
    xy : (N, 2) float64
        Keypoint positions, ``(x, y)`` in pixels.
    descriptors : (N, D) array
        float32 for SIFT/KAZE, uint8 for binary descriptors (ORB, BRISK, AKAZE).
    size, angle, response : (N,) float64
        Keypoint scale (diameter in px), orientation (degrees) and detector response.
    method : str
        Detector name.
    """

    xy: np.ndarray
    descriptors: np.ndarray
    size: np.ndarray
    angle: np.ndarray
    response: np.ndarray
    method: str
    binary: bool = False

    def __len__(self) -> int:
        return len(self.xy)

    def subset(self, index: np.ndarray) -> "Features":
        """Keypoints selected by a boolean mask or an index array."""
        return Features(self.xy[index], self.descriptors[index], self.size[index],
                        self.angle[index], self.response[index], self.method, self.binary)


@dataclass
class Matches:
    """Correspondences from the before image to the after image.

    Attributes
    ----------
    before_xy, after_xy : (N, 2) float64
        Positions in the before and after images, ``(x, y)`` in pixels.
    score : (N,) float64
        Quality of the match as its source measures it: the Lowe ratio for
        descriptor matches (lower is better), the classifier's inlier
        probability for dense ones.
    origin : (N,) str
        One of :data:`ORIGINS` per row.
    weight : (N,) float64
        How strongly the deformation is pulled towards the match (default 1;
        non-negative, finite).

    Raises
    ------
    ValueError
        An array of the wrong shape (nothing is silently reshaped), rows of
        different lengths, an unknown origin or a negative weight.
    """

    before_xy: np.ndarray
    after_xy: np.ndarray
    score: np.ndarray = field(default=None)  # type: ignore[assignment]
    origin: np.ndarray = field(default=None)  # type: ignore[assignment]
    weight: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        self.before_xy = _points(self.before_xy, "before_xy")
        self.after_xy = _points(self.after_xy, "after_xy")
        n = len(self.before_xy)
        if len(self.after_xy) != n:
            raise ValueError(
                f"before_xy has {n} rows and after_xy {len(self.after_xy)}; they must match"
            )
        self.score = _per_row(self.score, n, "score", np.float64, 0.0)
        self.origin = _per_row(self.origin, n, "origin", "<U8", "sparse")
        self.weight = _per_row(self.weight, n, "weight", np.float64, 1.0)
        bad = set(np.unique(self.origin)) - set(ORIGINS)
        if bad:
            raise ValueError(f"unknown match origin(s): {sorted(bad)}")
        if n and not (np.isfinite(self.weight).all() and (self.weight >= 0).all()):
            raise ValueError("match weights must be finite and non-negative")

    def __len__(self) -> int:
        return len(self.before_xy)

    def subset(self, index: np.ndarray) -> "Matches":
        """Rows selected by a boolean mask or an index array."""
        return Matches(self.before_xy[index], self.after_xy[index], self.score[index],
                       self.origin[index], self.weight[index])

    def of_origin(self, *origins: str) -> "Matches":
        """The rows whose origin is one of ``origins``."""
        return self.subset(np.isin(self.origin, origins))

    def counts(self) -> dict[str, int]:
        """Rows per origin, every origin of :data:`ORIGINS` listed."""
        return {o: int((self.origin == o).sum()) for o in ORIGINS}

    @staticmethod
    def concatenate(parts: list["Matches"]) -> "Matches":
        if not parts:
            return Matches.empty()
        return Matches(
            np.concatenate([p.before_xy for p in parts]),
            np.concatenate([p.after_xy for p in parts]),
            np.concatenate([p.score for p in parts]),
            np.concatenate([p.origin for p in parts]),
            np.concatenate([p.weight for p in parts]),
        )

    @staticmethod
    def empty(origin: str = "sparse") -> "Matches":
        return Matches(np.empty((0, 2)), np.empty((0, 2)), origin=origin)


def _points(value: object, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.size == 0:
        return np.empty((0, 2))
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2), got {arr.shape}")
    return arr


def _per_row(value: object, n: int, name: str, dtype: object, default: object) -> np.ndarray:
    """A ``(n,)`` column; a scalar (or None: ``default``) is repeated."""
    if value is None:
        return np.full(n, default, dtype=dtype)
    arr = np.asarray(value, dtype=dtype)
    if arr.ndim == 0:
        return np.full(n, arr.item(), dtype=dtype)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have one entry per match ({n}), got shape {arr.shape}")
    return arr
