"""Seeds for wool the growth cannot reach: wide search, distinctiveness and mutual rigidity.

The greedy growth predicts each point from its nearest inliers, so it follows
wool that deforms smoothly but stops where a flap slid or tore loose and moved
far (often 100 px and more) against the wool around it: the prediction is
outside the search window, and a correct candidate would be rejected anyway
because its neighbours across the tear disagree with it. For the points left
over, :func:`wide_seeds` searches a much wider window around the same
prediction, keeps only distinctive best candidates (Lowe's ratio of the best
to the second-best local minimum of the descriptor distance), runs the
rigidity filter of chapter 3 (eq. 3.2) over those candidates *alone*, so that
a flap's matches are judged by each other and not by the wool across the tear,
and finally asks the MLP about each survivor with its ``k`` nearest fellow
survivors as neighbours. What passes joins the inlier set and the growth
resumes from it.

Most points left over lie on removed wool, which has no true match. Their
wrong candidates land on kept after wool, and a few of them can agree with
one another by chance. But that after wool is usually matched already, from
before wool far away, and one place of the after photo cannot show two places
of the before photo: a seed is dropped when the :data:`~woolview.dense.taken.TAKEN_COUNT`
correspondences nearest to its after place all lie within ``taken_px`` of it
and all come from before wool more than ``2 * taken_px`` from its own. A flap
that slid far is matched by no one yet, and the few matches of the wool beside
its edge do not make that count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..core.progress import CancelArg
from ..filtering import arap_filter
from .candidates import distinctive, search_candidates
from .descriptors import DescriptorField
from .features import input_vector
from .model import Classifier
from .taken import taken_elsewhere

__all__ = ["SeedResult", "spread_out", "wide_seeds"]


@dataclass
class SeedResult:
    """Seeds found by :func:`wide_seeds`.

    Attributes
    ----------
    index : (S,) intp
        Rows of the points given to :func:`wide_seeds`.
    after_xy : (S, 2) float64
    prob : (S,) float64
        MLP inlier probability against the fellow seeds.
    inputs : (S, k + 1) float32
        The MLP inputs.
    searched, distinctive, rigid : int
        Points searched, passing the ratio test, passing the rigidity filter.
    taken : int
        Seeds the MLP accepted that were dropped because their after place was taken.
    """

    index: np.ndarray
    after_xy: np.ndarray
    prob: np.ndarray
    inputs: np.ndarray
    searched: int
    distinctive: int
    rigid: int
    taken: int = 0


def spread_out(points: np.ndarray, spacing: float) -> np.ndarray:
    """Indices of at most one point per ``spacing`` x ``spacing`` cell (the first one)."""
    if len(points) == 0:
        return np.zeros(0, np.intp)
    cell = np.floor(np.asarray(points, np.float64) / float(spacing)).astype(np.int64)
    _, first = np.unique(cell, axis=0, return_index=True)
    return np.sort(first)


def _empty(k: int, searched: int = 0, distinctive: int = 0, rigid: int = 0) -> SeedResult:
    return SeedResult(np.zeros(0, np.intp), np.zeros((0, 2)), np.zeros(0),
                      np.zeros((0, k + 1), np.float32), searched, distinctive, rigid)


def wide_seeds(
    field: DescriptorField,
    desc: np.ndarray,
    points: np.ndarray,
    centres: np.ndarray,
    allowed: np.ndarray,
    weights: Classifier,
    *,
    radius: int,
    step: int,
    ratio: float,
    filter_k: int,
    tau: float,
    k: int,
    threshold: float,
    residual_scale: float,
    trim: int = 1,
    taken: tuple[np.ndarray, np.ndarray] | None = None,
    taken_px: float = 0.0,
    cancel: CancelArg = None,
) -> SeedResult:
    """Mutually consistent distinctive matches of ``points`` found in a wide window.

    Parameters
    ----------
    field : DescriptorField
        Of the after image.
    desc : (N, 128)
        Descriptors of ``points``.
    points : (N, 2)
        Before positions.
    centres : (N, 2)
        Predicted after positions (window centres).
    allowed : (H, W) bool
        After pixels a match may lie on.
    weights : MLPWeights or MLPEnsemble
    radius, step : int
        Half-width and spacing of the wide window, px.
    ratio : float
        Keep a point when its best distance is below ``ratio`` times the
        second-best local minimum's (a point with one local minimum passes; 1 keeps
        every point: :func:`woolview.dense.candidates.distinctive`).
    filter_k, tau : int, float
        Rigidity filter over the distinctive candidates alone (eq. 3.2); ``tau``
        0 leaves it out, as it does the growth's post filter.
    k, threshold, residual_scale, trim
        MLP neighbours (the nearest fellow survivors), acceptance threshold and
        input settings (as in the growth).
    taken : ((M, 2), (M, 2)) arrays, optional
        Before and after positions of the correspondences found so far.
    taken_px : float
        A seed is dropped when the :data:`~woolview.dense.taken.TAKEN_COUNT` ``taken`` after positions
        nearest to its after place all lie within ``taken_px`` of it and their before
        positions all lie more than ``2 * taken_px`` from its own (0: none is).
    cancel : CancelToken or callable, optional

    Returns
    -------
    SeedResult
    """
    n = len(points)
    if n <= max(filter_k, k):
        return _empty(k, n)
    xy, e = search_candidates(field, desc, centres, allowed, radius=radius, step=step, keep=2,
                              refine=True)
    sel = np.flatnonzero(distinctive(e, np.zeros(len(e), np.intp), ratio))
    if len(sel) <= max(filter_k, k):
        return _empty(k, n, len(sel))
    b = np.asarray(points, np.float64)[sel]
    a = xy[sel, 0].astype(np.float64)
    keep = (arap_filter(b, a, k=filter_k, tau=tau, cancel=cancel).inliers if tau > 0
            else np.ones(len(sel), bool))
    n_distinctive = len(sel)
    sel, b, a = sel[keep], b[keep], a[keep]
    if len(sel) <= k:
        return _empty(k, n, n_distinctive, len(sel))
    _, nb = cKDTree(b).query(b, k=k + 1)
    nb = nb[:, 1:]
    x = input_vector(e[sel, 0], b, a, b[nb], a[nb], residual_scale, trim)
    prob = weights.predict_proba(x)
    ok = prob >= threshold
    n_taken = 0
    if taken is not None and taken_px > 0 and ok.any():
        elsewhere = taken_elsewhere(b[ok], a[ok], taken[0], taken[1], taken_px)
        ok[ok] = ~elsewhere
        n_taken = int(elsewhere.sum())
    return SeedResult(sel[ok], a[ok], prob[ok].astype(np.float64), x[ok], n, n_distinctive,
                      len(sel), n_taken)
