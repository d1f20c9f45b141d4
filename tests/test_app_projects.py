"""Projects in the app (issue 12, item 4): a damaged project file is a message,
never a crash, whether opened from the command line or File > Open; the loader
is fuzzed with wrong field types, truncation and wrong nesting."""

from __future__ import annotations

import copy
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from PySide6.QtWidgets import QApplication  # noqa: E402

from tests.test_app_helpers import SAMPLE, _state_dir, window  # noqa: E402,F401
from woolview.app import commands as cmd  # noqa: E402
from woolview.app.main_window import MainWindow  # noqa: E402
from woolview.app.prompts import DialogPrompts  # noqa: E402
from woolview.core.tables import MatchRow  # noqa: E402

ODD_VALUES = ("oops", 7, -1, 1.5e308, True, None, [], {}, [[1, 2], 3], {"a": [{"b": None}]},
              "", math.nan)


@pytest.fixture
def project_doc(qtbot, window, tmp_path) -> tuple[Path, dict]:
    """A small valid project (photos without marker photos, two manual matches,
    two markers, display settings, a summary) and its document."""
    folder = tmp_path / "pair"
    folder.mkdir()
    for name in ("before.png", "after.png"):
        shutil.copy(SAMPLE / name, folder / name)
    assert window.open_pair(folder / "before.png", folder / "after.png")
    m = window.model
    for b, a in (((600.0, 250.0), (604.0, 251.0)), ((700.0, 300.0), (703.0, 302.0))):
        m.undo.push(cmd.AddMatch(m, MatchRow(b, a, origin="manual")))
    window.tools.set_mode("add_marker")
    window.tools.click("before", 500.0, 200.0, 1, 0, 3.0)  # type: ignore[arg-type]
    window.tools.click("after", 502.0, 201.0, 1, 0, 3.0)  # type: ignore[arg-type]
    m.session.summary = {"counts": {"features_before": 10, "features_after": 12},
                         "stages": {"dense": {"matches": 3}}}
    path = tmp_path / "good.woolview"
    assert window.save_project(path)
    window.close_session()
    return path, json.loads(path.read_text())


