"""Side panels: layer visibility and counts, overlay controls, run settings."""

from __future__ import annotations

from typing import get_args

from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QColor, QIcon, QPixmap
from PySide6.QtWidgets import (
    QButtonGroup,
    QCheckBox,
    QComboBox,
    QFormLayout,
    QGridLayout,
    QHBoxLayout,
    QLabel,
    QProgressBar,
    QPushButton,
    QRadioButton,
    QSlider,
    QSpinBox,
    QVBoxLayout,
    QWidget,
)

from ..core.config import (
    PRESETS,
    DeformConfig,
    FeatureConfig,
    FilterConfig,
    RegistrationConfig,
    preset,
)
from ..core.tables import LAYERS
from .style import (
    LAYER_COLOURS,
    LAYER_DEFAULT_VISIBLE,
    LAYER_TITLES,
    LINE_COLOUR,
    MARKER_COLOURS,
)


def swatch(rgb: tuple[int, int, int], size: int = 12, ring: bool = False) -> QIcon:
    pm = QPixmap(size, size)
    pm.fill(QColor(0, 0, 0, 0) if ring else QColor(*rgb))
    if ring:
        from PySide6.QtGui import QPainter, QPen

        p = QPainter(pm)
        p.setRenderHint(QPainter.RenderHint.Antialiasing)
        p.setPen(QPen(QColor(*rgb), 2))
        p.drawEllipse(2, 2, size - 4, size - 4)
        p.end()
    return QIcon(pm)


class LayerPanel(QWidget):
    """A visibility toggle and a count for every layer."""

    visibilityChanged = Signal(str, bool)

    EXTRA = (("markers", "Markers", MARKER_COLOURS["red"], True),
             ("line", "Skirting line", LINE_COLOUR, True),
             ("removed", "Removed wool (tint)", (235, 40, 40), True))

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        grid = QGridLayout(self)
        grid.setContentsMargins(6, 6, 6, 6)
        grid.setVerticalSpacing(2)
        self.boxes: dict[str, QCheckBox] = {}
        self.counts: dict[str, QLabel] = {}
        rows = [(n, LAYER_TITLES[n], LAYER_COLOURS[n], LAYER_DEFAULT_VISIBLE[n]) for n in LAYERS]
        for r, (name, title, colour, on) in enumerate([*rows, *self.EXTRA]):
            box = QCheckBox(title)
            box.setIcon(swatch(colour, ring=name == "markers"))
            box.setChecked(on)
            box.toggled.connect(lambda v, n=name: self.visibilityChanged.emit(n, v))
            count = QLabel("")
            count.setAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
            count.setStyleSheet("color: #9aa0a8")
            grid.addWidget(box, r, 0)
            grid.addWidget(count, r, 1)
            self.boxes[name] = box
            self.counts[name] = count
        hint = QLabel("Filled: active handle · ring: inactive")
        hint.setStyleSheet("color: #80868e; font-size: 11px")
        grid.addWidget(hint, len(self.boxes), 0, 1, 2)

    def is_visible(self, name: str) -> bool:
        return self.boxes[name].isChecked()

    def set_counts(self, counts: dict[str, str]) -> None:
        for name, label in self.counts.items():
            label.setText(counts.get(name, ""))


class OverlayPanel(QWidget):
    modeChanged = Signal(str)
    blendChanged = Signal(float)
    warpedToggled = Signal(bool)

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(6, 6, 6, 6)
        modes = QHBoxLayout()
        self.group = QButtonGroup(self)
        self.buttons: dict[str, QRadioButton] = {}
        for mode, title in (("blend", "Blend"), ("checker", "Checkerboard"), ("flicker", "Flicker")):
            b = QRadioButton(title)
            self.group.addButton(b)
            self.buttons[mode] = b
            b.toggled.connect(lambda on, m=mode: on and self.modeChanged.emit(m))
            modes.addWidget(b)
        self.buttons["blend"].setChecked(True)
        lay.addLayout(modes)
        row = QHBoxLayout()
        row.addWidget(QLabel("Before"))
        self.slider = QSlider(Qt.Orientation.Horizontal)
        self.slider.setRange(0, 100)
        self.slider.setValue(50)
        self.slider.valueChanged.connect(lambda v: self.blendChanged.emit(v / 100.0))
        row.addWidget(self.slider, 1)
        row.addWidget(QLabel("After"))
        lay.addLayout(row)
        self.warped = QCheckBox("Warped after photo (T toggles raw)")
        self.warped.setChecked(True)
        self.warped.toggled.connect(self.warpedToggled)
        lay.addWidget(self.warped)

    def set_mode(self, mode: str) -> None:
        self.buttons[mode].setChecked(True)


