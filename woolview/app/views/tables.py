"""Tables of the correspondences and the markers (sortable; a row selects and centres)."""

from __future__ import annotations

from typing import Any

import numpy as np
from PySide6.QtCore import (
    QAbstractTableModel,
    QModelIndex,
    QPersistentModelIndex,
    QSortFilterProxyModel,
    Qt,
    Signal,
)
from PySide6.QtGui import QColor
from PySide6.QtWidgets import (
    QAbstractItemView,
    QHeaderView,
    QLabel,
    QTableView,
    QVBoxLayout,
    QWidget,
)

from ..model import Selection, SessionModel
from ..style import LAYER_COLOURS, LAYER_TITLES, MARKER_COLOURS

SORT_ROLE = Qt.ItemDataRole.UserRole + 1
Index = QModelIndex | QPersistentModelIndex


def _num(v: float, digits: int = 1) -> str:
    return "" if not np.isfinite(v) else f"{v:.{digits}f}"


class _ColumnsModel(QAbstractTableModel):
    """A table model whose columns are the names in ``COLUMNS``."""

    COLUMNS: tuple[str, ...] = ()

    def columnCount(self, parent: Index = QModelIndex()) -> int:  # noqa: N802
        return 0 if parent.isValid() else len(self.COLUMNS)

    def headerData(self, section: int, orientation: Qt.Orientation,  # noqa: N802
                   role: int = Qt.ItemDataRole.DisplayRole) -> Any:
        if role == Qt.ItemDataRole.DisplayRole and orientation == Qt.Orientation.Horizontal:
            return self.COLUMNS[section]
        return None


