"""The fracture simulation in the app (issue 10, "Use it"): grippers placed and aimed
with the mouse on the before view (undo, redo, saved with the project, exported as a
pull JSON that ``woolview simulate --pull`` reads), a simulation in the worker while
the GUI keeps ticking, its frames, damage layer and 3D render, Cancel mid-run, the
inferred pull, and bad parameters as one-line messages. Small synthetic scenes on
the CPU, as the physics tests use."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from helpers import striped_fleece_pair

pytest.importorskip("pytestqt")
pytest.importorskip("warp")

from PySide6.QtCore import QPoint, Qt, QTimer  # noqa: E402

from tests.test_app_helpers import (  # noqa: E402,F401
    _state_dir,
    click,
    drag,
    opened_with_result,
    window,
)
from woolview.app.pull_edit import ReplaceGrippers  # noqa: E402
from woolview.app.pull_fields import (  # noqa: E402
    GripperSpec,
    clean_simulate_ui,
    simulate_ui,
    specs_from_pull,
)
from woolview.app.simulate_jobs import (  # noqa: E402
    SimulationInputs,
    SimulationSettings,
    damage_layer,
    particle_picture,
    simulate_pull,
)
from woolview.io.images import save_image  # noqa: E402
from woolview.physics import RegistrationArrays, infer_pull, load_pull, parse_params  # noqa: E402

FAST = {"solver": {"hold_time": 0.05}}
SMALL = {"particles": 1500, "frames": 4}
PULL_RIGHT = GripperSpec(300.0, 120.0, 16.0, 40.0, 0.0)
"""On the synthetic fleece's right cap, pulling it 40 px to the right."""


def synthetic_pair(shape=(240, 360), seed=0):
    """The physics tests' striped fleece pair: ``before, after, inside``."""
    return striped_fleece_pair(shape, seed)[:3]


@pytest.fixture(scope="module")
def pair_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("simpair")
    before, after, _ = synthetic_pair()
    save_image(folder / "before.png", before)
    save_image(folder / "after.png", after)
    for name, params in (("fast.json", FAST), ("slow.json", {"solver": {"hold_time": 3.0}}),
                         ("negative.json", {"material": {"youngs_modulus": -1.0}}),
                         ("unstable.json", {"solver": {"dt": 0.004, "hold_time": 0.0}})):
        (folder / name).write_text(json.dumps(params))
    return folder


def open_synthetic(qtbot, w, folder):
    assert w.open_pair(folder / "before.png", folder / "after.png", name="synthetic")
    w.docks["simulate"].raise_()
    qtbot.wait(30)


def use_params(w, path):
    """Choose "From file…" in the material box and answer the dialog with ``path``."""
    w.prompts.choose_open_file = lambda *a: path
    box = w.simulate_panel.material
    i = box.findData("file")
    box.setCurrentIndex(i)
    box.activated.emit(i)


def set_pull(w, *specs):
    w.model.undo.push(ReplaceGrippers(w.simulation.pull, list(specs), "test pull"))


def simulate_and_wait(qtbot, w, timeout=90000) -> str:
    with qtbot.waitSignal(w.taskFinished, timeout=timeout,
                          check_params_cb=lambda name, how: name == "simulate") as sig:
        qtbot.mouseClick(w.simulate_panel.simulate_button, Qt.MouseButton.LeftButton)
    return sig.args[1]


def drag_with(qtbot, w, x, y, dx, dy, modifier=Qt.KeyboardModifier.NoModifier, steps=6):
    """Press on before-photo point ``(x, y)``, move ``(dx, dy)`` screen px, release."""
    v = w.before_view
    vp = v.graphics.viewport()
    start = v.widget_pos(x, y)
    qtbot.mousePress(vp, Qt.MouseButton.LeftButton, modifier, start)
    for k in range(1, steps + 1):
        qtbot.mouseMove(vp, start + QPoint(round(dx * k / steps), round(dy * k / steps)))
    qtbot.mouseRelease(vp, Qt.MouseButton.LeftButton, modifier, start + QPoint(dx, dy))


def one_line(messages):
    return all("\n" not in text and not text.startswith("Unexpected") for _, text in messages)


# --- grippers with the mouse -----------------------------------------------------


