"""The simulated body: fibre clusters, fibre directions and particles of a fleece.

Thesis section 5.2: the before photo is cut into SLIC superpixels (fibre clusters,
about 800), each cluster gets one fibre direction, and the particles sampled inside
the fleece carry the direction of their cluster.

Fibre direction.  Equation 5.1 of the thesis sums the signed Sobel gradients of a
cluster.  Across a fibre the grey level rises and falls again, so the gradients of
its two sides cancel, and what survives points *across* the fibres, not along
them.  The default here is the structure tensor ``J = sum g g^T``: its leading
eigenvector is the dominant gradient axis (sign-free, so the two sides add up), and
the fibres run perpendicular to it.  ``method="gradient_sum"`` keeps eq. 5.1 as
written, for comparison.

Coordinates: image pixels are ``(x, y)`` with y down.  Body coordinates are metres,
``x = x_px * m_per_px``, ``y = y_px * m_per_px`` and, in 3D, ``z`` up from the
table (the rig's camera looks up through the table, so this frame is the camera's).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy import ndimage

from ..core.errors import ConfigError, EmptyMaskError

DirectionMethod = Literal["structure_tensor", "gradient_sum"]

DEFAULT_MM_PER_PX = 0.54
"""Pixel size of the rig's camera (the dataset README: about 0.54 mm per pixel)."""


@dataclass
class FibreField:
    """Fibre clusters of a photo and one fibre direction per cluster.

    Attributes
    ----------
    labels : (H, W) int32
        Cluster of each pixel, 1..K inside the fleece, 0 outside.
    directions : (K + 1, 2) float64
        Unit fibre direction ``(dx, dy)`` in image axes per label (row 0 unused);
        the sign is arbitrary (a fibre has no arrow).
    coherence : (K + 1,) float64
        How strongly oriented each cluster is, 0 (isotropic) .. 1 (perfect stripes).
        For ``gradient_sum`` it is ``|sum g| / sum |g|``: how little eq. 5.1 cancelled.
    method : str
    """

    labels: np.ndarray
    directions: np.ndarray
    coherence: np.ndarray
    method: str

    @property
    def num_clusters(self) -> int:
        return len(self.directions) - 1

    def angles_deg(self) -> np.ndarray:
        """``(K + 1,)`` fibre angles in degrees, in [0, 180), image axes (y down)."""
        return np.degrees(np.arctan2(self.directions[:, 1], self.directions[:, 0])) % 180.0


def to_grey(image: np.ndarray) -> np.ndarray:
    """``(H, W)`` float64 grey level in [0, 1] of a grey or RGB uint8 image."""
    im = np.asarray(image)
    if im.ndim == 3:
        im = im[..., :3].astype(np.float64) @ np.array([0.299, 0.587, 0.114])
    return im.astype(np.float64) / (255.0 if np.asarray(image).dtype == np.uint8 else 1.0)


def fibre_clusters(
    image: np.ndarray,
    mask: np.ndarray,
    *,
    n_clusters: int = 800,
    compactness: float = 20.0,
    sigma: float = 1.0,
    work_size: int = 1024,
    seed: int = 0,
) -> np.ndarray:
    """SLIC superpixels of the fleece (thesis 5.2.1, Achanta et al. 2012).

    Parameters
    ----------
    image : (H, W, 3) or (H, W) uint8
        The before photo.
    mask : (H, W) bool
        The before fleece.
    n_clusters : int
        Wanted number of superpixels inside the fleece (thesis: 800).
    compactness : float
        SLIC's colour / space trade-off (Lab units; higher: squarer clusters).
    sigma : float
        Gaussian smoothing before SLIC, px of the working image: fibre texture
        finer than the clusters would otherwise fragment them.
    work_size : int
        SLIC runs on the photo resized to this long side (px) and the labels are
        scaled back (nearest), which keeps it to about a second on a full photo.
    seed : int
        Unused by SLIC (deterministic); kept so every builder takes one.

    Returns
    -------
    (H, W) int32
        Labels 1..K inside the mask, 0 outside, consecutive.
    """
    from skimage.segmentation import slic
    from skimage.transform import resize
    from skimage.util import img_as_float

    mask = _check_mask(mask, np.asarray(image).shape[:2])
    if n_clusters < 1:
        raise ConfigError(f"n_clusters must be at least 1, got {n_clusters}")
    h, w = mask.shape
    scale = min(1.0, work_size / max(h, w))
    img = img_as_float(np.asarray(image))  # SLIC's Lab conversion wants [0, 1]
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if scale < 1.0:
        size = (max(2, round(h * scale)), max(2, round(w * scale)))
        small = resize(img[..., :3], size, order=1, anti_aliasing=True)
        small_mask = resize(mask.astype(float), size, order=0) > 0.5
    else:
        small, small_mask = img[..., :3], mask
    if not small_mask.any():
        raise EmptyMaskError("the fleece mask is too small for fibre clusters")
    labels = slic(small, n_segments=n_clusters, compactness=compactness, sigma=sigma,
                  mask=small_mask, start_label=1, channel_axis=-1, enforce_connectivity=True)
    if scale < 1.0:
        rows = np.minimum((np.arange(h) * scale).astype(int), labels.shape[0] - 1)
        cols = np.minimum((np.arange(w) * scale).astype(int), labels.shape[1] - 1)
        labels = labels[rows[:, None], cols[None, :]]
    labels = np.where(mask, labels, 0)
    # pixels of the mask that SLIC left out (mask rim lost in the resize) join the
    # nearest cluster
    holes = mask & (labels == 0)
    if holes.any():
        _, idx = ndimage.distance_transform_edt(labels == 0, return_indices=True)
        labels[holes] = labels[idx[0][holes], idx[1][holes]]
    uniq, inverse = np.unique(labels, return_inverse=True)
    if uniq[0] != 0:
        uniq = np.concatenate([[0], uniq])
        inverse = inverse + 1
    return inverse.reshape(labels.shape).astype(np.int32)


