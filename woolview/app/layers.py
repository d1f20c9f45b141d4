"""The drawable layers of a photo view: correspondences by layer, markers, the
skirting line and the removed wool."""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt

from ..core.tables import LAYERS, MarkerTable, MatchTable
from .style import (
    HOVER_COLOUR,
    LAYER_COLOURS,
    LINE_COLOUR,
    MARKER_COLOURS,
    MARKER_SIZE,
    PENDING_COLOUR,
    POINT_SIZE,
    REMOVED_RGBA,
    SELECTION_COLOUR,
    UNSURE_LINE_COLOUR,
)
from .views.photo_view import PhotoView, set_image_scaled

DENSE_LAYER = 400
"""Layers with more points than this are drawn as small dots."""
DENSE_POINT_SIZE = 3
MANUAL_POINT_SIZE = 11


def _scatter(colour: tuple[int, int, int], filled: bool, size: int = POINT_SIZE,
             symbol: str = "o") -> pg.ScatterPlotItem:
    pen = pg.mkPen((0, 0, 0, 200) if filled else colour, width=1.0 if filled else 1.6)
    brush = pg.mkBrush(*colour, 230) if filled else pg.mkBrush(0, 0, 0, 0)
    return pg.ScatterPlotItem(size=size, pen=pen, brush=brush, symbol=symbol, pxMode=True)


def _ring(size: int) -> pg.ScatterPlotItem:
    """The hover ring: dashed, in :data:`~.style.HOVER_COLOUR`."""
    return pg.ScatterPlotItem(size=size, pen=pg.mkPen(HOVER_COLOUR, width=2.0, style=Qt.DashLine),
                              brush=pg.mkBrush(0, 0, 0, 0), symbol="o", pxMode=True)


def _place(item: pg.ScatterPlotItem, xy: tuple[float, float] | None) -> None:
    """Show the one-point ``item`` at ``xy`` (None hides it)."""
    if xy is None:
        item.setData(x=[], y=[])
    else:
        item.setData(x=[xy[0]], y=[xy[1]])


