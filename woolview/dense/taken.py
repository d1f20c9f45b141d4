"""After wool that other wool has matched already.

One place of the after photo cannot show two places of the before photo. A match
whose after place is surrounded by correspondences that all come from before wool
far from its own claims wool that is taken: on removed wool, which has no true
match, the dense stage's wrong matches land there.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["TAKEN_COUNT", "taken_by_others", "taken_elsewhere"]

TAKEN_COUNT = 8
"""Correspondences nearest to an after place that must all lie near it, and all come
from before wool far from the match's own, for that place to count as taken."""


def taken_elsewhere(before_xy: np.ndarray, after_xy: np.ndarray, taken_before: np.ndarray,
                    taken_after: np.ndarray, radius: float) -> np.ndarray:
    """Whether each match's after place is taken by other wool's correspondences.

    Parameters
    ----------
    before_xy, after_xy : (N, 2)
        The matches judged.
    taken_before, taken_after : (M, 2)
        Correspondences found so far (not including the judged matches).
    radius : float
        A match's place is taken when the :data:`TAKEN_COUNT` ``taken_after`` nearest
        to its ``after_xy`` all lie within ``radius`` of it and their ``taken_before``
        all lie more than ``2 * radius`` from its ``before_xy``.

    Returns
    -------
    (N,) bool
    """
    before_xy = np.asarray(before_xy, np.float64).reshape(-1, 2)
    if len(taken_after) < TAKEN_COUNT or len(before_xy) == 0:
        return np.zeros(len(before_xy), bool)
    d, j = cKDTree(taken_after).query(after_xy, k=TAKEN_COUNT)
    far = np.linalg.norm(np.asarray(taken_before)[j] - before_xy[:, None, :], axis=2)
    return ((d <= radius) & (far > 2.0 * radius)).all(axis=1)


def taken_by_others(before_xy: np.ndarray, after_xy: np.ndarray, radius: float) -> np.ndarray:
    """:func:`taken_elsewhere` of each match of a set against the others of the set."""
    before_xy = np.asarray(before_xy, np.float64).reshape(-1, 2)
    after_xy = np.asarray(after_xy, np.float64).reshape(-1, 2)
    n = len(before_xy)
    if n <= TAKEN_COUNT:
        return np.zeros(n, bool)
    d, j = cKDTree(after_xy).query(after_xy, k=TAKEN_COUNT + 1)
    far = np.linalg.norm(before_xy[j] - before_xy[:, None, :], axis=2) > 2.0 * radius
    # the match itself is among its own nearest (its before wool is never far from itself)
    others = j != np.arange(n)[:, None]
    hits = (d <= radius) & far & others
    return hits.sum(axis=1) >= TAKEN_COUNT
