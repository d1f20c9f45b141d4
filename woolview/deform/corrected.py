"""A deformation model with a correction on a grid of nodes, bilinear between them.

The layers a registration puts over its fitted model (the spline blend, the gaps'
stretch) are each one: :func:`model_of` finds the model beneath them all.
"""

from __future__ import annotations

import numpy as np

from .base import Deformation

__all__ = ["CorrectedDeformation", "layer_of", "model_of"]


class CorrectedDeformation(Deformation):
    """``model`` plus ``correction``, node ``(i, j)`` at before pixel ``(node_px * j,
    node_px * i)``; subclasses name their layer (:attr:`layer`) and evaluate their dense
    map as suits the node spacing.

    Attributes
    ----------
    model : Deformation
    correction : (2, ny, nx) float32
        x then y.
    node_px : int
    notes : dict
    """

    layer = "corrected"

    def __init__(self, model: Deformation, correction: np.ndarray, node_px: int,
                 notes: dict) -> None:
        self.model = model
        self.correction = np.asarray(correction, np.float32)
        self.node_px = int(node_px)
        self.notes = dict(notes)
        self.name = f"{model.name}+{self.layer}"

    @staticmethod
    def _weights(g: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Lower node and fraction of node coordinates ``g`` along an axis of ``n`` nodes
        (the edge nodes' values beyond them)."""
        i0 = np.clip(np.floor(g).astype(np.int64), 0, n - 2)
        return i0, np.clip(g - i0, 0.0, 1.0)

    def _correction_at(self, xy: np.ndarray) -> np.ndarray:
        """The correction, bilinear between nodes (the edge nodes' beyond them)."""
        g = xy / self.node_px
        _, ny, nx = self.correction.shape
        x0, fx = self._weights(g[:, 0], nx)
        y0, fy = self._weights(g[:, 1], ny)
        fx, fy = fx[None], fy[None]
        c = self.correction
        return ((c[:, y0, x0] * (1 - fx) + c[:, y0, x0 + 1] * fx) * (1 - fy)
                + (c[:, y0 + 1, x0] * (1 - fx) + c[:, y0 + 1, x0 + 1] * fx) * fy).T

    def transform(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return self.model.transform(xy) + self._correction_at(xy)


def model_of(deformation: Deformation) -> Deformation:
    """The fitted model under any :class:`CorrectedDeformation` layers (the deformation
    itself otherwise)."""
    while isinstance(deformation, CorrectedDeformation):
        deformation = deformation.model
    return deformation


def layer_of(deformation: Deformation, kind: type) -> Deformation | None:
    """The layer of type ``kind`` in ``deformation`` or the layers beneath it, if any."""
    while True:
        if isinstance(deformation, kind):
            return deformation
        if not isinstance(deformation, CorrectedDeformation):
            return None
        deformation = deformation.model