def test_grippers_placed_aimed_moved_with_the_mouse_undo_save_export(qtbot, window, pair_dir,
                                                                       tmp_path):
    w = window
    open_synthetic(qtbot, w, pair_dir)
    sim, stack = w.simulation, w.model.undo
    qtbot.keyClick(w, Qt.Key.Key_G)
    assert w.tools.mode == "grippers" and sim.source == "user"
    px = w.before_view.vb.viewPixelSize()[0]  # image px per screen px
    click(qtbot, w, "before", 300, 100)
    assert len(sim.pull) == 1 and not sim.pull.grippers[0].aimed
    g = sim.pull.grippers[0]
    assert (g.x, g.y) == pytest.approx((300, 100), abs=2 * px + 1)
    drag(qtbot, w, "before", g.x, g.y, 60, 0)  # from the gripper: aims it right
    g = sim.pull.grippers[0]
    assert g.aimed and g.dx == pytest.approx(60 * px, abs=2 * px + 1) and abs(g.dy) < 2 * px + 1
    click(qtbot, w, "before", 120, 160)
    drag(qtbot, w, "before", 120, 160, -40, 30)  # gripper 2 pulls down-left
    a, b = sim.pull.grippers
    assert b.dx < 0 < b.dy and len(sim.layer.heads) == 2  # two arrows drawn
    # the tip of gripper 1's arrow: dragging it lengthens the pull
    drag(qtbot, w, "before", *a.end, 30, 0)
    a2 = sim.pull.grippers[0]
    assert a2.dx == pytest.approx(a.dx + 30 * px, abs=2 * px + 1) and (a2.x, a2.y) == (a.x, a.y)
    # Shift + drag moves it, arrow and all
    drag_with(qtbot, w, a2.x, a2.y, 0, -25, Qt.KeyboardModifier.ShiftModifier)
    a3 = sim.pull.grippers[0]
    assert a3.y == pytest.approx(a2.y - 25 * px, abs=2 * px + 1) and a3.dx == a2.dx
    assert stack.undoText() == "Move gripper 1"
    stack.undo()
    assert sim.pull.grippers[0] == a2
    stack.undo()
    assert sim.pull.grippers[0] == a
    stack.redo()
    stack.redo()
    assert sim.pull.grippers[0] == a3
    # the radius box resizes the selected gripper: one undo for many steps
    click(qtbot, w, "before", a3.x, a3.y)
    assert sim.pull.selected == 0
    for r in (20, 22, 24):
        w.simulate_panel.radius.setValue(r)
    assert sim.pull.grippers[0].radius == 24
    stack.undo()
    assert sim.pull.grippers[0].radius == a3.radius
    stack.redo()
    # Del deletes the selected gripper; undo brings it back
    qtbot.keyClick(w, Qt.Key.Key_Delete)
    assert len(sim.pull) == 1 and sim.pull.grippers[0] == b
    stack.undo()
    assert len(sim.pull) == 2 and sim.pull.grippers[0].radius == 24
    specs = list(sim.pull.grippers)

    # exported as a pull JSON, read back as woolview simulate reads it
    pull_file = tmp_path / "pull.json"
    assert sim.export_pull(pull_file)
    pull = load_pull(pull_file)
    assert len(pull.grippers) == 2 and pull.source == "user"
    for p, q in zip(specs_from_pull(pull), specs):
        assert np.allclose([p.x, p.y, p.radius, p.dx, p.dy], [q.x, q.y, q.radius, q.dx, q.dy])
    # the project keeps them
    project = tmp_path / "grippers.woolview"
    assert w.save_project(project)
    assert w.open_project(project)
    sim = w.simulation
    assert sim.source == "user" and len(sim.pull) == 2
    for p, q in zip(sim.pull.grippers, specs):
        assert np.allclose([p.x, p.y, p.radius, p.dx, p.dy], [q.x, q.y, q.radius, q.dx, q.dy])
    assert w.messages == []

    from typer.testing import CliRunner

    from woolview.cli import app

    result = CliRunner().invoke(app, [
        "simulate", str(pair_dir / "before.png"), str(pair_dir / "after.png"),
        "-o", str(tmp_path / "cli"), "--particles", "1200", "--frames", "1", "--device", "cpu",
        "--params", str(pair_dir / "fast.json"), "--pull", str(pull_file), "-q"])
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "cli" / "report.json").read_text())["pull"]["grippers"][1][
        "direction"][0] < 0


