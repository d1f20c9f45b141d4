"""Views that show one region of the before frame, whatever their shapes."""

from __future__ import annotations

from collections.abc import Iterable

from .photo_view import EditViewBox

__all__ = ["RegionLink"]


class RegionLink:
    """Keeps the member views on the region the user last chose in any of them.

    Whenever a member's range changes (a pan, a zoom, a fit, a programmatic
    region) the others are given its target rectangle; each shows at least that
    rectangle in its own aspect (the view boxes lock the aspect). A change a
    resize makes is not passed on: a view that grows shows more, it does not
    zoom the others.
    """

    def __init__(self, boxes: Iterable[EditViewBox]) -> None:
        self.boxes = list(boxes)
        self.members: set[EditViewBox] = set(self.boxes)
        self._busy = False
        for vb in self.boxes:
            vb.sigRangeChanged.connect(lambda *_args, vb=vb: self._changed(vb))

    def set_member(self, vb: EditViewBox, on: bool, follow: EditViewBox | None = None) -> None:
        """Let ``vb`` follow the others (and take ``follow``'s region now) or go its own way."""
        if on:
            self.members.add(vb)
            if follow is not None:
                self._apply(follow, [vb])
        else:
            self.members.discard(vb)

    def _changed(self, source: EditViewBox) -> None:
        if self._busy or source.resizing or source not in self.members:
            return
        self._apply(source, [vb for vb in self.boxes if vb in self.members and vb is not source])

    def _apply(self, source: EditViewBox, targets: list[EditViewBox]) -> None:
        rect = source.targetRect()
        self._busy = True
        try:
            for vb in targets:
                vb.setRange(rect, padding=0)
        finally:
            self._busy = False
