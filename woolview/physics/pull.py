"""Pull paths: where the grippers hold the fleece and how they move.

A pull is a list of grippers in before-photo pixels (what a user clicks on, and
what a registration gives), each moving in a straight line at constant speed like
the rig's linear actuators (thesis 5.5.1).  It comes from a JSON file written by
the user, or is inferred from a registration (thesis 6.2): the grippers sit on
wool that was removed, and they pulled the way the wool next to the cut moved.

Pull JSON::

    {"grippers": [{"position": [1800, 520], "radius": 40,
                   "direction": [1, 0], "speed": 0.1, "duration": 2.0,
                   "start": 0.0, "release": null}]}

``position`` and ``radius`` in pixels, ``direction`` in image axes (y down, any
length), ``speed`` in m/s, ``duration``, ``start`` and ``release`` in seconds
(a gripper takes hold of the wool under it at ``start``; ``release``: when it lets
go, no earlier than the end of its move; left out or null, it holds to the end of
the simulation).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from scipy import ndimage

from ..core.errors import ConfigError, EmptyMaskError
from .mpm import Grippers


class Gripper(BaseModel):
    """One gripper (a finger of the rig's attachment) and its straight pull."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    position: tuple[float, float] = Field(description="start centre (x, y), before-photo px")
    radius: float = Field(30.0, gt=0.0, le=5000.0, description="radius of the held disc, px")
    direction: tuple[float, float] = Field(description="pull direction (dx, dy), image axes")
    speed: float = Field(0.1, gt=0.0, le=10.0, description="pull speed, m/s")
    duration: float = Field(1.0, gt=0.0, le=600.0, description="time the gripper moves, s")
    start: float = Field(0.0, ge=0.0, le=600.0, description="time it takes hold and starts moving, s")
    release: float | None = Field(
        None, ge=0.0, le=1200.0, description="time it lets go, s (None: it holds to the end)")

    @field_validator("direction")
    @classmethod
    def _unit(cls, v: tuple[float, float]) -> tuple[float, float]:
        n = float(np.hypot(*v))
        if not np.isfinite(n) or n < 1e-9:
            raise ValueError("pull direction must be a non-zero vector")
        return (float(v[0] / n), float(v[1] / n))

    @field_validator("position")
    @classmethod
    def _finite(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not all(np.isfinite(v)):
            raise ValueError("gripper position must be finite")
        return v

    @model_validator(mode="after")
    def _release_after_move(self) -> "Gripper":
        if self.release is not None and self.release < self.start + self.duration - 1e-9:
            raise ValueError(f"a gripper cannot let go (release {self.release:g} s) before the "
                             f"end of its move ({self.start + self.duration:g} s)")
        return self

    @property
    def release_time(self) -> float:
        """When it lets go, s (infinity: never)."""
        return np.inf if self.release is None else float(self.release)

    @property
    def distance_m(self) -> float:
        """Distance travelled, m."""
        return self.speed * self.duration


class PullPath(BaseModel):
    """The grippers of one pull, in before-photo pixels."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    grippers: list[Gripper] = Field(min_length=1, max_length=16)
    source: Literal["user", "inferred"] = "user"
    notes: dict[str, Any] = Field(default_factory=dict)

    @property
    def end_time(self) -> float:
        """When the last gripper stops, s."""
        return max(g.start + g.duration for g in self.grippers)

    @property
    def max_speed(self) -> float:
        return max(g.speed for g in self.grippers)

    def check_inside(self, shape: tuple[int, int]) -> None:
        """Raise :class:`ConfigError` unless every gripper starts inside the photo."""
        h, w = shape[:2]
        for i, g in enumerate(self.grippers, 1):
            x, y = g.position
            if not (0 <= x < w and 0 <= y < h):
                raise ConfigError(
                    f"gripper {i} starts at ({x:.0f}, {y:.0f}) px, outside the {w}x{h} photo"
                )

    def to_grippers(self, *, m_per_px: float, dim: int) -> Grippers:
        """The pull in metres, as the solver takes it."""
        c = np.array([g.position for g in self.grippers], np.float64) * m_per_px
        u = np.array([g.direction for g in self.grippers], np.float64)
        s = np.array([g.speed for g in self.grippers], np.float64)
        vel = u * s[:, None]
        if dim == 3:
            c = np.column_stack([c, np.zeros(len(c))])
            vel = np.column_stack([vel, np.zeros(len(vel))])
        return Grippers(
            centres=c,
            velocities=vel,
            start=np.array([g.start for g in self.grippers], np.float64),
            duration=np.array([g.duration for g in self.grippers], np.float64),
            radius=np.array([g.radius for g in self.grippers], np.float64) * m_per_px,
            release=np.array([g.release_time for g in self.grippers], np.float64),
        )

    def end_positions_px(self, *, m_per_px: float) -> np.ndarray:
        """``(G, 2)`` where each gripper stops, px."""
        return gripper_tracks(self, np.array([self.end_time]), m_per_px=m_per_px)[0]


DEFAULT_GAP_PX = 60.0
"""Closest an inferred pull lets two grippers' rims come, px, where the particle count
is not known (two simulation cells at about 8,000 particles on the shared fleeces,
1.7-1.8 million px)."""
MEETING_SAMPLES = 2048
"""Instants :func:`first_meeting` checks over a pull."""


def gripper_tracks(pull: PullPath, times: np.ndarray, *, m_per_px: float) -> np.ndarray:
    """``(T, G, 2)`` gripper centres at ``times`` (s), before-photo px."""
    c = np.array([g.position for g in pull.grippers], np.float64)
    v = np.array([np.asarray(g.direction) * g.speed for g in pull.grippers]) / m_per_px
    start = np.array([g.start for g in pull.grippers])
    dur = np.array([g.duration for g in pull.grippers])
    moved = np.clip(np.asarray(times, np.float64)[:, None] - start, 0.0, dur)
    return c + moved[:, :, None] * v


def first_meeting(pull: PullPath, *, m_per_px: float, gap_px: float = 0.0,
                  samples: int = MEETING_SAMPLES) -> tuple[float, int, int] | None:
    """When two grippers first close in on each other to less than ``gap_px`` apart.

    Two discs that come that close crush the wool between them, which no material
    survives: the explicit solver blows up. Discs that start closer (one removed piece
    held by several) and keep their distance do not count; they meet only when
    their gap shrinks below both ``gap_px`` and its start. A gripper meets nothing
    before it takes hold (``start``) or after it has let go (``release``).

    Parameters
    ----------
    pull : PullPath
    m_per_px : float
    gap_px : float
        Distance between the discs' rims, px.
    samples : int
        Instants checked between the start and :attr:`PullPath.end_time`.

    Returns
    -------
    (time_s, i, j) or None
        The first instant at which grippers ``i < j`` (0-based) are too close.
    """
    g = len(pull.grippers)
    if g < 2:
        return None
    times = np.linspace(0.0, pull.end_time, int(samples) + 1)
    tracks = gripper_tracks(pull, times, m_per_px=m_per_px)
    r = np.array([gr.radius for gr in pull.grippers])
    gap = np.linalg.norm(tracks[:, :, None] - tracks[:, None, :], axis=-1) - (r[:, None] + r)
    limit = np.minimum(gap[0], gap_px) - 0.5
    iu = np.triu_indices(g, 1)
    holding = ((times[:, None] >= np.array([gr.start for gr in pull.grippers]))
               & (times[:, None] < np.array([gr.release_time for gr in pull.grippers])))
    close = (gap[:, iu[0], iu[1]] < limit[iu]) & holding[:, iu[0]] & holding[:, iu[1]]
    hit = np.nonzero(close.any(axis=1))[0]
    if len(hit) == 0:
        return None
    k = int(hit[0])
    pair = int(np.argmax(close[k]))
    return float(times[k]), int(iu[0][pair]), int(iu[1][pair])


def two_cells_px(fleece_px: float, particles: int) -> float:
    """Two simulation cells, px, for a fleece of ``fleece_px`` pixels sampled with
    ``particles`` particles (a cell holds four: two particle spacings across)."""
    return 4.0 * float(np.sqrt(fleece_px / max(int(particles), 1)))


def stop_before_meeting(pull: PullPath, *, m_per_px: float, gap_px: float) -> PullPath:
    """``pull`` stopped, every gripper at once, just before two of its grippers meet
    (:func:`first_meeting`); unchanged if none do. The pull inferred for two removed
    pieces can send their grippers across each other's path; stopping there keeps
    what both pulls did before. ``notes["stopped"]`` says when and which grippers."""
    meeting = first_meeting(pull, m_per_px=m_per_px, gap_px=gap_px)
    if meeting is None:
        return pull
    t_meet, i, j = meeting
    t_stop = max(t_meet - pull.end_time / MEETING_SAMPLES, 0.0)  # the instant checked before
    grippers = [gr.model_copy(update={"duration": max(min(gr.duration, t_stop - gr.start), 1e-3)})
                for gr in pull.grippers]
    notes = {**pull.notes, "stopped": {"time_s": round(t_stop, 4), "grippers": [i + 1, j + 1],
                                       "gap_px": round(float(gap_px), 1)}}
    return pull.model_copy(update={"grippers": grippers, "notes": notes})


PULL_ORDERS = ("together", "in_turn")
"""How an inferred pull takes the removed pieces: all at once, or one after the other."""


def check_order(order: str) -> None:
    """Raise :class:`ConfigError` unless ``order`` is one of :data:`PULL_ORDERS`."""
    if order not in PULL_ORDERS:
        raise ConfigError(f"unknown pull order {order!r}; choose one of {', '.join(PULL_ORDERS)}")


def in_turn(pull: PullPath, groups: list[list[int]]) -> PullPath:
    """``pull`` with its pieces taken one after the other, as a handler takes them.

    Each group (the 0-based indices of the grippers holding one piece) starts when
    the previous group's last move ends, its grippers keeping their start times
    relative to one another, and lets go at the end of its own last move, so that
    it is gone before the next piece is pulled; the last group holds to the end.
    A group takes hold of its wool when its turn comes, where that wool lies then.
    ``notes["order"]`` records the groups in order (1-based).

    Raises
    ------
    ConfigError
        ``groups`` does not name every gripper exactly once.
    """
    flat = sorted(i for grp in groups for i in grp)
    if flat != list(range(len(pull.grippers))) or any(len(grp) == 0 for grp in groups):
        raise ConfigError(f"the pull's groups {groups} must name each of its "
                          f"{len(pull.grippers)} grippers exactly once")
    grippers = list(pull.grippers)
    t = 0.0
    for k, grp in enumerate(groups):
        first = min(pull.grippers[i].start for i in grp)
        end = t + max(pull.grippers[i].start - first + pull.grippers[i].duration for i in grp)
        for i in grp:
            g = pull.grippers[i]
            grippers[i] = Gripper(**{**g.model_dump(), "start": t + g.start - first,
                                     "release": end if k < len(groups) - 1 else None})
        t = end
    notes = {**pull.notes, "order": [[i + 1 for i in grp] for grp in groups]}
    return pull.model_copy(update={"grippers": grippers, "notes": notes})


def parse_pull(data: Any) -> PullPath:
    """Validate a parsed pull JSON object (a :class:`PullPath`, or one gripper, or a
    list of grippers)."""
    if isinstance(data, PullPath):
        return data
    if isinstance(data, list):
        data = {"grippers": data}
    elif isinstance(data, dict) and "grippers" not in data:
        data = {"grippers": [data]}
    if not isinstance(data, dict):
        raise ConfigError("a pull must be a JSON object with a 'grippers' list")
    try:
        return PullPath.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(x) for x in first["loc"])
        raise ConfigError(f"invalid pull {where}: {first['msg']}") from None


def load_pull(path: str | Path) -> PullPath:
    """Read a pull JSON file (see the module docstring)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"pull file not found: {path}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"pull file {path} is not valid JSON: {exc}") from None
    return parse_pull(data)


@dataclass
class RegistrationArrays:
    """What pull inference needs from a registration, as plain arrays.

    Attributes
    ----------
    removed : (H, W) bool
        Wool present before and gone after, before frame.
    before_mask, after_mask : (H, W) bool
    before_xy, after_xy : (M, 2) float
        Correspondences before -> after, px.
    """

    removed: np.ndarray
    before_mask: np.ndarray
    after_mask: np.ndarray
    before_xy: np.ndarray
    after_xy: np.ndarray

    def __post_init__(self) -> None:
        self.removed = np.asarray(self.removed, bool)
        self.before_mask = np.asarray(self.before_mask, bool)
        self.after_mask = np.asarray(self.after_mask, bool)
        self.before_xy = np.asarray(self.before_xy, np.float64).reshape(-1, 2)
        self.after_xy = np.asarray(self.after_xy, np.float64).reshape(-1, 2)
        shape = self.removed.shape
        if self.removed.ndim != 2 or self.before_mask.shape != shape or self.after_mask.shape != shape:
            raise ConfigError("removed, before and after masks must be 2D and of one shape")
        if len(self.before_xy) != len(self.after_xy):
            raise ConfigError("before_xy and after_xy must have the same length")


def registration_from_maps(
    map_x: np.ndarray,
    map_y: np.ndarray,
    removed: np.ndarray,
    before_mask: np.ndarray,
    after_mask: np.ndarray,
    *,
    step: int = 8,
) -> RegistrationArrays:
    """Correspondences sampled every ``step`` px from a dense before -> after map
    (``registration.npz``) on the kept wool."""
    map_x = np.asarray(map_x, np.float64)
    map_y = np.asarray(map_y, np.float64)
    removed = np.asarray(removed, bool)
    before_mask = np.asarray(before_mask, bool)
    h, w = map_x.shape
    ys, xs = np.mgrid[0:h:step, 0:w:step]
    ok = before_mask[ys, xs] & ~removed[ys, xs] & np.isfinite(map_x[ys, xs]) & np.isfinite(map_y[ys, xs])
    before_xy = np.column_stack([xs[ok], ys[ok]]).astype(np.float64)
    after_xy = np.column_stack([map_x[ys, xs][ok], map_y[ys, xs][ok]])
    return RegistrationArrays(removed, before_mask, after_mask, before_xy, after_xy)


def load_registration(path: str | Path, *, step: int = 8) -> RegistrationArrays:
    """:class:`RegistrationArrays` from a ``registration.npz`` written by
    ``woolview register`` (map_x, map_y, removed, before_mask, after_mask)."""
    path = Path(path)
    try:
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise ConfigError(f"registration file not found: {path}") from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot read registration {path.name}: {exc}") from None
    missing = {"map_x", "map_y", "removed", "before_mask", "after_mask"} - set(arrays)
    if missing:
        raise ConfigError(f"registration {path.name} lacks {', '.join(sorted(missing))}")
    return registration_from_maps(arrays["map_x"], arrays["map_y"], arrays["removed"],
                                  arrays["before_mask"], arrays["after_mask"], step=step)


def infer_pull(
    registration: RegistrationArrays,
    *,
    max_grippers: int = 2,
    band_px: float = 60.0,
    speed: float = 0.1,
    min_area_fraction: float = 0.005,
    min_matches: int = 5,
    m_per_px: float = 0.00054,
    min_gap_px: float | None = DEFAULT_GAP_PX,
    order: Literal["together", "in_turn"] = "together",
) -> PullPath:
    """Infer the pull from a registration (thesis 6.2).

    For each of the ``max_grippers`` largest removed regions: the gripper sits at
    its deepest point (farthest from its border), with a radius of half that
    depth (8 to 80 px).  The direction is the median displacement of the matches
    on kept wool within ``band_px`` of the region (the edge wool was dragged
    along before the piece tore off).  Where fewer than ``min_matches`` matches
    lie there, or they did not move (median under 1 px), the direction points
    from the kept wool's centroid to the region's, and ``notes`` says so.  The
    gripper travels the region's length along that direction plus ``band_px``: the
    piece clears the place it lay in (the after photo cannot say how far it went,
    only that it left). With ``order="in_turn"`` the regions are pulled one after
    the other, largest first (:func:`in_turn`). Where two grippers' paths would
    bring them within ``min_gap_px`` of each other, the whole pull stops just
    before (:func:`stop_before_meeting`).

    Parameters
    ----------
    registration : RegistrationArrays
    max_grippers : int
    band_px : float
        Width of the edge band on the kept side, px.
    speed : float
        Pull speed given to each gripper, m/s (the rig's actuators: about 0.1).
    min_area_fraction : float
        Removed regions smaller than this fraction of the before fleece are ignored.
    min_matches : int
    m_per_px : float
    min_gap_px : float or None
        Closest the grippers' rims may come, px (about two simulation cells; None:
        not checked).
    order : {"together", "in_turn"}
        Pull the regions all at once or one after the other (:data:`PULL_ORDERS`).

    Returns
    -------
    PullPath
        With ``source="inferred"`` and per-gripper ``notes``; ``notes["order"]``
        for a pull in turn, ``notes["stopped"]`` where the pull was stopped early.
    """
    check_order(order)
    reg = registration
    removed = reg.removed & reg.before_mask
    if not removed.any():
        raise EmptyMaskError("the registration removed no wool: no pull to infer; give a pull file")
    labels, count = ndimage.label(removed)
    areas = np.bincount(labels.ravel(), minlength=count + 1)[1:]
    ranked = np.argsort(areas)[::-1]
    min_area = min_area_fraction * max(int(reg.before_mask.sum()), 1)
    ranked = [i for i in ranked[:max_grippers] if areas[i] >= min_area]
    if not ranked:
        raise EmptyMaskError("the removed regions are too small to infer a pull; give a pull file")
    h, w = removed.shape
    kept = reg.before_mask & ~removed
    kept_centroid = np.array(np.nonzero(kept)[::-1]).mean(axis=1) if kept.any() else None
    bx = np.clip(np.round(reg.before_xy[:, 0]).astype(int), 0, w - 1)
    by = np.clip(np.round(reg.before_xy[:, 1]).astype(int), 0, h - 1)
    grippers, notes = [], []
    for idx in ranked:
        region = labels == idx + 1
        depth = ndimage.distance_transform_edt(region)
        cy, cx = np.unravel_index(int(np.argmax(depth)), depth.shape)
        radius = float(np.clip(0.5 * depth[cy, cx], 8.0, 80.0))
        band = kept & (ndimage.distance_transform_edt(~region) <= band_px)
        near = band[by, bx]
        disp = reg.after_xy[near] - reg.before_xy[near]
        how = "matches"
        u = np.median(disp, axis=0) if len(disp) >= min_matches else np.zeros(2)
        if np.hypot(*u) < 1.0:
            how = "geometry"
            region_centroid = np.array(np.nonzero(region)[::-1]).mean(axis=1)
            u = region_centroid - (kept_centroid if kept_centroid is not None else (w / 2, h / 2))
            if np.hypot(*u) < 1e-9:
                u = np.array([1.0, 0.0])
        u = u / np.hypot(*u)
        ry, rx = np.nonzero(region)
        along = rx * u[0] + ry * u[1]
        distance_px = float(np.ptp(along) + band_px)
        grippers.append(Gripper(position=(float(cx), float(cy)), radius=radius,
                                direction=(float(u[0]), float(u[1])), speed=speed,
                                duration=max(distance_px * m_per_px / speed, 1e-3)))
        notes.append({"direction_from": how, "edge_matches": int(len(disp)),
                      "region_area_px": int(areas[idx]), "distance_px": round(distance_px, 1)})
    pull = PullPath(grippers=grippers, source="inferred", notes={"grippers": notes})
    if order == "in_turn" and len(grippers) > 1:
        pull = in_turn(pull, [[i] for i in range(len(grippers))])
    if min_gap_px is None:
        return pull
    return stop_before_meeting(pull, m_per_px=m_per_px, gap_px=min_gap_px)
