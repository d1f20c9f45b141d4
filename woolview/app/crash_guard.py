"""Unexpected errors in the app become a message, never an abort.

:func:`install` replaces ``sys.excepthook`` (which PySide calls for an
exception raised in a slot or an event handler) with one that still prints
the traceback to stderr, for a bug report, and then tells the user in a box.
"""

from __future__ import annotations

import sys
import traceback
from collections.abc import Callable
from types import TracebackType

__all__ = ["describe_unexpected", "install"]

ShowError = Callable[[str, str, str], None]


def describe_unexpected(exc: BaseException) -> tuple[str, str]:
    """A one-line message and the traceback of an exception nobody expected."""
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    text = f"{type(exc).__name__}: {first}" if first else type(exc).__name__
    message = (f"woolview hit an unexpected error ({text}). The session is still open; "
               "save your work under a new name.")
    return message, "".join(traceback.format_exception(exc))


def install(show_error: ShowError) -> Callable[..., None]:
    """Route uncaught exceptions to ``show_error(title, text, details)``; returns the old hook."""
    previous = sys.excepthook
    showing = [False]

    def hook(kind: type[BaseException], exc: BaseException, tb: TracebackType | None) -> None:
        if issubclass(kind, KeyboardInterrupt):
            previous(kind, exc, tb)
            return
        traceback.print_exception(kind, exc, tb, file=sys.stderr)
        if showing[0]:  # the box itself failed: stderr is all that is left
            return
        showing[0] = True
        try:
            text, details = describe_unexpected(exc.with_traceback(tb))
            show_error("Unexpected error", text, details)
        except Exception:  # noqa: BLE001 (never let the hook raise)
            traceback.print_exc(file=sys.stderr)
        finally:
            showing[0] = False

    sys.excepthook = hook
    return previous