# --- a simulation in the worker ----------------------------------------------------


def test_simulate_in_the_worker_frames_damage_cancel_and_export(qtbot, window, pair_dir,
                                                                 tmp_path):
    w = window
    open_synthetic(qtbot, w, pair_dir)
    sim, panel, view = w.simulation, w.simulate_panel, w.simulation_view
    set_pull(w, PULL_RIGHT)
    use_params(w, pair_dir / "fast.json")
    assert sim.params.solver.hold_time == 0.05
    panel.particles.setValue(SMALL["particles"])
    panel.frames.setValue(SMALL["frames"])
    ticks: list[float] = []
    timer = QTimer()
    timer.timeout.connect(lambda: ticks.append(time.perf_counter()))
    timer.start(20)
    t0 = time.perf_counter()
    assert simulate_and_wait(qtbot, w) == "finished"
    seconds = time.perf_counter() - t0
    timer.stop()
    assert w.messages == []
    # the GUI thread kept ticking while the worker simulated
    gaps = np.diff([t0, *ticks])
    assert len(ticks) > 0.2 * seconds / 0.02 and gaps.max() < 1.0, (len(ticks), gaps.max())
    run = sim.run
    assert run is not None and run.num_frames == SMALL["frames"] + 1
    moved = run.result.positions_px(-1) - run.result.rest_px
    held = np.hypot(*(run.result.rest_px - (PULL_RIGHT.x, PULL_RIGHT.y)).T) < PULL_RIGHT.radius
    assert moved[held, 0].mean() > 20.0  # the held wool went right with the gripper
    assert w.simulation_dock.isVisible() and view.slider.maximum() == SMALL["frames"]
    assert panel.export_results.isEnabled() and panel.stage.text().startswith("Done:")

    # the slider shows frame k: its particles, and the damage layer on the before photo
    view.slider.setValue(2)
    expected = particle_picture(run.result.positions_px(2), run.result.damage[2], run.canvas,
                                spacing_px=run.spacing_px)
    assert view.frames.frame == 2 and np.array_equal(view.frames.picture, expected)
    assert not np.array_equal(expected, particle_picture(
        run.result.positions_px(0), run.result.damage[0], run.canvas, spacing_px=run.spacing_px))
    assert sim.damage.isVisible()
    assert np.array_equal(sim.damage.image, damage_layer(run.pixel_index, run.result.damage[2]))
    panel.damage_layer.setChecked(False)
    assert not sim.damage.isVisible()
    panel.damage_layer.setChecked(True)
    assert "Frame 2 / 4" in view.label.text()

    # Cancel mid-run: nothing of the cancelled run is left
    use_params(w, pair_dir / "slow.json")
    panel.frames.setValue(40)
    qtbot.mouseClick(panel.simulate_button, Qt.MouseButton.LeftButton)
    assert sim.running and panel.cancel_button.isEnabled() and not panel.simulate_button.isEnabled()
    qtbot.waitUntil(lambda: "Simulating: frame" in panel.stage.text(), timeout=60000)
    with qtbot.waitSignal(w.taskFinished, timeout=30000,
                          check_params_cb=lambda name, how: name == "simulate") as sig:
        qtbot.mouseClick(panel.cancel_button, Qt.MouseButton.LeftButton)
    assert sig.args[1] == "cancelled"
    assert sim.run is run and view.run is run and view.slider.value() == 2
    assert view.slider.maximum() == SMALL["frames"]
    assert np.array_equal(view.frames.picture, expected)
    assert np.array_equal(sim.damage.image, damage_layer(run.pixel_index, run.result.damage[2]))
    assert panel.simulate_button.isEnabled() and not panel.cancel_button.isEnabled()
    assert panel.stage.text().startswith("Cancelled") and w.messages == []

    # Play runs the frames to the end
    view.slider.setValue(0)
    qtbot.mouseClick(view.play_button, Qt.MouseButton.LeftButton)
    assert view.playing
    qtbot.waitUntil(lambda: not view.playing, timeout=5000)
    assert view.slider.value() == SMALL["frames"]

    # the panel exports the run shown, as woolview simulate writes it
    with qtbot.waitSignal(w.taskFinished, timeout=90000,
                          check_params_cb=lambda name, how: name == "export") as sig:
        sim.export_results(tmp_path / "out")
    assert sig.args[1] == "finished"
    out = tmp_path / "out"
    for name in ("report.json", "mesh_deformed.ply", "damage.png", "pull.json", "animation.gif"):
        assert (out / name).is_file(), name
    assert len(list((out / "frames").glob("frame_*.png"))) == SMALL["frames"] + 1
    assert np.array_equal(np.load(out / "particles.npz")["positions_m"], run.result.positions)
    assert load_pull(out / "pull.json").grippers[0].position == (PULL_RIGHT.x, PULL_RIGHT.y)


