"""Colours, sizes and the dark theme of the app."""

from __future__ import annotations

from PySide6.QtGui import QColor, QPalette
from PySide6.QtWidgets import QApplication

LAYER_COLOURS: dict[str, tuple[int, int, int]] = {
    "putative": (235, 90, 90),
    "kept": (90, 225, 110),
    "dense": (70, 200, 240),
    "physics": (205, 125, 255),
    "manual": (255, 165, 30),
}
LAYER_TITLES: dict[str, str] = {
    "putative": "Putative (rejected)",
    "kept": "Kept",
    "dense": "Dense",
    "physics": "Physics",
    "manual": "Manual",
}
LAYER_DEFAULT_VISIBLE = {"putative": False, "kept": True, "dense": True, "physics": True,
                         "manual": True}

MARKER_COLOURS: dict[str, tuple[int, int, int]] = {
    "red": (230, 30, 30), "orange": (255, 150, 0), "yellow": (255, 255, 0),
    "green": (0, 200, 60), "blue": (40, 140, 255), "navy": (90, 90, 255),
    "purple": (200, 60, 220), "pink": (255, 120, 200), "white": (255, 255, 255),
    "": (150, 150, 150),
}

LINE_COLOUR = (255, 230, 0)
UNSURE_LINE_COLOUR = (255, 0, 255)
"""Skirting-line stretches where the registration is unsure: dashed, as in ``overlay.png``."""
REMOVED_RGBA = (235, 40, 40, 110)
CONFIDENCE_ALPHA = 150
"""Opacity of the confidence layer's red-yellow-green on the before fleece (of 255)."""
SELECTION_COLOUR = (255, 255, 255)
PENDING_COLOUR = (255, 80, 255)
HOVER_COLOUR = (0, 230, 255)

POINT_SIZE = 7
MARKER_SIZE = 17
PICK_RADIUS_PX = 9
"""How close (screen px) a click or drag must start to a point to grab it."""


def apply_dark_theme(app: QApplication) -> None:
    app.setStyle("Fusion")
    p = QPalette()
    base, window, text = QColor(30, 32, 36), QColor(42, 45, 50), QColor(225, 228, 232)
    p.setColor(QPalette.ColorRole.Window, window)
    p.setColor(QPalette.ColorRole.WindowText, text)
    p.setColor(QPalette.ColorRole.Base, base)
    p.setColor(QPalette.ColorRole.AlternateBase, QColor(38, 40, 45))
    p.setColor(QPalette.ColorRole.ToolTipBase, QColor(20, 20, 24))
    p.setColor(QPalette.ColorRole.ToolTipText, text)
    p.setColor(QPalette.ColorRole.Text, text)
    p.setColor(QPalette.ColorRole.Button, window)
    p.setColor(QPalette.ColorRole.ButtonText, text)
    p.setColor(QPalette.ColorRole.BrightText, QColor(255, 80, 80))
    p.setColor(QPalette.ColorRole.Highlight, QColor(60, 120, 200))
    p.setColor(QPalette.ColorRole.HighlightedText, QColor(255, 255, 255))
    p.setColor(QPalette.ColorRole.PlaceholderText, QColor(140, 140, 150))
    for role in (QPalette.ColorRole.Text, QPalette.ColorRole.ButtonText,
                 QPalette.ColorRole.WindowText):
        p.setColor(QPalette.ColorGroup.Disabled, role, QColor(120, 122, 128))
    app.setPalette(p)
    app.setStyleSheet(
        "QToolTip { color: #e1e4e8; background: #141418; border: 1px solid #555; }"
        "QDockWidget::title { padding: 4px; background: #33363c; }"
        "QLabel#viewTitle { color: #c8ccd2; font-weight: bold; padding: 2px 6px; }"
        "QLabel#startTitle { font-size: 26px; font-weight: bold; }"
        "QLabel#startSubtitle { color: #9aa0a8; font-size: 13px; }"
    )
