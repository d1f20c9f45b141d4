"""Background workers: one-off tasks on a thread pool, and the coalescing solve thread."""

from __future__ import annotations

import dataclasses
import threading
import traceback
from collections.abc import Callable
from typing import Any

from PySide6.QtCore import QObject, QRunnable, QThread, QThreadPool, Signal

from ..core.errors import Cancelled, WoolviewError
from ..core.progress import CancelToken
from .solve import SolveEngine, SolveRequest

TaskFn = Callable[[Callable[[str, float], None], CancelToken], Any]


def describe_exception(exc: BaseException) -> tuple[str, str]:
    """A user-facing message and the details (a traceback for unexpected errors)."""
    if isinstance(exc, WoolviewError):
        return str(exc), ""
    if isinstance(exc, OSError):
        where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
        return f"{exc.strerror or exc}{where}", ""
    return (f"Unexpected error: {type(exc).__name__}: {exc}",
            "".join(traceback.format_exception(exc)))


class TaskSignals(QObject):
    progress = Signal(str, float)
    finished = Signal(object)
    failed = Signal(str, str)
    cancelled = Signal()
    done = Signal()
    """Emitted last, whatever the outcome."""


class Task(QRunnable):
    """Runs ``fn(progress, cancel)`` on a pool thread and reports through :attr:`signals`."""

    def __init__(self, name: str, fn: TaskFn) -> None:
        super().__init__()
        self.name = name
        self.fn = fn
        self.token = CancelToken()
        self.signals = TaskSignals()
        self.setAutoDelete(False)

    def cancel(self) -> None:
        self.token.cancel()

    def run(self) -> None:
        try:
            out = self.fn(self.signals.progress.emit, self.token)
        except Cancelled:
            self.signals.cancelled.emit()
        except BaseException as exc:  # reported to the UI, never lost in a thread
            self.signals.failed.emit(*describe_exception(exc))
        else:
            if self.token.cancelled:
                self.signals.cancelled.emit()
            else:
                self.signals.finished.emit(out)
        self.signals.done.emit()


class TaskRunner(QObject):
    """Starts :class:`Task` s and keeps them alive until they are done."""

    def __init__(self, parent: QObject | None = None, threads: int = 2) -> None:
        super().__init__(parent)
        self.pool = QThreadPool(self)
        self.pool.setMaxThreadCount(threads)
        self.tasks: set[Task] = set()

    def start(self, name: str, fn: TaskFn,
              connect: Callable[[Task], None] | None = None) -> Task:
        """Start ``fn`` in a worker; ``connect(task)`` hooks up its signals first
        (a signal emitted before anything is connected to it is lost)."""
        task = Task(name, fn)
        self.tasks.add(task)
        if connect is not None:
            connect(task)
        task.signals.done.connect(lambda t=task: self.tasks.discard(t))
        self.pool.start(task)
        return task

    def running(self, name: str | None = None) -> list[Task]:
        return [t for t in self.tasks if name is None or t.name == name]

    def cancel_all(self) -> None:
        for t in list(self.tasks):
            t.cancel()

    def wait(self, msecs: int = 30000) -> bool:
        return self.pool.waitForDone(msecs)


class SolveThread(QThread):
    """Re-solves the deformation off the UI thread; only the latest request matters.

    :meth:`submit` replaces any request still waiting. A full solve is abandoned
    as soon as a newer request arrives (the solve checks between steps), so a
    drag that resumes right after a release never waits for the full solve. A
    ``staged`` request is answered twice: a preview, then the full solve.
    """

    solved = Signal(object)
    failed = Signal(str)

    def __init__(self, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self._cv = threading.Condition()
        self._pending: SolveRequest | None = None
        self._engine: SolveEngine | None = None
        self._stop = False
        self._busy = False

    def set_engine(self, engine: SolveEngine | None) -> None:
        with self._cv:
            self._engine = engine
            self._pending = None

    def submit(self, request: SolveRequest) -> None:
        with self._cv:
            self._pending = request
            self._cv.notify()

    @property
    def idle(self) -> bool:
        with self._cv:
            return self._pending is None and not self._busy

    def stop(self) -> None:
        with self._cv:
            self._stop = True
            self._pending = None
            self._cv.notify()
        self.wait(10000)

    def _newer_waiting(self) -> bool:
        return self._pending is not None or self._stop

    def run(self) -> None:
        while True:
            with self._cv:
                while self._pending is None and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                request, engine = self._pending, self._engine
                self._pending = None
                self._busy = True
            try:
                if engine is None:
                    continue
                rebuilt = False
                if request.staged and not request.preview:
                    first = engine.solve(dataclasses.replace(request, preview=True))
                    self.solved.emit(first)
                    rebuilt = first.rebuilt
                    if self._newer_waiting():
                        continue
                cancel = (lambda: False) if request.preview else self._newer_waiting
                out = engine.solve(request, cancel=cancel)
                out.rebuilt = out.rebuilt or rebuilt
            except Cancelled:
                continue
            except BaseException as exc:  # shown to the user; the thread lives on
                self.failed.emit(describe_exception(exc)[0])
            else:
                self.solved.emit(out)
            finally:
                with self._cv:
                    self._busy = False
