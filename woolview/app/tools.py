"""Editing tools: what a click, a drag or a hover on a photo does (BigWarp / napari style).

Modes decide what a left-drag does; panning never moves data:

* *navigate* (V): a click selects, a drag pans;
* *move points* (E): a drag that starts on a point moves it (the point under
  the pointer is ringed and the pointer becomes an open hand first); a drag
  from anywhere else pans;
* *add correspondence* (A): click the before photo, then the after photo;
* *add marker* (M): click either photo;
* *pair markers* (P): click a before marker, then an after marker;
* *place grippers* (G): the grippers of a simulated pull on the before photo,
  handled by the mode's handler (:class:`~.gripper_tool.GripperTool`).

In every mode middle-drag and Space + left-drag pan, the wheel and right-drag
zoom, and a right click selects and opens the context menu. A press is a
click until it moves :data:`~.gestures.DRAG_DIST_THRESHOLD` px. Every change
goes through an undo command. :data:`MOUSE_BINDINGS` lists the gestures for
the help (the keys are the actions', :mod:`.actions`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np
from PySide6.QtCore import QObject, Qt, Signal

from ..core.tables import LAYERS, MatchRow
from . import commands as cmd
from .gestures import Gesture, Pointer, beyond_threshold
from .model import Selection, SessionModel
from .style import LAYER_TITLES

MODES = ("navigate", "move", "add_match", "add_marker", "pair_markers", "grippers")
MODE_TITLES = {
    "navigate": "Navigate: click selects, drag pans",
    "move": "Move points: drag a point to move it; drag elsewhere pans",
    "add_match": "Add correspondence: click the before photo, then the after photo",
    "add_marker": "Add marker: click either photo",
    "pair_markers": "Pair markers: click a before marker, then an after marker",
    "grippers": "Place grippers: click the before photo to add one, drag from one to aim "
                "its pull, Shift+drag moves it, Del deletes",
}
SIDE_OF_VIEW = {"before": "before", "after": "after"}
MOUSE_BINDINGS: tuple[tuple[str, str], ...] = (
    ("Wheel / right-drag", "Zoom (the before, after and overlay views follow each other)"),
    ("Left-drag (navigate, add modes)", "Pan; points never move"),
    ("Middle-drag, or Space + left-drag", "Pan, in every mode"),
    ("Click a point or marker", "Select it (the table follows)"),
    ("Move points mode (E): drag a ringed point",
     "Move it; the deformation re-solves while you drag and once more on release"),
    ("Right-click a point or marker", "Select it and open its menu"),
    ("Add correspondence mode (A)", "Click the before photo, then the same wool in the after photo"),
    ("Add marker mode (M)", "Click either photo; the colour class is the toolbar's"),
    ("Pair markers mode (P)", "Click a before marker, then its after marker"),
    ("Hover a point", "Its layer, origin, residual and score in the status bar"),
)
"""What the mouse does, for the help dialog."""


class ModeHandler(Protocol):
    """What handles the gestures of a mode of its own (the Place grippers mode)."""

    def activate(self, on: bool) -> None:
        """The mode was entered (True) or left."""

    def press(self, pointer: Pointer) -> Gesture | None:
        """The gesture of a left press (None: the mode's default gesture)."""

    def hover(self, view: str, x: float, y: float, tol: float) -> None: ...

    def leave(self, view: str) -> None: ...

    def cursor(self, view: str) -> Qt.CursorShape | None:
        """The pointer's shape over ``view`` (None: the default)."""

    def delete(self) -> bool:
        """Del was pressed; True if the mode took it."""

    def escape(self) -> bool:
        """Esc was pressed; True if the mode took it (else the mode is left)."""


def _nearest(xy: np.ndarray, x: float, y: float, tol: float,
             allowed: np.ndarray | None = None) -> tuple[int, float]:
    if len(xy) == 0:
        return -1, np.inf
    d = np.hypot(xy[:, 0] - x, xy[:, 1] - y)
    if allowed is not None:
        d = np.where(allowed, d, np.inf)
    i = int(np.argmin(d))
    return (i, float(d[i])) if d[i] <= tol else (-1, np.inf)


class EditTools(QObject):
    """Turns view gestures into selections and undo commands (a :class:`ViewController`)."""

    modeChanged = Signal(str)
    pendingChanged = Signal(object)
    """The before point of a correspondence being added (or None)."""
    hoverText = Signal(str)
    hoverChanged = Signal(object)
    """The point a click or a drag would act on now (a :class:`Selection`, maybe empty)."""
    message = Signal(str)
    contextRequested = Signal()

    def __init__(self, model: SessionModel, layer_visible: Callable[[str], bool],
                 markers_visible: Callable[[], bool]) -> None:
        super().__init__()
        self.model = model
        self.layer_visible = layer_visible
        self.markers_visible = markers_visible
        self.mode = "navigate"
        self.pending: tuple[float, float] | None = None
        self.marker_colour = "red"
        self.hovered = Selection()
        self._drag: dict | None = None
        self._hover_key: tuple | None = None
        self.handlers: dict[str, ModeHandler] = {}
        """Modes whose gestures a handler of their own takes (:meth:`add_mode_handler`)."""

    def add_mode_handler(self, mode: str, handler: ModeHandler) -> None:
        """Let ``handler`` take the gestures, hover, Del and Esc while ``mode`` is on."""
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}")
        self.handlers[mode] = handler

    @property
    def handler(self) -> ModeHandler | None:
        """The current mode's handler, if it has one."""
        return self.handlers.get(self.mode)

    # --- mode

    def set_mode(self, mode: str) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}")
        if self.handler is not None and mode != self.mode:
            self.handler.activate(False)
        self.mode = mode
        self.set_pending(None)
        self._set_hovered(Selection())
        if self.handler is not None:
            self.handler.activate(True)
        self.modeChanged.emit(mode)
        self.message.emit(MODE_TITLES[mode])

    def set_pending(self, xy: tuple[float, float] | None) -> None:
        self.pending = xy
        self.pendingChanged.emit(xy)

    def escape(self) -> None:
        if self.handler is not None and self.handler.escape():
            return
        if self.pending is not None:
            self.set_pending(None)
        elif self.mode != "navigate":
            self.set_mode("navigate")
        else:
            self.model.select(Selection())

    # --- picking

    def pick_match(self, view: str, x: float, y: float, tol: float) -> int:
        side = SIDE_OF_VIEW.get(view)
        t = self.model.matches
        if side is None or len(t) == 0:
            return -1
        layers = t.layers()
        allowed = np.zeros(len(t), bool)
        for name in LAYERS:
            if self.layer_visible(name):
                allowed |= layers == name
        xy = t.before_xy if side == "before" else t.after_xy
        return _nearest(xy, x, y, tol, allowed)[0]

    def pick_marker(self, view: str, x: float, y: float, tol: float) -> int:
        side = SIDE_OF_VIEW.get(view)
        m = self.model.markers
        if side is None or m is None or not self.markers_visible():
            return -1
        xy = m.before_xy if side == "before" else m.after_xy
        return _nearest(xy, x, y, tol * 1.4)[0]

    def pick(self, view: str, x: float, y: float, tol: float) -> Selection:
        """The match end or marker under ``(x, y)``; markers win (they are larger)."""
        side = SIDE_OF_VIEW.get(view, "")
        j = self.pick_marker(view, x, y, tol)
        if j >= 0:
            return Selection("marker", j, side)
        i = self.pick_match(view, x, y, tol)
        if i >= 0:
            return Selection("match", i, side)
        return Selection()

    # --- gestures (ViewController)

    def press(self, pointer: Pointer) -> Gesture | None:
        """The gesture of a left press on ``pointer.view`` (None without a session)."""
        if self.model.session is None:
            return None
        if self.handler is not None:
            gesture = self.handler.press(pointer)
            if gesture is not None:
                return gesture
        return self._gesture(pointer)

    def _gesture(self, press: Pointer) -> Gesture:
        grabbed = False
        if self.mode == "move" and press.view in SIDE_OF_VIEW:
            grabbed = self.drag_begin(press.view, press.x, press.y, press.tol)
        dragging = False
        p = yield False
        while p.kind == "move":
            dragging = dragging or beyond_threshold(press, p)
            if dragging and grabbed:
                self.drag_move(p.view, p.x, p.y)
            p = yield dragging and not grabbed
        if grabbed:
            if dragging:
                self.drag_end(p.view, p.x, p.y)
            else:
                self._drag = None  # a click on a point: it stays selected, unmoved
        elif not dragging:
            self.click(press.view, press.x, press.y, Qt.MouseButton.LeftButton,
                       press.modifiers, press.tol)

    def click(self, view: str, x: float, y: float, button: Qt.MouseButton,
              modifiers: Qt.KeyboardModifier, tol: float) -> None:
        """A click (no drag) of ``button`` at ``(x, y)`` of ``view``."""
        if self.model.session is None:
            return
        side = SIDE_OF_VIEW.get(view)
        if button == Qt.MouseButton.RightButton:
            hit = self.pick(view, x, y, tol)
            if not hit.empty:
                self.model.select(hit)
                self.contextRequested.emit()
            else:
                self.escape()
            return
        if side is None:
            return
        if self.mode == "add_match":
            self._add_match_click(side, x, y)
        elif self.mode == "add_marker":
            c = cmd.AddMarker(self.model, side, (x, y), self.marker_colour)
            self.model.undo.push(c)
            self.model.select(Selection("marker", c.index, side))
        elif self.mode == "pair_markers":
            self._pair_click(view, side, x, y, tol)
        else:
            self.model.select(self.pick(view, x, y, tol))

    def _add_match_click(self, side: str, x: float, y: float) -> None:
        if side == "before":
            self.set_pending((x, y))
            self.message.emit("Now click the same wool in the after photo (Esc cancels)")
            return
        if self.pending is None:
            self.message.emit("Click the before photo first, then the after photo")
            return
        c = cmd.AddMatch(self.model, MatchRow(self.pending, (x, y), origin="manual"))
        self.model.undo.push(c)
        self.set_pending(None)
        self.model.select(Selection("match", c.index, "after"))
        self.message.emit(f"Added correspondence #{c.index}")

    def _pair_click(self, view: str, side: str, x: float, y: float, tol: float) -> None:
        j = self.pick_marker(view, x, y, tol)
        if j < 0:
            self.message.emit("Click on a marker")
            return
        sel = self.model.selection
        if side == "before":
            self.model.select(Selection("marker", j, "before"))
            self.message.emit(f"Before marker {j}: now click its after marker")
        elif sel.kind == "marker" and sel.side == "before":
            self.model.undo.push(cmd.PairMarkers(self.model, sel.index, j))
            self.message.emit(f"Paired before marker {sel.index} with after marker {j}")
        else:
            self.message.emit("Click a before marker first")

    def drag_begin(self, view: str, x: float, y: float, tol: float) -> bool:
        """Grab the point under ``(x, y)`` to move it (whatever the mode); False if none."""
        if self.model.session is None or view not in SIDE_OF_VIEW:
            return False
        hit = self.pick(view, x, y, tol)
        if hit.empty:
            return False
        side = SIDE_OF_VIEW[view]
        if hit.kind == "match":
            t = self.model.matches
            old = t.position(hit.index, side)
            self._drag = {"kind": "match", "index": hit.index, "side": side, "old": old,
                          "edited": bool(t.edited[hit.index])}
        else:
            m = self.model.markers
            assert m is not None
            old = m.position(side, hit.index)
            self._drag = {"kind": "marker", "index": hit.index, "side": side, "old": old}
        # the point keeps its offset from the pointer: a grab off its centre does not jump
        self._drag["offset"] = (old[0] - x, old[1] - y)
        self._set_hovered(Selection())
        self.model.select(hit)
        return True

    def _dragged_to(self, x: float, y: float) -> tuple[float, float]:
        assert self._drag is not None
        ox, oy = self._drag["offset"]
        return (x + ox, y + oy)

    def drag_move(self, view: str, x: float, y: float) -> None:
        d = self._drag
        if d is None:
            return
        xy = self._dragged_to(x, y)
        if d["kind"] == "match":
            self.model.drag_match(d["index"], d["side"], xy)
        else:
            self.model.drag_marker(d["side"], d["index"], xy)

    def drag_end(self, view: str, x: float, y: float) -> None:
        d = self._drag
        if d is None:
            return
        new = self._dragged_to(x, y)
        self._drag = None
        if new == d["old"]:
            return
        if d["kind"] == "match":
            self.model.undo.push(cmd.MoveMatch(self.model, d["index"], d["side"], d["old"], new,
                                               d["edited"]))
        else:
            self.model.undo.push(cmd.MoveMarker(self.model, d["side"], d["index"], d["old"], new))

    @property
    def dragging(self) -> bool:
        return self._drag is not None

    # --- hover

    def hover(self, view: str, x: float, y: float, tol: float) -> None:
        """Describe the point under the pointer; ring it where a click or a drag acts on it."""
        if self.handler is not None:
            self.handler.hover(view, x, y, tol)
            return
        hit = self.pick(view, x, y, tol)
        acts = (self.mode in ("navigate", "move")
                or (self.mode == "pair_markers" and hit.kind == "marker"))
        self._set_hovered(hit if acts else Selection())
        key = (hit.kind, hit.index, hit.side)
        if key == self._hover_key:
            return
        self._hover_key = key
        self.hoverText.emit(self.describe(hit))

    def leave(self, view: str) -> None:
        """The pointer left a photo: no point is ringed any more."""
        if self.handler is not None:
            self.handler.leave(view)
        self._set_hovered(Selection())
        self._hover_key = None

    def _set_hovered(self, sel: Selection) -> None:
        if sel != self.hovered:
            self.hovered = sel
            self.hoverChanged.emit(sel)

    def cursor(self, view: str) -> Qt.CursorShape:
        """Open hand over a point that a drag would move, closed while moving it, a
        cross where a click adds, a pointing hand over a marker to pair."""
        if view not in SIDE_OF_VIEW or self.model.session is None:
            return Qt.CursorShape.ArrowCursor
        shape = self.handler.cursor(view) if self.handler is not None else None
        if shape is not None:
            return shape
        if self._drag is not None:
            return Qt.CursorShape.ClosedHandCursor
        if self.mode == "move" and not self.hovered.empty:
            return Qt.CursorShape.OpenHandCursor
        if self.mode in ("add_match", "add_marker"):
            return Qt.CursorShape.CrossCursor
        if self.mode == "pair_markers" and self.hovered.kind == "marker":
            return Qt.CursorShape.PointingHandCursor
        return Qt.CursorShape.ArrowCursor

    # --- descriptions

    def describe(self, sel: Selection) -> str:
        if sel.empty:
            return ""
        if sel.kind == "match":
            t = self.model.matches
            i = sel.index
            if i >= len(t):
                return ""
            layer = str(t.layers()[i])
            res = self.model.session.residual if self.model.session else None
            r = float(res[i]) if res is not None and i < len(res) else float("nan")
            parts = [f"Correspondence #{i}: {LAYER_TITLES.get(layer, layer)}",
                     f"origin {t.origin[i]}", "active" if t.active[i] else "inactive"]
            if t.edited[i]:
                parts.append("edited")
            parts.append("residual –" if not np.isfinite(r) else f"residual {r:.2f} px")
            if t.origin[i] != "manual":
                parts.append(f"score {t.score[i]:.3f}")
            if t.weight[i] != 1.0:
                parts.append(f"weight {t.weight[i]:.2f}")
            return ", ".join(parts)
        m = self.model.markers
        if m is None or sel.index >= m.count(sel.side):
            return ""
        colour = m.colour(sel.side, sel.index) or "unknown colour"
        if sel.side == "before":
            j = int(m.pair[sel.index])
            pairing = f"paired with after marker {j}" if j >= 0 else "unpaired (removed wool)"
            text = f"Before marker {sel.index} ({colour}), {pairing}"
            errors = self.model.marker_errors()
            if errors is not None and j >= 0:
                k = int(np.sum(m.pair[: sel.index] >= 0))
                if k < len(errors.error) and np.isfinite(errors.error[k]):
                    text += f", error {errors.error[k]:.2f} px"
            return text
        i = m.partner_of_after(sel.index)
        pairing = f"paired with before marker {i}" if i >= 0 else "unpaired"
        return f"After marker {sel.index} ({colour}), {pairing}"

    # --- edits of the selection

    def delete_selection(self) -> None:
        if self.handler is not None and self.handler.delete():
            return
        sel = self.model.selection
        if sel.empty:
            self.message.emit("Nothing selected")
            return
        if sel.kind == "match":
            self.model.undo.push(cmd.DeleteMatches(self.model, [sel.index]))
        else:
            self.model.undo.push(cmd.DeleteMarker(self.model, sel.side, sel.index))

    def toggle_active(self) -> None:
        sel = self.model.selection
        if sel.kind != "match" or sel.empty:
            self.message.emit("Select a correspondence first")
            return
        on = not bool(self.model.matches.active[sel.index])
        self.model.undo.push(cmd.SetMatchesActive(self.model, [sel.index], on))

    def unpair_selection(self) -> None:
        sel = self.model.selection
        m = self.model.markers
        if sel.kind != "marker" or m is None:
            self.message.emit("Select a marker first")
            return
        i = sel.index if sel.side == "before" else m.partner_of_after(sel.index)
        if i < 0 or m.pair[i] < 0:
            self.message.emit("That marker is not paired")
            return
        self.model.undo.push(cmd.PairMarkers(self.model, i, -1))

    def set_colour(self, colour: str) -> None:
        """Colour class for new markers, and for the selected marker."""
        self.marker_colour = colour
        sel = self.model.selection
        m = self.model.markers
        if sel.kind == "marker" and m is not None and m.colour(sel.side, sel.index) != colour:
            self.model.undo.push(cmd.SetMarkerColour(self.model, sel.side, sel.index, colour))
