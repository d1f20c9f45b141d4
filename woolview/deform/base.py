"""The interface every deformation model implements."""

from __future__ import annotations

from abc import ABC, abstractmethod

import cv2
import numpy as np


class Deformation(ABC):
    """A before -> after map, fitted from correspondences, evaluable anywhere.

    Subclasses implement :meth:`transform`; :meth:`dense_map` has a generic
    implementation that evaluates the model on a coarse grid and interpolates
    bilinearly, which is exact for piecewise-affine models at grid nodes and
    accurate to well under a pixel for smooth ones.
    """

    name: str = "deformation"

    @abstractmethod
    def transform(self, xy: np.ndarray) -> np.ndarray:
        """Map ``(N, 2)`` before-image points ``(x, y)`` to after-image points."""

    def dense_map(
        self,
        shape: tuple[int, int],
        mask: np.ndarray | None = None,
        *,
        scale: int = 1,
        step: int = 4,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per-pixel after-image coordinates for a before image of ``shape``.

        Parameters
        ----------
        shape : (height, width)
            Of the full-resolution before image.
        mask : (H, W) bool, optional
            Full resolution; pixels outside it are NaN (the map contract: NaN
            outside the before fleece).
        scale : int
            Sample every ``scale``-th before pixel (a preview); the values stay
            full-resolution after-image coordinates. Pixel ``(i, j)`` of the
            result is before pixel ``(scale * i, scale * j)``.
        step : int
            Grid spacing in full-resolution pixels at which the model is
            evaluated before bilinear interpolation; 1 evaluates every sampled
            pixel.

        Returns
        -------
        map_x, map_y : (ceil(H / scale), ceil(W / scale)) float32
        """
        h, w = shape
        k = _check_scale(scale)
        ph, pw = -(-h // k), -(-w // k)
        if step <= k:
            ys, xs = np.mgrid[0:ph, 0:pw]
            pts = np.column_stack([xs.ravel() * k, ys.ravel() * k]).astype(np.float64)
            out = self.transform(pts)
            map_x = out[:, 0].reshape(ph, pw).astype(np.float32)
            map_y = out[:, 1].reshape(ph, pw).astype(np.float32)
        else:
            gx = np.arange(0, w + step, step, dtype=np.float64)
            gy = np.arange(0, h + step, step, dtype=np.float64)
            xx, yy = np.meshgrid(gx, gy)
            out = self.transform(np.column_stack([xx.ravel(), yy.ravel()]))
            cx = out[:, 0].reshape(len(gy), len(gx)).astype(np.float32)
            cy = out[:, 1].reshape(len(gy), len(gx)).astype(np.float32)
            px = np.arange(pw, dtype=np.float32) * (k / step)
            py = np.arange(ph, dtype=np.float32) * (k / step)
            sx, sy = np.meshgrid(px, py)
            map_x = cv2.remap(cx, sx, sy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            map_y = cv2.remap(cy, sx, sy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return mask_outside(map_x, map_y, mask, k)


def _check_scale(scale: int) -> int:
    k = int(scale)
    if k < 1 or k != scale:
        raise ValueError(f"scale must be a positive integer, got {scale!r}")
    return k


def mask_outside(map_x: np.ndarray, map_y: np.ndarray, mask: np.ndarray | None,
                 scale: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Set the map to NaN outside the (full-resolution) ``mask`` sampled at ``scale``."""
    if mask is not None:
        outside = ~np.asarray(mask, dtype=bool)[::scale, ::scale]
        map_x[outside] = np.nan
        map_y[outside] = np.nan
    return map_x, map_y


class IdentityDeformation(Deformation):
    """Maps every point to itself (the no-registration baseline)."""

    name = "identity"

    def transform(self, xy: np.ndarray) -> np.ndarray:
        return np.asarray(xy, dtype=np.float64).reshape(-1, 2).copy()
