"""Triangle meshes of the fleece (trimesh): built from a mask, loaded from a scan,
sampled with particles, and deformed by a simulation for export.

The thesis (5.2.3) starts from a scanned mesh of the fleece and tetrahedralises it
with TetGen; here particles are sampled straight inside the closed surface (a voxel
fill), so no tetrahedral mesher is needed.  A mesh built from a mask is the outline
of the fleece extruded to the sheet thickness; its triangulation is a Delaunay of
boundary and lattice points (scipy), not Triangle or TetGen.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import ndimage
from scipy.spatial import Delaunay, cKDTree

from ..core.atomic import atomic_write_bytes
from ..core.errors import ConfigError, EmptyMaskError

MESH_SUFFIXES = (".ply", ".obj", ".stl")


def mesh_from_mask(
    mask: np.ndarray,
    *,
    thickness: float,
    m_per_px: float,
    spacing_px: float | None = None,
):
    """A closed prism mesh: the mask's outline extruded from z = 0 to ``thickness``.

    Parameters
    ----------
    mask : (H, W) bool
        The fleece.
    thickness : float
        Height of the prism, m.
    m_per_px : float
        Metres per pixel; vertex ``(x, y)`` is the pixel position times it.
    spacing_px : float, optional
        Vertex spacing on the outline and inside, px (default: 1/80 of the mask's
        longer bounding-box side, at least 4 px).

    Returns
    -------
    trimesh.Trimesh
        Watertight, outward normals, coordinates in metres (body frame).
    """
    import trimesh
    from skimage import measure

    mask = np.asarray(mask, bool)
    if mask.ndim != 2 or not mask.any():
        raise EmptyMaskError("cannot build a mesh from an empty mask")
    if not thickness > 0:
        raise ConfigError(f"mesh thickness must be positive, got {thickness}")
    rows, cols = np.nonzero(mask)
    if spacing_px is None:
        extent = max(np.ptp(rows), np.ptp(cols)) + 1
        spacing_px = max(4.0, extent / 80.0)
    padded = np.pad(mask, 1).astype(float)
    boundary = []
    for contour in measure.find_contours(padded, 0.5):
        xy = contour[:, ::-1] - 1.0  # (row, col) -> (x, y), undo the padding
        seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        if arc[-1] < 3 * spacing_px:
            continue
        t = np.arange(0.0, arc[-1], spacing_px)
        boundary.append(np.column_stack([np.interp(t, arc, xy[:, 0]), np.interp(t, arc, xy[:, 1])]))
    if not boundary:
        raise EmptyMaskError("the mask is too small to mesh")
    inner = ndimage.binary_erosion(mask, iterations=max(1, int(spacing_px * 0.6)))
    h, w = mask.shape
    gx, gy = np.meshgrid(np.arange(spacing_px / 2, w, spacing_px),
                         np.arange(spacing_px / 2, h, spacing_px))
    keep = inner[gy.astype(int), gx.astype(int)]
    points = np.vstack(boundary + [np.column_stack([gx[keep], gy[keep]])])
    tri = Delaunay(points)
    faces = tri.simplices
    corners = points[faces]
    centre = corners.mean(axis=1)
    cx = np.clip(np.round(centre[:, 0]).astype(int), 0, w - 1)
    cy = np.clip(np.round(centre[:, 1]).astype(int), 0, h - 1)
    edges = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2)
    faces = faces[mask[cy, cx] & (edges.max(axis=1) < 2.5 * spacing_px)]
    if len(faces) == 0:
        raise EmptyMaskError("the mask is too thin to mesh")
    # counter-clockwise in (x, y) so the top faces point to +z
    c = points[faces]
    cross = (c[:, 1, 0] - c[:, 0, 0]) * (c[:, 2, 1] - c[:, 0, 1]) - (
        c[:, 1, 1] - c[:, 0, 1]) * (c[:, 2, 0] - c[:, 0, 0])
    faces = np.where(cross[:, None] < 0, faces[:, [0, 2, 1]], faces)
    n = len(points)
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(directed, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    rim = directed[counts[inverse.ravel()] == 1]  # directed as in its CCW top face
    a, b = rim[:, 0], rim[:, 1]
    sides = np.concatenate([np.column_stack([a, b, b + n]), np.column_stack([a, b + n, a + n])])
    all_faces = np.concatenate([faces + n, faces[:, [0, 2, 1]], sides])
    xy_m = points * m_per_px
    vertices = np.vstack([np.column_stack([xy_m, np.zeros(n)]),
                          np.column_stack([xy_m, np.full(n, thickness)])])
    mesh = trimesh.Trimesh(vertices=vertices, faces=all_faces, process=True)
    mesh.remove_unreferenced_vertices()
    return mesh


def load_mesh(path: str | Path):
    """Read a fleece scan (``.ply``, ``.obj`` or ``.stl``) as one ``trimesh.Trimesh``."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"mesh file not found: {path}")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ConfigError(f"unsupported mesh type {path.suffix!r} (use {', '.join(MESH_SUFFIXES)})")
    try:
        mesh = trimesh.load(str(path), force="mesh", process=True)
    except Exception as exc:  # trimesh raises many kinds for a broken file
        raise ConfigError(f"cannot read mesh {path.name}: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ConfigError(f"mesh {path.name} has no triangles")
    return mesh


def align_mesh(mesh, mask: np.ndarray, *, m_per_px: float):
    """Move a scanned mesh into the body frame of a photo (thesis 5.2.3).

    The scan's thinnest principal axis becomes z (the table at z = 0, the fleece
    above it); in the plane, the surface's area-weighted centroid, principal axes
    and spread are matched to those of the mask, and of the four axis flips the one
    whose projected footprint overlaps the mask best is kept.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    mask : (H, W) bool
        The before fleece.
    m_per_px : float

    Returns
    -------
    trimesh.Trimesh
        A transformed copy, metres.
    """
    mask = np.asarray(mask, bool)
    if not mask.any():
        raise EmptyMaskError("cannot align a mesh to an empty mask")
    m = mesh.copy()
    centres = m.triangles_center
    weights = m.area_faces
    if weights.sum() <= 0:
        raise ConfigError("mesh has zero surface area")
    mu = np.average(centres, axis=0, weights=weights)
    cov = np.cov((centres - mu).T, aweights=weights)
    evals, evecs = np.linalg.eigh(cov)
    axes = evecs[:, ::-1]  # major, minor, thickness
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1
    # the footprint's spread comes from faces facing along the thickness axis (top
    # and bottom); the rim's walls would widen it
    flat = np.abs(m.face_normals @ axes[:, 2]) > 0.7
    if weights[flat].sum() > 0.25 * weights.sum():
        weights = np.where(flat, weights, 0.0)
        mu = mu + axes[:, :2] @ np.average((centres - mu) @ axes[:, :2], axis=0, weights=weights)
    local = (m.vertices - mu) @ axes
    local_c = (centres - mu) @ axes
    rows, cols = np.nonzero(mask)
    pix = np.column_stack([cols, rows]).astype(np.float64) * m_per_px
    pmu = pix.mean(axis=0)
    pev, pvec = np.linalg.eigh(np.cov((pix - pmu).T))
    pvec = pvec[:, ::-1]
    scale = np.sqrt(pev.sum() / max(np.average(local_c[:, 0] ** 2 + local_c[:, 1] ** 2,
                                                   weights=weights), 1e-300))
    h, w = mask.shape
    best, best_score = None, -1.0
    for sx in (1.0, -1.0):
        for sy in (1.0, -1.0):
            plane = local[:, :2] * [sx, sy] * scale
            xy = plane @ pvec.T + pmu
            px = np.round(xy / m_per_px).astype(int)
            ok = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
            score = mask[px[ok, 1], px[ok, 0]].sum() / len(px)
            if score > best_score:
                best, best_score = xy, score
    z = local[:, 2] * scale
    z = z - z.min()
    m.vertices = np.column_stack([best, z])
    if m.is_watertight and m.volume < 0:  # a mirroring flip turned the faces inside out
        m.invert()
    return m


def sample_in_mesh(mesh, *, count: int, seed: int = 0) -> tuple[np.ndarray, float, str]:
    """About ``count`` particles inside a mesh.

    A closed (watertight) mesh is voxelised and filled; an open scan (a surface seen
    from one side) is treated as a height field over the table at its lowest z and
    filled down to it.

    Returns
    -------
    points : (N, 3) float64
        Positions, in the mesh's units.
    spacing : float
        Particle spacing.
    how : {"volume", "height_field"}
        Which of the two fills was used.
    """
    if count < 1:
        raise ConfigError(f"particle count must be at least 1, got {count}")
    closed = bool(mesh.is_watertight) and mesh.volume > 0
    rng = np.random.default_rng(seed)
    if closed:
        spacing = float(np.cbrt(mesh.volume / count))
        for attempt in range(4):
            pts = _voxel_points(mesh, spacing)
            ratio = len(pts) / count
            if abs(ratio - 1.0) < 0.05 or attempt == 3:
                break
            spacing *= np.cbrt(ratio)
        how = "volume"
    else:
        lo, hi = mesh.bounds
        area = max((hi[0] - lo[0]) * (hi[1] - lo[1]), 1e-300)
        spacing = float(np.sqrt(area / max(count, 1)))  # first guess, refined below
        for attempt in range(5):
            pts = _height_field_points(mesh, spacing)
            ratio = len(pts) / count
            if (len(pts) and abs(ratio - 1.0) < 0.05) or attempt == 4:
                break
            spacing *= np.cbrt(ratio) if len(pts) else 0.5
        how = "height_field"
    if len(pts) == 0:
        raise EmptyMaskError("no particles fit inside the mesh")
    pts = pts + rng.uniform(-0.25, 0.25, pts.shape) * spacing
    return np.asarray(pts, np.float64), spacing, how


def _voxel_points(mesh, spacing: float) -> np.ndarray:
    # Voxels the surface passes through count as filled, and their centres can lie
    # half a voxel outside: fill at half the spacing and keep every other voxel, so
    # the lattice pokes out by a quarter of the spacing at most.
    grid = mesh.voxelized(spacing / 2.0).fill()
    ijk = np.asarray(grid.sparse_indices)
    keep = np.all(ijk % 2 == 0, axis=1)
    return np.asarray(grid.indices_to_points(ijk[keep]), np.float64)


def _height_field_points(mesh, spacing: float) -> np.ndarray:
    import trimesh

    v, _ = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=spacing / 2)
    lo = v.min(axis=0)
    ij = np.floor((v[:, :2] - lo[:2]) / spacing).astype(int)
    shape = ij.max(axis=0) + 1
    top = np.full(shape, -np.inf)
    np.maximum.at(top, (ij[:, 0], ij[:, 1]), v[:, 2])
    top = ndimage.grey_closing(np.where(np.isfinite(top), top, lo[2]), size=3)
    ii, jj = np.nonzero(top > lo[2] + 0.5 * spacing)
    heights = top[ii, jj] - lo[2]
    layers = np.maximum(1, np.round(heights / spacing).astype(int))
    col = np.repeat(np.arange(len(ii)), layers)
    k = np.arange(len(col)) - np.repeat(np.cumsum(layers) - layers, layers)
    z = lo[2] + (k + 0.5) * (heights[col] / layers[col])
    x = lo[0] + (ii[col] + 0.5) * spacing
    y = lo[1] + (jj[col] + 0.5) * spacing
    return np.column_stack([x, y, z])


