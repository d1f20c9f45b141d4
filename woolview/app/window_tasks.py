"""Background work of the main window: runs, re-fits, marker detection, exports."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..core.config import RegistrationConfig
from ..core.tables import MatchTable
from ..fitting import RegistrationResult
from ..pipeline import STAGES
from . import jobs
from .dialogs import DatasetExportDialog
from .workers import Task

if TYPE_CHECKING:
    from .main_window import MainWindow

    _Base = MainWindow
else:
    _Base = object


class TasksMixin(_Base):
    """Starts the long jobs of :mod:`.jobs` in workers, with progress, Cancel and
    error messages, and applies their results to the model."""

    def start_run(self, config: RegistrationConfig | None = None) -> Task | None:
        s = self.model.session
        if s is None:
            return None
        if self.run_task is not None:
            self.statusBar().showMessage("A run is already going", 4000)
            return None
        cfg = config or self.run_panel.config()
        if config is not None:
            self.run_panel.set_config(config)
        s.config = cfg
        pair = s.pair

        def fn(progress, cancel):
            return jobs.run_registration(pair, cfg, progress, cancel)

        task = self._start_task("run", fn, self._run_finished, label="Registering")
        self.run_task = task
        self.run_panel.set_running(True)
        self._update_actions()
        return task

    def cancel_run(self) -> None:
        for t in self.tasks.running():
            if t.name in ("run", "refit", "dataset"):
                t.cancel()
        if self.run_task is not None:
            self.run_panel.set_progress(self.run_panel.progress.value() / 1000, "Cancelling…")

    def start_refit(self) -> Task | None:
        s = self.model.session
        if s is None or self.run_task is not None:
            return None
        pair, table, cfg = s.pair, s.matches.copy(), s.config
        task = self._start_task("refit", lambda p, c: jobs.refit(pair, table, cfg, p, c),
                                self._refit_finished, label="Fitting to the correspondences")
        self.run_task = task
        self.run_panel.set_running(True)
        return task

    def start_markers(self) -> Task | None:
        s = self.model.session
        if s is None or not s.marker_images:
            self.statusBar().showMessage("No marker photos (*_markers.png) beside this pair", 6000)
            return None
        dp, clean = s.dataset_pair, (s.pair.before, s.pair.after)
        return self._start_task(
            "markers", lambda p, c: jobs.load_markers(dp, clean, p, c),
            lambda table: self.model.set_markers(table), label="Detecting markers",
            show_progress=False)

    def _start_task(self, name: str, fn, on_finished: Callable[[Any], None], *,
                    label: str, show_progress: bool = True) -> Task:
        session = self.model.session

        def finished(out: Any) -> None:
            if self.model.session is session:
                on_finished(out)
            self.taskFinished.emit(name, "finished")

        def failed(message: str, details: str) -> None:
            if self.model.session is session or name in ("dataset", "export"):
                self.show_error(f"{label} failed", message, details)
            self.taskFinished.emit(name, "failed")

        def cancelled() -> None:
            self.statusBar().showMessage(f"{label}: cancelled", 6000)
            self.taskFinished.emit(name, "cancelled")

        task = self.tasks.start(name, fn)
        sig = task.signals
        if show_progress:
            sig.progress.connect(lambda stage, f: self._on_progress(name, label, stage, f))
        sig.finished.connect(finished)
        sig.failed.connect(failed)
        sig.cancelled.connect(cancelled)
        sig.done.connect(lambda: self._task_done(task))
        self.stage_label.setText(f"{label}…")
        return task

    def _task_done(self, task: Task) -> None:
        if task is self.run_task:
            self.run_task = None
            self.run_panel.set_running(False)
            outcome = "cancelled" if task.token.cancelled else "done"
            if outcome == "cancelled":
                self.run_panel.set_progress(0.0, "Cancelled")
            self.runFinished.emit("cancelled" if task.token.cancelled else "finished")
        self._update_actions()

    def _on_progress(self, name: str, label: str, stage: str, fraction: float) -> None:
        if name in ("run", "refit") and stage in STAGES:
            overall = (STAGES.index(stage) + fraction) / len(STAGES)
        else:
            overall = fraction
        text = f"{label}: {stage} {int(round(100 * fraction))} %"
        self.stage_label.setText(text)
        if name in ("run", "refit", "dataset"):
            self.run_panel.set_progress(overall, text)

    def _run_finished(self, result: RegistrationResult) -> None:
        s = self.model.session
        assert s is not None
        table = MatchTable.from_result(result)
        if len(s.matches):
            table = table.carry_edits(s.matches)
        self.model.set_result(result, table)
        self.model.mark_dirty()
        self._show_timings(result, "Run")
        self.run_panel.set_progress(1.0, f"Done: {int(result.inliers.sum())} of "
                                         f"{len(result.putative)} matches kept")

    def _refit_finished(self, result: RegistrationResult) -> None:
        self.model.set_result(result, None)
        self._show_timings(result, "Fit")
        self.run_panel.set_progress(1.0, "Fitted to the saved correspondences")

    def _show_timings(self, result: RegistrationResult, what: str) -> None:
        total = sum(result.timings.values())
        parts = " · ".join(f"{k} {v:.2f}" for k, v in result.timings.items())
        self.timing_label.setText(f"{what} {total:.2f} s ({parts})")
        self.stage_label.setText(f"{what} finished in {total:.2f} s")

    def export_inputs(self) -> jobs.ExportInputs | None:
        s = self.model.session
        if s is None or s.result is None:
            self.show_error("Nothing to export", "Run the registration first (Ctrl+R).")
            return None
        return jobs.ExportInputs(
            s.pair, s.result, s.matches.copy(),
            None if s.residual is None else s.residual.copy(),
            None if s.markers is None else s.markers.copy(), s.marker_images)

    def export(self, kind: str, path: Path) -> Task | None:
        """Export one thing (``geojson``, ``svg``, ``npz``, ``csv``, ``json``, ``masks``,
        ``markers``, ``all``) to ``path`` (a file, or a folder for the last three)."""
        inp = self.export_inputs()
        if inp is None:
            return None
        if kind == "markers" and inp.markers is None:
            self.show_error("Nothing to export", "This pair has no markers.")
            return None
        path = Path(path)
        h, w = inp.pair.shape

        def fn(progress, cancel) -> Any:
            from ..io.formats import save_matches_csv, save_matches_json
            from ..outputs import save_masks, save_registration_npz

            if kind == "geojson":
                return jobs.export_skirting_line(path, inp)
            if kind == "svg":
                return jobs.export_svg(path, inp)
            if kind == "npz":
                save_registration_npz(path, inp.result)
                return path
            if kind == "csv":
                return save_matches_csv(path, inp.matches, inp.residual)
            if kind == "json":
                return save_matches_json(path, inp.matches, pair=inp.pair.name, width=w,
                                         height=h, residual=inp.residual)
            if kind == "masks":
                return save_masks(path, inp.result)
            if kind == "markers":
                return jobs.export_markers(path, inp)
            if kind == "all":
                return jobs.export_everything(path, inp, progress, cancel)
            raise ValueError(f"unknown export {kind!r}")

        return self._start_task("export", fn,
                                lambda out: self.statusBar().showMessage(f"Exported to {path}",
                                                                         8000),
                                label="Export")

    def export_dataset(self, root: Path, out_dir: Path, config: RegistrationConfig | str,
                       marker_formats: tuple[str, ...] = ("csv", "json", "labelme", "cvat"),
                       registrations: bool = True) -> Task:
        from ..core.config import preset

        cfg = preset(config) if isinstance(config, str) else config

        def done(summary: dict) -> None:
            n_ok, n_bad = len(summary["registered"]), len(summary["failed"])
            text = f"Dataset export: {n_ok} pairs registered, {n_bad} failed, into {out_dir}"
            self.statusBar().showMessage(text, 15000)
            self.run_panel.set_progress(1.0, text)
            if n_bad:
                lines = "\n".join(f"{f['pair']}: {f['error']}" for f in summary["failed"][:10])
                self.show_error("Some pairs failed", f"{n_bad} pairs could not be exported:\n{lines}")

        task = self._start_task(
            "dataset", lambda p, c: jobs.export_dataset(Path(root), Path(out_dir), cfg,
                                                        tuple(marker_formats), registrations, p, c),
            done, label="Dataset export")
        return task

    def _export_file_dialog(self, kind: str) -> None:
        s = self.model.session
        if s is None:
            return
        names = {"geojson": ("skirting_line.geojson", "GeoJSON (*.geojson *.json)"),
                 "svg": ("skirting_line.svg", "SVG (*.svg)"),
                 "npz": ("registration.npz", "NumPy archive (*.npz)"),
                 "csv": ("correspondences.csv", "CSV (*.csv)"),
                 "json": ("correspondences.json", "JSON (*.json)")}
        default, filters = names[kind]
        path = self.choose_save_file("Export", filters, str(Path(self._last_dir()) / default))
        if path is not None:
            self.export(kind, path)

    def _export_dir_dialog(self, kind: str) -> None:
        d = self.choose_dir("Export into folder", self._last_dir())
        if d is not None:
            self.export(kind, d)

    def _export_all_dialog(self) -> None:
        self._export_dir_dialog("all")

    def _export_dataset_dialog(self) -> None:
        dlg = DatasetExportDialog(self.run_panel.preset.currentText(), self)
        if dlg.exec() != DatasetExportDialog.DialogCode.Accepted:
            return
        root, out = dlg.root.path(), dlg.out.path()
        if root is None or out is None:
            self.show_error("Dataset export", "Choose a dataset folder and an output folder.")
            return
        cfg = self.run_panel.config() if dlg.current.isChecked() else dlg.preset.currentText()
        if self.model.session is None:
            self._show_workspace()
        self.export_dataset(root, out, cfg, dlg.marker_formats(), dlg.register.isChecked())
