"""One frame of a simulated pull over the before photo: the particles coloured by
their damage (blue intact to red torn), the grippers where they are at that
moment, and the paths they follow."""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QRectF, Qt
from PySide6.QtGui import QColor, QLinearGradient, QPainter, QPixmap
from PySide6.QtWidgets import QHBoxLayout, QLabel, QVBoxLayout, QWidget

from ..simulate_jobs import DAMAGE_RAMP, SimulationRun, SimulationScene, particle_picture
from .photo_view import PhotoView

__all__ = ["FramesView", "damage_legend", "gripper_centres"]

PHOTO_DIM = 0.45
"""The before photo under the particles, this bright (so that the colours read)."""


def damage_legend(width: int = 120, height: int = 10) -> QPixmap:
    """The damage colour ramp, intact (left) to torn (right)."""
    pm = QPixmap(width, height)
    grad = QLinearGradient(0, 0, width, 0)
    for k, rgb in enumerate(DAMAGE_RAMP):
        grad.setColorAt(k / (len(DAMAGE_RAMP) - 1), QColor(*(int(c) for c in rgb)))
    p = QPainter(pm)
    p.fillRect(0, 0, width, height, grad)
    p.end()
    return pm


def gripper_centres(scene: SimulationScene, time_s: float) -> np.ndarray:
    """``(G, 2)`` where each gripper's centre is at ``time_s``, photo px."""
    out = []
    for g in scene.pull.grippers:
        moved = g.speed * float(np.clip(time_s - g.start, 0.0, g.duration)) / scene.m_per_px
        out.append((g.position[0] + g.direction[0] * moved, g.position[1] + g.direction[1] * moved))
    return np.array(out, float).reshape(-1, 2)


class FramesView(QWidget):
    """A zoomable view (drag pans, wheel zooms) of one simulated frame."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.photo = PhotoView("frames", "Simulation")
        self.particles = self.photo.add(pg.ImageItem(), z=5)
        self.paths = self.photo.add(pg.PlotCurveItem(
            pen=pg.mkPen((255, 255, 255, 170), width=1.5, style=Qt.DashLine),
            connect="finite"), z=6)
        self.grippers = self.photo.add(pg.ScatterPlotItem(
            pxMode=False, symbol="o", pen=pg.mkPen((255, 120, 40), width=2.0),
            brush=pg.mkBrush(255, 120, 40, 60)), z=7)
        self.scene: SimulationScene | None = None
        self.run: SimulationRun | None = None
        self.frame = -1
        self.picture: np.ndarray | None = None
        """The particle picture on screen (RGBA, over the scene's canvas)."""
        legend = QLabel()
        legend.setPixmap(damage_legend())
        legend.setToolTip("Particle colour: phase-field damage, 0 (intact) to 1 (torn)")
        row = QHBoxLayout()
        row.setContentsMargins(6, 0, 6, 2)
        row.addWidget(QLabel("intact"))
        row.addWidget(legend)
        row.addWidget(QLabel("torn"))
        row.addStretch(1)
        self.info = QLabel("")
        self.info.setStyleSheet("color: #9aa0a8")
        row.addWidget(self.info)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.setSpacing(0)
        lay.addWidget(self.photo, 1)
        lay.addLayout(row)

    def clear(self, text: str = "Simulation") -> None:
        self.scene = None
        self.run = None
        self.frame = -1
        self.picture = None
        self.photo.set_image(None)
        self.particles.clear()
        self.paths.setData(x=[], y=[])
        self.grippers.setData(x=[], y=[])
        self.photo.set_title(text)
        self.info.setText("")

    def set_scene(self, scene: SimulationScene, before: np.ndarray) -> None:
        """The before photo (dimmed) and the grippers' paths of ``scene``, no particles yet."""
        self.scene = scene
        self.run = None
        self.frame = -1
        self.picture = None
        self.particles.clear()
        self.photo.set_image((np.asarray(before)[..., :3] * PHOTO_DIM).astype(np.uint8))
        parts = []
        ends = scene.pull.end_positions_px(m_per_px=scene.m_per_px)
        for g, end in zip(scene.pull.grippers, ends):
            parts += [g.position, tuple(end), (np.nan, np.nan)]
        line = np.array(parts, float).reshape(-1, 2)
        self.paths.setData(x=line[:, 0], y=line[:, 1])
        c = gripper_centres(scene, 0.0)
        self.grippers.setData(x=c[:, 0], y=c[:, 1],
                              size=[2 * g.radius for g in scene.pull.grippers])
        self.info.setText("")
        self.fit()

    def set_run(self, run: SimulationRun, before: np.ndarray) -> None:
        """Show ``run`` over ``before`` (the session's before photo), at its last frame."""
        self.set_scene(run.scene, before)
        self.run = run
        self.show_frame(run.num_frames - 1)

    def fit(self) -> None:
        if self.scene is not None:
            x0, y0, x1, y1 = self.scene.canvas
            self.photo.vb.setRange(QRectF(x0, y0, x1 - x0, y1 - y0), padding=0.01)
        else:
            self.photo.fit()

    def show_frame(self, k: int) -> None:
        """Draw frame ``k`` (0: at rest) of the run."""
        run = self.run
        if run is None:
            return
        k = int(np.clip(k, 0, run.num_frames - 1))
        res = run.result
        self.draw(res.positions_px(k), res.damage[k], float(res.times[k]))
        self.frame = k
        dmg = res.damage[k]
        self.photo.set_title(f"Simulation: frame {k} of {run.num_frames - 1}, "
                             f"t = {res.times[k]:.2f} s")
        self.info.setText(f"max damage {float(dmg.max()):.2f} · "
                          f"{100 * float(np.mean(dmg > 0.5)):.1f} % torn")

    def draw(self, positions_px: np.ndarray, damage: np.ndarray, time_s: float) -> None:
        """Draw particles at ``positions_px`` with ``damage`` (a frame of the run, or one
        streamed in while it runs)."""
        scene = self.scene
        if scene is None:
            return
        x0, y0, x1, y1 = scene.canvas
        pic = particle_picture(positions_px, damage, scene.canvas, spacing_px=scene.spacing_px)
        self.picture = pic
        self.particles.setImage(pic, autoLevels=False)
        self.particles.setRect(QRectF(x0, y0, x1 - x0, y1 - y0))
        c = gripper_centres(scene, time_s)
        self.grippers.setData(x=c[:, 0], y=c[:, 1],
                              size=[2 * g.radius for g in scene.pull.grippers])
