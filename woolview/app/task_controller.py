"""Background work of the window: registration runs, re-fits to saved
correspondences and marker detection, with progress, Cancel and error messages.

:class:`TaskController` starts the plain functions of :mod:`.jobs` in workers
and applies their results to the :class:`~.model.SessionModel`; other parts
(exports) start their jobs through :meth:`TaskController.start_task`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from PySide6.QtCore import QObject, Signal

from ..core.config import RegistrationConfig
from ..core.errors import ConfigError
from ..core.tables import MatchTable
from ..dense.model import classifier_card
from ..fitting import FIT_STAGES, RegistrationResult, added_correspondences, classifier_note
from ..pipeline import run_stages
from . import jobs
from .model import SessionModel
from .panels import RunPanel
from .prompts import Prompts
from .status_line import StatusLine
from .workers import Task, TaskFn, TaskRunner

__all__ = ["RUN_TASKS", "TaskController", "describe_classifier", "overall_fraction"]

RUN_TASKS = ("run", "refit")
"""Tasks that replace the session's registration (one at a time; Cancel stops them)."""


def describe_classifier(card: dict[str, Any]) -> str:
    """``3 MLPs, trained on fleece00, fleece01``: a :func:`~woolview.dense.classifier_card`
    in words."""
    n = card["members"]
    text = f"{n} MLP{'s' if n != 1 else ''}"
    if card.get("trained_on"):
        text += f", trained on {', '.join(card['trained_on'])}"
    return text


def overall_fraction(stages: tuple[str, ...], stage: str, fraction: float) -> float | None:
    """How far a task of ``stages`` is when ``stage`` is ``fraction`` done
    (None for a stage not in ``stages``)."""
    if stage not in stages:
        return None
    return (stages.index(stage) + min(max(fraction, 0.0), 1.0)) / len(stages)


