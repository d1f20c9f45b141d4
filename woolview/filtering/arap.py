"""ARAP rigidity outlier filter (thesis section 3.4, eq. 3.2, Algorithm 1).

A kNN graph is built on the before points and its edges are copied onto the after
points. Each node gets the local rigidity residual of eq. 3.2: the scale-invariant
squared error of its edges after the best local rotation. The node with the largest
residual is pruned, the graph and the residuals of the nodes that lost a neighbour are
updated, and this repeats until every residual is below ``tau``.

Pruning one node only changes the neighbourhoods of the nodes that had it as a
neighbour, so each step touches about ``k`` nodes: they take their next-nearest alive
point from a candidate list queried once from a k-d tree, and their residuals are
recomputed. The largest residual is kept in a heap. The loop runs in chunks of steps so
that progress and cancellation are honoured in between.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..core.errors import ConfigError, TooFewMatchesError
from ..core.geometry import best_rotation
from ..core.progress import CancelArg, ProgressCallback, check_cancel, report

__all__ = ["ArapFilterResult", "arap_filter", "local_rotations", "rigidity_residuals"]

DEFAULT_K = 8
DEFAULT_TAU = 0.5
"""Default rigidity threshold; see :func:`arap_filter` for how it was chosen."""

_CANDIDATES_PER_NEIGHBOUR = 4
_CHUNK_STEPS = 2048
_STAGE = "filter"

_RUNNING, _CONVERGED, _TOO_FEW = 0, 1, 2


@dataclass(frozen=True)
class ArapFilterResult:
    """Outcome of :func:`arap_filter`.

    Attributes
    ----------
    inliers : (N,) bool
        Matches that survived the pruning.
    residuals : (N,) float64
        Rigidity residual (eq. 3.2) of each node at the moment it was pruned, or its
        final residual if it was kept.
    prune_order : (P,) intp
        Indices of the pruned matches, in the order they were pruned.
    iterations : int
        Number of pruning steps (``P``).
    converged : bool
        True when pruning stopped because every residual fell below ``tau``; False when
        it stopped because fewer than ``k + 1`` matches remained.
    neighbours : (N, k) intp
        Graph neighbours of each node when it was pruned, or at the end for kept
        nodes; ``-1`` marks a missing neighbour. ``residuals`` is
        ``rigidity_residuals(before_xy, after_xy, neighbours)``.
    tau : float
        Threshold used.
    """

    inliers: np.ndarray
    residuals: np.ndarray
    prune_order: np.ndarray
    iterations: int
    converged: bool
    neighbours: np.ndarray
    tau: float

    @property
    def n_inliers(self) -> int:
        return int(np.count_nonzero(self.inliers))


# --------------------------------------------------------------------------- eq. 3.2 in numpy


def local_rotations(
    before_xy: np.ndarray, after_xy: np.ndarray, neighbours: np.ndarray
) -> np.ndarray:
    """Per-node rotation best aligning after-graph edges onto before-graph edges.

    For node ``i`` with neighbours ``j``, the rotation ``R_i`` minimises
    ``sum_j ||(f1_i - f1_j) - R_i (f2_i - f2_j)||^2`` (the Kabsch / orthogonal
    Procrustes problem with ``det R = +1``). In 2D its angle is
    ``atan2(sum cross(b, a), sum dot(b, a))`` with ``a`` the before and ``b`` the after
    edge vectors.

    Parameters
    ----------
    before_xy, after_xy : (N, 2) float
    neighbours : (N, m) int
        Neighbour indices per node; negative entries and zero-length before edges are
        ignored.

    Returns
    -------
    rotations : (N, 2, 2) float64
        Identity where a node has no usable edge or the fit is undetermined.
    """
    return _rotations(*_edges(before_xy, after_xy, neighbours))


def _rotations(a: np.ndarray, b: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Rotations taking the after edges ``b`` onto the before edges ``a``."""
    return best_rotation(b, a, valid=valid)


