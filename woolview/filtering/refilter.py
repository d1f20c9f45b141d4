"""A second ARAP filter round over the matches the first one pruned.

The ARAP filter (:mod:`woolview.filtering.arap`) judges a match by its ``k`` nearest
matches. A flap that slid far, with a handful of matches among the many of the wool
around it that stayed, breaks the rigidity of every graph edge to that wool, and the
filter prunes it whole. Filtering the pruned matches again, on their own, keeps those
that are rigid among themselves; they are taken back. On fleece03/01, where a flap slid
90-150 px, 29 of the 62 pruned matches come back, among them the flap's.

A group needs its members near one another. Where the first round pruned only a handful
of matches scattered over the fleece, their nearest pruned matches lie many hundred
pixels away, and over such lengths almost any set of motions passes for rigid: on
generated pairs at the rig's 2464 x 1028 a second round took back 8-10 of 10-19 pruned
matches, among them wrong ones in removed wool that then kept a part of it. So a pruned
match is judged again only when its ``k`` nearest pruned matches lie within ``reach``
times the median distance from a match to its ``k``-th nearest match.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..core.errors import TooFewMatchesError
from ..core.progress import CancelArg
from .arap import arap_filter

__all__ = ["refilter_pruned"]


def refilter_pruned(
    before_xy: np.ndarray,
    after_xy: np.ndarray,
    inliers: np.ndarray,
    *,
    k: int,
    tau: float,
    rounds: int = 1,
    reach: float = 24.0,
    cancel: CancelArg = None,
) -> np.ndarray:
    """``inliers`` with the pruned matches that a filter of the pruned alone keeps.

    Parameters
    ----------
    before_xy, after_xy : (N, 2) float
        The putative matches.
    inliers : (N,) bool
        The ARAP filter's verdict on them.
    k, tau : int, float
        The ARAP filter's settings, used again on the pruned matches.
    rounds : int
        Times the matches still pruned are filtered again (0: ``inliers`` as given).
        A round that keeps nothing, or leaves fewer than ``k + 1`` distinct pruned
        positions, ends them.
    reach : float
        A pruned match is judged again only when its ``k``-th nearest pruned match (in
        the before photo) lies within ``reach`` times the median distance from a match
        to its ``k``-th nearest match; 0 judges every pruned match. The default is
        ``FilterConfig.pruned_reach``'s.
    cancel : CancelToken or callable, optional

    Returns
    -------
    (N,) bool
        A superset of ``inliers``.
    """
    b = np.asarray(before_xy, np.float64)
    a = np.asarray(after_xy, np.float64)
    out = np.asarray(inliers, bool).copy()
    if out.shape != (len(b),) or a.shape != b.shape:
        raise ValueError(f"before_xy {b.shape}, after_xy {a.shape} and inliers {out.shape} "
                         "must describe the same matches")
    limit = np.inf
    if reach > 0 and rounds > 0 and len(b) > k:
        limit = reach * float(np.median(cKDTree(b).query(b, k=k + 1)[0][:, k]))
    for _ in range(rounds):
        rest = np.nonzero(~out)[0]
        if len(rest) < k + 1:
            break
        if np.isfinite(limit):
            rest = rest[cKDTree(b[rest]).query(b[rest], k=k + 1)[0][:, k] <= limit]
            if len(rest) < k + 1:
                break
        try:
            again = arap_filter(b[rest], a[rest], k=k, tau=tau, cancel=cancel)
        except TooFewMatchesError:  # too few distinct positions among the pruned
            break
        if not again.converged or not again.inliers.any():
            break
        out[rest[again.inliers]] = True
    return out
