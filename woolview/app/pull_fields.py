"""The user's grippers as plain data: what the before photo shows, what a pull JSON
holds, and what a project keeps of them (its ``ui.simulate`` field). Plain
Python, no Qt.

A gripper on screen is a disc (centre and radius, px) and an arrow from its
centre: the pull's direction and the distance it travels, px. The pull JSON that
``woolview simulate --pull`` reads says the same with a unit direction, a speed
(m/s) and a duration (s); at the pixel size ``m_per_px`` the distance is
``speed * duration / m_per_px``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from pydantic import ValidationError

from ..core.errors import ConfigError
from ..physics.body import DEFAULT_MM_PER_PX
from ..physics.pull import PULL_ORDERS, Gripper, PullPath

__all__ = ["DEFAULT_M_PER_PX", "DEFAULT_SPEED", "GripperSpec", "MAX_GRIPPERS",
           "PULL_SOURCES", "clean_simulate_ui", "default_radius", "specs_from_pull",
           "to_pull_path"]

DEFAULT_M_PER_PX = DEFAULT_MM_PER_PX / 1000.0
"""Metres per photo pixel: the library's (and ``woolview simulate``'s) default."""
DEFAULT_SPEED = 0.1
"""Pull speed of a new gripper, m/s (the rig's linear actuators)."""
MAX_GRIPPERS = 16
"""As many as a :class:`~woolview.physics.PullPath` takes."""
PULL_SOURCES = ("inferred", "user")
"""Where the simulated pull comes from: the registration, or the user's grippers."""
MIN_PULL_PX = 1.0
"""An arrow shorter than this is no pull yet."""
_LIMITS = {"radius": (0.5, 5000.0), "speed": (1e-4, 10.0), "start": (0.0, 600.0),
           "duration": (0.0, 600.0)}


@dataclass(frozen=True)
class GripperSpec:
    """One gripper as the user drew it, in before-photo pixels.

    Attributes
    ----------
    x, y : float
        Centre where it takes hold.
    radius : float
        Radius of the held disc.
    dx, dy : float
        The pull: where the centre goes, relative to where it starts (0, 0: not
        aimed yet).
    speed : float
        m/s.
    start : float
        When it takes hold and starts moving, s.
    hold : float or None
        How long it keeps hold once its move has ended, s (None: to the end).
    """

    x: float
    y: float
    radius: float
    dx: float = 0.0
    dy: float = 0.0
    speed: float = DEFAULT_SPEED
    start: float = 0.0
    hold: float | None = None

    @property
    def distance(self) -> float:
        """Length of the pull, px."""
        return math.hypot(self.dx, self.dy)

    @property
    def aimed(self) -> bool:
        return self.distance >= MIN_PULL_PX

    @property
    def end(self) -> tuple[float, float]:
        return (self.x + self.dx, self.y + self.dy)

    @property
    def angle(self) -> float:
        """Direction of the pull, degrees from +x towards +y (image axes: clockwise)."""
        return math.degrees(math.atan2(self.dy, self.dx))

    def duration(self, m_per_px: float = DEFAULT_M_PER_PX) -> float:
        """How long the pull takes at :attr:`speed`, s."""
        return self.distance * m_per_px / self.speed

    def release(self, m_per_px: float = DEFAULT_M_PER_PX) -> float | None:
        """When it lets go, s (None: it holds to the end)."""
        return None if self.hold is None else self.start + self.duration(m_per_px) + self.hold

    def moved_to(self, x: float, y: float) -> GripperSpec:
        return replace(self, x=float(x), y=float(y))

    def aimed_at(self, x: float, y: float) -> GripperSpec:
        """The same gripper pulling towards ``(x, y)``."""
        return replace(self, dx=float(x - self.x), dy=float(y - self.y))

    def describe(self, number: int, m_per_px: float = DEFAULT_M_PER_PX) -> str:
        where = f"Gripper {number} at ({self.x:.0f}, {self.y:.0f}) px, radius {self.radius:.0f} px"
        if not self.aimed:
            return f"{where}, no pull yet: drag from it to aim"
        when = f"from {self.start:.2f} s " if self.start > 0 else ""
        release = self.release(m_per_px)
        gone = f", lets go at {release:.2f} s" if release is not None else ""
        return (f"{where}, pulls {self.distance:.0f} px at {self.angle:.0f}° "
                f"({self.speed:g} m/s {when}for {self.duration(m_per_px):.2f} s{gone})")


def default_radius(shape: tuple[int, int]) -> int:
    """A new gripper's radius on a photo of ``shape``: 2 % of its longer side, 8 to 80 px."""
    return int(min(80, max(8, round(0.02 * max(shape[:2])))))


def to_pull_path(specs: list[GripperSpec], *, m_per_px: float = DEFAULT_M_PER_PX,
                 shape: tuple[int, int] | None = None) -> PullPath:
    """The pull the grippers describe, as ``woolview simulate --pull`` reads it.

    Raises
    ------
    ConfigError
        No gripper, one not aimed yet, too many, or (with ``shape``) one outside
        the photo.
    """
    if not specs:
        raise ConfigError("no grippers: place some on the before photo (G), or infer the "
                          "pull from the registration")
    if len(specs) > MAX_GRIPPERS:
        raise ConfigError(f"{len(specs)} grippers: at most {MAX_GRIPPERS}")
    grippers = []
    for i, g in enumerate(specs, 1):
        if not g.aimed:
            raise ConfigError(f"gripper {i} has no pull yet: drag from it on the before "
                              "photo to set the direction and distance")
        try:
            grippers.append(Gripper(position=(g.x, g.y), radius=g.radius,
                                    direction=(g.dx, g.dy), speed=g.speed,
                                    duration=g.duration(m_per_px), start=g.start,
                                    release=g.release(m_per_px)))
        except ValidationError as exc:  # out of the pull's bounds
            first = exc.errors()[0]
            where = ".".join(str(x) for x in first["loc"])
            raise ConfigError(f"gripper {i}: {where}: {first['msg']}") from None
    pull = PullPath(grippers=grippers, source="user")
    if shape is not None:
        pull.check_inside(shape)
    return pull


def specs_from_pull(pull: PullPath, *, m_per_px: float = DEFAULT_M_PER_PX) -> list[GripperSpec]:
    """The grippers of ``pull`` as the before photo draws them."""
    out = []
    for g in pull.grippers:
        d = g.distance_m / m_per_px
        hold = None if g.release is None else max(0.0, g.release - g.start - g.duration)
        out.append(GripperSpec(float(g.position[0]), float(g.position[1]), float(g.radius),
                               float(g.direction[0] * d), float(g.direction[1] * d),
                               float(g.speed), float(g.start), hold))
    return out


# ---- what a project keeps: ui.simulate ------------------------------------------

def _number(value: Any) -> float | None:
    if type(value) in (int, float) and math.isfinite(value):
        return float(value)
    return None


def _spec_json(g: GripperSpec, m_per_px: float) -> dict[str, Any]:
    n = g.distance
    return {"position": [g.x, g.y], "radius": g.radius,
            "direction": [g.dx / n, g.dy / n] if g.aimed else [0.0, 0.0],
            "speed": g.speed, "duration": g.duration(m_per_px) if g.aimed else 0.0,
            "start": g.start, "release": g.release(m_per_px) if g.aimed else None}


def simulate_ui(specs: list[GripperSpec], source: str, settings: dict[str, Any],
                *, m_per_px: float = DEFAULT_M_PER_PX) -> dict[str, Any]:
    """``ui.simulate`` of a project: the grippers (the pull JSON's keys; a gripper not
    aimed yet has direction [0, 0] and duration 0), the pull source and the panel's
    settings."""
    return {"pull_source": source, "grippers": [_spec_json(g, m_per_px) for g in specs],
            **settings}


def _clean_gripper(item: Any, m_per_px: float) -> GripperSpec | None:
    if not isinstance(item, dict):
        return None
    pos, direction = item.get("position"), item.get("direction")
    if not (isinstance(pos, list) and len(pos) == 2 and isinstance(direction, list)
            and len(direction) == 2):
        return None
    x, y = _number(pos[0]), _number(pos[1])
    ux, uy = _number(direction[0]), _number(direction[1])
    values = {k: _number(item.get(k, default)) for k, default in
              (("radius", 30.0), ("speed", DEFAULT_SPEED), ("start", 0.0), ("duration", 0.0))}
    if None in (x, y, ux, uy) or any(v is None for v in values.values()):
        return None
    if any(not lo <= values[k] <= hi for k, (lo, hi) in _LIMITS.items()):  # type: ignore[operator]
        return None
    release = item.get("release")
    if release is not None and (_number(release) is None or not 0.0 <= release <= 1200.0):
        return None
    n = math.hypot(ux, uy)  # type: ignore[arg-type]
    d = values["duration"] * values["speed"] / m_per_px  # type: ignore[operator]
    if n < 1e-9 or d < MIN_PULL_PX:
        ux, uy, d, n = 0.0, 0.0, 0.0, 1.0
    hold = (None if release is None
            else max(0.0, release - values["start"] - values["duration"]))  # type: ignore[operator]
    return GripperSpec(x, y, values["radius"], ux / n * d, uy / n * d,  # type: ignore[arg-type,operator]
                       values["speed"], values["start"], hold)  # type: ignore[arg-type]


SETTING_LIMITS: dict[str, tuple[int, int]] = {"particles": (100, 1_000_000), "frames": (1, 1000)}
"""Whole-number settings ``ui.simulate`` may hold, and their bounds."""


def clean_simulate_ui(ui: Any, *, m_per_px: float = DEFAULT_M_PER_PX
                      ) -> tuple[dict[str, Any], list[str]]:
    """The usable parts of a project's ``ui.simulate`` and what was wrong with the rest.

    Returns
    -------
    simulate : dict
        ``grippers`` (list of :class:`GripperSpec`), ``pull_source``, ``pull_order``,
        ``particles``, ``frames``, ``device`` and ``material`` (a path), each only where
        well formed.
    problems : list of str
        One line per field or gripper dropped.
    """
    if not isinstance(ui, dict) or ui.get("simulate") is None:
        return {}, []
    sim = ui["simulate"]
    if not isinstance(sim, dict):
        return {}, ["ui.simulate must be an object"]
    out: dict[str, Any] = {}
    problems: list[str] = []
    grippers = sim.get("grippers")
    if grippers is not None:
        if not isinstance(grippers, list):
            problems.append("ui.simulate.grippers must be a list")
        else:
            specs = [_clean_gripper(g, m_per_px) for g in grippers[:MAX_GRIPPERS]]
            bad = [i + 1 for i, g in enumerate(specs) if g is None]
            if bad or len(grippers) > MAX_GRIPPERS:
                which = bad[0] if bad else MAX_GRIPPERS + 1
                problems.append(f"ui.simulate.grippers: gripper {which} is damaged and was dropped")
            out["grippers"] = [g for g in specs if g is not None]
    for key, choices in (("pull_source", PULL_SOURCES), ("pull_order", PULL_ORDERS)):
        value = sim.get(key)
        if value is None:
            continue
        if value in choices:
            out[key] = value
        else:
            problems.append(f"ui.simulate.{key} must be one of {', '.join(choices)}")
    for key, (lo, hi) in SETTING_LIMITS.items():
        value = sim.get(key)
        if value is None:
            continue
        if type(value) is int and lo <= value <= hi:
            out[key] = value
        else:
            problems.append(f"ui.simulate.{key} must be a whole number from {lo} to {hi}")
    for key in ("device", "material"):
        value = sim.get(key)
        if value is None:
            continue
        if isinstance(value, str) and 0 < len(value) < 4096:
            out[key] = value
        else:
            problems.append(f"ui.simulate.{key} must be text")
    return out, problems
