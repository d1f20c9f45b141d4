"""The run panel's dense classifier: the shipped one or a file from ``train-dense``,
used by the presets that densify, checked when chosen, kept across presets that use it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from tests.test_app_helpers import DENSE, SAMPLE, _state_dir, window  # noqa: E402,F401
from woolview.app.panels import CHOOSE_CLASSIFIER, SHIPPED_CLASSIFIER, RunPanel  # noqa: E402
from woolview.core.config import preset  # noqa: E402
from woolview.dense import MLPEnsemble, load_weights, save_weights  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore:dense model was trained:UserWarning")


def own_classifier(path: Path) -> Path:
    """Two of the shipped classifier's MLPs as a file of its own."""
    shipped = load_weights()
    members = shipped.members[:2] if isinstance(shipped, MLPEnsemble) else [shipped, shipped]
    return save_weights(path, MLPEnsemble(list(members), {**shipped.meta,
                                                          "trained_on": ["fleece07"]}))


def test_panel_uses_the_classifier_only_where_the_preset_densifies(qtbot, tmp_path):
    panel = RunPanel()
    qtbot.addWidget(panel)
    assert not panel.classifier.isEnabled()  # sparse
    assert panel.classifier.currentText() == SHIPPED_CLASSIFIER
    panel.preset.setCurrentText("dense")
    assert panel.classifier.isEnabled() and panel.config().dense.model_path is None
    path = tmp_path / "mine.npz"
    panel.set_classifier(path, "2 MLPs")
    assert panel.classifier.currentText() == "mine.npz"
    assert panel.config().dense.model_path == path
    # a preset that densifies keeps it; one that does not ignores it
    panel.preset.setCurrentText("physics")
    assert panel.config().dense.model_path == path
    panel.preset.setCurrentText("sparse")
    assert not panel.classifier.isEnabled()
    assert panel.config() == preset("sparse")
    panel.preset.setCurrentText("dense")
    assert panel.config().dense.model_path == path
    # a long name keeps its end, where the files of one training differ
    long = tmp_path / "dense_mlp_without_fleece02.npz"
    panel.set_classifier(long)
    assert panel.classifier.currentText() == "dense…fleece02.npz"
    assert panel.config().dense.model_path == long
    panel.set_classifier(path)
    # choosing it again adds no second entry; the shipped one is still there
    panel.set_classifier(path)
    assert [panel.classifier.itemText(i) for i in range(panel.classifier.count())] == [
        SHIPPED_CLASSIFIER, "mine.npz", "dense…fleece02.npz", CHOOSE_CLASSIFIER]
    panel.set_classifier(None)
    assert panel.config() == preset("dense")
    # a configuration that names a classifier (a project's) shows it
    panel.set_config(preset("dense").with_overrides({"dense.model_path": str(path)}))
    assert panel.classifier.currentText() == "mine.npz"
    panel.set_running(True)
    assert not panel.classifier.isEnabled()
    panel.set_running(False)
    assert panel.classifier.isEnabled()


def test_choosing_other_file_asks_the_controller_and_keeps_the_choice(qtbot):
    panel = RunPanel()
    qtbot.addWidget(panel)
    panel.preset.setCurrentText("dense")
    asked = []
    panel.classifierFileRequested.connect(lambda: asked.append(True))
    panel.classifier.activated.emit(panel.classifier.findText(CHOOSE_CLASSIFIER))
    assert asked == [True]
    assert panel.classifier.currentText() == SHIPPED_CLASSIFIER
    assert panel.classifier_path() is None


def test_a_chosen_classifier_is_checked_and_used_by_the_run(qtbot, window, tmp_path):
    errors = []
    window.prompts.show_error = lambda title, text, details="": errors.append((title, text))
    bad = tmp_path / "broken.npz"
    bad.write_bytes(b"not a model")
    window.prompts.choose_open_file = lambda *a, **k: bad
    assert window.tasks.choose_classifier() is None
    assert errors and errors[0][0] == "Cannot use this classifier"
    assert "cannot read dense model" in errors[0][1]
    assert window.run_panel.classifier_path() is None

    good = own_classifier(tmp_path / "mine.npz")
    window.prompts.choose_open_file = lambda *a, **k: good
    assert window.open_pair(SAMPLE / "before.png", SAMPLE / "after.png", name="sample")
    with qtbot.waitSignal(window.taskFinished, timeout=20000):  # marker detection
        pass
    window.run_panel.set_config(DENSE)
    panel = window.run_panel
    panel.classifier.activated.emit(panel.classifier.findText(CHOOSE_CLASSIFIER))
    assert panel.classifier_path() == good
    index = panel.classifier.currentIndex()
    assert "2 MLPs, trained on fleece07" in panel.classifier.itemData(index, 3)  # tooltip
    with qtbot.waitSignal(window.runFinished, timeout=60000) as blocker:
        window.start_run()
    assert blocker.args == ["finished"]
    assert window.model.session.config.dense.model_path == good
    assert window.run_panel.stage.text().endswith("(classifier mine.npz)")
    result = window.model.result
    assert result.config.dense.model_path == good
    assert (result.correspondences.origin == "dense").sum() > 0
    assert np.isfinite(result.map_x).any()
    # the project keeps it: reopened, the panel shows it again
    project = tmp_path / "p.woolview"
    assert window.save_project(project)
    assert window.close_session()
    window.run_panel.set_config(preset("sparse"))
    with qtbot.waitSignal(window.runFinished, timeout=30000):  # the re-fit
        assert window.open_project(project)
    assert window.model.session.config.dense.model_path == good
    assert panel.classifier_path() == good and panel.classifier.currentText() == "mine.npz"
