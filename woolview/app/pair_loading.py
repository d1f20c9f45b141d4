"""Loading a pair for the app, where one photo may be exactly half (or double) the
size of the other: the app offers to resize it to the other's size (the library's
``load_pair`` refuses photos of different sizes). Plain Python, no Qt.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..core.errors import ImageMismatchError
from ..core.types import ImagePair
from ..io.images import load_image, read_image_size, validate_pair

__all__ = ["load_app_pair", "size_factor"]


def size_factor(before_wh: tuple[int, int], after_wh: tuple[int, int]) -> float | None:
    """``f`` with after = f x before when one photo is exactly half the other
    (``0.5`` or ``2.0``), else None. Sizes are ``(width, height)``."""
    (bw, bh), (aw, ah) = before_wh, after_wh
    if 2 * aw == bw and 2 * ah == bh:
        return 0.5
    if aw == 2 * bw and ah == 2 * bh:
        return 2.0
    return None


def photo_sizes(before: Path, after: Path) -> tuple[tuple[int, int], tuple[int, int]]:
    """``(width, height)`` of both photos, from their headers."""
    return read_image_size(before), read_image_size(after)


def _resized(image: np.ndarray, wh: tuple[int, int]) -> np.ndarray:
    shrink = wh[0] < image.shape[1]
    return cv2.resize(image, wh, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_CUBIC)


def load_app_pair(before: Path, after: Path, name: str | None = None,
                  resize: str | None = None) -> tuple[ImagePair, float]:
    """The pair of ``before`` and ``after``; ``resize`` (``"before"`` / ``"after"``)
    scales that photo to the other's size when it is exactly half or double it.

    Returns
    -------
    pair : ImagePair
        Paths are the photos' own; the arrays are the resized ones.
    factor : float
        How much the resized photo was scaled (1.0 when none was).

    Raises
    ------
    ImageLoadError, ImageMismatchError
    """
    b = load_image(before)
    a = load_image(after)
    factor = 1.0
    if resize is not None:
        f = size_factor((b.shape[1], b.shape[0]), (a.shape[1], a.shape[0]))
        if f is None:
            raise ImageMismatchError(
                f"the {resize} photo was resized when this pair was opened before, but the "
                "photos are no longer exactly half and double each other's size")
        if resize == "after":
            a, factor = _resized(a, (b.shape[1], b.shape[0])), 1.0 / f
        else:
            b, factor = _resized(b, (a.shape[1], a.shape[0])), f
    validate_pair(b, a)
    return ImagePair(before=b, after=a, name=name or Path(before).stem,
                     before_path=Path(before), after_path=Path(after)), factor
