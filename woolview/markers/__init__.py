"""Coloured-marker detection and before -> after ground-truth correspondences."""

from .detect import COLOURS, Markers, detect_markers
from .match import (
    TRANSFORMS,
    MarkerCorrespondences,
    draw_markers,
    estimate_rough_transform,
    match_markers,
)
from .truth import load_marker_truth

__all__ = [
    "COLOURS",
    "TRANSFORMS",
    "MarkerCorrespondences",
    "Markers",
    "detect_markers",
    "draw_markers",
    "estimate_rough_transform",
    "load_marker_truth",
    "match_markers",
]
