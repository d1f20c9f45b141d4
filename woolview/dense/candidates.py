"""Putative dense correspondences: windowed descriptor search in the after image.

For every dense before point the current deformation predicts where it is in
the after image; the descriptors of a small grid of after positions around that
prediction are compared with the point's descriptor (``e_SIFT``, eq. 4.1) and
the best few distinct positions (local minima of the distance over the window)
are kept. Nothing is matched against the whole image. :func:`distinctive` is the
ratio test of a chosen candidate against the others of its window.
"""

from __future__ import annotations

import numpy as np

from ._kernels import search as _search
from .descriptors import DescriptorField, describe

__all__ = ["distinctive", "search_candidates", "window_distances", "window_offsets"]

_CHUNK = 60000
"""Window positions described at once (bounds the temporary memory)."""


def window_offsets(radius: int, step: int) -> np.ndarray:
    """Offsets ``(dx, dy)`` of a square window, ``(W*W, 2)`` in row-major order."""
    r = (int(radius) // int(step)) * int(step)
    a = np.arange(-r, r + 1, int(step))
    oy, ox = np.meshgrid(a, a, indexing="ij")
    return np.column_stack([ox.ravel(), oy.ravel()]).astype(np.int64)


def window_distances(field: DescriptorField, desc: np.ndarray, centres: np.ndarray,
                     window: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """``||f1 - f2||`` of ``desc`` (B, 128) against the descriptors at ``centres``
    (B, 2) int plus each ``window`` offset (P, 2): (B, P), ``inf`` off ``allowed`` or
    on a patch without gradient. The compiled loop of :mod:`woolview.dense._kernels`:
    the distances :func:`_distances` gives, without its (B, P, 128) temporaries, on
    numba's threads."""
    return _search(
        np.ascontiguousarray(field.channels, np.float32),
        np.ascontiguousarray(field.offsets, np.int64),
        np.ascontiguousarray(field.cell_weight, np.float32),
        np.ascontiguousarray(desc, np.float32), np.ascontiguousarray(centres, np.int64),
        np.ascontiguousarray(window, np.int64), np.ascontiguousarray(allowed, np.bool_))


def _distances(field: DescriptorField, desc: np.ndarray, pos: np.ndarray,
               valid: np.ndarray) -> np.ndarray:
    """``||f1 - f2||`` of ``desc`` (B, D) against descriptors at ``pos`` (B, P, 2)."""
    b, p = pos.shape[:2]
    out = np.full((b, p), np.inf)
    rows = max(1, _CHUNK // max(p, 1))
    for s in range(0, b, rows):
        e = slice(s, s + rows)
        d = describe(field, pos[e])
        dot = np.einsum("bpd,bd->bp", d, desc[e])
        has = np.einsum("bpd,bpd->bp", d, d) > 0.5
        dist = np.sqrt(np.maximum(2.0 - 2.0 * dot, 0.0))
        out[e] = np.where(valid[e] & has, dist, np.inf)
    return out


def _valid(pos: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    h, w = allowed.shape
    x, y = pos[..., 0], pos[..., 1]
    inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    ok = np.zeros(pos.shape[:-1], bool)
    ok[inside] = allowed[y[inside], x[inside]]
    return ok


def search_candidates(
    field: DescriptorField,
    desc: np.ndarray,
    centres: np.ndarray,
    allowed: np.ndarray,
    *,
    radius: int = 20,
    step: int = 2,
    keep: int = 3,
    refine: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """The best ``keep`` after positions per point by descriptor distance.

    Parameters
    ----------
    field : DescriptorField
        Of the after image.
    desc : (B, 128)
        Descriptors of the before points.
    centres : (B, 2)
        Predicted after positions (window centres).
    allowed : (H, W) bool
        After pixels a candidate may lie on (the after fleece).
    radius, step : int
        Window half-width and spacing of its positions, px.
    keep : int
        Candidates kept per point: the lowest local minima of the distance map.
    refine : bool
        Re-search every kept candidate at 1 px spacing within ``step - 1`` px.

    Returns
    -------
    xy : (B, keep, 2) int64
        Candidate after positions.
    e_sift : (B, keep) float64
        Their descriptor distances, ``inf`` where a point has fewer candidates.
    """
    desc = np.asarray(desc, np.float32)
    b = len(desc)
    off = window_offsets(radius, step)
    n = int(np.sqrt(len(off)))
    c = np.rint(np.asarray(centres, np.float64)).astype(np.int64)
    allowed = np.asarray(allowed, bool)
    dist = window_distances(field, desc, c, off, allowed)
    # local minima of the window map (3 x 3), so candidates are distinct positions
    grid = dist.reshape(b, n, n)
    pad = np.pad(grid, ((0, 0), (1, 1), (1, 1)), constant_values=np.inf)
    is_min = np.isfinite(grid)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dx or dy:
                nb = pad[:, 1 + dy : 1 + dy + n, 1 + dx : 1 + dx + n]
                is_min &= grid <= nb
    score = np.where(is_min, grid, np.inf).reshape(b, -1)
    kk = min(keep, score.shape[1])
    idx = np.argpartition(score, kk - 1, axis=1)[:, :kk] if kk < score.shape[1] else (
        np.tile(np.arange(score.shape[1]), (b, 1)))
    e = np.take_along_axis(score, idx, 1)
    order = np.argsort(e, axis=1, kind="stable")
    idx = np.take_along_axis(idx, order, 1)
    e = np.take_along_axis(e, order, 1)
    xy = c[:, None, :] + off[idx]
    if refine and step > 1:
        fine = window_offsets(step - 1, 1)
        fd = window_distances(field, np.repeat(desc, kk, axis=0), xy.reshape(-1, 2), fine,
                              allowed).reshape(b, kk, len(fine))
        j = np.argmin(fd, axis=2)
        fe = np.take_along_axis(fd, j[..., None], 2)[..., 0]
        better = np.isfinite(e) & (fe < e)
        xy = np.where(better[..., None], xy + fine[j], xy)
        e = np.where(better, fe, e)
    if kk < keep:
        xy = np.concatenate([xy, np.zeros((b, keep - kk, 2), np.int64)], 1)
        e = np.concatenate([e, np.full((b, keep - kk), np.inf)], 1)
    return xy.astype(np.int64), e


def distinctive(e_sift: np.ndarray, chosen: np.ndarray, ratio: float) -> np.ndarray:
    """Which chosen candidates pass a ratio test against the other candidates of their window.

    Parameters
    ----------
    e_sift : (B, K) float
        Descriptor distances of each point's candidates (:func:`search_candidates`;
        ``inf`` where a point has fewer).
    chosen : (B,) int
        The candidate taken per point (the classifier's choice, not always the nearest).
    ratio : float
        In (0, 1]; 1 passes every candidate.

    Returns
    -------
    (B,) bool
        ``e_sift[chosen] < ratio * min(other candidates)``: the window holds no other
        place nearly as alike. Wool whose look repeats within the window (a lock among
        look-alike locks) fails, as does a point with no finite candidate; a point whose
        window has no other candidate passes.
    """
    e = np.asarray(e_sift, np.float64)
    rows = np.arange(len(e))
    mine = e[rows, chosen]
    if ratio >= 1.0:
        return np.isfinite(mine)
    others = e.copy()
    others[rows, chosen] = np.inf
    return np.isfinite(mine) & (mine < ratio * others.min(axis=1))
