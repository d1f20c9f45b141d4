"""Descriptor matching with Lowe's ratio test, optionally mutual.

Float descriptors are searched exactly (squared distances from one matrix product per
block of queries) up to :data:`EXACT_MAX_PAIRS` query-train pairs, and with FLANN's
randomised kd-trees above that. What an approximate search finds depends on its forest,
built from the whole train set, so a few keypoints more or less at the fleece's edge
change the neighbours it finds across the photo (it misses the true nearest neighbour of
about a quarter of the queries of a rig photo); a query's exact neighbours change only
when a descriptor nearer than them comes or goes (``benchmarks/bench_match.py``).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from ..core.types import Features, Matches


EXACT_MAX_PAIRS = 200_000_000
"""Largest ``len(query) * len(train)`` searched exactly by the ``auto`` matcher (14,000
descriptors a photo; a 2464 x 1028 pair detected at 1280 px has about 7,000)."""

_EXACT_BLOCK = 256
"""Queries per matrix product of :func:`_exact_knn` (256 x 7,000 floats: 7 MB)."""

MATCHERS = ("auto", "exact", "flann")


def _knn(query: Features, train: Features, k: int = 2, seed: int = 0,
         matcher: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """Indices and distances of the ``k`` nearest train descriptors per query.

    Binary descriptors are compared exhaustively (Hamming). Float descriptors with
    ``matcher="exact"`` (or ``"auto"`` up to :data:`EXACT_MAX_PAIRS` pairs) go
    through :func:`_exact_knn`; otherwise through FLANN's randomised kd-trees, seeded through
    OpenCV's generator so that a run repeats exactly. From :data:`_SPLIT_QUERIES`
    queries on, the two halves of the queries are searched on two threads, each in
    a forest built from the same seed (OpenCV's generator is per thread): the same
    forest, so the same neighbours as one search of all, in 0.1 s instead of 0.17 s
    for 7,000 SIFT descriptors of a 2464 x 1028 photo.
    """
    if matcher not in MATCHERS:
        raise ValueError(f"unknown matcher {matcher!r}; choose one of {', '.join(MATCHERS)}")
    n = len(query)
    idx = np.full((n, k), -1, dtype=np.int64)
    dist = np.full((n, k), np.inf)
    if n == 0 or len(train) < k:
        return idx, dist
    if not query.binary and (matcher == "exact" or (
            matcher == "auto" and n * len(train) <= EXACT_MAX_PAIRS)):
        return _exact_knn(query.descriptors, train.descriptors, k)
    cv2.setRNGSeed(seed)
    if query.binary:
        knn = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(query.descriptors, train.descriptors, k=k)
    elif n < _SPLIT_QUERIES:
        knn = _flann_knn(query.descriptors, train.descriptors, k, seed)
    else:
        half = n // 2
        with ThreadPoolExecutor(max_workers=2) as pool:
            parts = [pool.submit(_flann_knn, q, train.descriptors, k, seed)
                     for q in (query.descriptors[:half], query.descriptors[half:])]
            first, second = (p.result() for p in parts)
        knn = [*first, *(_shifted(row, half) for row in second)]
    for row in knn:
        if len(row) < k:
            continue
        q = row[0].queryIdx
        idx[q] = [m.trainIdx for m in row]
        dist[q] = [m.distance for m in row]
    return idx, dist


def _exact_knn(query: np.ndarray, train: np.ndarray, k: int
               ) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` nearest ``train`` rows of each ``query`` row (L2), exactly.

    Squared distances ``|q|^2 + |t|^2 - 2 q.t`` come from one float32 matrix product
    per :data:`_EXACT_BLOCK` queries (``|q|^2`` is the same along a row, so it is added
    to the chosen distances only); the nearest is taken out and the next found, ``k``
    times. Ties go to the lowest train index. For SIFT descriptors (integers below
    256, 128 of them) every term is an integer below 2^24, so the float32 distances
    are exact. From two blocks on, the first and second half of the blocks are
    searched on two threads (the products and the reductions let go of the GIL):
    the same blocks, so the same neighbours, in 0.08 instead of 0.17 s for two
    photos' 7,000 SIFT descriptors.
    """
    q = np.ascontiguousarray(query, dtype=np.float32)
    t = np.ascontiguousarray(train, dtype=np.float32)
    n = len(q)
    idx = np.empty((n, k), dtype=np.int64)
    dist = np.empty((n, k))
    q_sq = np.einsum("ij,ij->i", q, q)
    t_sq = np.einsum("ij,ij->i", t, t)
    t_t = np.ascontiguousarray(-2.0 * t.T, dtype=np.float32)

    def search(first: int, last: int) -> None:
        for start in range(first, last, _EXACT_BLOCK):
            stop = min(last, start + _EXACT_BLOCK)
            d = q[start:stop] @ t_t
            d += t_sq[None, :]
            rows = np.arange(stop - start)
            for j in range(k):
                best = d.argmin(axis=1)
                idx[start:stop, j] = best
                dist[start:stop, j] = d[rows, best]
                d[rows, best] = np.inf

    blocks = -(-n // _EXACT_BLOCK)
    if blocks < 2:
        search(0, n)
    else:
        half = (blocks // 2) * _EXACT_BLOCK
        with ThreadPoolExecutor(max_workers=2) as pool:
            for f in [pool.submit(search, 0, half), pool.submit(search, half, n)]:
                f.result()
    dist += q_sq[:, None]
    np.sqrt(np.maximum(dist, 0.0), out=dist)
    return idx, dist


_SPLIT_QUERIES = 2000
"""Float-descriptor queries from which :func:`_knn` searches on two threads (below,
building the second forest costs about what the second thread saves)."""


def _flann_knn(query: np.ndarray, train: np.ndarray, k: int, seed: int) -> list:
    """FLANN's ``k`` nearest ``train`` rows of each ``query`` row, its forest seeded
    on the calling thread."""
    matcher = cv2.FlannBasedMatcher(dict(algorithm=1, trees=4), dict(checks=64))
    cv2.setRNGSeed(seed)
    return matcher.knnMatch(query, train, k=k)


def _shifted(row: list, offset: int) -> list:
    """The matches of a query row searched as part of a slice that starts at ``offset``."""
    for m in row:
        m.queryIdx += offset
    return row


def match_features(
    before: Features,
    after: Features,
    *,
    ratio: float = 0.8,
    mutual: bool = False,
    seed: int = 0,
    matcher: str = "auto",
) -> Matches:
    """Putative before->after matches by Lowe's ratio test.

    Parameters
    ----------
    before, after : Features
    ratio : float
        Keep a match when its distance is below ``ratio`` times the distance to
        the second-nearest descriptor.
    mutual : bool
        Also require that the after keypoint's nearest before descriptor is the
        same keypoint (cross-check).
    seed : int
        Seed of the approximate nearest-neighbour search.
    matcher : {"auto", "exact", "flann"}
        Nearest-neighbour search of float descriptors (see the module docstring):
        ``auto`` is exact up to :data:`EXACT_MAX_PAIRS` query-train pairs.

    Returns
    -------
    Matches
        ``score`` holds the ratio (nearest / second nearest distance), origin "sparse".
    """
    if before.binary != after.binary:
        raise ValueError("cannot match binary against float descriptors")
    idx, dist = _knn(before, after, k=2, seed=seed, matcher=matcher)
    valid = idx[:, 0] >= 0
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(dist[:, 1] > 0, dist[:, 0] / dist[:, 1], 1.0)
    keep = valid & (r < ratio)
    if mutual and keep.any():
        back_idx, _ = _knn(after, before, k=2, seed=seed, matcher=matcher)
        q = np.nonzero(keep)[0]
        keep[q] = back_idx[idx[q, 0], 0] == q
    q = np.nonzero(keep)[0]
    t = idx[q, 0]
    matches = Matches(before.xy[q], after.xy[t], r[q], "sparse")
    return unique_matches(matches)


def unique_matches(matches: Matches, resolution: float = 0.25) -> Matches:
    """Drop matches sharing a before or an after position, keeping the lowest score.

    Detectors emit several keypoints at one position (one per orientation); a
    point matched twice would make a zero-length edge for the rigidity filter.
    """
    if len(matches) == 0:
        return matches
    keep = np.argsort(matches.score, kind="stable")
    for xy in (matches.after_xy, matches.before_xy):
        key = np.round(xy[keep] / resolution).astype(np.int64)
        _, first = np.unique(key[:, 0] * 1_000_003 + key[:, 1], return_index=True)
        keep = keep[np.sort(first)]
    return matches.subset(np.sort(keep))
