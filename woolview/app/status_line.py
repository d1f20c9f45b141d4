"""The labels of the main window's status bar."""

from __future__ import annotations

from PySide6.QtWidgets import QLabel, QStatusBar

__all__ = ["StatusLine"]


class StatusLine:
    """The stage of the current task (left) and the timings, re-solve and cursor
    position (right) of a status bar.

    Attributes
    ----------
    stage : QLabel
        What the last task that shows progress is doing or how it ended.
    timing : QLabel
        Seconds per stage of the last run or fit.
    solve : QLabel
        The last re-solve after an edit.
    cursor : QLabel
        The photo and pixel under the mouse.
    """

    def __init__(self, bar: QStatusBar) -> None:
        self.bar = bar
        self.stage = QLabel("")
        self.timing = QLabel("")
        self.solve = QLabel("")
        self.cursor = QLabel("")
        for w in (self.timing, self.solve, self.cursor):
            w.setStyleSheet("color: #aab0b8; padding: 0 6px")
            bar.addPermanentWidget(w)
        bar.addWidget(self.stage, 1)

    def message(self, text: str, msecs: int = 6000) -> None:
        """A passing message (the stage label shows again after ``msecs``)."""
        self.bar.showMessage(text, msecs)

    def clear_results(self) -> None:
        """Forget the stage, timings and re-solve of the previous session."""
        self.stage.setText("")
        self.timing.setText("")
        self.solve.setText("")
        self.bar.clearMessage()
