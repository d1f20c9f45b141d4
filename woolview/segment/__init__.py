"""Fleece segmentation: which pixels of a photograph are wool."""

from .fleece import (
    BACKGROUNDS,
    detect_background,
    edge_distance,
    mask_boundary,
    refine_edge,
    segment_fleece,
)
from .masks import fleece_masks

__all__ = ["BACKGROUNDS", "detect_background", "edge_distance", "fleece_masks", "mask_boundary",
           "refine_edge", "segment_fleece"]
