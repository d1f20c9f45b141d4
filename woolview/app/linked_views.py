"""The 2 x 2 grid of linked views (before, after, overlay, marker errors), their
drawable layers, and what the user changes about them: linking, overlay mode
and blend, layer visibility, centring on a correspondence or a marker."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from PySide6.QtCore import QObject, Qt, Signal
from PySide6.QtWidgets import QSplitter

from .layers import MarkerLayer, MatchLayers, SkirtingLayer, TintBuffer
from .model import Selection, SessionModel
from .panels import LayerPanel, OverlayPanel
from .views.error_view import ErrorView
from .views.overlay_view import OverlayView
from .views.photo_view import PhotoView, ViewController

__all__ = ["OVERLAY_MODES", "LinkedViews"]

OVERLAY_MODES = ("blend", "checker", "flicker")


class LinkedViews(QObject):
    """The photo views and their layers, as one widget (:attr:`grid`).

    Parameters
    ----------
    model : SessionModel
        Read for the positions to centre on; selections are made through it.
    controller : ViewController
        What clicks and drags on the before and after photos do (the edit tools).
    layer_panel, overlay_panel : LayerPanel, OverlayPanel
        The controls these views follow (and keep in step).
    status : callable(text, msecs)
        Where passing messages go.
    """

    linkedChanged = Signal(bool)
    cursorMoved = Signal(str, float, float)
    """The view name and the image pixel under the mouse."""

    def __init__(self, model: SessionModel, controller: ViewController,
                 layer_panel: LayerPanel, overlay_panel: OverlayPanel,
                 status: Callable[[str, int], None]) -> None:
        super().__init__()
        self.model = model
        self.layer_panel = layer_panel
        self.overlay_panel = overlay_panel
        self.status = status
        self.before = PhotoView("before", "Before")
        self.after = PhotoView("after", "After")
        self.overlay = OverlayView()
        self.errors = ErrorView()
        for v in (self.before, self.after):
            v.set_controller(controller)
        for v in (self.before, self.after, self.overlay):
            v.cursorMoved.connect(self.cursorMoved)
        self.match_layers = {"before": MatchLayers(self.before, "before"),
                             "after": MatchLayers(self.after, "after")}
        self.marker_layers = {"before": MarkerLayer(self.before, "before"),
                              "after": MarkerLayer(self.after, "after")}
        self.skirting_layers = [SkirtingLayer(self.before), SkirtingLayer(self.overlay)]
        self.tint = TintBuffer()
        for name in self.match_layers["before"].visible:
            self.set_layer_visible(name, layer_panel.is_visible(name))
        self.linked = False
        self.set_linked(True)
        # the overlay has the before view's shape (the splitters keep it so): link it too
        self.overlay.vb.setXLink(self.before.vb)
        self.overlay.vb.setYLink(self.before.vb)
        self.grid = self._build_grid()

        layer_panel.visibilityChanged.connect(self.set_layer_visible)
        overlay_panel.modeChanged.connect(self.set_overlay_mode)
        overlay_panel.blendChanged.connect(self.overlay.set_blend)
        overlay_panel.warpedToggled.connect(self.overlay.set_show_warped)

    def _build_grid(self) -> QSplitter:
        # same-shaped, linked views: before | after over overlay | errors
        top = QSplitter(Qt.Orientation.Horizontal)
        top.addWidget(self.before)
        top.addWidget(self.after)
        bottom = QSplitter(Qt.Orientation.Horizontal)
        bottom.addWidget(self.overlay)
        bottom.addWidget(self.errors)
        for sp in (top, bottom):
            sp.setChildrenCollapsible(False)
        top.splitterMoved.connect(lambda *_: bottom.setSizes(top.sizes()))
        bottom.splitterMoved.connect(lambda *_: top.setSizes(bottom.sizes()))
        self._rows = (top, bottom)
        grid = QSplitter(Qt.Orientation.Vertical)
        grid.addWidget(top)
        grid.addWidget(bottom)
        grid.setStretchFactor(0, 1)
        grid.setStretchFactor(1, 1)
        return grid

    def even_grid(self) -> None:
        """Equal quadrants, so the linked views keep one shape."""
        top, bottom = self._rows
        half = max(1, top.width() // 2)
        top.setSizes([half, half])
        bottom.setSizes([half, half])
        h = max(1, self.grid.height() // 2)
        self.grid.setSizes([h, h])
        self.fit()

    # --- navigation

    def set_linked(self, on: bool) -> None:
        """Pan and zoom the before and after photos together (or apart)."""
        self.linked = on
        self.after.vb.setXLink(self.before.vb if on else None)
        self.after.vb.setYLink(self.before.vb if on else None)
        self.linkedChanged.emit(on)

    def fit(self) -> None:
        self.before.fit()
        if not self.linked:
            self.after.fit()

    def centre_on_match(self, i: int) -> None:
        """Show both ends of correspondence ``i``."""
        t = self.model.matches
        if not 0 <= i < len(t):
            return
        b, a = t.before_xy[i], t.after_xy[i]
        if self.linked:
            (x0, x1), (y0, y1) = self.before.vb.viewRange()
            w, h = x1 - x0, y1 - y0
            need_w, need_h = abs(a[0] - b[0]) * 1.6 + 40, abs(a[1] - b[1]) * 1.6 + 40
            if need_w > w or need_h > h:
                f = max(need_w / w, need_h / h)
                w, h = w * f, h * f
            c = (b + a) / 2
            self.before.show_region(c[0] - w / 2, c[1] - h / 2, c[0] + w / 2, c[1] + h / 2)
        else:
            self.before.centre_on(*b)
            self.after.centre_on(*a)

    def match_row_activated(self, row: int) -> None:
        self.model.select(Selection("match", row, "before"))
        self.centre_on_match(row)

    def marker_row_activated(self, side: str, i: int) -> None:
        self.model.select(Selection("marker", i, side))
        m = self.model.markers
        if m is not None:
            (self.before if side == "before" else self.after).centre_on(*m.position(side, i))

    # --- overlay

    def set_overlay_mode(self, mode: str) -> None:
        self.overlay.set_mode(mode)
        self.overlay_panel.set_mode(mode)

    def toggle_warped(self) -> None:
        """Show the raw after photo in the overlay instead of the warped one, or back."""
        self.overlay.toggle_warped()
        box = self.overlay_panel.warped
        box.blockSignals(True)
        box.setChecked(self.overlay.show_warped)
        box.blockSignals(False)
        self.status("Overlay: warped after photo" if self.overlay.show_warped
                    else "Overlay: raw after photo (not registered)", 4000)

    def nudge_blend(self, delta: float) -> None:
        s = self.overlay_panel.slider
        s.setValue(s.value() + round(100 * delta))

    # --- layers

    def set_layer_visible(self, name: str, on: bool) -> None:
        if name in self.match_layers["before"].visible:
            for layers in self.match_layers.values():
                layers.set_visible(name, on)
        elif name == "markers":
            for layer in self.marker_layers.values():
                layer.set_visible(on)
        elif name == "line":
            for layer in self.skirting_layers:
                layer.set_line_visible(on)
        elif name == "removed":
            for layer in self.skirting_layers:
                layer.set_tint_visible(on)

    # --- what a project keeps of the display

    def ui_state(self) -> dict[str, Any]:
        """Layer toggles, overlay mode and blend (saved in the project's ``ui``)."""
        return {
            "layers": {k: b.isChecked() for k, b in self.layer_panel.boxes.items()},
            "overlay_mode": self.overlay.mode,
            "blend": self.overlay.blend,
        }

    def apply_ui_state(self, ui: dict[str, Any]) -> None:
        """The inverse of :meth:`ui_state`; unknown or missing entries are left alone."""
        for k, on in (ui.get("layers") or {}).items():
            if k in self.layer_panel.boxes:
                self.layer_panel.boxes[k].setChecked(bool(on))
        if ui.get("overlay_mode") in OVERLAY_MODES:
            self.set_overlay_mode(ui["overlay_mode"])
        blend = ui.get("blend")
        if isinstance(blend, (int, float)) and not isinstance(blend, bool):
            self.overlay_panel.slider.setValue(round(100 * float(blend)))
