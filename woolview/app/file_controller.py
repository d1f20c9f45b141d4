"""Sessions in and out: opening pairs and projects, saving, autosave and recovery."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from PySide6.QtCore import QObject, QSettings, QTimer, Signal

from .. import project as pj
from ..core.errors import ImageMismatchError, WoolviewError
from ..io import dataset_pair_for, discover_dataset, find_pair_in_folder
from ..project import Project
from . import state
from .crash_guard import describe_unexpected
from .model import SessionModel
from .pair_list import PairList
from .pair_loading import load_app_pair, photo_sizes, size_factor
from .panels import RunPanel
from .places import Places
from .project_fields import clean_disagreement, clean_summary, clean_ui
from .prompts import Prompts
from .session import Session
from .task_controller import TaskController

__all__ = ["FileController", "app_settings", "sample_dir"]

IMAGE_FILTERS = "Images (*.png *.jpg *.jpeg *.tif *.tiff)"


def app_settings() -> QSettings:
    """UI preferences, kept beside the recent-projects list (``app.state.state_dir``)."""
    return QSettings(str(state.state_dir() / "app.ini"), QSettings.Format.IniFormat)


def sample_dir() -> Path:
    """The bundled sample pair's folder."""
    from ..demo import SAMPLE_DIR

    return SAMPLE_DIR


