"""The Simulation panel's views: the frames over the before photo beside the 3D
mesh, and a player under them (play / pause, a frame slider, the frame's time)."""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtWidgets import (
    QHBoxLayout,
    QLabel,
    QSlider,
    QSplitter,
    QToolButton,
    QVBoxLayout,
    QWidget,
)

from ..simulate_jobs import SimulationRun, SimulationScene
from .frames_view import FramesView
from .mesh_view import BackgroundRunner, MeshView

__all__ = ["PLAY_FPS", "SimulationView"]

PLAY_FPS = 8.0


class SimulationView(QWidget):
    """Frames and mesh of one simulation, stepped through by a slider.

    Left and Right step the slider; Space plays (while it has the focus).
    """

    frameChanged = Signal(int)
    """The frame shown (the before photo's damage layer follows it)."""

    def __init__(self, run_in_background: BackgroundRunner | None = None,
                 parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.frames = FramesView()
        self.mesh = MeshView(run_in_background)
        self.split = QSplitter(Qt.Orientation.Horizontal)
        self.split.addWidget(self.frames)
        self.split.addWidget(self.mesh)
        self.split.setStretchFactor(0, 3)
        self.split.setStretchFactor(1, 2)
        self.split.setChildrenCollapsible(True)
        self.play_button = QToolButton()
        self.play_button.setText("▶")
        self.play_button.setCheckable(True)
        self.play_button.setToolTip("Play the frames from the rest state (or from here)")
        self.play_button.toggled.connect(self.set_playing)
        self.slider = QSlider(Qt.Orientation.Horizontal)
        self.slider.setRange(0, 0)
        self.slider.setPageStep(1)
        self.slider.setToolTip("Frame (0: at rest, before the grippers move); ← → step")
        self.slider.valueChanged.connect(self._frame_chosen)
        self.label = QLabel("No simulation")
        self.label.setStyleSheet("color: #9aa0a8")
        self.label.setMinimumWidth(150)
        row = QHBoxLayout()
        row.setContentsMargins(6, 2, 6, 2)
        row.addWidget(self.play_button)
        row.addWidget(self.slider, 1)
        row.addWidget(self.label)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.setSpacing(0)
        lay.addWidget(self.split, 1)
        lay.addLayout(row)
        self.timer = QTimer(self)
        self.timer.setInterval(int(1000 / PLAY_FPS))
        self.timer.timeout.connect(self._tick)
        self.run: SimulationRun | None = None
        self.live = False
        """Frames of a run still going are on screen (not :attr:`run`'s)."""
        self.clear()

    def even_split(self) -> None:
        """The frames 60 %, the 3D view 40 % of the width."""
        w = max(2, self.split.width())
        self.split.setSizes([round(0.6 * w), w - round(0.6 * w)])

    @property
    def frame(self) -> int:
        return self.slider.value() if self.run is not None else -1

    def clear(self) -> None:
        self.set_playing(False)
        self.run = None
        self.live = False
        self.frames.clear("Simulation: place grippers or infer the pull, then Simulate")
        self.mesh.set_run(None)
        self.slider.blockSignals(True)
        self.slider.setRange(0, 0)
        self.slider.blockSignals(False)
        self.slider.setEnabled(False)
        self.play_button.setEnabled(False)
        self.label.setText("No simulation")

    def set_run(self, run: SimulationRun | None, before: np.ndarray | None = None) -> None:
        """Show ``run`` (None: nothing) at its last frame."""
        if run is None or before is None:
            self.clear()
            return
        self.set_playing(False)
        self.run = run
        self.live = False
        self.frames.set_run(run, before)
        self.mesh.set_run(run)
        last = run.num_frames - 1
        self.slider.blockSignals(True)
        self.slider.setRange(0, last)
        self.slider.setValue(last)
        self.slider.blockSignals(False)
        self.slider.setEnabled(True)
        self.play_button.setEnabled(last > 0)
        self._frame_chosen(last)

    def show_frame(self, k: int) -> None:
        self.slider.setValue(int(k))

    def _frame_chosen(self, k: int) -> None:
        run = self.run
        if run is None:
            return
        self.frames.show_frame(k)
        self.mesh.show_frame(k)
        self.label.setText(f"Frame {k} / {run.num_frames - 1} · t {run.result.times[k]:.2f} s")
        self.frameChanged.emit(k)

    def begin_live(self, scene: SimulationScene, before: np.ndarray) -> None:
        """A run has started: its photo and grippers' paths, frames to come (streamed in
        through :meth:`show_live` where the library hands them over as it records them)."""
        self.set_playing(False)
        self.live = True
        self.frames.set_scene(scene, before)
        self.frames.photo.set_title(f"Simulating {scene.frames} frames…")
        self.slider.setEnabled(False)
        self.play_button.setEnabled(False)
        self.label.setText("Simulating…")

    def show_live(self, k: int, time_s: float, positions_px: np.ndarray,
                  damage: np.ndarray) -> None:
        """Frame ``k`` of the run still going."""
        if not self.live or self.frames.scene is None:
            return
        self.frames.draw(positions_px, damage, time_s)
        self.frames.photo.set_title(f"Simulating: frame {k} of {self.frames.scene.frames}, "
                                    f"t = {time_s:.2f} s")

    def restore(self, run: SimulationRun | None, before: np.ndarray | None) -> None:
        """After a cancelled or failed run: back to the run shown before it, as it was."""
        if self.live or run is not self.run:
            frame = self.slider.value()
            self.set_run(run, before)
            if run is not None and 0 <= frame < run.num_frames:
                self.show_frame(frame)

    # --- playing

    def set_playing(self, on: bool) -> None:
        if on and self.run is not None and self.run.num_frames > 1:
            if self.slider.value() >= self.slider.maximum():
                self.slider.setValue(0)
            self.timer.start()
        else:
            on = False
            self.timer.stop()
        self.play_button.blockSignals(True)
        self.play_button.setChecked(on)
        self.play_button.setText("❚❚" if on else "▶")
        self.play_button.blockSignals(False)

    @property
    def playing(self) -> bool:
        return self.timer.isActive()

    def _tick(self) -> None:
        if self.slider.value() >= self.slider.maximum():
            self.set_playing(False)
            return
        self.slider.setValue(self.slider.value() + 1)
