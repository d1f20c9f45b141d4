"""Sparse-to-dense correspondences (thesis chapter 4, sections 4.3-4.5 and 4.7.1).

``densify(pair, before_mask, after_mask, sparse, config=...)`` grows the
ARAP-filtered sparse SIFT inliers into the deformed regions near the fleece edge:
dense SIFT on a grid outside the sparse coverage, windowed search around the
position predicted by the nearest inliers (or by the deformation, re-fitted as
the set grows), an MLP on the descriptor distance and the neighbour-graph
residuals, greedy growth nearest-first, a final rigidity check and a check that no
added match claims after wool other wool has matched (:mod:`.taken`). The caller
fits the deformation of sparse + dense with :func:`woolview.fitting.fit`.
:mod:`woolview.training.dense` trains the MLP from the marker ground truth.
"""

from __future__ import annotations

from .._lazy import lazy_getattr

_LAZY = {
    "DescriptorField": ".descriptors",
    "DenseResult": ".growth",
    "Classifier": ".model",
    "MLPEnsemble": ".model",
    "MLPWeights": ".model",
    "held_out_model_path": ".model",
    "RESIDUAL_SCALE": ".features",
    "classifier_card": ".model",
    "classifier_info": ".model",
    "coverage_mask": ".coverage",
    "dense_grid": ".coverage",
    "densify": ".growth",
    "describe": ".descriptors",
    "descriptor_field": ".descriptors",
    "input_vector": ".features",
    "load_weights": ".model",
    "neighbour_residuals": ".features",
    "save_weights": ".model",
    "search_candidates": ".candidates",
    "shipped_weights_path": ".model",
    "taken_by_others": ".taken",
    "taken_elsewhere": ".taken",
    "window_offsets": ".candidates",
}

__all__ = sorted(_LAZY)

__getattr__ = lazy_getattr(__name__, _LAZY)
