"""The app keeps every correspondence a run produced, with its origin and weight:
a ``dense`` run in the app is the pipeline's registration, its dense rows show
in the Dense layer, survive edits, undo, save and reopen (also of a schema 1
project), and the progress and status of a run tell the truth."""

from __future__ import annotations

import json
import shutil
from functools import lru_cache

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from PySide6.QtCore import Qt  # noqa: E402

from tests.test_app_helpers import (  # noqa: E402,F401  (fixtures)
    DENSE,
    SAMPLE,
    _state_dir,
    wait_final_solve,
    window,
)
from woolview import project as pj  # noqa: E402
from woolview.app import commands as cmd  # noqa: E402
from woolview.app.main_window import MainWindow  # noqa: E402
from woolview.app.model import Selection  # noqa: E402
from woolview.app.task_controller import overall_fraction  # noqa: E402
from woolview.core.config import preset  # noqa: E402
from woolview.core.tables import MatchTable  # noqa: E402
from woolview.fitting import FIT_STAGES, RegistrationResult, fit  # noqa: E402
from woolview.pipeline import (
    STAGES,  # noqa: E402
    run_stages,  # noqa: E402
)

# the shipped classifier was trained on 8 px SIFT cells; these half-resolution runs use 4 px
pytestmark = pytest.mark.filterwarnings("ignore:dense model was trained:UserWarning")

SAVED_XY_ATOL = 0.0
"""Project files keep coordinates at full precision (``MatchTable.to_json``), px."""
REFIT_MAP_ATOL = 0.0
"""A reopened project's map against the pipeline's, px: the same correspondences
give the same fit, bit for bit."""
WARM_MAP_ATOL = 0.25
"""After edits and their undo, px, anywhere on the map: the warm-started re-solve stops at
the configured tolerance (``deform.tol`` 0.02 px, largest vertex step) from another start
than a fresh fit does. Measured max 0.027 px with a one-MLP classifier, 0.11 px with the
shipped three-member one."""
WARM_MAP_P99 = 0.05
"""The same, for 99 % of the map's pixels: measured 0.024 px."""


@lru_cache(maxsize=1)
def sample_pair():
    from woolview.io import load_pair

    return load_pair(SAMPLE / "before.png", SAMPLE / "after.png", name="sample")


@lru_cache(maxsize=1)
def dense_reference() -> RegistrationResult:
    """``woolview.pipeline.register`` of the sample pair with :data:`DENSE`."""
    from woolview.pipeline import register

    return register(sample_pair(), DENSE)


def open_with_dense_result(qtbot, w: MainWindow) -> RegistrationResult:
    """The sample pair in the app with the pipeline's dense result applied as a
    finished run applies it."""
    assert w.open_pair(SAMPLE / "before.png", SAMPLE / "after.png", name="sample")
    with qtbot.waitSignal(w.taskFinished, timeout=20000):  # marker detection
        pass
    ref = dense_reference()
    w.tasks.apply_run(ref)
    qtbot.waitUntil(lambda: w.model.output is not None, timeout=10000)
    return ref


def dense_rows(t: MatchTable) -> np.ndarray:
    return np.flatnonzero(t.origin == "dense")


def assert_same_correspondences(a, b, atol: float = 0.0) -> None:
    for name in ("before_xy", "after_xy", "weight"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=atol,
                                   err_msg=name)
    np.testing.assert_array_equal(a.origin, b.origin)


def map_difference(r: RegistrationResult, ref: RegistrationResult) -> float:
    assert np.array_equal(np.isnan(r.map_x), np.isnan(ref.map_x))
    return float(max(np.nanmax(np.abs(r.map_x - ref.map_x)),
                     np.nanmax(np.abs(r.map_y - ref.map_y))))