def rigidity_residuals(
    before_xy: np.ndarray, after_xy: np.ndarray, neighbours: np.ndarray
) -> np.ndarray:
    """Local rigidity residual of every node (thesis eq. 3.2), vectorised.

    ``rig(i) = sum_j ||(f1_i - f1_j) - R_i (f2_i - f2_j)||^2 / ||f1_i - f1_j||^2`` with
    ``R_i`` from :func:`local_rotations`: the residuals :func:`arap_filter` computes, to
    the bit.

    Parameters
    ----------
    before_xy, after_xy : (N, 2) float
    neighbours : (N, m) int
        Neighbour indices per node; negative entries and zero-length before edges are
        ignored.

    Returns
    -------
    residuals : (N,) float64
    """
    f1 = np.asarray(before_xy, dtype=np.float64)
    f2 = np.asarray(after_xy, dtype=np.float64)
    nb = np.asarray(neighbours, dtype=np.intp).reshape(len(f1), -1)
    _, _, valid = _edges(f1, f2, nb)
    return _residuals(f1, f2, np.where(valid, nb, -1))


def _edges(
    before_xy: np.ndarray, after_xy: np.ndarray, neighbours: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    f1 = np.asarray(before_xy, dtype=np.float64)
    f2 = np.asarray(after_xy, dtype=np.float64)
    nb = np.asarray(neighbours, dtype=np.intp).reshape(len(f1), -1)
    j = np.where(nb >= 0, nb, 0)
    a = f1[:, None, :] - f1[j]
    b = f2[:, None, :] - f2[j]
    valid = (nb >= 0) & ((a**2).sum(axis=-1) > 0)
    return a, b, valid


# --------------------------------------------------------------------------- the pruning loop
#
# Plain Python over lists: a pruning step touches about k nodes, so a step costs some
# 100 microseconds, and the filter's few dozen to thousand steps take milliseconds to a
# tenth of a second. A compiled loop would take less, but loading one costs a fresh
# process more (numba: about 0.45 s of a core) than all the steps of a registration.


def _residuals(f1: np.ndarray, f2: np.ndarray, nbr: np.ndarray) -> np.ndarray:
    """Eq. 3.2 of every node, with the operations of :meth:`_Graph.residual` in the same
    order (so the same bits): the rotation from the summed dot and cross products of the
    edges, the errors summed over the neighbour slots in turn."""
    n, k = nbr.shape
    ok = nbr >= 0
    j = np.where(ok, nbr, 0)
    ax = f1[:, :1] - f1[j, 0]
    ay = f1[:, 1:] - f1[j, 1]
    bx = f2[:, :1] - f2[j, 0]
    by = f2[:, 1:] - f2[j, 1]
    dot = np.zeros(n)
    cross = np.zeros(n)
    for s in range(k):
        o = ok[:, s]
        dot[o] += ax[o, s] * bx[o, s] + ay[o, s] * by[o, s]
        cross[o] += bx[o, s] * ay[o, s] - by[o, s] * ax[o, s]
    r = np.sqrt(dot * dot + cross * cross)
    pos = r > 0.0
    c = np.where(pos, dot / np.where(pos, r, 1.0), 1.0)
    sn = np.where(pos, cross / np.where(pos, r, 1.0), 0.0)
    res = np.zeros(n)
    for s in range(k):
        o = ok[:, s]
        ex = ax[o, s] - (c[o] * bx[o, s] - sn[o] * by[o, s])
        ey = ay[o, s] - (sn[o] * bx[o, s] + c[o] * by[o, s])
        res[o] += (ex * ex + ey * ey) / (ax[o, s] * ax[o, s] + ay[o, s] * ay[o, s])
    return res


class _Graph:
    """The kNN graph on the alive before points, its residuals and the pruning state.

    ``cand[i]`` lists node ``i``'s nearest other points (from a k-d tree, nearest
    first), ``ptr[i]`` how many of them it has taken; ``users[j]`` the nodes that took
    ``j`` as a neighbour (dead ones included). The largest residual comes from a heap of
    ``(-residual, node)`` whose stale entries are dropped as they surface, so ties go to
    the lower index.
    """

    def __init__(self, f1: np.ndarray, f2: np.ndarray, cand: np.ndarray,
                 ncand: np.ndarray, k: int) -> None:
        n = len(f1)
        self.f1 = f1
        self.k = k
        self.width = cand.shape[1]
        self.x1, self.y1 = f1[:, 0].tolist(), f1[:, 1].tolist()
        self.x2, self.y2 = f2[:, 0].tolist(), f2[:, 1].tolist()
        # one liveness flag a node: read one at a time from the bytearray (NumPy's reads of
        # one element are slow), as a whole through the array, a view of the same bytes
        self.live = bytearray(b"\x01") * n
        self.alive = np.frombuffer(self.live, dtype=bool)
        self.n_alive = n
        self.cand = cand.tolist()
        self.ncand = ncand.tolist()
        first = np.minimum(ncand, k)
        nbr = np.where(np.arange(k) < first[:, None], cand[:, :k], -1)
        self.ptr = first.tolist()
        self.nbr = nbr.tolist()
        for i in np.flatnonzero(first < k).tolist():
            row = self.nbr[i]
            for s in range(first[i], k):
                row[s] = self.next_neighbour(i)
        nbr = np.array(self.nbr, dtype=np.int64).reshape(n, k)
        users: list[list[int]] = [[] for _ in range(n)]
        for i, row in enumerate(self.nbr):
            for j in row:
                if j >= 0:
                    users[j].append(i)
        self.users = users
        res = _residuals(f1, f2, nbr)
        self.res = res.tolist()
        self.heap = list(zip((-res).tolist(), range(n)))
        heapq.heapify(self.heap)

    def residual(self, i: int) -> float:
        """Eq. 3.2 of node ``i`` on its current neighbours."""
        x1, y1, x2, y2 = self.x1, self.y1, self.x2, self.y2
        xi, yi, ui, vi = x1[i], y1[i], x2[i], y2[i]
        edges = []
        dot = 0.0
        cross = 0.0
        for j in self.nbr[i]:
            if j < 0:
                continue
            ax, ay = xi - x1[j], yi - y1[j]
            bx, by = ui - x2[j], vi - y2[j]
            dot += ax * bx + ay * by
            cross += bx * ay - by * ax
            edges.append((ax, ay, bx, by))
        r = math.sqrt(dot * dot + cross * cross)
        if r > 0.0:
            c, sn = dot / r, cross / r
        else:
            c, sn = 1.0, 0.0
        res = 0.0
        for ax, ay, bx, by in edges:
            ex = ax - (c * bx - sn * by)
            ey = ay - (sn * bx + c * by)
            res += (ex * ex + ey * ey) / (ax * ax + ay * ay)
        return res

    def next_neighbour(self, i: int) -> int:
        """Node ``i``'s next alive candidate, or, once its list is used up, the nearest
        alive points that are not already its neighbours (all nearer alive points are)
        as a new list; -1 when there is none."""
        live, row = self.live, self.cand[i]
        p, m = self.ptr[i], self.ncand[i]
        while p < m:
            q = row[p]
            p += 1
            if live[q]:
                self.ptr[i] = p
                return q
        d = ((self.f1 - self.f1[i]) ** 2).sum(axis=1)
        free = self.alive & (d > 0.0)
        free[i] = False
        taken = [j for j in self.nbr[i] if j >= 0]
        free[taken] = False
        idx = np.flatnonzero(free)
        near = d[idx]
        if len(idx) > self.width:  # the nearest `width` alone (ties to the lower index)
            keep = np.flatnonzero(near <= np.partition(near, self.width - 1)[self.width - 1])
            idx, near = idx[keep], near[keep]
        idx = idx[np.argsort(near, kind="stable")[: self.width]].tolist()
        self.cand[i] = idx + [-1] * (self.width - len(idx))
        self.ncand[i] = len(idx)
        self.ptr[i] = 1 if idx else 0
        return idx[0] if idx else -1

    def largest(self) -> tuple[float, int]:
        """The largest residual of an alive node and that node (the lowest on ties)."""
        heap, live, res = self.heap, self.live, self.res
        while heap:
            neg, i = heap[0]
            if live[i] and -neg == res[i]:
                return -neg, i
            heapq.heappop(heap)
        return -math.inf, -1

    def prune(self, tau: float, order: list[int], max_steps: int) -> int:
        """Up to ``max_steps`` pruning steps; the pruned nodes are appended to ``order``."""
        live, nbr, res, users, k = self.live, self.nbr, self.res, self.users, self.k
        for _ in range(max_steps):
            if self.n_alive < k + 1:
                return _TOO_FEW
            worst, j = self.largest()
            if worst < tau:
                return _CONVERGED
            heapq.heappop(self.heap)
            live[j] = 0
            self.n_alive -= 1
            order.append(j)
            for i in users[j]:
                if not live[i]:
                    continue
                row = nbr[i]
                slot = row.index(j)
                row[slot] = -1
                new = self.next_neighbour(i)
                row[slot] = new
                if new >= 0:
                    users[new].append(i)
                r = self.residual(i)
                res[i] = r
                heapq.heappush(self.heap, (-r, i))
        if self.n_alive < k + 1:
            return _TOO_FEW
        return _CONVERGED if self.largest()[0] < tau else _RUNNING


# --------------------------------------------------------------------------- public API


def arap_filter(
    before_xy: np.ndarray,
    after_xy: np.ndarray,
    *,
    k: int = DEFAULT_K,
    tau: float = DEFAULT_TAU,
    progress: ProgressCallback | None = None,
    cancel: CancelArg = None,
) -> ArapFilterResult:
    """Prune matches that break local rigidity (thesis Algorithm 1).

    A graph joins every before point to its ``k`` nearest other alive before points
    (zero-length edges, from duplicate before points, are skipped) and the same edges
    join the after points. The node with the largest rigidity residual (eq. 3.2, see
    :func:`rigidity_residuals`) is pruned, the nodes that had it as a neighbour take
    their next-nearest alive point instead and get new residuals, and this repeats
    while the largest residual is ``>= tau`` and at least ``k + 1`` nodes remain.

    Parameters
    ----------
    before_xy, after_xy : (N, 2) float
        Matched positions in the before and after image, ``(x, y)`` in pixels.
    k : int
        Neighbours per node.
    tau : float
        Rigidity threshold. The residual is a sum over ``k`` edges of squared relative
        edge errors, so ``tau / k`` is the tolerated mean squared relative error of an
        edge: the default 0.5 with ``k = 8`` allows edges about 25% off on average.
        It was chosen by experiment (``benchmarks/bench_arap_filter.py --tau-sweep``).
        On SIFT matches of the 14 real fleece pairs (2464 x 1028 px, 1,000-4,900
        matches each) 0.5 is the knee: raising it to 1 keeps 1.1% more matches, but
        7.5% of those extra ones are off by over 20 px from the median motion of their
        kept neighbours, while lowering it to 0.25 drops 2.9% of the matches, under
        1% of which are off like that. On synthetic smooth non-rigid warps (bend,
        30% local stretch, 30-60% uniform outliers) it keeps precision >= 0.999 and,
        with 0.5 px noise (about what the real matches show), recall 0.94-0.99.
        Recall falls with noise over short edges (dense matches): 1 px noise on
        5,000 matches gives 0.92-0.94, where tau = 1 would give 0.94-0.98. The
        remaining loss is inliers that had many outlier neighbours when the greedy
        pruning reached them. The residual is a sum over neighbours, so scale tau
        with ``k``.
    progress : callable, optional
        ``progress("filter", fraction)``, called between chunks of pruning steps.
    cancel : CancelToken or callable, optional
        Checked between chunks of pruning steps.

    Returns
    -------
    ArapFilterResult

    Raises
    ------
    TooFewMatchesError
        If there are fewer than ``k + 1`` matches with distinct before positions.
    Cancelled
        If ``cancel`` asks the run to stop.
    """
    f1 = np.ascontiguousarray(before_xy, dtype=np.float64)
    f2 = np.ascontiguousarray(after_xy, dtype=np.float64)
    if f1.ndim != 2 or f1.shape[1] != 2 or f2.shape != f1.shape:
        raise ValueError(
            f"before_xy and after_xy must both be (N, 2); got {f1.shape} and {f2.shape}"
        )
    if not (np.isfinite(f1).all() and np.isfinite(f2).all()):
        raise ValueError("match coordinates must be finite")
    k = int(k)
    if k < 1:
        raise ConfigError(f"k must be at least 1, got {k}")
    tau = float(tau)
    if not tau > 0:
        raise ConfigError(f"tau must be positive, got {tau}")
    n = len(f1)
    if n < k + 1:
        raise TooFewMatchesError(
            f"the ARAP filter with k={k} needs at least {k + 1} matches, got {n}"
        )
    check_cancel(cancel)
    report(progress, _STAGE, 0.0)
    cand, ncand, all_distinct = _candidates(f1, k * _CANDIDATES_PER_NEIGHBOUR)
    if not all_distinct:
        n_distinct = len(np.unique(f1, axis=0))
        if n_distinct < k + 1:
            raise TooFewMatchesError(
                f"the ARAP filter with k={k} needs at least {k + 1} distinct before "
                f"positions, got {n_distinct}"
            )
    graph = _Graph(f1, f2, cand, ncand, k)
    order: list[int] = []
    done = 0.0
    while True:
        check_cancel(cancel)
        status = graph.prune(tau, order, _CHUNK_STEPS)
        if status != _RUNNING:
            break
        # The number of nodes still over tau stands in for the steps left.
        res = np.asarray(graph.res)
        above = int(np.count_nonzero(res[graph.alive] >= tau))
        done = max(done, len(order) / (len(order) + above))
        report(progress, _STAGE, done)
    report(progress, _STAGE, 1.0)
    return ArapFilterResult(
        inliers=graph.alive.copy(),
        residuals=np.asarray(graph.res, dtype=np.float64),
        prune_order=np.asarray(order, dtype=np.intp),
        iterations=len(order),
        converged=status == _CONVERGED,
        neighbours=np.asarray(graph.nbr, dtype=np.intp).reshape(n, k),
        tau=tau,
    )


def _candidates(f1: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray, bool]:
    """Nearest other points of each point at non-zero distance, nearest first.

    Returns the ``(N, width)`` candidate indices (``-1`` padded), the number of valid
    candidates per point, and whether all points are distinct.
    """
    n = len(f1)
    q = min(width + 1, n)
    dist, idx = cKDTree(f1).query(f1, k=q)
    dist = dist.reshape(n, q)
    idx = idx.reshape(n, q).astype(np.int64)
    valid = dist > 0
    if not valid[:, 0].any() and valid[:, 1:].all():
        # No duplicates: the first column is the point itself, the rest is usable.
        return np.ascontiguousarray(idx[:, 1:]), np.full(n, q - 1, dtype=np.int64), True
    # Zero distance means the point itself or a duplicate; move them to the end.
    order = np.argsort(~valid, axis=1, kind="stable")
    cand = np.take_along_axis(idx, order, axis=1)
    ncand = valid.sum(axis=1).astype(np.int64)
    cand = np.where(np.arange(q) < ncand[:, None], cand, -1)
    return np.ascontiguousarray(cand), ncand, False
