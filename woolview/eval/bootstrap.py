"""How sure a pooled marker figure is: the pairs drawn again with replacement.

The markers of one pair share its pins, its photos and its pull, so their errors rise
and fall together; drawing markers one by one would make a pooled figure look surer
than it is. :func:`pair_bootstrap` draws whole pairs (a cluster bootstrap): each draw
pools the markers of as many pairs as there are, picked with replacement, and takes
the median or a percentile of their finite errors. :func:`paired_difference` draws the
same pairs for two methods, so that what the pairs share cancels out of the change.
"""

from __future__ import annotations

import numpy as np

__all__ = ["DRAWS", "LEVEL", "interval", "pair_bootstrap", "pair_draws", "paired_difference"]

DRAWS = 2000
"""Draws of the pairs per figure."""
LEVEL = 0.95
"""Share of the draws an interval holds."""


def pair_draws(n_pairs: int, draws: int = DRAWS, seed: int = 0) -> np.ndarray:
    """(draws, n_pairs) int: pair indices drawn with replacement, the same for a seed."""
    if n_pairs < 1:
        raise ValueError("no pairs to draw from")
    return np.random.default_rng(seed).integers(0, n_pairs, (draws, n_pairs))


def _pooled(values: list[np.ndarray], draws: np.ndarray, q: float) -> np.ndarray:
    """(draws,) the ``q``-th percentile of the finite values of each draw's pairs (NaN for a
    draw without any), interpolated linearly as :func:`numpy.percentile` does."""
    width = max((len(v) for v in values), default=0)
    padded = np.full((len(values), max(width, 1)), np.inf)
    for i, v in enumerate(values):
        padded[i, : len(v)] = v
    padded[~np.isfinite(padded)] = np.inf
    counts = np.isfinite(padded).sum(axis=1)[draws].sum(axis=1)
    ranked = np.sort(padded[draws].reshape(len(draws), -1), axis=1)  # the missing ones last
    at = q / 100.0 * np.maximum(counts - 1, 0)
    lo = np.floor(at).astype(np.int64)
    hi = np.minimum(lo + 1, np.maximum(counts - 1, 0))
    rows = np.arange(len(draws))
    a, b = ranked[rows, lo], ranked[rows, hi]
    with np.errstate(invalid="ignore"):
        out = a + (b - a) * (at - lo)
    out[hi == lo] = a[hi == lo]
    out[counts == 0] = np.nan
    return out


def interval(samples: np.ndarray, level: float = LEVEL) -> tuple[float, float]:
    """The central ``level`` interval of the finite ``samples`` (NaN, NaN without any)."""
    s = np.asarray(samples, np.float64)
    s = s[np.isfinite(s)]
    if s.size == 0:
        return float("nan"), float("nan")
    lo, hi = np.percentile(s, [50 * (1 - level), 50 * (1 + level)])
    return float(lo), float(hi)


def pair_bootstrap(values: list[np.ndarray], q: float = 50.0, *, draws: int = DRAWS,
                   seed: int = 0, level: float = LEVEL) -> tuple[float, float]:
    """Interval of the pooled ``q``-th percentile of ``values`` (one array per pair).

    Parameters
    ----------
    values : list of (N_i,) arrays
        Per pair, the errors of its markers (NaN: unscored, left out as in the
        pooled figures).
    q : float
        50 for the median, 90 for the p90.
    draws, seed, level
        See :data:`DRAWS` and :data:`LEVEL`; the same seed gives the same interval.

    Returns
    -------
    (low, high) : the interval holding ``level`` of the draws' figures.
    """
    return interval(_pooled(values, pair_draws(len(values), draws, seed), q), level)


def paired_difference(values: list[np.ndarray], reference: list[np.ndarray], q: float = 50.0,
                      *, draws: int = DRAWS, seed: int = 0, level: float = LEVEL
                      ) -> tuple[float, float]:
    """Interval of (pooled ``q``-th percentile of ``values``) minus (that of ``reference``),
    the same pairs drawn for both (``values[i]`` and ``reference[i]``: one pair's markers
    under two methods)."""
    if len(values) != len(reference):
        raise ValueError(f"{len(values)} pairs against {len(reference)} of the reference")
    picks = pair_draws(len(values), draws, seed)
    return interval(_pooled(values, picks, q) - _pooled(reference, picks, q), level)
