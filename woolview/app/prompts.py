"""How the window's parts talk to the user: errors, questions, file choices and
status-bar messages.

The controllers are given a :class:`Prompts`; :class:`DialogPrompts` is the Qt
one (message boxes and file dialogs over the main window). A test answers the
questions by replacing its methods, e.g. ``window.prompts.ask = lambda *a: "Save"``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

from PySide6.QtCore import Qt
from PySide6.QtWidgets import (
    QFileDialog,
    QInputDialog,
    QMessageBox,
    QStatusBar,
    QWidget,
)

__all__ = ["DialogPrompts", "Prompts"]


class Prompts(Protocol):
    """What a part of the window may ask of the user."""

    def show_error(self, title: str, text: str, details: str = "") -> None:
        """Tell of an error without blocking."""

    def ask(self, title: str, text: str, buttons: tuple[str, ...] = ("Yes", "No")) -> str:
        """A blocking question; the chosen button's text (the last one on Esc)."""

    def choose_open_file(self, caption: str, filters: str, start: str = "") -> Path | None:
        """A file to open, or None."""

    def choose_save_file(self, caption: str, filters: str, start: str = "") -> Path | None:
        """A file to write, or None (the caller asks before replacing one)."""

    def choose_dir(self, caption: str, start: str = "") -> Path | None:
        """A folder, or None."""

    def choose_item(self, title: str, text: str, items: list[str]) -> int | None:
        """The index of one of ``items``, or None."""

    def status(self, text: str, msecs: int = 6000) -> None:
        """A passing message in the status bar."""


class DialogPrompts:
    """:class:`Prompts` as message boxes and file dialogs over ``parent``.

    Attributes
    ----------
    messages : list of (title, text)
        Every error shown, oldest first.
    """

    def __init__(self, parent: QWidget, status_bar: QStatusBar) -> None:
        self.parent = parent
        self.status_bar = status_bar
        self.messages: list[tuple[str, str]] = []

    def show_error(self, title: str, text: str, details: str = "") -> None:
        self.messages.append((title, text))
        self.status(f"{title}: {text}", 10000)
        box = QMessageBox(QMessageBox.Icon.Warning, title, text, QMessageBox.StandardButton.Ok,
                          self.parent)
        if details:
            box.setDetailedText(details)
        box.setAttribute(Qt.WidgetAttribute.WA_DeleteOnClose)
        box.open()

    def ask(self, title: str, text: str, buttons: tuple[str, ...] = ("Yes", "No")) -> str:
        box = QMessageBox(QMessageBox.Icon.Question, title, text,
                          QMessageBox.StandardButton.NoButton, self.parent)
        made = [box.addButton(b, QMessageBox.ButtonRole.AcceptRole if i == 0 else
                              QMessageBox.ButtonRole.RejectRole) for i, b in enumerate(buttons)]
        box.setEscapeButton(made[-1])
        box.exec()
        clicked = box.clickedButton()
        return buttons[made.index(clicked)] if clicked in made else buttons[-1]

    def choose_open_file(self, caption: str, filters: str, start: str = "") -> Path | None:
        path, _ = QFileDialog.getOpenFileName(self.parent, caption, start, filters)
        return Path(path) if path else None

    def choose_save_file(self, caption: str, filters: str, start: str = "") -> Path | None:
        # the controllers confirm a replacement themselves (also of a folder's files)
        path, _ = QFileDialog.getSaveFileName(self.parent, caption, start, filters,
                                              options=QFileDialog.Option.DontConfirmOverwrite)
        return Path(path) if path else None

    def choose_dir(self, caption: str, start: str = "") -> Path | None:
        path = QFileDialog.getExistingDirectory(self.parent, caption, start)
        return Path(path) if path else None

    def choose_item(self, title: str, text: str, items: list[str]) -> int | None:
        item, ok = QInputDialog.getItem(self.parent, title, text, items, 0, False)
        return items.index(item) if ok and item in items else None

    def status(self, text: str, msecs: int = 6000) -> None:
        self.status_bar.showMessage(text, msecs)
