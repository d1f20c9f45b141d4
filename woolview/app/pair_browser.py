"""The Pairs panel: the pairs of a dataset folder, to open one after the other."""

from __future__ import annotations

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QHBoxLayout,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from .pair_list import PairList

__all__ = ["PairBrowser"]


class PairBrowser(QWidget):
    """Lists :class:`PairList` ``pairs`` (the current one highlighted); a double-click
    or Enter opens one, the buttons the previous or next."""

    openRequested = Signal(int)
    stepRequested = Signal(int)

    def __init__(self, pairs: PairList, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.pairs = pairs
        self.root = QLabel("")
        self.root.setStyleSheet("color: #9aa0a8; padding: 2px 4px")
        self.root.setWordWrap(True)
        self.list = QListWidget()
        self.list.itemActivated.connect(lambda it: self.openRequested.emit(self.list.row(it)))
        self.previous = QPushButton("◀ Previous")
        self.next = QPushButton("Next ▶")
        self.previous.setToolTip("Open the previous pair (Alt+Left)")
        self.next.setToolTip("Open the next pair (Alt+Right)")
        self.previous.clicked.connect(lambda: self.stepRequested.emit(-1))
        self.next.clicked.connect(lambda: self.stepRequested.emit(1))
        buttons = QHBoxLayout()
        buttons.addWidget(self.previous)
        buttons.addWidget(self.next)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 4)
        lay.setSpacing(2)
        lay.addWidget(self.root)
        lay.addWidget(self.list, 1)
        lay.addLayout(buttons)
        pairs.changed.connect(self.refresh)
        self.refresh()

    def refresh(self) -> None:
        p = self.pairs
        if self.list.count() != len(p.pairs) or [self.list.item(i).data(Qt.ItemDataRole.UserRole)
                                                 for i in range(self.list.count())] != p.names():
            self.list.clear()
            for dp in p.pairs:
                marks = "  ◆ markers" if dp.before_markers and dp.after_markers else ""
                it = QListWidgetItem(f"{dp.name}{marks}")
                it.setData(Qt.ItemDataRole.UserRole, dp.name)
                it.setToolTip(f"{dp.before}\n{dp.after}")
                self.list.addItem(it)
        n = len(p.pairs)
        where = f" ({p.current + 1} of {n} open)" if p.current >= 0 else ""
        self.root.setText(f"{n} pairs in {p.root.name if p.root else ''}{where}")
        for i in range(self.list.count()):
            f = self.list.item(i).font()
            f.setBold(i == p.current)
            self.list.item(i).setFont(f)
        if p.current >= 0:
            self.list.setCurrentRow(p.current)
        self.previous.setEnabled(p.step(-1) is not None)
        self.next.setEnabled(p.step(1) is not None)