def polylines_xy(lines: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Polylines joined into one NaN-separated x, y pair (for ``connect="finite"``)."""
    if not lines:
        return np.zeros(0), np.zeros(0)
    parts = []
    for ln in lines:
        parts.append(np.asarray(ln, np.float64).reshape(-1, 2))
        parts.append(np.full((1, 2), np.nan))
    xy = np.concatenate(parts)
    return xy[:, 0], xy[:, 1]


class MatchLayers:
    """One end (before or after) of every correspondence, drawn by layer.

    Active matches are filled dots, inactive ones hollow rings.
    """

    def __init__(self, view: PhotoView, side: str) -> None:
        self.view, self.side = view, side
        self.visible = {name: True for name in LAYERS}
        self.items: dict[str, tuple[pg.ScatterPlotItem, pg.ScatterPlotItem]] = {}
        for k, name in enumerate(LAYERS):
            active = view.add(_scatter(LAYER_COLOURS[name], True), z=10 + k)
            inactive = view.add(_scatter(LAYER_COLOURS[name], False), z=10 + k)
            self.items[name] = (active, inactive)
        self.selection = view.add(pg.ScatterPlotItem(
            size=MANUAL_POINT_SIZE + 12, pen=pg.mkPen(SELECTION_COLOUR, width=2.6),
            brush=pg.mkBrush(0, 0, 0, 0), symbol="o", pxMode=True), z=30)
        self.pending = view.add(pg.ScatterPlotItem(
            size=18, pen=pg.mkPen(PENDING_COLOUR, width=2.5), brush=pg.mkBrush(0, 0, 0, 0),
            symbol="+", pxMode=True), z=31)
        self.hover = view.add(_ring(MANUAL_POINT_SIZE + 8), z=29)
        self._xy = np.empty((0, 2))

    def update(self, table: MatchTable) -> None:
        xy = table.before_xy if self.side == "before" else table.after_xy
        self._xy = xy
        layers = table.layers()
        for name, (active, inactive) in self.items.items():
            sel = layers == name
            on, off = sel & table.active, sel & ~table.active
            # thousands of automatic matches: small dots that leave the wool visible
            dense = int(sel.sum()) > DENSE_LAYER and name != "manual"
            colour = LAYER_COLOURS[name]
            size = DENSE_POINT_SIZE if dense else (MANUAL_POINT_SIZE if name == "manual"
                                                   else POINT_SIZE)
            active.setData(x=xy[on, 0], y=xy[on, 1], size=size,
                           pen=pg.mkPen(None) if dense else pg.mkPen((0, 0, 0, 200), width=1.0),
                           brush=pg.mkBrush(*colour, 150 if dense else 235))
            inactive.setData(x=xy[off, 0], y=xy[off, 1],
                             size=DENSE_POINT_SIZE + 2 if dense else size,
                             pen=pg.mkPen(colour, width=1.2 if dense else 1.6),
                             brush=pg.mkBrush(0, 0, 0, 0))
            active.setVisible(self.visible[name])
            inactive.setVisible(self.visible[name])

    def set_visible(self, name: str, on: bool) -> None:
        self.visible[name] = on
        for item in self.items[name]:
            item.setVisible(on)

    def set_selected(self, xy: tuple[float, float] | None) -> None:
        _place(self.selection, xy)

    def set_pending(self, xy: tuple[float, float] | None) -> None:
        _place(self.pending, xy)

    def set_hovered(self, xy: tuple[float, float] | None) -> None:
        """Ring the point a click or a drag would act on (None: no ring)."""
        _place(self.hover, xy)


class MarkerLayer:
    """The markers of one side: rings in their colour class; unpaired ones as crosses."""

    def __init__(self, view: PhotoView, side: str) -> None:
        self.view, self.side = view, side
        self.item = view.add(pg.ScatterPlotItem(pxMode=True), z=20)
        self.selection = view.add(pg.ScatterPlotItem(
            size=MARKER_SIZE + 10, pen=pg.mkPen(SELECTION_COLOUR, width=2.0, style=Qt.DashLine),
            brush=pg.mkBrush(0, 0, 0, 0), symbol="s", pxMode=True), z=30)
        self.hover = view.add(_ring(MARKER_SIZE + 8), z=29)

    def update(self, markers: MarkerTable | None) -> None:
        if markers is None or markers.count(self.side) == 0:
            self.item.setData(x=[], y=[])
            return
        if self.side == "before":
            xy, colours = markers.before_xy, markers.before_colour
            paired = markers.pair >= 0
        else:
            xy, colours = markers.after_xy, markers.after_colour
            paired = np.zeros(len(xy), bool)
            paired[markers.pair[markers.pair >= 0]] = True
        pens = [pg.mkPen(MARKER_COLOURS.get(str(c), MARKER_COLOURS[""]), width=2.4)
                for c in colours]
        symbols = ["o" if p else "x" for p in paired]
        self.item.setData(x=xy[:, 0], y=xy[:, 1], pen=pens, symbol=symbols,
                          brush=[pg.mkBrush(0, 0, 0, 0)] * len(xy), size=MARKER_SIZE)

    def set_visible(self, on: bool) -> None:
        self.item.setVisible(on)
        self.selection.setVisible(on)
        self.hover.setVisible(on)

    def set_selected(self, xy: tuple[float, float] | None) -> None:
        _place(self.selection, xy)

    def set_hovered(self, xy: tuple[float, float] | None) -> None:
        _place(self.hover, xy)


class TintBuffer:
    """The RGBA picture of the removed wool, shared by every view that shows it.

    The colour channels are filled once; an update only writes the alpha channel.
    """

    def __init__(self) -> None:
        self.rgba: np.ndarray | None = None

    def update(self, removed: np.ndarray) -> np.ndarray:
        h, w = removed.shape
        if self.rgba is None or self.rgba.shape[:2] != (h, w):
            self.rgba = np.empty((h, w, 4), np.uint8)
            self.rgba[...] = REMOVED_RGBA
        np.multiply(removed, np.uint8(REMOVED_RGBA[3]), out=self.rgba[..., 3], casting="unsafe")
        return self.rgba


class SkirtingLayer:
    """The removed wool (tinted) and the skirting line over a before-frame view; the
    line's unsure stretches dashed (:meth:`set_unsure`)."""

    def __init__(self, view: PhotoView, z: float = 5.0) -> None:
        self.tint = view.add(pg.ImageItem(), z=z)
        self.outline = view.add(pg.PlotCurveItem(pen=pg.mkPen((0, 0, 0, 220), width=4.5),
                                                 connect="finite"), z=z + 1)
        self.line = view.add(pg.PlotCurveItem(pen=pg.mkPen(LINE_COLOUR, width=2.2),
                                              connect="finite"), z=z + 2)
        self.unsure = view.add(pg.PlotCurveItem(
            pen=pg.mkPen(UNSURE_LINE_COLOUR, width=2.6, style=Qt.PenStyle.DashLine),
            connect="finite"), z=z + 2)
        self._lines: list[np.ndarray] = []
        self._flagged: tuple[list[np.ndarray], list[np.ndarray]] | None = None

    def update(self, tint: np.ndarray | None, lines: list[np.ndarray],
               full_shape: tuple[int, int]) -> None:
        """``tint``: the RGBA removed-wool picture (see :class:`TintBuffer`), or None."""
        if tint is None:
            self.tint.clear()
        else:
            set_image_scaled(self.tint, tint, full_shape)
        self._lines = list(lines)
        x, y = polylines_xy(self._lines)
        self.outline.setData(x=x, y=y)
        self._draw_line()

    def set_unsure(self, lines: list[np.ndarray] | None,
                   unsure: list[np.ndarray] | None = None) -> None:
        """Dash the stretches of ``lines`` where ``unsure`` (a bool per vertex of each
        line) holds, while the line shown is that one (the same arrays: a re-solve's new
        line is drawn whole until it gets flags of its own); None: no dashes."""
        self._flagged = None if lines is None or unsure is None else (list(lines), list(unsure))
        self._draw_line()

    def _draw_line(self) -> None:
        lines, flags = self._lines, self._flagged
        if flags is None or len(flags[0]) != len(lines) or any(
                a is not b for a, b in zip(flags[0], lines)):
            x, y = polylines_xy(lines)
            self.line.setData(x=x, y=y)
            self.unsure.setData(x=[], y=[])
            return
        sure, unsure = unsure_stretches(lines, flags[1])
        self.line.setData(*polylines_xy(sure))
        self.unsure.setData(*polylines_xy(unsure))

    def set_line_visible(self, on: bool) -> None:
        self.outline.setVisible(on)
        self.line.setVisible(on)
        self.unsure.setVisible(on)

    def set_tint_visible(self, on: bool) -> None:
        self.tint.setVisible(on)


def unsure_stretches(lines: list[np.ndarray], unsure: list[np.ndarray]
                     ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The polylines cut into their sure and unsure stretches (a stretch keeps the
    vertex where the next one starts, so the line stays joined)."""
    sure_parts, unsure_parts = [], []
    for line, flags in zip(lines, unsure):
        line = np.asarray(line, np.float64).reshape(-1, 2)
        flags = np.asarray(flags, bool)
        if len(line) < 2 or len(flags) != len(line):
            sure_parts.append(line)
            continue
        cuts = np.flatnonzero(np.diff(flags.astype(np.int8))) + 1
        bounds = [0, *cuts.tolist(), len(line)]
        for a, b in zip(bounds[:-1], bounds[1:]):
            part = line[a:min(b + 1, len(line))]
            if len(part) >= 2:
                (unsure_parts if flags[a] else sure_parts).append(part)
    return sure_parts, unsure_parts
