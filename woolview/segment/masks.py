"""Both fleece masks of a pair at once."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..core.config import SegmentConfig
from ..core.types import ImagePair
from .fleece import segment_fleece

__all__ = ["fleece_masks"]


def fleece_masks(pair: ImagePair, config: SegmentConfig | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The before and after fleece masks of ``pair`` (:func:`woolview.segment.segment_fleece`),
    found at the same time on two threads (OpenCV and numpy let go of the GIL). A
    failure is the before photo's when both fail, as one after the other."""
    sc = config or SegmentConfig()
    with ThreadPoolExecutor(max_workers=2) as pool:
        masks = [pool.submit(segment_fleece, image, background=sc.background, scale=sc.scale,
                             edge_band=sc.edge_band)
                 for image in (pair.before, pair.after)]
        before, after = (f.result() for f in masks)
    return before, after
