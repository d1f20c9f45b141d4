"""The grippers being placed on the before photo (a Qt model with signals) and the
undo commands that change them; they go on the session's undo stack beside the
correspondence and marker edits (:mod:`.commands`)."""

from __future__ import annotations

from PySide6.QtCore import QObject, Signal
from PySide6.QtGui import QUndoCommand

from .pull_fields import MAX_GRIPPERS, GripperSpec

__all__ = ["AddGripper", "DeleteGripper", "EditGripper", "PullModel", "ReplaceGrippers"]


class PullModel(QObject):
    """The user's grippers, in order (gripper 1 first), and the selected one.

    Views never change it themselves: the gripper tool and the simulate panel
    push the commands below, whose ``redo`` / ``undo`` call the edit methods here.
    """

    changed = Signal()
    """The grippers changed (any edit, a drag in progress included)."""
    selectionChanged = Signal(int)
    """The selected gripper (-1: none)."""
    edited = Signal()
    """An edit through the undo stack (not a drag in progress): the user's pull is the one
    to simulate now."""

    def __init__(self, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.grippers: list[GripperSpec] = []
        self.selected = -1

    def __len__(self) -> int:
        return len(self.grippers)

    @property
    def full(self) -> bool:
        return len(self.grippers) >= MAX_GRIPPERS

    def selected_spec(self) -> GripperSpec | None:
        return self.grippers[self.selected] if 0 <= self.selected < len(self.grippers) else None

    def select(self, i: int) -> None:
        i = i if 0 <= i < len(self.grippers) else -1
        if i != self.selected:
            self.selected = i
            self.selectionChanged.emit(i)

    # --- edits (the commands call these)

    def insert(self, i: int, spec: GripperSpec) -> None:
        self.grippers.insert(i, spec)
        self._edited()
        self.select(i)

    def remove(self, i: int) -> GripperSpec:
        spec = self.grippers.pop(i)
        if self.selected == i:
            self.select(-1)
        elif self.selected > i:
            self.selected -= 1
            self.selectionChanged.emit(self.selected)
        self._edited()
        return spec

    def replace(self, i: int, spec: GripperSpec) -> None:
        self.grippers[i] = spec
        self._edited()

    def set_all(self, specs: list[GripperSpec]) -> None:
        self.grippers = list(specs)
        if self.selected >= len(self.grippers):
            self.select(-1)
        self._edited()

    def drag_to(self, i: int, spec: GripperSpec) -> None:
        """Live update while a gripper is dragged (no undo entry: the release pushes one)."""
        self.grippers[i] = spec
        self.changed.emit()

    def reset(self, specs: list[GripperSpec] | None = None) -> None:
        """A new session: these grippers (none by default), nothing selected, no edit."""
        self.grippers = list(specs or [])
        self.select(-1)
        self.changed.emit()

    def _edited(self) -> None:
        self.changed.emit()
        self.edited.emit()


class AddGripper(QUndoCommand):
    def __init__(self, pull: PullModel, spec: GripperSpec) -> None:
        super().__init__("Add gripper")
        self.pull, self.spec = pull, spec
        self.index = len(pull)

    def redo(self) -> None:
        self.pull.insert(self.index, self.spec)

    def undo(self) -> None:
        self.pull.remove(self.index)


class DeleteGripper(QUndoCommand):
    def __init__(self, pull: PullModel, index: int) -> None:
        super().__init__(f"Delete gripper {index + 1}")
        self.pull, self.index = pull, index
        self.spec = pull.grippers[index]

    def redo(self) -> None:
        self.pull.remove(self.index)

    def undo(self) -> None:
        self.pull.insert(self.index, self.spec)


class EditGripper(QUndoCommand):
    """One gripper changed: moved, aimed, resized or given another speed.

    Commands of the same ``merge`` key for the same gripper in a row merge into
    one (the radius box stepped ten times is one undo).
    """

    _IDS = {"radius": 1001, "speed": 1002}

    def __init__(self, pull: PullModel, index: int, old: GripperSpec, new: GripperSpec,
                 text: str, merge: str = "") -> None:
        super().__init__(text)
        self.pull, self.index, self.old, self.new = pull, index, old, new
        self.merge = merge

    def id(self) -> int:  # noqa: A003 (Qt's name)
        return self._IDS.get(self.merge, -1)

    def mergeWith(self, other: QUndoCommand) -> bool:  # noqa: N802
        if not isinstance(other, EditGripper) or other.index != self.index \
                or other.merge != self.merge:
            return False
        self.new = other.new
        return True

    def redo(self) -> None:
        self.pull.replace(self.index, self.new)
        self.pull.select(self.index)

    def undo(self) -> None:
        self.pull.replace(self.index, self.old)
        self.pull.select(self.index)


class ReplaceGrippers(QUndoCommand):
    """All grippers at once: an imported pull, the inferred one taken over, or cleared."""

    def __init__(self, pull: PullModel, specs: list[GripperSpec], text: str) -> None:
        super().__init__(text)
        self.pull, self.new, self.old = pull, list(specs), list(pull.grippers)

    def redo(self) -> None:
        self.pull.set_all(self.new)

    def undo(self) -> None:
        self.pull.set_all(self.old)
