"""Deformation models: each is fitted from matches and evaluable anywhere.

The modules that need SciPy are imported on first use: ARAP and its mesh
(:mod:`.arap`, :mod:`.mesh`, scipy.sparse and scipy.ndimage), thin-plate splines
(:mod:`.tps`, scipy.interpolate, ~0.07 s to import alone) and Embedded Deformation
(:mod:`.embedded`), so that the fit's support terms (:mod:`.support`) and the other
light parts can be imported while another thread loads SciPy. The spline blend's local
thin-plate splines (:mod:`.local_tps`) need only ``scipy.spatial``.
"""

from __future__ import annotations

from .._lazy import lazy_getattr
from .affine import AffineDeformation, fit_affine
from .base import Deformation, IdentityDeformation
from .corrected import CorrectedDeformation, layer_of, model_of
from .gap_stretch import GapStretch, stretch_gaps
from .spline_blend import SplineBlend, blend_spline

_LAZY = {
    "ARAPDeformation": ".arap",
    "ARAPSolver": ".arap",
    "build_arap_solver": ".arap",
    "fit_arap": ".arap",
    "stretch_at_tear": ".arap",
    "GridMesh": ".mesh",
    "grid_mesh": ".mesh",
    "EmbeddedDeformation": ".embedded",
    "fit_embedded_deformation": ".embedded",
    "TPSDeformation": ".tps",
    "fit_tps": ".tps",
}

__all__ = [
    "ARAPDeformation",
    "ARAPSolver",
    "AffineDeformation",
    "CorrectedDeformation",
    "Deformation",
    "EmbeddedDeformation",
    "GapStretch",
    "GridMesh",
    "IdentityDeformation",
    "SplineBlend",
    "TPSDeformation",
    "blend_spline",
    "build_arap_solver",
    "fit_affine",
    "fit_arap",
    "fit_embedded_deformation",
    "fit_tps",
    "grid_mesh",
    "layer_of",
    "model_of",
    "stretch_at_tear",
    "stretch_gaps",
]

__getattr__ = lazy_getattr(__name__, _LAZY)
