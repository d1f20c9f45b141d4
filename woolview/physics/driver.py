"""The fracture simulation driver: body + pull -> frames, tracks and damage, and the
files ``woolview simulate`` writes.

:func:`simulate` runs one simulation on arrays and returns a
:class:`SimulationResult`; :func:`run_simulation` goes from two photo files to an
output folder (frames, animation, tracks, damage image, meshes, report) and is what
the command line and the desktop app call.  A material fit calls :func:`simulate`
once per candidate and scores it with :func:`simulation_errors` (thesis eqs. 5.2 to
5.4).
"""

from __future__ import annotations

import io
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.atomic import (
    atomic_save_npz,
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
)
from ..core.errors import ConfigError
from ..core.progress import CancelArg, ProgressCallback, check_cancel, report
from ..core.encode import png_bytes
from .body import DEFAULT_MM_PER_PX, Body, DirectionMethod, build_body
from .material import (
    MaterialParams,
    SimulationParams,
    SolverSettings,
    load_params,
    parse_params,
)
from .mpm import Ground, MPMSolver, SimulationError, stable_dt
from .pull import (
    DEFAULT_GAP_PX,
    PullPath,
    RegistrationArrays,
    first_meeting,
    infer_pull,
    load_pull,
    load_registration,
    parse_pull,
    two_cells_px,
)
from .render import damage_image, damage_rgb, particle_mask, render_particles

MAX_FRAMES = 1000


