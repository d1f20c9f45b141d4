"""The correspondences and markers of a review session, as editable tables.

A :class:`MatchTable` holds every correspondence a run produced (sparse matches
the filter kept or rejected, dense, physics and manual ones), each with its
origin, weight, active flag, the filter's verdict and whether it was edited by
hand; a :class:`MarkerTable` holds the markers of both photos and their
pairing. Both are plain arrays with row edits that undo commands pair up; the
project file (:mod:`woolview.project`) and the app store them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .types import ORIGINS, Matches

__all__ = ["LAYERS", "MATCH_COLUMNS", "MarkerTable", "MatchRow", "MatchTable"]

LAYERS: tuple[str, ...] = ("putative", "kept", "dense", "physics", "manual")
"""Display layers of correspondences: ``putative`` are sparse matches the filter
rejected, ``kept`` the ones it kept; the others follow the origin."""

MATCH_COLUMNS: tuple[str, ...] = (
    "before_x", "before_y", "after_x", "after_y", "score", "origin", "active", "kept", "edited",
    "weight",
)

# ---------------------------------------------------------------------------
# correspondences


@dataclass
class MatchRow:
    """One correspondence, as an undo command stores it."""

    before: tuple[float, float]
    after: tuple[float, float]
    score: float = 0.0
    origin: str = "manual"
    active: bool = True
    kept: bool = True
    edited: bool = False
    weight: float = 1.0


@dataclass
class MatchTable:
    """Every correspondence of a session, before -> after, with its state.

    Attributes
    ----------
    before_xy, after_xy : (N, 2) float64
    score : (N,) float64
    origin : (N,) str, one of :data:`~woolview.core.types.ORIGINS`
    active : (N,) bool
        Used as a deformation handle. Sparse matches start active where the
        filter kept them; a user may deactivate any match or activate a rejected one.
    kept : (N,) bool
        The filter's verdict (True for manual matches).
    edited : (N,) bool
        Moved by hand.
    weight : (N,) float64
        Pull of the correspondence on the deformation (see :class:`Matches`).
    """

    before_xy: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    after_xy: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    score: np.ndarray = field(default_factory=lambda: np.empty(0))
    origin: np.ndarray = field(default_factory=lambda: np.empty(0, dtype="<U8"))
    active: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=bool))
    kept: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=bool))
    edited: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=bool))
    weight: np.ndarray = field(default_factory=lambda: np.empty(0))

    def __post_init__(self) -> None:
        self.before_xy = np.asarray(self.before_xy, np.float64).reshape(-1, 2).copy()
        self.after_xy = np.asarray(self.after_xy, np.float64).reshape(-1, 2).copy()
        n = len(self.before_xy)
        self.score = _column(self.score, n, np.float64, 0.0)
        self.origin = _column(self.origin, n, "<U8", "manual")
        self.active = _column(self.active, n, bool, True)
        self.kept = _column(self.kept, n, bool, True)
        self.edited = _column(self.edited, n, bool, False)
        self.weight = _column(self.weight, n, np.float64, 1.0)
        if len(self.after_xy) != n:
            raise ValueError("before_xy and after_xy must have the same length")
        bad = set(np.unique(self.origin)) - set(ORIGINS)
        if bad:
            raise ValueError(f"unknown match origin(s): {sorted(bad)}")

    def __len__(self) -> int:
        return len(self.before_xy)

    @classmethod
    def from_matches(cls, matches: Matches, kept: np.ndarray | None = None) -> "MatchTable":
        """A table of ``matches``; ``kept`` (the filter's inlier mask) also sets ``active``."""
        n = len(matches)
        kept = np.ones(n, bool) if kept is None else np.asarray(kept, bool).reshape(-1)
        return cls(matches.before_xy, matches.after_xy, matches.score, matches.origin,
                   kept.copy(), kept.copy(), np.zeros(n, bool), matches.weight)

    @classmethod
    def from_result(cls, result: Any) -> "MatchTable":
        """Every correspondence a registration produced, active where it was fitted to.

        The sparse stage's putative matches come first (active where the filter
        kept them), then the correspondences of other origins, so that the
        active rows are, in order, the result's ``correspondences``. A result
        without a sparse stage (a fit of given correspondences) gives its
        correspondences, all active.
        """
        fitted = result.correspondences
        if len(result.putative) == 0:
            return cls.from_matches(fitted)
        others = fitted.subset(fitted.origin != "sparse")
        kept = np.concatenate([np.asarray(result.inliers, bool), np.ones(len(others), bool)])
        return cls.from_matches(Matches.concatenate([result.putative, others]), kept)

    def copy(self) -> "MatchTable":
        return MatchTable(self.before_xy, self.after_xy, self.score, self.origin, self.active,
                          self.kept, self.edited, self.weight)

    # --- queries

    def layers(self) -> np.ndarray:
        """The display layer (one of :data:`LAYERS`) of every row."""
        out = self.origin.astype("<U8").copy()
        sparse = self.origin == "sparse"
        out[sparse & self.kept] = "kept"
        out[sparse & ~self.kept] = "putative"
        return out

    def layer_counts(self) -> dict[str, int]:
        layers = self.layers()
        return {name: int((layers == name).sum()) for name in LAYERS}

    def handle_index(self) -> np.ndarray:
        """Rows used as deformation handles (the active ones), in table order."""
        return np.flatnonzero(self.active)

    def handles(self) -> Matches:
        """The active correspondences, as the deformation sees them."""
        i = self.handle_index()
        return Matches(self.before_xy[i], self.after_xy[i], self.score[i], self.origin[i],
                       self.weight[i])

    def row(self, i: int) -> MatchRow:
        return MatchRow(
            (float(self.before_xy[i, 0]), float(self.before_xy[i, 1])),
            (float(self.after_xy[i, 0]), float(self.after_xy[i, 1])),
            float(self.score[i]), str(self.origin[i]), bool(self.active[i]),
            bool(self.kept[i]), bool(self.edited[i]), float(self.weight[i]),
        )

    # --- edits (each a plain array update; undo commands pair them up)

    def insert(self, i: int, row: MatchRow) -> None:
        """Insert ``row`` before row ``i`` (``len(self)`` appends)."""
        if row.origin not in ORIGINS:
            raise ValueError(f"unknown match origin {row.origin!r}")
        if not (np.isfinite(row.weight) and row.weight >= 0):
            raise ValueError(f"a match weight must be finite and non-negative, not {row.weight}")
        self.before_xy = np.insert(self.before_xy, i, row.before, axis=0)
        self.after_xy = np.insert(self.after_xy, i, row.after, axis=0)
        self.score = np.insert(self.score, i, row.score)
        self.origin = np.insert(self.origin, i, row.origin)
        self.active = np.insert(self.active, i, row.active)
        self.kept = np.insert(self.kept, i, row.kept)
        self.edited = np.insert(self.edited, i, row.edited)
        self.weight = np.insert(self.weight, i, row.weight)

    def append(self, row: MatchRow) -> int:
        self.insert(len(self), row)
        return len(self) - 1

    def remove(self, i: int) -> MatchRow:
        """Delete row ``i`` and return it."""
        row = self.row(i)
        for name in _ROW_FIELDS:
            setattr(self, name, np.delete(getattr(self, name), i, axis=0))
        return row

    def set_position(self, i: int, side: str, xy: tuple[float, float]) -> None:
        """Move the ``side`` ("before" or "after") end of row ``i``."""
        if side not in ("before", "after"):
            raise ValueError(f"side must be 'before' or 'after', not {side!r}")
        (self.before_xy if side == "before" else self.after_xy)[i] = xy

    def position(self, i: int, side: str) -> tuple[float, float]:
        xy = self.before_xy[i] if side == "before" else self.after_xy[i]
        return float(xy[0]), float(xy[1])

    def carry_edits(self, previous: "MatchTable", tol: float = 1e-6) -> "MatchTable":
        """This table plus the hand edits of ``previous``.

        After a re-run the new automatic matches replace the old ones. Manual
        matches are kept, and where the run found an automatic match again (same
        before and after position) that the user had switched off (or on, against
        the filter), it keeps the user's choice.
        """
        out = self.copy()
        flipped = (previous.active != previous.kept) & (previous.origin != "manual")
        if flipped.any() and len(out):
            mine = np.concatenate([out.before_xy, out.after_xy], axis=1)
            for i in np.flatnonzero(flipped):
                key = np.concatenate([previous.before_xy[i], previous.after_xy[i]])
                hit = np.all(np.abs(mine - key) <= tol, axis=1)
                out.active[hit] = previous.active[i]
        for i in np.flatnonzero(previous.origin == "manual"):
            out.append(previous.row(int(i)))
        return out

    # --- serialisation

    def to_json(self) -> dict[str, Any]:
        rows = [
            # full precision: a reopened project re-fits exactly what was saved
            [float(b[0]), float(b[1]), float(a[0]), float(a[1]), _finite_or_none(s), str(o),
             bool(ac), bool(k), bool(e), float(w)]
            for b, a, s, o, ac, k, e, w in zip(self.before_xy, self.after_xy, self.score,
                                               self.origin, self.active, self.kept, self.edited,
                                               self.weight)
        ]
        return {"columns": list(MATCH_COLUMNS), "rows": rows}

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> "MatchTable":
        columns = list(obj.get("columns", MATCH_COLUMNS))
        rows = obj.get("rows", [])
        missing = set(MATCH_COLUMNS) - set(columns)
        if missing:
            raise ValueError(f"match table lacks column(s) {sorted(missing)}")
        col = {c: k for k, c in enumerate(columns)}

        def get(name: str, conv: Callable[[Any], Any]) -> list[Any]:
            return [conv(r[col[name]]) for r in rows]

        def num(v: Any) -> float:
            return float("nan") if v is None else float(v)

        n = len(rows)
        return cls(
            np.column_stack([get("before_x", num), get("before_y", num)]) if n else np.empty((0, 2)),
            np.column_stack([get("after_x", num), get("after_y", num)]) if n else np.empty((0, 2)),
            get("score", num), get("origin", str), get("active", bool), get("kept", bool),
            get("edited", bool), get("weight", num),
        )


_ROW_FIELDS = ("before_xy", "after_xy", "score", "origin", "active", "kept", "edited", "weight")


def _column(v: Any, n: int, dtype: Any, default: Any) -> np.ndarray:
    if v is None:
        return np.full(n, default, dtype=dtype)
    arr = np.asarray(v, dtype=dtype).reshape(-1)
    if len(arr) == 0 and n:
        return np.full(n, default, dtype=dtype)
    if len(arr) != n:
        raise ValueError(f"column has {len(arr)} entries for {n} rows")
    return arr.copy()


def _finite_or_none(v: float) -> float | None:
    v = float(v)
    return round(v, 6) if np.isfinite(v) else None


# ---------------------------------------------------------------------------
# markers


@dataclass
class MarkerTable:
    """Markers of the before and the after image and their one-to-one pairing.

    Attributes
    ----------
    before_xy : (N, 2), before_colour : (N,) str
    after_xy : (M, 2), after_colour : (M,) str
    pair : (N,) int
        Index of the paired after marker per before marker, -1 when unpaired
        (the wool under it was removed). No after marker is paired twice.
    """

    before_xy: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    before_colour: np.ndarray = field(default_factory=lambda: np.empty(0, dtype="<U8"))
    after_xy: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    after_colour: np.ndarray = field(default_factory=lambda: np.empty(0, dtype="<U8"))
    pair: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=np.int64))

    def __post_init__(self) -> None:
        self.before_xy = np.asarray(self.before_xy, np.float64).reshape(-1, 2).copy()
        self.after_xy = np.asarray(self.after_xy, np.float64).reshape(-1, 2).copy()
        n, m = len(self.before_xy), len(self.after_xy)
        self.before_colour = _column(self.before_colour, n, "<U8", "")
        self.after_colour = _column(self.after_colour, m, "<U8", "")
        self.pair = _column(self.pair, n, np.int64, -1)
        bad = (self.pair < -1) | (self.pair >= m)
        if bad.any():
            raise ValueError("marker pairing points outside the after markers")
        used = self.pair[self.pair >= 0]
        if len(np.unique(used)) != len(used):
            raise ValueError("an after marker is paired with two before markers")

    def copy(self) -> "MarkerTable":
        return MarkerTable(self.before_xy, self.before_colour, self.after_xy, self.after_colour,
                           self.pair)

    def count(self, side: str) -> int:
        return len(self.before_xy if side == "before" else self.after_xy)

    # --- edits

    def insert(self, side: str, i: int, xy: tuple[float, float], colour: str,
               partner: int = -1) -> None:
        """Insert a marker at row ``i`` of ``side``, paired with ``partner`` (-1: none)."""
        if side == "before":
            self.before_xy = np.insert(self.before_xy, i, xy, axis=0)
            self.before_colour = np.insert(self.before_colour, i, colour)
            self.pair = np.insert(self.pair, i, -1)
            if partner >= 0:
                self.set_pair(i, partner)
        else:
            self.after_xy = np.insert(self.after_xy, i, xy, axis=0)
            self.after_colour = np.insert(self.after_colour, i, colour)
            self.pair[self.pair >= i] += 1
            if partner >= 0:
                self.set_pair(partner, i)

    def remove(self, side: str, i: int) -> tuple[tuple[float, float], str, int]:
        """Delete marker ``i`` of ``side``; returns ``(xy, colour, partner)`` for undo."""
        if side == "before":
            xy, colour, partner = self.before_xy[i], self.before_colour[i], int(self.pair[i])
            self.before_xy = np.delete(self.before_xy, i, axis=0)
            self.before_colour = np.delete(self.before_colour, i)
            self.pair = np.delete(self.pair, i)
        else:
            xy, colour = self.after_xy[i], self.after_colour[i]
            hits = np.flatnonzero(self.pair == i)
            partner = int(hits[0]) if len(hits) else -1
            self.after_xy = np.delete(self.after_xy, i, axis=0)
            self.after_colour = np.delete(self.after_colour, i)
            self.pair[self.pair == i] = -1
            self.pair[self.pair > i] -= 1
        return (float(xy[0]), float(xy[1])), str(colour), partner

    def set_position(self, side: str, i: int, xy: tuple[float, float]) -> None:
        (self.before_xy if side == "before" else self.after_xy)[i] = xy

    def position(self, side: str, i: int) -> tuple[float, float]:
        xy = (self.before_xy if side == "before" else self.after_xy)[i]
        return float(xy[0]), float(xy[1])

    def colour(self, side: str, i: int) -> str:
        return str((self.before_colour if side == "before" else self.after_colour)[i])

    def set_colour(self, side: str, i: int, colour: str) -> None:
        (self.before_colour if side == "before" else self.after_colour)[i] = colour

    def partner_of_after(self, j: int) -> int:
        hits = np.flatnonzero(self.pair == j)
        return int(hits[0]) if len(hits) else -1

    def set_pair(self, i: int, j: int) -> None:
        """Pair before marker ``i`` with after marker ``j`` (-1 unpairs ``i``).

        Whatever before marker was paired with ``j`` becomes unpaired.
        """
        if j >= 0:
            self.pair[self.pair == j] = -1
        self.pair[i] = j

    # --- serialisation

    def to_json(self) -> dict[str, Any]:
        return {
            "before": [[round(float(x), 3), round(float(y), 3), str(c)]
                       for (x, y), c in zip(self.before_xy, self.before_colour)],
            "after": [[round(float(x), 3), round(float(y), 3), str(c)]
                      for (x, y), c in zip(self.after_xy, self.after_colour)],
            "pairs": [[int(i), int(j)] for i, j in enumerate(self.pair) if j >= 0],
        }

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> "MarkerTable":
        before = obj.get("before", [])
        after = obj.get("after", [])
        pair = np.full(len(before), -1, np.int64)
        for i, j in obj.get("pairs", []):
            pair[int(i)] = int(j)
        return cls(
            np.array([[float(r[0]), float(r[1])] for r in before]).reshape(-1, 2),
            [str(r[2]) for r in before],
            np.array([[float(r[0]), float(r[1])] for r in after]).reshape(-1, 2),
            [str(r[2]) for r in after],
            pair,
        )


