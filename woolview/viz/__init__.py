"""Pictures of results: overlays and match drawings (numpy/OpenCV, no GUI)."""

from .draw import UNSURE_COLOUR, confidence_colours, draw_confidence, draw_matches, draw_overlay

__all__ = ["UNSURE_COLOUR", "confidence_colours", "draw_confidence", "draw_matches",
           "draw_overlay"]