def fibre_directions(
    grey: np.ndarray,
    labels: np.ndarray,
    *,
    method: DirectionMethod = "structure_tensor",
    sigma: float = 1.0,
) -> FibreField:
    """One fibre direction per cluster from the image gradients (thesis 5.2.2).

    Parameters
    ----------
    grey : (H, W) float
        Grey image (:func:`to_grey`).
    labels : (H, W) int
        Clusters from :func:`fibre_clusters`, 0 outside the fleece.
    method : {"structure_tensor", "gradient_sum"}
        ``structure_tensor``: fibres run perpendicular to the leading eigenvector of
        ``sum g g^T`` over the cluster.  ``gradient_sum``: eq. 5.1 as written, the
        direction of ``sum g`` (which cancels on fibres and points across them).
    sigma : float
        Gaussian pre-smoothing of the grey image, px (0: none), so that the 3x3
        Sobel sees fibres rather than sensor noise.

    Returns
    -------
    FibreField
    """
    grey = np.asarray(grey, np.float64)
    labels = np.asarray(labels)
    if grey.shape != labels.shape:
        raise ConfigError(f"grey image {grey.shape} and labels {labels.shape} differ in shape")
    if method not in ("structure_tensor", "gradient_sum"):
        raise ConfigError(f"unknown fibre-direction method {method!r}")
    g = ndimage.gaussian_filter(grey, sigma) if sigma > 0 else grey
    gx = ndimage.sobel(g, axis=1)
    gy = ndimage.sobel(g, axis=0)
    lab = labels.ravel()
    k = int(lab.max()) + 1
    if k < 2:
        raise EmptyMaskError("no fibre clusters (empty labels)")
    inside = lab > 0
    lab_in = lab[inside]
    gxi, gyi = gx.ravel()[inside], gy.ravel()[inside]

    def per_label(values: np.ndarray) -> np.ndarray:
        return np.bincount(lab_in, weights=values, minlength=k)

    if method == "structure_tensor":
        jxx, jyy, jxy = per_label(gxi * gxi), per_label(gyi * gyi), per_label(gxi * gyi)
        gradient_angle = 0.5 * np.arctan2(2.0 * jxy, jxx - jyy)
        fibre_angle = gradient_angle + 0.5 * np.pi
        trace = jxx + jyy
        coherence = np.sqrt((jxx - jyy) ** 2 + 4.0 * jxy**2) / np.maximum(trace, 1e-300)
        directions = np.column_stack([np.cos(fibre_angle), np.sin(fibre_angle)])
    else:
        sx, sy = per_label(gxi), per_label(gyi)
        total = per_label(np.hypot(gxi, gyi))
        norm = np.hypot(sx, sy)
        coherence = norm / np.maximum(total, 1e-300)
        safe = norm > 0
        directions = np.zeros((k, 2))
        directions[safe] = np.column_stack([sx[safe], sy[safe]]) / norm[safe, None]
        directions[~safe] = (1.0, 0.0)
    directions[0] = (1.0, 0.0)
    coherence[0] = 0.0
    return FibreField(labels=labels.astype(np.int32), directions=directions,
                      coherence=np.clip(coherence, 0.0, 1.0), method=method)