def test_run_stages_follow_the_config():
    optional = ("dense", "physics", "refine")  # stages only some presets run
    assert run_stages(preset("sparse")) == tuple(s for s in STAGES if s not in optional)
    assert run_stages(DENSE) == tuple(s for s in STAGES if s != "physics")
    assert "dense" in STAGES
    assert run_stages(preset("sparse").with_overrides({"deform.method": "none"})) == (
        "segment", *FIT_STAGES[1:])
    stages = run_stages(preset("sparse"))
    assert overall_fraction(stages, "deform", 0.0) == pytest.approx(4 / 7)
    assert overall_fraction(stages, "skirting", 1.0) == 1.0
    assert overall_fraction(stages, "dense", 0.5) is None


def test_dense_run_in_the_app_is_the_pipelines(qtbot, window, tmp_path):
    m = window.model
    for name in ("before.png", "after.png"):  # without the marker photos: the run alone
        shutil.copy(SAMPLE / name, tmp_path / name)
    assert window.open_pair(tmp_path / "before.png", tmp_path / "after.png", name="sample")
    bar: list[int] = []
    window.run_panel.progress.valueChanged.connect(bar.append)
    stages: list[str] = []
    with qtbot.waitSignal(window.runFinished, timeout=60000) as blocker:
        task = window.start_run(DENSE)
        task.signals.progress.connect(lambda stage, f: stages.append(stage))
        ref = dense_reference()  # while the app's worker runs
    assert blocker.args == ["finished"]
    wait_final_solve(qtbot, window)
    r = m.result
    n_dense = len(ref.dense_matches)
    assert n_dense > 0

    # the pipeline's registration, not a re-solve with the sparse handles only
    assert np.array_equal(r.map_x, ref.map_x, equal_nan=True)
    assert np.array_equal(r.map_y, ref.map_y, equal_nan=True)
    assert_same_correspondences(r.correspondences, ref.correspondences)
    xy = ref.correspondences.before_xy
    assert np.array_equal(r.deformation.transform(xy), ref.deformation.transform(xy))
    assert "solve" not in m.output.seconds and m.solves_done == 1
    assert m.engine.deformation is r.deformation

    # every correspondence is in the table, the fitted ones active, in their layers
    t = m.matches
    assert len(t) == len(ref.putative) + n_dense
    assert_same_correspondences(t.handles(), ref.correspondences)
    assert t.layer_counts()["dense"] == n_dense
    assert window.layer_panel.counts["dense"].text() == str(n_dense)
    dots = window.match_layers["before"].items["dense"][0]
    assert len(dots.data) == n_dense and dots.isVisible()
    # the run's counts in the command line's words: grown apart from the flow's
    grown, flow = ref.stages["dense"]["accepted"], ref.stages.get("refine", {}).get("matches", 0)
    assert grown + flow == n_dense
    assert f"{grown} grown" in window.run_panel.stage.text()
    assert (f"{flow} from the flow" in window.run_panel.stage.text()) == (flow > 0)

    # the run panel gives back the settings the run had (Ctrl+R repeats it)
    assert window.run_panel.config() == DENSE
    # the progress bar goes forward by at most one stage at a time, through dense
    assert "dense" in stages
    assert bar == sorted(bar) and bar[-1] == 1000
    assert max(np.diff([0, *bar])) <= 1000 / len(run_stages(DENSE)) + 1