class FileController(QObject):
    """Opens, saves, autosaves and recovers the session of ``model``.

    Parameters
    ----------
    model : SessionModel
    tasks : TaskController
        Runs the registration, the re-fit of a reopened project and marker detection.
    run_panel : RunPanel
        The settings of a new session; shows a project's settings.
    prompts : Prompts
        Questions (unsaved changes, recovery, missing images) and errors.
    show_workspace, show_start : callable()
        Switch between the views and the start page.
    ui_state : callable() -> dict
        What the display looks like (saved in the project's ``ui``).
    apply_ui_state : callable(dict) -> list of str
        Restores it when a project opens; returns what was damaged in it.
    confirm : bool
        Ask before unsaved changes are dropped.
    autosave_seconds : float
        How often unsaved changes are written to the autosave copy.
    """

    saved = Signal(object)
    """The session was saved to this path (its name may have changed)."""

    def __init__(self, model: SessionModel, tasks: TaskController, run_panel: RunPanel,
                 prompts: Prompts, *, show_workspace: Callable[[], None],
                 show_start: Callable[[], None], ui_state: Callable[[], dict[str, Any]],
                 apply_ui_state: Callable[[Any], list[str]], confirm: bool = True,
                 autosave_seconds: float = 30.0, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.model = model
        self.tasks = tasks
        self.run_panel = run_panel
        self.prompts = prompts
        self.show_workspace = show_workspace
        self.show_start = show_start
        self.ui_state = ui_state
        self.apply_ui_state = apply_ui_state
        self.confirm = confirm
        self.autosave_file: Path | None = None
        """The autosave copy this session writes, once written."""
        self.autosave_seconds = float(autosave_seconds)
        self.autosave_timer = QTimer(self)
        self.autosave_timer.setInterval(max(1, int(self.autosave_seconds * 1000)))
        self.autosave_timer.timeout.connect(self.autosave_now)
        self.autosave_timer.start()
        self.pair_list = PairList(self)
        """The pairs of the last folder of several pairs opened (the Pairs panel)."""
        self.places = Places(lambda: model.session,
                             lambda: app_settings().value("output_dir", None),
                             lambda folder: app_settings().setValue("output_dir", folder))
        """Where saves and exports go, and what they must not overwrite."""

    def last_dir(self) -> str:
        """Where the open dialogs start: the pair's folder, else the last one opened from."""
        s = self.model.session
        if s is not None and s.pair.before_path is not None:
            return str(s.pair.before_path.parent)
        return str(app_settings().value("last_dir", str(Path.home())))

    def guard_unsaved(self) -> bool:
        """True when the current session may be replaced (saved or discarded if need be)."""
        s = self.model.session
        if s is None or not self.model.dirty or not self.confirm:
            return True
        answer = self.prompts.ask("Unsaved changes", f"Save the changes to {s.name} first?",
                                  ("Save", "Discard", "Cancel"))
        if answer == "Save":
            return self.save_project()
        return answer == "Discard"

    # --- opening

    def open_sample(self, run: bool = True) -> bool:
        d = sample_dir()
        return self.open_pair(d / "before.png", d / "after.png", run=run, name="sample")

    def open_folder(self, folder: Path, run: bool = False) -> bool:
        """Open the pair of ``folder``; a folder of several pairs (a fleece's steps, a
        whole dataset) fills the pair list and asks which one to open."""
        folder = Path(folder)
        try:
            before, after = find_pair_in_folder(folder)
        except WoolviewError as exc:
            try:
                pairs = discover_dataset(folder)
            except WoolviewError:
                self.prompts.show_error("Cannot open the pair folder", str(exc))
                return False
            self.pair_list.set_pairs(pairs, folder)
            if len(pairs) == 1:
                return self.open_pair_at(0, run=run)
            i = self.prompts.choose_item(
                "Choose a pair", f"{folder.name} holds {len(pairs)} pairs. Which one first? "
                "(The Pairs panel lists them; Alt+Right / Alt+Left go to the next / previous.)",
                self.pair_list.names())
            return False if i is None else self.open_pair_at(i, run=run)
        return self.open_pair(before, after, run=run)

    def open_pair_at(self, i: int, run: bool = False) -> bool:
        """Open pair ``i`` of the pair list."""
        if not 0 <= i < len(self.pair_list.pairs):
            return False
        dp = self.pair_list.pairs[i]
        assert dp.before is not None and dp.after is not None
        return self.open_pair(dp.before, dp.after, run=run, name=dp.name)

    def step_pair(self, delta: int) -> bool:
        """Open the next (``delta`` 1) or previous (-1) pair of the list."""
        i = self.pair_list.step(delta)
        if i is None:
            self.prompts.status("No next pair" if delta > 0 else "No previous pair", 4000)
            return False
        return self.open_pair_at(i)

    def open_input(self, paths: list[Path], run: bool = False) -> bool:
        """What ``woolview gui`` was given: a pair folder, two photos, or a project."""
        if len(paths) == 2:
            return self.open_pair(paths[0], paths[1], run=run)
        p = paths[0]
        if p.is_dir():
            return self.open_folder(p, run=run)
        if p.suffix == pj.SUFFIX or p.name.endswith(pj.AUTOSAVE_SUFFIX):
            return self.open_project(p)
        self.prompts.show_error(
            "Cannot open", f"{p} is neither a pair folder nor a .woolview project; "
            "pass a folder, a project, or the before and the after photo")
        return False

    def open_pair(self, before: Path, after: Path, *, run: bool = False,
                  name: str | None = None, project: Project | None = None,
                  project_path: Path | None = None) -> bool:
        """Start a session of two photos, or of a ``project`` (which is then re-fitted
        to its saved correspondences)."""
        if not self.guard_unsaved():
            return False
        resize = clean_ui(project.ui)[0].get("resize") if project is not None else None
        try:
            loaded = self._load(Path(before), Path(after), name, resize)
        except WoolviewError as exc:
            self.prompts.show_error("Cannot open the photos", str(exc))
            return False
        if loaded is None:
            return False
        pair, resize, factor = loaded
        self.end_session()
        self.run_panel.set_progress(0.0, "Ready")
        if project is None:
            dp = dataset_pair_for(before, after)
            images = ({"before_markers": dp.before_markers, "after_markers": dp.after_markers}
                      if dp.before_markers and dp.after_markers else None)
            session = Session(pair, self.run_panel.config(), marker_images=images)
        else:
            images = project.marker_images
            if images and any(not Path(p).is_file() for p in images.values()):
                images = None
            summary, damaged = clean_summary(project.summary)
            flow, unfit = clean_disagreement(project.flow_disagreement, pair.shape)
            session = Session(pair, project.config, project.matches, project.markers, images,
                              project_path=project_path, summary=summary,
                              saved_disagreement=flow)
            damaged += unfit
            self.run_panel.set_config(project.config)
        session.resized, session.resize_factor = resize, factor
        self.model.set_session(session)
        self.pair_list.follow(pair.before_path, pair.after_path)
        if project is not None:
            damaged += self.apply_ui_state(project.ui)
            if damaged:
                self.prompts.show_error(
                    "Parts of the project were ignored",
                    f"{(project_path or Path(before)).name}: " + "; ".join(damaged)
                    + ". The rest of the project is open.")
        self.show_workspace()
        app_settings().setValue("last_dir", str(Path(before).parent))
        if session.markers is None and session.marker_images:
            self.tasks.start_markers()
        if project is not None and len(session.matches.handle_index()) >= 3:
            self.tasks.start_refit()
        elif run:
            self.tasks.start_run()
        else:
            self.prompts.status("Choose a preset and press Run (Ctrl+R)", 8000)
        return True

    def _load(self, before: Path, after: Path, name: str | None, resize: str | None
              ) -> tuple[Any, str | None, float] | None:
        """The pair; where one photo is exactly half the other, the user may have it
        resized (None: they would not). Raises WoolviewError."""
        try:
            pair, factor = load_app_pair(before, after, name, resize)
            return pair, resize, factor
        except ImageMismatchError:
            if resize is not None:
                raise
            (bw, bh), (aw, ah) = photo_sizes(before, after)
            f = size_factor((bw, bh), (aw, ah))
            if f is None:
                raise
        answer = self.prompts.ask(
            "Photos of different sizes",
            f"The after photo ({aw}×{ah}) is exactly {'half' if f < 1 else 'twice'} the size "
            f"of the before photo ({bw}×{bh}). Resize one of them to the other's size to "
            "register them? (The files are not changed; results are in the before photo's "
            "pixels when the after photo is resized.)",
            ("Resize the after photo", "Resize the before photo", "Cancel"))
        if answer == "Cancel":
            self.prompts.status("Not opened: the photos differ in size", 6000)
            return None
        resize = "after" if "after" in answer else "before"
        pair, factor = load_app_pair(before, after, name, resize)
        self.prompts.status(f"Resized the {resize} photo to {pair.shape[1]}×{pair.shape[0]} "
                            "(the file is unchanged)", 8000)
        return pair, resize, factor

    def open_project(self, path: Path) -> bool:
        """Open a project file, offering a newer autosave of it; whatever is wrong
        with the file is a message, never an exception."""
        return self._guarded("Cannot open the project", self._open_project, Path(path))

    def _guarded(self, title: str, fn: Callable[..., bool], *args: Any) -> bool:
        try:
            return fn(*args)
        except WoolviewError as exc:
            self.prompts.show_error(title, str(exc))
        except Exception as exc:  # noqa: BLE001 (a damaged file must not crash the app)
            self.prompts.show_error(title, *describe_unexpected(exc))
        return False

    def _open_project(self, path: Path) -> bool:
        if not self.guard_unsaved():
            return False
        try:
            auto = state.newer_autosave(path) if path.suffix == pj.SUFFIX else None
            if auto is not None and self.prompts.ask(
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
            self.prompts.show_error("Cannot open the project", str(exc))
            return False
        if not self._locate_missing(project, path):
            return False
        ok = self.open_pair(project.before, project.after, name=project.name, project=project,
                            project_path=path if path.suffix == pj.SUFFIX else None)
        if ok:
            state.add_recent(path)
            if recovered:
                self.model.mark_dirty()
                self.prompts.status("Recovered unsaved changes from the autosave", 8000)
        return ok

    def recover_session(self, autosave: Path) -> bool:
        """Open the autosave of a session that was never saved."""
        return self._guarded("Cannot recover the session", self._recover_session, Path(autosave))

    def _recover_session(self, autosave: Path) -> bool:
        try:
            project = state.load_autosave(autosave)
        except WoolviewError as exc:
            self.prompts.show_error("Cannot recover the session", str(exc))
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
            self.autosave_file = autosave
            self.model.mark_dirty()
        return ok

    def _locate_missing(self, project: Project, path: Path) -> bool:
        for role, missing in project.missing_images():
            if role not in ("before", "after"):
                continue
            answer = self.prompts.ask(
                "Image not found", f"The {role} image of {path.name} was not found:\n{missing}"
                "\n\nLocate it?", ("Locate…", "Cancel"))
            new = None
            if answer.startswith("Locate"):
                new = self.prompts.choose_open_file(f"Locate the {role} image", IMAGE_FILTERS,
                                                    str(Path(missing).parent))
            if new is None:
                self.prompts.show_error("Cannot open the project",
                                        f"the {role} image of {path.name} was not found: {missing}")
                return False
            setattr(project, role, new)
        return True

    # --- closing

    def close_session(self) -> bool:
        if not self.guard_unsaved():
            return False
        self.end_session()
        self.model.set_session(None)
        self.run_panel.set_progress(0.0, "Ready")
        self.show_start()
        return True

    def end_session(self) -> None:
        """Stop the session's runs and drop its autosave copy."""
        self.tasks.cancel_run()
        if self.autosave_file is not None:
            state.remove_autosave(self.autosave_file)
            self.autosave_file = None

    # --- saving

    def save_project(self, path: Path | None = None, ask_path: bool = False) -> bool:
        """Save the session (asking where when it has no project file yet, or ``ask_path``).

        The dialog starts in the project's folder or the last one written to,
        never the photos' folder; a chosen file that exists is replaced only
        when the user says so, and the pair's photos and woolview's own
        installation are never written.
        """
        s = self.model.session
        if s is None:
            return False
        chosen = path is None and (ask_path or s.project_path is None)
        if chosen:
            start = s.project_path or self.places.propose_project()
            path = self.prompts.choose_save_file("Save project", "woolview projects (*.woolview)",
                                                 str(start))
            if path is None:
                return False
        target = Path(path) if path is not None else s.project_path
        assert target is not None
        if target.suffix != pj.SUFFIX and not target.name.endswith(pj.AUTOSAVE_SUFFIX):
            target = target.with_name(target.name + pj.SUFFIX)
        if not self.may_write(target, confirm=chosen and target != s.project_path):
            return False
        try:
            written = pj.save_project(target, s.to_project(self.ui_state()))
        except (WoolviewError, OSError, ValueError) as exc:
            self.prompts.show_error("Cannot save the project", str(exc))
            return False
        if self.autosave_file is not None:
            state.remove_autosave(self.autosave_file)
            self.autosave_file = None
        s.project_path = written
        state.remove_autosave(state.autosave_path(written))
        state.add_recent(written)
        self.places.remember(written)
        self.model.mark_saved()
        self.saved.emit(written)
        self.prompts.status(f"Saved {written}", 6000)
        return True

    def may_write(self, path: Path, *, confirm: bool = True,
                  replaces: list[str] | None = None) -> bool:
        """Whether to write ``path``: never the photos or the installation; an existing
        file (or, for a folder, the files ``replaces`` names) only if the user agrees."""
        reason = self.places.refusal(path)
        if reason is not None:
            self.prompts.show_error("Cannot write there", reason)
            return False
        if not confirm:
            return True
        if replaces:
            listed = ", ".join(replaces[:5]) + (f" and {len(replaces) - 5} more"
                                                if len(replaces) > 5 else "")
            text = f"{path} already holds {listed}. Replace them?"
        elif path.is_file():
            text = f"{path.name} already exists in {path.parent}. Replace it?"
        else:
            return True
        return self.prompts.ask("Replace existing files?", text, ("Replace", "Cancel")) == "Replace"

    def autosave_now(self) -> Path | None:
        """Write the autosave copy if there are unsaved changes."""
        s = self.model.session
        if s is None or not self.model.dirty or s.pair.before_path is None:
            return None
        try:
            target = state.write_autosave(s.to_project(self.ui_state()), s.project_path,
                                          name=s.pair.name, session=s.session_id)
        except (OSError, WoolviewError, ValueError) as exc:
            self.prompts.status(f"Autosave failed: {exc}", 8000)
            return None
        self.autosave_file = target
        return target

    # --- dialogs

    def open_folder_dialog(self) -> None:
        d = self.prompts.choose_dir("Open a pair folder", self.last_dir())
        if d is not None:
            self.open_folder(d)

    def open_photos_dialog(self) -> None:
        b = self.prompts.choose_open_file("The BEFORE photo", IMAGE_FILTERS, self.last_dir())
        if b is None:
            return
        a = self.prompts.choose_open_file("The AFTER photo", IMAGE_FILTERS, str(b.parent))
        if a is not None:
            self.open_pair(b, a)

    def open_project_dialog(self) -> None:
        p = self.prompts.choose_open_file("Open a project", "woolview projects (*.woolview);;"
                                          "Autosaves (*.autosave)", self.last_dir())
        if p is not None:
            self.open_project(p)
