"""Refinement after the deformation, and how sure the registration is.

``flow_refinement(before, after, before_mask, after_mask, map_x, map_y, config=...)``
measures what the registration left with a dense optical flow between the before
photo and the after photo warped onto it, and returns correspondences where the flow
is consistent on kept wool (:mod:`woolview.refine.flow`); the pipeline fits them with
the others. ``registration_confidence(result)`` is a per-pixel map of how sure the
registration is (:mod:`woolview.refine.confidence`), ``line_confidence`` the same
at each vertex of the skirting line, below ``LOW_CONFIDENCE`` drawn dashed.
"""

from __future__ import annotations

from .._lazy import lazy_getattr

_LAZY = {
    "FlowRefinement": ".flow",
    "dis_flow": ".flow",
    "flow_refinement": ".flow",
    "kept_wool": ".flow",
    "LOW_CONFIDENCE": ".confidence",
    "confidence_map": ".confidence",
    "confidence_summary": ".confidence",
    "line_confidence": ".confidence",
    "registration_confidence": ".confidence",
}

__all__ = sorted(_LAZY)

__getattr__ = lazy_getattr(__name__, _LAZY)