def _choices(model: type, field: str) -> list[str]:
    return list(get_args(model.model_fields[field].annotation))


class RunPanel(QWidget):
    """Preset or stages, Run and Cancel, progress."""

    runRequested = Signal()
    cancelRequested = Signal()

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        form = QFormLayout()
        form.setContentsMargins(0, 0, 0, 0)
        self.preset = QComboBox()
        self.preset.addItems(list(PRESETS))
        self.detector = QComboBox()
        self.detector.addItems(_choices(FeatureConfig, "detector"))
        self.filter = QComboBox()
        self.filter.addItems(_choices(FilterConfig, "method"))
        self.deform = QComboBox()
        self.deform.addItems([m for m in _choices(DeformConfig, "method") if m != "none"])
        self.spacing = QSpinBox()
        self.spacing.setRange(4, 256)
        self.spacing.setSingleStep(4)
        self.spacing.setSuffix(" px")
        form.addRow("Preset", self.preset)
        form.addRow("Detector", self.detector)
        form.addRow("Filter", self.filter)
        form.addRow("Deformation", self.deform)
        form.addRow("Mesh spacing", self.spacing)
        self.run_button = QPushButton("Run  (Ctrl+R)")
        self.run_button.setDefault(True)
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setEnabled(False)
        self.run_button.clicked.connect(self.runRequested)
        self.cancel_button.clicked.connect(self.cancelRequested)
        self.progress = QProgressBar()
        self.progress.setRange(0, 1000)
        self.progress.setValue(0)
        self.progress.setTextVisible(False)
        self.stage = QLabel("Ready")
        self.stage.setStyleSheet("color: #9aa0a8")
        buttons = QHBoxLayout()
        buttons.addWidget(self.run_button, 1)
        buttons.addWidget(self.cancel_button)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(6, 6, 6, 6)
        lay.addLayout(form)
        lay.addLayout(buttons)
        lay.addWidget(self.progress)
        lay.addWidget(self.stage)
        lay.addStretch(1)
        self.preset.currentTextChanged.connect(lambda name: self.set_config(preset(name)))
        self.set_config(preset("sparse"))

    def set_config(self, cfg: RegistrationConfig) -> None:
        """Show ``cfg``; :meth:`config` gives it back with the panel's choices on top
        (a project's or a caller's settings the panel has no control for are kept)."""
        self._base = cfg
        for combo, value in ((self.detector, cfg.features.detector),
                             (self.filter, cfg.filter.method), (self.deform, cfg.deform.method)):
            combo.blockSignals(True)
            combo.setCurrentText(value)
            combo.blockSignals(False)
        self.spacing.setValue(cfg.deform.mesh_spacing)
        if cfg.preset in PRESETS and self.preset.currentText() != cfg.preset:
            self.preset.blockSignals(True)
            self.preset.setCurrentText(cfg.preset)
            self.preset.blockSignals(False)

    def config(self) -> RegistrationConfig:
        """The settings shown: the last :meth:`set_config` (or chosen preset) with
        the detector, filter, deformation and mesh spacing of the panel (choosing
        a preset replaces the rest)."""
        return self._base.with_overrides({
            "features.detector": self.detector.currentText(),
            "filter.method": self.filter.currentText(),
            "deform.method": self.deform.currentText(),
            "deform.mesh_spacing": self.spacing.value(),
        })

    def set_running(self, running: bool) -> None:
        self.run_button.setEnabled(not running)
        self.cancel_button.setEnabled(running)
        for w in (self.preset, self.detector, self.filter, self.deform, self.spacing):
            w.setEnabled(not running)

    def set_progress(self, fraction: float, text: str) -> None:
        self.progress.setValue(int(round(1000 * max(0.0, min(1.0, fraction)))))
        self.stage.setText(text)