def test_the_inferred_pull_comes_from_the_session_registration(qtbot, window, pair_dir,
                                                                tmp_path):
    w = window
    opened_with_result(qtbot, w)
    sim, s = w.simulation, w.model.session
    assert sim.source == "inferred" and sim.inferred is None  # only worked out when asked for
    w.docks["simulate"].raise_()
    qtbot.waitUntil(lambda: sim.inferred is not None, timeout=20000)
    h = s.matches.handles()
    expected = infer_pull(RegistrationArrays(s.result.removed, s.result.before_mask,
                                             s.result.after_mask, h.before_xy, h.after_xy))
    assert sim.inferred == expected and sim.layer.specs == specs_from_pull(expected)
    assert "removed wool" in w.simulate_panel.gripper_info.text()
    assert sim.export_pull(tmp_path / "inferred.json")
    assert load_pull(tmp_path / "inferred.json") == expected
    use_params(w, pair_dir / "fast.json")
    w.simulate_panel.particles.setValue(1200)
    w.simulate_panel.frames.setValue(1)
    assert simulate_and_wait(qtbot, w) == "finished"
    assert sim.run.pull == expected and w.messages == []
    # taken over as grippers to edit (undoable)
    w.simulate_panel.take_over.click()
    assert sim.source == "user" and sim.pull.grippers == specs_from_pull(expected)
    w.model.undo.undo()
    assert len(sim.pull) == 0
    # the pieces one after the other: inferred again, kept with the project
    panel = w.simulate_panel
    assert panel.order.isVisible() is False or panel.order_key == "together"
    sim.set_source("inferred")
    panel.order.setCurrentIndex(panel.order.findData("in_turn"))
    panel.order.activated.emit(panel.order.currentIndex())
    in_turn = infer_pull(RegistrationArrays(s.result.removed, s.result.before_mask,
                                            s.result.after_mask, h.before_xy, h.after_xy),
                         order="in_turn")
    qtbot.waitUntil(lambda: sim.inferred == in_turn, timeout=20000)
    assert sim.order == "in_turn" and sim.settings().pull_order == "in_turn"
    assert w.save_project(tmp_path / "order.woolview") and w.open_project(tmp_path / "order.woolview")
    assert w.simulate_panel.order_key == "in_turn" and w.messages == []


# --- bad input ----------------------------------------------------------------------


