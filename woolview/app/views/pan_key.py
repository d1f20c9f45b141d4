"""The pan key: while Space is held over a photo view, a left-drag pans in every mode."""

from __future__ import annotations

from collections.abc import Callable, Iterable

from PySide6.QtCore import QEvent, QObject, Qt
from PySide6.QtGui import QKeyEvent
from PySide6.QtWidgets import QApplication, QWidget

__all__ = ["PanKey"]


class PanKey(QObject):
    """Tracks Space for ``widgets`` (the photo views' graphics views).

    Space counts when it is pressed in one of them (they take the focus on a
    click) or while the pointer is over one; the key event is then consumed, so
    that it does not also press a focused button. ``changed`` is called when
    the key goes down or up (the views update their pointer shape).
    """

    def __init__(self, widgets: Iterable[QWidget], changed: Callable[[], None],
                 parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.widgets = list(widgets)
        self.changed = changed
        self.held = False
        app = QApplication.instance()
        if app is not None:
            app.installEventFilter(self)

    def _ours(self, obj: QObject) -> bool:
        for w in self.widgets:
            if obj is w or obj is w.viewport() or w.viewport().underMouse():  # type: ignore[attr-defined]
                return True
        return False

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
                if not self.held and not self._ours(obj):
                    return False
                if not key.isAutoRepeat():
                    self._set(True)
                return True
            if not self.held:
                return False
            if not key.isAutoRepeat():
                self._set(False)
            return True
        if t == QEvent.Type.ApplicationDeactivate and self.held:
            self._set(False)
        return False
