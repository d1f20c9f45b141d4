"""Deformation models: each is fitted from matches and evaluable anywhere.

Thin-plate splines (:mod:`.tps`, scipy.interpolate) and Embedded Deformation
(:mod:`.embedded`) are imported on first use: the presets fit ARAP or an affine
model, and ``scipy.interpolate`` alone takes ~0.07 s to import.
"""

from __future__ import annotations

from .._lazy import lazy_getattr
from .affine import AffineDeformation, fit_affine
from .arap import ARAPDeformation, ARAPSolver, build_arap_solver, fit_arap, stretch_at_tear
from .base import Deformation, IdentityDeformation
from .mesh import GridMesh, grid_mesh
from .spline_blend import SplineBlend, blend_spline, model_of

_LAZY = {
    "EmbeddedDeformation": ".embedded",
    "fit_embedded_deformation": ".embedded",
    "TPSDeformation": ".tps",
    "fit_tps": ".tps",
}

__all__ = [
    "ARAPDeformation",
    "ARAPSolver",
    "AffineDeformation",
    "Deformation",
    "EmbeddedDeformation",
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
    "model_of",
    "stretch_at_tear",
]

__getattr__ = lazy_getattr(__name__, _LAZY)
