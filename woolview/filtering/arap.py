"""ARAP rigidity outlier filter (thesis section 3.4, eq. 3.2, Algorithm 1).

A kNN graph is built on the before points and its edges are copied onto the after
points. Each node gets the local rigidity residual of eq. 3.2: the scale-invariant
squared error of its edges after the best local rotation. The node with the largest
residual is pruned, the graph and the residuals of the nodes that lost a neighbour are
updated, and this repeats until every residual is below ``tau``.

Pruning one node only changes the neighbourhoods of the nodes that had it as a
neighbour, so each step touches about ``k`` nodes: they take their next-nearest alive
point from a candidate list queried once from a k-d tree, and their residuals are
recomputed. The largest residual is kept in a tournament tree. The loop runs in numba,
in chunks of steps so that progress and cancellation are honoured in between.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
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
    ``R_i`` from :func:`local_rotations`.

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
    a, b, valid = _edges(before_xy, after_xy, neighbours)
    rot = _rotations(a, b, valid)
    rb = np.einsum("nij,nmj->nmi", rot, b)
    err = ((a - rb) ** 2).sum(axis=-1)
    length2 = (a**2).sum(axis=-1)
    return np.where(valid, err / np.where(valid, length2, 1.0), 0.0).sum(axis=1)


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


# --------------------------------------------------------------------------- numba kernels
#
# Hot loops are written out by hand: in numba every call of a helper that takes arrays
# pays for reference counting, which here would cost more than the work itself.


@njit(cache=True)
def _node_residual(i, f1, f2, nbr):
    xi, yi = f1[i, 0], f1[i, 1]
    ui, vi = f2[i, 0], f2[i, 1]
    dot = 0.0
    cross = 0.0
    for s in range(nbr.shape[1]):
        j = nbr[i, s]
        if j < 0:
            continue
        ax, ay = xi - f1[j, 0], yi - f1[j, 1]
        bx, by = ui - f2[j, 0], vi - f2[j, 1]
        dot += ax * bx + ay * by
        cross += bx * ay - by * ax
    r = np.sqrt(dot * dot + cross * cross)
    if r > 0.0:
        c, sn = dot / r, cross / r
    else:
        c, sn = 1.0, 0.0
    res = 0.0
    for s in range(nbr.shape[1]):
        j = nbr[i, s]
        if j < 0:
            continue
        ax, ay = xi - f1[j, 0], yi - f1[j, 1]
        bx, by = ui - f2[j, 0], vi - f2[j, 1]
        ex = ax - (c * bx - sn * by)
        ey = ay - (sn * bx + c * by)
        res += (ex * ex + ey * ey) / (ax * ax + ay * ay)
    return res


@njit(cache=True)
def _refill_and_scan(i, f1, alive, nbr, cand, ncand, ptr):
    """Slow path once the candidates of ``i`` are used up: brute-force new ones.

    Finds the nearest alive points of ``i`` that are not already its neighbours
    (all closer alive points are), stores them as its candidate list and returns the
    first, or -1 when there is none.
    """
    width = cand.shape[1]
    best_d = np.empty(width)
    best_j = np.empty(width, dtype=cand.dtype)
    count = 0
    xi, yi = f1[i, 0], f1[i, 1]
    for q in range(f1.shape[0]):
        if not alive[q] or q == i:
            continue
        dx, dy = f1[q, 0] - xi, f1[q, 1] - yi
        d = dx * dx + dy * dy
        if d <= 0.0 or (count == width and d >= best_d[width - 1]):
            continue
        taken = False
        for s in range(nbr.shape[1]):
            if nbr[i, s] == q:
                taken = True
                break
        if taken:
            continue
        pos = count if count < width else width - 1
        while pos > 0 and best_d[pos - 1] > d:
            best_d[pos] = best_d[pos - 1]
            best_j[pos] = best_j[pos - 1]
            pos -= 1
        best_d[pos] = d
        best_j[pos] = q
        if count < width:
            count += 1
    for s in range(count):
        cand[i, s] = best_j[s]
    ncand[i] = count
    if count == 0:
        ptr[i] = 0
        return -1
    ptr[i] = 1
    return best_j[0]


@njit(cache=True)
def _grow(a):
    grown = np.empty(2 * a.shape[0], dtype=a.dtype)
    grown[: a.shape[0]] = a
    return grown


@njit(cache=True)
def _next_neighbour(i, f1, alive, nbr, cand, ncand, ptr):
    """Node ``i``'s next alive candidate, refilling its list when it runs out."""
    while ptr[i] < ncand[i]:
        q = cand[i, ptr[i]]
        ptr[i] += 1
        if alive[q]:
            return q
    return _refill_and_scan(i, f1, alive, nbr, cand, ncand, ptr)


