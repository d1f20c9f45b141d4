"""The fracture simulation as the app runs it: plain functions for a background
worker (the scene, the pull, :func:`woolview.physics.simulate`, the export) and the
pictures the views show of it (particles by damage, the damage in the before
frame, the deformed mesh). No Qt.
"""

from __future__ import annotations

import inspect
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import ConfigError
from ..core.progress import CancelArg, ProgressCallback, check_cancel, report
from ..core.types import ImagePair
from ..physics.body import DEFAULT_MM_PER_PX
from ..physics.material import SimulationParams
from ..physics.pull import PullPath, RegistrationArrays

__all__ = ["DAMAGE_RAMP", "EXPORT_FILES", "FrameCallback", "SceneCallback", "SimulationInputs",
           "SimulationRun", "SimulationScene", "SimulationSettings", "damage_colours",
           "damage_layer", "export_run", "frame_mesh", "nearest_particle_map",
           "particle_picture", "simulate_pull", "streams_frames"]

SIM_STAGES = ("scene", "simulate", "views")
"""The stages :func:`simulate_pull` reports, in order."""
EXPORT_FILES = ("frames", "animation.gif", "tracks.csv", "tracks.npz", "damage.png",
                "damage.npz", "particles.npz", "fibres.png", "mesh_rest.ply",
                "mesh_deformed.ply", "pull.json", "params.json", "report.json")
"""What an exported simulation folder holds (``woolview simulate``'s files)."""
DAMAGE_RAMP = np.array([[70, 130, 255], [60, 210, 190], [250, 220, 60], [235, 40, 40]],
                       np.float64)
"""Intact (blue) -> teal -> yellow -> torn (red), for damage 0 to 1."""
INTACT_ALPHA = 120
"""Opacity (of 255) of an intact particle in a frame picture; a torn one is opaque."""
PICTURE_MAX_SIDE = 1400
"""Longest side of the frame and damage pictures, px (the photo's where smaller)."""

FrameCallback = Callable[[int, float, np.ndarray, np.ndarray], None]
"""``on_frame(k, time_s, positions_m, damage)`` after each recorded frame."""


@dataclass(frozen=True)
class SimulationSettings:
    """What the Simulate panel sets (the rest as ``woolview simulate``'s defaults)."""

    particles: int = 10_000
    frames: int = 20
    device: str = "cpu"
    clusters: int = 800
    seed: int = 0
    mm_per_px: float = DEFAULT_MM_PER_PX
    pull_order: str = "together"

    @property
    def m_per_px(self) -> float:
        return self.mm_per_px / 1000.0


@dataclass
class SimulationInputs:
    """A snapshot of the session for one simulation (taken on the UI thread).

    Attributes
    ----------
    before : (H, W, 3) uint8
    before_mask : (H, W) bool or None
        The registration's before fleece (None: segmented in the worker).
    registration : RegistrationArrays or None
        For an inferred pull, and for the tracks and errors of an export.
    pull : PullPath or None
        The user's pull; None infers it from ``registration``.
    params : SimulationParams
    settings : SimulationSettings
    """

    before: np.ndarray
    before_mask: np.ndarray | None
    registration: RegistrationArrays | None
    pull: PullPath | None
    params: SimulationParams
    settings: SimulationSettings


@dataclass(frozen=True)
class SimulationScene:
    """What the frames view needs to draw frames of a simulation, known before it runs.

    Attributes
    ----------
    pull : PullPath
    m_per_px : float
    spacing_px : float
        Particle spacing.
    canvas : (x0, y0, x1, y1)
        Photo-pixel bounds of the frames: the photo and where the grippers go
        (a finished run: and wherever the wool went).
    frames : int
        Frames after the rest state.
    """

    pull: PullPath
    m_per_px: float
    spacing_px: float
    canvas: tuple[float, float, float, float]
    frames: int


SceneCallback = Callable[[SimulationScene], None]


