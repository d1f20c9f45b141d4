"""A zoomable photo in a pyqtgraph ViewBox whose left-button gestures go to a controller.

Left-button gestures (press -> moves -> release) are handled here, not by
pyqtgraph's scene, so that no drawn item can swallow a click: the view builds
:class:`~woolview.app.gestures.Pointer` s and runs the controller's gesture
generator, panning whenever it says so. Middle-drag and Space + left-drag pan
in every mode, the wheel and right-drag zoom, and a right click goes to the
controller (selection and context menu).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QPoint, QPointF, QRectF, Qt, Signal
from PySide6.QtGui import QMouseEvent
from PySide6.QtWidgets import QHBoxLayout, QLabel, QSizePolicy, QVBoxLayout, QWidget

from ..gestures import Gesture, Pointer
from ..style import PICK_RADIUS_PX

pg.setConfigOptions(imageAxisOrder="row-major", antialias=True)


class ViewController(Protocol):
    """What a view tells the editing tools; coordinates are full-image pixels."""

    def press(self, pointer: Pointer) -> Gesture | None:
        """The gesture a left press starts (None: the view pans as pyqtgraph does)."""

    def click(self, view: str, x: float, y: float, button: Qt.MouseButton,
              modifiers: Qt.KeyboardModifier, tol: float) -> None:
        """A click of ``button`` (the view sends right clicks; left ones end gestures)."""

    def hover(self, view: str, x: float, y: float, tol: float) -> None:
        """The pointer rests at ``(x, y)`` with no button down."""

    def leave(self, view: str) -> None:
        """The pointer left ``view``."""

    def cursor(self, view: str) -> Qt.CursorShape:
        """The pointer's shape over ``view`` now."""


def _pan_only() -> Gesture:
    """Space + left-drag: every move pans."""
    p = yield False
    while p.kind == "move":
        p = yield True


class EditViewBox(pg.ViewBox):
    """A ViewBox whose right clicks go to a controller; it says while it is being resized."""

    def __init__(self, name: str) -> None:
        super().__init__(lockAspect=True, invertY=True, enableMenu=False)
        self.name = name
        self.controller: ViewController | None = None
        self.resizing = False
        """True while a resize changes the range (a link must not pass that on)."""

    def pick_tolerance(self) -> float:
        """:data:`~woolview.app.style.PICK_RADIUS_PX` screen pixels, in image pixels."""
        px = self.viewPixelSize()
        return PICK_RADIUS_PX * float(max(px[0], px[1]))

    def mouseClickEvent(self, ev) -> None:  # noqa: N802 (Qt naming)
        if self.controller is None or ev.button() != Qt.MouseButton.RightButton:
            super().mouseClickEvent(ev)
            return
        ev.accept()
        p = self.mapSceneToView(ev.scenePos())
        self.controller.click(self.name, p.x(), p.y(), ev.button(), ev.modifiers(),
                              self.pick_tolerance())

    def resizeEvent(self, ev) -> None:  # noqa: N802
        self.resizing = True
        try:
            super().resizeEvent(ev)
        finally:
            self.resizing = False


class PhotoGraphicsView(pg.GraphicsView):
    """The graphics view of a :class:`PhotoView`: runs left-button gestures."""

    def __init__(self, photo: PhotoView) -> None:
        super().__init__(background=(22, 23, 26))
        self.photo = photo
        self._gesture: Gesture | None = None
        self._pan_from = QPointF()

    @property
    def in_gesture(self) -> bool:
        return self._gesture is not None

    def _pointer(self, kind: str, ev: QMouseEvent) -> Pointer:
        pos = ev.position()
        vb = self.photo.vb
        p = vb.mapSceneToView(self.mapToScene(pos.toPoint()))
        return Pointer(kind, self.photo.name, p.x(), p.y(), pos.x(), pos.y(),
                       vb.pick_tolerance(), ev.modifiers())

    def mousePressEvent(self, ev: QMouseEvent) -> None:  # noqa: N802
        if ev.button() != Qt.MouseButton.LeftButton or self._gesture is not None:
            super().mousePressEvent(ev)
            return
        pointer = self._pointer("press", ev)
        if self.photo.pan_key_held():
            gesture: Gesture | None = _pan_only()
        else:
            ctrl = self.photo.vb.controller
            gesture = ctrl.press(pointer) if ctrl is not None else None
        if gesture is None:
            super().mousePressEvent(ev)
            return
        self.setFocus(Qt.FocusReason.MouseFocusReason)
        self._pan_from = ev.position()
        self._gesture = gesture
        next(gesture)
        self.photo.update_cursor(pressed=True)
        ev.accept()

    def mouseDoubleClickEvent(self, ev: QMouseEvent) -> None:  # noqa: N802
        # Qt sends press, release, double-click, release: the double-click is the second press
        if ev.button() == Qt.MouseButton.LeftButton:
            self.mousePressEvent(ev)
        else:
            super().mouseDoubleClickEvent(ev)

    def mouseMoveEvent(self, ev: QMouseEvent) -> None:  # noqa: N802
        if self._gesture is None:
            super().mouseMoveEvent(ev)
            return
        p = self._pointer("move", ev)
        self.photo.cursorMoved.emit(p.view, p.x, p.y)
        try:
            pan = self._gesture.send(p)
        except StopIteration:
            self._gesture = None
            return
        if pan:
            self._pan_to(ev.position())
        ev.accept()

    def mouseReleaseEvent(self, ev: QMouseEvent) -> None:  # noqa: N802
        if self._gesture is None or ev.button() != Qt.MouseButton.LeftButton:
            super().mouseReleaseEvent(ev)
            return
        gesture, self._gesture = self._gesture, None
        try:
            gesture.send(self._pointer("release", ev))
        except StopIteration:
            pass
        else:
            gesture.close()
        self.photo.update_cursor()
        ev.accept()

    def leaveEvent(self, ev) -> None:  # noqa: N802
        ctrl = self.photo.vb.controller
        if ctrl is not None and self._gesture is None:
            ctrl.leave(self.photo.name)
        super().leaveEvent(ev)

    def _pan_to(self, pos: QPointF) -> None:
        vb = self.photo.vb
        a = vb.mapSceneToView(self.mapToScene(self._pan_from.toPoint()))
        b = vb.mapSceneToView(self.mapToScene(pos.toPoint()))
        self._pan_from = pos
        vb.translateBy(x=a.x() - b.x(), y=a.y() - b.y())