def test_bad_parameters_are_one_line_messages_and_the_app_stays_usable(qtbot, window,
                                                                      pair_dir, tmp_path):
    w = window
    open_synthetic(qtbot, w, pair_dir)
    sim, panel = w.simulation, w.simulate_panel
    panel.particles.setValue(1200)
    panel.frames.setValue(1)
    sim.set_source("user")
    qtbot.mouseClick(panel.simulate_button, Qt.MouseButton.LeftButton)  # no grippers
    assert w.messages[-1][0] == "Cannot simulate" and "no grippers" in w.messages[-1][1]
    assert not sim.running

    use_params(w, pair_dir / "negative.json")  # negative stiffness
    assert "youngs_modulus" in w.messages[-1][1] and sim.material_key == "defaults"
    assert panel.material.currentData() == "defaults"

    outside = tmp_path / "outside.json"
    outside.write_text(json.dumps({"grippers": [{"position": [400, 120], "radius": 14,
                                                 "direction": [1, 0]}]}))
    assert not sim.import_pull(outside)
    assert "outside the 360x240 photo" in w.messages[-1][1] and len(sim.pull) == 0

    set_pull(w, GripperSpec(300, 120, 16, 20, 0), GripperSpec(180, 120, 16, 0, 0))
    qtbot.mouseClick(panel.simulate_button, Qt.MouseButton.LeftButton)
    assert "gripper 2 has no pull yet" in w.messages[-1][1]

    set_pull(w, GripperSpec(5, 5, 4, 20, 0))  # on the dark background
    use_params(w, pair_dir / "fast.json")
    assert simulate_and_wait(qtbot, w) == "failed"
    assert w.messages[-1] == ("Simulation failed", w.messages[-1][1])
    assert "holds no wool" in w.messages[-1][1] and panel.stage.text().startswith("Failed")

    set_pull(w, PULL_RIGHT)
    use_params(w, pair_dir / "unstable.json")  # a time step far beyond the stable one
    assert simulate_and_wait(qtbot, w) == "failed"
    assert "unstable" in w.messages[-1][1] or "left the simulation" in w.messages[-1][1]
    assert sim.run is None and not w.simulation_dock.isVisible()

    use_params(w, pair_dir / "fast.json")  # usable again: a good run goes through
    assert simulate_and_wait(qtbot, w) == "finished" and sim.run is not None
    n = len(w.messages)

    dark = tmp_path / "dark"  # dark noise, no fleece: no particles
    dark.mkdir()
    noise = np.random.default_rng(0).normal(10, 3, (120, 160, 3))
    for name in ("before.png", "after.png"):
        save_image(dark / name, np.clip(noise, 0, 255).astype(np.uint8))
    assert w.open_pair(dark / "before.png", dark / "after.png")
    assert w.simulation.run is None and not w.simulation_dock.isVisible()
    set_pull(w, GripperSpec(80, 60, 10, 20, 0))
    assert simulate_and_wait(qtbot, w) == "failed"
    assert len(w.messages) == n + 1 and "fleece" in w.messages[-1][1].lower()
    assert one_line(w.messages)


def test_frames_stream_in_where_the_library_hands_them_over(qtbot, window, pair_dir,
                                                            monkeypatch):
    """``simulate(..., on_frame=...)`` is not in the library yet; where it is, each frame
    shows while the run goes on, and the finished run replaces them."""
    from woolview.physics import driver

    real = driver.simulate

    def streaming(body, pull, *, on_frame=None, **kw):
        res = real(body, pull, **kw)
        for k in range(res.num_frames):
            on_frame(k, float(res.times[k]), res.positions[k].copy(), res.damage[k].copy())
        return res

    monkeypatch.setattr(driver, "simulate", streaming)
    w = window
    open_synthetic(qtbot, w, pair_dir)
    view = w.simulation_view
    shown = []
    real_live = view.show_live
    monkeypatch.setattr(view, "show_live", lambda k, *a: (shown.append((k, view.live)),
                                                           real_live(k, *a)))
    set_pull(w, PULL_RIGHT)
    use_params(w, pair_dir / "fast.json")
    w.simulate_panel.particles.setValue(1200)
    w.simulate_panel.frames.setValue(3)
    assert simulate_and_wait(qtbot, w) == "finished"
    assert shown == [(k, True) for k in range(4)]
    assert not view.live and view.run is w.simulation.run and view.frames.frame == 3


def test_simulate_ui_keeps_good_grippers_and_drops_damaged_ones():
    specs = [PULL_RIGHT, GripperSpec(100, 80, 12)]
    ui = {"simulate": simulate_ui(specs, "user", {"particles": 5000, "frames": 7})}
    clean, problems = clean_simulate_ui(json.loads(json.dumps(ui)))
    assert problems == [] and clean["pull_source"] == "user" and clean["particles"] == 5000
    for p, q in zip(clean["grippers"], specs):
        assert np.allclose([p.x, p.y, p.radius, p.dx, p.dy], [q.x, q.y, q.radius, q.dx, q.dy])
    ui["simulate"]["grippers"][1]["radius"] = "big"
    ui["simulate"]["frames"] = -3
    ui["simulate"]["pull_source"] = "magic"
    ui["simulate"]["pull_order"] = "sideways"
    clean, problems = clean_simulate_ui(ui)
    assert len(clean["grippers"]) == 1 and "frames" not in clean and "pull_source" not in clean
    assert "pull_order" not in clean
    assert len(problems) == 4 and all("ui.simulate" in p for p in problems)
    ui["simulate"]["pull_order"] = "in_turn"
    assert clean_simulate_ui(ui)[0]["pull_order"] == "in_turn"
    assert clean_simulate_ui({"simulate": [1, 2]}) == ({}, ["ui.simulate must be an object"])