@dataclass
class SimulationRun:
    """A finished simulation and what the views need of it.

    Attributes
    ----------
    inputs : SimulationInputs
    pull : PullPath
        The pull simulated (the inferred one for an inferred pull).
    body : Body
    result : SimulationResult
    rest_mesh : trimesh.Trimesh
        The before fleece extruded (``woolview simulate``'s ``mesh_rest.ply``).
    pixel_index : (h, w) int32
        Nearest particle of each before-fleece pixel of the damage picture (-1
        outside the fleece), at ``layer_shape`` over the photo.
    canvas : (x0, y0, x1, y1)
        Photo-pixel bounds of the frames (the photo and wherever the wool went).
    seconds : float
    """

    inputs: SimulationInputs
    pull: PullPath
    body: Any
    result: Any
    rest_mesh: Any
    pixel_index: np.ndarray
    canvas: tuple[float, float, float, float]
    seconds: float
    info: dict = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return int(self.result.num_frames)

    @property
    def spacing_px(self) -> float:
        return float(self.body.spacing / self.body.m_per_px)

    @property
    def scene(self) -> SimulationScene:
        return SimulationScene(self.pull, float(self.body.m_per_px), self.spacing_px,
                               self.canvas, self.num_frames - 1)

    def torn_fraction(self, frame: int = -1) -> float:
        return float(np.mean(self.result.damage[frame] > 0.5))

    def describe(self) -> str:
        info = self.result.info
        return (f"{info['particles']:,} particles, {info['substeps']:,} substeps on "
                f"{info['device']} in {self.seconds:.1f} s; "
                f"{100 * self.torn_fraction():.1f} % of the wool torn")


def streams_frames() -> bool:
    """Whether :func:`woolview.physics.simulate` hands each frame over as it is
    recorded (an ``on_frame`` keyword); else the frames arrive with the result."""
    from ..physics.driver import simulate

    return "on_frame" in inspect.signature(simulate).parameters


def _canvas(shape: tuple[int, int], pull: PullPath, m_per_px: float,
            positions_px: np.ndarray | None = None) -> tuple[float, float, float, float]:
    h, w = shape
    x0, y0, x1, y1 = 0.0, 0.0, float(w), float(h)
    ends = pull.end_positions_px(m_per_px=m_per_px)
    r = np.array([g.radius for g in pull.grippers])
    x0, y0 = min(x0, float((ends[:, 0] - r).min())), min(y0, float((ends[:, 1] - r).min()))
    x1, y1 = max(x1, float((ends[:, 0] + r).max())), max(y1, float((ends[:, 1] + r).max()))
    if positions_px is not None and positions_px.size:
        fin = positions_px[np.isfinite(positions_px).all(axis=-1)]
        if len(fin):
            x0, y0 = min(x0, float(fin[:, 0].min())), min(y0, float(fin[:, 1].min()))
            x1, y1 = max(x1, float(fin[:, 0].max())), max(y1, float(fin[:, 1].max()))
    pad = 0.02 * max(x1 - x0, y1 - y0)
    return (math.floor(x0 - pad), math.floor(y0 - pad), math.ceil(x1 + pad), math.ceil(y1 + pad))


