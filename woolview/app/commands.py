"""Undo commands for every edit of correspondences and markers (QUndoStack)."""

from __future__ import annotations

import numpy as np
from PySide6.QtGui import QUndoCommand

from ..core.tables import MatchRow
from .model import SessionModel


class AddMatch(QUndoCommand):
    def __init__(self, model: SessionModel, row: MatchRow) -> None:
        super().__init__("Add correspondence")
        self.model, self.row = model, row
        self.index = len(model.matches)

    def redo(self) -> None:
        self.model.insert_match(self.index, self.row)

    def undo(self) -> None:
        self.model.remove_match(self.index)


class DeleteMatches(QUndoCommand):
    def __init__(self, model: SessionModel, indices: list[int]) -> None:
        n = len(indices)
        super().__init__("Delete correspondence" if n == 1 else f"Delete {n} correspondences")
        self.model = model
        self.indices = sorted(set(int(i) for i in indices))
        self.rows: list[MatchRow] = []

    def redo(self) -> None:
        self.rows = self.model.remove_matches(self.indices)

    def undo(self) -> None:
        self.model.insert_matches(self.indices, self.rows)


class MoveMatch(QUndoCommand):
    """Move one end of a correspondence (pushed when a drag ends)."""

    def __init__(self, model: SessionModel, index: int, side: str,
                 old: tuple[float, float], new: tuple[float, float], was_edited: bool) -> None:
        super().__init__(f"Move correspondence {side} point")
        self.model, self.index, self.side = model, index, side
        self.old, self.new, self.was_edited = old, new, was_edited

    def redo(self) -> None:
        self.model.set_match_position(self.index, self.side, self.new, edited=True)

    def undo(self) -> None:
        self.model.set_match_position(self.index, self.side, self.old, edited=self.was_edited)


class SetMatchesActive(QUndoCommand):
    def __init__(self, model: SessionModel, indices: list[int], active: bool) -> None:
        super().__init__("Activate correspondence" if active else "Deactivate correspondence")
        self.model = model
        self.indices = [int(i) for i in indices]
        self.old = [bool(model.matches.active[i]) for i in self.indices]
        self.flag = active

    def redo(self) -> None:
        self.model.set_match_active(self.indices, [self.flag] * len(self.indices))

    def undo(self) -> None:
        self.model.set_match_active(self.indices, self.old)


class AddMarker(QUndoCommand):
    def __init__(self, model: SessionModel, side: str, xy: tuple[float, float],
                 colour: str) -> None:
        super().__init__(f"Add {side} marker")
        self.model, self.side, self.xy, self.colour = model, side, xy, colour
        markers = model.markers
        self.index = 0 if markers is None else markers.count(side)

    def redo(self) -> None:
        self.model.insert_marker(self.side, self.index, self.xy, self.colour)

    def undo(self) -> None:
        self.model.remove_marker(self.side, self.index)


class DeleteMarker(QUndoCommand):
    def __init__(self, model: SessionModel, side: str, index: int) -> None:
        super().__init__(f"Delete {side} marker")
        self.model, self.side, self.index = model, side, index
        self.saved: tuple[tuple[float, float], str, int] | None = None

    def redo(self) -> None:
        self.saved = self.model.remove_marker(self.side, self.index)

    def undo(self) -> None:
        assert self.saved is not None
        xy, colour, partner = self.saved
        self.model.insert_marker(self.side, self.index, xy, colour, partner)


class MoveMarker(QUndoCommand):
    def __init__(self, model: SessionModel, side: str, index: int,
                 old: tuple[float, float], new: tuple[float, float]) -> None:
        super().__init__(f"Move {side} marker")
        self.model, self.side, self.index, self.old, self.new = model, side, index, old, new

    def redo(self) -> None:
        self.model.set_marker_position(self.side, self.index, self.new)

    def undo(self) -> None:
        self.model.set_marker_position(self.side, self.index, self.old)


class SetMarkerColour(QUndoCommand):
    def __init__(self, model: SessionModel, side: str, index: int, colour: str) -> None:
        super().__init__(f"Marker colour {colour}")
        self.model, self.side, self.index, self.colour = model, side, index, colour
        assert model.markers is not None
        self.old = model.markers.colour(side, index)

    def redo(self) -> None:
        self.model.set_marker_colour(self.side, self.index, self.colour)

    def undo(self) -> None:
        self.model.set_marker_colour(self.side, self.index, self.old)


class PairMarkers(QUndoCommand):
    """Pair before marker ``i`` with after marker ``j`` (``j = -1``: unpair)."""

    def __init__(self, model: SessionModel, i: int, j: int) -> None:
        super().__init__("Unpair marker" if j < 0 else "Pair markers")
        assert model.markers is not None
        self.model, self.i, self.j = model, i, j
        self.old = model.markers.pair.copy()

    def redo(self) -> None:
        new = self.old.copy()
        if self.j >= 0:
            new[new == self.j] = -1
        new[self.i] = self.j
        self.model.set_marker_pairs(new)

    def undo(self) -> None:
        self.model.set_marker_pairs(np.asarray(self.old))
