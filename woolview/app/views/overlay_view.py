"""The after photo warped onto the before photo: blend, checkerboard, flicker, raw."""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QTimer
from PySide6.QtWidgets import QWidget

from .photo_view import PhotoView, set_image_scaled

MODES = ("blend", "checker", "flicker")


class OverlayView(PhotoView):
    """Before photo underneath, the (warped or raw) after photo on top.

    ``blend``: the top photo at the blend opacity; ``checker``: tiles of before
    and after in turn; ``flicker``: the top photo switched on and off.
    ``show_warped`` False shows the unregistered after photo (what the
    registration had to undo).
    """

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__("overlay", "Overlay: after warped onto before", parent)
        self.title.setToolTip("The before photo underneath, the after photo on top")
        self.top = self.add(pg.ImageItem(), z=-5)
        self.mode = "blend"
        self.blend = 0.5
        self.show_warped = True
        self.checker_px = 64
        self._before: np.ndarray | None = None
        self._before_small: dict[int, np.ndarray] = {}
        self._after_small: np.ndarray | None = None
        self._warped: np.ndarray | None = None
        self._full: tuple[int, int] | None = None
        self._flicker_on = True
        self.timer = QTimer(self)
        self.timer.setInterval(400)
        self.timer.timeout.connect(self._flick)

    def set_photos(self, before: np.ndarray, after: np.ndarray, scale: int) -> None:
        self.set_image(before, fit=self.image_shape is None)
        self._full = before.shape[:2]
        self._before = before
        self._before_small = {}
        self._after_small = np.ascontiguousarray(after[::scale, ::scale])
        self._warped = None
        self.refresh()

    def set_warped(self, warped: np.ndarray | None) -> None:
        self._warped = warped
        self.refresh()

    def set_mode(self, mode: str) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown overlay mode {mode!r}")
        self.mode = mode
        if mode == "flicker":
            self._flicker_on = True
            self.timer.start()
        else:
            self.timer.stop()
        self.refresh()
        self._retitle()

    def set_blend(self, value: float) -> None:
        self.blend = float(np.clip(value, 0.0, 1.0))
        if self.mode == "blend":
            self.top.setOpacity(self.blend)

    def set_show_warped(self, on: bool) -> None:
        self.show_warped = on
        self.refresh()
        self._retitle()

    def toggle_warped(self) -> None:
        self.set_show_warped(not self.show_warped)

    @property
    def showing(self) -> str:
        """Which photo is on screen on top: ``"after"`` or, between flickers, ``"before"``."""
        if self.mode == "flicker" and not self._flicker_on:
            return "before"
        return "after"

    def _retitle(self) -> None:
        after = "after warped onto before" if self.show_warped else "after, raw (not registered)"
        if self.mode == "flicker":
            shown = "BEFORE" if self.showing == "before" else (
                "AFTER (warped)" if self.show_warped else "AFTER (raw)")
            self.set_title(f"Overlay, flicker: showing {shown}")
        else:
            self.set_title(f"Overlay: {after}")

    @property
    def top_image(self) -> np.ndarray | None:
        """The photo on top: the warped after photo, or the raw one."""
        if not self.show_warped:
            return self._after_small
        return self._warped

    def _before_at(self, k: int) -> np.ndarray:
        """The before photo at 1/k resolution (kept: previews and results differ in k)."""
        if k not in self._before_small:
            assert self._before is not None
            self._before_small[k] = np.ascontiguousarray(self._before[::k, ::k])
        return self._before_small[k]

    def _flick(self) -> None:
        self._flicker_on = not self._flicker_on
        self.top.setVisible(self._flicker_on)
        self._retitle()

    def refresh(self) -> None:
        top = self.top_image
        if top is None or self._full is None:
            self.top.clear()
            return
        if self.mode == "checker" and self._before is not None:
            h, w = top.shape[:2]
            k = max(1, -(-self._full[1] // w))
            base = self._before_at(k)
            tile = max(2, self.checker_px // k)
            yy, xx = np.ogrid[:h, :w]
            cells = ((yy // tile + xx // tile) % 2).astype(bool)
            shown = np.where(cells[..., None], top, base[:h, :w])
            set_image_scaled(self.top, shown, self._full)
            self.top.setOpacity(1.0)
            self.top.setVisible(True)
        else:
            set_image_scaled(self.top, top, self._full)
            self.top.setOpacity(self.blend if self.mode == "blend" else 1.0)
            self.top.setVisible(self.mode != "flicker" or self._flicker_on)
