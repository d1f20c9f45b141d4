"""Dialogs: keyboard shortcuts and mouse help, dataset export."""

from __future__ import annotations

from pathlib import Path

from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QDialog,
    QDialogButtonBox,
    QFileDialog,
    QFormLayout,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QPushButton,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from ..core.config import PRESETS
from ..markers.export import FORMATS as MARKER_FORMATS


def shortcut_rows(actions: list[QAction]) -> list[tuple[str, str]]:
    rows = []
    for a in actions:
        keys = [s.toString(QKeySequence.SequenceFormat.NativeText) for s in a.shortcuts()]
        keys = [k for k in keys if k]
        if keys:
            rows.append((" / ".join(keys), a.text().replace("&", "").rstrip(".…")))
    return rows


class ShortcutsDialog(QDialog):
    """Every action's keys, then what the mouse does (``mouse``: gesture, effect)."""

    def __init__(self, actions: list[QAction], mouse: tuple[tuple[str, str], ...] = (),
                 parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setWindowTitle("Keyboard shortcuts and mouse")
        rows = shortcut_rows(actions) + [("", "")] + list(mouse)
        table = QTableWidget(len(rows), 2)
        table.setHorizontalHeaderLabels(["Key / gesture", "Does"])
        table.verticalHeader().setVisible(False)
        table.verticalHeader().setDefaultSectionSize(22)
        table.horizontalHeader().setSectionResizeMode(0, QHeaderView.ResizeMode.ResizeToContents)
        table.horizontalHeader().setStretchLastSection(True)
        table.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        for r, (k, v) in enumerate(rows):
            table.setItem(r, 0, QTableWidgetItem(k))
            table.setItem(r, 1, QTableWidgetItem(v))
        self.table = table
        buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Close)
        buttons.rejected.connect(self.reject)
        lay = QVBoxLayout(self)
        lay.addWidget(table)
        lay.addWidget(buttons)
        self.resize(620, 640)


class _PathField(QWidget):
    def __init__(self, caption: str, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.edit = QLineEdit()
        browse = QPushButton("Browse…")
        browse.clicked.connect(self._browse)
        self.caption = caption
        lay = QHBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.edit, 1)
        lay.addWidget(browse)

    def _browse(self) -> None:
        d = QFileDialog.getExistingDirectory(self, self.caption, self.edit.text())
        if d:
            self.edit.setText(d)

    def path(self) -> Path | None:
        t = self.edit.text().strip()
        return Path(t) if t else None


class DatasetExportDialog(QDialog):
    """Register every pair of a dataset and export results and marker truth."""

    def __init__(self, default_preset: str = "sparse", parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setWindowTitle("Export a dataset")
        self.root = _PathField("Dataset folder")
        self.out = _PathField("Output folder")
        self.preset = QComboBox()
        self.preset.addItems(list(PRESETS))
        self.preset.setCurrentText(default_preset)
        self.current = QCheckBox("Use the current run settings instead")
        self.register = QCheckBox("Register every pair (registration.npz, skirting line, masks…)")
        self.register.setChecked(True)
        self.formats = {f: QCheckBox(f.upper() if f != "labelme" else "LabelMe") for f in MARKER_FORMATS}
        fmt = QHBoxLayout()
        for box in self.formats.values():
            box.setChecked(True)
            fmt.addWidget(box)
        form = QFormLayout()
        form.addRow("Dataset folder", self.root)
        form.addRow("Output folder", self.out)
        form.addRow("Preset", self.preset)
        form.addRow("", self.current)
        form.addRow("", self.register)
        form.addRow("Marker truth", fmt)
        note = QLabel("Pairs follow the fleece dataset layout (fleeceNN/SS_00.png → SS_02.png, "
                      "markers in SS_00_markers.png / SS_02_markers.png). A pair that fails is "
                      "recorded in dataset_export.json, not fatal.")
        note.setWordWrap(True)
        note.setStyleSheet("color: #9aa0a8")
        buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Ok
                                   | QDialogButtonBox.StandardButton.Cancel)
        buttons.accepted.connect(self.accept)
        buttons.rejected.connect(self.reject)
        lay = QVBoxLayout(self)
        lay.addLayout(form)
        lay.addWidget(note)
        lay.addWidget(buttons)
        self.resize(620, 260)

    def marker_formats(self) -> tuple[str, ...]:
        return tuple(f for f, box in self.formats.items() if box.isChecked())
