"""Before -> after correspondences between detected markers (the real-data ground truth).

A marker seen in the before image and again in the after image gives one true
correspondence; a marker seen before but not after sat on wool that was removed
(or is now hidden). Skirting drags the remaining wool around non-rigidly, by 100 px
and more on this rig, so matching goes in three steps:

1. a rough global transform from the markers themselves: the translation most
   same-colour pairs agree on, then a robust (Cauchy-weighted) affine fit;
2. candidate pairs (colours that can be confused under the rig light are allowed,
   at a cost) scored by how well their displacement agrees with the candidates of
   neighbouring markers, and assigned one-to-one (Hungarian);
3. refinement: each marker's after position is predicted from the displacements
   of its matched neighbours; matches far from their prediction are dropped (worst
   first), unmatched markers near their prediction are added, within a gate.

Before markers left unmatched are ``removed``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from ..core.tables import MarkerTable
from .detect import COLOURS, Markers

TRANSFORMS = ("affine", "similarity", "translation", "none")
"""Rough global transforms :func:`match_markers` can fit."""

# Classes whose heads can look alike under the rig light (exposure, tilt): a match
# across them costs this many pixels instead of being forbidden.
_CONFUSABLE: dict[frozenset[str], float] = {
    frozenset(("pink", "white")): 10.0,
    frozenset(("white", "yellow")): 15.0,
    frozenset(("pink", "red")): 15.0,
    frozenset(("orange", "yellow")): 10.0,
    frozenset(("orange", "red")): 20.0,
    frozenset(("blue", "navy")): 10.0,
    frozenset(("purple", "red")): 20.0,
    frozenset(("purple", "navy")): 20.0,
    frozenset(("green", "navy")): 20.0,
    frozenset(("green", "blue")): 20.0,
    frozenset(("blue", "purple")): 20.0,
}


@dataclass
class MarkerCorrespondences:
    """Ground-truth correspondences between the markers of a before and an after image.

    One row per before marker.

    Attributes
    ----------
    before_xy : (N, 2) float64
        Marker positions in the before image, ``(x, y)``.
    after_xy : (N, 2) float64
        The same markers in the after image; NaN rows for removed markers.
    colour : (N,) str
        Colour class (of the before detection).
    removed : (N,) bool
        Seen before but not matched after: the wool under it was removed or hidden.
    after_unmatched : (K,) int
        Indices into ``after`` of after markers that match no before marker.
    before_index, after_index : (N,) int
        Row of each correspondence in ``before`` and in ``after`` (-1 when removed).
    transform : (2, 3) float64
        The rough global before -> after transform used for matching.
    before, after : Markers or None
        The detections that were matched.
    """

    before_xy: np.ndarray
    after_xy: np.ndarray
    colour: np.ndarray
    removed: np.ndarray
    after_unmatched: np.ndarray
    before_index: np.ndarray = field(default=None)  # type: ignore[assignment]
    after_index: np.ndarray = field(default=None)  # type: ignore[assignment]
    transform: np.ndarray = field(default_factory=lambda: np.eye(2, 3))
    before: Markers | None = None
    after: Markers | None = None

    def __post_init__(self) -> None:
        self.before_xy = np.asarray(self.before_xy, np.float64).reshape(-1, 2)
        self.after_xy = np.asarray(self.after_xy, np.float64).reshape(-1, 2)
        n = len(self.before_xy)
        self.colour = np.asarray(self.colour, dtype="<U8").reshape(-1)
        self.removed = np.asarray(self.removed, bool).reshape(-1)
        self.after_unmatched = np.asarray(self.after_unmatched, np.int64).reshape(-1)
        if self.before_index is None:
            self.before_index = np.arange(n)
        self.before_index = np.asarray(self.before_index, np.int64).reshape(-1)
        if self.after_index is None:
            self.after_index = np.where(self.removed, -1, np.arange(n))
        self.after_index = np.asarray(self.after_index, np.int64).reshape(-1)
        self.transform = np.asarray(self.transform, np.float64).reshape(2, 3)
        if not (len(self.after_xy) == len(self.colour) == len(self.removed) == n):
            raise ValueError("every correspondence needs before_xy, after_xy, colour and removed")

    def __len__(self) -> int:
        return len(self.before_xy)

    def to_table(self) -> MarkerTable:
        """The markers as an editable :class:`~woolview.core.tables.MarkerTable`."""
        removed = np.asarray(self.removed, bool)
        if self.after is not None:
            after_xy, after_colour = self.after.xy, self.after.colour
            pair = np.where(removed, -1, self.after_index)
        else:
            after_xy = self.after_xy[~removed]
            after_colour = self.colour[~removed]
            pair = np.full(len(removed), -1)
            pair[~removed] = np.arange(int((~removed).sum()))
        return MarkerTable(self.before_xy, self.colour, after_xy, after_colour, pair)

    @classmethod
    def from_table(cls, table: MarkerTable) -> "MarkerCorrespondences":
        """The correspondences of a (hand-edited) marker table, for errors and exports."""
        removed = table.pair < 0
        after_xy = np.full((len(table.pair), 2), np.nan)
        after_xy[~removed] = table.after_xy[table.pair[~removed]]
        unmatched = np.setdiff1d(np.arange(len(table.after_xy)), table.pair[~removed])
        return cls(
            table.before_xy, after_xy, table.before_colour, removed, unmatched,
            np.arange(len(table.pair)), table.pair.copy(), np.eye(2, 3),
            Markers(table.before_xy, table.before_colour),
            Markers(table.after_xy, table.after_colour),
        )

    @property
    def matched(self) -> np.ndarray:
        """Boolean mask of rows seen in both images."""
        return ~self.removed

    @property
    def n_matched(self) -> int:
        return int(self.matched.sum())

    @property
    def n_removed(self) -> int:
        return int(self.removed.sum())

    @property
    def after_colour(self) -> np.ndarray:
        """Colour class of the after detection per row ("" for removed markers)."""
        if self.after is None:
            return np.where(self.removed, "", self.colour)
        return np.where(self.removed, "", self.after.colour[np.maximum(self.after_index, 0)])

    @property
    def displacement(self) -> np.ndarray:
        """``after_xy - before_xy`` per row, NaN for removed markers."""
        return self.after_xy - self.before_xy

    @property
    def displacement_norm(self) -> np.ndarray:
        """Length of the true displacement per row in px, NaN for removed markers."""
        return np.hypot(*self.displacement.T)

    def summary(self) -> dict[str, float | int]:
        """Counts and displacement statistics, for reports."""
        d = self.displacement_norm[self.matched]
        n_after = len(self.after) if self.after is not None else self.n_matched + len(
            self.after_unmatched
        )
        q = np.percentile(d, [50, 90]) if len(d) else np.full(2, np.nan)
        return {
            "n_before": len(self),
            "n_after": n_after,
            "n_matched": self.n_matched,
            "n_removed": self.n_removed,
            "n_after_unmatched": len(self.after_unmatched),
            "disp_mean": float(d.mean()) if len(d) else float("nan"),
            "disp_median": float(q[0]),
            "disp_p90": float(q[1]),
            "disp_max": float(d.max()) if len(d) else float("nan"),
            "n_moved_20px": int((d > 20).sum()),
        }


# ---------------------------------------------------------------------------
# rough transform


def _apply(t: np.ndarray, xy: np.ndarray) -> np.ndarray:
    return xy @ t[:, :2].T + t[:, 2]


def _fit(src: np.ndarray, dst: np.ndarray, kind: str, w: np.ndarray | None = None) -> np.ndarray:
    """Weighted least-squares transform of ``kind`` mapping ``src`` to ``dst``."""
    n = len(src)
    w = np.ones(n) if w is None else w
    t = np.eye(2, 3)
    if n == 0 or kind == "none":
        return t
    sw = np.sqrt(w)[:, None]
    if kind == "translation" or (kind == "similarity" and n < 2) or (kind == "affine" and n < 3):
        t[:, 2] = np.average(dst - src, axis=0, weights=w)
        return t
    if kind == "similarity":
        # x' = a x - b y + tx, y' = b x + a y + ty
        x, y = src[:, 0], src[:, 1]
        rows = np.concatenate([
            np.column_stack([x, -y, np.ones(n), np.zeros(n)]),
            np.column_stack([y, x, np.zeros(n), np.ones(n)]),
        ])
        rhs = np.concatenate([dst[:, 0], dst[:, 1]])
        ww = np.concatenate([sw[:, 0], sw[:, 0]])
        p, *_ = np.linalg.lstsq(rows * ww[:, None], rhs * ww, rcond=None)
        a, b, tx, ty = p
        return np.array([[a, -b, tx], [b, a, ty]])
    design = np.column_stack([src, np.ones(n)])
    p, *_ = np.linalg.lstsq(design * sw, dst * sw, rcond=None)
    return p.T


def _colour_cost(before_colour: np.ndarray, after_colour: np.ndarray) -> np.ndarray:
    """Extra cost in px of matching each before colour to each after colour (inf: never)."""
    names = list(COLOURS)
    lut = np.full((len(names), len(names)), np.inf)
    np.fill_diagonal(lut, 0.0)
    for pair, cost in _CONFUSABLE.items():
        i, j = (names.index(c) for c in sorted(pair))
        lut[i, j] = lut[j, i] = cost
    index = {c: k for k, c in enumerate(names)}
    bi = np.array([index.get(c, -1) for c in before_colour], dtype=int)
    ai = np.array([index.get(c, -1) for c in after_colour], dtype=int)
    cost = lut[bi[:, None], ai[None, :]]
    unknown = (bi[:, None] < 0) | (ai[None, :] < 0)
    same = before_colour[:, None] == after_colour[None, :]
    return np.where(unknown, np.where(same, 0.0, np.inf), cost)


def _vote_translation(
    bxy: np.ndarray, axy: np.ndarray, allowed: np.ndarray, search: float, tol: float
) -> np.ndarray:
    """Translation that brings the most before markers onto an after marker of their colour."""
    bi, ai = np.nonzero(allowed)
    d = axy[ai] - bxy[bi]
    near = np.hypot(*d.T) <= search
    bi, ai, d = bi[near], ai[near], d[near]
    if len(d) == 0:
        return np.zeros(2)
    # each candidate shift is scored by the before markers it explains (once each)
    tree = cKDTree(d)
    best, best_score = np.zeros(2), -1.0
    for k in range(len(d)):
        idx = tree.query_ball_point(d[k], tol)
        score = len(np.unique(bi[idx]))
        if score > best_score:
            best_score, best = score, d[idx].mean(axis=0)
    return best


def estimate_rough_transform(
    before: Markers,
    after: Markers,
    *,
    kind: str = "affine",
    search: float = 250.0,
    tol: float = 12.0,
) -> np.ndarray:
    """Estimate a global before -> after transform from the markers alone.

    A translation is voted for by all same-colour pairs within ``search`` px, then
    the transform of ``kind`` is fitted robustly: nearest same-colour neighbours
    under the current transform, a least-squares fit with Cauchy weights, repeat.

    Returns
    -------
    (2, 3) float64
        ``x_after = T[:, :2] @ x_before + T[:, 2]``.
    """
    if kind not in TRANSFORMS:
        raise ValueError(f"rough_transform must be one of {TRANSFORMS}, not {kind!r}")
    t = np.eye(2, 3)
    if kind == "none" or len(before) == 0 or len(after) == 0:
        return t
    allowed = _colour_cost(before.colour, after.colour) == 0
    t[:, 2] = _vote_translation(before.xy, after.xy, allowed, search, tol)
    scale = 3.0 * tol
    for it in range(8):
        pred = _apply(t, before.xy)
        dist = np.hypot(*(pred[:, None, :] - after.xy[None, :, :]).transpose(2, 0, 1))
        dist = np.where(allowed, dist, np.inf)
        j = np.argmin(dist, axis=1)
        dj = dist[np.arange(len(before)), j]
        ok = dj < scale
        if ok.sum() < 2:
            break
        w = 1.0 / (1.0 + (dj[ok] / tol) ** 2)
        t = _fit(before.xy[ok], after.xy[j[ok]], kind if it > 1 else "translation", w)
        scale = max(2.0 * tol, 0.7 * scale)
    return t


# ---------------------------------------------------------------------------
# assignment


def _optimal_assignment(cost: np.ndarray, miss: np.ndarray) -> np.ndarray:
    """One-to-one assignment of rows to columns minimising the total cost, where
    leaving row ``i`` unassigned costs ``miss[i]`` and non-finite costs are never
    chosen. Returns the column per row, -1 where unassigned.

    Without the explicit "unassigned" option every row would have to be assigned
    (when there are enough columns), and the solver would bend good assignments
    to spare a row with few candidates from an inadmissible one.
    """
    n, m = cost.shape
    match = np.full(n, -1)
    if n == 0 or m == 0:
        return match
    finite = np.isfinite(cost)
    big = 1e6 + 2 * (np.abs(cost[finite]).max() if finite.any() else 0.0) + np.abs(miss).max()
    full = np.full((n, m + n), big)
    full[:, :m] = np.where(finite, cost, big)
    full[np.arange(n), m + np.arange(n)] = miss
    rows, cols = linear_sum_assignment(full)
    real = (cols < m) & finite[rows, np.minimum(cols, m - 1)]
    match[rows[real]] = cols[real]
    return match


def _assign(
    pred: np.ndarray,
    before_colour: np.ndarray,
    after: Markers,
    gate: float | np.ndarray,
    rows_free: np.ndarray | None = None,
    cols_free: np.ndarray | None = None,
) -> np.ndarray:
    """Optimal one-to-one assignment within per-row distance gates.

    Returns ``match`` with the after index per before marker, -1 where none; only
    ``rows_free`` x ``cols_free`` (all by default) take part.
    """
    n, m = len(pred), len(after)
    match = np.full(n, -1)
    rows = np.arange(n) if rows_free is None else np.nonzero(rows_free)[0]
    cols = np.arange(m) if cols_free is None else np.nonzero(cols_free)[0]
    if len(rows) == 0 or len(cols) == 0:
        return match
    g = np.broadcast_to(np.asarray(gate, np.float64), (n,))[rows]
    d = pred[rows][:, None, :] - after.xy[cols][None, :, :]
    cost = np.hypot(d[..., 0], d[..., 1]) + _colour_cost(before_colour[rows], after.colour[cols])
    sub = _optimal_assignment(np.where(cost <= g[:, None], cost, np.inf), g)
    ok = sub >= 0
    match[rows[ok]] = cols[sub[ok]]
    return match


def _neighbour_prediction(
    xy: np.ndarray, base: np.ndarray, match: np.ndarray, after_xy: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """Predicted after position of every before marker from its matched neighbours.

    The prediction is the rough transform plus the inverse-distance weighted
    residual displacement of the ``k`` nearest matched neighbours (a marker's own
    match left out). Also returns the mean distance to those neighbours: the
    further away they are, the less the prediction can be trusted.
    """
    ok = np.nonzero(match >= 0)[0]
    if len(ok) < 2:
        return base.copy(), np.full(len(xy), np.inf)
    resid = after_xy[match[ok]] - base[ok]
    kk = min(k + 1, len(ok))
    dist, idx = cKDTree(xy[ok]).query(xy, kk)
    dist, idx = dist.reshape(len(xy), kk), idx.reshape(len(xy), kk)
    own = ok[idx] == np.arange(len(xy))[:, None]
    use = ~own
    if kk == k + 1:
        use[~own.any(axis=1), -1] = False  # keep the k nearest others only
    w = np.where(use, 1.0 / (dist + 20.0), 0.0)
    w = w / np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
    spread = (dist * use).sum(axis=1) / np.maximum(use.sum(axis=1), 1)
    return base + np.einsum("nk,nkd->nd", w, resid[idx]), spread


def _coherence_scores(
    bxy: np.ndarray, resid: np.ndarray, cand: np.ndarray, *, radius: float, tol: float,
) -> np.ndarray:
    """How well each candidate pair's displacement agrees with its neighbours' candidates.

    ``resid[i, j]`` is the displacement left after the rough transform if before
    marker ``i`` were after marker ``j``; ``cand`` marks the allowed pairs. The score
    of ``(i, j)`` is the spatially weighted fraction of other before markers that
    have some candidate moving like ``(i, j)`` does: wool near a marker moves with it.
    """
    n, m = cand.shape
    score = np.zeros((n, m))
    if n < 2:
        return score
    sep = np.hypot(*(bxy[:, None, :] - bxy[None, :, :]).transpose(2, 0, 1))
    w = np.exp(-0.5 * (sep / radius) ** 2)
    np.fill_diagonal(w, 0.0)
    for i in range(n):
        js = np.nonzero(cand[i])[0]
        if len(js) == 0:
            continue
        # (len(js), n, m): agreement of candidate j of i with candidate l of k
        diff = resid[None, :, :, :] - resid[i, js][:, None, None, :]
        sig = tol + 0.15 * sep[i][None, :, None]
        agree = np.exp(-0.5 * (diff[..., 0] ** 2 + diff[..., 1] ** 2) / sig**2)
        agree = np.where(cand[None, :, :], agree, 0.0).max(axis=2)
        score[i, js] = agree @ w[i] / max(w[i].sum(), 1e-12)
    return score


def _refine(
    before: Markers, after: Markers, base: np.ndarray, match: np.ndarray,
    max_distance: float, k: int,
) -> np.ndarray:
    """Drop matches that disagree with their neighbours, then add matches near the
    positions the neighbours predict."""
    match = match.copy()
    if k <= 0:
        return match
    # one at a time, worst first, so that one bad match cannot pull good ones down
    while (match >= 0).sum() > 2:
        pred, spread = _neighbour_prediction(before.xy, base, match, after.xy, k)
        on = np.nonzero(match >= 0)[0]
        excess = np.hypot(*(after.xy[match[on]] - pred[on]).T) - (
            max_distance + 0.3 * spread[on]
        )
        worst = int(np.argmax(excess))
        if excess[worst] <= 0:
            break
        match[on[worst]] = -1
    for _ in range(3):
        pred, spread = _neighbour_prediction(before.xy, base, match, after.xy, k)
        taken = np.zeros(len(after), bool)
        taken[match[match >= 0]] = True
        add = _assign(pred, before.colour, after, max_distance + 0.15 * np.minimum(spread, 400),
                      rows_free=match < 0, cols_free=~taken)
        if not (add >= 0).any():
            break
        match = np.where(add >= 0, add, match)
    return match


def match_markers(
    before: Markers,
    after: Markers,
    *,
    max_distance: float = 40.0,
    rough_transform: str | np.ndarray = "affine",
    search: float = 250.0,
    neighbours: int = 4,
) -> MarkerCorrespondences:
    """Match before markers to after markers.

    Parameters
    ----------
    before, after : Markers
        Detections in the before and after marker images.
    max_distance : float
        Largest distance in px between a marker's observed after position and
        the position predicted from the rough transform and its matched
        neighbours (plus the colour penalty for look-alike classes). The gate
        widens with the distance to those neighbours (by 0.15-0.3 px per px), as
        the deformation is smooth only locally.
    rough_transform : str or (2, 3) array
        Global transform to fit from the markers (one of :data:`TRANSFORMS`), or a
        known before -> after transform (e.g. from SIFT on the unmarked images).
    search : float
        Largest displacement in px, beyond the rough transform, a marker may have.
    neighbours : int
        Matched neighbours whose residual displacements predict each marker's
        position in the refinement passes.

    Returns
    -------
    MarkerCorrespondences
        One row per before marker; unmatched before markers are ``removed``.

    Notes
    -----
    See the module docstring for the three steps. Exact for an affine motion;
    under strong non-rigid motion a marker whose neighbours were all removed can
    only be matched through the coherence step.
    """
    if isinstance(rough_transform, str):
        t = estimate_rough_transform(before, after, kind=rough_transform)
    else:
        t = np.asarray(rough_transform, np.float64).reshape(2, 3)
    n, m = len(before), len(after)
    match = np.full(n, -1)
    if n and m:
        base = _apply(t, before.xy)
        resid = after.xy[None, :, :] - base[:, None, :]
        colour_cost = _colour_cost(before.colour, after.colour)
        cand = np.isfinite(colour_cost) & (np.hypot(resid[..., 0], resid[..., 1]) <= search)
        score = _coherence_scores(before.xy, resid, cand, radius=250.0, tol=12.0)
        prior = np.exp(-0.5 * (np.hypot(resid[..., 0], resid[..., 1]) / 60.0) ** 2)
        total = score + 0.2 * prior - np.where(np.isfinite(colour_cost), colour_cost, 0) / 100
        # a pair must beat 0.15 (a weak neighbour consensus) to be worth taking
        match = _optimal_assignment(np.where(cand & (total > 0.15), -total, np.inf),
                                    np.full(n, -0.15))
        match = _refine(before, after, base, match, max_distance, neighbours)
    removed = match < 0
    after_xy = np.full((n, 2), np.nan)
    after_xy[~removed] = after.xy[match[~removed]]
    unmatched = np.setdiff1d(np.arange(m), match[~removed])
    return MarkerCorrespondences(
        before.xy.copy(), after_xy, before.colour.copy(), removed, unmatched,
        np.arange(n), match, t, before, after,
    )


# ---------------------------------------------------------------------------
# drawing

_DRAW_RGB = {
    "red": (230, 30, 30),
    "orange": (255, 150, 0),
    "yellow": (255, 255, 0),
    "green": (0, 200, 60),
    "blue": (40, 140, 255),
    "navy": (90, 90, 255),
    "purple": (200, 60, 220),
    "pink": (255, 120, 200),
    "white": (255, 255, 255),
}


def draw_markers(
    image: np.ndarray,
    markers: Markers | MarkerCorrespondences,
    *,
    side: str = "before",
    labels: bool = True,
) -> np.ndarray:
    """Overlay detections or correspondences on an RGB image.

    Markers are drawn as circles in their class colour with their index. For
    correspondences, ``side="before"`` draws the before markers (removed ones
    with a cross) and a line from each to its after position; ``side="after"``
    draws the after detections (unmatched ones dashed in grey) with their match
    index.

    Returns
    -------
    (H, W, 3) uint8
        A new RGB image.
    """
    out = np.ascontiguousarray(np.asarray(image, np.uint8).copy())
    font = cv2.FONT_HERSHEY_SIMPLEX

    def circle(xy: np.ndarray, r: float, colour: str, text: str, cross: bool = False,
               grey: bool = False) -> None:
        c = (128, 128, 128) if grey else _DRAW_RGB.get(colour, (255, 0, 255))
        p = (int(round(xy[0])), int(round(xy[1])))
        rr = int(round(max(r, 4.0) + 4))
        cv2.circle(out, p, rr + 1, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.circle(out, p, rr, c, 2, cv2.LINE_AA)
        if cross:
            for s in (-1, 1):
                cv2.line(out, (p[0] - rr, p[1] - s * rr), (p[0] + rr, p[1] + s * rr), c, 2,
                         cv2.LINE_AA)
        if labels and text:
            org = (p[0] + rr + 2, p[1] - rr)
            cv2.putText(out, text, org, font, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.putText(out, text, org, font, 0.45, c, 1, cv2.LINE_AA)

    if isinstance(markers, Markers):
        for i in range(len(markers)):
            circle(markers.xy[i], markers.radius[i], markers.colour[i], str(i))
        return out
    corr = markers
    if side == "before":
        for i in range(len(corr)):
            r = corr.before.radius[corr.before_index[i]] if corr.before is not None else 6.0
            if corr.removed[i]:
                circle(corr.before_xy[i], r, corr.colour[i], str(i), cross=True)
                continue
            a = tuple(int(round(v)) for v in corr.before_xy[i])
            b = tuple(int(round(v)) for v in corr.after_xy[i])
            cv2.line(out, a, b, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.line(out, a, b, (0, 255, 255), 1, cv2.LINE_AA)
            circle(corr.before_xy[i], r, corr.colour[i], str(i))
        return out
    if side != "after":
        raise ValueError("side must be 'before' or 'after'")
    for i in np.nonzero(corr.matched)[0]:
        r = corr.after.radius[corr.after_index[i]] if corr.after is not None else 6.0
        circle(corr.after_xy[i], r, corr.colour[i], str(i))
    if corr.after is not None:
        for j in corr.after_unmatched:
            circle(corr.after.xy[j], corr.after.radius[j], corr.after.colour[j], "?", grey=True)
    return out
