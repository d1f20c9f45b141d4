"""The MLP input of one correspondence (thesis eq. 4.1-4.3).

For a correspondence ``d1 -> d2`` and the ``k`` neighbour correspondences
``N1_j -> N2_j`` (inlier matches at inference, colour markers in training), the
graph of offsets ``N1_j - d1`` in the before image is copied onto the after
image as ``N2_j - d2``. The rotation ``R`` that best aligns the after offsets to
the before offsets is the 2-D Kabsch solution; the geometric residual of
neighbour ``j`` is

    e_j = || (N1_j - d1) - R (N2_j - d2) ||          (eq. 4.3)

and the residuals are ordered from the nearest neighbour (in the before image)
to the farthest. The MLP sees ``[e_SIFT, x_1, ..., x_k]`` with the
scale-normalised residuals

    x_j = e_j / (e_j + ||N1_j - d1|| + c0)

which lie in ``[0, 1)`` (bounded inputs keep the MLP from extrapolating to
residuals larger than any seen in training). ``c0`` (``residual_scale``, px)
acts as a noise floor: with far neighbours (the
markers used in training are ~100 px apart) small ``x_j`` are the relative
residual (strain), with near ones (a dense set of inliers) small absolute residuals
(match noise of a pixel or two) stay small instead of being blown up by tiny
distances. :func:`input_vector` is the one feature function of training and
inference.
"""

from __future__ import annotations

import numpy as np

from ..core.geometry import best_rotation

__all__ = ["RESIDUAL_SCALE", "input_vector", "neighbour_residuals"]

RESIDUAL_SCALE = 12.0
"""Default ``c0`` of the residual normalisation, px (full-resolution rig images)."""


def neighbour_residuals(d1: np.ndarray, d2: np.ndarray, n1: np.ndarray, n2: np.ndarray,
                        trim: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Geometric residuals of eq. 4.3, ordered nearest neighbour first.

    Parameters
    ----------
    d1, d2 : (..., 2)
        The correspondence: before and after position.
    n1, n2 : (..., k, 2)
        Its neighbours' before and after positions (same order in both).
    trim : int
        Re-fit the rotation without the ``trim`` worst neighbours of the first
        fit (a trimmed Kabsch fit; only while at least 2 neighbours remain), so
        that one wrong neighbour leaves the other residuals small instead of
        rotating the whole graph; the residuals of all ``k`` neighbours are
        returned.

    Returns
    -------
    residuals : (..., k) float64
        ``||(N1_j - d1) - R (N2_j - d2)||`` with ``R`` the Kabsch rotation of
        the after offsets onto the before offsets, sorted by ``||N1_j - d1||``.
    distances : (..., k) float64
        ``||N1_j - d1||`` in the same order.
    """
    a = np.asarray(n1, np.float64) - np.asarray(d1, np.float64)[..., None, :]
    b = np.asarray(n2, np.float64) - np.asarray(d2, np.float64)[..., None, :]
    dist = np.sqrt((a**2).sum(-1))
    order = np.argsort(dist, axis=-1, kind="stable")
    a = np.take_along_axis(a, order[..., None], -2)
    b = np.take_along_axis(b, order[..., None], -2)
    dist = np.take_along_axis(dist, order, -1)
    rot = best_rotation(b, a)
    res = np.sqrt(((a - np.einsum("...ij,...kj->...ki", rot, b)) ** 2).sum(-1))
    k = a.shape[-2]
    trim = min(int(trim), k - 2)
    if trim > 0:
        worst = np.argsort(-res, axis=-1, kind="stable")[..., :trim]
        use = np.ones(res.shape, bool)
        np.put_along_axis(use, worst, False, -1)
        rot = best_rotation(b, a, valid=use)
        res = np.sqrt(((a - np.einsum("...ij,...kj->...ki", rot, b)) ** 2).sum(-1))
    return res, dist


def input_vector(e_sift: np.ndarray, d1: np.ndarray, d2: np.ndarray, n1: np.ndarray,
                 n2: np.ndarray, residual_scale: float = RESIDUAL_SCALE, trim: int = 1
                 ) -> np.ndarray:
    """The MLP input ``[e_SIFT, x_1 .. x_k]`` (see the module docstring).

    Parameters
    ----------
    e_sift : (...,)
        Descriptor distance ``||f1 - f2||`` (eq. 4.1) of unit-length descriptors.
    d1, d2 : (..., 2)
    n1, n2 : (..., k, 2)
    residual_scale : float
        ``c0`` in px.
    trim : int
        See :func:`neighbour_residuals`.

    Returns
    -------
    (..., k + 1) float32
    """
    res, dist = neighbour_residuals(d1, d2, n1, n2, trim)
    x = res / (res + dist + float(residual_scale))
    return np.concatenate([np.asarray(e_sift, np.float64)[..., None], x], -1).astype(np.float32)
