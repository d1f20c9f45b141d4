"""The linked views (before and after side by side, the overlay large below
with the marker errors beside it), their drawable layers, and what the user
changes about them: linking, overlay mode and blend, layer visibility, centring
on a correspondence or a marker."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from PySide6.QtCore import QObject, Qt, Signal
from PySide6.QtWidgets import QSplitter

from .layers import MarkerLayer, MatchLayers, SkirtingLayer, TintBuffer
from .model import Selection, SessionModel
from .panels import LayerPanel, OverlayPanel
from .project_fields import OVERLAY_MODES, clean_ui
from .views.error_view import ErrorView
from .views.link import RegionLink
from .views.overlay_view import OverlayView
from .views.pan_key import PanKey
from .views.photo_view import PhotoView, ViewController

__all__ = ["OVERLAY_MODES", "LinkedViews"]

OVERLAY_SHARE = 0.64
"""The overlay's share of the lower row's width (the marker errors get the rest)."""
LOWER_SHARE = 0.56
"""The lower row's (overlay's) share of the height."""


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
        # the overlay is in the before frame: it always follows the before view
        self.link = RegionLink([self.before.vb, self.after.vb, self.overlay.vb])
        self.linked = True
        self.grid = self._build_grid()
        self.pan_key = PanKey([v.graphics for v in self.photo_views], self._pan_key_changed,
                              parent=self)
        for v in self.photo_views:
            v.pan_key_held = lambda: self.pan_key.held

        self.overlay.header.addWidget(overlay_panel)
        layer_panel.visibilityChanged.connect(self.set_layer_visible)
        overlay_panel.modeChanged.connect(self.set_overlay_mode)
        overlay_panel.blendChanged.connect(self.overlay.set_blend)
        overlay_panel.warpedToggled.connect(self.overlay.set_show_warped)

    @property
    def photo_views(self) -> tuple[PhotoView, PhotoView, PhotoView]:
        """The views that pan and zoom together (the marker errors fit on their own)."""
        return (self.before, self.after, self.overlay)

    def _pan_key_changed(self) -> None:
        for v in self.photo_views:
            v.update_cursor()

    def _build_grid(self) -> QSplitter:
        top = QSplitter(Qt.Orientation.Horizontal)
        top.addWidget(self.before)
        top.addWidget(self.after)
        top.setChildrenCollapsible(False)
        bottom = QSplitter(Qt.Orientation.Horizontal)
        bottom.addWidget(self.overlay)
        bottom.addWidget(self.errors)
        bottom.setCollapsible(0, False)  # the marker errors may be folded away, not the overlay
        bottom.setStretchFactor(0, 2)
        bottom.setStretchFactor(1, 1)
        self._rows = (top, bottom)
        grid = QSplitter(Qt.Orientation.Vertical)
        grid.addWidget(top)
        grid.addWidget(bottom)
        grid.setChildrenCollapsible(False)
        grid.setStretchFactor(0, 4)
        grid.setStretchFactor(1, 5)
        return grid

    def even_grid(self) -> None:
        """Before and after halves of the upper row; the overlay the larger part of the lower."""
        top, bottom = self._rows
        half = max(1, top.width() // 2)
        top.setSizes([half, half])
        w = bottom.width()
        bottom.setSizes([round(w * OVERLAY_SHARE), w - round(w * OVERLAY_SHARE)])
        h = self.grid.height()
        self.grid.setSizes([h - round(h * LOWER_SHARE), round(h * LOWER_SHARE)])
        self.fit()

    # --- navigation

    def set_linked(self, on: bool) -> None:
        """Pan and zoom the after photo with the before photo and the overlay (or apart)."""
        self.linked = on
        self.link.set_member(self.after.vb, on, follow=self.before.vb)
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
            r = self.before.vb.targetRect()
            w, h = r.width(), r.height()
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

    def apply_ui_state(self, ui: Any) -> list[str]:
        """The inverse of :meth:`ui_state`; unknown, missing or damaged entries are
        left alone (:func:`~.project_fields.clean_ui`). Returns what was damaged."""
        clean, problems = clean_ui(ui)
        for k, on in clean.get("layers", {}).items():
            if k in self.layer_panel.boxes:
                self.layer_panel.boxes[k].setChecked(on)
        if "overlay_mode" in clean:
            self.set_overlay_mode(clean["overlay_mode"])
        if "blend" in clean:
            self.overlay_panel.slider.setValue(round(100 * clean["blend"]))
        return problems
