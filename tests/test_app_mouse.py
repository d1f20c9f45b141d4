"""A user's mouse on the photos (issue 12, items 1 and 2): clicks on a drawn
point reach the tools, dragging pans unless the user deliberately grabs a
point in move mode, and panning (middle-drag, Space + drag) works in every mode."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from PySide6.QtCore import Qt  # noqa: E402

from tests.test_app_helpers import (  # noqa: E402,F401
    _state_dir,
    click,
    drag,
    hover,
    lonely_handle,
    opened_with_result,
    view_of,
    wait_final_solve,
    window,
)
from woolview.app.model import Selection  # noqa: E402


def _centre(vb) -> np.ndarray:
    r = vb.targetRect()
    return np.array([r.center().x(), r.center().y()])


def test_click_on_a_points_centre_selects_it(qtbot, window):
    opened_with_result(qtbot, window)
    m = window.model
    i = lonely_handle(window)
    click(qtbot, window, "before", *m.matches.position(i, "before"))
    assert m.selection == Selection("match", i, "before")
    j = int(np.flatnonzero(m.markers.pair >= 0)[3])
    click(qtbot, window, "after", *m.markers.position("after", j))
    assert m.selection == Selection("marker", j, "after")
    table = window.marker_table
    row = table.proxy.mapToSource(table.currentIndex()).row()
    assert table.table_model.row_to_marker(row) == ("after", j)  # the table follows


def test_add_mode_click_on_the_dense_dots_starts_a_correspondence(qtbot, window):
    opened_with_result(qtbot, window)
    m = window.model
    i = lonely_handle(window)
    qtbot.keyClick(window, Qt.Key_A)
    x, y = m.matches.position(i, "before")
    click(qtbot, window, "before", x, y)  # right on a kept dot
    assert window.tools.pending == pytest.approx((x, y), abs=2.0)
    assert window.statusBar().currentMessage().startswith("Now click the same wool")
    click(qtbot, window, "after", *m.matches.position(i, "after"))
    assert m.matches.origin[-1] == "manual" and window.tools.pending is None


def test_pair_markers_mode_clicks_on_marker_centres(qtbot, window):
    opened_with_result(qtbot, window)
    mk = window.model.markers
    paired = np.flatnonzero(mk.pair >= 0)
    i, k = int(paired[0]), int(mk.pair[paired[1]])
    qtbot.keyClick(window, Qt.Key_P)
    assert window.tools.mode == "pair_markers"
    click(qtbot, window, "before", *mk.position("before", i))
    assert window.model.selection == Selection("marker", i, "before")
    click(qtbot, window, "after", *mk.position("after", k))
    assert window.model.markers.pair[i] == k
    window.model.undo.undo()
    assert window.model.markers.pair[i] != k


def test_a_drag_pans_and_never_moves_a_point(qtbot, window):
    opened_with_result(qtbot, window)
    m = window.model
    before_xy, after_xy = m.matches.before_xy.copy(), m.matches.after_xy.copy()
    markers = m.markers.before_xy.copy()
    vb = window.before_view.vb
    scale = vb.viewPixelSize()[0]
    i = lonely_handle(window)
    for mode, key in (("navigate", Qt.Key_V), ("add_match", Qt.Key_A), ("add_marker", Qt.Key_M)):
        qtbot.keyClick(window, key)
        assert window.tools.mode == mode
        c0 = _centre(vb)
        drag(qtbot, window, "before", *m.matches.position(i, "before"), 60, 25)  # from a dot
        shift = c0 - _centre(vb)
        assert shift == pytest.approx([60 * scale, 25 * scale], rel=0.15), mode
        # the overlay shows the same region; the after view follows (linked)
        assert _centre(window.overlay_view.vb) == pytest.approx(_centre(vb), abs=1.0)
        assert _centre(window.after_view.vb) == pytest.approx(_centre(vb), abs=1.0)
        np.testing.assert_array_equal(m.matches.before_xy, before_xy)
        np.testing.assert_array_equal(m.matches.after_xy, after_xy)
        np.testing.assert_array_equal(m.markers.before_xy, markers)
        assert m.undo.count() == 0 and window.tools.pending is None
        window.fit_views()


def test_middle_drag_and_space_drag_pan_in_move_mode(qtbot, window):
    opened_with_result(qtbot, window)
    m = window.model
    vb = window.after_view.vb
    i = lonely_handle(window, "after")
    qtbot.keyClick(window, Qt.Key_E)
    xy0 = m.matches.position(i, "after")
    c0 = _centre(vb)
    drag(qtbot, window, "after", *xy0, 40, 0, button=Qt.MouseButton.MiddleButton)
    assert _centre(vb)[0] < c0[0] - 10
    assert m.matches.position(i, "after") == xy0

    xy0 = m.matches.position(i, "after")  # where it is drawn now, after the pan
    vp = window.after_view.graphics.viewport()
    qtbot.mouseClick(vp, Qt.MouseButton.LeftButton, pos=window.after_view.widget_pos(*xy0))
    assert window.after_view.graphics.hasFocus()
    c1 = _centre(vb)
    qtbot.keyPress(vp, Qt.Key_Space)
    assert window.views.pan_key.held
    assert vp.cursor().shape() == Qt.CursorShape.OpenHandCursor
    drag(qtbot, window, "after", *xy0, -50, 20)
    qtbot.keyRelease(vp, Qt.Key_Space)
    assert not window.views.pan_key.held
    assert _centre(vb)[0] > c1[0] + 10
    assert m.matches.position(i, "after") == xy0 and m.undo.count() == 0


def test_move_mode_rings_the_point_then_a_grab_moves_it(qtbot, window):
    opened_with_result(qtbot, window)
    m = window.model
    window.before_view.show_region(300, 100, 900, 400)
    i = lonely_handle(window, "after", clearance=10.0, start=40)
    x, y = m.matches.position(i, "after")
    qtbot.keyClick(window, Qt.Key_E)
    hover(qtbot, window, "after", x, y)
    assert window.tools.hovered == Selection("match", i, "after")
    ring = window.match_layers["after"].hover.getData()
    assert ring[0][0] == pytest.approx(x) and ring[1][0] == pytest.approx(y)
    assert window.after_view.graphics.viewport().cursor().shape() == \
        Qt.CursorShape.OpenHandCursor
    hover(qtbot, window, "after", x + 200, y + 200)  # off every point: no ring
    assert window.tools.hovered.empty or window.tools.hovered.index != i
    hover(qtbot, window, "after", x, y)
    from PySide6.QtCore import QEvent
    from PySide6.QtWidgets import QApplication

    QApplication.sendEvent(window.after_view.graphics, QEvent(QEvent.Type.Leave))
    assert window.tools.hovered.empty  # the pointer left the photo: no ring stays behind
    assert window.match_layers["after"].hover.getData()[0].size == 0

    previews = []
    window.displayUpdated.connect(lambda out: previews.append(out.preview))
    c0 = _centre(window.after_view.vb)
    scale = window.after_view.vb.viewPixelSize()[0]
    drag(qtbot, window, "after", x, y, 30, 12)
    wait_final_solve(qtbot, window)
    nx, ny = m.matches.position(i, "after")
    assert (nx - x, ny - y) == pytest.approx((30 * scale, 12 * scale), abs=1.5 * scale)
    assert _centre(window.after_view.vb) == pytest.approx(c0)  # a grab does not pan
    assert True in previews and previews[-1] is False
    assert m.undo.count() == 1 and m.undo.undoText().startswith("Move")
    assert m.selection == Selection("match", i, "after")

    # a drag from empty space in move mode pans
    drag(qtbot, window, "after", x + 150, y - 120, 40, 0)
    assert _centre(window.after_view.vb)[0] < c0[0] - 10
    assert m.undo.count() == 1
    m.undo.undo()
    assert m.matches.position(i, "after") == (x, y)


def test_a_shaky_click_is_still_a_click(qtbot, window):
    opened_with_result(qtbot, window)
    m = window.model
    i = lonely_handle(window)
    c0 = _centre(window.before_view.vb)
    drag(qtbot, window, "before", *m.matches.position(i, "before"), 3, 2, steps=2)
    assert m.selection == Selection("match", i, "before")
    assert _centre(window.before_view.vb) == pytest.approx(c0)


def test_an_edit_that_is_no_drag_shows_a_preview_first(qtbot, window):
    opened_with_result(qtbot, window)
    m = window.model
    i = lonely_handle(window)
    shown = []
    window.displayUpdated.connect(lambda out: shown.append((out.generation, out.preview)))
    click(qtbot, window, "before", *m.matches.position(i, "before"))
    qtbot.keyClick(window, Qt.Key_D)  # deactivate: the solver is rebuilt
    wait_final_solve(qtbot, window)
    gen = m._generation
    assert [p for g, p in shown if g == gen] == [True, False]
    assert m.output.rebuilt and not m.matches.active[i]
