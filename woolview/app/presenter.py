"""Model -> views: what the window shows after each change of the session.

:class:`SessionPresenter` listens to the :class:`~.model.SessionModel` signals
and redraws the photos, layers, counts, marker errors, overlay and skirting
line, the window title and the re-solve status. It never changes the session.
"""

from __future__ import annotations

import time

import numpy as np
from PySide6.QtCore import QObject, Signal
from PySide6.QtGui import QCursor
from PySide6.QtWidgets import QLabel, QToolTip, QWidget

from .linked_views import LinkedViews
from .model import Selection, SessionModel
from .panels import LayerPanel
from .prompts import Prompts
from .solve import SolveOutput, display_scale
from .status_line import StatusLine
from .tools import EditTools
from .views.tables import MarkerTableView

__all__ = ["SessionPresenter"]

REPEAT_ERROR_SECONDS = 15.0
"""The same re-solve error within this many seconds goes to the status bar, not a box."""


class SessionPresenter(QObject):
    """Keeps the views in step with ``model``.

    Parameters
    ----------
    model : SessionModel
    views : LinkedViews
    layer_panel : LayerPanel
        Shows the count of every layer.
    match_count, marker_count : QLabel
        Count the correspondences and the markers (above their tables).
    marker_table : MarkerTableView
        Re-read when a new result changes the marker errors.
    tools : EditTools
        Describes the selection; back to navigation for a new session.
    status : StatusLine
    prompts : Prompts
        For a re-solve that fails.
    window : QWidget
        Whose title names the session and shows unsaved changes.
    """

    displayUpdated = Signal(object)
    """The overlay and skirting line on screen now show this :class:`SolveOutput`."""

    def __init__(self, model: SessionModel, views: LinkedViews, layer_panel: LayerPanel,
                 match_count: QLabel, marker_count: QLabel,
                 marker_table: MarkerTableView, tools: EditTools, status: StatusLine,
                 prompts: Prompts, window: QWidget) -> None:
        super().__init__()
        self.model = model
        self.views = views
        self.layer_panel = layer_panel
        self.match_count = match_count
        self.marker_count = marker_count
        self.marker_table = marker_table
        self.tools = tools
        self.status = status
        self.prompts = prompts
        self.window = window
        self._last_solve_error = ("", 0.0)
        m = model
        m.sessionChanged.connect(self.on_session)
        m.matchesChanged.connect(self.on_matches)
        m.matchMoved.connect(self.on_match_moved)
        m.markersChanged.connect(self.on_markers)
        m.resultChanged.connect(self.on_result)
        m.overlayChanged.connect(self.on_overlay)
        m.selectionChanged.connect(self.on_selection)
        m.dirtyChanged.connect(window.setWindowModified)
        m.solveFailed.connect(self.on_solve_failed)
        m.solveStarted.connect(self.on_solve_started)
        tools.pendingChanged.connect(lambda xy: views.match_layers["before"].set_pending(xy))
        tools.message.connect(lambda text: status.message(text, 6000))
        tools.hoverText.connect(self.on_hover)
        tools.hoverChanged.connect(self.on_hovered)
        views.cursorMoved.connect(
            lambda view, x, y: status.cursor.setText(f"{view}  x {x:.0f}  y {y:.0f}"))

    def on_hover(self, text: str) -> None:
        if text:
            self.status.message(text, 5000)
            QToolTip.showText(QCursor.pos(), text)

    def update_title(self) -> None:
        s = self.model.session
        self.window.setWindowTitle("woolview" if s is None else f"{s.name}[*] — woolview")
        self.window.setWindowModified(self.model.dirty)

    def on_session(self) -> None:
        s = self.model.session
        v = self.views
        self.update_title()
        self.status.clear_results()
        if s is None:
            for view in (v.before, v.after):
                view.set_image(None)
            return
        self.tools.set_mode("navigate")
        v.before.set_image(s.pair.before, fit=True)
        v.after.set_image(s.pair.after, fit=True)
        v.overlay.set_photos(s.pair.before, s.pair.after,
                             display_scale(s.shape, s.config.deform.mesh_spacing))
        v.errors.set_photo(s.pair.before)
        h, w = s.shape
        before_name = s.pair.before_path.name if s.pair.before_path else ""
        after_name = s.pair.after_path.name if s.pair.after_path else ""
        v.before.set_title(f"Before — {before_name}  ({w}×{h})")
        v.after.set_title(f"After — {after_name}")
        for layer in v.skirting_layers:
            layer.update(None, [], s.shape)
        v.overlay.set_warped(None)
        v.fit()

    def on_matches(self) -> None:
        for layers in self.views.match_layers.values():
            layers.update(self.model.matches)
        self.on_selection()
        self.on_hovered(self.tools.hovered)
        self.update_counts()

    def on_match_moved(self, i: int) -> None:
        # while dragging only the selection ring follows; layers redraw on release
        t = self.model.matches
        for side, layers in self.views.match_layers.items():
            layers.set_selected(t.position(i, side))

    def on_markers(self) -> None:
        for layer in self.views.marker_layers.values():
            layer.update(self.model.markers)
        self.on_selection()
        self.on_hovered(self.tools.hovered)
        self.update_counts()
        self.update_errors()

    def update_counts(self) -> None:
        t = self.model.matches
        counts = t.layer_counts()
        layers = t.layers()
        text = {}
        for name, n in counts.items():
            off = int(((layers == name) & ~t.active).sum())
            text[name] = f"{n}" + (f" ({off} off)" if off and name != "putative" else "")
        m = self.model.markers
        if m is not None:
            text["markers"] = f"{m.count('before')} / {m.count('after')}"
        r = self.model.result
        if r is not None:
            text["line"] = f"{len(r.skirting_line)} segments"
            frac = r.removed.sum() / max(int(r.before_mask.sum()), 1)
            text["removed"] = f"{100 * frac:.1f} %"
        self.layer_panel.set_counts(text)
        self.match_count.setText(f"{len(t)} correspondences, {len(t.handle_index())} active")
        if m is not None:
            paired = int((m.pair >= 0).sum())
            self.marker_count.setText(f"{m.count('before')} before, {m.count('after')} after, "
                                      f"{paired} paired")
        else:
            self.marker_count.setText("No markers")

    def _match_xy(self, sel: Selection, side: str) -> tuple[float, float] | None:
        t = self.model.matches
        if sel.kind == "match" and 0 <= sel.index < len(t):
            return t.position(sel.index, side)
        return None

    def _marker_xy(self, sel: Selection, side: str) -> tuple[float, float] | None:
        """Where the marker of ``sel``, or its partner, is on ``side`` (None: nowhere)."""
        m = self.model.markers
        if sel.kind != "marker" or m is None or sel.index < 0:
            return None
        if sel.side == side:
            return m.position(side, sel.index) if sel.index < m.count(side) else None
        if sel.side == "before" and sel.index < len(m.pair) and m.pair[sel.index] >= 0:
            return m.position("after", int(m.pair[sel.index]))
        if sel.side == "after" and sel.index < m.count("after"):
            i = m.partner_of_after(sel.index)
            return m.position("before", i) if i >= 0 else None
        return None

    def on_selection(self) -> None:
        sel = self.model.selection
        for side, layers in self.views.match_layers.items():
            layers.set_selected(self._match_xy(sel, side))
        for side, layer in self.views.marker_layers.items():
            layer.set_selected(self._marker_xy(sel, side))
        text = self.tools.describe(sel)
        if text:
            self.status.message(text, 8000)

    def on_hovered(self, sel: Selection) -> None:
        """Ring the point under the pointer, and its other end, on both photos."""
        for side, layers in self.views.match_layers.items():
            layers.set_hovered(self._match_xy(sel, side))
        for side, layer in self.views.marker_layers.items():
            layer.set_hovered(self._marker_xy(sel, side))

    def on_result(self) -> None:
        self.update_counts()
        self.update_errors()
        self.marker_table.table_model.reset()

    def update_errors(self) -> None:
        errors = self.model.marker_errors()
        m = self.model.markers
        removed_xy = None if m is None else m.before_xy[m.pair < 0]
        found = None if m is None else (m.count("before"), m.count("after"),
                                        int((m.pair >= 0).sum()))
        view = self.views.errors
        view.update_errors(errors, removed_xy, found)
        if errors is not None and len(errors.error):
            title = (f"Marker errors: median {np.nanmedian(errors.error):.1f} px over "
                     f"{len(errors.error)} markers (colour = error)")
        elif found is not None and sum(found[:2]):
            title = f"Marker errors: {found[2]} paired markers, run to see their errors"
        else:
            title = "Marker errors (no marker ground truth)"
        view.photo.set_title(title)

    def on_solve_failed(self, message: str) -> None:
        # a drag that keeps failing (e.g. too few handles) shows one box, then the status bar
        now = time.monotonic()
        last, when = self._last_solve_error
        if message == last and now - when < REPEAT_ERROR_SECONDS:
            self.status.message(f"Re-solve failed: {message}", 8000)
        else:
            self.prompts.show_error("Re-solve failed", message)
        self._last_solve_error = (message, now)
        self.status.solve.setText("Re-solve failed")

    def on_solve_started(self, preview: bool) -> None:
        if not preview:
            self.status.solve.setText("Re-solving…")

    def on_overlay(self, out: SolveOutput) -> None:
        s = self.model.session
        if s is None:
            return
        v = self.views
        v.overlay.set_warped(out.warped)
        tint = v.tint.update(out.removed)
        for layer in v.skirting_layers:
            layer.update(tint, out.lines, s.shape)
        if not out.preview:
            for layers in v.match_layers.values():
                layers.update(s.matches)
            self.on_selection()
        if out.seconds and "solve" in out.seconds:
            kind = "preview" if out.preview else "full"
            extra = ", rebuilt" if out.rebuilt else ""
            self.status.solve.setText(
                f"Re-solve {1000 * out.total_seconds:.0f} ms ({kind}, {out.iterations} it{extra})")
        self.displayUpdated.emit(out)