def test_edits_of_dense_rows_undo_and_redo(qtbot, window):
    ref = open_with_dense_result(qtbot, window)
    m = window.model
    original = m.matches.copy()
    n_dense = len(ref.dense_matches)
    rows = dense_rows(m.matches)

    m.undo.push(cmd.DeleteMatches(m, [int(rows[0]), int(rows[1]), int(rows[2])]))
    wait_final_solve(qtbot, window)
    assert m.output.rebuilt
    assert m.result.correspondences.counts()["dense"] == n_dense - 3
    assert window.layer_panel.counts["dense"].text() == str(n_dense - 3)

    i = int(dense_rows(m.matches)[10])
    p = m.matches.before_xy[i:i + 1]
    table = window.match_table.table_model
    assert table.headerData(9, Qt.Orientation.Horizontal) == "Weight"
    assert table.data(table.index(i, 1)) == "Dense"
    assert table.data(table.index(i, 9)) == f"{m.matches.weight[i]:.2f}"
    assert "origin dense" in window.tools.describe(Selection("match", i, "before"))
    old = m.matches.position(i, "after")
    new = (old[0] + 12.0, old[1])
    m.undo.push(cmd.MoveMatch(m, i, "after", old, new, False))
    wait_final_solve(qtbot, window)
    assert m.matches.origin[i] == "dense" and m.matches.edited[i]
    assert m.result.deformation.transform(p)[0, 0] > ref.deformation.transform(p)[0, 0] + 2

    m.undo.push(cmd.SetMatchesActive(m, [i], False))
    wait_final_solve(qtbot, window)
    assert window.layer_panel.counts["dense"].text() == f"{n_dense - 3} (1 off)"
    assert m.result.correspondences.counts()["dense"] == n_dense - 4

    for _ in range(3):
        m.undo.undo()
    wait_final_solve(qtbot, window)
    for name in ("before_xy", "after_xy", "score", "origin", "active", "kept", "edited",
                 "weight"):
        np.testing.assert_array_equal(getattr(m.matches, name), getattr(original, name),
                                      err_msg=name)
    assert_same_correspondences(m.result.correspondences, ref.correspondences)
    assert map_difference(m.result, ref) < WARM_MAP_ATOL
    d = np.hypot(m.result.map_x - ref.map_x, m.result.map_y - ref.map_y)
    assert np.percentile(d[np.isfinite(d)], 99) < WARM_MAP_P99

    for _ in range(3):
        m.undo.redo()
    wait_final_solve(qtbot, window)
    assert m.result.correspondences.counts()["dense"] == n_dense - 4
    assert m.matches.position(i, "after") == new and not m.matches.active[i]


def test_save_and_reopen_keeps_the_dense_rows(qtbot, window, tmp_path):
    ref = open_with_dense_result(qtbot, window)
    m = window.model
    n_dense = len(ref.dense_matches)
    # a weight other than 1 on a row that is no handle: kept, and the fit unchanged
    off = int(np.flatnonzero(~m.matches.active)[0])
    m.matches.weight[off] = 0.25
    saved = m.matches.copy()
    window.layer_panel.boxes["kept"].setChecked(False)
    window.set_overlay_mode("checker")
    path = tmp_path / "dense.woolview"
    assert window.save_project(path)
    doc = json.loads(path.read_text())
    assert doc["schema"] == pj.SCHEMA and "weight" in doc["matches"]["columns"]
    assert doc["summary"]["counts"]["dense_matches"] == n_dense

    assert window.close_session()
    window.layer_panel.boxes["kept"].setChecked(True)
    window.set_overlay_mode("blend")
    bar: list[int] = []
    window.run_panel.progress.valueChanged.connect(bar.append)
    with qtbot.waitSignal(window.runFinished, timeout=30000) as blocker:  # the re-fit
        assert window.open_project(path)
    assert blocker.args == ["finished"]
    wait_final_solve(qtbot, window)

    t = m.matches
    assert len(t) == len(saved)
    for name in ("origin", "active", "kept", "edited", "weight"):
        np.testing.assert_array_equal(getattr(t, name), getattr(saved, name), err_msg=name)
    np.testing.assert_allclose(t.before_xy, saved.before_xy, rtol=0, atol=SAVED_XY_ATOL)
    np.testing.assert_allclose(t.after_xy, saved.after_xy, rtol=0, atol=SAVED_XY_ATOL)
    assert window.layer_panel.counts["dense"].text() == str(n_dense)
    assert t.weight[off] == 0.25 and not t.active[off]

    # the re-fit is fitting.fit of the saved correspondences, and close to the pipeline's
    r = m.result
    assert set(r.timings) == set(FIT_STAGES) and "solve" not in m.output.seconds
    assert_same_correspondences(r.correspondences, ref.correspondences, atol=SAVED_XY_ATOL)
    reopened = pj.load_project(path)
    assert reopened.flow_disagreement is not None  # the run's refinement, to place the spline
    assert np.array_equal(m.session.disagreement, reopened.flow_disagreement, equal_nan=True)
    again = fit(sample_pair(), reopened.matches.handles(), DENSE,
                disagreement=reopened.flow_disagreement)
    assert np.array_equal(r.map_x, again.map_x, equal_nan=True)
    assert np.array_equal(r.map_y, again.map_y, equal_nan=True)
    assert map_difference(r, ref) <= REFIT_MAP_ATOL
    counts = r.summary()["counts"]
    assert counts["dense_matches"] == n_dense
    assert counts["kept_matches"] == int(ref.inliers.sum())
    assert counts["putative_matches"] == len(ref.putative)
    assert r.stages == ref.stages

    # the display the project was saved with, and a bar that moved stage by stage
    assert not window.layer_panel.is_visible("kept") and window.overlay_view.mode == "checker"
    assert bar == sorted(bar) and bar[-1] == 1000
    assert max(np.diff([0, *bar])) <= 1000 / len(FIT_STAGES) + 1
    assert window.run_panel.config() == DENSE


