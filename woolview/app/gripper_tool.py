"""The Place grippers mode (G): what a click, a drag or a hover on the before photo
does to the grippers of a simulated pull.

* a click on the wool adds a gripper there (the panel's radius and speed), a
  click on a gripper selects it;
* a drag from a gripper (its disc or the handle at its arrow's tip) aims it: the
  arrow follows the pointer and gives the pull's direction and distance;
* Shift + drag from a gripper moves it (its arrow goes along);
* a drag from elsewhere pans, as in every mode; Del deletes the selected gripper,
  + and - resize it, Esc deselects.

Every change goes on the session's undo stack (:mod:`.pull_edit`). The tool is
the mode's handler for :class:`~.tools.EditTools`, which hands it the gestures
of the before view while the mode is on.
"""

from __future__ import annotations

import math
from dataclasses import replace
from collections.abc import Callable

from PySide6.QtCore import QObject, Qt, Signal
from PySide6.QtGui import QUndoStack

from .gestures import Gesture, Pointer, beyond_threshold
from .gripper_layer import GripperLayer
from .pull_edit import AddGripper, DeleteGripper, EditGripper, PullModel
from .pull_fields import MAX_GRIPPERS, GripperSpec

__all__ = ["GRIPPER_BINDINGS", "GripperTool"]

GRIPPER_BINDINGS: tuple[tuple[str, str], ...] = (
    ("Place grippers mode (G): click the before photo", "Add a gripper there (radius and "
     "speed from the Simulate panel), or select the gripper clicked"),
    ("Place grippers mode: drag from a gripper or its arrow tip",
     "Aim it: the arrow gives the pull's direction and distance"),
    ("Place grippers mode: Shift + drag a gripper", "Move it"),
    ("Place grippers mode: + / -, Del", "Resize or delete the selected gripper"),
)
"""What the mouse does in the Place grippers mode, for the help."""
RESIZE_STEP = 1.15