@dataclass
class SimulationResult:
    """Particle states at the recorded frames of one simulation.

    Attributes
    ----------
    times : (K,) float64
        Simulated time of each frame, s; frame 0 is the rest state.
    positions : (K, N, dim) float32
        Particle positions, m (body frame).
    damage : (K, N) float32
        Phase-field damage in [0, 1].
    driving_force : (N,) float32
        Largest crack driving force each particle saw (0: never stressed past
        ``sigma_crit``).
    rest_px : (N, 2) float64
        Rest positions, before-photo px.
    m_per_px : float
    track_index : (P,) int64
        Particle followed for each tracked point (the nearest at rest, as in 5.5.3.1).
    track_rest_px : (P, 2) float64
        The tracked points as given, px.
    dt : float
        Substep, s.
    substeps : int
    info : dict
        Timings, device, counts.
    """

    times: np.ndarray
    positions: np.ndarray
    damage: np.ndarray
    driving_force: np.ndarray
    rest_px: np.ndarray
    m_per_px: float
    track_index: np.ndarray
    track_rest_px: np.ndarray
    dt: float
    substeps: int
    info: dict = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return len(self.times)

    def positions_px(self, frame: int = -1) -> np.ndarray:
        """``(N, 2)`` particle positions of a frame in before-photo px (the rig's
        camera is fixed, so these are after-photo px too)."""
        return self.positions[frame][:, :2].astype(np.float64) / self.m_per_px

    def tracks_px(self) -> np.ndarray:
        """``(K, P, 2)`` tracked points at every frame, px."""
        return self.positions[:, self.track_index, :2].astype(np.float64) / self.m_per_px

    def final_tracks_px(self) -> np.ndarray:
        """``(P, 2)`` final positions of the tracked points, px."""
        return self.tracks_px()[-1]

    def correspondences(self, frame: int = -1, *, max_damage: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
        """Physics correspondences: particle rest px -> px at ``frame``.

        Particles more damaged than ``max_damage`` (torn wool) are left out.

        Returns
        -------
        before_xy, after_xy : (M, 2) float64
        """
        keep = self.damage[frame] <= max_damage
        return self.rest_px[keep].copy(), self.positions_px(frame)[keep]


def _domain(body: Body, pull: PullPath | None, dx: float, margin_cells: int):
    pos = body.positions
    lo = pos.min(axis=0).copy()
    hi = pos.max(axis=0).copy()
    if pull is not None:
        ends = pull.end_positions_px(m_per_px=body.m_per_px) * body.m_per_px
        starts = np.array([g.position for g in pull.grippers]) * body.m_per_px
        r = np.array([g.radius for g in pull.grippers]) * body.m_per_px
        for p in (starts, ends):
            lo[:2] = np.minimum(lo[:2], (p - r[:, None]).min(axis=0))
            hi[:2] = np.maximum(hi[:2], (p + r[:, None]).max(axis=0))
    extent = hi - lo
    # room for the sheet to spread sideways as it is pulled
    pad = 0.1 * extent + margin_cells * dx
    if body.dim == 3:
        pad[2] = margin_cells * dx
        hi[2] = max(hi[2] + 2.0 * body.thickness, hi[2] + 8 * dx)
        lo[2] = 0.0
    lo = lo - pad
    hi = hi + pad
    photo = np.array([body.image_shape[1], body.image_shape[0]]) * body.m_per_px
    if np.any((hi[:2] - lo[:2]) > 5.0 * photo):
        raise ConfigError(
            f"the pull reaches {float((hi[:2] - lo[:2]).max()):.2f} m across, far beyond the "
            f"{photo[0]:.2f} x {photo[1]:.2f} m photo; shorten it"
        )
    return lo, hi


def simulate(
    body: Body,
    pull: PullPath,
    *,
    material: MaterialParams | None = None,
    solver: SolverSettings | None = None,
    frames: int = 20,
    device: str = "cpu",
    track_px: np.ndarray | None = None,
    on_frame: Callable[[int, float, np.ndarray, np.ndarray], None] | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelArg = None,
) -> SimulationResult:
    """Pull a fleece body and record frames (thesis 5.3.1).

    Parameters
    ----------
    body : Body
        From :func:`~woolview.physics.body.build_body`.
    pull : PullPath
        Grippers in before-photo px.
    material : MaterialParams, optional
    solver : SolverSettings, optional
    frames : int
        Recorded frames after the rest state, evenly spaced up to the end (the
        grippers' stop plus ``solver.hold_time``).
    device : str
        Warp device: ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
    track_px : (P, 2) float, optional
        Points to follow, before-photo px; each follows its nearest particle.
    on_frame : callable(k, time_s, positions_m, damage), optional
        Called with every recorded frame as it is reached (the rest state is
        frame 0), so a viewer can show the run while it goes on; the arrays are
        the frame's own copies, ``(N, dim)`` metres and ``(N,)`` in [0, 1].
    progress : callable, optional
        ``progress("simulate", fraction)`` after each frame.
    cancel : CancelToken or callable, optional
        Checked between frames (and every few hundred substeps on the CPU);
        raises :class:`~woolview.core.errors.Cancelled`.

    Returns
    -------
    SimulationResult

    Raises
    ------
    ConfigError
        A gripper outside the photo or holding no wool, two grippers that meet, a
        pull far beyond the photo, or too many substeps.
    SimulationError
        The simulation blew up (NaN) or left its grid.
    """
    material = material or MaterialParams()
    solver = solver or SolverSettings()
    if not (1 <= int(frames) <= MAX_FRAMES):
        raise ConfigError(f"frames must be between 1 and {MAX_FRAMES}, got {frames}")
    frames = int(frames)
    pull.check_inside(body.image_shape)
    dim = body.dim
    dx = math.sqrt(solver.particles_per_cell) * body.spacing
    grippers = pull.to_grippers(m_per_px=body.m_per_px, dim=dim)
    held = grippers.held_by(body.positions)
    for i in range(len(grippers)):
        if not np.any(held == i):
            x, y = pull.grippers[i].position
            raise ConfigError(f"gripper {i + 1} at ({x:.0f}, {y:.0f}) px holds no wool: "
                              "no particle lies within its radius")
    cell_px = dx / body.m_per_px
    meeting = first_meeting(pull, m_per_px=body.m_per_px, gap_px=cell_px)
    if meeting is not None:
        t_meet, i, j = meeting
        raise ConfigError(
            f"grippers {i + 1} and {j + 1} come within one simulation cell ({cell_px:.0f} px) "
            f"of each other at t = {t_meet:.2f} s, crushing the wool between them; stop "
            "them earlier or move them apart"
        )
    end_time = pull.end_time + solver.hold_time
    dt_max = solver.dt or stable_dt(material, dx=dx, plane_stress=dim == 2,
                                    pull_speed=pull.max_speed, cfl=solver.cfl)
    per_frame = max(1, math.ceil(end_time / dt_max / frames))
    substeps = per_frame * frames
    if substeps > solver.max_substeps:
        raise ConfigError(
            f"the run needs {substeps} substeps (dt {dt_max:.2e} s over {end_time:.2f} s), more "
            f"than solver.max_substeps = {solver.max_substeps}; soften the material or shorten the pull"
        )
    dt = end_time / substeps
    lo, hi = _domain(body, pull, dx, solver.margin_cells)
    if dim == 2:
        gravity, ground, support = None, None, True
    else:
        gravity = np.array([0.0, 0.0, -material.gravity])
        ground = Ground((0.0, 0.0, 1.0), 0.0, material.friction)
        support = False
    t0 = time.perf_counter()
    sim = MPMSolver(body.positions, body.volumes, body.fibres, material, dx=dx, lo=lo, hi=hi,
                    dt=dt, grippers=grippers, gravity=gravity, ground=ground,
                    support_friction=support, plane_stress=True, device=device)
    sim.prepare(per_frame)
    t_prepare = time.perf_counter() - t0

    n = len(body)
    k = frames + 1
    positions = np.empty((k, n, dim), np.float32)
    damage = np.empty((k, n), np.float32)
    positions[0] = sim.positions()
    damage[0] = sim.damage()
    times = np.zeros(k)
    if on_frame is not None:
        on_frame(0, 0.0, positions[0].copy(), damage[0].copy())
    chunk = per_frame if sim.device.is_cuda else min(per_frame, 250)
    t1 = time.perf_counter()
    for f in range(1, k):
        done = 0
        while done < per_frame:
            step = min(chunk, per_frame - done)
            sim.step(step)
            done += step
            if not sim.device.is_cuda:
                check_cancel(cancel)
        sim.check()
        positions[f] = sim.positions()
        damage[f] = sim.damage()
        times[f] = sim.time
        if not np.all(np.isfinite(positions[f])):
            raise SimulationError(f"simulation became unstable at t = {sim.time:.4f} s (NaN positions)")
        if on_frame is not None:
            on_frame(f, float(times[f]), positions[f].copy(), damage[f].copy())
        report(progress, "simulate", f / frames)
        check_cancel(cancel)
    sim.synchronize()
    t_run = time.perf_counter() - t1

    if track_px is None:
        track_rest = np.empty((0, 2))
        track_index = np.empty(0, np.int64)
    else:
        from scipy.spatial import cKDTree

        track_rest = np.asarray(track_px, np.float64).reshape(-1, 2)
        _, track_index = cKDTree(body.rest_px).query(track_rest, k=1)
        track_index = np.asarray(track_index, np.int64)
    info = {
        "device": str(sim.device),
        "dim": dim,
        "particles": n,
        "grid": list(sim.shape),
        "dx_m": dx,
        "dt_s": dt,
        "substeps": substeps,
        "substeps_per_frame": per_frame,
        "simulated_seconds": end_time,
        "held_particles": int(np.sum(held >= 0)),
        "prepare_seconds": round(t_prepare, 3),
        "run_seconds": round(t_run, 3),
        "steps_per_second": round(substeps / max(t_run, 1e-9), 1),
        "particle_steps_per_second": float(f"{substeps * n / max(t_run, 1e-9):.4g}"),
    }
    return SimulationResult(
        times=times, positions=positions, damage=damage, driving_force=sim.driving_force(),
        rest_px=body.rest_px.copy(), m_per_px=body.m_per_px, track_index=track_index,
        track_rest_px=track_rest, dt=dt, substeps=substeps, info=info,
    )


def simulation_errors(
    result: SimulationResult,
    *,
    after_mask: np.ndarray | None = None,
    before_xy: np.ndarray | None = None,
    after_xy: np.ndarray | None = None,
    spacing_px: float = 4.0,
    frame: int = -1,
) -> dict[str, float]:
    """How far a simulation is from the after photo (thesis eqs. 5.3 and 5.4).

    Parameters
    ----------
    result : SimulationResult
    after_mask : (H, W) bool, optional
        The after fleece; gives ``pixel_similarity`` = 1 - mean |P1 - P2| over the
        photo (eq. 5.4) and ``mask_iou``.
    before_xy, after_xy : (M, 2) float, optional
        Correspondences; each before point follows its nearest particle and
        ``correspondence_mse`` is the mean squared distance of the simulated
        positions to ``after_xy`` (eq. 5.3, px^2), ``correspondence_rmse`` its root.
    spacing_px : float
        Particle spacing in px (the disc each particle covers in the mask).
    frame : int

    Returns
    -------
    dict
    """
    out: dict[str, float] = {}
    if after_mask is not None:
        am = np.asarray(after_mask, bool)
        sim_mask = particle_mask(result.positions_px(frame), am.shape, radius_px=spacing_px)
        out["pixel_similarity"] = float(1.0 - np.mean(am != sim_mask))
        union = np.count_nonzero(am | sim_mask)
        out["mask_iou"] = float(np.count_nonzero(am & sim_mask) / union) if union else 1.0
    if before_xy is not None and after_xy is not None:
        from scipy.spatial import cKDTree

        b = np.asarray(before_xy, np.float64).reshape(-1, 2)
        a = np.asarray(after_xy, np.float64).reshape(-1, 2)
        if len(b) != len(a):
            raise ConfigError("before_xy and after_xy must have the same length")
        if len(b):
            _, idx = cKDTree(result.rest_px).query(b, k=1)
            sim = result.positions_px(frame)[idx]
            mse = float(np.mean(np.sum((sim - a) ** 2, axis=1)))
            out["correspondence_mse"] = mse
            out["correspondence_rmse"] = math.sqrt(mse)
    return out


# ---- from photos to an output folder -------------------------------------------

def _resolve_params(params: Any) -> SimulationParams:
    if params is None:
        return SimulationParams()
    if isinstance(params, (str, Path)):
        return load_params(params)
    return parse_params(params)


def _resolve_registration(registration: Any) -> RegistrationArrays | None:
    if registration is None or isinstance(registration, RegistrationArrays):
        return registration
    if isinstance(registration, (str, Path)):
        return load_registration(registration)
    raise ConfigError("registration must be RegistrationArrays or a registration.npz path")


def _resolve_pull(pull: Any, registration: RegistrationArrays | None, m_per_px: float,
                  particles: int, order: str = "together") -> PullPath:
    if isinstance(pull, str) and pull == "auto":
        if registration is None:
            raise ConfigError("--pull auto needs a registration (registration.npz or matches); "
                              "give one, or a pull file")
        gap = max(DEFAULT_GAP_PX, two_cells_px(registration.before_mask.sum(), particles))
        return infer_pull(registration, m_per_px=m_per_px, min_gap_px=gap, order=order)
    if isinstance(pull, (str, Path)):
        return load_pull(pull)
    return parse_pull(pull)


def _default_tracks(mask: np.ndarray, registration: RegistrationArrays | None,
                    count: int = 400) -> np.ndarray:
    if registration is not None and len(registration.before_xy):
        b = registration.before_xy
        h, w = mask.shape
        ix = np.clip(np.round(b[:, 0]).astype(int), 0, w - 1)
        iy = np.clip(np.round(b[:, 1]).astype(int), 0, h - 1)
        b = b[mask[iy, ix]]
        if len(b) > count:
            b = b[np.linspace(0, len(b) - 1, count).astype(int)]
        if len(b):
            return b
    from .body import sample_in_mask

    pts, _ = sample_in_mask(mask, count=count, jitter=0.0)
    return pts


def _fibre_picture(before: np.ndarray, body: Body, max_side: int = 1600) -> np.ndarray:
    import cv2
    from skimage.segmentation import find_boundaries

    ff = body.fibre_field
    img = np.asarray(before)[..., :3].copy()
    img[find_boundaries(ff.labels, mode="inner")] = (255, 200, 0)
    lab = ff.labels.ravel()
    ys, xs = np.divmod(np.nonzero(lab > 0)[0], ff.labels.shape[1])
    k = ff.num_clusters + 1
    count = np.bincount(lab[lab > 0], minlength=k).astype(float)
    cx = np.bincount(lab[lab > 0], weights=xs, minlength=k) / np.maximum(count, 1)
    cy = np.bincount(lab[lab > 0], weights=ys, minlength=k) / np.maximum(count, 1)
    half = 0.4 * np.sqrt(count)
    out = np.ascontiguousarray(img[..., ::-1])
    for i in np.nonzero(count > 0)[0]:  # one short line per cluster (~800), not per pixel
        d = ff.directions[i] * half[i]
        p0 = (int(cx[i] - d[0]), int(cy[i] - d[1]))
        p1 = (int(cx[i] + d[0]), int(cy[i] + d[1]))
        cv2.line(out, p0, p1, (255, 255, 0), 2, cv2.LINE_AA)
    out = out[..., ::-1]
    scale = min(1.0, max_side / max(out.shape[:2]))
    if scale < 1.0:
        out = cv2.resize(out, (round(out.shape[1] * scale), round(out.shape[0] * scale)),
                         interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(out)


def _gif_bytes(frames: list[np.ndarray], fps: float) -> bytes:
    import imageio.v3 as iio

    return iio.imwrite("<bytes>", np.stack(frames), extension=".gif",
                       duration=int(1000 / fps), loop=0)


def run_simulation(
    before_path: str | Path,
    after_path: str | Path,
    out_dir: str | Path,
    *,
    particles: int = 50_000,
    device: str = "cpu",
    params: SimulationParams | MaterialParams | dict | str | Path | None = None,
    pull: PullPath | dict | str | Path = "auto",
    pull_order: str = "together",
    frames: int = 20,
    dim: int = 2,
    thickness: float = 0.04,
    mm_per_px: float = DEFAULT_MM_PER_PX,
    clusters: int = 800,
    direction_method: DirectionMethod = "structure_tensor",
    mesh: str | Path | None = None,
    registration: RegistrationArrays | str | Path | None = None,
    track: np.ndarray | None = None,
    seed: int = 0,
    animation: bool = True,
    progress: ProgressCallback | None = None,
    cancel: CancelArg = None,
) -> dict[str, Any]:
    """Simulate the skirting pull of a photo pair and write every output file.

    Parameters
    ----------
    before_path, after_path : path
        The photo pair (the after photo gives the after fleece for the report's
        errors).
    out_dir : path
        Output folder (created).
    particles : int
        Wanted particle count (thesis: 50,000).
    device : {"cpu", "cuda", "cuda:N"}
    params : SimulationParams, MaterialParams, dict or JSON path, optional
        See :func:`~woolview.physics.material.load_params`.
    pull : "auto", PullPath, dict or JSON path
        ``"auto"`` infers it from ``registration`` (thesis 6.2).
    pull_order : {"together", "in_turn"}
        ``"auto"``: pull the removed pieces all at once or one after the other.
    frames : int
        Recorded frames after the rest state.
    dim : {2, 3}
        Plane-stress sheet or slab.
    thickness : float
        Sheet / slab thickness, m.
    mm_per_px : float
    clusters : int
        SLIC fibre clusters.
    direction_method : {"structure_tensor", "gradient_sum"}
    mesh : path, optional
        A fleece scan (.ply/.obj/.stl); aligned to the before fleece, particles
        sampled inside it (implies ``dim=3``).
    registration : RegistrationArrays or registration.npz path, optional
        Needed by ``pull="auto"``; its matches are also the default tracked
        points and give the report's correspondence error.
    track : (P, 2) float, optional
        Points to track, before-photo px (default: registration matches, else a
        grid over the fleece).
    seed : int
        Particle jitter seed; the same seed gives the same files.
    animation : bool
        Also write ``animation.gif`` (imageio).
    progress, cancel
        As for :func:`simulate`; stages ``scene``, ``simulate``, ``write``.

    Returns
    -------
    dict
        ``{"files": {name: path}, "report": {...}}``.

    Files
    -----
    ``frames/frame_NNN.png``, ``animation.gif``, ``tracks.csv``, ``tracks.npz``,
    ``damage.png``, ``damage.npz``, ``particles.npz``, ``fibres.png``,
    ``mesh_rest.ply``, ``mesh_deformed.ply``, ``pull.json``, ``params.json``,
    ``report.json``.
    """
    from ..io.images import load_pair
    from ..segment import segment_fleece
    from .mesh import align_mesh, load_mesh

    t_start = time.perf_counter()
    out = Path(out_dir)
    sim_params = _resolve_params(params)
    reg = _resolve_registration(registration)
    check_cancel(cancel)
    report(progress, "scene", 0.0)
    pair = load_pair(before_path, after_path)
    if reg is not None and reg.removed.shape != pair.shape:
        raise ConfigError(f"registration is {reg.removed.shape[::-1]} px but the photos are "
                          f"{pair.shape[::-1]} px")
    before_mask = reg.before_mask if reg is not None else segment_fleece(pair.before)
    after_mask = reg.after_mask if reg is not None else segment_fleece(pair.after)
    report(progress, "scene", 0.2)
    m_per_px = mm_per_px / 1000.0
    the_pull = _resolve_pull(pull, reg, m_per_px, particles, pull_order)
    the_pull.check_inside(pair.shape)
    check_cancel(cancel)
    scan = None
    if mesh is not None:
        scan = align_mesh(load_mesh(mesh), before_mask, m_per_px=m_per_px)
        dim = 3
    body = build_body(pair.before, before_mask, particles=particles, dim=dim, thickness=thickness,
                      mm_per_px=mm_per_px, n_clusters=clusters,
                      direction_method=direction_method, mesh=scan, seed=seed)
    report(progress, "scene", 1.0)
    check_cancel(cancel)
    tracks_in = _default_tracks(before_mask, reg) if track is None else np.asarray(track, float)
    t_scene = time.perf_counter() - t_start
    result = simulate(body, the_pull, material=sim_params.material, solver=sim_params.solver,
                      frames=frames, device=device, track_px=tracks_in, progress=progress,
                      cancel=cancel)
    check_cancel(cancel)
    return write_simulation(
        out, result, body, the_pull, sim_params, pair, before_mask, after_mask,
        registration=reg, scan=scan, seed=seed, animation=animation,
        scene_seconds=t_scene, started=t_start, progress=progress, cancel=cancel)

INCOMPLETE = "INCOMPLETE.txt"
"""Present in a simulation folder while it is written (``report.json`` comes last)."""


def write_simulation(
    out_dir: str | Path,
    result: SimulationResult,
    body: Body,
    pull: PullPath,
    params: SimulationParams,
    pair: Any,
    before_mask: np.ndarray,
    after_mask: np.ndarray,
    *,
    registration: RegistrationArrays | None = None,
    scan: Any = None,
    seed: int = 0,
    animation: bool = True,
    scene_seconds: float = 0.0,
    started: float | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelArg = None,
) -> dict[str, Any]:
    """Write the output folder of a simulation already run (see :func:`run_simulation`).

    The folder holds ``INCOMPLETE.txt`` while it is written and loses any
    earlier ``report.json`` first; ``report.json`` is written last, so a folder
    with a report is complete. ``cancel`` is checked between frames.

    Parameters
    ----------
    out_dir : path
    result : SimulationResult
    body : Body
        The body ``result`` was simulated from.
    pull : PullPath
    params : SimulationParams
    pair : ImagePair
        The photos (the before photo is drawn under the frames).
    before_mask, after_mask : (H, W) bool
    registration : RegistrationArrays, optional
        Gives the report's correspondence error.
    scan : trimesh.Trimesh, optional
        The aligned scan the body was sampled from (else the mask's extrusion is
        the rest mesh).
    seed, animation, scene_seconds, started
        Recorded in the report / ``animation.gif`` written or not.

    Returns
    -------
    dict
        ``{"files": {name: path}, "report": {...}}``.
    """
    from .mesh import deform_mesh, export_mesh, mesh_from_mask

    the_pull, sim_params = pull, params
    t_write0 = time.perf_counter()
    out = Path(out_dir)
    frames = result.num_frames - 1
    reg = registration
    files: dict[str, Path] = {}
    out.mkdir(parents=True, exist_ok=True)
    marker = out / INCOMPLETE
    atomic_write_text(marker, "a simulation is being written here; report.json comes last\n")
    stale = out / "report.json"
    if stale.exists():
        stale.unlink()
    (out / "frames").mkdir(parents=True, exist_ok=True)
    spacing_px = body.spacing / body.m_per_px
    pictures = []
    for f in range(result.num_frames):
        frame = render_particles(result.positions_px(f), body.colours, result.damage[f],
                                 pair.shape, spacing_px=spacing_px)
        path = out / "frames" / f"frame_{f:03d}.png"
        atomic_write_bytes(path, png_bytes(frame))
        pictures.append(frame)
        report(progress, "write", 0.6 * (f + 1) / result.num_frames)
        check_cancel(cancel)
    files["frames"] = out / "frames"
    if animation:
        small = [p[:: max(1, p.shape[1] // 640), :: max(1, p.shape[1] // 640)] for p in pictures]
        files["animation"] = out / "animation.gif"
        atomic_write_bytes(files["animation"], _gif_bytes(small, fps=min(10.0, max(2.0, frames / 4))))

    tracks = result.tracks_px()
    files["tracks_csv"] = out / "tracks.csv"
    dmg_tracks = result.damage[:, result.track_index]
    k_frames, n_points = tracks.shape[:2]
    point = np.repeat(np.arange(n_points), k_frames)
    frame = np.tile(np.arange(k_frames), n_points)
    table = np.column_stack([
        point, frame, result.times[frame], tracks[frame, point, 0], tracks[frame, point, 1],
        dmg_tracks[frame, point], result.track_rest_px[point, 0], result.track_rest_px[point, 1]])
    buf = io.StringIO()
    buf.write("point,frame,time_s,x_px,y_px,damage,rest_x_px,rest_y_px\n")
    np.savetxt(buf, table, fmt=["%d", "%d", "%.5f", "%.2f", "%.2f", "%.4f", "%.2f", "%.2f"],
               delimiter=",")
    atomic_write_text(files["tracks_csv"], buf.getvalue())
    files["tracks_npz"] = out / "tracks.npz"
    atomic_save_npz(files["tracks_npz"], times=result.times, rest_xy=result.track_rest_px,
                    xy=tracks.astype(np.float32), final_xy=result.final_tracks_px(),
                    particle=result.track_index, damage=dmg_tracks)

    dimg = damage_image(result.rest_px, result.damage[-1], before_mask)
    files["damage_png"] = out / "damage.png"
    atomic_write_bytes(files["damage_png"], png_bytes(damage_rgb(dimg, pair.before)))
    files["damage_npz"] = out / "damage.npz"
    atomic_save_npz(files["damage_npz"], damage=dimg,
                    driving_force=damage_image(result.rest_px, result.driving_force, before_mask))
    files["particles"] = out / "particles.npz"
    atomic_save_npz(files["particles"], times=result.times, positions_m=result.positions,
                    damage=result.damage, rest_px=result.rest_px, fibres=body.fibres,
                    clusters=body.clusters, m_per_px=np.float64(body.m_per_px),
                    driving_force=result.driving_force)
    files["fibres"] = out / "fibres.png"
    atomic_write_bytes(files["fibres"], png_bytes(_fibre_picture(pair.before, body)))
    report(progress, "write", 0.8)

    rest_mesh = scan if scan is not None else mesh_from_mask(
        before_mask, thickness=body.thickness, m_per_px=body.m_per_px,
        spacing_px=max(4.0, 1.5 * spacing_px))
    deformed = deform_mesh(rest_mesh, body.positions, result.positions[-1].astype(np.float64),
                           damage=result.damage[-1])
    files["mesh_rest"] = export_mesh(rest_mesh, out / "mesh_rest.ply")
    files["mesh_deformed"] = export_mesh(deformed, out / "mesh_deformed.ply")
    files["pull"] = out / "pull.json"
    atomic_write_text(files["pull"], the_pull.model_dump_json(indent=2) + "\n")
    files["params"] = out / "params.json"
    atomic_write_text(files["params"], sim_params.model_dump_json(indent=2) + "\n")

    errors = simulation_errors(
        result, after_mask=after_mask,
        before_xy=reg.before_xy if reg is not None else None,
        after_xy=reg.after_xy if reg is not None else None, spacing_px=spacing_px)
    final = result.damage[-1]
    summary = {
        "pair": pair.name,
        "before": str(pair.before_path) if pair.before_path else None,
        "after": str(pair.after_path) if pair.after_path else None,
        "body": {**body.info, "dim": body.dim, "thickness_m": body.thickness,
                 "spacing_m": body.spacing, "m_per_px": body.m_per_px},
        "simulation": result.info,
        "pull": json.loads(the_pull.model_dump_json()),
        "params": json.loads(sim_params.model_dump_json()),
        "damage": {"max": float(final.max()), "mean": float(final.mean()),
                   "fraction_over_0.5": float(np.mean(final > 0.5))},
        "tracks": {"points": int(len(result.track_index))},
        "errors": errors,
        "seconds": {"scene": round(scene_seconds, 3), "simulate": result.info["run_seconds"],
                    "prepare": result.info["prepare_seconds"],
                    "write": round(time.perf_counter() - t_write0, 3),
                    "total": round(time.perf_counter() - (started or t_write0), 3)},
        "seed": seed,
    }
    files["report"] = out / "report.json"
    summary["files"] = {k: str(v.relative_to(out)) for k, v in files.items()}
    atomic_write_json(files["report"], summary)
    marker.unlink()
    report(progress, "write", 1.0)
    return {"files": files, "report": summary}