def simulate_pull(inputs: SimulationInputs, progress: ProgressCallback | None = None,
                  cancel: CancelArg = None, *, on_scene: SceneCallback | None = None,
                  on_frame: FrameCallback | None = None) -> SimulationRun:
    """Build the scene, get the pull and simulate it (runs in a worker).

    The body is built as ``woolview simulate`` builds it (same particles,
    clusters and seed), so that :func:`export_run` writes this very run.
    ``on_scene`` is called once the scene is built, before the simulation;
    ``on_frame`` after each frame where the library hands frames over as they
    are recorded (:func:`streams_frames`).

    Raises
    ------
    WoolviewError
        Bad parameters or pull (:class:`ConfigError`), no wool in the mask or no
        removed wool to infer a pull from (:class:`EmptyMaskError`), a blow-up
        (:class:`~woolview.physics.SimulationError`).
    """
    from ..physics.body import build_body
    from ..physics.driver import simulate
    from ..physics.mesh import mesh_from_mask
    from ..physics.pull import infer_pull
    from ..segment import segment_fleece

    t0 = time.perf_counter()
    st = inputs.settings
    report(progress, "scene", 0.0)
    if inputs.pull is None:
        if inputs.registration is None:
            raise ConfigError("no registration to infer the pull from: run the registration "
                              "(Ctrl+R) or place grippers (G)")
        pull = infer_pull(inputs.registration, m_per_px=st.m_per_px, order=st.pull_order)
    else:
        pull = inputs.pull
    shape = inputs.before.shape[:2]
    pull.check_inside(shape)
    mask = inputs.before_mask if inputs.before_mask is not None else segment_fleece(inputs.before)
    check_cancel(cancel)
    report(progress, "scene", 0.1)
    body = build_body(inputs.before, mask, particles=st.particles, mm_per_px=st.mm_per_px,
                      n_clusters=st.clusters, seed=st.seed)
    report(progress, "scene", 1.0)
    check_cancel(cancel)
    if on_scene is not None:
        on_scene(SimulationScene(pull, float(body.m_per_px), float(body.spacing / body.m_per_px),
                                 _canvas(shape, pull, body.m_per_px), st.frames))
    extra: dict[str, Any] = {}
    if on_frame is not None and streams_frames():
        extra["on_frame"] = on_frame
    result = simulate(body, pull, material=inputs.params.material, solver=inputs.params.solver,
                      frames=st.frames, device=st.device, progress=progress, cancel=cancel,
                      **extra)
    check_cancel(cancel)
    report(progress, "views", 0.0)
    spacing_px = body.spacing / body.m_per_px
    rest_mesh = mesh_from_mask(mask, thickness=body.thickness, m_per_px=body.m_per_px,
                               spacing_px=max(4.0, 1.5 * spacing_px))
    report(progress, "views", 0.5)
    index = nearest_particle_map(result.rest_px, mask)
    all_px = result.positions[..., :2].reshape(-1, 2).astype(np.float64) / result.m_per_px
    canvas = _canvas(shape, pull, body.m_per_px, all_px)
    report(progress, "views", 1.0)
    return SimulationRun(inputs, pull, body, result, rest_mesh, index, canvas,
                         time.perf_counter() - t0)


def export_run(run: SimulationRun, pair: ImagePair, out_dir: Path,
               progress: ProgressCallback | None = None, cancel: CancelArg = None
               ) -> dict[str, Any]:
    """Write the run shown as ``woolview simulate`` writes a run into ``out_dir``.

    :func:`woolview.physics.write_simulation` writes the result in memory (the
    particles written are those shown; nothing is simulated again); the folder
    holds ``INCOMPLETE.txt`` until its ``report.json`` lands. Returns its dict,
    with ``"same"``: whether the particles written are those shown.
    """
    from ..physics import write_simulation
    from ..segment import segment_fleece

    inp = run.inputs
    reg = inp.registration
    before_mask = inp.before_mask if inp.before_mask is not None else (
        reg.before_mask if reg is not None else segment_fleece(pair.before))
    after_mask = reg.after_mask if reg is not None else segment_fleece(pair.after)
    out = write_simulation(out_dir, run.result, run.body, run.pull, inp.params, pair,
                           before_mask, after_mask, registration=reg, seed=inp.settings.seed,
                           progress=progress, cancel=cancel)
    with np.load(out["files"]["particles"]) as written:
        out["same"] = bool(np.array_equal(written["positions_m"], run.result.positions))
    return out


# ---- pictures --------------------------------------------------------------------

def damage_colours(damage: np.ndarray) -> np.ndarray:
    """``(N, 3)`` uint8: each damage in [0, 1] on :data:`DAMAGE_RAMP`."""
    t = np.clip(np.nan_to_num(np.asarray(damage, np.float64)), 0.0, 1.0) * (len(DAMAGE_RAMP) - 1)
    lo = np.minimum(np.floor(t).astype(int), len(DAMAGE_RAMP) - 2)
    frac = (t - lo)[..., None]
    return ((1 - frac) * DAMAGE_RAMP[lo] + frac * DAMAGE_RAMP[lo + 1]).astype(np.uint8)


def _picture_scale(width: float, height: float, max_side: int) -> float:
    return min(1.0, max_side / max(width, height, 1.0))


