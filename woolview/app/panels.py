"""Side panels: layer visibility and counts, overlay controls, run settings."""

from __future__ import annotations

from pathlib import Path
from typing import get_args

from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QColor, QIcon, QPixmap
from PySide6.QtWidgets import (
    QButtonGroup,
    QCheckBox,
    QComboBox,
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
from .help_texts import (
    CLASSIFIER_HELP,
    CLASSIFIER_UNUSED_HELP,
    DEFORM_HELP,
    DETECTOR_HELP,
    FILTER_HELP,
    GLYPH_LEGEND,
    LAYER_HELP,
    PRESET_BOX_HELP,
    PRESET_HELP,
    SPACING_HELP,
)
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


def confidence_swatch(size: int = 12) -> QIcon:
    """The confidence layer's icon: its red-yellow-green ramp."""
    from PySide6.QtGui import QLinearGradient, QPainter

    pm = QPixmap(size, size)
    pm.fill(QColor(0, 0, 0, 0))
    g = QLinearGradient(0, 0, size, 0)
    for at, rgb in ((0.0, (255, 0, 0)), (0.5, (255, 255, 0)), (1.0, (0, 255, 0))):
        g.setColorAt(at, QColor(*rgb))
    p = QPainter(pm)
    p.fillRect(0, 0, size, size, g)
    p.end()
    return QIcon(pm)


class LayerPanel(QWidget):
    """A visibility toggle and a count for every layer."""

    visibilityChanged = Signal(str, bool)

    EXTRA = (("markers", "Markers", MARKER_COLOURS["red"], True),
             ("line", "Skirting line", LINE_COLOUR, True),
             ("removed", "Removed wool (tint)", (235, 40, 40), True),
             ("confidence", "Confidence", (200, 220, 40), False))

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        grid = QGridLayout(self)
        grid.setContentsMargins(6, 4, 6, 4)
        grid.setVerticalSpacing(0)
        self.boxes: dict[str, QCheckBox] = {}
        self.counts: dict[str, QLabel] = {}
        self.own_counts: dict[str, str] = {}
        """Counts set by :meth:`set_count` (kept by :meth:`set_counts`)."""
        rows = [(n, LAYER_TITLES[n], LAYER_COLOURS[n], LAYER_DEFAULT_VISIBLE[n]) for n in LAYERS]
        for r, (name, title, colour, on) in enumerate([*rows, *self.EXTRA]):
            box = QCheckBox(title)
            box.setIcon(confidence_swatch() if name == "confidence"
                        else swatch(colour, ring=name == "markers"))
            box.setChecked(on)
            box.setToolTip(LAYER_HELP.get(name, title))
            box.toggled.connect(lambda v, n=name: self.visibilityChanged.emit(n, v))
            count = QLabel("")
            count.setAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
            count.setStyleSheet("color: #9aa0a8")
            grid.addWidget(box, r, 0)
            grid.addWidget(count, r, 1)
            self.boxes[name] = box
            self.counts[name] = count
        self.legend = QLabel(GLYPH_LEGEND)
        self.legend.setTextFormat(Qt.TextFormat.RichText)
        self.legend.setWordWrap(True)
        self.legend.setStyleSheet("font-size: 11px")
        grid.addWidget(self.legend, len(self.boxes), 0, 1, 2)

    def is_visible(self, name: str) -> bool:
        return self.boxes[name].isChecked()

    def set_counts(self, counts: dict[str, str]) -> None:
        for name, label in self.counts.items():
            label.setText(counts.get(name, self.own_counts.get(name, "")))

    def set_count(self, name: str, text: str) -> None:
        """The count of one layer, kept until the next :meth:`set_count` of it."""
        self.own_counts[name] = text
        self.counts[name].setText(text)


class OverlayPanel(QWidget):
    """The overlay's controls in one row (for the overlay view's header): mode, blend,
    warped or raw after photo."""

    modeChanged = Signal(str)
    blendChanged = Signal(float)
    warpedToggled = Signal(bool)

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        lay = QHBoxLayout(self)
        lay.setContentsMargins(0, 0, 4, 0)
        lay.setSpacing(4)
        self.group = QButtonGroup(self)
        self.buttons: dict[str, QRadioButton] = {}
        for mode, title, tip in (
                ("blend", "Blend", "The after photo over the before photo, see-through (B)"),
                ("checker", "Checker", "Tiles of before and after in turn (K)"),
                ("flicker", "Flicker", "Before and after in turn, the title says which (F)")):
            b = QRadioButton(title)
            b.setToolTip(tip)
            self.group.addButton(b)
            self.buttons[mode] = b
            b.toggled.connect(lambda on, m=mode: on and self.modeChanged.emit(m))
            lay.addWidget(b)
        self.buttons["blend"].setChecked(True)
        self.slider = QSlider(Qt.Orientation.Horizontal)
        self.slider.setRange(0, 100)
        self.slider.setValue(50)
        self.slider.setFixedWidth(70)
        self.slider.setToolTip("Blend: before (left) to after (right); [ and ] nudge it")
        self.slider.valueChanged.connect(lambda v: self.blendChanged.emit(v / 100.0))
        lay.addWidget(self.slider)
        self.warped = QCheckBox("Warped")
        self.warped.setToolTip("The after photo warped onto the before photo; untick (T) "
                               "for the raw after photo, as it was taken")
        self.warped.setChecked(True)
        self.warped.toggled.connect(self.warpedToggled)
        lay.addWidget(self.warped)

    def set_mode(self, mode: str) -> None:
        self.buttons[mode].setChecked(True)


def _choices(model: type, field: str) -> list[str]:
    return list(get_args(model.model_fields[field].annotation))


def _combo(items: list[str], help_of: dict[str, str], tip: str) -> QComboBox:
    """A combo box whose every entry explains itself in a tooltip, as does the box."""
    box = QComboBox()
    box.addItems(items)
    for i, name in enumerate(items):
        box.setItemData(i, help_of.get(name, name), Qt.ItemDataRole.ToolTipRole)
    box.setToolTip(tip)
    box.currentTextChanged.connect(
        lambda name: box.setToolTip(f"{tip}.\n{help_of.get(name, name)}"))
    box.setToolTip(f"{tip}.\n{help_of.get(box.currentText(), box.currentText())}")
    return box


def _middle_elided(text: str, most: int = 18) -> str:
    """``text``, or its first 5 and last characters around an ellipsis where it is longer
    than ``most`` (files of one training differ at the end: ``…_without_fleece02.npz``)."""
    if len(text) <= most:
        return text
    return f"{text[:5]}…{text[-(most - 6):]}"


SHIPPED_CLASSIFIER = "shipped"
CHOOSE_CLASSIFIER = "Other file…"


class RunPanel(QWidget):
    """Preset or stages, the dense classifier, Run and Cancel, progress.

    Choosing "Other file…" in the classifier box emits :attr:`classifierFileRequested`;
    the controller asks for the file and shows it with :meth:`set_classifier`.
    """

    runRequested = Signal()
    cancelRequested = Signal()
    classifierFileRequested = Signal()

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.preset = _combo(list(PRESETS), PRESET_HELP, PRESET_BOX_HELP)
        self.detector = _combo(_choices(FeatureConfig, "detector"), DETECTOR_HELP,
                               "Feature detector: finds keypoints to match")
        self.filter = _combo(_choices(FilterConfig, "method"), FILTER_HELP,
                             "Outlier filter: drops wrong matches")
        self.deform = _combo([m for m in _choices(DeformConfig, "method") if m != "none"],
                             DEFORM_HELP, "Deformation model: how the after photo is bent "
                             "onto the before photo")
        self.spacing = QSpinBox()
        self.spacing.setRange(4, 256)
        self.spacing.setSingleStep(4)
        self.spacing.setSuffix(" px")
        self.spacing.setToolTip(SPACING_HELP)
        self.classifier = QComboBox()
        self.classifier.addItem(SHIPPED_CLASSIFIER, None)
        self.classifier.setItemData(0, "The classifier woolview comes with",
                                    Qt.ItemDataRole.ToolTipRole)
        self.classifier.addItem(CHOOSE_CLASSIFIER, CHOOSE_CLASSIFIER)
        self.classifier.setItemData(1, "A .npz written by woolview train-dense",
                                    Qt.ItemDataRole.ToolTipRole)
        self.classifier.setToolTip(CLASSIFIER_HELP)
        self._classifier_index = 0
        self.classifier.activated.connect(self._classifier_activated)
        grid = QGridLayout()
        grid.setContentsMargins(0, 0, 0, 0)
        grid.setHorizontalSpacing(6)
        grid.setVerticalSpacing(3)
        for r, c, text, w in ((0, 0, "Preset", self.preset), (1, 0, "Detector", self.detector),
                              (1, 2, "Filter", self.filter), (2, 0, "Deform", self.deform),
                              (2, 2, "Mesh", self.spacing), (0, 2, "Classifier", self.classifier)):
            label = QLabel(text)
            label.setToolTip(w.toolTip())
            label.setBuddy(w)
            grid.addWidget(label, r, c)
            grid.addWidget(w, r, c + 1)
        self.classifier_label = label
        grid.setColumnStretch(1, 1)
        grid.setColumnStretch(3, 1)
        self.run_button = QPushButton("Run  (Ctrl+R)")
        self.run_button.setDefault(True)
        self.run_button.setToolTip("Register the pair with these settings (Ctrl+R)")
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setEnabled(False)
        self.run_button.clicked.connect(self.runRequested)
        self.cancel_button.clicked.connect(self.cancelRequested)
        self.progress = QProgressBar()
        self.progress.setRange(0, 1000)
        self.progress.setValue(0)
        self.progress.setTextVisible(False)
        self.progress.setFixedHeight(6)
        self.stage = QLabel("Ready")
        self.stage.setStyleSheet("color: #9aa0a8")
        self.stage.setWordWrap(True)
        buttons = QHBoxLayout()
        buttons.addWidget(self.run_button, 1)
        buttons.addWidget(self.cancel_button)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(6, 4, 6, 4)
        lay.setSpacing(4)
        lay.addLayout(grid)
        lay.addLayout(buttons)
        lay.addWidget(self.progress)
        lay.addWidget(self.stage)
        self.preset.currentTextChanged.connect(self._preset_chosen)
        self.set_config(preset("sparse"))

    def _preset_chosen(self, name: str) -> None:
        keep = self.classifier_path()
        self.set_config(preset(name))
        self.set_classifier(keep)

    def _classifier_activated(self, index: int) -> None:
        if self.classifier.itemData(index) == CHOOSE_CLASSIFIER:
            self.classifier.setCurrentIndex(self._classifier_index)
            self.classifierFileRequested.emit()
        else:
            self._classifier_index = index

    def classifier_path(self) -> Path | None:
        """The chosen dense classifier's file; None for the shipped one."""
        data = self.classifier.itemData(self._classifier_index)
        return None if data is None else Path(data)

    def set_classifier(self, path: str | Path | None, description: str = "") -> None:
        """Choose the dense classifier in ``path`` (None: the shipped one), adding it to
        the box with ``description`` as its tooltip."""
        if path is None:
            index = 0
        else:
            key = str(path)
            index = next((i for i in range(1, self.classifier.count() - 1)
                          if self.classifier.itemData(i) == key), -1)
            if index < 0:
                index = self.classifier.count() - 1
                self.classifier.insertItem(index, _middle_elided(Path(key).name), key)
            tip = key if not description else f"{key}\n{description}"
            self.classifier.setItemData(index, tip, Qt.ItemDataRole.ToolTipRole)
        self._classifier_index = index
        self.classifier.setCurrentIndex(index)

    def _show_classifier_use(self) -> None:
        used = self._base.densify
        self.classifier.setEnabled(used)
        self.classifier_label.setEnabled(used)
        tip = CLASSIFIER_HELP if used else f"{CLASSIFIER_HELP}\n{CLASSIFIER_UNUSED_HELP}"
        self.classifier.setToolTip(tip)
        self.classifier_label.setToolTip(tip)

    def set_config(self, cfg: RegistrationConfig) -> None:
        """Show ``cfg``; :meth:`config` gives it back with the panel's choices on top
        (a project's or a caller's settings the panel has no control for are kept)."""
        self._base = cfg
        self.set_classifier(cfg.dense.model_path)
        self._show_classifier_use()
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
        the detector, filter, deformation, mesh spacing and, where the preset
        densifies, the dense classifier of the panel (choosing a preset replaces the
        rest)."""
        overrides: dict[str, object] = {
            "features.detector": self.detector.currentText(),
            "filter.method": self.filter.currentText(),
            "deform.method": self.deform.currentText(),
            "deform.mesh_spacing": self.spacing.value(),
        }
        if self._base.densify:
            path = self.classifier_path()
            overrides["dense.model_path"] = None if path is None else str(path)
        return self._base.with_overrides(overrides)

    def set_running(self, running: bool) -> None:
        self.run_button.setEnabled(not running)
        self.cancel_button.setEnabled(running)
        for w in (self.preset, self.detector, self.filter, self.deform, self.spacing):
            w.setEnabled(not running)
        self.classifier.setEnabled(not running and self._base.densify)

    def set_progress(self, fraction: float, text: str) -> None:
        self.progress.setValue(int(round(1000 * max(0.0, min(1.0, fraction)))))
        self.stage.setText(text)
