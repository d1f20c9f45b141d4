"""The pairs of a dataset folder the user is going through, one after the other."""

from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import QObject, Signal

from ..io.dataset import DatasetPair

__all__ = ["PairList"]


def _same(a: Path | None, b: Path | None) -> bool:
    if a is None or b is None:
        return False
    try:
        return Path(a).resolve() == Path(b).resolve()
    except OSError:
        return False


class PairList(QObject):
    """The pairs of :attr:`root`, and which of them the session shows (:attr:`current`)."""

    changed = Signal()
    """The list or the current pair changed."""

    def __init__(self, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.pairs: list[DatasetPair] = []
        self.root: Path | None = None
        self.current = -1

    def set_pairs(self, pairs: list[DatasetPair], root: Path) -> None:
        self.pairs, self.root, self.current = list(pairs), Path(root), -1
        self.changed.emit()

    def follow(self, before: Path | None, after: Path | None) -> None:
        """Make the pair of these photos the current one (-1 when it is not in the list)."""
        self.current = next((i for i, p in enumerate(self.pairs)
                             if _same(p.before, before) and _same(p.after, after)), -1)
        self.changed.emit()

    def names(self) -> list[str]:
        return [p.name for p in self.pairs]

    def step(self, delta: int) -> int | None:
        """The index ``delta`` places from the current one, or None past either end."""
        if not self.pairs:
            return None
        i = (0 if delta > 0 else len(self.pairs) - 1) if self.current < 0 else self.current + delta
        return i if 0 <= i < len(self.pairs) else None