def test_reopen_a_schema_1_project(qtbot, window, tmp_path):
    ref = dense_reference()
    table = MatchTable.from_result(ref)
    project = pj.Project(before=SAMPLE / "before.png", after=SAMPLE / "after.png",
                         name="old", config=DENSE, matches=table)
    doc = project.to_json(folder=tmp_path)
    columns = doc["matches"]["columns"]
    k = columns.index("weight")
    doc["schema"] = 1
    doc["matches"] = {"columns": columns[:k] + columns[k + 1:],
                      "rows": [r[:k] + r[k + 1:] for r in doc["matches"]["rows"]]}
    path = tmp_path / "old.woolview"
    path.write_text(json.dumps(doc))

    with qtbot.waitSignal(window.runFinished, timeout=30000) as blocker:
        assert window.open_project(path)
    assert blocker.args == ["finished"] and not window.messages
    wait_final_solve(qtbot, window)
    t = window.model.matches
    assert len(t) == len(table) and np.all(t.weight == 1.0)
    np.testing.assert_array_equal(t.origin, table.origin)
    assert (t.origin == "dense").sum() == len(ref.dense_matches) > 0
    r = window.model.result
    assert len(r.correspondences) == len(ref.correspondences)
    assert np.all(r.correspondences.weight == 1.0)
    assert map_difference(r, ref) <= REFIT_MAP_ATOL  # the pipeline's weights are all 1 too
    assert not window.isWindowModified()

    assert window.save_project()
    resaved = json.loads(path.read_text())
    assert resaved["schema"] == pj.SCHEMA and "weight" in resaved["matches"]["columns"]


def test_cancel_in_the_dense_stage_leaves_no_stale_progress(qtbot, window):
    assert window.open_sample(run=False)
    window.start_run(DENSE)
    qtbot.waitUntil(lambda: "dense" in window.stage_label.text(), timeout=30000)
    with qtbot.waitSignal(window.runFinished, timeout=30000) as blocker:
        window.cancel_run()
    assert blocker.args == ["cancelled"]
    assert window.model.result is None and not window.messages
    assert window.stage_label.text() == "Registering: cancelled"
    assert window.run_panel.stage.text() == "Cancelled"
    assert window.run_panel.progress.value() == 0 and window.run_panel.run_button.isEnabled()
    window.statusBar().clearMessage()  # what shows once the passing message is gone
    assert "%" not in window.stage_label.text()
