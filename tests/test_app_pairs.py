"""Folders of several pairs and photos of different sizes (issue 12, item 8): a
folder of pairs (a fleece's steps, a whole dataset) offers its pairs to pick
from, with next / previous; a photo exactly half the other's size is offered a
resize, which a saved project remembers."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("pytestqt")

from PySide6.QtCore import Qt  # noqa: E402

from tests.test_app_helpers import SAMPLE, _state_dir, window  # noqa: E402,F401
from woolview.io.images import load_image, save_image  # noqa: E402


def _fleece(folder: Path, steps: int, markers: bool = False) -> Path:
    folder.mkdir(parents=True)
    for k in range(steps):
        for src, dst in (("before", f"{k:02d}_00"), ("after", f"{k:02d}_02")):
            shutil.copy(SAMPLE / f"{src}.png", folder / f"{dst}.png")
            if markers and k == 0:
                shutil.copy(SAMPLE / f"{src}_markers.png", folder / f"{dst}_markers.png")
    return folder


def test_a_folder_of_pairs_offers_them_and_steps_through(qtbot, window, tmp_path):
    folder = _fleece(tmp_path / "fleece07", 3)
    offered = []
    window.prompts.choose_item = lambda title, text, items: offered.append(items) or 1
    assert window.open_input([folder])
    assert offered == [["fleece07/00", "fleece07/01", "fleece07/02"]]
    s = window.model.session
    assert s.pair.before_path == folder / "01_00.png" and s.name == "fleece07/01"
    browser = window.pair_browser
    assert window.docks["pairs"].isVisible() and browser.list.count() == 3
    assert browser.list.currentRow() == 1 and "2 of 3" in browser.root.text()

    qtbot.keyClick(window, Qt.Key.Key_Right, Qt.KeyboardModifier.AltModifier)
    assert window.model.session.pair.before_path == folder / "02_00.png"
    assert not window.act["next_pair"].isEnabled() and not browser.next.isEnabled()
    qtbot.mouseClick(browser.previous, Qt.MouseButton.LeftButton)
    qtbot.keyClick(window, Qt.Key.Key_Left, Qt.KeyboardModifier.AltModifier)
    assert window.model.session.pair.before_path == folder / "00_00.png"
    item = browser.list.item(2)  # a double-click on a row opens it
    rect = browser.list.visualItemRect(item)
    qtbot.mouseClick(browser.list.viewport(), Qt.MouseButton.LeftButton, pos=rect.center())
    qtbot.mouseDClick(browser.list.viewport(), Qt.MouseButton.LeftButton, pos=rect.center())
    assert window.model.session.pair.before_path == folder / "02_00.png"


def test_a_dataset_folder_lists_every_fleece_and_cancel_opens_nothing(qtbot, window, tmp_path):
    _fleece(tmp_path / "data" / "fleece00", 1, markers=True)
    _fleece(tmp_path / "data" / "fleece01", 2)
    offered = []
    window.prompts.choose_item = lambda title, text, items: offered.append(items) or None
    assert not window.open_input([tmp_path / "data"])
    assert offered == [["fleece00/00", "fleece01/00", "fleece01/01"]]
    assert window.model.session is None and not window.messages
    assert "◆ markers" in window.pair_browser.list.item(0).text()
    window.prompts.choose_item = lambda title, text, items: 0
    assert window.open_input([tmp_path / "data"])
    assert window.model.session.marker_images is not None  # the dataset's marker photos


def _half(path: Path, out: Path) -> None:
    img = load_image(path)
    save_image(out, cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2),
                               interpolation=cv2.INTER_AREA))


def test_a_half_size_photo_is_offered_a_resize(qtbot, window, tmp_path):
    folder = tmp_path / "pair"
    folder.mkdir()
    shutil.copy(SAMPLE / "before.png", folder / "before.png")
    shutil.copy(SAMPLE / "before_markers.png", folder / "before_markers.png")
    _half(SAMPLE / "after.png", folder / "after.png")
    _half(SAMPLE / "after_markers.png", folder / "after_markers.png")
    asked = []
    window.prompts.ask = lambda title, text, buttons=("Yes", "No"): asked.append(text) or "Cancel"
    assert not window.open_pair(folder / "before.png", folder / "after.png")
    assert "exactly half" in asked[-1] and window.model.session is None
    window.prompts.ask = lambda title, text, buttons=("Yes", "No"): buttons[0]
    assert window.open_pair(folder / "before.png", folder / "after.png")
    s = window.model.session
    assert s.pair.after.shape == s.pair.before.shape == (514, 1232, 3)
    assert s.resized == "after" and s.marker_scale == (1.0, 2.0)
    qtbot.waitUntil(lambda: window.model.markers is not None, timeout=20000)
    mk = window.model.markers
    paired = mk.pair >= 0
    from woolview.io.dataset import dataset_pair_for
    from woolview.markers import load_marker_truth

    truth = load_marker_truth(dataset_pair_for(SAMPLE / "before.png",
                                               SAMPLE / "after.png")).to_table()
    assert paired.sum() >= (truth.pair >= 0).sum() - 3
    # after markers found on the half-size photo lie where the full-size photo has them
    d = np.linalg.norm(mk.after_xy[:, None] - truth.after_xy[None], axis=2).min(axis=1)
    assert np.median(d) < 2.0

    path = tmp_path / "p.woolview"
    assert window.save_project(path)
    assert json.loads(path.read_text())["ui"]["resize"] == "after"
    window.close_session()
    window.prompts.ask = lambda *a: pytest.fail("a saved resize is not asked again")
    assert window.open_project(path)
    assert window.model.session.pair.after.shape == (514, 1232, 3)