class TaskController(QObject):
    """Runs, re-fits and marker detection of the current session.

    Parameters
    ----------
    model : SessionModel
    run_panel : RunPanel
        Gives the run settings; shows progress, Run and Cancel.
    status : StatusLine
        Its stage label tells what the task that shows progress is doing, and
        how it ended; its timing label the seconds per stage of a run or fit.
    prompts : Prompts
        For errors.
    """

    runFinished = Signal(str)
    """A run or re-fit ended: ``"finished"``, ``"failed"`` or ``"cancelled"``."""
    taskFinished = Signal(str, str)
    """A background task ended: its name and its outcome."""
    runningChanged = Signal(bool)
    """A run or re-fit started (True) or ended (False)."""

    def __init__(self, model: SessionModel, run_panel: RunPanel, status: StatusLine,
                 prompts: Prompts, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.model = model
        self.run_panel = run_panel
        self.status = status
        self.prompts = prompts
        self.runner = TaskRunner(self)
        self.run_task: Task | None = None
        run_panel.classifierFileRequested.connect(self.choose_classifier)

    @property
    def running(self) -> bool:
        """A run or a re-fit is going."""
        return self.run_task is not None

    def in_flight(self, name: str | None = None) -> list[Task]:
        """The tasks still going (of ``name``, or all)."""
        return self.runner.running(name)

    def choose_classifier(self) -> Path | None:
        """Ask for a dense classifier file; the run panel shows it when it can be read
        (else an error says why and the choice stays as it was)."""
        path = self.prompts.choose_open_file("Dense classifier",
                                             "Dense classifiers (*.npz);;All files (*)")
        if path is None:
            return None
        try:
            card = classifier_card(path)
        except ConfigError as exc:
            self.prompts.show_error("Cannot use this classifier", str(exc))
            return None
        self.run_panel.set_classifier(path, describe_classifier(card))
        self.status.message(f"Dense classifier: {path.name}", 4000)
        return path

    # --- runs and re-fits

    def start_run(self, config: RegistrationConfig | None = None) -> Task | None:
        """Register the session's pair with ``config`` (default: the run panel's)."""
        s = self.model.session
        if s is None:
            return None
        if self.run_task is not None:
            self.status.message("A run is already going", 4000)
            return None
        cfg = config or self.run_panel.config()
        if config is not None:
            self.run_panel.set_config(config)
        s.config = cfg
        pair = s.pair
        return self._start_run_task(
            "run", lambda p, c: jobs.run_registration(pair, cfg, p, c), self.apply_run,
            "Registering", run_stages(cfg))

    def start_refit(self) -> Task | None:
        """Fit the configured deformation to the session's active correspondences."""
        s = self.model.session
        if s is None or self.run_task is not None:
            return None
        pair, table, cfg, flow = s.pair, s.matches.copy(), s.config, s.disagreement
        return self._start_run_task(
            "refit", lambda p, c: jobs.refit(pair, table, cfg, p, c, disagreement=flow),
            self.apply_refit,
            "Fitting to the correspondences", FIT_STAGES)

    def _start_run_task(self, name: str, fn: TaskFn, on_finished: Callable[[Any], None],
                        label: str, stages: tuple[str, ...]) -> Task:
        task = self.start_task(name, fn, on_finished, label=label, stages=stages)
        self.run_task = task
        self.run_panel.set_running(True)
        self.run_panel.set_progress(0.0, f"{label}…")
        self.runningChanged.emit(True)
        return task

    def cancel_run(self) -> None:
        """Cancel the run or re-fit, and a dataset export."""
        for t in self.runner.running():
            if t.name in (*RUN_TASKS, "dataset"):
                t.cancel()
        if self.run_task is not None:
            self.run_panel.set_progress(self.run_panel.progress.value() / 1000, "Cancelling…")

    def apply_run(self, result: RegistrationResult) -> None:
        """Make a run's result the session's: every correspondence it produced
        (:meth:`MatchTable.from_result`) plus the hand edits of the previous table."""
        s = self.model.session
        if s is None:
            return
        table = MatchTable.from_result(result)
        if len(s.matches):
            table = table.carry_edits(s.matches)
        self.model.set_result(result, table)
        self.model.mark_dirty()
        self._show_timings(result, "Run")
        added = ", ".join(added_correspondences(result.correspondences.counts(), result.stages))
        self.run_panel.set_progress(1.0, f"Done: {int(result.inliers.sum())} of "
                                         f"{len(result.putative)} matches kept"
                                         + (f", {added}" if added else "")
                                         + classifier_note(result.stages))

    def apply_refit(self, result: RegistrationResult) -> None:
        """Make a re-fit's result the session's (the table stays as it is); the
        optional stages' reports of the run that made the table are kept."""
        s = self.model.session
        if s is None:
            return
        if not result.stages:
            earlier = s.result.stages if s.result is not None else (s.summary or {}).get("stages")
            result.stages = dict(earlier or {})
        self.model.set_result(result, None)
        self._show_timings(result, "Fit")
        self.run_panel.set_progress(1.0, "Fitted to the saved correspondences")

    def _show_timings(self, result: RegistrationResult, what: str) -> None:
        total = sum(result.timings.values())
        parts = " · ".join(f"{k} {v:.2f}" for k, v in result.timings.items())
        self.status.timing.setText(f"{what} {total:.2f} s ({parts})")
        self.status.stage.setText(f"{what} finished in {total:.2f} s")

    # --- marker detection

    def start_markers(self) -> Task | None:
        """Detect the markers in the session's marker photos."""
        s = self.model.session
        if s is None or not s.marker_images:
            self.status.message("No marker photos (*_markers.png) beside this pair", 6000)
            return None
        dp, clean, scale = s.dataset_pair, (s.pair.before, s.pair.after), s.marker_scale
        return self.start_task(
            "markers", lambda p, c: jobs.load_markers(dp, clean, p, c, scale=scale),
            lambda table: self.model.set_markers(table), label="Detecting markers",
            show_progress=False)

    # --- any task

    def start_task(self, name: str, fn: TaskFn, on_finished: Callable[[Any], None], *,
                   label: str, show_progress: bool = True,
                   stages: tuple[str, ...] = ()) -> Task:
        """Run ``fn(progress, cancel)`` in a worker; ``on_finished(result)`` follows
        on the UI thread if the session is still the one it started with.

        Parameters
        ----------
        label : str
            Names the task in progress texts and messages.
        show_progress : bool
            Show its progress and outcome in the stage label and the run panel
            (for runs, re-fits, exports); else only a passing message says it started.
        stages : tuple of str
            The stages it reports in order, for the run panel's progress bar
            (empty: the fraction of whatever stage it reports).
        """
        session = self.model.session
        lasting = name in ("dataset", "export")  # they outlive a change of session
        outcome: list[str] = []

        def ended(how: str) -> None:
            outcome.append(how)
            if show_progress:
                self.status.stage.setText(f"{label}: {'done' if how == 'finished' else how}")

        def finished(out: Any) -> None:
            ended("finished")
            if self.model.session is session:
                on_finished(out)
            self.taskFinished.emit(name, "finished")

        def failed(message: str, details: str) -> None:
            ended("failed")
            if self.model.session is session or lasting:
                self.prompts.show_error(f"{label} failed", message, details)
            self.taskFinished.emit(name, "failed")

        def cancelled() -> None:
            ended("cancelled")
            self.status.message(f"{label}: cancelled", 6000)
            self.taskFinished.emit(name, "cancelled")

        def connect(task: Task) -> None:
            sig = task.signals
            if show_progress:
                sig.progress.connect(lambda stage, f: self._on_progress(task, label, stages,
                                                                        stage, f))
            sig.finished.connect(finished)
            sig.failed.connect(failed)
            sig.cancelled.connect(cancelled)
            sig.done.connect(lambda: self._task_done(task, outcome[0] if outcome else "failed"))

        if show_progress:
            self.status.stage.setText(f"{label}…")
        else:
            self.status.message(f"{label}…", 4000)
        return self.runner.start(name, fn, connect)

    def _on_progress(self, task: Task, label: str, stages: tuple[str, ...], stage: str,
                     fraction: float) -> None:
        if task.token.cancelled:
            return  # the worker reports until it reaches a cancel check
        text = f"{label}: {stage} {round(100 * fraction)} %"
        self.status.stage.setText(text)
        if task.name in (*RUN_TASKS, "dataset"):
            overall = overall_fraction(stages, stage, fraction) if stages else fraction
            if overall is None:
                overall = self.run_panel.progress.value() / 1000
            self.run_panel.set_progress(overall, text)

    def _task_done(self, task: Task, outcome: str) -> None:
        if task is self.run_task:
            self.run_task = None
            self.run_panel.set_running(False)
            if outcome == "cancelled":
                self.run_panel.set_progress(0.0, "Cancelled")
            elif outcome == "failed":
                self.run_panel.set_progress(0.0, "Failed")
            self.runningChanged.emit(False)
            self.runFinished.emit(outcome)

    def shutdown(self, msecs: int = 20000) -> bool:
        """Cancel every task and wait for the workers (on close)."""
        self.runner.cancel_all()
        return self.runner.wait(msecs)
