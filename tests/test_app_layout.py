"""The window on a 1366 x 768 laptop (issue 12, items 7 and 9): it fits, the
overlay is the largest view, the table shows rows, no tab or toolbar button is
cut, and the jargon explains itself."""

from __future__ import annotations

import pytest

pytest.importorskip("pytestqt")

from PySide6.QtCore import Qt  # noqa: E402
from PySide6.QtWidgets import QTabBar, QToolButton  # noqa: E402

from tests.test_app_helpers import (  # noqa: E402,F401
    _state_dir,
    click,
    opened_with_result,
    wait_final_solve,
    window,
)


@pytest.fixture
def laptop(qtbot, window):
    window.resize(1366, 768)
    opened_with_result(qtbot, window)
    qtbot.wait(50)  # the views share out the space once shown
    window.views.even_grid()
    return window


def test_the_window_fits_a_laptop_screen_and_can_shrink(qtbot, laptop):
    w = laptop
    assert (w.width(), w.height()) == (1366, 768)
    hint = w.minimumSizeHint()
    assert hint.width() <= 1000 and hint.height() <= 640
    w.resize(1000, 640)
    qtbot.wait(20)
    assert (w.width(), w.height()) == (1000, 640)
    w.resize(1366, 768)


def test_the_overlay_is_the_largest_view(qtbot, laptop):
    w = laptop
    area = {v.name: v.graphics.width() * v.graphics.height()
            for v in (w.before_view, w.after_view, w.overlay_view)}
    area["errors"] = w.error_view.photo.graphics.width() * w.error_view.photo.graphics.height()
    assert max(area, key=area.get) == "overlay"
    assert w.overlay_view.graphics.width() > 1.2 * w.before_view.graphics.width()


def test_the_table_shows_rows_and_no_label_is_cut(qtbot, laptop):
    w = laptop
    table = w.match_table
    assert table.viewport().height() // table.verticalHeader().defaultSectionSize() >= 8
    bars = [b for b in w.findChildren(QTabBar) if b.isVisible() and b.count()]
    assert bars
    for bar in bars:
        for i in range(bar.count()):
            text = bar.tabText(i)
            assert bar.tabRect(i).width() >= bar.fontMetrics().horizontalAdvance(text) + 8, text
    tb = w.window_actions.toolbar
    ext = [b for b in tb.findChildren(QToolButton) if b.objectName() == "qt_toolbar_ext_button"]
    assert not any(b.isVisible() for b in ext)  # nothing pushed into the overflow menu
    for a in tb.actions():
        if not a.isSeparator():
            assert tb.widgetForAction(a).isVisible(), a.text()


def test_undo_and_redo_stay_short_on_the_toolbar(qtbot, laptop):
    w = laptop
    i = int(w.model.matches.handle_index()[0])
    w.model.select(w.model.selection.__class__("match", i, "before"))
    qtbot.keyClick(w, Qt.Key.Key_D)
    undo = w.window_actions.toolbar.widgetForAction(w.act["undo"])
    assert undo.text() == "Undo" and undo.isEnabled()
    assert "Deactivate correspondence" in w.act["undo"].toolTip()
    assert w.act["undo"].text().startswith("&Undo Deactivate")  # the Edit menu names it
    wait_final_solve(qtbot, w)


# --- the words explain themselves (issue 12, item 9)


def test_settings_and_glyphs_have_help(qtbot, window):
    rp = window.run_panel
    for box, name, word in ((rp.preset, "sparse", "ARAP"), (rp.preset, "rigid", "RANSAC"),
                            (rp.detector, "sift", "SIFT"), (rp.filter, "arap", "rigidity"),
                            (rp.deform, "arap", "as rigidly as possible")):
        i = box.findText(name)
        assert word in box.itemData(i, Qt.ItemDataRole.ToolTipRole), name
        assert box.toolTip()
    assert "vertices" in rp.spacing.toolTip()
    rp.filter.setCurrentText("ransac")
    assert "affine" in rp.filter.toolTip()  # the box tells what the chosen one does
    legend = window.layer_panel.legend.text()
    assert "paired" in legend and "no partner" in legend and "inactive" in legend
    assert "×" in window.layer_panel.boxes["markers"].toolTip()


def test_flicker_says_which_photo_shows(qtbot, window):
    opened_with_result(qtbot, window)
    qtbot.keyClick(window, Qt.Key.Key_F)
    ov = window.overlay_view
    assert ov.title.text() == "Overlay, flicker: showing AFTER (warped)"
    qtbot.waitUntil(lambda: ov.showing == "before", timeout=2000)
    assert ov.title.text() == "Overlay, flicker: showing BEFORE" and not ov.top.isVisible()
    qtbot.keyClick(window, Qt.Key.Key_B)
    assert ov.title.text().startswith("Overlay: after warped")


def test_marker_pane_before_a_run_counts_the_markers_found(qtbot, window):
    from tests.test_app_helpers import SAMPLE

    assert window.open_pair(SAMPLE / "before.png", SAMPLE / "after.png")
    qtbot.waitUntil(lambda: window.model.markers is not None, timeout=20000)
    stats = window.error_view.stats.text()
    assert "markers found" in stats and "Run the registration" in stats
    assert "no marker ground truth" not in window.error_view.photo.title.text()
    assert "run to see" in window.error_view.photo.title.text()
