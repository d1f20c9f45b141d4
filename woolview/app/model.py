"""The Qt adapter around a :class:`~.session.Session`: edits, signals, undo, re-solves.

Views never change the session themselves: they call the edit methods here
(through undo commands, :mod:`.commands`) and redraw when a signal says what
changed. Every edit of the correspondences asks the solve thread for a new
deformation; the views get its pictures through :attr:`SessionModel.overlayChanged`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PySide6.QtCore import QObject, Signal
from PySide6.QtGui import QUndoStack

from ..core.tables import MarkerTable, MatchRow, MatchTable
from ..eval.markers_error import MarkerErrors, marker_errors
from ..fitting import RegistrationResult
from ..markers import MarkerCorrespondences
from .session import Session
from .solve import SolveEngine, SolveOutput, SolveRequest
from .workers import SolveThread


@dataclass(frozen=True)
class Selection:
    """What the user picked: a match row, or a marker of one side."""

    kind: str = ""  # "", "match", "marker"
    index: int = -1
    side: str = ""  # for markers: "before" or "after"; for matches the end last touched

    @property
    def empty(self) -> bool:
        return self.kind == "" or self.index < 0


class SessionModel(QObject):
    """The session the window shows, with signals for every kind of change."""

    sessionChanged = Signal()
    matchesChanged = Signal()
    matchMoved = Signal(int)
    markersChanged = Signal()
    resultChanged = Signal()
    overlayChanged = Signal(object)
    selectionChanged = Signal()
    dirtyChanged = Signal(bool)
    solveFailed = Signal(str)
    solveStarted = Signal(bool)

    def __init__(self, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.session: Session | None = None
        self.undo = QUndoStack(self)
        self.undo.setUndoLimit(500)
        self.undo.cleanChanged.connect(self._clean_changed)
        self.selection = Selection()
        self.output: SolveOutput | None = None
        self.engine: SolveEngine | None = None
        self.solves_done = 0
        self._generation = 0
        self._dirty = False
        self._errors: MarkerErrors | None = None
        self._errors_valid = False
        self._thread = SolveThread(self)
        self._thread.solved.connect(self._on_solved)
        self._thread.failed.connect(self.solveFailed)
        self._thread.start()

    def shutdown(self) -> None:
        self._thread.stop()

    # --- session

    def set_session(self, session: Session | None) -> None:
        self.session = session
        self.undo.clear()
        self.selection = Selection()
        self.output = None
        self.engine = None
        self._thread.set_engine(None)
        self._errors_valid = False
        self._dirty = False
        self.sessionChanged.emit()
        self.matchesChanged.emit()
        self.markersChanged.emit()
        self.resultChanged.emit()
        self.dirtyChanged.emit(False)

    @property
    def matches(self) -> MatchTable:
        return self.session.matches if self.session else MatchTable()

    @property
    def markers(self) -> MarkerTable | None:
        return self.session.markers if self.session else None

    @property
    def result(self) -> RegistrationResult | None:
        return self.session.result if self.session else None

    @property
    def dirty(self) -> bool:
        return self._dirty or not self.undo.isClean()

    def _clean_changed(self, _clean: bool) -> None:
        self.dirtyChanged.emit(self.dirty)

    def _set_dirty(self, dirty: bool) -> None:
        self._dirty = dirty
        self.dirtyChanged.emit(self.dirty)

    def mark_dirty(self) -> None:
        self._set_dirty(True)

    def mark_saved(self) -> None:
        self.undo.setClean()
        self._dirty = False
        self.dirtyChanged.emit(False)

    def set_result(self, result: RegistrationResult, table: MatchTable | None = None,
                   clear_history: bool = True) -> None:
        """A new registration (a run or a re-fit); ``table`` replaces the matches.

        When the table's active matches differ from the ones the result was
        fitted to (hand edits carried over a re-run), a re-solve follows.
        """
        s = self.session
        if s is None:
            return
        if table is not None:
            s.matches = table
            if clear_history:
                self.undo.clear()
            self.selection = Selection()
        s.result = result
        s.config = result.config
        self.engine = SolveEngine(s.pair, result, result.config)
        self._thread.set_engine(self.engine)
        m = result.matches
        handles = s.matches.handles()
        self._errors_valid = False
        if table is not None:
            self.matchesChanged.emit()
        if handles.before_xy.shape == m.before_xy.shape and all(
                np.array_equal(a, b) for a, b in ((handles.before_xy, m.before_xy),
                                                  (handles.after_xy, m.after_xy),
                                                  (handles.weight, m.weight),
                                                  (handles.origin, m.origin))):
            residual = SolveEngine.residual(result.deformation, s.matches.before_xy,
                                            s.matches.after_xy)
            out = self.engine.output_from_result(result, self._generation, residual)
            self._apply(out)
        else:
            self.resultChanged.emit()
            self.request_solve()

    # --- re-solving

    def request_solve(self, preview: bool = False) -> None:
        """Ask for a new deformation for the current active matches (coalesced).

        A full solve after an edit that was not a drag shows a coarse preview
        first; after a drag, the drag's last preview is already on screen.
        """
        if self.engine is None or self.session is None:
            return
        t = self.session.matches
        idx = t.handle_index()
        self._generation += 1
        self.solveStarted.emit(preview)
        staged = not preview and not (self.output is not None and self.output.preview)
        self._thread.submit(SolveRequest(
            self._generation, t.before_xy[idx].copy(), t.after_xy[idx].copy(),
            t.before_xy.copy(), t.after_xy.copy(), preview, t.origin[idx].copy(),
            t.weight[idx].copy(), staged,
        ))

    @property
    def solve_idle(self) -> bool:
        return self._thread.idle

    def _on_solved(self, out: SolveOutput) -> None:
        if self.engine is None or out.engine_id != self.engine.engine_id:
            return
        self._apply(out)

    def _apply(self, out: SolveOutput) -> None:
        s = self.session
        if s is None:
            return
        self.output = out
        self.solves_done += 1
        if len(out.residual) == len(s.matches):
            s.residual = out.residual
        if out.result is not None:
            s.result = out.result
            self._errors_valid = False
        self.overlayChanged.emit(out)
        if out.result is not None:
            self.resultChanged.emit()

    # --- marker errors

    def marker_errors(self) -> MarkerErrors | None:
        """Errors of the current result at the markers (None without both)."""
        s = self.session
        if s is None or s.result is None or s.markers is None or len(s.markers.pair) == 0:
            return None
        if not self._errors_valid:
            corr = MarkerCorrespondences.from_table(s.markers)
            self._errors = marker_errors(s.result.map_x, s.result.map_y, s.result.removed, corr)
            self._errors_valid = True
        return self._errors

    def set_markers(self, markers: MarkerTable | None, images: dict | None = None) -> None:
        if self.session is None:
            return
        self.session.markers = markers
        if images is not None:
            self.session.marker_images = images
        self._errors_valid = False
        self.markersChanged.emit()

    # --- selection

    def select(self, selection: Selection) -> None:
        if selection != self.selection:
            self.selection = selection
            self.selectionChanged.emit()

    # --- match edits (called by undo commands)

    def _after_match_edit(self) -> None:
        self.matchesChanged.emit()
        self.request_solve()

    def insert_match(self, i: int, row: MatchRow) -> None:
        self.insert_matches([i], [row])

    def remove_match(self, i: int) -> MatchRow:
        return self.remove_matches([i])[0]

    def insert_matches(self, indices: list[int], rows: list[MatchRow]) -> None:
        """Insert ``rows`` so that they end up at ``indices`` (ascending)."""
        s = self.session
        for i, row in sorted(zip(indices, rows), key=lambda p: p[0]):
            self.matches.insert(i, row)
            if s is not None and s.residual is not None:
                s.residual = np.insert(s.residual, i, np.nan)
            self._shift_selection("match", i, +1)
        self._after_match_edit()

    def remove_matches(self, indices: list[int]) -> list[MatchRow]:
        """Delete rows ``indices``; returns them in ascending order of index."""
        s = self.session
        order = sorted(set(int(i) for i in indices))
        rows = [self.matches.row(i) for i in order]
        for i in reversed(order):
            self.matches.remove(i)
            if s is not None and s.residual is not None:
                s.residual = np.delete(s.residual, i)
            self._shift_selection("match", i, -1)
        self._after_match_edit()
        return rows

    def set_match_position(self, i: int, side: str, xy: tuple[float, float],
                           edited: bool | None = None) -> None:
        self.matches.set_position(i, side, xy)
        if edited is not None:
            self.matches.edited[i] = edited
        self._after_match_edit()

    def set_match_active(self, indices: list[int], flags: list[bool]) -> None:
        for i, f in zip(indices, flags):
            self.matches.active[i] = f
        self._after_match_edit()

    def drag_match(self, i: int, side: str, xy: tuple[float, float]) -> None:
        """Live update while a handle is dragged (no undo entry; a preview solve)."""
        self.matches.set_position(i, side, xy)
        self.matchMoved.emit(i)
        if self.matches.active[i]:
            self.request_solve(preview=True)

    # --- marker edits (called by undo commands)

    def _after_marker_edit(self) -> None:
        self._errors_valid = False
        self.markersChanged.emit()

    def ensure_markers(self) -> MarkerTable:
        if self.session is None:
            raise RuntimeError("no session")
        if self.session.markers is None:
            self.session.markers = MarkerTable()
        return self.session.markers

    def insert_marker(self, side: str, i: int, xy: tuple[float, float], colour: str,
                      partner: int = -1) -> None:
        self.ensure_markers().insert(side, i, xy, colour, partner)
        self._shift_selection("marker", i, +1, side)
        self._after_marker_edit()

    def remove_marker(self, side: str, i: int) -> tuple[tuple[float, float], str, int]:
        out = self.ensure_markers().remove(side, i)
        self._shift_selection("marker", i, -1, side)
        self._after_marker_edit()
        return out

    def set_marker_position(self, side: str, i: int, xy: tuple[float, float]) -> None:
        self.ensure_markers().set_position(side, i, xy)
        self._after_marker_edit()

    def drag_marker(self, side: str, i: int, xy: tuple[float, float]) -> None:
        self.ensure_markers().set_position(side, i, xy)
        self.markersChanged.emit()

    def set_marker_colour(self, side: str, i: int, colour: str) -> None:
        self.ensure_markers().set_colour(side, i, colour)
        self._after_marker_edit()

    def set_marker_pairs(self, pair: np.ndarray) -> None:
        self.ensure_markers().pair = np.asarray(pair, np.int64).copy()
        self._after_marker_edit()

    def _shift_selection(self, kind: str, i: int, delta: int, side: str = "") -> None:
        sel = self.selection
        if sel.kind != kind or (kind == "marker" and sel.side != side):
            return
        if delta < 0 and sel.index == i:
            self.select(Selection())
        elif sel.index >= i:
            self.select(Selection(kind, sel.index + delta, sel.side))
