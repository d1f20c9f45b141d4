"""Every command of the main window as a QAction: menus, toolbar, context menu
and keyboard shortcuts (the help dialog lists them from :attr:`WindowActions.all`)."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from PySide6.QtCore import Qt
from PySide6.QtGui import QAction, QActionGroup, QKeySequence
from PySide6.QtWidgets import QComboBox, QDockWidget, QMainWindow, QMenu, QToolBar

from ..markers import COLOURS
from . import state
from .dialogs import ShortcutsDialog
from .export_controller import ExportController
from .file_controller import FileController
from .gripper_tool import GRIPPER_BINDINGS
from .linked_views import LinkedViews
from .model import SessionModel
from .panels import swatch
from .simulate_controller import SimulateController
from .style import MARKER_COLOURS
from .task_controller import TaskController
from .tools import MODE_TITLES, MOUSE_BINDINGS, EditTools

__all__ = ["WindowActions"]

_NEEDS_SESSION = ("save", "save_as", "close", "run", "refit", "mode_move", "mode_add_match",
                  "mode_add_marker", "mode_pair_markers", "mode_grippers", "import_pull")
TOOLBAR: tuple[str | None, ...] = (
    "open_project", "save", None, "previous_pair", "next_pair", None, "run", "cancel", None, "mode_navigate", "mode_move",
    "mode_add_match", "mode_add_marker", "mode_pair_markers", "colour", None, "undo", "redo",
    None, "toggle_warped", "fit", "help")
"""The toolbar, left to right (None: a separator; "colour": the marker colour box)."""
TOOLBAR_TEXT = {
    "open_project": "Open", "save": "Save", "run": "Run", "cancel": "Cancel",
    "previous_pair": "◀ Pair", "next_pair": "Pair ▶",
    "mode_navigate": "Navigate", "mode_move": "Move", "mode_add_match": "Add match",
    "mode_add_marker": "Add marker", "mode_pair_markers": "Pair markers", "undo": "Undo",
    "redo": "Redo", "toggle_warped": "Warped / raw", "fit": "Fit", "help": "Help",
}
"""Short toolbar labels (the menus show the full text; the tooltips explain)."""
_NEEDS_RESULT = ("export_all", "export_geojson", "export_svg", "export_masks", "export_npz",
                 "export_csv", "export_json")


class WindowActions:
    """The actions of ``window``, its menu bar, toolbar and context menu.

    Attributes
    ----------
    act : dict of str -> QAction
        Every action by name (``"run"``, ``"undo"``, ``"mode_add_match"``…).
    all : list of QAction
        In the order the help lists them.
    context_menu : QMenu
        What a right-click on a correspondence or marker offers.
    colour_combo : QComboBox
        The toolbar's marker colour class.
    """

    def __init__(self, window: QMainWindow, model: SessionModel, tools: EditTools,
                 views: LinkedViews, files: FileController, tasks: TaskController,
                 exports: ExportController, docks: Iterable[QDockWidget],
                 simulation: SimulateController) -> None:
        self.window = window
        self.model = model
        self.tools = tools
        self.tasks = tasks
        self.files = files
        self.simulation = simulation
        self.all: list[QAction] = []
        self.act: dict[str, QAction] = {}
        self._build_actions(files, views, exports)
        self._build_simulate_actions(simulation)
        self._build_menus(files, list(docks))
        self._build_toolbar()
        tools.modeChanged.connect(lambda mode: self.act[f"mode_{mode}"].setChecked(True))
        views.linkedChanged.connect(self.act["link"].setChecked)

    def _action(self, text: str, slot: Callable[[], Any], shortcut: str | list[str] | None = None,
                tip: str = "", checkable: bool = False) -> QAction:
        a = QAction(text, self.window)
        keys = [shortcut] if isinstance(shortcut, str) else (shortcut or [])
        if keys:
            a.setShortcuts([QKeySequence(k) for k in keys])
        label = text.replace("&&", "\0").replace("&", "").replace("\0", "&").rstrip(".…")
        if tip:
            a.setStatusTip(tip)
        a.setToolTip(f"{tip or label} ({keys[0]})" if keys else (tip or label))
        a.setCheckable(checkable)
        a.triggered.connect(lambda checked=False: slot())
        a.setShortcutContext(Qt.ShortcutContext.WindowShortcut)
        self._add(a)
        return a

    def _add(self, a: QAction) -> None:
        self.window.addAction(a)
        self.all.append(a)

    def _build_actions(self, files: FileController, views: LinkedViews,
                       exports: ExportController) -> None:
        A, act, tools = self._action, self.act, self.tools
        act["open_sample"] = A("Open &sample pair", lambda: files.open_sample(run=True))
        act["open_folder"] = A("Open pair &folder…", files.open_folder_dialog, "Ctrl+Shift+O")
        act["open_photos"] = A("Open before && after &photos…", files.open_photos_dialog)
        act["open_project"] = A("&Open project…", files.open_project_dialog, "Ctrl+O")
        act["save"] = A("&Save project", lambda: files.save_project(), "Ctrl+S")
        act["save_as"] = A("Save project &as…", lambda: files.save_project(ask_path=True),
                           "Ctrl+Shift+S")
        act["close"] = A("&Close session", files.close_session, "Ctrl+W")
        act["next_pair"] = A("&Next pair", lambda: files.step_pair(1), ["Alt+Right", "Ctrl+PgDown"],
                             "Open the next pair of the folder (the Pairs panel)")
        act["previous_pair"] = A("Pre&vious pair", lambda: files.step_pair(-1),
                                 ["Alt+Left", "Ctrl+PgUp"],
                                 "Open the previous pair of the folder (the Pairs panel)")
        act["quit"] = A("&Quit", self.window.close, "Ctrl+Q")
        stack = self.model.undo
        act["undo"] = A("&Undo", stack.undo, "Ctrl+Z")
        act["redo"] = A("&Redo", stack.redo, ["Ctrl+Shift+Z", "Ctrl+Y"])
        stack.canUndoChanged.connect(act["undo"].setEnabled)
        stack.canRedoChanged.connect(act["redo"].setEnabled)
        stack.undoTextChanged.connect(lambda text: self._name_command("undo", text))
        stack.redoTextChanged.connect(lambda text: self._name_command("redo", text))
        for k in ("undo", "redo"):
            act[k].setEnabled(False)
        act["delete"] = A("&Delete selected", tools.delete_selection, ["Del", "Backspace"])
        act["toggle_active"] = A("&Deactivate / activate selected correspondence",
                                 tools.toggle_active, "D")
        act["unpair"] = A("&Unpair selected marker", tools.unpair_selection, "U")
        act["escape"] = A("Cancel pending click / back to navigate", tools.escape, "Esc")
        self.mode_group = QActionGroup(self.window)
        for mode, key, text in (("navigate", "V", "Navigate"),
                                ("move", "E", "Move points"),
                                ("add_match", "A", "Add correspondence"),
                                ("add_marker", "M", "Add marker"),
                                ("pair_markers", "P", "Pair markers"),
                                ("grippers", "G", "Place grippers")):
            a = A(text, lambda m=mode: tools.set_mode(m), key, MODE_TITLES[mode], True)
            self.mode_group.addAction(a)
            act[f"mode_{mode}"] = a
        act["mode_navigate"].setChecked(True)
        self.colour_actions = []
        for k, colour in enumerate(COLOURS):
            a = A(f"Marker colour {colour}", lambda c=colour: self.set_marker_colour(c), str(k + 1))
            a.setIcon(swatch(MARKER_COLOURS[colour]))
            self.colour_actions.append(a)
        act["toggle_warped"] = A("Toggle warped / raw after photo", views.toggle_warped, "T")
        act["mode_blend"] = A("Overlay: blend", lambda: views.set_overlay_mode("blend"), "B")
        act["mode_checker"] = A("Overlay: checkerboard",
                                lambda: views.set_overlay_mode("checker"), "K")
        act["mode_flicker"] = A("Overlay: flicker", lambda: views.set_overlay_mode("flicker"), "F")
        act["blend_more"] = A("Overlay: more after", lambda: views.nudge_blend(0.1), "]")
        act["blend_less"] = A("Overlay: more before", lambda: views.nudge_blend(-0.1), "[")
        act["fit"] = A("&Fit photos in view", views.fit, ["H", "Home"])
        act["link"] = A("&Link before and after views", lambda: views.set_linked(not views.linked),
                        "L", checkable=True)
        act["link"].setChecked(views.linked)
        act["run"] = A("&Run registration", lambda: self.tasks.start_run(), "Ctrl+R")
        act["cancel"] = A("&Cancel run", self.tasks.cancel_run, "Ctrl+.")
        act["refit"] = A("Re-&fit to the correspondences", self.tasks.start_refit, "Ctrl+Shift+R")
        act["markers"] = A("Detect &markers again", self.tasks.start_markers)
        act["export_all"] = A("Export &everything…", lambda: exports.export_dir_dialog("all"),
                              "Ctrl+E")
        for kind, text in (("geojson", "Skirting line (&GeoJSON)…"),
                           ("svg", "Skirting line (&SVG)…"), ("npz", "&registration.npz…"),
                           ("csv", "Correspondences (&CSV)…"), ("json", "Correspondences (&JSON)…")):
            act[f"export_{kind}"] = A(text, lambda k=kind: exports.export_file_dialog(k))
        act["export_masks"] = A("&Masks (PNG)…", lambda: exports.export_dir_dialog("masks"))
        act["export_markers"] = A("Mar&kers (CSV, JSON, LabelMe, CVAT)…",
                                  lambda: exports.export_dir_dialog("markers"))
        act["export_dataset"] = A("&Dataset export…", exports.export_dataset_dialog)
        act["help"] = A("&Keyboard shortcuts", self.show_shortcuts, ["F1", "?"])

    def _build_simulate_actions(self, sim: SimulateController) -> None:
        A, act = self._action, self.act
        act["simulate"] = A("&Simulate the pull", lambda: sim.start_simulation(), "Ctrl+Shift+P",
                            "Simulate the pull that tore the fleece (AnisoMPM fracture), in the "
                            "background")
        act["cancel_simulation"] = A("Cancel si&mulation", sim.cancel)
        act["gripper_larger"] = A("Selected gripper larger", lambda: sim.resize_selected(True),
                                  ["+", "="])
        act["gripper_smaller"] = A("Selected gripper smaller", lambda: sim.resize_selected(False),
                                   "-")
        act["import_pull"] = A("&Import a pull (JSON)…", lambda: sim.import_pull())
        act["export_pull"] = A("&Pull (JSON)…", lambda: sim.export_pull())
        act["export_simulation"] = A("Simulation &results…", lambda: sim.export_results())
        sim.runningChanged.connect(lambda _running: self.update())
        sim.runChanged.connect(self.update)

    def _build_menus(self, files: FileController, docks: list[QDockWidget]) -> None:
        act = self.act
        mb = self.window.menuBar()
        m = mb.addMenu("&File")
        for k in ("open_sample", "open_folder", "open_photos", "open_project"):
            m.addAction(act[k])
        self.recent_menu = m.addMenu("Open &recent")
        self.recent_menu.aboutToShow.connect(lambda: self._fill_recent_menu(files))
        m.addSeparator()
        for k in ("save", "save_as", "close"):
            m.addAction(act[k])
        m.addSeparator()
        for k in ("next_pair", "previous_pair"):
            m.addAction(act[k])
        m.addSeparator()
        m.addAction(act["quit"])
        m = mb.addMenu("&Edit")
        for k in ("undo", "redo"):
            m.addAction(act[k])
        m.addSeparator()
        for k in ("mode_navigate", "mode_move", "mode_add_match", "mode_add_marker",
                  "mode_pair_markers", "mode_grippers"):
            m.addAction(act[k])
        m.addSeparator()
        for k in ("delete", "toggle_active", "unpair", "escape"):
            m.addAction(act[k])
        cm = m.addMenu("Marker colour class")
        for a in self.colour_actions:
            cm.addAction(a)
        m = mb.addMenu("&View")
        for k in ("fit", "link"):
            m.addAction(act[k])
        m.addSeparator()
        for k in ("toggle_warped", "mode_blend", "mode_checker", "mode_flicker", "blend_more",
                  "blend_less"):
            m.addAction(act[k])
        m.addSeparator()
        for dock in docks:
            m.addAction(dock.toggleViewAction())
        m = mb.addMenu("&Run")
        for k in ("run", "cancel", "refit", "markers", None, "simulate", "cancel_simulation",
                  "import_pull"):
            m.addSeparator() if k is None else m.addAction(act[k])
        m = mb.addMenu("E&xport")
        for k in ("export_all", None, "export_geojson", "export_svg", "export_masks", "export_npz",
                  None, "export_csv", "export_json", "export_markers", None, "export_simulation",
                  "export_pull", None, "export_dataset"):
            m.addSeparator() if k is None else m.addAction(act[k])
        m = mb.addMenu("&Help")
        m.addAction(act["help"])
        self.context_menu = QMenu(self.window)
        for k in ("delete", "toggle_active", "unpair"):
            self.context_menu.addAction(act[k])

    def _build_toolbar(self) -> None:
        act = self.act
        tb = QToolBar("Main")
        tb.setObjectName("toolbar_main")
        tb.setMovable(False)
        tb.setToolButtonStyle(Qt.ToolButtonStyle.ToolButtonTextOnly)
        self.window.addToolBar(tb)
        self.colour_combo = QComboBox()
        for colour in COLOURS:
            self.colour_combo.addItem(swatch(MARKER_COLOURS[colour]), colour)
        self.colour_combo.setToolTip("Colour class of new markers and of the selected one (1–9)")
        self.colour_combo.activated.connect(
            lambda i: self.set_marker_colour(self.colour_combo.itemText(i)))
        for k in TOOLBAR:
            if k is None:
                tb.addSeparator()
            elif k == "colour":
                tb.addWidget(self.colour_combo)
            else:
                act[k].setIconText(TOOLBAR_TEXT[k])
                tb.addAction(act[k])
        self.toolbar = tb

    def _name_command(self, which: str, text: str) -> None:
        """Undo / Redo name the command in the menu and the tooltip, not on the toolbar."""
        a = self.act[which]
        title = "Undo" if which == "undo" else "Redo"
        a.setText(f"&{title} {text}" if text else f"&{title}")
        key = a.shortcut().toString(QKeySequence.SequenceFormat.NativeText)
        a.setToolTip(f"{title} {text} ({key})" if text else f"{title} ({key})")
        a.setStatusTip(f"{title} {text}" if text else "")

    def _fill_recent_menu(self, files: FileController) -> None:
        self.recent_menu.clear()
        for p in state.recent_projects():
            a = self.recent_menu.addAction(str(p))
            a.triggered.connect(lambda checked=False, p=p: files.open_project(p))
        if not self.recent_menu.actions():
            self.recent_menu.addAction("(none)").setEnabled(False)

    def set_marker_colour(self, colour: str) -> None:
        """The colour class of new markers and of the selected one."""
        self.tools.set_colour(colour)
        self.colour_combo.setCurrentText(colour)

    def show_shortcuts(self) -> ShortcutsDialog:
        dlg = ShortcutsDialog(self.all, MOUSE_BINDINGS + GRIPPER_BINDINGS, self.window)
        dlg.setAttribute(Qt.WidgetAttribute.WA_DeleteOnClose)
        dlg.open()
        return dlg

    def update(self) -> None:
        """Enable what the session, its result and a run going allow."""
        s = self.model.session
        has_session = s is not None
        has_result = s is not None and s.result is not None
        for k in _NEEDS_SESSION:
            self.act[k].setEnabled(has_session)
        self.act["run"].setEnabled(has_session and not self.tasks.running)
        self.act["cancel"].setEnabled(self.tasks.running)
        self.act["markers"].setEnabled(bool(s is not None and s.marker_images))
        for k in _NEEDS_RESULT:
            self.act[k].setEnabled(has_result)
        self.act["export_markers"].setEnabled(s is not None and s.markers is not None)
        sim = self.simulation
        self.act["simulate"].setEnabled(has_session and not sim.running)
        self.act["cancel_simulation"].setEnabled(sim.running)
        self.act["export_simulation"].setEnabled(sim.run is not None and has_session)
        self.act["export_pull"].setEnabled(has_session)
        pairs = self.files.pair_list
        self.act["next_pair"].setEnabled(pairs.step(1) is not None)
        self.act["previous_pair"].setEnabled(pairs.step(-1) is not None)
