"""Pictures of results: overlays and match drawings (numpy/OpenCV, no GUI)."""

from .draw import draw_confidence, draw_matches, draw_overlay

__all__ = ["draw_confidence", "draw_matches", "draw_overlay"]
