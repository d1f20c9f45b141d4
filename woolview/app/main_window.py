"""The main window: the linked views, side panels and status bar, composed of
parts that know only what they are given.

* :class:`~.linked_views.LinkedViews`: the 2 x 2 grid of views and their layers;
* :class:`~.presenter.SessionPresenter`: model -> views;
* :class:`~.task_controller.TaskController`: runs, re-fits, marker detection;
* :class:`~.file_controller.FileController`: pairs, projects, autosave, recovery;
* :class:`~.export_controller.ExportController`: exports of a pair or a dataset;
* :class:`~.simulate_controller.SimulateController`: the fracture simulation
  (grippers on the before photo, runs, frames, 3D mesh, exports);
* :class:`~.confidence_controller.ConfidenceController`: the Confidence layer (the
  registration's confidence map, worked out in a worker while the layer is on);
* :class:`~.actions.WindowActions`: menus, toolbar and shortcuts.

None of them imports this module; they talk to the user through
:class:`~.prompts.Prompts`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtGui import QAction, QCloseEvent, QCursor
from PySide6.QtWidgets import (
    QApplication,
    QDockWidget,
    QFrame,
    QLabel,
    QMainWindow,
    QMenu,
    QScrollArea,
    QStackedWidget,
    QWidget,
)

from ..core.config import RegistrationConfig
from ..project import Project
from .actions import WindowActions
from .confidence_controller import ConfidenceController
from .dialogs import ShortcutsDialog
from .export_controller import ExportController
from .file_controller import FileController, sample_dir
from .jobs import ExportInputs
from .layers import MatchLayers
from .linked_views import LinkedViews
from .model import SessionModel
from .pair_browser import PairBrowser
from .panels import LayerPanel, OverlayPanel, RunPanel
from .presenter import SessionPresenter
from .prompts import DialogPrompts
from .simulate_controller import SimulateController
from .simulate_panel import SimulatePanel
from .start_page import StartPage
from .status_line import StatusLine
from .task_controller import TaskController
from .tools import EditTools
from .views.error_view import ErrorView
from .views.overlay_view import OverlayView
from .views.photo_view import PhotoView
from .views.simulation_view import SimulationView
from .views.tables import MarkerTableView, MatchTableView, TablePane
from .workers import Task

__all__ = ["AUTOSAVE_SECONDS", "MainWindow", "sample_dir"]

AUTOSAVE_SECONDS = 30.0
DEFAULT_SIZE = (1600, 980)
DOCK_WIDTH = 300
"""Width of the right-hand panels: the views get the rest (a 1366 px laptop too)."""


class MainWindow(QMainWindow):
    """The woolview desktop app.

    The public methods (``open_pair``, ``start_run``, ``save_project``, the
    exports…) are what the menus call; tests and scripts call them too. Dialog
    choices and errors go through :attr:`prompts`, whose methods a test may replace.
    """

    displayUpdated = Signal(object)
    """The overlay and skirting line on screen now show this :class:`SolveOutput`."""
    runFinished = Signal(str)
    """A run or re-fit ended: ``"finished"``, ``"failed"`` or ``"cancelled"``."""
    taskFinished = Signal(str, str)
    """A background task ended: its name and its outcome."""

    def __init__(self, *, confirm: bool = True, autosave_seconds: float | None = None) -> None:
        super().__init__()
        self.setWindowTitle("woolview")
        self.resize(*DEFAULT_SIZE)
        self.model = SessionModel(self)
        self.status = StatusLine(self.statusBar())
        self.prompts = DialogPrompts(self, self.statusBar())

        self.layer_panel = LayerPanel()
        self.overlay_panel = OverlayPanel()
        self.run_panel = RunPanel()
        self.simulate_panel = SimulatePanel()
        self.simulation_view = SimulationView()
        self.match_table = MatchTableView(self.model)
        self.marker_table = MarkerTableView(self.model)
        self.match_pane = TablePane(self.match_table, "Click a row to select the "
                                    "correspondence and centre the photos on it")
        self.marker_pane = TablePane(self.marker_table, "Click a row to select the marker "
                                     "and centre its photo on it")
        self.tools = EditTools(self.model, self.layer_panel.is_visible,
                               lambda: self.layer_panel.is_visible("markers"))
        self.views = LinkedViews(self.model, self.tools, self.layer_panel, self.overlay_panel,
                                 self.prompts.status)
        self.pair_browser: PairBrowser | None = None
        self.start_page = StartPage()
        self.stack = QStackedWidget()
        self.stack.addWidget(self.start_page)
        self.stack.addWidget(self.views.grid)
        self.setCentralWidget(self.stack)
        self.docks = self._build_docks()
        self.simulation_dock = self._simulation_dock()

        self.presenter = SessionPresenter(
            self.model, self.views, self.layer_panel, self.match_pane.count,
            self.marker_pane.count, self.marker_table, self.tools, self.status, self.prompts, self)
        self.tasks = TaskController(self.model, self.run_panel, self.status, self.prompts, self)
        self.confidence = ConfidenceController(self.model, self.views, self.layer_panel,
                                               self.tasks.runner, self.prompts.status, self)
        self.files = FileController(
            self.model, self.tasks, self.run_panel, self.prompts,
            show_workspace=self._show_workspace, show_start=self._show_start,
            ui_state=lambda: self.ui_state(), apply_ui_state=lambda ui: self.apply_ui_state(ui),
            confirm=confirm, autosave_seconds=float(
                autosave_seconds if autosave_seconds is not None
                else os.environ.get("WOOLVIEW_AUTOSAVE_SECONDS", AUTOSAVE_SECONDS)),
            parent=self)
        self.pair_browser = PairBrowser(self.files.pair_list)
        self.docks["pairs"] = self._dock("pairs", "Pairs", self.pair_browser)
        self.tabifyDockWidget(self.docks["matches"], self.docks["pairs"])
        self.docks["matches"].raise_()
        self.exports = ExportController(self.model, self.tasks, self.run_panel, self.prompts,
                                        self.files.places, self.files.may_write,
                                        self._show_workspace, self)
        self.simulation = SimulateController(
            self.model, self.tools, self.tasks, self.simulate_panel, self.simulation_view,
            self.views.before, self.prompts, self.files.places, self.files.may_write,
            self._show_simulation, self)
        self.window_actions = WindowActions(self, self.model, self.tools, self.views, self.files,
                                            self.tasks, self.exports,
                                            [*self.docks.values(), self.simulation_dock],
                                            self.simulation)
        self.simulate_panel.place_button.setDefaultAction(self.act["mode_grippers"])
        self.docks["simulate"].visibilityChanged.connect(self.simulation.set_panel_visible)
        self._connect()
        app = QApplication.instance()
        if app is not None:
            app.aboutToQuit.connect(self.model.shutdown)
        self._show_start()

    def _dock(self, key: str, title: str, widget: QWidget) -> QDockWidget:
        dock = QDockWidget(title, self)
        dock.setObjectName(f"dock_{key}")
        dock.setWidget(widget)
        dock.setFeatures(QDockWidget.DockWidgetFeature.DockWidgetMovable
                         | QDockWidget.DockWidgetFeature.DockWidgetFloatable
                         | QDockWidget.DockWidgetFeature.DockWidgetClosable)
        self.addDockWidget(Qt.DockWidgetArea.RightDockWidgetArea, dock)
        return dock

    def _build_docks(self) -> dict[str, QDockWidget]:
        docks = {key: self._dock(key, title, widget) for key, title, widget in (
            ("run", "Run", self.run_panel), ("layers", "Layers", self.layer_panel),
            ("matches", "Correspondences", self.match_pane),
            ("markers", "Markers", self.marker_pane))}
        self.tabifyDockWidget(docks["matches"], docks["markers"])
        scroll = QScrollArea()  # a short screen scrolls the panel rather than grow the window
        scroll.setWidget(self.simulate_panel)
        scroll.setWidgetResizable(True)
        scroll.setFrameShape(QFrame.Shape.NoFrame)
        scroll.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        docks["simulate"] = self._dock("simulate", "Simulate", scroll)
        self.tabifyDockWidget(docks["markers"], docks["simulate"])
        docks["matches"].raise_()
        self.resizeDocks([docks["run"]], [DOCK_WIDTH], Qt.Orientation.Horizontal)
        self.resizeDocks([docks["run"], docks["layers"], docks["matches"]], [150, 262, 600],
                         Qt.Orientation.Vertical)
        return docks

    def _simulation_dock(self) -> QDockWidget:
        """The simulation's frames and 3D mesh, under the views (hidden until a run)."""
        self.setCorner(Qt.Corner.BottomRightCorner, Qt.DockWidgetArea.RightDockWidgetArea)
        dock = QDockWidget("Simulation", self)
        dock.setObjectName("dock_simulation")
        dock.setWidget(self.simulation_view)
        dock.setFeatures(QDockWidget.DockWidgetFeature.DockWidgetMovable
                         | QDockWidget.DockWidgetFeature.DockWidgetFloatable
                         | QDockWidget.DockWidgetFeature.DockWidgetClosable)
        self.addDockWidget(Qt.DockWidgetArea.BottomDockWidgetArea, dock)
        dock.hide()
        return dock

    def _show_simulation(self, on: bool) -> None:
        d = self.simulation_dock
        if not on:
            d.hide()
        elif not d.isVisible() and self.stack.currentWidget() is self.views.grid:
            d.show()
            self.resizeDocks([d], [max(220, round(0.42 * self.height()))],
                             Qt.Orientation.Vertical)
            QTimer.singleShot(0, self.simulation_view.even_split)

    def _connect(self) -> None:
        m, acts = self.model, self.window_actions
        for sig in (m.sessionChanged, m.markersChanged, m.resultChanged):
            sig.connect(acts.update)
        self.tasks.runningChanged.connect(lambda _running: acts.update())
        self.tasks.runFinished.connect(self.runFinished)
        self.tasks.taskFinished.connect(self.taskFinished)
        self.presenter.displayUpdated.connect(self.displayUpdated)
        self.files.saved.connect(lambda _path: self.presenter.update_title())
        self.tools.contextRequested.connect(lambda: self.context_menu.popup(QCursor.pos()))
        self.run_panel.runRequested.connect(lambda: self.start_run())
        self.run_panel.cancelRequested.connect(self.cancel_run)
        self.match_table.rowActivated.connect(self.views.match_row_activated)
        self.marker_table.markerActivated.connect(self.views.marker_row_activated)
        sp, files = self.start_page, self.files
        sp.openSample.connect(lambda: files.open_sample(run=True))
        sp.openFolder.connect(files.open_folder_dialog)
        sp.openPhotos.connect(files.open_photos_dialog)
        sp.openProject.connect(files.open_project_dialog)
        sp.openRecent.connect(lambda p: files.open_project(Path(p)))
        sp.recover.connect(lambda p: files.recover_session(Path(p)))
        sp.exportDataset.connect(self.exports.export_dataset_dialog)
        assert self.pair_browser is not None
        self.pair_browser.openRequested.connect(self.files.open_pair_at)
        self.pair_browser.stepRequested.connect(self.files.step_pair)
        self.files.pair_list.changed.connect(self._pairs_changed)

    def fit_to_screen(self) -> None:
        """The default size (1600 x 980), or the screen's free area where that is smaller
        (a 1366 x 768 laptop): the window never opens larger than the screen."""
        screen = self.screen() or QApplication.primaryScreen()
        if screen is None:
            return
        avail = screen.availableGeometry()
        w, h = min(DEFAULT_SIZE[0], avail.width()), min(DEFAULT_SIZE[1], avail.height())
        self.resize(w, h)
        self.move(avail.x() + (avail.width() - w) // 2, avail.y() + (avail.height() - h) // 2)
        if (w, h) != DEFAULT_SIZE:
            self.setWindowState(self.windowState() | Qt.WindowState.WindowMaximized)

    # ------------------------------------------------------------------ pages

    def _show_start(self) -> None:
        self.start_page.refresh()
        self.stack.setCurrentWidget(self.start_page)
        for d in self.docks.values():
            d.hide()
        self.simulation_dock.hide()
        self.window_actions.update()

    def _pairs_changed(self) -> None:
        self.window_actions.update()
        if self.stack.currentWidget() is self.views.grid:
            self.docks["pairs"].setVisible(bool(self.files.pair_list.pairs))

    def _show_workspace(self) -> None:
        self.stack.setCurrentWidget(self.views.grid)
        for key, d in self.docks.items():
            d.setVisible(key != "pairs" or bool(self.files.pair_list.pairs))
        self.docks["matches"].raise_()
        QTimer.singleShot(0, self.views.even_grid)

    # ------------------------------------------------------------------ parts, by their old names

    @property
    def workspace(self) -> QWidget:
        return self.views.grid

    @property
    def before_view(self) -> PhotoView:
        return self.views.before

    @property
    def after_view(self) -> PhotoView:
        return self.views.after

    @property
    def overlay_view(self) -> OverlayView:
        return self.views.overlay

    @property
    def error_view(self) -> ErrorView:
        return self.views.errors

    @property
    def match_layers(self) -> dict[str, MatchLayers]:
        return self.views.match_layers

    @property
    def stage_label(self) -> QLabel:
        return self.status.stage

    @property
    def timing_label(self) -> QLabel:
        return self.status.timing

    @property
    def solve_label(self) -> QLabel:
        return self.status.solve

    @property
    def act(self) -> dict[str, QAction]:
        return self.window_actions.act

    @property
    def all_actions(self) -> list[QAction]:
        return self.window_actions.all

    @property
    def context_menu(self) -> QMenu:
        return self.window_actions.context_menu

    @property
    def messages(self) -> list[tuple[str, str]]:
        """Every error shown, oldest first."""
        return self.prompts.messages

    @property
    def run_task(self) -> Task | None:
        return self.tasks.run_task

    # ------------------------------------------------------------------ commands

    def open_sample(self, run: bool = True) -> bool:
        return self.files.open_sample(run=run)

    def open_folder(self, folder: Path, run: bool = False) -> bool:
        return self.files.open_folder(folder, run=run)

    def open_input(self, paths: list[Path], run: bool = False) -> bool:
        return self.files.open_input(paths, run=run)

    def open_pair(self, before: Path, after: Path, *, run: bool = False,
                  name: str | None = None, project: Project | None = None,
                  project_path: Path | None = None) -> bool:
        return self.files.open_pair(before, after, run=run, name=name, project=project,
                                    project_path=project_path)

    def open_project(self, path: Path) -> bool:
        return self.files.open_project(path)

    def recover_session(self, autosave: Path) -> bool:
        return self.files.recover_session(autosave)

    def close_session(self) -> bool:
        return self.files.close_session()

    def save_project(self, path: Path | None = None, ask_path: bool = False) -> bool:
        return self.files.save_project(path, ask_path)

    def autosave_now(self) -> Path | None:
        return self.files.autosave_now()

    def start_run(self, config: RegistrationConfig | None = None) -> Task | None:
        return self.tasks.start_run(config)

    def cancel_run(self) -> None:
        self.tasks.cancel_run()

    def start_refit(self) -> Task | None:
        return self.tasks.start_refit()

    def start_markers(self) -> Task | None:
        return self.tasks.start_markers()

    def export_inputs(self) -> ExportInputs | None:
        return self.exports.export_inputs()

    def export(self, kind: str, path: Path) -> Task | None:
        return self.exports.export(kind, path)

    def export_dataset(self, root: Path, out_dir: Path, config: RegistrationConfig | str,
                       marker_formats: tuple[str, ...] = ("csv", "json", "labelme", "cvat"),
                       registrations: bool = True) -> Task | None:
        return self.exports.export_dataset(root, out_dir, config, marker_formats, registrations)

    def show_error(self, title: str, text: str, details: str = "") -> None:
        self.prompts.show_error(title, text, details)

    def ask(self, title: str, text: str, buttons: tuple[str, ...] = ("Yes", "No")) -> str:
        """A blocking question (replace ``prompts.ask`` to answer it in a test)."""
        return self.prompts.ask(title, text, buttons)

    def show_shortcuts(self) -> ShortcutsDialog:
        return self.window_actions.show_shortcuts()

    def set_marker_colour(self, colour: str) -> None:
        self.window_actions.set_marker_colour(colour)

    def set_linked(self, on: bool) -> None:
        self.views.set_linked(on)

    def fit_views(self) -> None:
        self.views.fit()

    def set_overlay_mode(self, mode: str) -> None:
        self.views.set_overlay_mode(mode)

    def toggle_warped(self) -> None:
        self.views.toggle_warped()

    def centre_on_match(self, i: int) -> None:
        self.views.centre_on_match(i)

    def ui_state(self) -> dict[str, Any]:
        """What a project keeps of the window: layers, overlay, and ``simulate`` (the
        grippers and the simulation settings)."""
        return {**self.views.ui_state(), **self.simulation.ui_state()}

    def apply_ui_state(self, ui: dict[str, Any]) -> list[str]:
        """The inverse of :meth:`ui_state`; returns what was damaged and dropped."""
        return self.views.apply_ui_state(ui) + self.simulation.apply_ui_state(ui)

    # ------------------------------------------------------------------ closing

    def closeEvent(self, event: QCloseEvent) -> None:  # noqa: N802
        if not self.files.guard_unsaved():
            event.ignore()
            return
        self.files.end_session()
        self.simulation.shutdown()
        self.confidence.shutdown()
        self.tasks.shutdown(20000)
        self.model.shutdown()
        self.files.autosave_timer.stop()
        self.views.overlay.timer.stop()
        event.accept()
