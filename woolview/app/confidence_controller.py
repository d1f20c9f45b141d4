"""The Confidence layer: how sure the registration is, over the before photo, and the
skirting line dashed where it is unsure.

A run's result carries its confidence map (:func:`woolview.pipeline.register` fills
it in); a re-solve or a re-fit (:func:`woolview.fitting.fit`) does not, and the map is
worked out again (:func:`woolview.refine.registration_confidence`, a few tenths of a
second on a 2464 x 1028 pair) in a worker, and only while the layer is on: one
computation per registration, after the drag has ended and the full re-solve is in
(the re-solves of a drag change the result once, at the release; edits in quick
succession are coalesced). The map shown stays until the new one is there; the dashes
go with the line they were worked out for.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QObject, QTimer, Signal

from ..fitting import RegistrationResult
from .linked_views import LinkedViews
from .model import SessionModel
from .panels import LayerPanel
from .solve import display_scale
from .style import CONFIDENCE_ALPHA
from .views.photo_view import set_image_scaled
from .workers import TaskRunner

__all__ = ["CONFIDENCE_TASK", "ConfidenceController", "ConfidenceShown", "confidence_rgba"]

CONFIDENCE_TASK = "confidence"
LAYER = "confidence"
CONFIDENCE_Z = 5.2
"""Over the removed-wool tint (5), under the skirting line (6, 7) and the damage layer."""
DEBOUNCE_MS = 250


def confidence_rgba(confidence: np.ndarray, removed: np.ndarray | None = None,
                    alpha: int = CONFIDENCE_ALPHA) -> np.ndarray:
    """The layer's RGBA picture: red (0) through yellow to green (1), as
    ``confidence.png`` (:func:`woolview.viz.confidence_colours`), see-through off the
    fleece (NaN) and on ``removed`` wool (unsure by construction: the removed-wool
    layer shows it)."""
    from ..viz import confidence_colours

    conf = np.asarray(confidence, np.float32)
    on = np.isfinite(conf)
    if removed is not None:
        on &= ~np.asarray(removed, bool)
    rgba = np.zeros((*conf.shape, 4), np.uint8)
    rgba[..., :3] = confidence_colours(conf)
    rgba[..., 3] = np.where(on, np.uint8(alpha), np.uint8(0))
    return rgba


@dataclass
class ConfidenceShown:
    """What the layer shows, and for which registration."""

    result: RegistrationResult
    confidence: np.ndarray
    """(H, W) float32, NaN off the before fleece."""
    unsure: list[np.ndarray]
    """Per skirting-line polyline of ``result``: a bool per vertex, below
    :data:`~woolview.refine.confidence.LOW_CONFIDENCE`."""
    summary: dict
    """:func:`~woolview.refine.confidence_summary` of it."""
    rgba: np.ndarray
    scale: int
    """``rgba`` is the map at 1/``scale``."""


def confidence_job(result: RegistrationResult, scale: int) -> ConfidenceShown:
    """The layer of ``result`` (runs in a worker): its map (worked out when the result
    has none), the unsure vertices of its skirting line, the picture at 1/``scale``."""
    from ..refine import (
        LOW_CONFIDENCE,
        confidence_summary,
        line_confidence,
        registration_confidence,
    )

    conf = result.confidence
    if conf is None:
        conf = registration_confidence(result)
    per_vertex = line_confidence(conf, result.skirting_line, removed=result.removed)
    summary = confidence_summary(conf, result.before_mask, result.removed, result.skirting_line)
    rgba = confidence_rgba(conf[::scale, ::scale], result.removed[::scale, ::scale])
    return ConfidenceShown(result, conf, [v < LOW_CONFIDENCE for v in per_vertex], summary,
                           rgba, scale)


class ConfidenceController(QObject):
    """Shows the session's registration confidence while its layer is on.

    Parameters
    ----------
    model : SessionModel
    views : LinkedViews
        The map goes over the before photo; the dashes on every skirting line.
    layer_panel : LayerPanel
        Its ``confidence`` toggle (and count).
    runner : TaskRunner
        Where the map is worked out (the window's workers).
    status : callable(text, msecs)
        Where a failure is told (it never stops the app).
    """

    shown = Signal(object)
    """A new :class:`ConfidenceShown` is on screen (or None: the layer is empty)."""

    def __init__(self, model: SessionModel, views: LinkedViews, layer_panel: LayerPanel,
                 runner: TaskRunner, status: Callable[[str, int], None],
                 parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.model = model
        self.views = views
        self.layer_panel = layer_panel
        self.runner = runner
        self.status = status
        self.item = views.before.add(pg.ImageItem(), z=CONFIDENCE_Z)
        self.visible = layer_panel.is_visible(LAYER)
        self.current: ConfidenceShown | None = None
        self.computations = 0
        """How many maps were started in a worker (for the tests)."""
        self._busy = False
        self.alive = True
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(DEBOUNCE_MS)
        self._timer.timeout.connect(self._start)
        model.sessionChanged.connect(self.on_session)
        model.resultChanged.connect(self.on_result)
        layer_panel.visibilityChanged.connect(self._on_visibility)
        self._apply_visibility()

    @property
    def stale(self) -> bool:
        """The registration on screen is not the one the layer shows."""
        r = self.model.result
        return r is not None and (self.current is None or self.current.result is not r)

    def _on_visibility(self, name: str, on: bool) -> None:
        if name != LAYER:
            return
        self.visible = on
        self._apply_visibility()
        if self.stale:
            self.layer_panel.set_count(LAYER, "…" if on else "")
            if on:
                self._timer.start()

    def _apply_visibility(self) -> None:
        self.item.setVisible(self.visible)
        self._draw_dashes()

    def on_session(self) -> None:
        self._timer.stop()
        self.current = None
        self.item.clear()
        self._draw_dashes()
        self.layer_panel.set_count(LAYER, "")
        self.shown.emit(None)

    def on_result(self) -> None:
        """A new registration: its map follows while the layer is on (the one shown
        stays until then); off, nothing is worked out."""
        if self.model.result is None:
            self.on_session()
            return
        self._draw_dashes()
        if self.stale:
            self.layer_panel.set_count(LAYER, "…" if self.visible else "")
            if self.visible:
                self._timer.start()

    def _start(self) -> None:
        if not self.alive or not self.visible or not self.stale:
            return
        if self._busy:  # once the one going is done
            self._timer.start()
            return
        s = self.model.session
        result = self.model.result
        assert s is not None and result is not None
        scale = display_scale(s.shape, s.config.deform.mesh_spacing)
        self._busy = True
        self.computations += 1

        def connect(task: Any) -> None:
            task.signals.finished.connect(self._done)
            task.signals.failed.connect(self._failed)
            task.signals.cancelled.connect(self._cancelled)

        self.runner.start(CONFIDENCE_TASK, lambda _p, _c: confidence_job(result, scale), connect)

    def _done(self, out: ConfidenceShown) -> None:
        self._busy = False
        if not self.alive:
            return
        if out.result is not self.model.result:  # a newer registration came meanwhile
            if self.visible and self.stale:
                self._timer.start()
            return
        self.current = out
        s = self.model.session
        assert s is not None
        set_image_scaled(self.item, out.rgba, s.shape)
        self._draw_dashes()
        frac = out.summary["skirting_line_low_fraction"]
        self.layer_panel.set_count(LAYER, f"line {100 * frac:.0f} % unsure")
        self.shown.emit(out)

    def _failed(self, message: str, _details: str) -> None:
        self._busy = False
        if self.alive:
            self.status(f"Confidence not worked out: {message}", 8000)

    def _cancelled(self) -> None:
        self._busy = False

    def _draw_dashes(self) -> None:
        c = self.current
        on = self.visible and c is not None and c.result is self.model.result
        for layer in self.views.skirting_layers:
            if on:
                layer.set_unsure(c.result.skirting_line, c.unsure)
            else:
                layer.set_unsure(None)

    def shutdown(self) -> None:
        """The window closes: late answers are dropped."""
        self.alive = False
        self._timer.stop()
