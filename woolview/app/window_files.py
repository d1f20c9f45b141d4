"""Opening pairs and projects, saving, autosave and recovery, and the dialogs."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from PySide6.QtCore import QSettings, Qt
from PySide6.QtWidgets import QFileDialog, QMessageBox

from .. import project as pj
from ..core.errors import WoolviewError
from ..project import Project
from . import state
from ..io import dataset_pair_for, find_pair_in_folder, load_pair
from .dialogs import ShortcutsDialog
from .session import Session

if TYPE_CHECKING:
    from .main_window import MainWindow

    _Base = MainWindow
else:
    _Base = object


def app_settings() -> QSettings:
    """UI preferences, kept beside the recent-projects list (``app.state.state_dir``)."""
    return QSettings(str(state.state_dir() / "app.ini"), QSettings.Format.IniFormat)


def sample_dir() -> Path:
    from ..demo import SAMPLE_DIR

    return SAMPLE_DIR


class FilesMixin(_Base):
    """Sessions in and out: pairs, projects, autosave, recovery; messages and questions.

    Dialog choices go through :meth:`ask` and the ``choose_*`` methods, which a
    test may replace; errors go through :meth:`show_error` (non-blocking).
    """

    def show_error(self, title: str, text: str, details: str = "") -> None:
        """An error message (non-blocking); also kept in :attr:`messages`."""
        self.messages.append((title, text))
        self.statusBar().showMessage(f"{title}: {text}", 10000)
        box = QMessageBox(QMessageBox.Icon.Warning, title, text, QMessageBox.StandardButton.Ok,
                          self)
        if details:
            box.setDetailedText(details)
        box.setAttribute(Qt.WidgetAttribute.WA_DeleteOnClose)
        box.open()

    def ask(self, title: str, text: str, buttons: tuple[str, ...] = ("Yes", "No")) -> str:
        """A blocking question; returns the chosen button's text (the last one on Esc)."""
        box = QMessageBox(QMessageBox.Icon.Question, title, text, QMessageBox.StandardButton.NoButton,
                          self)
        made = [box.addButton(b, QMessageBox.ButtonRole.AcceptRole if i == 0 else
                              QMessageBox.ButtonRole.RejectRole) for i, b in enumerate(buttons)]
        box.setEscapeButton(made[-1])
        box.exec()
        clicked = box.clickedButton()
        return buttons[made.index(clicked)] if clicked in made else buttons[-1]

    def choose_open_file(self, caption: str, filters: str, start: str = "") -> Path | None:
        path, _ = QFileDialog.getOpenFileName(self, caption, start, filters)
        return Path(path) if path else None

    def choose_save_file(self, caption: str, filters: str, start: str = "") -> Path | None:
        path, _ = QFileDialog.getSaveFileName(self, caption, start, filters)
        return Path(path) if path else None

    def choose_dir(self, caption: str, start: str = "") -> Path | None:
        path = QFileDialog.getExistingDirectory(self, caption, start)
        return Path(path) if path else None

    def show_shortcuts(self) -> ShortcutsDialog:
        dlg = ShortcutsDialog(self.all_actions, self)
        dlg.setAttribute(Qt.WidgetAttribute.WA_DeleteOnClose)
        dlg.open()
        return dlg

    def _last_dir(self) -> str:
        s = self.model.session
        if s is not None and s.pair.before_path is not None:
            return str(s.pair.before_path.parent)
        return str(app_settings().value("last_dir", str(Path.home())))

    def _guard_unsaved(self) -> bool:
        """True when the current session may be replaced."""
        if self.model.session is None or not self.model.dirty or not self.confirm:
            return True
        answer = self.ask("Unsaved changes",
                          f"Save the changes to {self.model.session.name} first?",
                          ("Save", "Discard", "Cancel"))
        if answer == "Save":
            return self.save_project()
        return answer == "Discard"

    def open_sample(self, run: bool = True) -> bool:
        d = sample_dir()
        return self.open_pair(d / "before.png", d / "after.png", run=run, name="sample")

    def open_folder(self, folder: Path, run: bool = False) -> bool:
        try:
            before, after = find_pair_in_folder(folder)
        except WoolviewError as exc:
            self.show_error("Cannot open the pair folder", str(exc))
            return False
        return self.open_pair(before, after, run=run)

    def open_input(self, paths: list[Path], run: bool = False) -> bool:
        """What ``woolview gui`` was given: a pair folder, two photos, or a project."""
        if len(paths) == 2:
            return self.open_pair(paths[0], paths[1], run=run)
        p = paths[0]
        if p.is_dir():
            return self.open_folder(p, run=run)
        if p.suffix == pj.SUFFIX or p.name.endswith(pj.AUTOSAVE_SUFFIX):
            return self.open_project(p)
        self.show_error("Cannot open", f"{p} is neither a pair folder nor a .woolview project; "
                        "pass a folder, a project, or the before and the after photo")
        return False

    def open_pair(self, before: Path, after: Path, *, run: bool = False,
                  name: str | None = None, project: Project | None = None,
                  project_path: Path | None = None) -> bool:
        if not self._guard_unsaved():
            return False
        try:
            pair = load_pair(before, after, name=name)
        except WoolviewError as exc:
            self.show_error("Cannot open the photos", str(exc))
            return False
        self._end_session()
        if project is None:
            dp = dataset_pair_for(before, after)
            images = ({"before_markers": dp.before_markers, "after_markers": dp.after_markers}
                      if dp.before_markers and dp.after_markers else None)
            session = Session(pair, self.run_panel.config(), marker_images=images)
        else:
            images = project.marker_images
            if images and any(not Path(p).is_file() for p in images.values()):
                images = None
            session = Session(pair, project.config, project.matches, project.markers, images,
                              project_path=project_path, summary=project.summary)
            self.run_panel.set_config(project.config)
        self.model.set_session(session)
        self._show_workspace()
        app_settings().setValue("last_dir", str(Path(before).parent))
        if session.markers is None and session.marker_images:
            self.start_markers()
        if project is not None and len(session.matches.handle_index()) >= 3:
            self.start_refit()
        elif run:
            self.start_run()
        else:
            self.statusBar().showMessage("Choose a preset and press Run (Ctrl+R)", 8000)
        return True

    def open_project(self, path: Path) -> bool:
        if not self._guard_unsaved():
            return False
        path = Path(path)
        try:
            auto = state.newer_autosave(path) if path.suffix == pj.SUFFIX else None
            if auto is not None and self.ask(
                    "Recover unsaved changes?",
                    f"An autosave of {path.name} newer than the project was found "
                    f"({time.strftime('%Y-%m-%d %H:%M', time.localtime(auto.stat().st_mtime))}). "
                    "woolview may have closed without saving. Recover it?",
                    ("Recover", "Open the saved project")) == "Recover":
                project = state.load_autosave(auto)
                recovered = True
            else:
                if auto is not None:  # the user chose the saved project over the autosave
                    state.remove_autosave(auto)
                project = pj.load_project(path, check_images=False)
                recovered = False
        except WoolviewError as exc:
            self.show_error("Cannot open the project", str(exc))
            return False
        if not self._locate_missing(project, path):
            return False
        ok = self.open_pair(project.before, project.after, name=project.name, project=project,
                            project_path=path if path.suffix == pj.SUFFIX else None)
        if ok:
            state.add_recent(path)
            if recovered:
                self.model.mark_dirty()
                self.statusBar().showMessage("Recovered unsaved changes from the autosave", 8000)
        return ok

    def recover_session(self, autosave: Path) -> bool:
        """Open the autosave of a session that was never saved."""
        try:
            project = state.load_autosave(autosave)
        except WoolviewError as exc:
            self.show_error("Cannot recover the session", str(exc))
            return False
        if not self._locate_missing(project, autosave):
            return False
        ok = self.open_pair(project.before, project.after, name=project.name, project=project,
                            project_path=project.autosave_of)
        if ok and self.model.session is not None:
            # keep writing the same recovery file until the session is saved or closed
            stem = autosave.name.split(pj.SUFFIX)[0]
            if self.model.session.project_path is None and "-" in stem:
                self.model.session.session_id = stem.rsplit("-", 1)[1]
            self._autosave_file = autosave
            self.model.mark_dirty()
        return ok

    def _locate_missing(self, project: Project, path: Path) -> bool:
        for role, missing in project.missing_images():
            if role not in ("before", "after"):
                continue
            answer = self.ask("Image not found",
                              f"The {role} image of {path.name} was not found:\n{missing}\n\n"
                              "Locate it?", ("Locate…", "Cancel"))
            new = None
            if answer.startswith("Locate"):
                new = self.choose_open_file(f"Locate the {role} image",
                                            "Images (*.png *.jpg *.jpeg *.tif *.tiff)",
                                            str(Path(missing).parent))
            if new is None:
                self.show_error("Cannot open the project",
                                f"the {role} image of {path.name} was not found: {missing}")
                return False
            setattr(project, role, new)
        return True

    def close_session(self) -> bool:
        if not self._guard_unsaved():
            return False
        self._end_session()
        self.model.set_session(None)
        self._show_start()
        self.setWindowTitle("woolview")
        return True

    def _end_session(self) -> None:
        self.cancel_run()
        if self._autosave_file is not None:
            state.remove_autosave(self._autosave_file)
            self._autosave_file = None

    def ui_state(self) -> dict[str, Any]:
        return {
            "layers": {k: b.isChecked() for k, b in self.layer_panel.boxes.items()},
            "overlay_mode": self.overlay_view.mode,
            "blend": self.overlay_view.blend,
        }

    def apply_ui_state(self, ui: dict[str, Any]) -> None:
        for k, on in (ui.get("layers") or {}).items():
            if k in self.layer_panel.boxes:
                self.layer_panel.boxes[k].setChecked(bool(on))
        if ui.get("overlay_mode") in ("blend", "checker", "flicker"):
            self.set_overlay_mode(ui["overlay_mode"])
        if isinstance(ui.get("blend"), (int, float)):
            self.overlay_panel.slider.setValue(int(round(100 * float(ui["blend"]))))

    def save_project(self, path: Path | None = None, ask_path: bool = False) -> bool:
        s = self.model.session
        if s is None:
            return False
        if path is None and (ask_path or s.project_path is None):
            start = str(s.project_path or Path(self._last_dir()) / f"{s.pair.name}{pj.SUFFIX}")
            path = self.choose_save_file("Save project", "woolview projects (*.woolview)", start)
            if path is None:
                return False
        path = Path(path or s.project_path)  # type: ignore[arg-type]
        try:
            written = pj.save_project(path, s.to_project(self.ui_state()))
        except (WoolviewError, OSError, ValueError) as exc:
            self.show_error("Cannot save the project", str(exc))
            return False
        if self._autosave_file is not None:
            state.remove_autosave(self._autosave_file)
            self._autosave_file = None
        s.project_path = written
        state.remove_autosave(state.autosave_path(written))
        state.add_recent(written)
        self.model.mark_saved()
        self._update_title()
        self.statusBar().showMessage(f"Saved {written}", 6000)
        return True

    def autosave_now(self) -> Path | None:
        """Write the autosave copy if there are unsaved changes."""
        s = self.model.session
        if s is None or not self.model.dirty or s.pair.before_path is None:
            return None
        try:
            target = state.write_autosave(s.to_project(self.ui_state()), s.project_path,
                                       name=s.pair.name, session=s.session_id)
        except (OSError, WoolviewError, ValueError) as exc:
            self.statusBar().showMessage(f"Autosave failed: {exc}", 8000)
            return None
        self._autosave_file = target
        return target

    def _open_folder_dialog(self) -> None:
        d = self.choose_dir("Open a pair folder", self._last_dir())
        if d is not None:
            self.open_folder(d)

    def _open_photos_dialog(self) -> None:
        filters = "Images (*.png *.jpg *.jpeg *.tif *.tiff)"
        b = self.choose_open_file("The BEFORE photo", filters, self._last_dir())
        if b is None:
            return
        a = self.choose_open_file("The AFTER photo", filters, str(b.parent))
        if a is not None:
            self.open_pair(b, a)

    def _open_project_dialog(self) -> None:
        p = self.choose_open_file("Open a project", "woolview projects (*.woolview);;"
                                  "Autosaves (*.autosave)", self._last_dir())
        if p is not None:
            self.open_project(p)

    def _fill_recent_menu(self) -> None:
        self.recent_menu.clear()
        for p in state.recent_projects():
            a = self.recent_menu.addAction(str(p))
            a.triggered.connect(lambda checked=False, p=p: self.open_project(p))
        if not self.recent_menu.actions():
            self.recent_menu.addAction("(none)").setEnabled(False)