def _paths(node, prefix=()):
    """Every path to an object entry or a list item (the first two of a list)."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield (*prefix, k)
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node[:2]):
            yield (*prefix, i)
            yield from _paths(v, (*prefix, i))


def _set(doc, path, value):
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value


def _get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


def _mutants(doc: dict, n: int, seed: int = 0):
    """``n`` damaged versions of ``doc`` as text: a field of another type, a field
    deleted, a value nested one level too deep, the file cut short."""
    rng = np.random.default_rng(seed)
    paths = list(_paths(doc))
    text = json.dumps(doc)
    for k in range(n):
        kind = ("type", "delete", "nest", "truncate")[k % 4]
        if kind == "truncate":
            yield kind, text[: int(rng.integers(0, len(text)))]
            continue
        d = copy.deepcopy(doc)
        path = paths[int(rng.integers(len(paths)))]
        if kind == "type":
            _set(d, path, ODD_VALUES[int(rng.integers(len(ODD_VALUES)))])
        elif kind == "delete":
            node = _get(d, path[:-1])
            del node[path[-1]]
        else:
            value = _get(d, path)
            _set(d, path, [value] if rng.random() < 0.5 else {"value": value})
        yield f"{kind} {'.'.join(map(str, path))}", json.dumps(d)


def test_markers_oops_is_a_message_from_file_open(qtbot, window, project_doc, tmp_path):
    _path, doc = project_doc
    doc["markers"] = "oops"
    bad = tmp_path / "x.woolview"
    bad.write_text(json.dumps(doc))
    window.prompts.choose_open_file = lambda *a: bad
    window.act["open_project"].trigger()  # File > Open
    title, text = window.messages[-1]
    assert title == "Cannot open the project" and "markers" in text and "\n" not in text
    assert window.isVisible() and window.model.session is None


def test_damaged_display_settings_are_ignored_with_a_message(qtbot, window, project_doc,
                                                              tmp_path):
    _path, doc = project_doc
    doc["ui"] = {"layers": [1, 2], "blend": 1e308, "overlay_mode": ["blend"]}
    doc["summary"]["stages"] = "x"
    bad = tmp_path / "y.woolview"
    bad.write_text(json.dumps(doc))
    assert window.open_project(bad)
    title, text = window.messages[-1]
    assert title == "Parts of the project were ignored"
    assert "ui.layers" in text and "ui.blend" in text and "summary.stages" in text
    assert len(window.model.matches) == 2 and window.model.markers.count("before") == 1


def test_fuzzed_projects_never_crash_the_app(qtbot, window, project_doc, tmp_path):
    _path, doc = project_doc
    opened = refused = 0
    for k, (what, text) in enumerate(_mutants(doc, 40)):
        bad = tmp_path / f"fuzz{k}.woolview"
        bad.write_text(text)
        n = len(window.messages)
        ok = window.open_project(bad)  # raises nothing, whatever the file holds
        assert isinstance(ok, bool), what
        if ok:
            opened += 1
            assert window.model.session is not None, what
        else:
            refused += 1
            assert len(window.messages) > n, what
            title, message = window.messages[-1]
            assert title == "Cannot open the project", what
            assert message and "\n" not in message and "Traceback" not in message, what
        QApplication.processEvents()
    assert opened >= 5 and refused >= 20, (opened, refused)


def test_the_command_line_shows_the_message_and_keeps_running(qtbot, project_doc, tmp_path,
                                                              monkeypatch):
    from woolview.app import main

    _path, doc = project_doc
    doc["markers"] = "oops"
    bad = tmp_path / "x.woolview"
    bad.write_text(json.dumps(doc))
    shown = []
    monkeypatch.setattr(DialogPrompts, "show_error",
                        lambda self, title, text, details="": shown.append((title, text)))

    earlier = set(QApplication.topLevelWidgets())

    def exec_() -> int:  # the event loop: the window is up; close it and quit
        for w in QApplication.topLevelWidgets():
            if isinstance(w, MainWindow) and w not in earlier:
                w.close()
        return 0

    monkeypatch.setattr(QApplication, "exec", staticmethod(exec_))
    # the theme restyles every widget of the test session, and stays: not here
    monkeypatch.setattr("woolview.app.style.apply_dark_theme", lambda app: None)
    assert main([str(bad)]) == 0
    assert [t for t, _ in shown] == ["Cannot open the project"]
    assert "markers" in shown[0][1]


# --- where saves and exports go (issue 12, item 5)


def test_dialogs_never_propose_the_photos_folder_nor_overwrite_unasked(qtbot, window, tmp_path):
    from tests.test_app_helpers import opened_with_result

    opened_with_result(qtbot, window)  # the sample: its photos lie in the installation
    docs = tmp_path / "docs"
    docs.mkdir()
    window.files.places.home = docs
    starts, answers, asked = [], [], []
    window.prompts.choose_save_file = lambda cap, filt, start="": starts.append(start) or \
        answers.pop(0)
    window.prompts.ask = lambda title, text, buttons=("Yes", "No"): asked.append(text) or \
        ("Cancel" if "cancel" in answers_kind else "Replace")
    answers_kind = ["cancel"]

    truth = SAMPLE / "skirting_line.geojson"
    original = truth.read_bytes()
    answers.append(truth)  # the user accepts a path onto the ground truth
    window.act["export_geojson"].trigger()
    assert Path(starts[-1]) == docs / "sample_skirting_line.geojson"
    assert window.messages[-1][0] == "Cannot write there"
    assert truth.read_bytes() == original and not window.tasks.in_flight("export")

    existing = tmp_path / "out" / "line.geojson"
    existing.parent.mkdir()
    existing.write_text("keep me")
    answers.append(existing)
    window.act["export_geojson"].trigger()
    assert asked and "line.geojson already exists" in asked[-1]
    assert existing.read_text() == "keep me"  # the user said Cancel

    answers_kind[0] = "replace"
    answers.append(existing)
    with qtbot.waitSignal(window.taskFinished, timeout=20000):
        window.act["export_geojson"].trigger()
    assert json.loads(existing.read_text())["type"] in ("Feature", "FeatureCollection")
    answers.append(None)  # the next dialog starts in the folder last written to
    window.act["export_svg"].trigger()
    assert Path(starts[-1]).parent == existing.parent

    # a project: the dialog starts where the last export went, not beside the photos
    answers.append(tmp_path / "proj" / "mine")
    (tmp_path / "proj").mkdir()
    assert window.save_project(ask_path=True)
    assert Path(starts[-1]).parent == existing.parent
    assert (tmp_path / "proj" / "mine.woolview").is_file()
    answers.append(None)
    window.act["export_csv"].trigger()  # now the project's folder
    assert Path(starts[-1]) == tmp_path / "proj" / "sample_correspondences.csv"


def test_a_folder_export_asks_before_replacing_files(qtbot, window, tmp_path):
    from tests.test_app_helpers import opened_with_result

    opened_with_result(qtbot, window)
    out = tmp_path / "export"
    out.mkdir()
    (out / "registration.npz").write_text("old")
    window.prompts.choose_dir = lambda caption, start="": out
    asked = []
    window.prompts.ask = lambda title, text, buttons=("Yes", "No"): asked.append(text) or "Cancel"
    window.act["export_all"].trigger()
    assert "registration.npz" in asked[-1]
    assert (out / "registration.npz").read_text() == "old" and not window.tasks.in_flight("export")
    window.prompts.choose_dir = lambda caption, start="": SAMPLE
    window.act["export_masks"].trigger()
    assert window.messages[-1][0] == "Cannot write there"
    assert not (SAMPLE / "before_mask.png").exists()


# --- what a session leaves behind (issue 12, item 6)


def test_closing_a_session_forgets_its_status(qtbot, window):
    from tests.test_app_helpers import opened_with_result

    opened_with_result(qtbot, window)
    assert window.timing_label.text().startswith("Run")
    assert window.close_session()
    assert window.timing_label.text() == "" and window.solve_label.text() == ""
    assert window.stage_label.text() == "" and window.run_panel.stage.text() == "Ready"


def test_display_settings_and_report_counts_survive_a_reopen(qtbot, window, tmp_path):
    from PySide6.QtCore import QPoint, Qt

    from tests.test_app_helpers import opened_with_result, sample_result

    opened_with_result(qtbot, window)
    run_counts = sample_result().summary()["counts"]
    assert run_counts["features_before"] > 0
    for name in ("kept", "line"):  # the user unticks two layers and picks the checkerboard
        box = window.layer_panel.boxes[name]
        qtbot.mouseClick(box, Qt.MouseButton.LeftButton, pos=QPoint(8, box.height() // 2))
    radio = window.overlay_panel.buttons["checker"]
    qtbot.mouseClick(radio, Qt.MouseButton.LeftButton, pos=QPoint(8, radio.height() // 2))
    assert not window.layer_panel.is_visible("kept") and window.overlay_view.mode == "checker"
    path = tmp_path / "p.woolview"
    assert window.save_project(path)
    assert window.close_session()
    with qtbot.waitSignal(window.runFinished, timeout=30000):  # the re-fit
        assert window.open_project(path)
    assert not window.layer_panel.is_visible("kept") and not window.layer_panel.is_visible("line")
    assert window.layer_panel.is_visible("dense") and window.overlay_view.mode == "checker"
    assert not window.match_layers["before"].items["kept"][0].isVisible()

    with qtbot.waitSignal(window.taskFinished, timeout=30000):
        window.export("all", tmp_path / "out")
    counts = json.loads((tmp_path / "out" / "report.json").read_text())["counts"]
    for key in ("features_before", "features_after", "putative_matches", "kept_matches",
                "correspondences"):
        assert counts[key] == run_counts[key], key
    assert counts["putative_matches"] > counts["kept_matches"]
    assert window.save_project()  # saving the re-fit keeps the run's counts too
    saved = json.loads(path.read_text())["summary"]["counts"]
    assert saved["features_before"] == run_counts["features_before"]


def test_refit_and_reopen_keep_the_runs_flow_disagreement(qtbot, window, tmp_path):
    """Re-fit to the correspondences, and the re-fit of the reopened project, place the
    spline blend with the run's photometric disagreement, as the run did."""
    import dataclasses

    from tests.test_app_helpers import sample_result
    from woolview.fitting import fit

    base = sample_result()
    h, w = base.before_mask.shape
    flow = np.full((h // 2, w // 2), 0.1, np.float32)
    flow[:, : w // 4] = 8.0  # the flow disagrees on the left of the fleece
    assert window.open_pair(SAMPLE / "before.png", SAMPLE / "after.png", name="sample")
    with qtbot.waitSignal(window.taskFinished, timeout=20000):  # marker detection
        pass
    pair = window.model.session.pair
    fitted = fit(pair, base.matches, base.config, masks=(base.before_mask, base.after_mask),
                 disagreement=flow)
    run = dataclasses.replace(fitted, putative=base.putative, inliers=base.inliers,
                              features_before=base.features_before,
                              features_after=base.features_after)
    share = run.deformation.notes["blended_fraction"]
    window.tasks.apply_run(run)
    qtbot.waitUntil(lambda: window.model.output is not None, timeout=10000)

    with qtbot.waitSignal(window.runFinished, timeout=30000):
        assert window.start_refit() is not None
    m = window.model
    assert m.result is not run and m.result.disagreement is flow
    assert m.result.deformation.notes["blended_fraction"] == pytest.approx(share, abs=1e-9)

    path = tmp_path / "flow.woolview"
    assert window.save_project(path)
    assert window.close_session()
    with qtbot.waitSignal(window.runFinished, timeout=30000):  # the re-fit
        assert window.open_project(path)
    r = window.model.result
    assert r.disagreement is not None and r.disagreement.shape == (-(-h // 4), -(-w // 4))
    assert r.deformation.notes["blended_fraction"] == pytest.approx(share, abs=1e-9)
    assert np.array_equal(r.map_x, run.map_x, equal_nan=True)
