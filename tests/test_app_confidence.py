"""The app's Confidence layer: the run's map shown without working it out again, a
re-solve's map worked out in a worker only while the layer is on (once per re-solve,
never per drag step), and the skirting line's unsure stretches dashed."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from tests.test_app_helpers import (  # noqa: E402,F401
    drag,
    lonely_handle,
    opened_with_result,
    wait_final_solve,
    window,
)
from woolview.app.confidence_controller import confidence_rgba  # noqa: E402
from woolview.app.layers import unsure_stretches  # noqa: E402


def _move_a_handle(qtbot, w, dx, dy, steps=6):
    """Drag a handle's after end in move mode (E) and wait for the full re-solve."""
    from PySide6.QtCore import Qt

    before = w.model.result
    if w.tools.mode != "move":
        qtbot.keyClick(w, Qt.Key.Key_E)
    i = lonely_handle(w, "after", clearance=10.0, start=40)
    drag(qtbot, w, "after", *w.model.matches.position(i, "after"), dx, dy, steps=steps)
    wait_final_solve(qtbot, w)
    qtbot.waitUntil(lambda: w.model.result is not before, timeout=10000)


def _shown(w):
    c = w.confidence
    return c.current is not None and c.current.result is w.model.result


def test_the_layer_shows_the_confidence_and_follows_re_solves(qtbot, window):
    w = window
    opened_with_result(qtbot, w)
    c = w.confidence
    box = w.layer_panel.boxes["confidence"]
    assert not box.isChecked() and c.current is None  # off by default: nothing worked out
    # a re-solve with the layer off works nothing out either
    w.before_view.show_region(300, 100, 900, 400)
    _move_a_handle(qtbot, w, 12, 8)
    assert w.model.result.confidence is None and c.computations == 0

    box.setChecked(True)
    qtbot.waitUntil(lambda: _shown(w), timeout=10000)
    assert c.computations == 1
    r = w.model.result
    conf = c.current.confidence
    assert conf.shape == r.before_mask.shape and np.isnan(conf[~r.before_mask]).all()
    img = c.item.image
    assert img is not None and img.shape[2] == 4 and c.item.isVisible()
    assert (img[..., 3] > 0).any() and (img[..., 3] == 0).any()  # see-through off the fleece
    assert "unsure" in w.layer_panel.counts["confidence"].text()
    layer = w.views.skirting_layers[0]
    n_unsure = sum(int(f.sum()) for f in c.current.unsure)
    dashed = layer.unsure.getData()[0]
    assert (dashed is not None and len(dashed) > 0) == (n_unsure > 0)

    # a drag: one map for the release, none for the steps of the drag
    _move_a_handle(qtbot, w, -10, 6, steps=8)
    qtbot.waitUntil(lambda: _shown(w), timeout=10000)
    assert c.computations == 2 and c.current.result is w.model.result

    box.setChecked(False)
    assert not c.item.isVisible()
    assert layer.unsure.getData()[0] is None or len(layer.unsure.getData()[0]) == 0
    _move_a_handle(qtbot, w, 8, -8)
    qtbot.wait(400)  # longer than the layer's debounce
    assert c.computations == 2


def test_a_run_brings_its_own_map(qtbot, window):
    """The run's result has its confidence: shown as it is (the worker only draws it)."""
    w = window
    w.layer_panel.boxes["confidence"].setChecked(True)
    opened_with_result(qtbot, w)
    qtbot.waitUntil(lambda: _shown(w), timeout=10000)
    assert w.confidence.current.confidence is w.model.result.confidence


def test_pictures_and_stretches():
    conf = np.array([[np.nan, 0.0, 0.5, 1.0]], np.float32)
    rgba = confidence_rgba(conf)
    assert rgba[0, 0, 3] == 0 and (rgba[0, 1:, 3] > 0).all()
    assert tuple(rgba[0, 1, :3]) == (255, 0, 0) and tuple(rgba[0, 2, :3]) == (255, 255, 0)
    assert tuple(rgba[0, 3, :3]) == (0, 255, 0)
    assert (confidence_rgba(conf, np.array([[0, 1, 0, 0]], bool))[0, :, 3] > 0).tolist() == [
        False, False, True, True]
    line = np.column_stack([np.arange(6.0), np.zeros(6)])
    sure, unsure = unsure_stretches([line], [np.array([0, 0, 1, 1, 0, 0], bool)])
    assert [p[:, 0].tolist() for p in sure] == [[0, 1, 2], [4, 5]]
    assert [p[:, 0].tolist() for p in unsure] == [[2, 3, 4]]