class PhotoView(QWidget):
    """A titled photo view; items in full-image pixel coordinates (x right, y down)."""

    cursorMoved = Signal(str, float, float)

    def __init__(self, name: str, title: str, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.name = name
        self.title = QLabel(title)
        self.title.setObjectName("viewTitle")
        self.title.setMinimumWidth(40)
        self.title.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        self.vb = EditViewBox(name)
        self.graphics = PhotoGraphicsView(self)
        self.graphics.setCentralItem(self.vb)
        self.image = pg.ImageItem()
        self.image.setZValue(-10)
        self.vb.addItem(self.image)
        self._shape: tuple[int, int] | None = None
        self.pan_key_held: Callable[[], bool] = lambda: False
        """Whether the pan key (Space) is down; set by whoever tracks it."""
        self.header = QHBoxLayout()
        self.header.setContentsMargins(0, 0, 0, 0)
        self.header.addWidget(self.title, 1)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.setSpacing(0)
        lay.addLayout(self.header)
        lay.addWidget(self.graphics, 1)
        self.graphics.scene().sigMouseMoved.connect(self._mouse_moved)

    def set_controller(self, controller: ViewController | None) -> None:
        self.vb.controller = controller

    def set_title(self, text: str) -> None:
        self.title.setText(text)
        self.title.setToolTip(text)  # a narrow view cuts the title short

    def add(self, item: pg.GraphicsObject, z: float = 0.0) -> pg.GraphicsObject:
        item.setZValue(z)
        self.vb.addItem(item)
        return item

    def set_image(self, rgb: np.ndarray | None, full_shape: tuple[int, int] | None = None,
                  fit: bool = False) -> None:
        """Show ``rgb``; a downsampled image covers ``full_shape`` (height, width)."""
        if rgb is None:
            self.image.clear()
            self._shape = None
            return
        set_image_scaled(self.image, rgb, full_shape)
        self._shape = tuple(full_shape or rgb.shape[:2])  # type: ignore[assignment]
        if fit:
            self.fit()

    @property
    def image_shape(self) -> tuple[int, int] | None:
        return self._shape

    def fit(self) -> None:
        if self._shape is not None:
            h, w = self._shape
            self.vb.setRange(QRectF(0, 0, w, h), padding=0.01)

    def centre_on(self, x: float, y: float, min_size: float = 0.0) -> None:
        """Centre the view on ``(x, y)`` keeping the zoom (at least ``min_size`` px across)."""
        r = self.vb.targetRect()
        w, h = max(r.width(), min_size), max(r.height(), min_size)
        self.vb.setRange(QRectF(x - w / 2, y - h / 2, w, h), padding=0)

    def show_region(self, x0: float, y0: float, x1: float, y1: float) -> None:
        self.vb.setRange(QRectF(x0, y0, x1 - x0, y1 - y0), padding=0)

    def widget_pos(self, x: float, y: float) -> QPoint:
        """Where image point ``(x, y)`` is in the view's viewport (for tests and tools)."""
        scene = self.vb.mapViewToScene(QPointF(x, y))
        return self.graphics.mapFromScene(scene)

    def update_cursor(self, pressed: bool = False) -> None:
        """The pointer's shape: an open hand while Space is held, else the controller's."""
        if self.pan_key_held():
            shape = Qt.CursorShape.ClosedHandCursor if pressed else Qt.CursorShape.OpenHandCursor
        elif self.vb.controller is not None:
            shape = self.vb.controller.cursor(self.name)
        else:
            shape = Qt.CursorShape.ArrowCursor
        self.graphics.viewport().setCursor(shape)

    def _mouse_moved(self, scene_pos: QPointF) -> None:
        if not self.vb.sceneBoundingRect().contains(scene_pos):
            return
        p = self.vb.mapSceneToView(scene_pos)
        self.cursorMoved.emit(self.name, p.x(), p.y())
        if self.vb.controller is not None and not self.graphics.in_gesture:
            self.vb.controller.hover(self.name, p.x(), p.y(), self.vb.pick_tolerance())
            self.update_cursor()


def set_image_scaled(item: pg.ImageItem, image: np.ndarray,
                     full_shape: tuple[int, int] | None = None) -> None:
    """Show ``image`` on ``item`` stretched over ``full_shape`` (its own shape by default)."""
    item.setImage(np.ascontiguousarray(image), autoLevels=False)
    h, w = full_shape or image.shape[:2]
    # pixel centres sit at integer coordinates: a pixel of a k-times smaller image,
    # sampled at full pixel k*i, covers [k*i - k/2, k*i + k/2)
    kx, ky = w / image.shape[1], h / image.shape[0]
    item.setRect(QRectF(-kx / 2, -ky / 2, image.shape[1] * kx, image.shape[0] * ky))
