"""Outlier filters for putative matches."""

from .arap import DEFAULT_K, DEFAULT_TAU, ArapFilterResult, arap_filter, local_rotations, rigidity_residuals
from .ransac import ransac_filter
from .refilter import refilter_pruned

__all__ = [
    "DEFAULT_K",
    "DEFAULT_TAU",
    "ArapFilterResult",
    "arap_filter",
    "local_rotations",
    "ransac_filter",
    "refilter_pruned",
    "rigidity_residuals",
]
