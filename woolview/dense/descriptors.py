"""Dense SIFT descriptors (Bosch et al. 2007; the ``vl_dsift`` construction).

A SIFT descriptor is a 4 x 4 grid of cells, each an 8-bin histogram of gradient
orientations weighted by gradient magnitude, bilinearly interpolated in space
and orientation, windowed by a Gaussian, L2-normalised, clipped at 0.2 and
normalised again (Lowe 2004). On a dense grid every cell histogram of every
descriptor is the same image operation: split the gradient magnitude into 8
orientation channels and convolve each with the separable triangular
(bilinear) kernel of one cell width. A descriptor anywhere is then 16 look-ups
of 8 contiguous values in the ``(H, W, 8)`` channel stack, so millions of
descriptors (every position of every search window) cost little more than
the memory traffic. ``cv2.SIFT.compute`` with fixed-size keypoints gives the
same kind of descriptor but at ~50 us each, too slow for windowed search.

Descriptors are upright (orientation 0), as in dense SIFT, and unit length;
:func:`describe_turned` reads the same channels on a turned cell grid with the
orientation bins shifted, for wool that rotated between the photos.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ._kernels import orientation_split

__all__ = ["DescriptorField", "N_CELLS", "N_ORIENT", "describe", "describe_turned", "descriptor_field"]

N_CELLS = 4
"""Cells per side of a descriptor."""
N_ORIENT = 8
"""Orientation bins per cell."""
CLIP = 0.2
"""Lowe's clipping threshold of the normalised descriptor."""


@dataclass
class DescriptorField:
    """Orientation channels of one image, ready for descriptor look-ups.

    Attributes
    ----------
    channels : (H, W, 8) float32
        Gradient magnitude per orientation bin, pooled over one cell around
        every pixel (bilinear spatial weights).
    bin_size : int
        Cell width in pixels; a descriptor spans ``4 * bin_size`` px.
    offsets : (16, 2) int
        Cell-centre offsets ``(dx, dy)`` from the descriptor centre.
    cell_weight : (16,) float32
        Gaussian window weight of each cell.
    """

    channels: np.ndarray
    bin_size: int
    offsets: np.ndarray
    cell_weight: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return self.channels.shape[:2]

    @property
    def dim(self) -> int:
        return N_CELLS * N_CELLS * N_ORIENT


