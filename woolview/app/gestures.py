"""Mouse gestures as generators (napari style): press -> moves -> release.

A photo view turns the Qt mouse events of one left-button gesture into
:class:`Pointer` s and feeds them to the generator that the editing tools
return for the press (:meth:`~.tools.EditTools.press`). After each event the
generator yields whether the view should pan by that move; the gesture ends
when the release has been sent. A press becomes a drag only once the pointer
has moved :data:`DRAG_DIST_THRESHOLD` screen pixels from where it went down, so
a click with a shaky hand is still a click.
"""

from __future__ import annotations

import math
from collections.abc import Generator
from dataclasses import dataclass

from PySide6.QtCore import Qt

__all__ = ["DRAG_DIST_THRESHOLD", "Gesture", "Pointer", "beyond_threshold"]

DRAG_DIST_THRESHOLD = 5.0
"""Screen pixels a pressed pointer must move before the press counts as a drag."""


@dataclass(frozen=True)
class Pointer:
    """One mouse event of a gesture.

    Attributes
    ----------
    kind : str
        ``"press"``, ``"move"`` or ``"release"``.
    view : str
        The view's name (``"before"``, ``"after"``…).
    x, y : float
        Full-resolution image pixel under the pointer.
    sx, sy : float
        The pointer in the view's viewport, screen pixels.
    tol : float
        How far (image pixels) from a point a click may land and still pick it.
    modifiers : Qt.KeyboardModifier
    """

    kind: str
    view: str
    x: float
    y: float
    sx: float
    sy: float
    tol: float
    modifiers: Qt.KeyboardModifier = Qt.KeyboardModifier.NoModifier


Gesture = Generator[bool, Pointer, None]
"""Primed with ``next()`` after the press, then sent every move and the release;
each yield says whether the view pans by the move just sent."""


def beyond_threshold(a: Pointer, b: Pointer, threshold: float = DRAG_DIST_THRESHOLD) -> bool:
    """Whether ``b`` lies at least ``threshold`` screen pixels from ``a``."""
    return math.hypot(b.sx - a.sx, b.sy - a.sy) >= threshold