def test_a_gripper_that_lets_go_keeps_its_release_through_the_app():
    from dataclasses import replace

    from woolview.app.pull_fields import to_pull_path

    lets_go = replace(PULL_RIGHT, start=0.2, hold=0.5)
    pull = to_pull_path([lets_go, GripperSpec(100, 80, 12, 30.0, 0.0)])
    duration = pull.grippers[0].duration
    assert pull.grippers[0].release == pytest.approx(0.2 + duration + 0.5)
    assert pull.grippers[1].release is None
    back = specs_from_pull(load_pull_json(pull.model_dump_json()))
    assert back[0].hold == pytest.approx(0.5) and back[1].hold is None
    ui = {"simulate": simulate_ui([lets_go], "user", {})}
    clean, problems = clean_simulate_ui(json.loads(json.dumps(ui)))
    assert problems == [] and clean["grippers"][0].hold == pytest.approx(0.5)
    ui["simulate"]["grippers"][0]["release"] = "later"
    clean, problems = clean_simulate_ui(ui)
    assert clean.get("grippers", []) == [] and len(problems) == 1


def load_pull_json(text):
    from woolview.physics import parse_pull

    return parse_pull(json.loads(text))


# --- the 3D view ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_run():
    before, _, inside = synthetic_pair()
    from woolview.app.pull_fields import to_pull_path

    inputs = SimulationInputs(before, inside, None, to_pull_path([PULL_RIGHT]),
                              parse_params(FAST), SimulationSettings(particles=1200, frames=2,
                                                                     clusters=30))
    return simulate_pull(inputs)


def _runner(parent):
    from woolview.app.workers import TaskRunner

    runner = TaskRunner(parent)

    def run(name, fn, done):
        runner.start(name, lambda _p, _c: fn(), lambda t: t.signals.finished.connect(done))
    return runner, run


def test_the_3d_view_renders_the_deformed_mesh_off_screen(qtbot, small_run, monkeypatch):
    from woolview.app.views.mesh_view import MeshView, choose_backend

    monkeypatch.delenv("WOOLVIEW_3D", raising=False)
    assert choose_backend("offscreen") == "offscreen"  # no screen: a picture, never a widget
    assert choose_backend(forced="off") == "none"
    view = MeshView()
    qtbot.addWidget(view)
    runner, run = _runner(view)
    view.set_runner(run)
    view.resize(420, 300)
    view.show()
    with qtbot.waitSignal(view.backendReady, timeout=120000) as sig:
        view.set_run(small_run)
    if sig.args[0] == "none":
        pytest.skip(f"OpenGL cannot start here (also tried under xvfb-run): {view.reason}")
    assert sig.args[0] == "offscreen"
    with qtbot.waitSignal(view.rendered, timeout=30000):
        view.show_frame(2)
    img = view.last_image
    assert img is not None and img.shape[2] == 3 and img.shape[1] >= 300
    assert img.reshape(-1, 3).std(axis=0).max() > 10  # a fleece on the background
    assert not view.picture.pixmap().isNull()
    view.close_plotter()
    runner.wait(10000)


def test_without_opengl_the_3d_view_is_a_message_not_a_crash(qtbot, small_run, monkeypatch):
    from woolview.app.views.mesh_view import MeshView, probe_opengl

    ok, detail = probe_opengl({"__EGL_VENDOR_LIBRARY_FILENAMES": "/nonexistent.json",
                               "DISPLAY": "", "VTK_DEFAULT_OPENGL_WINDOW": "vtkEGLRenderWindow"})
    assert isinstance(ok, bool) and detail  # a crash of the test render stays in its process
    if not ok:
        assert "test render" in detail
    monkeypatch.setenv("WOOLVIEW_3D", "off")
    view = MeshView()
    qtbot.addWidget(view)
    view.set_run(small_run)
    assert view.backend == "none" and "turned off" in view.message.text()
    assert "2D" in view.message.text()