def deform_mesh(
    mesh,
    rest_points: np.ndarray,
    points: np.ndarray,
    *,
    damage: np.ndarray | None = None,
    k: int = 8,
    tear_damage: float = 0.9,
    tear_stretch: float = 3.0,
):
    """Move a rest mesh with the simulated particles; drop faces torn apart.

    Each vertex moves by the inverse-distance-weighted displacement of its ``k``
    nearest particles at rest.  A face is dropped where its vertices' mean damage
    exceeds ``tear_damage`` or an edge grew more than ``tear_stretch`` times.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        In the body frame (metres).
    rest_points, points : (N, 2) or (N, 3) float
        Particle positions at rest and deformed, m.  2D particles move the
        vertices' x and y and leave z.
    damage : (N,) float, optional

    Returns
    -------
    trimesh.Trimesh
        The deformed mesh; ``vertex_attributes["damage"]`` holds each vertex's damage.
    """
    import trimesh

    rest = np.asarray(rest_points, np.float64)
    cur = np.asarray(points, np.float64)
    if rest.shape != cur.shape or rest.ndim != 2 or rest.shape[1] not in (2, 3):
        raise ConfigError("rest and deformed particle positions must be matching (N, 2|3) arrays")
    dim = rest.shape[1]
    verts = np.asarray(mesh.vertices, np.float64)
    k = int(min(k, len(rest)))
    dist, idx = cKDTree(rest).query(verts[:, :dim], k=k)
    dist = dist.reshape(len(verts), k)
    idx = idx.reshape(len(verts), k)
    wgt = 1.0 / np.maximum(dist, 1e-9) ** 2
    wgt /= wgt.sum(axis=1, keepdims=True)
    disp = np.einsum("vk,vkd->vd", wgt, cur[idx] - rest[idx])
    new = verts.copy()
    new[:, :dim] += disp
    faces = np.asarray(mesh.faces)
    keep = np.ones(len(faces), bool)
    vdam = None
    if damage is not None:
        dmg = np.asarray(damage, np.float64).reshape(-1)
        vdam = np.einsum("vk,vk->v", wgt, dmg[idx])
        keep &= vdam[faces].mean(axis=1) <= tear_damage
    e0 = np.linalg.norm(verts[faces] - verts[np.roll(faces, 1, axis=1)], axis=2)
    e1 = np.linalg.norm(new[faces] - new[np.roll(faces, 1, axis=1)], axis=2)
    keep &= np.all(e1 <= tear_stretch * np.maximum(e0, 1e-12), axis=1)
    out = trimesh.Trimesh(vertices=new, faces=faces[keep], process=False)
    if vdam is not None:
        out.vertex_attributes["damage"] = vdam.astype(np.float32)
    return out


def export_mesh(mesh, path: str | Path) -> Path:
    """Write a mesh atomically; the format follows the suffix (.ply, .obj, .stl)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise ConfigError(f"unsupported mesh type {suffix!r} (use {', '.join(MESH_SUFFIXES)})")
    data = mesh.export(file_type=suffix[1:])
    atomic_write_bytes(path, data if isinstance(data, bytes) else data.encode("utf-8"))
    return path
