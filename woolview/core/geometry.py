"""Best 2-D rotations (orthogonal Procrustes / Kabsch with ``det R = +1``).

Every stage that aligns point sets rigidly (the ARAP filter, the ARAP local
step, the dense stage's neighbour residuals, rigid fits) gets its rotation here.
In 2-D the proper rotation minimising ``sum_j w_j ||dst_j - R src_j||^2`` has
the closed form ``theta = atan2(sum w cross(src, dst), sum w dot(src, dst))``,
so no SVD and no reflection check are needed, and batches vectorise.
"""

from __future__ import annotations

import numpy as np

__all__ = ["best_rotation", "clip_singular_values", "rotation_from_sums", "rotation_matrices"]


def rotation_matrices(c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``(..., 2, 2)`` matrices ``[[c, -s], [s, c]]``."""
    c, s = np.broadcast_arrays(np.asarray(c, np.float64), np.asarray(s, np.float64))
    out = np.empty((*c.shape, 2, 2))
    out[..., 0, 0] = out[..., 1, 1] = c
    out[..., 0, 1] = -s
    out[..., 1, 0] = s
    return out


def clip_singular_values(m: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """2 x 2 matrices with their singular values clipped to ``[lo, hi]``, batched.

    The closed form of the 2-D SVD, ``M = R(phi) diag(s1, s2) R(theta)`` with
    ``s1 >= |s2|`` and ``s2 < 0`` for a reflection, so the result keeps each
    matrix's rotations and orientation; what ``u @ (clip(s) * vt)`` of
    ``np.linalg.svd`` gives, several times faster on many small matrices.

    Parameters
    ----------
    m : (..., 2, 2) float
    lo, hi : float
        ``0 <= lo <= hi``.

    Returns
    -------
    (..., 2, 2) float64
    """
    m = np.asarray(m, np.float64)
    a, b, c, d = m[..., 0, 0], m[..., 0, 1], m[..., 1, 0], m[..., 1, 1]
    e, f, g, h = (a + d) / 2, (a - d) / 2, (c + b) / 2, (c - b) / 2
    q, r = np.hypot(e, h), np.hypot(f, g)
    a1, a2 = np.arctan2(g, f), np.arctan2(h, e)
    theta, phi = (a2 - a1) / 2, (a2 + a1) / 2
    s2 = q - r
    c1 = np.clip(q + r, lo, hi)
    c2 = np.where(s2 < 0, -1.0, 1.0) * np.clip(np.abs(s2), lo, hi)
    cp, sp, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    out = np.empty(m.shape, np.float64)
    out[..., 0, 0] = cp * c1 * ct - sp * c2 * st
    out[..., 0, 1] = -cp * c1 * st - sp * c2 * ct
    out[..., 1, 0] = sp * c1 * ct + cp * c2 * st
    out[..., 1, 1] = -sp * c1 * st + cp * c2 * ct
    return out


def rotation_from_sums(dot: np.ndarray, cross: np.ndarray) -> np.ndarray:
    """The best rotations from summed ``dot(src, dst)`` and ``cross(src, dst)``.

    Parameters
    ----------
    dot, cross : (...,) float
        ``sum_j w_j src_j . dst_j`` and ``sum_j w_j (src_j x dst_j)``.

    Returns
    -------
    (..., 2, 2) float64
        Identity where both sums vanish (the rotation is undetermined).
    """
    dot = np.asarray(dot, np.float64)
    cross = np.asarray(cross, np.float64)
    r = np.hypot(dot, cross)
    ok = r > 0
    safe = np.where(ok, r, 1.0)
    return rotation_matrices(np.where(ok, dot / safe, 1.0), np.where(ok, cross / safe, 0.0))


def best_rotation(src: np.ndarray, dst: np.ndarray, *, valid: np.ndarray | None = None,
                  weights: np.ndarray | None = None) -> np.ndarray:
    """Rotations ``R`` minimising ``sum_j w_j ||dst_j - R src_j||^2``, batched.

    Parameters
    ----------
    src, dst : (..., k, 2) float
        Vectors to align (offsets from the sets' centres, or edge vectors).
    valid : (..., k) bool, optional
        Pairs to use; the others count for nothing.
    weights : (..., k) float, optional
        Non-negative weight per pair (default 1).

    Returns
    -------
    (..., 2, 2) float64
        Proper rotations; identity where no usable pair is left.
    """
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    w = np.ones(src.shape[:-1]) if weights is None else np.asarray(weights, np.float64)
    if valid is not None:
        w = np.where(valid, w, 0.0)
    use = w != 0  # unused pairs may hold NaN
    dot = np.where(use, w * (src[..., 0] * dst[..., 0] + src[..., 1] * dst[..., 1]), 0.0)
    cross = np.where(use, w * (src[..., 0] * dst[..., 1] - src[..., 1] * dst[..., 0]), 0.0)
    return rotation_from_sums(dot.sum(-1), cross.sum(-1))
