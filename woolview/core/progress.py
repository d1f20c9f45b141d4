"""Progress reporting and cooperative cancellation, passed as parameters."""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from typing import Callable, Iterator, Protocol, Union

from .errors import Cancelled

ProgressCallback = Callable[[str, float], None]
"""``progress(stage, fraction)``; ``fraction`` runs from 0 to 1 within ``stage``."""


class CancelToken:
    """A thread-safe flag a caller sets to ask a long run to stop.

    Stages call :meth:`check` between iterations; it raises :class:`Cancelled`
    once :meth:`cancel` has been called.
    """

    def __init__(self) -> None:
        self._event = threading.Event()

    def cancel(self) -> None:
        self._event.set()

    @property
    def cancelled(self) -> bool:
        return self._event.is_set()

    def check(self) -> None:
        if self._event.is_set():
            raise Cancelled("run cancelled")


class _CancelLike(Protocol):
    def check(self) -> None: ...


CancelArg = Union[CancelToken, Callable[[], bool], None]


def check_cancel(cancel: CancelArg) -> None:
    """Raise :class:`Cancelled` if ``cancel`` says so.

    ``cancel`` may be a :class:`CancelToken`, a zero-argument callable returning
    ``True`` when the run should stop, or ``None``.
    """
    if cancel is None:
        return
    if isinstance(cancel, CancelToken):
        cancel.check()
    elif cancel():
        raise Cancelled("run cancelled")


def report(progress: ProgressCallback | None, stage: str, fraction: float) -> None:
    """Call ``progress`` if given, clamping ``fraction`` to [0, 1]."""
    if progress is not None:
        progress(stage, min(1.0, max(0.0, float(fraction))))


@contextmanager
def timed(timings: dict[str, float], stage: str, progress: ProgressCallback | None,
          cancel: CancelArg) -> Iterator[None]:
    """Check ``cancel``, report ``stage`` 0 -> 1 and add its seconds to ``timings``."""
    check_cancel(cancel)
    report(progress, stage, 0.0)
    t0 = time.perf_counter()
    yield
    timings[stage] = timings.get(stage, 0.0) + time.perf_counter() - t0
    report(progress, stage, 1.0)
