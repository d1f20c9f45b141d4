"""Compiled loops of the windowed descriptor search (numba, cached on disk).

The search compares one before descriptor with the descriptors of every position
of a window in the after image. Built with numpy, every position's 128 values are
gathered into a temporary ``(B, P, 128)`` array, normalised and dotted: memory
traffic, not arithmetic, set the time (7 s of a 2464 x 1028 pair's 11 s dense
stage). Here each position's descriptor is built, normalised (Lowe's clip
included) and dotted in registers, with the same float32 arithmetic as
:func:`woolview.dense.descriptors.describe`, so the distances agree with it to
float32 rounding. The before descriptors are shared out among numba's threads
(``prange``, :data:`CHUNK` rows at a time through :func:`search`;
``NUMBA_NUM_THREADS``, all cores unless set): each row is computed as on one
thread, so the distances are the same bits however many threads run.
"""

from __future__ import annotations

import threading

import numpy as np
from numba import njit, parallel_chunksize, prange

CLIP = np.float32(0.2)
"""Lowe's clipping threshold (:data:`woolview.dense.descriptors.CLIP`)."""

CHUNK = 16
"""Rows of :func:`window_distances` a thread takes at a time, as threads come free: a
row whose window lies off the fleece costs next to nothing, so equal shares of the rows
are not equal work."""

_SEARCH_LOCK = threading.Lock()


@njit(cache=True, nogil=True, parallel=True, fastmath={"reassoc", "contract", "arcp", "nsz"})
def window_distances(channels, offsets, cell_weight, desc, centres, window, allowed):
    """``||f1 - f2||`` of each before descriptor against every position of its window.

    Parameters
    ----------
    channels : (H, W, 8) float32
        Orientation channels of the after image (``DescriptorField.channels``).
    offsets : (16, 2) int64
        Cell-centre offsets; ``cell_weight`` : (16,) float32 their Gaussian weights.
    desc : (B, 128) float32
        Unit before descriptors.
    centres : (B, 2) int64
        Window centres ``(x, y)`` in the after image.
    window : (P, 2) int64
        Offsets of the window positions from the centre.
    allowed : (H, W) bool
        After pixels a position may lie on.

    Returns
    -------
    (B, P) float64
        ``inf`` where the position is outside ``allowed`` or its patch holds no gradient.
    """
    h, w = allowed.shape
    nb = desc.shape[0]
    npos = window.shape[0]
    ncell = offsets.shape[0]
    nori = channels.shape[2]
    nd = ncell * nori
    out = np.full((nb, npos), np.inf)
    for b in prange(nb):
        v = np.empty(nd, np.float32)  # one after descriptor, reused along the row
        db = desc[b]
        for p in range(npos):
            x = centres[b, 0] + window[p, 0]
            y = centres[b, 1] + window[p, 1]
            if x < 0 or x >= w or y < 0 or y >= h or not allowed[y, x]:
                continue
            for c in range(ncell):
                cx = x + offsets[c, 0]
                cy = y + offsets[c, 1]
                if cx < 0 or cx >= w or cy < 0 or cy >= h:
                    for o in range(nori):
                        v[c * nori + o] = 0.0
                else:
                    cw = cell_weight[c]
                    for o in range(nori):
                        v[c * nori + o] = channels[cy, cx, o] * cw
            n1 = np.float32(0.0)
            for i in range(nd):
                n1 += v[i] * v[i]
            n1 = np.float32(np.sqrt(n1))
            inv1 = np.float32(1.0) / max(n1, np.float32(1e-12))
            n2 = np.float32(0.0)
            dot = np.float32(0.0)
            for i in range(nd):
                t = min(v[i] * inv1, CLIP)
                n2 += t * t
                dot += t * db[i]
            # the clipped vector renormalised: dot / |t|, and |t / |t||^2 = 1 unless t = 0
            if n2 <= 0.0:
                continue
            dot = dot / max(np.float32(np.sqrt(n2)), np.float32(1e-12))
            d = np.float32(2.0) - np.float32(2.0) * dot
            out[b, p] = np.sqrt(d) if d > 0.0 else 0.0
    return out


def search(channels, offsets, cell_weight, desc, centres, window, allowed):
    """:func:`window_distances` on numba's threads, :data:`CHUNK` rows at a time, one
    call at a time in a process: each call already takes all the threads, and numba's
    fallback thread pool (``workqueue``, where neither TBB nor OpenMP loads) ends the
    process when two threads enter it at once."""
    with _SEARCH_LOCK, parallel_chunksize(CHUNK):
        return window_distances(channels, offsets, cell_weight, desc, centres, window,
                                allowed)


@njit(cache=True, nogil=True)
def orientation_split(mag, bins, n_orient):
    """Gradient magnitude split between the two nearest of ``n_orient`` orientation bins.

    ``bins`` is the gradient angle in bin units (``angle * n_orient / 2 pi``); the
    magnitude goes to ``floor(bins)`` and the next bin, linearly by the fraction,
    as in :func:`woolview.dense.descriptors.descriptor_field`.

    Returns
    -------
    (H, W, n_orient) float32
    """
    h, w = mag.shape
    out = np.zeros((h, w, n_orient), np.float32)
    for y in range(h):
        for x in range(w):
            b = bins[y, x]
            f0 = np.floor(b)
            frac = b - f0
            b0 = int(f0) % n_orient
            b1 = (b0 + 1) % n_orient
            m = mag[y, x]
            out[y, x, b0] += m * (np.float32(1.0) - frac)
            out[y, x, b1] += m * frac
    return out


def load_kernels() -> None:
    """Load both compiled loops now (from numba's on-disk cache; compiled and cached on
    a first run), for the argument types the dense stage passes them. A fresh process
    pays about 0.45 s of a core for numba at its first call, which a caller with other
    work under way can spend on another thread beforehand."""
    plane = np.zeros((4, 4), np.float32)
    orientation_split(plane, plane, 8)
    search(np.zeros((4, 4, 8), np.float32), np.zeros((16, 2), np.int64),
           np.zeros(16, np.float32), np.zeros((1, 128), np.float32),
           np.zeros((1, 2), np.int64), np.zeros((1, 2), np.int64), np.zeros((4, 4), np.bool_))
