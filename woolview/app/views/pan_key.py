"""The pan key: while Space is held over a photo view, a left-drag pans in every mode."""

from __future__ import annotations

from collections.abc import Callable, Iterable

from PySide6.QtCore import QEvent, QObject, Qt
from PySide6.QtGui import QKeyEvent
from PySide6.QtWidgets import QWidget

__all__ = ["PanKey"]


class PanKey(QObject):
    """Tracks Space for ``widgets`` (the photo views' graphics views).

    Space counts when one of them has the keyboard focus (a click on a photo
    gives it); the key event is consumed there. ``changed`` is called when the
    key goes down or up (the views update their pointer shape). The filter sits
    on those widgets only, not on the application, so no other event pays for it.
    """

    def __init__(self, widgets: Iterable[QWidget], changed: Callable[[], None],
                 parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.widgets = list(widgets)
        self.changed = changed
        self.held = False
        for w in self.widgets:
            w.installEventFilter(self)
            w.viewport().installEventFilter(self)  # type: ignore[attr-defined]

    def _set(self, on: bool) -> None:
        if on != self.held:
            self.held = on
            self.changed()

    def eventFilter(self, obj: QObject, ev: QEvent) -> bool:  # noqa: N802
        t = ev.type()
        if t in (QEvent.Type.KeyPress, QEvent.Type.KeyRelease):
            key = ev  # type: ignore[assignment]
            assert isinstance(key, QKeyEvent)
            if key.key() != Qt.Key.Key_Space or key.modifiers() not in (
                    Qt.KeyboardModifier.NoModifier, Qt.KeyboardModifier.KeypadModifier):
                return False
            if t == QEvent.Type.KeyPress:
                if not key.isAutoRepeat():
                    self._set(True)
                return True
            if not self.held:
                return False
            if not key.isAutoRepeat():
                self._set(False)
            return True
        if t == QEvent.Type.FocusOut and self.held:  # the key-up may go elsewhere
            self._set(False)
        return False
