"""The start page: the sample pair, open a pair or a project, recent projects, recovery."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QGridLayout,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from .state import recent_projects, recovery_files

PATH_ROLE = Qt.ItemDataRole.UserRole + 1


class StartPage(QWidget):
    openSample = Signal()
    openFolder = Signal()
    openPhotos = Signal()
    openProject = Signal()
    openRecent = Signal(str)
    recover = Signal(str)
    exportDataset = Signal()

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        title = QLabel("woolview")
        title.setObjectName("startTitle")
        sub = QLabel("Register a before and an after photo of a fleece and see which wool "
                     "was removed: the skirting line.")
        sub.setObjectName("startSubtitle")
        sub.setWordWrap(True)
        buttons = QGridLayout()
        self.buttons: dict[str, QPushButton] = {}
        for k, (key, text, sig) in enumerate((
            ("sample", "Open the sample pair and run", self.openSample),
            ("folder", "Open a pair folder…", self.openFolder),
            ("photos", "Open before && after photos…", self.openPhotos),
            ("project", "Open a project…", self.openProject),
            ("dataset", "Export a dataset…", self.exportDataset),
        )):
            b = QPushButton(text)
            b.setMinimumHeight(34)
            b.clicked.connect(sig)
            buttons.addWidget(b, k // 2, k % 2)
            self.buttons[key] = b
        self.recent = QListWidget()
        self.recent.itemActivated.connect(lambda it: self.openRecent.emit(it.data(PATH_ROLE)))
        self.recovery = QListWidget()
        self.recovery.itemActivated.connect(lambda it: self.recover.emit(it.data(PATH_ROLE)))
        self.recovery_label = QLabel("Unsaved sessions (recovered after a crash; double-click)")
        lists = QHBoxLayout()
        left = QVBoxLayout()
        left.addWidget(QLabel("Recent projects (double-click to open)"))
        left.addWidget(self.recent)
        right = QVBoxLayout()
        right.addWidget(self.recovery_label)
        right.addWidget(self.recovery)
        lists.addLayout(left)
        lists.addLayout(right)
        inner = QVBoxLayout()
        inner.addWidget(title)
        inner.addWidget(sub)
        inner.addSpacing(14)
        inner.addLayout(buttons)
        inner.addSpacing(14)
        inner.addLayout(lists, 1)
        box = QWidget()
        box.setLayout(inner)
        box.setMaximumWidth(900)
        outer = QHBoxLayout(self)
        outer.addStretch(1)
        outer.addWidget(box, 4)
        outer.addStretch(1)
        self.refresh()

    def refresh(self) -> None:
        self.recent.clear()
        for p in recent_projects():
            it = QListWidgetItem(f"{p.stem}    —    {p.parent}")
            it.setData(PATH_ROLE, str(p))
            it.setToolTip(str(p))
            self.recent.addItem(it)
        if self.recent.count() == 0:
            it = QListWidgetItem("No recent projects yet")
            it.setFlags(Qt.ItemFlag.NoItemFlags)
            self.recent.addItem(it)
        self.recovery.clear()
        files = recovery_files()
        for p in files:
            when = datetime.fromtimestamp(p.stat().st_mtime).strftime("%Y-%m-%d %H:%M")
            it = QListWidgetItem(f"{Path(p).name.split('.woolview')[0]}    ({when})")
            it.setData(PATH_ROLE, str(p))
            self.recovery.addItem(it)
        self.recovery.setVisible(bool(files))
        self.recovery_label.setVisible(bool(files))
