"""The desktop app, offscreen: runs in the worker, editing with undo and re-solves,
cancel, projects, exports, and a user driving the window with mouse and keys."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from PySide6.QtCore import QPoint, Qt  # noqa: E402
from PySide6.QtWidgets import QApplication  # noqa: E402

from tests.test_app_helpers import (  # noqa: E402,F401  (fixtures and the shared run)
    SAMPLE,
    _state_dir,
    opened_with_result,
    sample_result,
    wait_final_solve,
    window,
)
from woolview import project as pj  # noqa: E402
from woolview.app import commands as cmd  # noqa: E402
from woolview.app.model import Selection  # noqa: E402
from woolview.core.config import preset  # noqa: E402
from woolview.core.tables import MatchRow  # noqa: E402
from woolview.project import load_project  # noqa: E402


def test_open_sample_run_in_worker(qtbot, window):
    assert window.open_sample(run=False)
    assert window.stack.currentWidget() is window.workspace
    with qtbot.waitSignal(window.runFinished, timeout=40000) as blocker:
        task = window.start_run(preset("sparse"))
        assert task is not None and window.run_panel.cancel_button.isEnabled()
    assert blocker.args == ["finished"]
    r = window.model.result
    assert r is not None and r.removed.any() and r.skirting_line
    t = window.model.matches
    assert len(t) == len(r.putative) and t.active.sum() == r.inliers.sum()
    assert window.model.output is not None and window.overlay_view.top_image is not None
    assert "Run" in window.timing_label.text() and "features" in window.timing_label.text()
    assert window.run_panel.run_button.isEnabled()
    qtbot.waitUntil(lambda: window.model.markers is not None, timeout=20000)
    errors = window.model.marker_errors()
    assert errors is not None and np.nanmedian(errors.error) < 3.0
    assert "markers" in window.error_view.stats.text()


def test_cancel_run(qtbot, window):
    assert window.open_sample(run=False)
    with qtbot.waitSignal(window.runFinished, timeout=30000) as blocker:
        window.start_run(preset("sparse"))
        window.cancel_run()
    assert blocker.args == ["cancelled"]
    assert window.model.result is None
    assert window.run_panel.run_button.isEnabled() and not window.messages


def test_run_error_is_a_message_not_a_crash(qtbot, window, tmp_path):
    rng = np.random.default_rng(0)
    from woolview.io.images import save_image

    for name in ("before.png", "after.png"):
        save_image(tmp_path / name, rng.integers(0, 40, (80, 90, 3), dtype=np.uint8))
    assert window.open_pair(tmp_path / "before.png", tmp_path / "after.png")
    with qtbot.waitSignal(window.runFinished, timeout=30000) as blocker:
        window.start_run(preset("sparse"))
    assert blocker.args == ["failed"]
    assert window.messages and window.messages[-1][0] == "Registering failed"
    assert window.isVisible() and window.run_panel.run_button.isEnabled()
    assert window.run_panel.stage.text() == "Failed"
    assert window.stage_label.text() == "Registering: failed"


def test_open_bad_input_messages(window, tmp_path):
    assert not window.open_pair(tmp_path / "nope.png", tmp_path / "nope2.png")
    assert "image not found" in window.messages[-1][1]
    assert not window.open_input([tmp_path])
    assert window.messages[-1][0] == "Cannot open the pair folder"


def test_add_move_delete_with_undo_redo_resolves(qtbot, window):
    opened_with_result(qtbot, window)
    m = window.model
    n = len(m.matches)
    solves = m.solves_done
    before = m.result.deformation

    p = np.array([[700.0, 250.0]])
    q0 = before.transform(p)[0]
    target = (float(q0[0] + 15), float(q0[1]))
    m.undo.push(cmd.AddMatch(m, MatchRow((700.0, 250.0), target)))
    assert len(m.matches) == n + 1 and m.matches.origin[-1] == "manual"
    wait_final_solve(qtbot, window)
    assert m.solves_done > solves and m.output.rebuilt
    assert m.result.deformation is not before
    q1 = m.result.deformation.transform(p)[0]
    assert np.hypot(*(q1 - target)) < np.hypot(*(q0 - target)) - 2
    assert m.session.residual[-1] == pytest.approx(np.hypot(*(q1 - target)))

    i = n
    moved_to = (target[0], target[1] + 15)
    m.undo.push(cmd.MoveMatch(m, i, "after", target, moved_to, False))
    assert m.matches.position(i, "after") == moved_to and m.matches.edited[i]
    wait_final_solve(qtbot, window)
    assert not m.output.rebuilt  # a moved after end only re-solves the factorised system
    q2 = m.result.deformation.transform(p)[0]
    assert q2[1] > q1[1] + 2

    m.undo.push(cmd.DeleteMatches(m, [0, i]))
    assert len(m.matches) == n - 1
    wait_final_solve(qtbot, window)
    m.undo.undo()
    assert len(m.matches) == n + 1 and m.matches.position(i, "after") == moved_to
    m.undo.undo()  # the move
    assert m.matches.position(i, "after") == target and not m.matches.edited[i]
    m.undo.undo()  # the add
    assert len(m.matches) == n
    m.undo.redo()
    assert len(m.matches) == n + 1 and m.matches.origin[n] == "manual"
    wait_final_solve(qtbot, window)
    assert window.isWindowModified()


def test_drag_previews_then_full_solve(qtbot, window):
    opened_with_result(qtbot, window)
    m, tools = window.model, window.tools
    i = int(m.matches.handle_index()[100])
    x, y = m.matches.position(i, "after")
    previews = []
    window.displayUpdated.connect(lambda out: previews.append(out.preview))
    assert tools.drag_begin("after", x, y, 2.0)
    for k in range(1, 6):
        tools.drag_move("after", x + 4 * k, y + 2 * k)
        QApplication.processEvents()
    tools.drag_end("after", x + 20, y + 10)
    wait_final_solve(qtbot, window)
    assert True in previews and previews[-1] is False
    assert m.matches.position(i, "after") == (x + 20, y + 10)
    assert m.undo.count() == 1
    m.undo.undo()
    assert m.matches.position(i, "after") == (x, y)


def test_deactivate_changes_the_handles(qtbot, window):
    opened_with_result(qtbot, window)
    m = window.model
    i = int(m.matches.handle_index()[0])
    m.select(Selection("match", i, "before"))
    n_active = len(m.matches.handle_index())
    window.act["toggle_active"].trigger()
    assert not m.matches.active[i] and len(m.matches.handle_index()) == n_active - 1
    wait_final_solve(qtbot, window)
    assert m.output.rebuilt
    m.undo.undo()
    assert m.matches.active[i]


def test_user_adds_a_correspondence_with_mouse_and_keys(qtbot, window):
    opened_with_result(qtbot, window)
    m = window.model
    n = len(m.matches)
    window.layer_panel.boxes["kept"].setChecked(False)
    window.layer_panel.boxes["markers"].setChecked(False)
    qtbot.keyClick(window, Qt.Key_A)
    assert window.tools.mode == "add_match"
    bpos = window.before_view.widget_pos(600.0, 260.0)
    qtbot.mouseClick(window.before_view.graphics.viewport(), Qt.LeftButton, pos=bpos)
    assert window.tools.pending is not None
    assert abs(window.tools.pending[0] - 600) < 4 and abs(window.tools.pending[1] - 260) < 4
    apos = window.after_view.widget_pos(606.0, 262.0)
    qtbot.mouseClick(window.after_view.graphics.viewport(), Qt.LeftButton, pos=apos)
    assert len(m.matches) == n + 1 and m.matches.origin[-1] == "manual"
    assert m.selection == Selection("match", n, "after")
    wait_final_solve(qtbot, window)

    qtbot.keyClick(window, Qt.Key_Z, Qt.ControlModifier)
    assert len(m.matches) == n
    qtbot.keyClick(window, Qt.Key_Z, Qt.ControlModifier | Qt.ShiftModifier)
    assert len(m.matches) == n + 1
    wait_final_solve(qtbot, window)

    assert window.overlay_view.show_warped
    qtbot.keyClick(window, Qt.Key_T)
    assert not window.overlay_view.show_warped
    assert window.overlay_view.top_image is window.overlay_view._after_small
    qtbot.keyClick(window, Qt.Key_T)
    assert window.overlay_view.show_warped

    # in move mode (E), drag the new point's after end with the mouse, then undo the move
    qtbot.keyClick(window, Qt.Key_Escape)
    assert window.tools.mode == "navigate"
    qtbot.keyClick(window, Qt.Key_E)
    assert window.tools.mode == "move"
    vp = window.after_view.graphics.viewport()
    start = window.after_view.widget_pos(606.0, 262.0)
    qtbot.mousePress(vp, Qt.LeftButton, pos=start)
    for k in range(1, 6):
        qtbot.mouseMove(vp, start + QPoint(4 * k, 3 * k))
    qtbot.mouseRelease(vp, Qt.LeftButton, pos=start + QPoint(20, 15))
    wait_final_solve(qtbot, window)
    x, y = m.matches.position(n, "after")
    assert x > 608 and y > 263
    assert m.undo.undoText().startswith("Move")
    qtbot.keyClick(window, Qt.Key_Z, Qt.ControlModifier)
    assert m.matches.position(n, "after") == pytest.approx((606.0, 262.0), abs=2.0)

    qtbot.keyClick(window, Qt.Key_Delete)
    assert len(m.matches) == n


def test_marker_edits_and_error_view(qtbot, window):
    opened_with_result(qtbot, window)
    m = window.model
    mk = m.markers
    assert mk is not None and (mk.pair >= 0).sum() > 10
    assert window.error_view.errors is not None
    nb = mk.count("before")
    window.tools.set_mode("add_marker")
    window.set_marker_colour("blue")
    window.tools.click("before", 500.0, 300.0, Qt.LeftButton, Qt.NoModifier, 3.0)
    assert m.markers.count("before") == nb + 1 and m.markers.colour("before", nb) == "blue"
    window.tools.click("after", 505.0, 301.0, Qt.LeftButton, Qt.NoModifier, 3.0)
    na = m.markers.count("after")
    window.tools.set_mode("pair_markers")
    window.tools.click("before", 500.0, 300.0, Qt.LeftButton, Qt.NoModifier, 3.0)
    window.tools.click("after", 505.0, 301.0, Qt.LeftButton, Qt.NoModifier, 3.0)
    assert m.markers.pair[nb] == na - 1
    qtbot.keyClick(window, Qt.Key_3)  # colour class 3 (yellow) for the selected marker
    assert m.markers.colour("before", nb) == "yellow"
    n_errors = len(m.marker_errors().error)
    m.undo.undo()
    m.undo.undo()
    assert m.markers.pair[nb] == -1
    assert len(m.marker_errors().error) == n_errors - 1
    m.select(Selection("marker", nb, "before"))
    window.tools.delete_selection()
    assert m.markers.count("before") == nb
    m.undo.undo()
    assert m.markers.count("before") == nb + 1


def test_save_reload_project_and_autosave_recovery(qtbot, window, tmp_path):
    opened_with_result(qtbot, window)
    m = window.model
    m.undo.push(cmd.AddMatch(m, MatchRow((700.0, 250.0), (705.0, 252.0))))
    i = int(m.matches.handle_index()[5])
    m.undo.push(cmd.SetMatchesActive(m, [i], False))
    wait_final_solve(qtbot, window)
    path = tmp_path / "proj" / "sample.woolview"
    assert window.save_project(path)
    assert not window.isWindowModified()
    doc = json.loads(path.read_text())
    assert doc["schema"] == pj.SCHEMA and doc["summary"]["counts"]["removed_px"] > 0
    n = len(m.matches)

    assert window.close_session()
    assert window.stack.currentWidget() is window.start_page
    assert window.start_page.recent.item(0).text().startswith("sample")
    with qtbot.waitSignal(window.runFinished, timeout=30000):  # the re-fit
        assert window.open_project(path)
    t = m.matches
    assert len(t) == n and t.origin[-1] == "manual" and not t.active[i]
    assert m.result is not None and m.markers is not None
    assert not window.isWindowModified()

    # an edit, an autosave, then a "crash": the autosave is offered on open
    m.undo.push(cmd.DeleteMatches(m, [0]))
    auto = window.autosave_now()
    assert auto == path.with_name("sample.woolview.autosave") and auto.is_file()
    import os
    import time

    os.utime(auto, (time.time() + 10, time.time() + 10))
    window.model.mark_saved()  # pretend nothing is pending, as after a crash
    window.files.autosave_file = None
    asked = []
    window.prompts.ask = lambda title, text, buttons=("Yes", "No"): asked.append(title) or buttons[0]
    with qtbot.waitSignal(window.runFinished, timeout=30000):
        assert window.open_project(path)
    assert asked == ["Recover unsaved changes?"]
    assert len(m.matches) == n - 1 and window.isWindowModified()


def test_project_errors_are_messages(qtbot, window, tmp_path):
    bad = tmp_path / "bad.woolview"
    bad.write_text('{"schema": 1, "images": {"before": ')
    assert not window.open_project(bad)
    assert window.messages[-1][0] == "Cannot open the project"
    assert "damaged" in window.messages[-1][1]

    folder = tmp_path / "pair"
    folder.mkdir()
    for name in ("before.png", "after.png"):
        shutil.copy(SAMPLE / name, folder / name)
    assert window.open_pair(folder / "before.png", folder / "after.png")
    path = tmp_path / "p.woolview"
    assert window.save_project(path)
    window.close_session()
    (folder / "after.png").unlink()
    window.prompts.ask = lambda title, text, buttons=("Yes", "No"): buttons[-1]
    assert not window.open_project(path)
    assert "after image" in window.messages[-1][1] and "not found" in window.messages[-1][1]
    with pytest.raises(Exception, match="not found"):
        load_project(path)


def test_exports(qtbot, window, tmp_path):
    opened_with_result(qtbot, window)
    with qtbot.waitSignal(window.taskFinished, timeout=30000) as blocker:
        window.export("all", tmp_path / "all")
    assert blocker.args == ["export", "finished"]
    out = tmp_path / "all"
    for name in ("registration.npz", "skirting_line.geojson", "skirting_line.svg", "overlay.png",
                 "removed.png", "before_mask.png", "correspondences.csv",
                 "correspondences.json", "report.json", "markers/markers.csv",
                 "markers/cvat_annotations.xml", "markers/correspondences.json"):
        assert (out / name).is_file(), name
    assert list((out / "markers" / "labelme").glob("*.json"))
    for kind, name in (("geojson", "line.geojson"), ("svg", "line.svg"), ("npz", "r.npz"),
                       ("csv", "m.csv"), ("json", "m.json"), ("masks", "masks"),
                       ("markers", "markers")):
        with qtbot.waitSignal(window.taskFinished, timeout=30000) as blocker:
            window.export(kind, tmp_path / "one" / name)
        assert blocker.args == ["export", "finished"], kind
        assert (tmp_path / "one" / name).exists()
    with np.load(tmp_path / "one" / "r.npz") as z:
        assert z["map_x"].shape == (514, 1232)


def test_dataset_export_in_worker(qtbot, window, tmp_path):
    f = tmp_path / "data" / "fleece00"
    f.mkdir(parents=True)
    for src, dst in (("before", "00_00"), ("after", "00_02"), ("before_markers", "00_00_markers"),
                     ("after_markers", "00_02_markers")):
        shutil.copy(SAMPLE / f"{src}.png", f / f"{dst}.png")
    with qtbot.waitSignal(window.taskFinished, timeout=30000) as blocker:
        window.export_dataset(tmp_path / "data", tmp_path / "out", "sparse", ("csv",),
                              registrations=False)
    assert blocker.args == ["dataset", "finished"]
    assert (tmp_path / "out" / "markers" / "markers.csv").is_file()
    assert (tmp_path / "out" / "dataset_export.json").is_file()


def test_overlay_modes_and_shortcut_help(qtbot, window):
    opened_with_result(qtbot, window)
    ov = window.overlay_view
    qtbot.keyClick(window, Qt.Key_K)
    assert ov.mode == "checker" and ov.top.image is not None
    qtbot.keyClick(window, Qt.Key_F)
    assert ov.mode == "flicker" and ov.timer.isActive()
    qtbot.keyClick(window, Qt.Key_B)
    assert ov.mode == "blend" and not ov.timer.isActive()
    window.overlay_panel.slider.setValue(80)
    assert ov.top.opacity() == pytest.approx(0.8)
    dlg = window.show_shortcuts()
    keys = [dlg.table.item(r, 0).text() for r in range(dlg.table.rowCount())]
    assert "Ctrl+Z" in keys and "T" in keys and "A" in keys
    dlg.close()


def test_table_row_centres_views(qtbot, window):
    opened_with_result(qtbot, window)
    i = int(window.model.matches.handle_index()[50])
    window.before_view.show_region(0, 0, 200, 100)
    window.match_table.rowActivated.emit(i)
    assert window.model.selection.index == i
    (x0, x1), (y0, y1) = window.before_view.vb.viewRange()
    bx, by = window.model.matches.position(i, "before")
    assert x0 < bx < x1 and y0 < by < y1
    assert window.after_view.vb.viewRange()[0] == pytest.approx([x0, x1])


def test_main_rejects_bad_arguments(qapp, capsys):
    from woolview.app import main

    assert main(["a", "b", "c"]) == 2
    assert main(["--preset", "nope", str(SAMPLE)]) == 2
    assert main(["--no-such-option"]) == 2


def test_hover_tells_origin_and_residual(qtbot, window):
    opened_with_result(qtbot, window)
    m = window.model
    i = int(m.matches.handle_index()[10])
    x, y = m.matches.position(i, "before")
    with qtbot.waitSignal(window.tools.hoverText, timeout=2000) as blocker:
        window.tools.hover("before", x, y, 0.5)
    text = blocker.args[0]
    assert f"#{i}" in text and "origin sparse" in text and "residual" in text and "px" in text
    # hovering the same point again says nothing new; hovering a marker describes it
    mk = m.markers
    j = int(np.flatnonzero(mk.pair >= 0)[0])
    with qtbot.waitSignal(window.tools.hoverText, timeout=2000) as blocker:
        window.tools.hover("before", *mk.position("before", j), 0.5)
    assert blocker.args[0].startswith(f"Before marker {j}") and "error" in blocker.args[0]


def test_right_click_selects_and_offers_a_menu(qtbot, window):
    opened_with_result(qtbot, window)
    m = window.model
    window.layer_panel.boxes["markers"].setChecked(False)
    i = int(m.matches.handle_index()[20])
    pos = window.before_view.widget_pos(*m.matches.position(i, "before"))
    with qtbot.waitSignal(window.tools.contextRequested, timeout=2000):
        qtbot.mouseClick(window.before_view.graphics.viewport(), Qt.RightButton, pos=pos)
    assert m.selection.kind == "match"
    sel = m.selection.index
    assert np.hypot(*np.subtract(m.matches.position(sel, "before"),
                                 m.matches.position(i, "before"))) < 10
    window.context_menu.close()


def test_recover_an_unsaved_session(qtbot, window):
    opened_with_result(qtbot, window)
    m = window.model
    m.undo.push(cmd.AddMatch(m, MatchRow((700.0, 250.0), (705.0, 252.0))))
    auto = window.autosave_now()
    assert auto is not None and auto.parent.name == "recovery"
    n = len(m.matches)
    window.files.autosave_file = None  # as after a crash: the file stays
    window.model.mark_saved()
    assert window.close_session()
    assert window.start_page.recovery.count() == 1
    with qtbot.waitSignal(window.runFinished, timeout=30000):
        window.start_page.recover.emit(str(auto))
    assert len(m.matches) == n and m.matches.origin[-1] == "manual"
    assert window.isWindowModified() and m.session.project_path is None


def test_open_input_dispatch(qtbot, window, tmp_path):
    folder = tmp_path / "pair"
    folder.mkdir()
    for name in ("before.png", "after.png"):
        shutil.copy(SAMPLE / name, folder / name)
    assert window.open_input([folder])
    assert window.model.session.pair.before_path == folder / "before.png"
    assert window.model.session.marker_images is None
    path = tmp_path / "x.woolview"
    assert window.save_project(path)
    window.close_session()
    assert window.open_input([path])
    assert window.model.session.project_path == path
    window.close_session()
    assert window.open_input([folder / "before.png", folder / "after.png"])
    assert not window.open_input([folder / "before.png"])
    assert "neither a pair folder" in window.messages[-1][1]