def sample_in_mask(mask: np.ndarray, *, count: int, seed: int = 0,
                   jitter: float = 0.5) -> tuple[np.ndarray, float]:
    """About ``count`` points on a jittered square lattice inside a mask.

    Parameters
    ----------
    mask : (H, W) bool
    count : int
        Wanted number of points (the result is within 1% of it for masks of more
        than a few hundred pixels).
    seed : int
        Seed of the jitter.
    jitter : float
        Jitter amplitude as a fraction of the spacing (0: regular lattice).

    Returns
    -------
    points : (N, 2) float64
        ``(x, y)`` pixel positions.
    spacing : float
        Lattice spacing, px.
    """
    mask = np.asarray(mask, bool)
    if count < 1:
        raise ConfigError(f"particle count must be at least 1, got {count}")
    area = int(mask.sum())
    if area == 0:
        raise EmptyMaskError("the fleece mask is empty: no particles to sample")
    h, w = mask.shape
    spacing = np.sqrt(area / count)
    for attempt in range(8):  # the count of lattice points inside the mask fixes the spacing
        pts = _lattice(mask, spacing)
        ratio = len(pts) / count
        if (len(pts) and abs(ratio - 1.0) < 0.01) or attempt == 7:
            break
        spacing *= np.sqrt(ratio) if len(pts) else 0.5
    if len(pts) == 0:
        raise EmptyMaskError("no particles fall inside the fleece mask")
    rng = np.random.default_rng(seed)
    pts = pts + rng.uniform(-0.5, 0.5, pts.shape) * (jitter * spacing)
    pts[:, 0] = np.clip(pts[:, 0], 0.0, w - 1e-6)
    pts[:, 1] = np.clip(pts[:, 1], 0.0, h - 1e-6)
    return pts, float(spacing)


def _lattice(mask: np.ndarray, spacing: float) -> np.ndarray:
    h, w = mask.shape
    xs = np.arange(spacing / 2, w, spacing)
    ys = np.arange(spacing / 2, h, spacing)
    gx, gy = np.meshgrid(xs, ys)
    inside = mask[gy.astype(int), gx.astype(int)]
    return np.column_stack([gx[inside], gy[inside]])


@dataclass
class Body:
    """Particles of a fleece, ready for :class:`~woolview.physics.mpm.MPMSolver`.

    Attributes
    ----------
    positions : (N, dim) float64
        Rest positions, m (body frame: see the module docstring).
    rest_px : (N, 2) float64
        Rest positions in before-photo pixels ``(x, y)``.
    volumes : (N,) float64
        Rest volume of each particle, m^3.
    fibres : (N, dim) float64
        Unit fibre direction of each particle (z = 0 in 3D).
    clusters : (N,) int32
        Fibre cluster of each particle (label of :attr:`fibre_field`).
    colours : (N, 3) uint8
        Before-photo colour at each particle's rest pixel (for renders).
    spacing : float
        Particle spacing, m; the solver grid is ``2 * spacing`` in 2D.
    dim : int
        2 (plane stress sheet) or 3 (slab).
    thickness : float
        Sheet / slab thickness, m.
    m_per_px : float
        Metres per photo pixel.
    image_shape : tuple
        ``(H, W)`` of the before photo.
    mask : (H, W) bool
        The before fleece.
    fibre_field : FibreField
    info : dict
        How the body was built (sampling method, counts), for reports.
    """

    positions: np.ndarray
    rest_px: np.ndarray
    volumes: np.ndarray
    fibres: np.ndarray
    clusters: np.ndarray
    colours: np.ndarray
    spacing: float
    dim: int
    thickness: float
    m_per_px: float
    image_shape: tuple[int, int]
    mask: np.ndarray
    fibre_field: FibreField
    info: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.positions)

    def px_to_m(self, xy: np.ndarray) -> np.ndarray:
        return np.asarray(xy, np.float64) * self.m_per_px

    def m_to_px(self, xy: np.ndarray) -> np.ndarray:
        return np.asarray(xy, np.float64)[..., :2] / self.m_per_px


