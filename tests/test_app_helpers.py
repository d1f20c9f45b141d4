"""Shared pieces of the app tests: the window fixture, the sample's registration,
and a user's mouse on a photo view (press, moves, release at image positions)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from PySide6.QtCore import QPoint, Qt  # noqa: E402

from woolview.app.main_window import MainWindow  # noqa: E402
from woolview.core.config import preset  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_data"

# the sample pair is at half the rig's resolution: dense lengths halved as in
# tests/test_dense.py (HALF_RES); no seeding rounds and a thinned grid keep a run
# near 2 s of CPU (about 500 dense matches, more than layers.DENSE_LAYER)
DENSE = preset("dense").with_overrides({f"dense.{k}": v for k, v in {
    "grid_step": 6, "cover_radius": 8.0, "bin_size": 4, "search_radius": 16, "search_step": 2,
    "seed_rounds": 0, "max_points": 1000}.items()})


@lru_cache(maxsize=1)
def sample_result():
    """One sparse registration of the sample pair, shared by the editing tests."""
    from woolview.io import load_pair
    from woolview.pipeline import register

    return register(load_pair(SAMPLE / "before.png", SAMPLE / "after.png", name="sample"),
                    preset("sparse"))


@pytest.fixture(autouse=True)
def _state_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("WOOLVIEW_STATE_DIR", str(tmp_path / "state"))


@pytest.fixture
def window(qtbot):
    w = MainWindow(confirm=False, autosave_seconds=3600)
    qtbot.addWidget(w)
    w.resize(1400, 900)
    w.show()
    qtbot.waitExposed(w)
    yield w
    w.close()


def wait_final_solve(qtbot, w: MainWindow, timeout: int = 20000) -> None:
    m = w.model
    qtbot.waitUntil(lambda: m.output is not None and not m.output.preview
                    and m.output.generation == m._generation and m.solve_idle, timeout=timeout)


def opened_with_result(qtbot, w: MainWindow, folder: Path = SAMPLE) -> None:
    """Open the sample pair and give it the shared registration."""
    assert w.open_pair(folder / "before.png", folder / "after.png", name="sample")
    with qtbot.waitSignal(w.taskFinished, timeout=20000):  # marker detection
        pass
    w.tasks.apply_run(sample_result())
    qtbot.waitUntil(lambda: w.model.output is not None, timeout=10000)


def view_of(w: MainWindow, name: str):
    return {"before": w.before_view, "after": w.after_view, "overlay": w.overlay_view}[name]


def click(qtbot, w: MainWindow, view: str, x: float, y: float,
          button: Qt.MouseButton = Qt.MouseButton.LeftButton) -> None:
    """A click on image point ``(x, y)`` of ``view``, as a user makes it."""
    v = view_of(w, view)
    qtbot.mouseClick(v.graphics.viewport(), button, pos=v.widget_pos(x, y))


def hover(qtbot, w: MainWindow, view: str, x: float, y: float) -> None:
    """Rest the pointer on image point ``(x, y)`` (no button down)."""
    v = view_of(w, view)
    qtbot.wait(15)  # pyqtgraph drops hover moves closer than 10 ms apart
    qtbot.mouseMove(v.graphics.viewport(), v.widget_pos(x, y))


def drag(qtbot, w: MainWindow, view: str, x: float, y: float, dx: int, dy: int,
         button: Qt.MouseButton = Qt.MouseButton.LeftButton, steps: int = 6) -> None:
    """Press on image point ``(x, y)``, move ``(dx, dy)`` screen px in steps, release."""
    v = view_of(w, view)
    vp = v.graphics.viewport()
    start = v.widget_pos(x, y)
    qtbot.mousePress(vp, button, pos=start)
    for k in range(1, steps + 1):
        qtbot.mouseMove(vp, start + QPoint(round(dx * k / steps), round(dy * k / steps)))
    qtbot.mouseRelease(vp, button, pos=start + QPoint(dx, dy))


def lonely_handle(w: MainWindow, side: str = "before", clearance: float = 6.0,
                  start: int = 0) -> int:
    """An active correspondence well inside the view of ``side``, with no other
    drawn point within ``clearance`` px."""
    t = w.model.matches
    xy = t.before_xy if side == "before" else t.after_xy
    mk = w.model.markers
    others = [] if mk is None else [mk.before_xy if side == "before" else mk.after_xy]
    r = view_of(w, side).vb.viewRect().adjusted(60, 60, -60, -60)
    for i in t.handle_index()[start:]:
        if not (r.left() < xy[i, 0] < r.right() and r.top() < xy[i, 1] < r.bottom()):
            continue
        d = np.hypot(*(xy - xy[i]).T)
        d[i] = np.inf
        near_marker = any(len(o) and np.hypot(*(o - xy[i]).T).min() < 20 for o in others)
        if d.min() > clearance and not near_marker:
            return int(i)
    raise AssertionError("no isolated handle")
