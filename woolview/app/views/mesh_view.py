"""The simulated fleece in 3D (pyvista): the rest mesh moved with the particles of a
frame, torn faces dropped, coloured by damage.

Where a display allows, an interactive VTK widget (pyvistaqt: drag rotates, the
wheel zooms); otherwise a picture rendered off screen. Which one is decided at
run time, and only after a child process has rendered a test picture: VTK
crashes the whole process when OpenGL cannot start, so it is tried in a process
of its own first (once per session, in the background). Where that fails the
view says why and the 2D frames stay the way to watch the pull.

``WOOLVIEW_3D`` forces a choice: ``interactive``, ``offscreen`` or ``off``.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtGui import QGuiApplication, QImage, QPixmap
from PySide6.QtWidgets import QLabel, QSizePolicy, QStackedWidget, QVBoxLayout, QWidget

from ..simulate_jobs import SimulationRun, damage_colours, frame_mesh

__all__ = ["BACKENDS", "MeshView", "choose_backend", "probe_opengl"]

BACKENDS = ("interactive", "offscreen", "none")
DISPLAY_PLATFORMS = ("xcb", "wayland", "windows", "cocoa")
"""Qt platforms with a real screen (an interactive VTK widget can live there)."""
PROBE_SCRIPT = """
import pyvista as pv
p = pv.Plotter(off_screen=True, window_size=(64, 48))
p.add_mesh(pv.Sphere())
img = p.screenshot(return_img=True)
name = p.ren_win.GetClassName()
p.close()
print("ok", img.shape[1], img.shape[0], name)
"""
"""Renders a sphere off screen: what the child process of :func:`probe_opengl` runs."""
PROBE_TIMEOUT_S = 120.0
_probe_cache: dict[tuple, tuple[bool, str]] = {}

BackgroundRunner = Callable[[str, Callable[[], Any], Callable[[Any], None]], None]
"""``run(name, fn, on_done)``: ``fn()`` in a worker, ``on_done(result)`` on the UI thread."""


def offscreen_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """The environment for off-screen VTK rendering: with no X display on Linux, VTK is
    told to use EGL at once (not to try X first and warn)."""
    out = dict(os.environ if env is None else env)
    if sys.platform.startswith("linux") and not out.get("DISPLAY") \
            and not out.get("WAYLAND_DISPLAY"):
        out.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    return out


def probe_opengl(extra_env: dict[str, str] | None = None) -> tuple[bool, str]:
    """Whether VTK can render off screen here, tried in a child process.

    Returns
    -------
    ok : bool
    detail : str
        The render window class used, or why it failed (a crash's signal, or the
        last line of VTK's error output).
    """
    env = offscreen_env({**os.environ, **(extra_env or {})})
    key = tuple(sorted((extra_env or {}).items()))
    if key in _probe_cache:
        return _probe_cache[key]
    try:
        proc = subprocess.run([sys.executable, "-c", PROBE_SCRIPT], capture_output=True,
                              text=True, timeout=PROBE_TIMEOUT_S, env=env)
    except subprocess.TimeoutExpired:
        out = (False, f"a test render took over {PROBE_TIMEOUT_S:.0f} s")
    except OSError as exc:
        out = (False, f"cannot start a test render: {exc}")
    else:
        words = proc.stdout.split()
        if proc.returncode == 0 and words[:1] == ["ok"]:
            out = (True, words[-1])
        else:
            lines = [_plain(ln) for ln in proc.stderr.splitlines() if ln.strip()]
            errors = [ln for ln in lines if "ERR" in ln or "Error" in ln] or lines
            last = errors[-1][:200] if errors else "no output"
            how = (f"crashed (signal {-proc.returncode})" if proc.returncode < 0
                   else f"failed (exit {proc.returncode})")
            out = (False, f"OpenGL test render {how}: {last}")
    _probe_cache[key] = out
    return out


def _plain(line: str) -> str:
    """A line of VTK's log without its colours and its time / thread / source prefix."""
    line = re.sub(r"\x1b\[[0-9;]*m", "", line).strip()
    return line.split("| ", 1)[1].strip() if "| " in line else line


def choose_backend(platform: str | None = None, forced: str | None = None) -> str:
    """``"interactive"`` where Qt shows a real screen with OpenGL and pyvistaqt is
    installed, else ``"offscreen"``; ``"none"`` when turned off (``WOOLVIEW_3D=off``).
    The test render of :func:`probe_opengl` must pass before either is used."""
    forced = (forced if forced is not None else os.environ.get("WOOLVIEW_3D", "")).lower()
    if forced in ("off", "none", "0"):
        return "none"
    if forced == "offscreen":
        return "offscreen"
    platform = platform if platform is not None else QGuiApplication.platformName()
    if platform not in DISPLAY_PLATFORMS and forced != "interactive":
        return "offscreen"
    os.environ.setdefault("QT_API", "pyside6")  # qtpy (under pyvistaqt): the app's binding
    try:
        import pyvistaqt  # noqa: F401
    except ImportError:
        return "offscreen"
    from PySide6.QtGui import QOpenGLContext

    ctx = QOpenGLContext()
    return "interactive" if ctx.create() else "offscreen"


class MeshView(QWidget):
    """The 3D view of a simulation frame; see the module docstring.

    Parameters
    ----------
    run_in_background : BackgroundRunner, optional
        Runs the OpenGL test render off the UI thread (set later with
        :meth:`set_runner`; without one the view stays a message).
    """

    backendReady = Signal(str)
    """The 3D view started: ``"interactive"``, ``"offscreen"`` or ``"none"`` (it cannot)."""
    rendered = Signal(int)
    """A frame is on screen."""

    def __init__(self, run_in_background: BackgroundRunner | None = None,
                 parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.runner = run_in_background
        self.backend: str | None = None
        """None until decided; then one of :data:`BACKENDS`."""
        self.reason = ""
        self.run: SimulationRun | None = None
        self.frame = -1
        self._shown = -1
        self._plotter: Any = None
        self._starting = False
        self._meshes: dict[int, Any] = {}
        self._camera_set = False
        self._closed = False
        self.last_image: np.ndarray | None = None
        """The last off-screen picture (RGB)."""
        self.render_seconds = 0.0
        self.message = QLabel("3D view: simulate to see the deformed fleece")
        self.message.setWordWrap(True)
        self.message.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.message.setStyleSheet("color: #9aa0a8; padding: 8px")
        self.picture = QLabel()
        self.picture.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.picture.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Ignored)
        self.picture.setMinimumSize(80, 60)
        self.picture.setToolTip("The deformed fleece, coloured by damage (rendered off screen: "
                                "no interactive 3D here)")
        self.stack = QStackedWidget()
        self.stack.addWidget(self.message)
        self.stack.addWidget(self.picture)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.stack)
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(30)
        self._timer.timeout.connect(self._render)

    def set_runner(self, run_in_background: BackgroundRunner) -> None:
        self.runner = run_in_background

    # --- what to show

    def set_run(self, run: SimulationRun | None) -> None:
        self.run = run
        self._meshes = {}
        self._camera_set = False
        self._shown = -1
        if run is None:
            self.frame = -1
            if self.backend in (None, "offscreen", "interactive"):
                self._show_message("3D view: simulate to see the deformed fleece")
            return
        self.start()

    def show_frame(self, k: int) -> None:
        self.frame = int(k)
        if self.backend in ("offscreen", "interactive"):
            self._timer.start()

    # --- starting the backend

    def start(self) -> None:
        """Decide the backend and test OpenGL (once; in the background)."""
        if self.backend is not None or self._starting:
            if self.backend in ("offscreen", "interactive"):
                self._timer.start()
            return
        choice = choose_backend()
        if choice == "none":
            self._fail("3D view turned off (WOOLVIEW_3D=off)")
            return
        if self.runner is None:
            self._fail("3D view unavailable: nothing to test OpenGL with")
            return
        self._starting = True
        self._show_message("Starting the 3D view (testing OpenGL)…")

        def tested(out: Any) -> None:
            self._starting = False
            if self._closed:
                return
            ok, detail = out if isinstance(out, tuple) else (False, str(out))
            if not ok:
                self._fail(f"3D view unavailable: {detail}")
                return
            self._create(choice)

        self.runner("probe_3d", _probe_and_import, tested)

    def _create(self, choice: str) -> None:
        try:
            if choice == "interactive":
                from pyvistaqt import QtInteractor

                self._plotter = QtInteractor(self)
                self._plotter.set_background((22, 23, 26))
                self.stack.addWidget(self._plotter.interactor)
                self.stack.setCurrentWidget(self._plotter.interactor)
            else:
                import pyvista as pv

                os.environ.update({k: v for k, v in offscreen_env().items()
                                   if k == "VTK_DEFAULT_OPENGL_WINDOW"})
                self._plotter = pv.Plotter(off_screen=True, window_size=self._size())
                self._plotter.set_background((22, 23, 26))
                self.stack.setCurrentWidget(self.picture)
        except Exception as exc:  # noqa: BLE001 (any VTK trouble: the 2D view stays)
            self._plotter = None
            self._fail(f"3D view unavailable: {type(exc).__name__}: {exc}")
            return
        self.backend = choice
        self.backendReady.emit(choice)
        self._timer.start()

    def _fail(self, reason: str) -> None:
        self.backend = "none"
        self.reason = reason
        self._show_message(f"{reason}. The frames view shows the simulation in 2D.")
        self.backendReady.emit("none")

    def _show_message(self, text: str) -> None:
        self.message.setText(text)
        self.stack.setCurrentWidget(self.message)

    # --- rendering

    def _size(self) -> tuple[int, int]:
        return (max(160, self.stack.width()), max(120, self.stack.height()))

    def _mesh(self, k: int) -> Any:
        import pyvista as pv

        if k not in self._meshes:
            assert self.run is not None
            verts, faces, damage = frame_mesh(self.run, k)
            flat = np.column_stack([np.full(len(faces), 3), faces]).ravel()
            mesh = pv.PolyData(verts, flat)
            mesh.point_data["rgb"] = damage_colours(damage)
            if len(self._meshes) > 64:
                self._meshes.pop(next(iter(self._meshes)))
            self._meshes[k] = mesh
        return self._meshes[k]

    def _render(self) -> None:
        p, run = self._plotter, self.run
        if p is None or run is None or self.frame < 0 or not self.isVisible():
            return
        k = min(self.frame, run.num_frames - 1)
        t0 = time.perf_counter()
        try:
            if self.backend == "offscreen" and tuple(p.window_size) != self._size():
                p.window_size = self._size()
            p.clear_actors()
            p.add_mesh(self._mesh(k), scalars="rgb", rgb=True, show_scalar_bar=False,
                       smooth_shading=False, name="fleece")
            if not self._camera_set:
                p.view_vector((0.0, -1.0, 1.3), viewup=(0, 0, 1))
                p.reset_camera()
                p.camera.zoom(1.4)
                self._camera_set = True
            if self.backend == "offscreen":
                img = p.screenshot(return_img=True)
                self.last_image = np.ascontiguousarray(img[..., :3])
                h, w = self.last_image.shape[:2]
                qimg = QImage(self.last_image.data, w, h, 3 * w, QImage.Format.Format_RGB888)
                self.picture.setPixmap(QPixmap.fromImage(qimg.copy()))
            else:
                p.render()
        except Exception as exc:  # noqa: BLE001 (the 2D view stays)
            self._fail(f"3D view stopped: {type(exc).__name__}: {exc}")
            return
        self.render_seconds = time.perf_counter() - t0
        self._shown = k
        self.rendered.emit(k)

    def resizeEvent(self, ev) -> None:  # noqa: N802
        super().resizeEvent(ev)
        if self.backend == "offscreen":
            self._timer.start(120)

    def showEvent(self, ev) -> None:  # noqa: N802
        super().showEvent(ev)
        if self.backend in ("offscreen", "interactive") and self._shown != self.frame:
            self._timer.start()

    def close_plotter(self) -> None:
        """Release VTK (on closing the window)."""
        self._closed = True
        self._timer.stop()
        p, self._plotter = self._plotter, None
        if p is not None:
            try:
                p.close()
            except Exception:  # noqa: BLE001
                pass


def _probe_and_import() -> tuple[bool, str]:
    """The test render, then pyvista imported (off the UI thread) for the backend."""
    out = probe_opengl()
    if out[0]:
        import pyvista  # noqa: F401
    return out
