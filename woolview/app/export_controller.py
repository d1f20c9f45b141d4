"""Exports of the session (skirting line, maps, masks, correspondences, markers)
and of a whole dataset, in background workers, and the dialogs that start them."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from PySide6.QtWidgets import QWidget

from ..core.config import RegistrationConfig, preset
from . import jobs
from .dialogs import DatasetExportDialog
from .model import SessionModel
from .panels import RunPanel
from .places import EXPORT_FOLDER_FILES, Places
from .prompts import Prompts
from .task_controller import TaskController
from .workers import Task

__all__ = ["EXPORT_KINDS", "ExportController"]

EXPORT_KINDS = ("geojson", "svg", "npz", "csv", "json", "masks", "markers", "all")
"""What :meth:`ExportController.export` writes; the last three into a folder."""

_FILE_EXPORTS = {"geojson": ("skirting_line.geojson", "GeoJSON (*.geojson *.json)"),
                 "svg": ("skirting_line.svg", "SVG (*.svg)"),
                 "npz": ("registration.npz", "NumPy archive (*.npz)"),
                 "csv": ("correspondences.csv", "CSV (*.csv)"),
                 "json": ("correspondences.json", "JSON (*.json)")}


def write_export(kind: str, path: Path, inp: jobs.ExportInputs,
                 progress: Any = None, cancel: Any = None) -> Any:
    """Write export ``kind`` of ``inp`` to ``path`` (runs in a worker)."""
    from ..io.formats import save_matches_csv, save_matches_json
    from ..outputs import save_masks, save_registration_npz

    h, w = inp.pair.shape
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
        return save_matches_json(path, inp.matches, pair=inp.pair.name, width=w, height=h,
                                 residual=inp.residual)
    if kind == "masks":
        return save_masks(path, inp.result)
    if kind == "markers":
        return jobs.export_markers(path, inp)
    if kind == "all":
        return jobs.export_everything(path, inp, progress, cancel)
    raise ValueError(f"unknown export {kind!r}; choose one of {', '.join(EXPORT_KINDS)}")


class ExportController:
    """Starts exports through ``tasks`` and reports them.

    Parameters
    ----------
    model : SessionModel
    tasks : TaskController
        Runs the exports in workers.
    run_panel : RunPanel
        The current run settings (a dataset export may use them) and its progress.
    prompts : Prompts
    places : Places
        Where the dialogs start and what must not be written.
    may_write : callable(path, confirm=..., replaces=...) -> bool
        Refuses the photos and the installation; confirms a replacement.
    show_workspace : callable()
        Shows the progress of a dataset export started from the start page.
    parent : QWidget
        Of the dataset export dialog.
    """

    def __init__(self, model: SessionModel, tasks: TaskController, run_panel: RunPanel,
                 prompts: Prompts, places: Places, may_write: Callable[..., bool],
                 show_workspace: Callable[[], None], parent: QWidget) -> None:
        self.model = model
        self.tasks = tasks
        self.run_panel = run_panel
        self.prompts = prompts
        self.places = places
        self.may_write = may_write
        self.show_workspace = show_workspace
        self.parent = parent

    def export_inputs(self) -> jobs.ExportInputs | None:
        """A snapshot of the session for an export (None, with a message, without a result)."""
        s = self.model.session
        if s is None or s.result is None:
            self.prompts.show_error("Nothing to export", "Run the registration first (Ctrl+R).")
            return None
        report = s.report()
        return jobs.ExportInputs(
            s.pair, s.result, s.matches.copy(),
            None if s.residual is None else s.residual.copy(),
            None if s.markers is None else s.markers.copy(), s.marker_images,
            None if report is None else dict(report["counts"]))

    def export(self, kind: str, path: Path) -> Task | None:
        """Export one thing (one of :data:`EXPORT_KINDS`) to ``path`` (a file, or a
        folder for ``masks``, ``markers`` and ``all``)."""
        if kind not in EXPORT_KINDS:
            raise ValueError(f"unknown export {kind!r}; choose one of {', '.join(EXPORT_KINDS)}")
        inp = self.export_inputs()
        if inp is None:
            return None
        if kind == "markers" and inp.markers is None:
            self.prompts.show_error("Nothing to export", "This pair has no markers.")
            return None
        path = Path(path)
        if not self.may_write(path, confirm=False):
            return None

        def done(_out: Any) -> None:
            self.places.remember(path)
            self.prompts.status(f"Exported to {path}", 8000)

        return self.tasks.start_task(
            "export", lambda p, c: write_export(kind, path, inp, p, c), done, label="Export")

    def export_dataset(self, root: Path, out_dir: Path, config: RegistrationConfig | str,
                       marker_formats: tuple[str, ...] = ("csv", "json", "labelme", "cvat"),
                       registrations: bool = True) -> Task | None:
        """Register every pair of the dataset at ``root`` and export into ``out_dir``."""
        cfg = preset(config) if isinstance(config, str) else config
        if not self.may_write(Path(out_dir), confirm=False):
            return None

        def done(summary: dict) -> None:
            n_ok, n_bad = len(summary["registered"]), len(summary["failed"])
            text = f"Dataset export: {n_ok} pairs registered, {n_bad} failed, into {out_dir}"
            self.prompts.status(text, 15000)
            self.run_panel.set_progress(1.0, text)
            if n_bad:
                lines = "\n".join(f"{f['pair']}: {f['error']}" for f in summary["failed"][:10])
                self.prompts.show_error("Some pairs failed",
                                        f"{n_bad} pairs could not be exported:\n{lines}")

        return self.tasks.start_task(
            "dataset", lambda p, c: jobs.export_dataset(Path(root), Path(out_dir), cfg,
                                                        tuple(marker_formats), registrations, p, c),
            done, label="Dataset export")

    # --- dialogs

    def export_file_dialog(self, kind: str) -> None:
        """Ask where to write export ``kind``: a new file in the project's folder or the
        last one written to; an existing file is replaced only if the user agrees."""
        if self.model.session is None:
            return
        default, filters = _FILE_EXPORTS[kind]
        path = self.prompts.choose_save_file("Export", filters,
                                             str(self.places.propose_file(default)))
        if path is not None and self.may_write(path):
            self.export(kind, path)

    def export_dir_dialog(self, kind: str) -> None:
        """Ask for the folder of a folder export; files it would replace are confirmed."""
        d = self.prompts.choose_dir("Export into folder", str(self.places.output_dir()))
        if d is None:
            return
        clashes = self.places.clashes(d, EXPORT_FOLDER_FILES[kind])
        if self.may_write(d, confirm=bool(clashes), replaces=clashes):
            self.export(kind, d)

    def export_dataset_dialog(self) -> None:
        dlg = DatasetExportDialog(self.run_panel.preset.currentText(), self.parent)
        if dlg.exec() != DatasetExportDialog.DialogCode.Accepted:
            return
        root, out = dlg.root.path(), dlg.out.path()
        if root is None or out is None:
            self.prompts.show_error("Dataset export",
                                    "Choose a dataset folder and an output folder.")
            return
        held = sorted(q.name for q in out.iterdir()) if out.is_dir() else []
        if not self.may_write(out, confirm=bool(held), replaces=held):
            return
        cfg = self.run_panel.config() if dlg.current.isChecked() else dlg.preset.currentText()
        if self.model.session is None:
            self.show_workspace()
        self.export_dataset(root, out, cfg, dlg.marker_formats(), dlg.register.isChecked())