def _grey(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    return image.astype(np.float32) / 255.0


def descriptor_field(image: np.ndarray, bin_size: int = 8, *, smoothing: float = 0.0,
                     roi: np.ndarray | None = None) -> DescriptorField:
    """Precompute the orientation channels of ``image`` for :func:`describe`.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB or (H, W) grey
    bin_size : int
        Cell width in pixels (even; odd values are rounded up). The descriptor
        patch is ``4 * bin_size`` px wide.
    smoothing : float
        Gaussian blur (sigma, px) applied before the gradients; 0 uses
        ``bin_size / 6`` (vl_phow's ``size / magnif`` with magnif 6).
    roi : (H, W) bool, optional
        Only pixels whose descriptor can be asked for; channels are computed
        on its bounding box (plus a margin) and left zero elsewhere.

    Returns
    -------
    DescriptorField
    """
    bin_size = int(bin_size) + int(bin_size) % 2
    if bin_size < 2:
        raise ValueError("bin_size must be at least 2 px")
    grey = _grey(np.asarray(image))
    h, w = grey.shape
    y0, y1, x0, x1 = 0, h, 0, w
    if roi is not None and np.any(roi):
        ys, xs = np.nonzero(np.asarray(roi, bool))
        m = 3 * bin_size + 4
        y0, y1 = max(0, ys.min() - m), min(h, ys.max() + m + 1)
        x0, x1 = max(0, xs.min() - m), min(w, xs.max() + m + 1)
    sub = grey[y0:y1, x0:x1]
    sigma = smoothing if smoothing > 0 else bin_size / 6.0
    if sigma > 0.3:
        sub = cv2.GaussianBlur(sub, (0, 0), sigma)
    gx = cv2.Sobel(sub, cv2.CV_32F, 1, 0, ksize=1)
    gy = cv2.Sobel(sub, cv2.CV_32F, 0, 1, ksize=1)
    mag, ang = cv2.cartToPolar(gx, gy)
    split = orientation_split(mag, ang * np.float32(N_ORIENT / (2 * np.pi)), N_ORIENT)
    tri = (1.0 - np.abs(np.arange(-bin_size + 1, bin_size)) / bin_size).astype(np.float32)
    # one call filters all eight channels (three times faster than channel by channel)
    chans = cv2.sepFilter2D(split, cv2.CV_32F, tri, tri, borderType=cv2.BORDER_CONSTANT)
    if (y0, y1, x0, x1) == (0, h, 0, w):
        full = chans
    else:
        full = np.zeros((h, w, N_ORIENT), np.float32)
        full[y0:y1, x0:x1] = chans
    centres = (np.arange(N_CELLS) - (N_CELLS - 1) / 2.0) * bin_size
    cy, cx = np.meshgrid(centres, centres, indexing="ij")
    offsets = np.column_stack([cx.ravel(), cy.ravel()]).round().astype(np.int64)
    sig = 0.5 * N_CELLS * bin_size
    cell_weight = np.exp(-(cx.ravel() ** 2 + cy.ravel() ** 2) / (2 * sig**2)).astype(np.float32)
    return DescriptorField(full, bin_size, offsets, cell_weight)


def describe(field: DescriptorField, xy: np.ndarray) -> np.ndarray:
    """Unit-length SIFT descriptors at integer-rounded positions.

    Parameters
    ----------
    field : DescriptorField
    xy : (..., 2) float or int
        Descriptor centres ``(x, y)``; rounded to the nearest pixel, cells
        falling outside the image read zero.

    Returns
    -------
    (..., 128) float32
        Zero vectors where the patch holds no gradient at all.
    """
    xy = np.asarray(xy)
    lead = xy.shape[:-1]
    p = np.rint(xy.reshape(-1, 2)).astype(np.int64)
    h, w = field.shape
    cx = p[:, None, 0] + field.offsets[None, :, 0]
    cy = p[:, None, 1] + field.offsets[None, :, 1]
    inside = (cx >= 0) & (cx < w) & (cy >= 0) & (cy < h)
    flat = field.channels.reshape(-1, N_ORIENT)
    idx = np.where(inside, cy * w + cx, 0)
    d = flat[idx] * (inside * field.cell_weight)[..., None]
    d = d.reshape(len(p), -1)
    d = _normalise(d)
    return d.reshape(*lead, field.dim)


def describe_turned(field: DescriptorField, xy: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Descriptors of patches turned by ``theta``: what the upright descriptor of the
    same wool would be in an image where it is rotated by ``theta``.

    A cell of the upright grid at offset ``o`` reads the channels at ``xy + R(-theta) o``
    (bilinearly), and its orientation bin ``b`` the channels' bin ``b - theta``
    (linearly between the two nearest, cyclic), since a rotation by ``theta`` turns
    every gradient by ``theta``. Compared with :func:`describe` descriptors of the
    other image, it matches wool that turned between the photos as well as unturned
    wool matches upright. ``theta = 0`` gives :func:`describe`'s descriptor up to the
    bilinear reading at unrounded positions.

    Parameters
    ----------
    field : DescriptorField
    xy : (N, 2) float
        Descriptor centres ``(x, y)``.
    theta : (N,) or scalar float
        Rotation, radians, in image coordinates (``x`` right, ``y`` down: positive
        turns ``x`` towards ``y``), as :func:`woolview.core.geometry.best_rotation`
        gives it.

    Returns
    -------
    (N, 128) float32
    """
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    n = len(xy)
    theta = np.broadcast_to(np.asarray(theta, np.float64), (n,))
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    o = field.offsets.astype(np.float64)
    # R(-theta) o
    px = xy[:, 0, None] + c * o[None, :, 0] + s * o[None, :, 1]
    py = xy[:, 1, None] - s * o[None, :, 0] + c * o[None, :, 1]
    h, w = field.shape
    x0, y0 = np.floor(px).astype(np.int64), np.floor(py).astype(np.int64)
    fx, fy = (px - x0)[..., None], (py - y0)[..., None]
    flat = field.channels.reshape(-1, N_ORIENT)
    cells = np.zeros((n, len(o), N_ORIENT), np.float64)
    for dx, dy, wt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                       (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        xx, yy = x0 + dx, y0 + dy
        inside = (xx >= 0) & (xx < w) & (yy >= 0) & (yy < h)
        cells += flat[np.where(inside, yy * w + xx, 0)] * (wt * inside[..., None])
    shift = theta * (N_ORIENT / (2 * np.pi))
    src = np.arange(N_ORIENT)[None, :] - shift[:, None]
    b0 = np.floor(src).astype(np.int64)
    f = (src - b0)[:, None, :]
    i0 = np.broadcast_to(np.mod(b0, N_ORIENT)[:, None, :], cells.shape)
    i1 = np.broadcast_to(np.mod(b0 + 1, N_ORIENT)[:, None, :], cells.shape)
    d = (np.take_along_axis(cells, i0, 2) * (1 - f) + np.take_along_axis(cells, i1, 2) * f)
    d *= field.cell_weight[None, :, None]
    return _normalise(d.reshape(n, -1).astype(np.float32))


def _normalise(d: np.ndarray) -> np.ndarray:
    n = np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
    d = d / np.maximum(n, 1e-12)
    np.minimum(d, CLIP, out=d)
    n = np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
    return d / np.maximum(n, 1e-12)