@njit(cache=True)
def _init_graph(f1, f2, cand, ncand, k):
    n = f1.shape[0]
    alive = np.ones(n, dtype=np.bool_)
    ptr = np.zeros(n, dtype=np.int64)
    nbr = np.full((n, k), -1, dtype=np.int64)
    for i in range(n):
        for s in range(k):
            nbr[i, s] = _next_neighbour(i, f1, alive, nbr, cand, ncand, ptr)
    # Reverse adjacency as linked lists in a pool: the entries of head[j] name the
    # nodes that took j as a neighbour. Lists only grow; dead nodes are skipped.
    head = np.full(n, -1, dtype=np.int64)
    enode = np.empty(n * k + n, dtype=np.int64)
    enext = np.empty(n * k + n, dtype=np.int64)
    nedge = 0
    for i in range(n):
        for s in range(k):
            j = nbr[i, s]
            if j >= 0:
                enode[nedge] = i
                enext[nedge] = head[j]
                head[j] = nedge
                nedge += 1
    # Tournament tree over the residuals; ties go to the lower index.
    res = np.empty(n)
    leaves = 1
    while leaves < n:
        leaves *= 2
    tv = np.full(2 * leaves, -np.inf)
    ti = np.zeros(2 * leaves, dtype=np.int64)
    for i in range(n):
        res[i] = _node_residual(i, f1, f2, nbr)
        tv[leaves + i] = res[i]
    for p in range(leaves):
        ti[leaves + p] = p
    for p in range(leaves - 1, 0, -1):
        if tv[2 * p] >= tv[2 * p + 1]:
            tv[p] = tv[2 * p]
            ti[p] = ti[2 * p]
        else:
            tv[p] = tv[2 * p + 1]
            ti[p] = ti[2 * p + 1]
    return alive, ptr, nbr, head, enode, enext, nedge, res, tv, ti, leaves


@njit(cache=True)
def _prune(
    f1, f2, cand, ncand, ptr, nbr, alive, res, tv, ti, leaves,
    head, enode, enext, nedge, order, n_pruned, n_alive, tau, k, max_steps,
):  # fmt: skip
    """Run up to ``max_steps`` pruning steps; return the status and the new counters."""
    status = _RUNNING
    steps = 0
    while True:
        if n_alive < k + 1:
            status = _TOO_FEW
            break
        if tv[1] < tau:
            status = _CONVERGED
            break
        if steps == max_steps:
            break
        j = ti[1]
        alive[j] = False
        n_alive -= 1
        order[n_pruned] = j
        n_pruned += 1
        steps += 1
        p = leaves + j
        tv[p] = -np.inf
        p >>= 1
        while p >= 1:
            if tv[2 * p] >= tv[2 * p + 1]:
                tv[p] = tv[2 * p]
                ti[p] = ti[2 * p]
            else:
                tv[p] = tv[2 * p + 1]
                ti[p] = ti[2 * p + 1]
            p >>= 1
        e = head[j]
        while e >= 0:
            i = enode[e]
            e = enext[e]
            if not alive[i]:
                continue
            slot = 0
            while nbr[i, slot] != j:
                slot += 1
            nbr[i, slot] = -1
            new = _next_neighbour(i, f1, alive, nbr, cand, ncand, ptr)
            nbr[i, slot] = new
            if new >= 0:
                if nedge == enode.shape[0]:
                    enode = _grow(enode)
                    enext = _grow(enext)
                enode[nedge] = i
                enext[nedge] = head[new]
                head[new] = nedge
                nedge += 1
            r = _node_residual(i, f1, f2, nbr)
            res[i] = r
            p = leaves + i
            tv[p] = r
            p >>= 1
            while p >= 1:
                if tv[2 * p] >= tv[2 * p + 1]:
                    tv[p] = tv[2 * p]
                    ti[p] = ti[2 * p]
                else:
                    tv[p] = tv[2 * p + 1]
                    ti[p] = ti[2 * p + 1]
                p >>= 1
    return status, n_pruned, n_alive, enode, enext, nedge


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
    alive, ptr, nbr, head, enode, enext, nedge, res, tv, ti, leaves = _init_graph(
        f1, f2, cand, ncand, k
    )
    order = np.empty(n, dtype=np.int64)
    n_pruned, n_alive = 0, n
    done = 0.0
    while True:
        check_cancel(cancel)
        status, n_pruned, n_alive, enode, enext, nedge = _prune(
            f1, f2, cand, ncand, ptr, nbr, alive, res, tv, ti, leaves,
            head, enode, enext, nedge, order, n_pruned, n_alive, tau, k, _CHUNK_STEPS,
        )  # fmt: skip
        if status != _RUNNING:
            break
        # The number of nodes still over tau stands in for the steps left.
        above = int(np.count_nonzero(res[alive] >= tau))
        done = max(done, n_pruned / (n_pruned + above))
        report(progress, _STAGE, done)
    report(progress, _STAGE, 1.0)
    return ArapFilterResult(
        inliers=alive.copy(),
        residuals=res,
        prune_order=order[:n_pruned].astype(np.intp),
        iterations=int(n_pruned),
        converged=status == _CONVERGED,
        neighbours=nbr.astype(np.intp),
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


def load_kernels() -> None:
    """Load the compiled pruning loops now (from numba's on-disk cache; compiled and
    cached on a first run): a fresh process pays about 0.2 s for it at its first
    filter, which a caller with other work under way can spend on another thread
    beforehand. Filters a small made-up set of matches with one outlier."""
    grid = np.stack(np.meshgrid(np.arange(6.0), np.arange(6.0)), axis=-1).reshape(-1, 2)
    before = grid * 10.0
    after = before.copy()
    after[14] += (25.0, -15.0)
    arap_filter(before, after)
