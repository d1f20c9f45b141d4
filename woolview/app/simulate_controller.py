"""The fracture simulation in the window: the pull (the user's grippers or the one
inferred from the registration), a simulation in a background worker with
progress and Cancel, its frames, damage layer and 3D mesh, and its exports.

:class:`SimulateController` wires the :class:`~.simulate_panel.SimulatePanel`,
the grippers (:class:`~.pull_edit.PullModel`, drawn by a
:class:`~.gripper_layer.GripperLayer` and edited by the Place grippers mode's
:class:`~.gripper_tool.GripperTool`) and the
:class:`~.views.simulation_view.SimulationView`; the simulation itself is the
plain function :func:`~.simulate_jobs.simulate_pull`, run through the window's
task runner. Errors of the library (bad parameters, a pull outside the photo or
holding no wool, no wool in the mask, a blow-up) are one-line messages; the app
stays as it was.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QObject, QTimer, Signal

from ..core.atomic import atomic_write_text
from ..core.errors import ConfigError, WoolviewError
from ..physics.material import SimulationParams
from ..physics.pull import PullPath, RegistrationArrays
from .gripper_layer import GripperLayer
from .gripper_tool import RESIZE_STEP, GripperTool
from .model import SessionModel
from .places import Places
from .prompts import Prompts
from .pull_edit import EditGripper, PullModel, ReplaceGrippers
from .pull_fields import (
    DEFAULT_M_PER_PX,
    GripperSpec,
    clean_simulate_ui,
    default_radius,
    simulate_ui,
    specs_from_pull,
    to_pull_path,
)
from .simulate_jobs import (
    EXPORT_FILES,
    SimulationInputs,
    SimulationRun,
    SimulationScene,
    SimulationSettings,
    damage_layer,
    export_run,
    simulate_pull,
    streams_frames,
)
from .simulate_panel import MATERIAL_DEFAULTS, MATERIAL_FILE, MATERIAL_SHIPPED, SimulatePanel
from .task_controller import TaskController
from .tools import EditTools
from .views.photo_view import PhotoView, set_image_scaled
from .views.simulation_view import SimulationView
from .workers import Task

__all__ = ["SIMULATE_TASK", "SimulateController"]

SIMULATE_TASK = "simulate"
_PROGRESS = {"scene": (0.0, 0.08), "simulate": (0.08, 0.87), "views": (0.95, 0.05)}
"""Where each stage of a simulation sits on the panel's progress bar (start, share)."""
DAMAGE_Z = 5.5
"""The damage layer: over the removed-wool tint, under the skirting line."""


class _Relay(QObject):
    """Carries a worker's progress, scene and frames to the UI thread (one per run)."""

    progress = Signal(str, float)
    scene = Signal(object)
    frame = Signal(int, float, object, object)


def warp_devices() -> list[str]:
    """The Warp devices to simulate on: the CPU and every CUDA GPU Warp finds."""
    import warp as wp

    if wp.config.log_level == wp.LOG_INFO:
        wp.config.log_level = wp.LOG_WARNING
    wp.init()
    return ["cpu", *[str(d.alias) for d in wp.get_cuda_devices()]]


