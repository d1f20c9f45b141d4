"""Marker error view: markers on the before photo coloured by registration error,
with a histogram and the summary figures."""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QHBoxLayout, QLabel, QSplitter, QVBoxLayout, QWidget

from ...eval.markers_error import MOVED_PX, MarkerErrors
from ...eval.metrics import error_stats
from .photo_view import PhotoView

COLORMAP = pg.colormap.get("turbo")
ERROR_CAP_PX = 20.0
"""Errors at or above this get the last colour of the map."""


def error_colours(err: np.ndarray, cap: float = ERROR_CAP_PX) -> np.ndarray:
    """RGBA uint8 per error (NaN: grey)."""
    e = np.clip(np.nan_to_num(err, nan=0.0) / cap, 0.0, 1.0)
    rgba = COLORMAP.map(e, mode="byte")
    rgba[~np.isfinite(err)] = (150, 150, 150, 255)
    return rgba


def _fmt(v: float, unit: str = " px") -> str:
    return "–" if not np.isfinite(v) else f"{v:.1f}{unit}"


class ErrorView(QWidget):
    """Registration error at the marker ground truth."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.photo = PhotoView("errors", "Marker error (before photo; colour = error)")
        self.points = self.photo.add(pg.ScatterPlotItem(pxMode=True, size=15), z=20)
        self.removed_points = self.photo.add(pg.ScatterPlotItem(
            pxMode=True, size=13, symbol="x", pen=pg.mkPen((255, 255, 255), width=2),
            brush=pg.mkBrush(0, 0, 0, 0)), z=21)
        self.hist = pg.PlotWidget(background=(22, 23, 26))
        self.hist.setLabel("bottom", "error", units="px")
        self.hist.setLabel("left", "markers")
        self.hist.setMouseEnabled(x=False, y=False)
        self.hist.hideButtons()
        self.bars: pg.BarGraphItem | None = None
        self.stats = QLabel("No marker ground truth for this pair.")
        self.stats.setWordWrap(True)
        self.stats.setTextFormat(Qt.RichText)
        self.stats.setAlignment(Qt.AlignTop | Qt.AlignLeft)
        self.hist.setMinimumWidth(110)
        self.stats.setMinimumWidth(140)
        self.stats.setStyleSheet("font-size: 11px")
        self.hist.setMinimumHeight(90)
        below = QWidget()
        bl = QHBoxLayout(below)
        bl.setContentsMargins(4, 2, 4, 2)
        bl.addWidget(self.hist, 1)
        bl.addWidget(self.stats, 1)
        split = QSplitter(Qt.Vertical)
        split.addWidget(self.photo)
        split.addWidget(below)
        split.setStretchFactor(0, 3)
        split.setStretchFactor(1, 2)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(split)
        self.errors: MarkerErrors | None = None

    def set_photo(self, before: np.ndarray) -> None:
        self.photo.set_image((before * 0.7).astype(np.uint8), fit=True)

    def update_errors(self, errors: MarkerErrors | None,
                      removed_xy: np.ndarray | None = None,
                      found: tuple[int, int, int] | None = None) -> None:
        """Show ``errors``; ``removed_xy`` are the markers on removed wool (drawn as crosses);
        ``found`` (before, after, paired) counts the markers known before there are errors."""
        self.errors = errors
        if self.bars is not None:
            self.hist.removeItem(self.bars)
            self.bars = None
        self.photo.fit()
        if errors is None:
            self.points.setData(x=[], y=[])
            self.removed_points.setData(x=[], y=[])
            if found is not None and found[0] + found[1] > 0:
                nb, na, paired = found
                self.stats.setText(
                    f"<b>{nb}</b> markers found on the before photo, <b>{na}</b> on the after "
                    f"photo, {paired} of them paired.<br>Run the registration (Ctrl+R) to see "
                    "how far its map puts each marker from where it really went.")
            else:
                self.stats.setText("No marker ground truth for this pair: marker photos "
                                   "(<i>*_markers.png</i>) beside the pair give one.")
            return
        err = errors.error
        rgba = error_colours(err)
        self.points.setData(
            x=errors.before_xy[:, 0], y=errors.before_xy[:, 1],
            brush=[pg.mkBrush(*c) for c in rgba], pen=pg.mkPen((0, 0, 0), width=1.2),
            data=np.arange(len(err)),
        )
        if removed_xy is not None and len(removed_xy):
            self.removed_points.setData(x=removed_xy[:, 0], y=removed_xy[:, 1])
        else:
            self.removed_points.setData(x=[], y=[])
        finite = err[np.isfinite(err)]
        top = max(ERROR_CAP_PX, float(np.ceil(finite.max())) if len(finite) else 1.0)
        edges = np.linspace(0, top, 21)
        counts, _ = np.histogram(np.clip(finite, 0, top), bins=edges)
        centres = 0.5 * (edges[:-1] + edges[1:])
        self.bars = pg.BarGraphItem(x=centres, height=counts, width=(edges[1] - edges[0]) * 0.92,
                                    brushes=[pg.mkBrush(*c) for c in error_colours(centres)],
                                    pen=pg.mkPen(None))
        self.hist.addItem(self.bars)
        s = error_stats(err)
        moved = errors.moved
        sm = error_stats(err[moved]) if moved.any() else {"mean": np.nan, "median": np.nan,
                                                          "p90": np.nan, "n": 0}
        p, r = errors.removed_precision_recall()
        self.stats.setText(
            f"<b>{len(err)}</b> markers seen in both photos, "
            f"<b>{int(errors.removed_truth.sum())}</b> on removed wool.<br>"
            f"Error all: mean <b>{_fmt(s['mean'])}</b>, median {_fmt(s['median'])}, "
            f"p90 {_fmt(s['p90'])}<br>"
            f"Moved &gt; {MOVED_PX:.0f} px ({int(moved.sum())}): mean {_fmt(sm['mean'])}, "
            f"median {_fmt(sm['median'])}, p90 {_fmt(sm['p90'])}<br>"
            f"Removed markers in the removed wool: precision {_fmt(100 * p, ' %')}, "
            f"recall {_fmt(100 * r, ' %')}<br>"
            f"<span style='color:#9aa0a8'>colour scale 0 – {ERROR_CAP_PX:.0f} px (turbo)</span>"
        )
