"""The grippers drawn on a photo view: each a disc where it holds the wool, a number,
and an arrow from its centre to where the pull takes it (like a vector layer)."""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt

from .pull_fields import GripperSpec
from .style import HOVER_COLOUR, SELECTION_COLOUR
from .views.photo_view import PhotoView

__all__ = ["GRIPPER_COLOUR", "INFERRED_COLOUR", "GripperLayer", "arrow_angle"]

GRIPPER_COLOUR = (255, 120, 40)
INFERRED_COLOUR = (120, 200, 255)
TIP_SIZE = 9
"""Screen px of the handle at an arrow's tip (drag it to change the pull)."""


def arrow_angle(dx: float, dy: float) -> float:
    """The ``pg.ArrowItem`` angle (0 points left, degrees clockwise on screen) of an
    arrow along ``(dx, dy)`` in image axes (y down, as the views show them)."""
    return float(np.degrees(np.arctan2(dy, dx)) + 180.0)


class GripperLayer:
    """Grippers over ``view``: the user's (orange, solid) or an inferred pull (blue, dashed)."""

    def __init__(self, view: PhotoView, z: float = 24.0) -> None:
        self.view = view
        self.z = z
        self.discs = view.add(pg.ScatterPlotItem(pxMode=False, symbol="o"), z=z)
        self.shafts = view.add(pg.PlotCurveItem(connect="finite"), z=z + 1)
        self.centres = view.add(pg.ScatterPlotItem(pxMode=True, symbol="+", size=11), z=z + 2)
        self.tips = view.add(pg.ScatterPlotItem(pxMode=True, symbol="o", size=TIP_SIZE), z=z + 3)
        self.selection = view.add(pg.ScatterPlotItem(
            pxMode=False, symbol="o", pen=pg.mkPen(SELECTION_COLOUR, width=2.6),
            brush=pg.mkBrush(0, 0, 0, 0)), z=z + 4)
        self.hover = view.add(pg.ScatterPlotItem(
            pxMode=False, symbol="o", pen=pg.mkPen(HOVER_COLOUR, width=2.0, style=Qt.DashLine),
            brush=pg.mkBrush(0, 0, 0, 0)), z=z + 4)
        self.heads: list[pg.ArrowItem] = []
        self.labels: list[pg.TextItem] = []
        self.specs: list[GripperSpec] = []
        self.visible = True

    def update(self, specs: list[GripperSpec], *, inferred: bool = False) -> None:
        self.specs = list(specs)
        colour = INFERRED_COLOUR if inferred else GRIPPER_COLOUR
        style = Qt.DashLine if inferred else Qt.SolidLine
        xy = np.array([(g.x, g.y) for g in specs], float).reshape(-1, 2)
        size = np.array([2 * g.radius for g in specs], float)
        self.discs.setData(x=xy[:, 0], y=xy[:, 1], size=size,
                           pen=pg.mkPen(colour, width=2.2, style=style),
                           brush=pg.mkBrush(*colour, 45))
        self.centres.setData(x=xy[:, 0], y=xy[:, 1], pen=pg.mkPen(colour, width=1.6),
                             brush=pg.mkBrush(0, 0, 0, 0))
        aimed = [g for g in specs if g.aimed]
        parts = []
        for g in aimed:
            parts += [(g.x, g.y), g.end, (np.nan, np.nan)]
        line = np.array(parts, float).reshape(-1, 2)
        self.shafts.setData(x=line[:, 0], y=line[:, 1],
                            pen=pg.mkPen(colour, width=3.0, style=style))
        tips = np.array([g.end for g in aimed], float).reshape(-1, 2)
        self.tips.setData(x=tips[:, 0], y=tips[:, 1], pen=pg.mkPen((20, 20, 20), width=1.2),
                          brush=pg.mkBrush(*colour, 255))
        for item in (*self.heads, *self.labels):
            self.view.vb.removeItem(item)
        self.heads = []
        for g in aimed:
            head = pg.ArrowItem(angle=arrow_angle(g.dx, g.dy), headLen=16, tipAngle=34,
                                tailLen=None, pen=pg.mkPen((20, 20, 20), width=1.0),
                                brush=pg.mkBrush(*colour, 255), pxMode=True)
            head.setPos(*g.end)
            self.view.add(head, z=self.z + 3)
            self.heads.append(head)
        self.labels = []
        for k, g in enumerate(specs, 1):
            label = pg.TextItem(str(k), color=(255, 255, 255), anchor=(0.5, 1.0),
                                fill=pg.mkBrush(*colour, 200))
            label.setPos(g.x, g.y - g.radius)
            self.view.add(label, z=self.z + 2)
            self.labels.append(label)
        self.set_visible(self.visible)

    def set_selected(self, spec: GripperSpec | None) -> None:
        self._ring(self.selection, spec, 6.0)

    def set_hovered(self, spec: GripperSpec | None) -> None:
        self._ring(self.hover, spec, 3.0)

    @staticmethod
    def _ring(item: pg.ScatterPlotItem, spec: GripperSpec | None, pad: float) -> None:
        if spec is None:
            item.setData(x=[], y=[])
        else:
            item.setData(x=[spec.x], y=[spec.y], size=[2 * spec.radius + 2 * pad])

    def set_visible(self, on: bool) -> None:
        self.visible = on
        for item in (self.discs, self.shafts, self.centres, self.tips, self.selection,
                     self.hover, *self.heads, *self.labels):
            item.setVisible(on)
