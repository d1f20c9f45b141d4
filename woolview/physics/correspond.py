"""Physics correspondences: particles of a simulated pull -> ``physics`` matches (thesis fig. 5.1).

Where the wool stretched at the torn edge no matcher finds anything. The pair is
simulated with a fitted material and the pull inferred from its registration
(thesis 6.2); particles near the tear whose fibres the simulation stretched, that
did not tear, stayed on the after fleece and have no sparse or dense match near
them become before -> after correspondences tagged ``physics``.

The simulation only models the pull: the rig's table and the hands move the
fleece a little as a whole, which the registration's matches see and the
simulation does not. By default each physics correspondence is therefore
*anchored*: it gets the simulation's motion relative to the nearest registration
matches, i.e. the after position is the simulated one plus the inverse-distance
weighted mean of ``after - simulated`` over its ``anchor_k`` nearest matches. With
``anchor_k=0`` the raw simulated position is used.

The shipped material (``woolview/resources/physics_material.json``, fitted by
``woolview fit-material``; its model card ``physics_material_card.json`` beside
it) is found with :mod:`importlib.resources`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..core.errors import ConfigError, EmptyMaskError
from ..core.progress import CancelArg, ProgressCallback, check_cancel, report
from ..core.types import Matches
from .body import DEFAULT_MM_PER_PX, build_body
from .material import SimulationParams, load_params, parse_params
from .pull import (
    DEFAULT_GAP_PX,
    PullPath,
    RegistrationArrays,
    check_order,
    in_turn,
    infer_pull,
    stop_before_meeting,
    two_cells_px,
)

__all__ = ["PhysicsCorrespondences", "infer_pull_as", "load_material", "local_stretch",
           "physics_correspondences", "region_pull", "shipped_material_path"]

SHIPPED = "physics_material.json"
"""File name of the shipped fitted material in the ``woolview.resources`` package."""


def shipped_material_path() -> Path:
    """Where the shipped fitted material lies in the installed package."""
    ref = resources.files("woolview.resources").joinpath(SHIPPED)
    with resources.as_file(ref) as p:
        return Path(p)


def load_material(path: str | Path | None = None) -> SimulationParams:
    """Simulation parameters from a ``fit-material`` output (the shipped fit when None)."""
    p = shipped_material_path() if path is None else Path(path)
    if not p.is_file():
        where = "the shipped physics material" if path is None else "physics material"
        raise ConfigError(f"{where} not found: {p}")
    return load_params(p)


@dataclass
class PhysicsCorrespondences:
    """What :func:`physics_correspondences` produced.

    Attributes
    ----------
    matches : Matches
        Origin ``physics``.
    pull : PullPath or None
        The pull that was simulated (None when the stage was skipped).
    info : dict
        Counts after each selection step, timings, the simulation's report.
    simulation : SimulationResult or None
    """

    matches: Matches
    pull: PullPath | None
    info: dict = field(default_factory=dict)
    simulation: Any = None

    def summary(self) -> dict:
        """For ``result.stages["physics"]`` and ``report.json``."""
        return {**self.info, "matches": len(self.matches),
                "pull": None if self.pull is None else self.pull.model_dump(mode="json")}


def region_pull(
    registration: RegistrationArrays,
    *,
    speed: float = 0.1,
    inset_px: float = 20.0,
    max_grippers: int = 16,
    max_regions: int = 2,
    min_radius_px: float = 8.0,
    max_radius_px: float = 80.0,
    m_per_px: float = DEFAULT_MM_PER_PX / 1000.0,
    min_gap_px: float | None = DEFAULT_GAP_PX,
    order: Literal["together", "in_turn"] = "together",
) -> PullPath:
    """A pull that holds the whole removed piece, not one disc of it.

    :func:`~woolview.physics.pull.infer_pull` puts one gripper at the deepest point of
    each removed region; on a long, thin skirt piece that disc tears a plug out of the
    piece's widest end and leaves the rest lying (measured on the shared fleeces: the
    simulated tear was nowhere near the real one). Here each removed region (the
    ``max_regions`` largest, as there) is covered by discs lying at least
    ``inset_px`` inside it, deepest first, until its core is covered or
    ``max_grippers`` are placed (shared out by area); they all move the way and the
    distance ``infer_pull`` infers for the region, so the piece is lifted off as one
    and the wool between the discs and the kept fleece stretches and tears. With
    ``order="in_turn"`` the pieces are pulled one after the other, largest first
    (:func:`~woolview.physics.pull.in_turn`). Where the discs of two regions would
    come within ``min_gap_px`` of each other, the pull stops just before
    (:func:`~woolview.physics.pull.stop_before_meeting`).

    Returns
    -------
    PullPath
        ``source="inferred"``; ``notes["model"] = "region"``; ``notes["stopped"]``
        where the pull was stopped early.
    """
    from scipy import ndimage

    from .pull import Gripper

    check_order(order)
    point = infer_pull(registration, max_grippers=max_regions, speed=speed, m_per_px=m_per_px,
                       min_gap_px=None)
    removed = registration.removed & registration.before_mask
    labels, _ = ndimage.label(removed)
    regions = [int(labels[int(g.position[1]), int(g.position[0])]) for g in point.grippers]
    areas = np.array([np.count_nonzero(labels == r) for r in regions], np.float64)
    budget = np.maximum(1, np.floor(max_grippers * areas / areas.sum())).astype(int)
    grippers, notes, groups = [], [], []
    for g, region, n_max, note in zip(point.grippers, regions, budget,
                                      point.notes.get("grippers", [{}] * len(regions))):
        first = len(grippers)
        ys, xs = np.nonzero(labels == region)
        oy, ox = int(ys.min()), int(xs.min())
        mask = labels[oy:int(ys.max()) + 1, ox:int(xs.max()) + 1] == region
        depth = ndimage.distance_transform_edt(np.pad(mask, 1))[1:-1, 1:-1]
        core = depth >= inset_px + min_radius_px
        if not core.any():  # too thin to hold inside: the one disc infer_pull chose
            grippers.append(g)
            notes.append({**note, "discs": 1, "core_covered": None})
            groups.append([first])
            continue
        free = core.copy()
        placed = 0
        total = int(core.sum())
        while placed < n_max and free.any():
            cand = np.where(free, depth, -1.0)
            y, x = np.unravel_index(int(np.argmax(cand)), cand.shape)
            r = float(np.clip(depth[y, x] - inset_px, min_radius_px, max_radius_px))
            grippers.append(Gripper(position=(float(x + ox), float(y + oy)), radius=r,
                                    direction=g.direction, speed=g.speed, duration=g.duration,
                                    start=g.start))
            placed += 1
            y0, y1 = max(0, int(y - r) - 1), min(mask.shape[0], int(y + r) + 2)
            x0, x1 = max(0, int(x - r) - 1), min(mask.shape[1], int(x + r) + 2)
            yy, xx = np.mgrid[y0:y1, x0:x1]
            # a disc frees its pixels and a ring around it, so discs do not stack
            free[y0:y1, x0:x1] &= (xx - x) ** 2 + (yy - y) ** 2 > (1.6 * r) ** 2
        notes.append({**note, "discs": placed,
                      "core_covered": round(1.0 - float(free.sum()) / max(total, 1), 3)})
        groups.append(list(range(first, len(grippers))))
    pull = PullPath(grippers=grippers[:16], source="inferred",
                    notes={"model": "region", "grippers": notes})
    groups = [[i for i in grp if i < 16] for grp in groups]
    groups = [grp for grp in groups if grp]
    if order == "in_turn" and len(groups) > 1:
        pull = in_turn(pull, groups)
    if min_gap_px is None:
        return pull
    return stop_before_meeting(pull, m_per_px=m_per_px, gap_px=min_gap_px)


def infer_pull_as(registration: RegistrationArrays, model: str, *, speed: float,
                  m_per_px: float, particles: int | None = None,
                  order: str = "together") -> PullPath:
    """The pull of a registration by the named model: ``"region"`` (:func:`region_pull`)
    or ``"point"`` (:func:`~woolview.physics.pull.infer_pull`), its pieces pulled
    ``order`` (``"together"`` or ``"in_turn"``).

    With ``particles`` (how many the fleece will be sampled with), no disc of a region
    pull is smaller than the particle spacing, so that each holds wool, and no two
    grippers come closer than two simulation cells (four spacings; otherwise
    :data:`~woolview.physics.pull.DEFAULT_GAP_PX`)."""
    min_r, gap = 8.0, DEFAULT_GAP_PX
    if particles:
        gap = two_cells_px(registration.before_mask.sum(), particles)
        min_r = max(min_r, gap / 4.0)
    if model == "region":
        return region_pull(registration, speed=speed, m_per_px=m_per_px, min_radius_px=min_r,
                           min_gap_px=gap, order=order)
    if model == "point":
        return infer_pull(registration, speed=speed, m_per_px=m_per_px, min_gap_px=gap,
                          order=order)
    raise ConfigError(f"unknown pull model {model!r}; choose region or point")


def local_stretch(rest: np.ndarray, final: np.ndarray, index: np.ndarray, *, k: int = 8,
                  radius: float | None = None) -> np.ndarray:
    """Largest principal stretch of the particles ``index`` over their ``k`` nearest
    rest neighbours: the singular value of the least-squares local deformation
    gradient ``F`` with ``(x_j - x_i) ~ F (X_j - X_i)``.

    Parameters
    ----------
    rest, final : (N, 2) float
        Rest and deformed positions (any unit).
    index : (M,) int
    k : int
    radius : float, optional
        Neighbours farther than this at rest are left out (None: all ``k``).

    Returns
    -------
    (M,) float
        1 for a rigid motion, > 1 where the wool stretched (NaN with fewer than 2 neighbours).
    """
    from scipy.spatial import cKDTree

    index = np.asarray(index, np.int64)
    if len(index) == 0:
        return np.empty(0)
    kk = min(k + 1, len(rest))
    d, nb = cKDTree(rest).query(rest[index], k=kk)
    d, nb = np.atleast_2d(d)[:, 1:], np.atleast_2d(nb)[:, 1:]
    use = np.ones_like(d, bool) if radius is None else d <= radius
    dx = (rest[nb] - rest[index][:, None, :]) * use[..., None]
    dy = (final[nb] - final[index][:, None, :]) * use[..., None]
    a = np.einsum("mki,mkj->mij", dx, dx)
    b = np.einsum("mki,mkj->mij", dy, dx)
    det = a[:, 0, 0] * a[:, 1, 1] - a[:, 0, 1] * a[:, 1, 0]
    ok = (use.sum(axis=1) >= 2) & (np.abs(det) > 1e-12 * np.maximum(1.0, a[:, 0, 0] * a[:, 1, 1]))
    inv = np.zeros_like(a)
    inv[ok, 0, 0], inv[ok, 1, 1] = a[ok, 1, 1] / det[ok], a[ok, 0, 0] / det[ok]
    inv[ok, 0, 1], inv[ok, 1, 0] = -a[ok, 0, 1] / det[ok], -a[ok, 1, 0] / det[ok]
    f = b @ inv
    s = np.linalg.svd(f, compute_uv=False)[:, 0]
    s[~ok] = np.nan
    return s


def _at(mask: np.ndarray, xy: np.ndarray) -> np.ndarray:
    h, w = mask.shape
    ix = np.round(xy[:, 0]).astype(np.int64)
    iy = np.round(xy[:, 1]).astype(np.int64)
    out = np.zeros(len(xy), bool)
    ok = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h) & np.isfinite(xy).all(axis=1)
    out[ok] = mask[iy[ok], ix[ok]]
    return out


def physics_correspondences(
    before: np.ndarray,
    registration: RegistrationArrays,
    *,
    params: SimulationParams | dict | str | Path | None = None,
    particles: int = 10_000,
    device: str = "cpu",
    pull: PullPath | None = None,
    pull_speed: float = 0.3,
    pull_model: str = "region",
    pull_order: str = "together",
    clusters: int = 800,
    mm_per_px: float = DEFAULT_MM_PER_PX,
    band_px: float = 120.0,
    max_damage: float = 0.3,
    min_stretch: float = 0.05,
    gap_px: float = 15.0,
    spacing_px: float = 15.0,
    anchor_k: int = 8,
    max_travel: float = 0.5,
    weight: float = 1.0,
    seed: int = 0,
    progress: ProgressCallback | None = None,
    cancel: CancelArg = None,
) -> PhysicsCorrespondences:
    """Simulate the pull of a registered pair and read correspondences off it.

    Parameters
    ----------
    before : (H, W, 3) uint8
        The before photo.
    registration : RegistrationArrays
        The registration so far (sparse + dense): removed wool, both fleeces, its
        correspondences (the pull is inferred from them, and they say where
        matches exist already).
    params : SimulationParams, dict or JSON path, optional
        Material and solver (default: the shipped fitted material).
    particles : int
    device : {"cpu", "cuda", "cuda:N"}
    pull : PullPath, optional
        Default: inferred from ``registration`` at ``pull_speed`` m/s.
    pull_model : {"region", "point"}
        How the pull is inferred: :func:`region_pull` (the whole removed piece is
        held) or :func:`~woolview.physics.pull.infer_pull` (one disc per region).
    pull_order : {"together", "in_turn"}
        The inferred pull takes the removed pieces all at once or one after the other.
    clusters : int
        SLIC fibre clusters.
    mm_per_px : float
    band_px : float
        Only particles within this of the removed wool (before frame) are used.
    max_damage : float
        More damaged particles (torn wool) are left out.
    min_stretch : float
        The local principal stretch must exceed ``1 + min_stretch``.
    gap_px : float
        A particle with a registration match within this (before frame) is left out.
    spacing_px : float
        At most one correspondence per cell of this size (the most stretched).
    anchor_k : int
        Matches the simulated motion is anchored to (see the module docstring; 0: off).
    max_travel : float
        Particles that moved more than this fraction of the grippers' travel went
        with the torn-off piece and are left out.
    weight : float
        Weight of each physics correspondence.
    seed : int
        Particle seed.
    progress : callable(stage, fraction), optional
        ``("physics", fraction)``.
    cancel : CancelToken or callable, optional

    Returns
    -------
    PhysicsCorrespondences

    Raises
    ------
    EmptyMaskError
        Nothing was removed: there is no pull to infer (give ``pull``).
    ConfigError, SimulationError, Cancelled
    """
    from scipy import ndimage
    from scipy.spatial import cKDTree

    from .driver import simulate

    t0 = time.perf_counter()
    sim_params = params if isinstance(params, SimulationParams) else (
        load_material(params) if params is None or isinstance(params, (str, Path))
        else parse_params(params))
    reg = registration
    report(progress, "physics", 0.0)
    removed = reg.removed & reg.before_mask
    if not removed.any():
        raise EmptyMaskError("the registration removed no wool: no tear to simulate")
    the_pull = pull or infer_pull_as(reg, pull_model, speed=pull_speed,
                                     m_per_px=mm_per_px / 1000.0, particles=particles,
                                     order=pull_order)
    check_cancel(cancel)
    body = build_body(before, reg.before_mask, particles=particles, n_clusters=clusters,
                      mm_per_px=mm_per_px, seed=seed)
    t_body = time.perf_counter() - t0
    report(progress, "physics", 0.1)
    res = simulate(body, the_pull, material=sim_params.material, solver=sim_params.solver,
                   frames=1, device=device, cancel=cancel,
                   progress=lambda _s, f: report(progress, "physics", 0.1 + 0.8 * f))
    check_cancel(cancel)
    rest = res.rest_px
    final = res.positions_px(-1)
    damage = res.damage[-1]
    spacing = body.spacing / body.m_per_px
    counts: dict[str, int] = {"particles": int(len(rest))}

    dist = ndimage.distance_transform_edt(~removed)
    h, w = removed.shape
    rx = np.clip(np.round(rest[:, 0]).astype(int), 0, w - 1)
    ry = np.clip(np.round(rest[:, 1]).astype(int), 0, h - 1)
    cand = np.nonzero(dist[ry, rx] <= band_px)[0]
    counts["near_tear"] = int(len(cand))
    cand = cand[damage[cand] <= max_damage]
    counts["untorn"] = int(len(cand))
    travel = np.linalg.norm(the_pull.end_positions_px(m_per_px=body.m_per_px)
                            - np.array([g.position for g in the_pull.grippers]), axis=1).max()
    moved = np.linalg.norm(final[cand] - rest[cand], axis=1)
    cand = cand[moved <= max_travel * travel]
    counts["left_behind"] = int(len(cand))
    stretch = local_stretch(rest, final, cand, k=8, radius=2.5 * spacing)
    keep = np.isfinite(stretch) & (stretch >= 1.0 + min_stretch)
    cand, stretch = cand[keep], stretch[keep]
    counts["stretched"] = int(len(cand))
    have = len(reg.before_xy) > 0
    if have and len(cand):
        d, _ = cKDTree(reg.before_xy).query(rest[cand], k=1)
        keep = d > gap_px
        cand, stretch = cand[keep], stretch[keep]
    counts["unmatched"] = int(len(cand))

    after = final[cand].copy()
    anchor: dict[str, float] = {}
    if anchor_k > 0 and have and len(cand):
        mx = np.clip(np.round(reg.before_xy[:, 0]).astype(int), 0, w - 1)
        my = np.clip(np.round(reg.before_xy[:, 1]).astype(int), 0, h - 1)
        near = np.nonzero(dist[my, mx] <= band_px + 4 * gap_px)[0]
        if len(near) == 0:
            near = np.arange(len(reg.before_xy))
        _, pidx = cKDTree(rest).query(reg.before_xy[near], k=1)
        # observed minus simulated motion (not minus the particle's position, which would
        # add the particle's offset from the match, up to half a spacing)
        resid = (reg.after_xy[near] - reg.before_xy[near]) - (final[pidx] - rest[pidx])
        kk = min(anchor_k, len(near))
        d, nb = cKDTree(reg.before_xy[near]).query(rest[cand], k=kk)
        d, nb = d.reshape(len(cand), kk), nb.reshape(len(cand), kk)
        wgt = 1.0 / (d + spacing)
        after += np.einsum("mk,mki->mi", wgt, resid[nb]) / wgt.sum(axis=1, keepdims=True)
        mag = np.linalg.norm(resid, axis=1)
        anchor = {"anchor_matches": int(len(near)),
                  "sim_vs_matches_median_px": round(float(np.median(mag)), 2),
                  "sim_vs_matches_p90_px": round(float(np.percentile(mag, 90)), 2)}
    inside = ndimage.binary_erosion(reg.after_mask, iterations=2)
    keep = _at(inside, after)
    cand, stretch, after = cand[keep], stretch[keep], after[keep]
    counts["on_after_fleece"] = int(len(cand))

    if len(cand):
        order = np.argsort(-stretch, kind="stable")
        key = np.floor(rest[cand[order]] / max(spacing_px, 1e-6)).astype(np.int64)
        _, first = np.unique(key[:, 0] * 1_000_003 + key[:, 1], return_index=True)
        pick = np.sort(order[first])
        cand, stretch, after = cand[pick], stretch[pick], after[pick]
    counts["kept"] = int(len(cand))
    matches = Matches(rest[cand].copy(), after, score=stretch, origin="physics",
                      weight=np.full(len(cand), float(weight)))
    report(progress, "physics", 1.0)
    info = {
        "counts": counts,
        **anchor,
        "anchored": bool(anchor),
        "particles": int(len(rest)),
        "spacing_px": round(float(spacing), 3),
        "device": res.info["device"],
        "substeps": int(res.substeps),
        "torn_fraction": round(float(np.mean(damage > 0.5)), 4),
        "seconds": {"body": round(t_body, 3), "simulate": res.info["run_seconds"],
                    "total": round(time.perf_counter() - t0, 3)},
    }
    return PhysicsCorrespondences(matches=matches, pull=the_pull, info=info, simulation=res)