class MatchTableModel(_ColumnsModel):
    COLUMNS = ("#", "Layer", "Active", "Before x", "Before y", "After x", "After y",
               "Residual px", "Score", "Weight")

    def __init__(self, model: SessionModel) -> None:
        super().__init__()
        self.model = model
        self._layers = np.empty(0, dtype="<U8")
        model.matchesChanged.connect(self.reset)
        model.sessionChanged.connect(self.reset)
        model.overlayChanged.connect(self._residuals_changed)
        model.matchMoved.connect(self._row_changed)

    def reset(self) -> None:
        self.beginResetModel()
        self._layers = self.model.matches.layers()
        self.endResetModel()

    def _residuals_changed(self, out: object) -> None:
        if getattr(out, "preview", False):
            return  # a drag in progress: the table catches up on release
        n = self.rowCount()
        if n:
            self.dataChanged.emit(self.index(0, 7), self.index(n - 1, 7))

    def _row_changed(self, row: int) -> None:
        self.dataChanged.emit(self.index(row, 0), self.index(row, len(self.COLUMNS) - 1))

    def rowCount(self, parent: Index = QModelIndex()) -> int:  # noqa: N802
        return 0 if parent.isValid() else len(self.model.matches)

    def _value(self, r: int, c: int) -> Any:
        t = self.model.matches
        if c == 0:
            return r
        if c == 1:
            return str(self._layers[r]) if r < len(self._layers) else ""
        if c == 2:
            return bool(t.active[r])
        if c in (3, 4):
            return float(t.before_xy[r, c - 3])
        if c in (5, 6):
            return float(t.after_xy[r, c - 5])
        if c == 7:
            res = self.model.session.residual if self.model.session else None
            return float(res[r]) if res is not None and r < len(res) else float("nan")
        if c == 8:
            return float(t.score[r])
        return float(t.weight[r])

    def data(self, index: Index, role: int = Qt.ItemDataRole.DisplayRole) -> Any:
        if not index.isValid() or index.row() >= len(self.model.matches):
            return None
        r, c = index.row(), index.column()
        if role == SORT_ROLE:
            v = self._value(r, c)
            if isinstance(v, float) and not np.isfinite(v):
                return float("inf")
            return v
        if role == Qt.ItemDataRole.DisplayRole:
            v = self._value(r, c)
            if c == 1:
                return LAYER_TITLES.get(v, v) + (" (edited)" if self.model.matches.edited[r]
                                                  else "")
            if c == 2:
                return "yes" if v else "no"
            if c in (8, 9):
                return _num(v, 3 if c == 8 else 2)
            return _num(v) if isinstance(v, float) else str(v)
        if role == Qt.ItemDataRole.ForegroundRole and c == 1 and r < len(self._layers):
            return QColor(*LAYER_COLOURS.get(str(self._layers[r]), (220, 220, 220)))
        if role == Qt.ItemDataRole.ForegroundRole and c == 2 and not self.model.matches.active[r]:
            return QColor(150, 150, 150)
        if role == Qt.ItemDataRole.TextAlignmentRole and c != 1:
            return int(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
        return None


class MarkerTableModel(_ColumnsModel):
    """Before markers, then after markers."""

    COLUMNS = ("Side", "#", "Colour", "x", "y", "Paired with", "Error px")

    def __init__(self, model: SessionModel) -> None:
        super().__init__()
        self.model = model
        self._errors: dict[int, float] = {}
        model.markersChanged.connect(self.reset)
        model.sessionChanged.connect(self.reset)
        model.resultChanged.connect(self.reset)

    def reset(self) -> None:
        self.beginResetModel()
        self._errors = {}
        errors = self.model.marker_errors()
        m = self.model.markers
        if errors is not None and m is not None:
            paired = np.flatnonzero(m.pair >= 0)
            self._errors = {int(i): float(e) for i, e in zip(paired, errors.error)}
        self.endResetModel()

    def _n(self) -> tuple[int, int]:
        m = self.model.markers
        return (0, 0) if m is None else (m.count("before"), m.count("after"))

    def row_to_marker(self, row: int) -> tuple[str, int]:
        nb, _ = self._n()
        return ("before", row) if row < nb else ("after", row - nb)

    def marker_to_row(self, side: str, i: int) -> int:
        nb, _ = self._n()
        return i if side == "before" else nb + i

    def rowCount(self, parent: Index = QModelIndex()) -> int:  # noqa: N802
        return 0 if parent.isValid() else sum(self._n())

    def _value(self, row: int, c: int) -> Any:
        m = self.model.markers
        assert m is not None
        side, i = self.row_to_marker(row)
        if c == 0:
            return side
        if c == 1:
            return i
        if c == 2:
            return m.colour(side, i) or "?"
        if c in (3, 4):
            return m.position(side, i)[c - 3]
        if c == 5:
            partner = int(m.pair[i]) if side == "before" else m.partner_of_after(i)
            return partner
        return self._errors.get(i, float("nan")) if side == "before" else float("nan")

    def data(self, index: Index, role: int = Qt.ItemDataRole.DisplayRole) -> Any:
        if not index.isValid() or index.row() >= self.rowCount():
            return None
        r, c = index.row(), index.column()
        if role == SORT_ROLE:
            v = self._value(r, c)
            return float("inf") if isinstance(v, float) and not np.isfinite(v) else v
        if role == Qt.ItemDataRole.DisplayRole:
            v = self._value(r, c)
            if c == 5:
                side = self.row_to_marker(r)[0]
                other = "after" if side == "before" else "before"
                return f"{other} {v}" if v >= 0 else ("removed" if side == "before" else "—")
            return _num(v) if isinstance(v, float) else str(v)
        if role == Qt.ItemDataRole.ForegroundRole and c == 2:
            return QColor(*MARKER_COLOURS.get(str(self._value(r, c)), MARKER_COLOURS[""]))
        return None


class SortProxy(QSortFilterProxyModel):
    def __init__(self) -> None:
        super().__init__()
        self.setSortRole(SORT_ROLE)

    def lessThan(self, a: Index, b: Index) -> bool:  # noqa: N802
        va, vb = a.data(SORT_ROLE), b.data(SORT_ROLE)
        try:
            return va < vb
        except TypeError:
            return str(va) < str(vb)


class _Table(QTableView):
    rowActivated = Signal(int)
    """A source row was selected by the user."""

    def __init__(self, source: QAbstractTableModel, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.source = source
        self.proxy = SortProxy()
        self.proxy.setSourceModel(source)
        self.setModel(self.proxy)
        self.setSortingEnabled(True)
        self.sortByColumn(-1, Qt.SortOrder.AscendingOrder)
        self.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.setSelectionMode(QAbstractItemView.SelectionMode.SingleSelection)
        self.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        self.verticalHeader().setVisible(False)
        self.verticalHeader().setDefaultSectionSize(19)
        self.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.Interactive)
        self.horizontalHeader().setStretchLastSection(True)
        self.setAlternatingRowColors(True)
        self._quiet = False
        self.selectionModel().currentRowChanged.connect(self._current_changed)

    def _current_changed(self, current: QModelIndex, _previous: QModelIndex) -> None:
        if self._quiet or not current.isValid():
            return
        self.rowActivated.emit(self.proxy.mapToSource(current).row())

    def select_source_row(self, row: int) -> None:
        """Select (and scroll to) a source row without emitting :attr:`rowActivated`."""
        self._quiet = True
        try:
            if row < 0 or row >= self.source.rowCount():
                self.clearSelection()
                return
            idx = self.proxy.mapFromSource(self.source.index(row, 0))
            self.selectionModel().setCurrentIndex(
                idx, self.selectionModel().SelectionFlag.ClearAndSelect
                | self.selectionModel().SelectionFlag.Rows)
            self.scrollTo(idx)
        finally:
            self._quiet = False


class MatchTableView(_Table):
    def __init__(self, model: SessionModel, parent: QWidget | None = None) -> None:
        self.table_model = MatchTableModel(model)
        super().__init__(self.table_model, parent)
        for c, w in enumerate((46, 120, 48, 62, 62, 62, 62, 74, 56)):
            self.setColumnWidth(c, w)
        model.selectionChanged.connect(self._follow)
        self.model_ = model

    def _follow(self) -> None:
        sel = self.model_.selection
        self.select_source_row(sel.index if sel.kind == "match" else -1)


class MarkerTableView(_Table):
    markerActivated = Signal(str, int)

    def __init__(self, model: SessionModel, parent: QWidget | None = None) -> None:
        self.table_model = MarkerTableModel(model)
        super().__init__(self.table_model, parent)
        for c, w in enumerate((52, 40, 64, 60, 60, 84, 64)):
            self.setColumnWidth(c, w)
        self.rowActivated.connect(
            lambda r: self.markerActivated.emit(*self.table_model.row_to_marker(r)))
        model.selectionChanged.connect(self._follow)
        self.model_ = model

    def _follow(self) -> None:
        sel: Selection = self.model_.selection
        if sel.kind == "marker":
            self.select_source_row(self.table_model.marker_to_row(sel.side, sel.index))
        else:
            self.select_source_row(-1)


class TablePane(QWidget):
    """A table under a line that counts its rows (the dock's tab keeps a short title)."""

    def __init__(self, table: QTableView, hint: str, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.table = table
        self.count = QLabel("")
        self.count.setStyleSheet("color: #9aa0a8; padding: 2px 4px")
        self.count.setToolTip(hint)
        self.count.setWordWrap(True)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.setSpacing(0)
        lay.addWidget(self.count)
        lay.addWidget(table, 1)