class GripperTool(QObject):
    """Turns gestures on the before view into gripper edits.

    Parameters
    ----------
    pull : PullModel
    undo : QUndoStack
        The session's stack.
    layer : GripperLayer
        The grippers drawn on the before view (hover and selection rings).
    photo_shape : callable() -> (H, W) or None
        The before photo's size (None: no session).
    new_gripper : callable(x, y) -> GripperSpec
        A gripper at ``(x, y)`` with the panel's radius and speed.
    """

    message = Signal(str)

    def __init__(self, pull: PullModel, undo: QUndoStack, layer: GripperLayer,
                 photo_shape: Callable[[], tuple[int, int] | None],
                 new_gripper: Callable[[float, float], GripperSpec]) -> None:
        super().__init__()
        self.pull = pull
        self.undo = undo
        self.layer = layer
        self.photo_shape = photo_shape
        self.new_gripper = new_gripper
        self.hovered: tuple[int, str] = (-1, "")
        self.dragging = False

    # --- picking

    def pick(self, x: float, y: float, tol: float) -> tuple[int, str]:
        """The gripper under ``(x, y)`` and the part hit: ``"tip"`` (its arrow's tip
        handle, which wins) or ``"body"`` (its disc); ``(-1, "")`` for none."""
        best, part, dist = -1, "", math.inf
        for i, g in enumerate(self.pull.grippers):
            if g.aimed:
                d = math.hypot(x - g.end[0], y - g.end[1])
                if d <= tol and (part != "tip" or d < dist):
                    best, part, dist = i, "tip", d
        if part == "tip":
            return best, part
        for i, g in enumerate(self.pull.grippers):
            d = math.hypot(x - g.x, y - g.y)
            if d <= max(g.radius, tol) and d < dist:
                best, part, dist = i, "body", d
        return best, part

    def _inside(self, x: float, y: float) -> bool:
        shape = self.photo_shape()
        return shape is not None and 0 <= x < shape[1] and 0 <= y < shape[0]

    # --- the mode handler (EditTools calls these while the mode is on)

    def activate(self, on: bool) -> None:
        if not on:
            self._set_hovered((-1, ""))

    def press(self, pointer: Pointer) -> Gesture | None:
        """The gesture of a left press on the before view (None elsewhere: the view
        does what navigation does)."""
        if pointer.view != "before" or self.photo_shape() is None:
            return None
        return self._gesture(pointer, *self.pick(pointer.x, pointer.y, pointer.tol))

    def _gesture(self, press: Pointer, i: int, part: str) -> Gesture:
        move = bool(press.modifiers & Qt.KeyboardModifier.ShiftModifier)
        old = self.pull.grippers[i] if i >= 0 else None
        dragging = False
        p = yield False
        try:
            while p.kind == "move":
                if not dragging and beyond_threshold(press, p):
                    dragging = True
                    if old is not None:
                        self.dragging = True
                        self._set_hovered((-1, ""))
                        self.pull.select(i)
                if dragging and old is not None:
                    self.pull.drag_to(i, self._dragged(old, move, part, press, p))
                p = yield dragging and old is None
        finally:
            self.dragging = False
        if old is not None and dragging:
            new = self._dragged(old, move, part, press, p)
            self.pull.drag_to(i, old)
            if new != old:
                what = "Move" if move else "Aim"
                self.undo.push(EditGripper(self.pull, i, old, new, f"{what} gripper {i + 1}"))
                g = self.pull.grippers[i]
                self.message.emit(g.describe(i + 1))
        elif old is not None:
            self.pull.select(i)
            self.message.emit(old.describe(i + 1) + " — drag to aim, Shift+drag to move")
        elif not dragging:
            self.add(press.x, press.y)

    @staticmethod
    def _dragged(old: GripperSpec, move: bool, part: str, press: Pointer,
                 p: Pointer) -> GripperSpec:
        if move:
            return old.moved_to(old.x + p.x - press.x, old.y + p.y - press.y)
        if part == "tip":  # the tip keeps its offset from the pointer: no jump
            ex, ey = old.end
            return old.aimed_at(p.x + ex - press.x, p.y + ey - press.y)
        return old.aimed_at(p.x, p.y)

    def add(self, x: float, y: float) -> None:
        """Add a gripper at ``(x, y)`` (through the undo stack)."""
        if not self._inside(x, y):
            self.message.emit("Place grippers on the photo")
            return
        if len(self.pull) >= MAX_GRIPPERS:
            self.message.emit(f"At most {MAX_GRIPPERS} grippers")
            return
        self.undo.push(AddGripper(self.pull, self.new_gripper(x, y)))
        self.message.emit(f"Added gripper {len(self.pull)}: drag from it to set its pull")

    def hover(self, view: str, x: float, y: float, tol: float) -> None:
        hit = self.pick(x, y, tol) if view == "before" else (-1, "")
        if hit != self.hovered and hit[0] >= 0:
            g = self.pull.grippers[hit[0]]
            hint = "drag to change the pull" if hit[1] == "tip" else \
                "drag to aim, Shift+drag to move"
            self.message.emit(f"{g.describe(hit[0] + 1)} — {hint}")
        self._set_hovered(hit)

    def leave(self, view: str) -> None:
        self._set_hovered((-1, ""))

    def _set_hovered(self, hit: tuple[int, str]) -> None:
        if hit != self.hovered:
            self.hovered = hit
            i = hit[0]
            self.layer.set_hovered(self.pull.grippers[i] if 0 <= i < len(self.pull) else None)

    def cursor(self, view: str) -> Qt.CursorShape | None:
        if view != "before":
            return None
        if self.dragging:
            return Qt.CursorShape.ClosedHandCursor
        i, part = self.hovered
        if i >= 0:
            return (Qt.CursorShape.SizeAllCursor if part == "tip"
                    else Qt.CursorShape.PointingHandCursor)
        return Qt.CursorShape.CrossCursor

    def delete(self) -> bool:
        """Delete the selected gripper (True: the key was the mode's)."""
        i = self.pull.selected
        if i < 0:
            self.message.emit("Select a gripper first (click it)")
        else:
            self.undo.push(DeleteGripper(self.pull, i))
            self.message.emit(f"Deleted gripper {i + 1}")
        return True

    def escape(self) -> bool:
        """Deselect (True), or let Esc leave the mode (False) when nothing is selected."""
        if self.pull.selected >= 0:
            self.pull.select(-1)
            return True
        return False

    def resize_selected(self, factor: float) -> None:
        i = self.pull.selected
        g = self.pull.selected_spec()
        if g is None:
            self.message.emit("Select a gripper first (click it)")
            return
        radius = float(min(5000.0, max(1.0, round(g.radius * factor))))
        if radius == g.radius:
            radius = g.radius + (1.0 if factor > 1 else -1.0)
        new = replace(g, radius=max(1.0, radius))
        self.undo.push(EditGripper(self.pull, i, g, new, f"Resize gripper {i + 1}", "radius"))
