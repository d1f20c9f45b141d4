"""Pictures of a simulation: frames, the damage image, the simulated fleece mask.

Particles are splatted straight into pixel arrays (numpy), so rendering needs no
OpenGL and runs the same on a headless machine.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

_DAMAGE_COLOUR = np.array([230.0, 30.0, 30.0])
_RAMP = np.array([  # dark blue -> teal -> yellow -> red, for damage in [0, 1]
    [30, 30, 80], [30, 120, 140], [250, 220, 60], [230, 30, 30]], np.float64)


def _raster(positions_px: np.ndarray, shape: tuple[int, int], scale: float):
    h, w = shape
    oh, ow = max(1, int(round(h * scale))), max(1, int(round(w * scale)))
    p = np.asarray(positions_px, np.float64)[:, :2] * scale
    ix = np.floor(p[:, 0]).astype(np.int64)
    iy = np.floor(p[:, 1]).astype(np.int64)
    ok = (ix >= 0) & (ix < ow) & (iy >= 0) & (iy < oh) & np.isfinite(p).all(axis=1)
    return (oh, ow), iy[ok] * ow + ix[ok], ok


def particle_mask(positions_px: np.ndarray, shape: tuple[int, int], *,
                  radius_px: float) -> np.ndarray:
    """The fleece as the particles cover it: ``(H, W)`` bool.

    Each particle covers a disc of ``radius_px`` (use about the particle spacing);
    this is what a material fit compares with the after fleece mask (eq. 5.4).
    """
    (oh, ow), flat, _ = _raster(positions_px, shape, 1.0)
    hit = np.zeros(oh * ow, bool)
    hit[flat] = True
    hit = hit.reshape(oh, ow)
    r = max(0, int(np.ceil(radius_px)))
    if r == 0:
        return hit
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    return ndimage.binary_dilation(hit, structure=(xx * xx + yy * yy) <= radius_px**2)


def render_particles(
    positions_px: np.ndarray,
    colours: np.ndarray,
    damage: np.ndarray,
    shape: tuple[int, int],
    *,
    max_side: int = 1024,
    spacing_px: float = 2.0,
    background: tuple[int, int, int] = (16, 16, 16),
) -> np.ndarray:
    """A frame: the particles in their photo colours, reddened by damage.

    Parameters
    ----------
    positions_px : (N, 2) float
        Current positions in before-photo pixels.
    colours : (N, 3) uint8
        Colour of each particle (the before photo at its rest position).
    damage : (N,) float
        In [0, 1].
    shape : (H, W)
        Size of the photo frame.
    max_side : int
        The frame is scaled so that its long side is at most this (px).
    spacing_px : float
        Particle spacing in photo pixels; gaps smaller than it are closed.

    Returns
    -------
    (h, w, 3) uint8
    """
    h, w = shape
    scale = min(1.0, max_side / max(h, w))
    (oh, ow), flat, ok = _raster(positions_px, shape, scale)
    d = np.clip(np.asarray(damage, np.float64)[ok], 0.0, 1.0)[:, None]
    col = (1.0 - d) * np.asarray(colours, np.float64)[ok] + d * _DAMAGE_COLOUR
    count = np.bincount(flat, minlength=oh * ow).astype(np.float64)
    rgb = np.stack([np.bincount(flat, weights=col[:, c], minlength=oh * ow) for c in range(3)], 1)
    covered = count > 0
    rgb[covered] /= count[covered, None]
    rgb = rgb.reshape(oh, ow, 3)
    covered = covered.reshape(oh, ow)
    gap = int(np.ceil(spacing_px * scale))
    if gap >= 1:
        # close the holes between particles with the nearest covered pixel's colour
        near = ndimage.binary_dilation(covered, iterations=gap) & ~covered
        if near.any():
            _, idx = ndimage.distance_transform_edt(~covered, return_indices=True)
            rgb[near] = rgb[idx[0][near], idx[1][near]]
            covered = covered | near
    out = np.empty((oh, ow, 3), np.uint8)
    out[:] = np.asarray(background, np.uint8)
    out[covered] = np.clip(rgb[covered], 0, 255).astype(np.uint8)
    return out


def damage_image(rest_px: np.ndarray, damage: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Damage in the before frame: each fleece pixel takes its nearest particle's.

    Parameters
    ----------
    rest_px : (N, 2) float
        Particle rest positions, before-photo px.
    damage : (N,) float
    mask : (H, W) bool
        The before fleece.

    Returns
    -------
    (H, W) float32
        Damage in [0, 1] inside the fleece, NaN outside.
    """
    mask = np.asarray(mask, bool)
    out = np.full(mask.shape, np.nan, np.float32)
    ys, xs = np.nonzero(mask)
    if len(ys) == 0 or len(rest_px) == 0:
        return out
    tree = cKDTree(np.asarray(rest_px, np.float64)[:, :2])
    _, idx = tree.query(np.column_stack([xs, ys]).astype(np.float64), k=1, workers=-1)
    out[ys, xs] = np.asarray(damage, np.float32)[idx]
    return out


def damage_rgb(damage_img: np.ndarray, before: np.ndarray | None = None, *,
               opacity: float = 0.7) -> np.ndarray:
    """Colour a damage image (NaN outside the fleece) over the before photo."""
    d = np.asarray(damage_img, np.float64)
    inside = np.isfinite(d)
    t = np.clip(np.nan_to_num(d), 0.0, 1.0) * (len(_RAMP) - 1)
    lo = np.floor(t).astype(int).clip(0, len(_RAMP) - 2)
    frac = (t - lo)[..., None]
    colour = (1 - frac) * _RAMP[lo] + frac * _RAMP[lo + 1]
    if before is None:
        base = np.zeros(d.shape + (3,))
    else:
        b = np.asarray(before, np.float64)
        base = b if b.ndim == 3 else np.repeat(b[..., None], 3, axis=2)
        base = base[..., :3] * 0.5
    out = base.copy()
    out[inside] = (1 - opacity) * base[inside] + opacity * colour[inside]
    return np.clip(out, 0, 255).astype(np.uint8)
