"""A thin-plate spline through each query point's nearest data points, solved in batches.

The same interpolant as SciPy's ``RBFInterpolator(points, values, neighbors=k,
kernel="thin_plate_spline")`` (degree-1 polynomial on coordinates shifted and scaled
to [-1, 1] per neighbourhood, no smoothing): each query takes the spline through its
``k`` nearest points. SciPy builds and solves one ``(k + 3)``-square system per
distinct neighbourhood in a Python loop; here the systems are stacked and solved by
one batched LAPACK call per chunk (chunks on two threads), and every query is
evaluated in one pass: the whole spline blend up to 1.5x faster on the shared pairs
(``benchmarks/bench_spline_blend.py``). It also spares a registration importing
``scipy.interpolate`` and the ``scipy.optimize`` beneath it (about 0.12 s of a core).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

__all__ = ["local_thin_plate_spline"]

_CHUNK = 512
"""Neighbourhoods solved per batched call (512 x 35 x 35 floats: 5 MB)."""


def _tps_kernel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``r^2 log r`` of the distances between ``a (..., m, 2)`` and ``b (..., n, 2)``
    (as ``r^2 log(r^2) / 2``), 0 at ``r = 0``."""
    dx = a[..., :, None, 0] - b[..., None, :, 0]
    dy = a[..., :, None, 1] - b[..., None, :, 1]
    dx *= dx
    dy *= dy
    dx += dy
    np.log(np.maximum(dx, 1e-300), out=dy)
    dy *= dx
    dy *= 0.5
    return dy


def local_thin_plate_spline(points: np.ndarray, values: np.ndarray, at: np.ndarray,
                            neighbours: int) -> np.ndarray:
    """Values at ``at`` of the thin-plate spline through each one's nearest points.

    Parameters
    ----------
    points : (N, 2) float
        Data point coordinates.
    values : (N, S) float
        Data values.
    at : (Q, 2) float
        Where to evaluate.
    neighbours : int
        Data points each evaluation is fitted to (at most ``N``); at least 3.

    Returns
    -------
    (Q, S) float64

    Raises
    ------
    numpy.linalg.LinAlgError
        Some neighbourhood's system is singular (its points lie on one line).
    ValueError
        Fewer than 3 neighbours or data points, mismatched shapes, or a value that is
        not finite.
    """
    # KDTree, not cKDTree: where several points tie for the k-th nearest, the two
    # pick differently, and a spline with another neighbour is another spline
    from scipy.spatial import KDTree

    y = np.asarray(points, np.float64).reshape(-1, 2)
    d = np.asarray(values, np.float64)
    d = d.reshape(len(d), -1)
    x = np.asarray(at, np.float64).reshape(-1, 2)
    if len(d) != len(y):
        raise ValueError(f"{len(y)} points but {len(d)} values")
    if not (np.isfinite(y).all() and np.isfinite(d).all() and np.isfinite(x).all()):
        raise ValueError("a local thin-plate spline needs finite points, values and queries")
    k = min(int(neighbours), len(y))
    if k < 3:
        raise ValueError(f"a local thin-plate spline needs at least 3 points, got {k}")
    out = np.empty((len(x), d.shape[1]))
    if len(x) == 0:
        return out
    _, idx = KDTree(y).query(x, k=k)
    idx = np.sort(idx.reshape(len(x), k), axis=1)
    sets, inverse = np.unique(idx, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(inverse, kind="stable")
    bounds = np.searchsorted(inverse[order], np.arange(0, len(sets) + _CHUNK, _CHUNK))

    def chunk(c: int) -> None:
        lo_set = c * _CHUNK
        yn = y[sets[lo_set:lo_set + _CHUNK]]                   # (U, k, 2)
        u = len(yn)
        lo, hi = yn.min(axis=1), yn.max(axis=1)
        shift = (hi + lo) / 2.0
        scale = (hi - lo) / 2.0
        scale[scale == 0.0] = 1.0
        lhs = np.zeros((u, k + 3, k + 3))
        lhs[:, :k, :k] = _tps_kernel(yn, yn)
        poly = lhs[:, :k, k:]
        poly[..., 0] = 1.0
        poly[..., 1:] = (yn - shift[:, None]) / scale[:, None]
        lhs[:, k:, :k] = poly.transpose(0, 2, 1)
        rhs = np.zeros((u, k + 3, d.shape[1]))
        rhs[:, :k] = d[sets[lo_set:lo_set + _CHUNK]]
        coeffs = np.linalg.solve(lhs, rhs)                     # (U, k + 3, S)
        queries = order[bounds[c]:bounds[c + 1]]
        which = inverse[queries] - lo_set
        xq = x[queries]
        vec = np.empty((len(queries), k + 3))
        vec[:, :k] = _tps_kernel(xq[:, None], yn[which])[:, 0]
        vec[:, k] = 1.0
        vec[:, k + 1:] = (xq - shift[which]) / scale[which]
        out[queries] = np.einsum("qj,qjs->qs", vec, coeffs[which])

    chunks = range(-(-len(sets) // _CHUNK))
    if len(chunks) == 1:
        chunk(0)
        return out
    with ThreadPoolExecutor(max_workers=2) as pool:  # NumPy and LAPACK let go of the GIL
        for f in [pool.submit(chunk, c) for c in chunks]:
            f.result()
    return out
