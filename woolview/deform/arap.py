"""As-rigid-as-possible deformation of a fleece mesh (Sorkine & Alexa 2007).

Matches act as soft handle constraints: the before point of a match lies in a
mesh triangle, and its barycentric combination of deformed vertices is pulled
towards the after point. The energy

    E = sum_i sum_{j in N(i)} w_ij ||(x'_i - x'_j) - R_i (x_i - x_j)||^2
        + 2 mu * sum_m c_m ||B_m x' - q_m||^2

is minimised by local-global iterations. The global step's matrix
``L + mu B^T C B`` does not change while the handles stay in place, so it is
factorised once; moving a handle (new ``q``) only changes the right-hand side.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from ..core.errors import TooFewMatchesError
from ..core.geometry import clip_singular_values, rotation_from_sums
from ..core.progress import CancelArg, ProgressCallback, check_cancel, report
from .affine import fit_affine
from .base import Deformation, mask_outside
from .mesh import GridMesh, grid_mesh


def cotangent_weights(vertices: np.ndarray, triangles: np.ndarray) -> sp.csr_matrix:
    """Symmetric matrix of cotangent edge weights ``w_ij = (cot a + cot b) / 2``.

    Negative weights (obtuse triangles) are clamped to zero.
    """
    n = len(vertices)
    rows, cols, vals = [], [], []
    for k in range(3):
        i, j, o = triangles[:, k], triangles[:, (k + 1) % 3], triangles[:, (k + 2) % 3]
        a = vertices[i] - vertices[o]
        b = vertices[j] - vertices[o]
        cross = np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
        dot = (a * b).sum(axis=1)
        cot = dot / np.maximum(cross, 1e-12)
        rows += [i, j]
        cols += [j, i]
        vals += [0.5 * cot, 0.5 * cot]
    w = sp.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
    ).tocsr()
    w.data = np.maximum(w.data, 0.0)
    w.eliminate_zeros()
    return w


STRETCH_LIMITS = (0.5, 2.0)
"""Least and greatest stretch of a cell in a stretch zone (:attr:`ARAPSolver.stretch`)."""


@dataclass
class ARAPSolver:
    """A prefactorised ARAP problem for fixed handle positions in the before frame.

    Build with :func:`build_arap_solver`; call :meth:`solve` with after-image
    targets (as often as needed, e.g. while a user drags a handle).
    """

    mesh: GridMesh
    handle_weight: float
    allow_scale: bool
    edge_i: np.ndarray
    edge_j: np.ndarray
    edge_w: np.ndarray
    rest_edges: np.ndarray
    handles_xy: np.ndarray
    handles_b: sp.csr_matrix
    handle_c: np.ndarray
    _lu: object = field(repr=False)
    stretch: np.ndarray | None = None
    """Vertices (bool, ``(V,)``) whose cells may stretch and shear as well as rotate
    (an as-affine-as-possible local step, singular values held in
    :data:`STRETCH_LIMITS`); None: none. The global step's matrix does not depend
    on it, so a solver with a stretch zone shares the factorisation (make one with
    :meth:`with_stretch`)."""
    _stretch_rest: tuple[np.ndarray, np.ndarray, np.ndarray] | None = field(
        default=None, repr=False)
    _rest: tuple[np.ndarray, ...] | None = field(default=None, repr=False)
    _ops: tuple[sp.csr_matrix, sp.csr_matrix, sp.csr_matrix] | None = field(
        default=None, repr=False)

    def with_stretch(self, zone: np.ndarray | None) -> "ARAPSolver":
        """This solver with the stretch zone ``zone`` (None: rigid cells everywhere)."""
        if zone is None or not np.any(zone):
            return replace(self, stretch=None, _stretch_rest=None)
        zone = np.asarray(zone, bool)
        index = np.nonzero(zone)[0]
        q00, q01, q11 = (q[index] for q in self._rest_sums()[4:])
        det = q00 * q11 - q01 * q01
        ok = det > 1e-9 * np.maximum(q00 + q11, 1e-12) ** 2
        safe = np.where(ok, det, 1.0)
        inv = np.empty((len(index), 2, 2))
        inv[:, 0, 0], inv[:, 1, 1] = q11 / safe, q00 / safe
        inv[:, 0, 1] = inv[:, 1, 0] = -q01 / safe
        return replace(self, stretch=zone, _stretch_rest=(index, inv, ok))

    def shares_system(self, other: "ARAPSolver | None") -> bool:
        """Whether ``other`` solves with this solver's factorised global step (the same
        handles on the same mesh; stretch zones may differ)."""
        return other is not None and other._lu is self._lu

    @property
    def n_handles(self) -> int:
        return self.handles_b.shape[0]

    def _rest_sums(self) -> tuple[np.ndarray, ...]:
        """Per-edge ``w e`` (rows x, y) and per-vertex ``sum_j w e``, ``sum_j w e e^T``
        (00, 01, 11) of the rest mesh, computed once."""
        if self._rest is None:
            n = self.mesh.n_vertices
            we = np.ascontiguousarray((self.edge_w[:, None] * self.rest_edges).T)
            e = self.rest_edges
            sums = tuple(np.bincount(self.edge_i, v, n) for v in (
                we[0], we[1], we[0] * e[:, 0], we[0] * e[:, 1], we[1] * e[:, 1]))
            self._rest = (we[0], we[1], *sums)
        return self._rest

    def _operators(self) -> tuple[sp.csr_matrix, sp.csr_matrix, sp.csr_matrix]:
        """The local and global steps' edge sums as sparse matrices, built once.

        ``sums`` ``(2V, V)``: ``sums @ x`` stacks ``sum_j w e_x d`` over
        ``sum_j w e_y d`` per vertex (``d = x_i - x_j``, the local step's ``S``);
        ``lap`` ``(V, V)``: ``x . (lap @ x)`` is ``sum w |d|^2``; ``rhs`` ``(V, 2V)``:
        ``rhs @ [R_xx, R_yx; R_xy, R_yy] / 2`` is the global step's rotation term
        ``sum_j w (R_i + R_j) e / 2``. One product each replaces a gather of every
        edge and a sum per entry.
        """
        if self._ops is None:
            n = self.mesh.n_vertices
            i, j, w = self.edge_i, self.edge_j, self.edge_w
            we0, we1, wsum0, wsum1 = self._rest_sums()[:4]
            sums = sp.csr_matrix((np.concatenate([we0, -we0, we1, -we1]),
                                  (np.concatenate([i, i, i + n, i + n]),
                                   np.concatenate([i, j, i, j]))), shape=(2 * n, n))
            lap = sp.csr_matrix((np.concatenate([w, w, -w, -w]),
                                 (np.concatenate([i, j, i, j]), np.concatenate([i, j, j, i]))),
                                shape=(n, n))
            v = np.arange(n)
            rhs = sp.csr_matrix((np.concatenate([we0, we1, wsum0, wsum1]),
                                 (np.concatenate([i, i, v, v]),
                                  np.concatenate([j, j + n, v, v + n]))), shape=(n, 2 * n))
            self._ops = (sums, lap, rhs)
        return self._ops

    def local_step(self, x: np.ndarray) -> np.ndarray:
        """Best rotation (or scaled rotation) per vertex, as ``(V, 2, 2)``."""
        return self._local(x)[0]

    def _local(self, x: np.ndarray, targets: np.ndarray | None = None
               ) -> tuple[np.ndarray, float | None]:
        """:meth:`local_step`, and with ``targets`` the :meth:`energy` of ``x`` with its
        best rotations, taken from the same edge sums: with ``A_i`` the map of vertex
        ``i``, ``sum_j w ||d - A_i e||^2 = sum_j w ||d||^2 - 2 tr(A_i^T sum_j w d e^T)
        + tr(A_i^T A_i sum_j w e e^T)``."""
        n = self.mesh.n_vertices
        sums, lap, _ = self._operators()
        q00, q01, q11 = self._rest_sums()[4:]
        # S = sum_j w e d^T; best R maximises tr(R S)
        s = sums @ x
        s00, s01, s10, s11 = s[:n, 0], s[:n, 1], s[n:, 0], s[n:, 1]
        rot = rotation_from_sums(s00 + s11, s01 - s10)
        if self.allow_scale:
            num = rot[:, 0, 0] * (s00 + s11) + rot[:, 1, 0] * (s01 - s10)
            rot *= np.clip(num / np.maximum(q00 + q11, 1e-12), 0.2, 5.0)[:, None, None]
        if self.stretch is not None:
            if self._stretch_rest is None:
                raise ValueError("make a stretch zone with ARAPSolver.with_stretch")
            zone, inv, ok = self._stretch_rest
            # best linear map A = (sum w d e^T)(sum w e e^T)^-1, stretch clipped
            m = np.empty((len(zone), 2, 2))
            m[:, 0, 0], m[:, 0, 1] = s00[zone], s10[zone]
            m[:, 1, 0], m[:, 1, 1] = s01[zone], s11[zone]
            a = clip_singular_values(m @ inv, *STRETCH_LIMITS)
            rot[zone] = np.where(ok[:, None, None], a, rot[zone])
        if targets is None:
            return rot, None
        r00, r01, r10, r11 = rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1]
        cross = r00 * s00 + r01 * s10 + r10 * s01 + r11 * s11
        quad = ((r00 * r00 + r10 * r10) * q00 + 2.0 * (r00 * r01 + r10 * r11) * q01
                + (r01 * r01 + r11 * r11) * q11)
        e_arap = float(np.vdot(x, lap @ x)) - 2.0 * cross.sum() + quad.sum()
        return rot, e_arap + 2.0 * self.handle_weight * self._handle_energy(x, targets)

    def _handle_energy(self, x: np.ndarray, targets: np.ndarray) -> float:
        h = self.handles_b @ x - targets
        return float(self.handle_c @ (h**2).sum(axis=1))

    def _rotate_rest(self, rot: np.ndarray, index: np.ndarray | None = None) -> np.ndarray:
        r = rot if index is None else rot[index]
        e = self.rest_edges
        return np.column_stack(
            [r[:, 0, 0] * e[:, 0] + r[:, 0, 1] * e[:, 1], r[:, 1, 0] * e[:, 0] + r[:, 1, 1] * e[:, 1]]
        )

    def energy(self, x: np.ndarray, rot: np.ndarray, targets: np.ndarray) -> float:
        """The energy of the module docstring (the global step minimises it exactly)."""
        d = x[self.edge_i] - x[self.edge_j]
        r = d - self._rotate_rest(rot, self.edge_i)
        e_arap = float(self.edge_w @ (r**2).sum(axis=1))
        return e_arap + 2.0 * self.handle_weight * self._handle_energy(x, targets)

    def handle_rhs(self, targets: np.ndarray) -> np.ndarray:
        """The handle part of the global step's right-hand side."""
        return self.handle_weight * (self.handles_b.T @ (self.handle_c[:, None] * targets))

    def global_step(self, rot: np.ndarray, targets: np.ndarray,
                    handle_rhs: np.ndarray | None = None) -> np.ndarray:
        # sum_j w (R_i + R_j) e / 2 = (R_i sum_j w e + sum_j R_j w e) / 2
        n = self.mesh.n_vertices
        stacked = np.empty((2 * n, 2))
        stacked[:n, 0], stacked[n:, 0] = rot[:, 0, 0], rot[:, 0, 1]
        stacked[:n, 1], stacked[n:, 1] = rot[:, 1, 0], rot[:, 1, 1]
        rhs = 0.5 * (self._operators()[2] @ stacked)
        rhs += self.handle_rhs(targets) if handle_rhs is None else handle_rhs
        return self._lu.solve(rhs)

    def solve(
        self,
        targets: np.ndarray,
        x0: np.ndarray | None = None,
        *,
        iterations: int = 100,
        tol: float = 0.02,
        anderson: int = 5,
        progress: ProgressCallback | None = None,
        cancel: CancelArg = None,
    ) -> tuple[np.ndarray, int]:
        """Deformed vertex positions for handle ``targets`` (M, 2).

        Local-global iterations, accelerated by Anderson mixing of the last
        ``anderson`` iterates; an accelerated step is taken only when it lowers
        the energy, otherwise the plain local-global step is (so the energy
        never rises).

        Parameters
        ----------
        targets : (M, 2)
            After-image positions of the handles.
        x0 : (V, 2), optional
            Starting vertex positions; by default the rest mesh moved by the
            least-squares affine fit of the handles.
        iterations : int
            Maximum local-global iterations.
        tol : float
            Stop when no vertex moves more than ``tol`` px in an iteration.
        anderson : int
            Anderson history length (0: plain local-global).

        Returns
        -------
        x : (V, 2) deformed vertices
        n_iter : int
        """
        targets = np.asarray(targets, dtype=np.float64).reshape(-1, 2)
        x = self.initial_guess(targets) if x0 is None else np.asarray(x0, np.float64).copy()
        hrhs = self.handle_rhs(targets)
        rot, e = self._local(x, targets)
        g = self.global_step(rot, targets, hrhs)
        hist_f: list[np.ndarray] = []
        hist_g: list[np.ndarray] = []
        n_iter = 0
        for it in range(iterations):
            check_cancel(cancel)
            n_iter = it + 1
            f = (g - x).ravel()
            if np.abs(f).max() < tol:
                x = g
                break
            candidate = g
            if anderson > 0 and hist_f:
                df = np.column_stack([f - h for h in hist_f])
                dg = np.column_stack([g.ravel() - h for h in hist_g])
                gamma = np.linalg.lstsq(df, f, rcond=None)[0]
                candidate = (g.ravel() - dg @ gamma).reshape(g.shape)
            rot_c, e_c = self._local(candidate, targets)
            if candidate is not g and e_c > e:
                hist_f.clear()
                hist_g.clear()
                candidate = g
                rot_c, e_c = self._local(g, targets)
            hist_f.append(f)
            hist_g.append(g.ravel())
            if len(hist_f) > anderson:
                hist_f.pop(0)
                hist_g.pop(0)
            x, rot, e = candidate, rot_c, e_c
            g = self.global_step(rot, targets, hrhs)
            report(progress, "deform", n_iter / iterations)
        else:
            x = g
        return x, n_iter

    def initial_guess(self, targets: np.ndarray) -> np.ndarray:
        """Rest vertices moved by the affine fit of handle rest positions to targets."""
        rest_handles = self.handles_b @ self.mesh.vertices
        model = fit_affine(rest_handles, targets, kind="affine", weights=self.handle_c)
        return model.transform(self.mesh.vertices)


def build_arap_solver(
    mesh: GridMesh,
    handles_xy: np.ndarray,
    *,
    handle_weight: float = 10.0,
    confidence: np.ndarray | None = None,
    allow_scale: bool = False,
) -> ARAPSolver:
    """Assemble and factorise the ARAP system for handles at before positions.

    Parameters
    ----------
    mesh : GridMesh
    handles_xy : (M, 2)
        Before-image positions of the handles (match before points).
    handle_weight : float
        ``mu``: weight of the soft handle term against the rigidity term.
    confidence : (M,), optional
        Per-handle weight ``c_m`` (default 1).
    allow_scale : bool
        Let each cell scale uniformly as well as rotate (as-similar-as-possible),
        which suits stretched wool; False is the classic ARAP.
    """
    handles_xy = np.asarray(handles_xy, dtype=np.float64).reshape(-1, 2)
    m = len(handles_xy)
    if m < 3:
        raise TooFewMatchesError(f"ARAP deformation needs at least 3 matches, got {m}")
    n = mesh.n_vertices
    w = cotangent_weights(mesh.vertices, mesh.triangles).tocoo()
    edge_i, edge_j, edge_w = w.row.astype(np.int64), w.col.astype(np.int64), w.data
    lap = sp.csr_matrix(
        (np.concatenate([-edge_w, np.bincount(edge_i, edge_w, n)]),
         (np.concatenate([edge_i, np.arange(n)]), np.concatenate([edge_j, np.arange(n)]))),
        shape=(n, n),
    )
    ids, bary = mesh.locate(handles_xy)
    b = sp.csr_matrix(
        (bary.ravel(), (np.repeat(np.arange(m), 3), ids.ravel())), shape=(m, n)
    )
    c = np.ones(m) if confidence is None else np.asarray(confidence, dtype=np.float64)
    a = lap + handle_weight * (b.T @ sp.diags(c) @ b)
    # a tiny Tikhonov term keeps vertices far from every handle well-posed
    a = (a + 1e-9 * sp.eye(n)).tocsc()
    # symmetric positive definite: a symmetric ordering and no pivoting (on fleece03/02
    # 40 % less fill than COLAMD's, each solve 0.84 -> 0.53 ms)
    lu = splu(a, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
              options={"SymmetricMode": True})
    rest = mesh.vertices[edge_i] - mesh.vertices[edge_j]
    return ARAPSolver(
        mesh=mesh,
        handle_weight=float(handle_weight),
        allow_scale=allow_scale,
        edge_i=edge_i,
        edge_j=edge_j,
        edge_w=edge_w,
        rest_edges=rest,
        handles_xy=handles_xy.copy(),
        handles_b=b,
        handle_c=c,
        _lu=lu,
    )


class ARAPDeformation(Deformation):
    """A deformed fleece mesh; points map through their triangle's affine map."""

    name = "arap"

    def __init__(self, mesh: GridMesh, deformed: np.ndarray, solver: ARAPSolver | None = None,
                 iterations: int = 0) -> None:
        self.mesh = mesh
        self.deformed = np.asarray(deformed, dtype=np.float64)
        self.solver = solver
        self.iterations = iterations

    def transform(self, xy: np.ndarray) -> np.ndarray:
        return self.mesh.interpolate(self.deformed, xy)

    def dense_map(self, shape, mask=None, *, scale: int = 1, step: int = 1):
        """Per-pixel map, exact inside the mesh (``step`` is accepted for parity).

        Every lattice cell shares one pattern of barycentric weights, so the
        whole image is four broadcast multiply-adds of lattice-node values; a
        preview ``scale`` that divides the mesh spacing samples the same
        pattern ``scale`` times coarser (other scales use the generic path).
        Outside the mesh the nodes carry the extrapolated map.
        """
        h, w = shape
        k = int(scale)
        s = self.mesh.spacing
        if k < 1 or k != scale or s % k:
            return super().dense_map(shape, mask, scale=scale, step=k)
        sk = s // k
        nr, nc = self.mesh.cell_kept.shape
        nr = max(nr, int(np.ceil(h / s)))
        nc = max(nc, int(np.ceil(w / s)))
        gy, gx = np.mgrid[0 : nr + 1, 0 : nc + 1]
        nodes = np.column_stack([gx.ravel() * s, gy.ravel() * s]).astype(np.float64)
        values = self.transform(nodes).reshape(nr + 1, nc + 1, 2)
        nv = self.mesh.node_vertex
        inside = nv >= 0
        sub = values[: nv.shape[0], : nv.shape[1]]
        sub[inside] = self.deformed[nv[inside]]
        f = np.arange(sk, dtype=np.float64) / sk
        fy, fx = np.meshgrid(f, f, indexing="ij")
        upper = fx >= fy
        w00 = np.where(upper, 1.0 - fx, 1.0 - fy)
        w01 = np.where(upper, fx - fy, 0.0)
        w10 = np.where(upper, 0.0, fy - fx)
        w11 = np.where(upper, fy, fx)
        ph, pw = -(-h // k), -(-w // k)

        def channel(c: int) -> np.ndarray:
            v = values[:, :, c]
            full = (
                v[:-1, None, :-1, None] * w00[None, :, None, :]
                + v[:-1, None, 1:, None] * w01[None, :, None, :]
                + v[1:, None, :-1, None] * w10[None, :, None, :]
                + v[1:, None, 1:, None] * w11[None, :, None, :]
            )
            return full.reshape(nr * sk, nc * sk)[:ph, :pw].astype(np.float32)

        with ThreadPoolExecutor(max_workers=2) as pool:  # NumPy lets go of the GIL
            map_x, map_y = pool.map(channel, range(2))
        return mask_outside(map_x, map_y, mask, k)

    def refit(
        self,
        before_xy: np.ndarray,
        after_xy: np.ndarray,
        *,
        confidence: np.ndarray | None = None,
        iterations: int = 100,
        tol: float = 0.02,
        progress: ProgressCallback | None = None,
        cancel: CancelArg = None,
    ) -> "ARAPDeformation":
        """Fit to correspondences on this mesh and solver settings, warm-started here.

        Where the handles' before positions and confidences are the ones this
        deformation was solved for (only after positions moved: a handle being
        dragged), the factorised system is reused; otherwise it is rebuilt on
        the same mesh. Either way the solve starts from this solution.

        Parameters
        ----------
        before_xy, after_xy : (M, 2)
        confidence : (M,), optional
            Per-handle weight (default 1).
        iterations, tol
            See :meth:`ARAPSolver.solve`.
        """
        if self.solver is None:
            raise ValueError("this deformation keeps no solver to re-fit with")
        s = self.solver
        if s.stretch is not None:  # a stretch zone belongs to the fit that found it
            s = s.with_stretch(None)
        before_xy = np.asarray(before_xy, np.float64).reshape(-1, 2)
        c = np.ones(len(before_xy)) if confidence is None else np.asarray(confidence, np.float64)
        if not (s.handles_xy.shape == before_xy.shape and np.array_equal(s.handles_xy, before_xy)
                and np.array_equal(s.handle_c, c)):
            s = build_arap_solver(self.mesh, before_xy, handle_weight=s.handle_weight,
                                  confidence=c, allow_scale=s.allow_scale)
        x, n_iter = s.solve(after_xy, x0=self.deformed, iterations=iterations, tol=tol,
                            progress=progress, cancel=cancel)
        return ARAPDeformation(self.mesh, x, s, n_iter)


def stretch_at_tear(
    deformation: ARAPDeformation,
    removed: np.ndarray,
    after_xy: np.ndarray,
    distance: float,
    *,
    scale: int = 1,
    iterations: int = 100,
    tol: float = 0.02,
    cancel: CancelArg = None,
) -> ARAPDeformation:
    """Fit again, letting the cells near removed wool stretch and shear.

    Wool stretches where it tore (25-70 px along the pull on the rig's pairs, a
    third of its length on generated ones), which a rigid cell cannot follow: the
    map falls short there and the skirting line moves into the removed wool.
    Vertices within ``distance`` px of ``removed`` get an as-affine-as-possible
    local step (:attr:`ARAPSolver.stretch`); the fit starts from ``deformation``,
    on its factorised system.

    Parameters
    ----------
    deformation : ARAPDeformation
        A fit that keeps its solver.
    removed : (H', W') bool
        Removed wool of that fit, every ``scale``-th before pixel.
    after_xy : (M, 2)
        The handles' after positions (the targets ``deformation`` was solved for).
    distance : float
        Zone half width, full-resolution px.

    Returns
    -------
    ARAPDeformation
        ``deformation`` itself when no vertex is that close to removed wool.
    """
    if deformation.solver is None:
        raise ValueError("this deformation keeps no solver to re-fit with")
    removed = np.ascontiguousarray(removed, dtype=np.uint8)
    if not removed.any():
        return deformation
    k = max(1, int(scale))
    away = cv2.distanceTransform(1 - removed, cv2.DIST_L2, 5) * k
    v = np.rint(deformation.mesh.vertices / k).astype(np.int64)
    h, w = removed.shape
    inside = (v[:, 0] >= 0) & (v[:, 1] >= 0) & (v[:, 0] < w) & (v[:, 1] < h)
    zone = np.zeros(len(v), bool)
    zone[inside] = away[v[inside, 1], v[inside, 0]] <= distance
    if not zone.any():
        return deformation
    solver = deformation.solver.with_stretch(zone)
    x, n_iter = solver.solve(after_xy, x0=deformation.deformed, iterations=iterations, tol=tol,
                             cancel=cancel)
    return ARAPDeformation(deformation.mesh, x, solver, deformation.iterations + n_iter)


def fit_arap(
    before_xy: np.ndarray,
    after_xy: np.ndarray,
    mask: np.ndarray,
    *,
    spacing: int = 16,
    handle_weight: float = 10.0,
    confidence: np.ndarray | None = None,
    allow_scale: bool = False,
    iterations: int = 100,
    tol: float = 0.02,
    mesh: GridMesh | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelArg = None,
) -> ARAPDeformation:
    """Fit an ARAP deformation of the before fleece to matches.

    Parameters
    ----------
    before_xy, after_xy : (M, 2)
        Correspondences (before -> after).
    mask : (H, W) bool
        Before fleece mask; the mesh covers its largest component.
    spacing : int
        Mesh lattice spacing in pixels.
    handle_weight, confidence, allow_scale
        See :func:`build_arap_solver`.
    iterations, tol
        See :meth:`ARAPSolver.solve`.
    mesh : GridMesh, optional
        Reuse a mesh built earlier for the same mask.

    Returns
    -------
    ARAPDeformation
    """
    if mesh is None:
        mesh = grid_mesh(mask, spacing)
    solver = build_arap_solver(
        mesh, before_xy, handle_weight=handle_weight, confidence=confidence,
        allow_scale=allow_scale,
    )
    x, n_iter = solver.solve(
        after_xy, iterations=iterations, tol=tol, progress=progress, cancel=cancel
    )
    return ARAPDeformation(mesh, x, solver, n_iter)