class SimulateController(QObject):
    """The Simulate panel's behaviour; see the module docstring.

    Parameters
    ----------
    model : SessionModel
        The session (its photos, registration and undo stack).
    tools : EditTools
        Gets the Place grippers mode's handler.
    tasks : TaskController
        Runs the simulation and the exports (progress in the status line).
    panel : SimulatePanel
    viewer : SimulationView
    before_view : PhotoView
        Where the grippers and the damage layer are drawn.
    prompts : Prompts
    places, may_write
        Where the export dialogs start; what may be written (as for every export).
    show_viewer : callable(bool)
        Shows (True) or hides the Simulation view's dock.
    """

    runChanged = Signal()
    """A simulation result was shown, or cleared."""
    runningChanged = Signal(bool)

    def __init__(self, model: SessionModel, tools: EditTools, tasks: TaskController,
                 panel: SimulatePanel, viewer: SimulationView, before_view: PhotoView,
                 prompts: Prompts, places: Places, may_write: Callable[..., bool],
                 show_viewer: Callable[[bool], None], parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.model = model
        self.tools = tools
        self.tasks = tasks
        self.panel = panel
        self.viewer = viewer
        self.before_view = before_view
        self.prompts = prompts
        self.places = places
        self.may_write = may_write
        self.show_viewer = show_viewer
        self.m_per_px = DEFAULT_M_PER_PX
        self.pull = PullModel(self)
        self.layer = GripperLayer(before_view)
        self.damage = before_view.add(pg.ImageItem(), z=DAMAGE_Z)
        self.tool = GripperTool(self.pull, model.undo, self.layer, self._photo_shape,
                                self._new_gripper)
        tools.add_mode_handler("grippers", self.tool)
        self.source = "inferred"
        self.order = "together"
        self.inferred: PullPath | None = None
        self.inferred_error = ""
        self.params = SimulationParams()
        self.material_key = MATERIAL_DEFAULTS
        self.material_path: Path | None = None
        self.run: SimulationRun | None = None
        self.task: Task | None = None
        self._relay: _Relay | None = None
        """The relay of the run whose progress and frames are shown (None: none is)."""
        self._task_relay: _Relay | None = None
        self._frames_wanted = 0
        self._devices_probed = False
        self._pending_device: str | None = None
        self._infer_timer = QTimer(self)
        self._infer_timer.setSingleShot(True)
        self._infer_timer.setInterval(250)
        self._infer_timer.timeout.connect(self._infer_preview)
        self._inferring = False
        self._infer_stale = True
        self.panel_visible = False
        """The Simulate panel is on screen: only then is the inferred pull worked out and
        drawn (a window whose user never simulates infers nothing after each re-solve)."""
        self.alive = True
        """False once the window closed: late answers of workers are dropped."""
        viewer.mesh.set_runner(self.run_quietly)
        self._connect()
        self._offer_shipped()
        self.on_session()

    def _connect(self) -> None:
        p, m = self.panel, self.model
        m.sessionChanged.connect(self.on_session)
        m.resultChanged.connect(self.on_result)
        self.pull.changed.connect(self._redraw)
        self.pull.edited.connect(lambda: self.set_source("user"))
        self.pull.selectionChanged.connect(self._on_selection)
        self.tool.message.connect(lambda text: self.prompts.status(text, 6000))
        self.tools.modeChanged.connect(self._mode_changed)
        self.tasks.taskFinished.connect(self._task_ended)
        p.simulateRequested.connect(lambda: self.start_simulation())
        p.cancelRequested.connect(self.cancel)
        p.sourceChosen.connect(self.set_source)
        p.orderChosen.connect(self.set_order)
        p.radiusEdited.connect(self._radius_edited)
        p.speedEdited.connect(self._speed_edited)
        p.materialChosen.connect(self._material_chosen)
        p.importPullRequested.connect(lambda: self.import_pull())
        p.exportPullRequested.connect(lambda: self.export_pull())
        p.clearRequested.connect(self.clear_grippers)
        p.takeOverRequested.connect(self.take_over_inferred)
        p.exportResultsRequested.connect(lambda: self.export_results())
        p.damageLayerToggled.connect(lambda _on: self._update_damage())
        self.viewer.frameChanged.connect(lambda _k: self._update_damage())

    # ------------------------------------------------------------------ state

    @property
    def running(self) -> bool:
        return self.task is not None

    def _photo_shape(self) -> tuple[int, int] | None:
        s = self.model.session
        return None if s is None else s.shape

    def _before(self) -> np.ndarray | None:
        s = self.model.session
        return None if s is None else s.pair.before

    def _new_gripper(self, x: float, y: float) -> GripperSpec:
        return GripperSpec(float(x), float(y), float(self.panel.radius.value()),
                           speed=float(self.panel.speed.value()))

    def on_session(self) -> None:
        """A new session (or none): no run, no grippers, the pull inferred by default."""
        if self.task is not None:
            self.task.cancel()
        self._relay = None
        self.run = None
        self.inferred = None
        self.inferred_error = ""
        self._infer_stale = True
        self.viewer.clear()
        self.show_viewer(False)
        self.damage.clear()
        self.pull.reset()
        shape = self._photo_shape()
        if shape is not None:
            self.panel.set_radius(default_radius(shape))
        self.panel.export_results.setEnabled(False)
        self.panel.set_progress(0.0, "Ready")
        self.set_source("inferred")
        self.runChanged.emit()

    def on_result(self) -> None:
        """The registration changed: the inferred pull follows (in the background; the
        one shown stays until the new one is there)."""
        if self.model.result is None:
            self.inferred = None
        self._infer_stale = True
        if self.source == "inferred" and self.panel_visible:
            self._infer_timer.start()
        self._redraw()

    # ------------------------------------------------------------------ the pull

    def set_source(self, source: str) -> None:
        """Simulate the pull ``"inferred"`` from the registration or the ``"user"``'s."""
        self.source = source
        self.panel.set_source(source)
        if source == "inferred" and self.panel_visible and (self.inferred is None
                                                            or self._infer_stale):
            self._infer_timer.start()
        self._redraw()

    def set_order(self, order: str) -> None:
        """The inferred pull takes the removed pieces ``"together"`` or ``"in_turn"``."""
        self.panel.set_order(order)
        if order == self.order:
            return
        self.order = order
        self._infer_stale = True
        if self.source == "inferred" and self.panel_visible:
            self._infer_timer.start()
        self._redraw()

    def set_panel_visible(self, on: bool) -> None:
        """The Simulate panel was shown or hidden (its dock's tab chosen or left)."""
        self.panel_visible = on
        if on:
            self.probe_devices()
            if self.source == "inferred" and (self.inferred is None or self._infer_stale):
                self._infer_timer.start()
        self._redraw()

    def _mode_changed(self, mode: str) -> None:
        if mode == "grippers":
            self.set_source("user")

    def _redraw(self) -> None:
        if self.model.session is None:
            self.layer.update([])
        elif self.source == "user":
            self.layer.update(self.pull.grippers)
        elif not self.panel_visible:
            self.layer.update([])
        else:
            specs = [] if self.inferred is None else specs_from_pull(self.inferred,
                                                                     m_per_px=self.m_per_px)
            self.layer.update(specs, inferred=True)
        self._on_selection(self.pull.selected)

    def _on_selection(self, i: int) -> None:
        g = self.pull.selected_spec() if self.source == "user" else None
        self.layer.set_selected(g)
        if g is not None:
            self.panel.set_radius(g.radius)
            self.panel.set_speed(g.speed)
        self.panel.gripper_info.setText(self._info_text())

    def _info_text(self) -> str:
        if self.model.session is None:
            return ""
        if self.source == "inferred":
            if self.model.result is None:
                return "Run the registration (Ctrl+R) to infer the pull, or place grippers (G)."
            if self.inferred_error:
                return f"Cannot infer the pull: {self.inferred_error}"
            if self.inferred is None:
                return "Inferring the pull…"
            n = len(self.inferred.grippers)
            how = {g.get("direction_from") for g in self.inferred.notes.get("grippers", [])}
            text = (f"{n} gripper{'s' * (n != 1)} on the removed wool, aimed by "
                    f"{' and '.join(sorted(h for h in how if h)) or 'the matches'}")
            notes = self.inferred.notes
            if "order" in notes:
                text += f", {len(notes['order'])} pieces one after the other"
            if "stopped" in notes:
                text += (f"; stopped at {notes['stopped']['time_s']:.2f} s, where grippers "
                         f"{' and '.join(map(str, notes['stopped']['grippers']))} would meet")
            return text + "."
        n = len(self.pull)
        g = self.pull.selected_spec()
        if g is not None:
            return g.describe(self.pull.selected + 1, self.m_per_px)
        if n == 0:
            return "No grippers: Place grippers (G), then click the before photo."
        unaimed = sum(not s.aimed for s in self.pull.grippers)
        extra = f", {unaimed} not aimed yet (drag from it)" if unaimed else ""
        return f"{n} gripper{'s' * (n != 1)}{extra}. Click one to select it."

    def _registration(self) -> RegistrationArrays | None:
        s = self.model.session
        r = None if s is None else s.result
        if s is None or r is None:
            return None
        h = s.matches.handles()
        return RegistrationArrays(r.removed.copy(), r.before_mask.copy(), r.after_mask.copy(),
                                  h.before_xy.copy(), h.after_xy.copy())

    def _infer_preview(self) -> None:
        if self.source != "inferred" or self.model.session is None or not self.panel_visible:
            return
        if self._inferring:  # once the one going is done
            self._infer_timer.start()
            return
        reg = self._registration()
        if reg is None:
            self._redraw()
            return
        from ..physics.pull import infer_pull

        self._inferring = True
        self._infer_stale = False
        session, m = self.model.session, self.m_per_px

        def done(out: Any) -> None:
            self._inferring = False
            if not self.alive or self.model.session is not session:
                return
            if isinstance(out, PullPath):
                self.inferred, self.inferred_error = out, ""
            else:
                self.inferred, self.inferred_error = None, str(out)
            self._redraw()

        order = self.order
        self.run_quietly("infer_pull", lambda: infer_pull(reg, m_per_px=m, order=order), done,
                         on_error=done)

    def current_pull(self) -> PullPath:
        """The pull a simulation would use now (raises ConfigError where there is none)."""
        shape = self._photo_shape()
        if self.source == "user":
            return to_pull_path(self.pull.grippers, m_per_px=self.m_per_px, shape=shape)
        if self.inferred is not None and not self._infer_stale:
            return self.inferred
        reg = self._registration()
        if reg is None:
            raise ConfigError("no registration to infer the pull from: run the registration "
                              "(Ctrl+R) or place grippers (G)")
        from ..physics.pull import infer_pull

        # asked for now (an export): worked out here, a fraction of a second
        return infer_pull(reg, m_per_px=self.m_per_px, order=self.order)

    def _radius_edited(self, value: int) -> None:
        i, g = self.pull.selected, self.pull.selected_spec()
        if self.source == "user" and g is not None and g.radius != value:
            new = replace(g, radius=float(value))
            self.model.undo.push(EditGripper(self.pull, i, g, new, f"Resize gripper {i + 1}",
                                             "radius"))

    def _speed_edited(self, value: float) -> None:
        i, g = self.pull.selected, self.pull.selected_spec()
        if self.source == "user" and g is not None and g.speed != value:
            new = replace(g, speed=float(value))
            self.model.undo.push(EditGripper(self.pull, i, g, new, f"Speed of gripper {i + 1}",
                                             "speed"))

    def resize_selected(self, larger: bool) -> None:
        """+ / -: the selected gripper larger or smaller."""
        if self.source == "user":
            self.tool.resize_selected(RESIZE_STEP if larger else 1 / RESIZE_STEP)

    def clear_grippers(self) -> None:
        if len(self.pull):
            self.model.undo.push(ReplaceGrippers(self.pull, [], "Clear grippers"))

    def take_over_inferred(self) -> None:
        """The inferred pull becomes the user's grippers (to edit)."""
        if self.inferred is None:
            self.prompts.status(self._info_text(), 6000)
            return
        specs = specs_from_pull(self.inferred, m_per_px=self.m_per_px)
        self.model.undo.push(ReplaceGrippers(self.pull, specs, "Edit the inferred pull"))
        self.set_source("user")

    def import_pull(self, path: Path | None = None) -> bool:
        """Read a pull JSON (as ``woolview simulate --pull`` does) as the user's grippers."""
        from ..physics.pull import load_pull

        if self.model.session is None:
            return False
        if path is None:
            path = self.prompts.choose_open_file("Import a pull", "Pull JSON (*.json)",
                                                 str(self.places.output_dir()))
            if path is None:
                return False
        try:
            pull = load_pull(path)
            pull.check_inside(self.model.session.shape)
        except WoolviewError as exc:
            self.prompts.show_error("Cannot import the pull", str(exc))
            return False
        specs = specs_from_pull(pull, m_per_px=self.m_per_px)
        self.model.undo.push(ReplaceGrippers(self.pull, specs, "Import pull"))
        self.set_source("user")
        self.prompts.status(f"Imported {len(specs)} grippers from {Path(path).name}", 6000)
        return True

    def export_pull(self, path: Path | None = None) -> bool:
        """Write the pull a simulation would use as a JSON file ``woolview simulate
        --pull`` reads."""
        if self.model.session is None:
            return False
        try:
            pull = self.current_pull()
        except WoolviewError as exc:
            self.prompts.show_error("No pull to export", str(exc))
            return False
        if path is None:
            path = self.prompts.choose_save_file("Export the pull", "Pull JSON (*.json)",
                                                 str(self.places.propose_file("pull.json")))
            if path is None or not self.may_write(path):
                return False
        elif not self.may_write(Path(path), confirm=False):
            return False
        try:
            atomic_write_text(Path(path), pull.model_dump_json(indent=2) + "\n")
        except OSError as exc:
            self.prompts.show_error("Cannot write the pull", f"{exc.strerror or exc}: {path}")
            return False
        self.places.remember(Path(path))
        self.prompts.status(f"Wrote the pull to {path}", 8000)
        return True

    # ------------------------------------------------------------------ material

    def _offer_shipped(self) -> None:
        from ..physics.correspond import shipped_material_path

        try:
            self.panel.offer_shipped(shipped_material_path().is_file())
        except (OSError, ModuleNotFoundError):
            self.panel.offer_shipped(False)

    def _material_chosen(self, key: str) -> None:
        if key == MATERIAL_DEFAULTS:
            self.params, self.material_path, self.material_key = SimulationParams(), None, key
            self.panel.set_material(key)
        elif key == MATERIAL_SHIPPED:
            from ..physics.correspond import load_material, shipped_material_path

            try:
                self.params = load_material(None)
            except WoolviewError as exc:
                self.prompts.show_error("Cannot use the shipped material", str(exc))
                self._show_material()
                return
            self.material_path, self.material_key = shipped_material_path(), key
            self.panel.set_material(key, tip=f"The shipped fitted material: {self.material_path}")
        else:
            path = self.prompts.choose_open_file(
                "Material parameters", "Parameters JSON (*.json)",
                str(self.material_path.parent if self.material_path else self.places.output_dir()))
            if path is None or not self.set_material_file(path):
                self._show_material()

    def set_material_file(self, path: Path, *, quiet: bool = False) -> bool:
        """Use the parameters of a JSON file (``woolview simulate --params``); a bad file
        is a message and the material stays as it was."""
        from ..physics.material import load_params

        try:
            params = load_params(path)
        except WoolviewError as exc:
            if not quiet:
                self.prompts.show_error("Cannot use these parameters", str(exc))
            return False
        self.params, self.material_path, self.material_key = params, Path(path), MATERIAL_FILE
        self.panel.set_material(MATERIAL_FILE, Path(path).name, tip=str(path))
        return True

    def _show_material(self) -> None:
        name = self.material_path.name if self.material_path else ""
        self.panel.set_material(self.material_key, name)

    def probe_devices(self) -> None:
        """List the CUDA devices Warp finds beside the CPU (once, in the background; when
        the panel is first looked at, so that a window that never simulates starts no Warp)."""
        if self._devices_probed:
            return
        self._devices_probed = True

        def found(devices: Any) -> None:
            if self.alive and isinstance(devices, list) and devices:
                self.panel.set_devices(devices)
                if self._pending_device in devices:
                    self.panel.device.setCurrentText(self._pending_device)

        self.run_quietly("devices", warp_devices, found, on_error=lambda _msg: None)

    # ------------------------------------------------------------------ simulating

    def settings(self) -> SimulationSettings:
        p = self.panel
        return SimulationSettings(particles=p.particles.value(), frames=p.frames.value(),
                                  device=p.device.currentText() or "cpu",
                                  mm_per_px=self.m_per_px * 1000.0, pull_order=self.order)

    def inputs(self) -> SimulationInputs:
        """A snapshot of the session for a simulation (raises WoolviewError)."""
        s = self.model.session
        if s is None:
            raise ConfigError("open a pair first")
        reg = self._registration()
        if self.source == "user":
            pull: PullPath | None = to_pull_path(self.pull.grippers, m_per_px=self.m_per_px,
                                                 shape=s.shape)
        elif reg is None:
            raise ConfigError("no registration to infer the pull from: run the registration "
                              "(Ctrl+R), or place grippers (G) and simulate those")
        else:
            pull = None
        return SimulationInputs(s.pair.before, None if reg is None else reg.before_mask, reg,
                                pull, self.params, self.settings())

    def start_simulation(self) -> Task | None:
        """Simulate the pull in a worker; the frames show when it is done (Cancel stops it)."""
        if self.model.session is None:
            return None
        if self.task is not None:
            self.prompts.status("A simulation is already going", 4000)
            return None
        try:
            inputs = self.inputs()
        except WoolviewError as exc:
            self.prompts.show_error("Cannot simulate", str(exc))
            return None
        relay = _Relay(self)
        self._relay = self._task_relay = relay
        self._frames_wanted = inputs.settings.frames
        relay.progress.connect(lambda stage, f: self._on_progress(relay, stage, f))
        relay.scene.connect(lambda scene: self._on_scene(relay, scene))
        relay.frame.connect(lambda k, t, pos, dmg: self._on_frame(relay, k, t, pos, dmg))

        def work(progress: Callable[[str, float], None], cancel: Any) -> SimulationRun:
            def both(stage: str, fraction: float) -> None:
                progress(stage, fraction)
                relay.progress.emit(stage, fraction)

            return simulate_pull(inputs, both, cancel, on_scene=relay.scene.emit,
                                 on_frame=relay.frame.emit if streams_frames() else None)

        self.task = self.tasks.start_task(SIMULATE_TASK, work, self._apply_run, label="Simulation",
                                          stages=())
        self.panel.set_running(True)
        self.panel.set_progress(0.0, "Building the scene (fibre clusters, particles)…")
        self.runningChanged.emit(True)
        return self.task

    def cancel(self) -> None:
        """Stop the simulation going; the result shown before it stays."""
        if self.task is not None:
            self.task.cancel()
            self.panel.set_progress(self.panel.progress.value() / 1000, "Cancelling…")

    def _on_progress(self, relay: _Relay, stage: str, fraction: float) -> None:
        if (not self.alive or relay is not self._relay or self.task is None
                or self.task.token.cancelled):
            return
        start, share = _PROGRESS.get(stage, (0.0, 0.0))
        if stage == "simulate":
            n = self._frames_wanted
            text = f"Simulating: frame {round(fraction * n)} of {n}"
            self.viewer.label.setText(text)
        elif stage == "scene":
            text = "Building the scene (fibre clusters, particles)…"
        else:
            text = "Preparing the frames and the mesh…"
        self.panel.set_progress(start + share * fraction, text)

    def _on_scene(self, relay: _Relay, scene: SimulationScene) -> None:
        before = self._before()
        if relay is not self._relay or before is None:
            return
        self.viewer.begin_live(scene, before)
        self.show_viewer(True)

    def _on_frame(self, relay: _Relay, k: int, time_s: float, positions_m: Any,
                  damage: Any) -> None:
        scene = self.viewer.frames.scene
        if relay is not self._relay or scene is None:
            return
        xy = np.asarray(positions_m, np.float64)[:, :2] / scene.m_per_px
        self.viewer.show_live(k, time_s, xy, np.asarray(damage))

    def _apply_run(self, run: SimulationRun) -> None:
        before = self._before()
        if before is None or not self.alive:
            return
        self.run = run
        self.viewer.set_run(run, before)
        self.show_viewer(True)
        self._update_damage()
        self.panel.export_results.setEnabled(True)
        self.panel.set_progress(1.0, f"Done: {run.describe()}")
        self.prompts.status(f"Simulation finished: {run.describe()}", 8000)
        self.runChanged.emit()

    def _task_ended(self, name: str, outcome: str) -> None:
        if name != SIMULATE_TASK or not self.alive:
            return
        self.task = None
        self._relay = None
        if self._task_relay is not None:  # its worker is done: nothing emits on it any more
            self._task_relay.deleteLater()
            self._task_relay = None
        self.panel.set_running(False)
        if outcome != "finished":
            self.viewer.restore(self.run, self._before())
            if self.run is None:
                self.show_viewer(False)
            self._update_damage()
            kept = "the result shown before is kept" if self.run is not None else "nothing changed"
            word = "Cancelled" if outcome == "cancelled" else "Failed"
            self.panel.set_progress(0.0, f"{word}: {kept}")
        self.runningChanged.emit(False)

    def _update_damage(self) -> None:
        run, s = self.run, self.model.session
        k = self.viewer.frame
        if run is None or s is None or k < 0 or not self.panel.damage_layer.isChecked():
            self.damage.clear()
            self.damage.setVisible(False)
            return
        set_image_scaled(self.damage, damage_layer(run.pixel_index, run.result.damage[k]), s.shape)
        self.damage.setVisible(True)

    # ------------------------------------------------------------------ exports

    def export_results(self, out_dir: Path | None = None) -> Task | None:
        """Write the shown simulation into a folder as ``woolview simulate`` does."""
        s, run = self.model.session, self.run
        if s is None or run is None:
            self.prompts.show_error("Nothing to export", "Simulate first.")
            return None
        if out_dir is None:
            out_dir = self.prompts.choose_dir("Export the simulation into folder",
                                              str(self.places.output_dir()))
            if out_dir is None:
                return None
            clashes = self.places.clashes(out_dir, EXPORT_FILES)
            if not self.may_write(out_dir, confirm=bool(clashes), replaces=clashes):
                return None
        elif not self.may_write(Path(out_dir), confirm=False):
            return None
        out_dir, pair = Path(out_dir), s.pair

        def done(out: dict) -> None:
            self.places.remember(out_dir)
            note = "" if out.get("same", True) else (
                " (note: this device did not repeat the run exactly; the files are the rerun's)")
            self.prompts.status(f"Exported the simulation to {out_dir}{note}", 10000)

        return self.tasks.start_task("export", lambda p, c: export_run(run, pair, out_dir, p, c),
                                     done, label="Simulation export")

    # ------------------------------------------------------------------ projects

    def ui_state(self) -> dict[str, Any]:
        """What a project keeps: ``ui.simulate`` (grippers, pull source, settings)."""
        if self.model.session is None:
            return {}
        settings: dict[str, Any] = {"particles": self.panel.particles.value(),
                                    "frames": self.panel.frames.value(),
                                    "device": self.panel.device.currentText() or "cpu",
                                    "pull_order": self.order}
        if self.material_key == MATERIAL_FILE and self.material_path is not None:
            settings["material"] = str(self.material_path)
        elif self.material_key == MATERIAL_SHIPPED:
            settings["material"] = MATERIAL_SHIPPED
        return {"simulate": simulate_ui(self.pull.grippers, self.source, settings,
                                        m_per_px=self.m_per_px)}

    def apply_ui_state(self, ui: Any) -> list[str]:
        """The inverse of :meth:`ui_state`; damaged entries are dropped with a reason."""
        clean, problems = clean_simulate_ui(ui, m_per_px=self.m_per_px)
        if not clean:
            return problems
        shape = self._photo_shape()
        specs = clean.get("grippers", [])
        if shape is not None:
            inside = [g for g in specs if 0 <= g.x < shape[1] and 0 <= g.y < shape[0]]
            if len(inside) < len(specs):
                problems.append(f"ui.simulate.grippers: {len(specs) - len(inside)} outside the "
                                "photo were dropped")
            specs = inside
        self.pull.reset(specs)
        if "particles" in clean:
            self.panel.particles.setValue(clean["particles"])
        if "frames" in clean:
            self.panel.frames.setValue(min(clean["frames"], self.panel.frames.maximum()))
        if "pull_order" in clean:
            self.set_order(clean["pull_order"])
        if "device" in clean:
            self._pending_device = clean["device"]
            if self.panel.device.findText(clean["device"]) >= 0:
                self.panel.device.setCurrentText(clean["device"])
        if clean.get("material") == MATERIAL_SHIPPED:
            self._material_chosen(MATERIAL_SHIPPED)
        elif "material" in clean and not self.set_material_file(Path(clean["material"]),
                                                                 quiet=True):
            problems.append(f"ui.simulate.material: {clean['material']} is missing or not valid "
                            "parameters; the defaults are used")
        self.set_source(clean.get("pull_source", "user" if specs else "inferred"))
        return problems

    # ------------------------------------------------------------------ background

    def run_quietly(self, name: str, fn: Callable[[], Any], on_done: Callable[[Any], None],
                    on_error: Callable[[str], None] | None = None) -> Task:
        """``fn()`` in a worker with no progress or message; ``on_done(result)`` (or
        ``on_error(message)``) follows on the UI thread."""
        def connect(task: Task) -> None:
            task.signals.finished.connect(on_done)
            if on_error is not None:
                task.signals.failed.connect(lambda message, _details: on_error(message))
            else:
                task.signals.failed.connect(lambda message, _details: on_done((False, message)))

        return self.tasks.runner.start(name, lambda _p, _c: fn(), connect)

    def shutdown(self) -> None:
        """The window closes: stop the simulation, the player and VTK."""
        self.alive = False
        self._relay = None
        self._infer_timer.stop()
        if self.task is not None:
            self.task.cancel()
        self.viewer.set_playing(False)
        self.viewer.mesh.close_plotter()