def particle_picture(positions_px: np.ndarray, damage: np.ndarray,
                     canvas: tuple[float, float, float, float], *, spacing_px: float,
                     max_side: int = PICTURE_MAX_SIDE) -> np.ndarray:
    """The particles of one frame coloured by damage: an RGBA picture of ``canvas``
    (transparent where no wool is), the torn particles drawn last (on top).

    Parameters
    ----------
    positions_px : (N, 2) float
        Photo px.
    damage : (N,) float
    canvas : (x0, y0, x1, y1)
        Photo-px bounds the picture covers.
    spacing_px : float
        Particle spacing: each particle is a square this wide, so the sheet has no holes.

    Returns
    -------
    (h, w, 4) uint8
    """
    x0, y0, x1, y1 = canvas
    s = _picture_scale(x1 - x0, y1 - y0, max_side)
    w, h = max(1, int(round((x1 - x0) * s))), max(1, int(round((y1 - y0) * s)))
    out = np.zeros((h, w, 4), np.uint8)
    p = np.asarray(positions_px, np.float64)[:, :2]
    d = np.asarray(damage, np.float64)
    ok = np.isfinite(p).all(axis=1)
    order = np.argsort(d[ok], kind="stable")
    p, d = p[ok][order], d[ok][order]
    colour = np.empty((len(p), 4), np.uint8)
    colour[:, :3] = damage_colours(d)
    # intact wool lets the photo show through; torn wool stands out
    colour[:, 3] = (INTACT_ALPHA + (255 - INTACT_ALPHA) * np.clip(d, 0.0, 1.0)).astype(np.uint8)
    side = max(1, int(math.ceil(1.3 * spacing_px * s)))  # no holes between jittered particles
    ix = np.floor((p[:, 0] - x0) * s - side / 2).astype(np.int64)
    iy = np.floor((p[:, 1] - y0) * s - side / 2).astype(np.int64)
    for oy in range(side):
        for ox in range(side):
            jx, jy = ix + ox, iy + oy
            inside = (jx >= 0) & (jx < w) & (jy >= 0) & (jy < h)
            out[jy[inside], jx[inside]] = colour[inside]
    return out


def nearest_particle_map(rest_px: np.ndarray, mask: np.ndarray, *,
                         max_side: int = PICTURE_MAX_SIDE) -> np.ndarray:
    """For each before-fleece pixel of a (downsampled) picture, its nearest particle at
    rest; -1 outside the fleece. ``(h, w)`` int32, over the whole photo."""
    from scipy.spatial import cKDTree

    mask = np.asarray(mask, bool)
    H, W = mask.shape
    s = _picture_scale(W, H, max_side)
    h, w = max(1, int(round(H * s))), max(1, int(round(W * s)))
    ys = np.minimum(((np.arange(h) + 0.5) / s).astype(int), H - 1)
    xs = np.minimum(((np.arange(w) + 0.5) / s).astype(int), W - 1)
    small = mask[np.ix_(ys, xs)]
    out = np.full((h, w), -1, np.int32)
    rows, cols = np.nonzero(small)
    if len(rows) and len(rest_px):
        pts = np.column_stack([xs[cols], ys[rows]]).astype(np.float64)
        _, idx = cKDTree(np.asarray(rest_px, np.float64)[:, :2]).query(pts, k=1, workers=-1)
        out[rows, cols] = idx
    return out


def damage_layer(pixel_index: np.ndarray, damage: np.ndarray) -> np.ndarray:
    """The damage of one frame in the before frame, as an RGBA layer for the before
    photo: torn wool opaque red, intact wool clear. ``(h, w, 4)`` uint8."""
    inside = pixel_index >= 0
    d = np.zeros(pixel_index.shape, np.float64)
    d[inside] = np.clip(np.asarray(damage, np.float64)[pixel_index[inside]], 0.0, 1.0)
    out = np.zeros(pixel_index.shape + (4,), np.uint8)
    out[..., :3] = damage_colours(d)
    alpha = np.where(inside & (d >= 0.02), 40.0 + 190.0 * d ** 0.7, 0.0)
    out[..., 3] = alpha.astype(np.uint8)
    return out


def frame_mesh(run: SimulationRun, frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rest mesh moved with the particles of ``frame`` (faces torn apart dropped):
    vertices ``(V, 3)`` m with y up (as seen from above the table), faces ``(F, 3)``
    and each vertex's damage ``(V,)``."""
    from ..physics.mesh import deform_mesh

    res = run.result
    mesh = deform_mesh(run.rest_mesh, run.body.positions, res.positions[frame].astype(np.float64),
                       damage=res.damage[frame])
    verts = np.asarray(mesh.vertices, np.float64).copy()
    verts[:, 1] *= -1.0  # image y points down; seen from above the table it points up
    damage = np.asarray(mesh.vertex_attributes.get("damage", np.zeros(len(verts))), np.float64)
    return verts, np.asarray(mesh.faces, np.int64), damage