def build_body(
    image: np.ndarray,
    mask: np.ndarray,
    *,
    particles: int = 50_000,
    dim: int = 2,
    thickness: float = 0.04,
    mm_per_px: float = DEFAULT_MM_PER_PX,
    n_clusters: int = 800,
    direction_method: DirectionMethod = "structure_tensor",
    mesh=None,
    seed: int = 0,
) -> Body:
    """The scene builder: before photo + fleece mask -> simulated :class:`Body`.

    Parameters
    ----------
    image : (H, W, 3) uint8
        The before photo.
    mask : (H, W) bool
        The before fleece (:func:`woolview.segment.segment_fleece`).
    particles : int
        Wanted number of particles (thesis: 50,000).
    dim : {2, 3}
        2: a plane-stress sheet in the photo plane; 3: a slab of ``thickness``.
    thickness : float
        Sheet / slab thickness, m (a greasy fleece on the table: 3-6 cm).
    mm_per_px : float
        Pixel size, mm.
    n_clusters : int
        SLIC fibre clusters (thesis: 800).
    direction_method : {"structure_tensor", "gradient_sum"}
    mesh : trimesh.Trimesh, optional
        A 3D fleece mesh in the body frame (metres; see
        :func:`woolview.physics.mesh.align_mesh`); particles are then sampled
        inside it instead of the extruded mask.  Implies ``dim=3``.
    seed : int
        Seed of the particle jitter.

    Returns
    -------
    Body
    """
    if dim not in (2, 3):
        raise ConfigError(f"dim must be 2 or 3, got {dim}")
    if not (mm_per_px > 0 and np.isfinite(mm_per_px)):
        raise ConfigError(f"pixel size must be positive, got {mm_per_px} mm")
    if not (thickness > 0 and np.isfinite(thickness)):
        raise ConfigError(f"thickness must be positive, got {thickness} m")
    if particles < 1:
        raise ConfigError(f"particle count must be at least 1, got {particles}")
    image = np.asarray(image)
    mask = _check_mask(mask, image.shape[:2])
    if not mask.any():
        raise EmptyMaskError("the fleece mask is empty: no particles to sample")
    m_per_px = mm_per_px / 1000.0
    labels = fibre_clusters(image, mask, n_clusters=n_clusters, seed=seed)
    field_ = fibre_directions(to_grey(image), labels, method=direction_method)
    h, w = mask.shape
    info: dict = {"requested_particles": int(particles), "clusters": field_.num_clusters,
                  "direction_method": direction_method}

    if mesh is not None:
        from .mesh import sample_in_mesh

        dim = 3
        pos, spacing, how = sample_in_mesh(mesh, count=particles, seed=seed)
        rest_px = pos[:, :2] / m_per_px
        volumes = np.full(len(pos), spacing**3)
        info["sampling"] = f"mesh ({how})"
        thickness = float(np.ptp(pos[:, 2]) + spacing)
    elif dim == 2:
        rest_px, spacing_px = sample_in_mask(mask, count=particles, seed=seed)
        spacing = spacing_px * m_per_px
        pos = rest_px * m_per_px
        volumes = np.full(len(pos), spacing * spacing * thickness)
        info["sampling"] = "mask (plane stress sheet)"
    else:
        area_m2 = mask.sum() * m_per_px**2
        spacing = float(np.cbrt(area_m2 * thickness / particles))
        layers = max(1, int(round(thickness / spacing)))
        dz = thickness / layers
        per_layer = max(1, int(round(particles / layers)))
        pts, spacing_px = sample_in_mask(mask, count=per_layer, seed=seed)
        spacing = spacing_px * m_per_px
        rng = np.random.default_rng(seed + 1)
        z = (np.arange(layers) + 0.5) * dz
        rest_px = np.tile(pts, (layers, 1))
        zz = np.repeat(z, len(pts)) + rng.uniform(-0.25, 0.25, len(rest_px)) * dz
        pos = np.column_stack([rest_px * m_per_px, zz])
        volumes = np.full(len(pos), spacing * spacing * dz)
        info["sampling"] = f"mask extruded ({layers} layers)"
    if len(pos) == 0:
        raise EmptyMaskError("no particles fall inside the fleece")
    ix = np.clip(rest_px[:, 0].astype(int), 0, w - 1)
    iy = np.clip(rest_px[:, 1].astype(int), 0, h - 1)
    lab = labels[iy, ix]
    if np.any(lab == 0):  # mesh particles outside the photo's mask: nearest cluster
        _, idx = ndimage.distance_transform_edt(labels == 0, return_indices=True)
        out = lab == 0
        lab[out] = labels[idx[0][iy[out], ix[out]], idx[1][iy[out], ix[out]]]
    fib2 = field_.directions[lab]
    fibres = fib2 if dim == 2 else np.column_stack([fib2, np.zeros(len(fib2))])
    img = image if image.ndim == 3 else np.repeat(image[..., None], 3, axis=2)
    colours = img[iy, ix, :3].astype(np.uint8)
    info["particles"] = int(len(pos))
    return Body(
        positions=np.ascontiguousarray(pos, np.float64),
        rest_px=np.ascontiguousarray(rest_px, np.float64),
        volumes=volumes,
        fibres=np.ascontiguousarray(fibres, np.float64),
        clusters=lab.astype(np.int32),
        colours=colours,
        spacing=float(spacing),
        dim=dim,
        thickness=float(thickness),
        m_per_px=m_per_px,
        image_shape=(h, w),
        mask=mask,
        fibre_field=field_,
        info=info,
    )


def _check_mask(mask: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ConfigError(f"mask must be 2D (H, W), got shape {mask.shape}")
    if tuple(mask.shape) != tuple(shape):
        raise ConfigError(f"mask {mask.shape} and image {tuple(shape)} differ in size")
    return mask.astype(bool)
