"""The simulation driver and its output folder, on a small synthetic photo pair:
files, determinism, inferred pulls, bad input, cancellation from a worker thread,
and the ``woolview simulate`` command."""

import csv
import json
import threading

import numpy as np
import pytest
from helpers import sim_device, striped_fleece_pair

pytest.importorskip("warp")

from woolview.core.errors import Cancelled, ConfigError  # noqa: E402
from woolview.core.progress import CancelToken  # noqa: E402
from woolview.io.images import save_image  # noqa: E402
from woolview.physics import (  # noqa: E402
    RegistrationArrays,
    SimulationError,
    build_body,
    parse_pull,
    run_simulation,
    simulate,
    simulation_errors,
)
from woolview.physics.render import particle_mask  # noqa: E402

MM_PER_PX = 2.0
PULL = {"grippers": [{"position": [320, 120], "radius": 14, "direction": [1, 0],
                      "speed": 0.3, "duration": 0.3}]}
SMALL = {"particles": 1500, "frames": 3, "mm_per_px": MM_PER_PX, "clusters": 30,
         "device": sim_device()}
FAST = {"solver": {"hold_time": 0.05}}


synthetic_pair = striped_fleece_pair


@pytest.fixture(scope="module")
def pair_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("pair")
    before, after, inside, cut = synthetic_pair()
    save_image(folder / "before.png", before)
    save_image(folder / "after.png", after)
    (folder / "pull.json").write_text(json.dumps(PULL))
    return folder, inside, cut


@pytest.fixture(scope="module")
def full_run(pair_files, tmp_path_factory):
    folder, _, _ = pair_files
    out = tmp_path_factory.mktemp("out")
    seen = []
    res = run_simulation(folder / "before.png", folder / "after.png", out, pull=folder / "pull.json",
                         params=FAST, progress=lambda s, f: seen.append((s, f)), **SMALL)
    return out, res, seen


def test_every_output_is_written(full_run, pair_files):
    import imageio.v3 as iio
    import trimesh

    out, res, seen = full_run
    _, inside, _ = pair_files
    frames = sorted((out / "frames").glob("frame_*.png"))
    assert len(frames) == SMALL["frames"] + 1
    assert iio.imread(frames[-1]).shape[2] == 3
    assert iio.imread(out / "animation.gif", index=None).shape[0] == SMALL["frames"] + 1
    rep = json.loads((out / "report.json").read_text())
    assert rep["simulation"]["substeps"] > 100 and rep["simulation"]["particles"] > 1400
    assert rep["pull"]["source"] == "user" and rep["files"]["mesh_deformed"] == "mesh_deformed.ply"
    assert 0.0 <= rep["errors"]["pixel_similarity"] <= 1.0
    with open(out / "tracks.csv") as fh:
        rows = list(csv.DictReader(fh))
    tracks = np.load(out / "tracks.npz")
    points = tracks["rest_xy"].shape[0]
    assert len(rows) == points * (SMALL["frames"] + 1) and points > 100
    assert tracks["xy"].shape == (SMALL["frames"] + 1, points, 2)
    # the grippers pulled the right cap to the right; the far left stayed put
    moved = tracks["final_xy"] - tracks["rest_xy"]
    right = tracks["rest_xy"][:, 0] > 300
    left = tracks["rest_xy"][:, 0] < 100
    assert moved[right, 0].mean() > 10.0
    # table friction holds the far side: it is dragged a little, not pulled along
    assert np.median(np.abs(moved[left, 0])) < 0.2 * np.median(moved[right, 0])
    dmg = np.load(out / "damage.npz")["damage"]
    assert dmg.shape == inside.shape
    assert np.all(np.isnan(dmg[~inside & ~np.isfinite(dmg)]))
    fin = dmg[np.isfinite(dmg)]
    assert fin.min() >= 0.0 and fin.max() <= 1.0
    parts = np.load(out / "particles.npz")
    assert parts["positions_m"].shape[0] == SMALL["frames"] + 1
    rest = trimesh.load(out / "mesh_rest.ply")
    deformed = trimesh.load(out / "mesh_deformed.ply")
    assert rest.is_watertight and len(deformed.faces) > 0.5 * len(rest.faces)
    assert deformed.bounds[1][0] > rest.bounds[1][0]  # stretched to the right
    stages = [s for s, _ in seen]
    assert stages[0] == "scene" and "simulate" in stages and stages[-1] == "write"
    sim = [f for s, f in seen if s == "simulate"]
    assert sim == sorted(sim) and sim[-1] == 1.0
    assert res["files"]["report"] == out / "report.json"


def test_same_seed_same_result(pair_files, tmp_path):
    folder, _, _ = pair_files
    runs = []
    for name, seed in (("a", 1), ("b", 1), ("c", 2)):
        run_simulation(folder / "before.png", folder / "after.png", tmp_path / name,
                       pull=PULL, params=FAST, seed=seed, animation=False,
                       **{**SMALL, "frames": 1})
        runs.append(np.load(tmp_path / name / "particles.npz"))
    assert np.array_equal(runs[0]["positions_m"], runs[1]["positions_m"])
    assert np.array_equal(runs[0]["damage"], runs[1]["damage"])
    assert runs[0]["positions_m"].shape != runs[2]["positions_m"].shape or not np.array_equal(
        runs[0]["positions_m"], runs[2]["positions_m"])


def test_pull_inferred_from_a_registration(pair_files, tmp_path):
    folder, inside, cut = pair_files
    ys, xs = np.mgrid[10:230:5, 40:280:5]
    b = np.column_stack([xs.ravel(), ys.ravel()]).astype(float)
    b = b[inside[b[:, 1].astype(int), b[:, 0].astype(int)]]
    a = b + np.where(b[:, :1] > 240, [6.0, 0.0], [0.0, 0.0])  # the edge was dragged right
    reg = RegistrationArrays(cut, inside, inside & ~cut, b, a)
    res = run_simulation(folder / "before.png", folder / "after.png", tmp_path / "auto",
                         pull="auto", registration=reg, params=FAST, animation=False, **SMALL)
    pull = json.loads((tmp_path / "auto" / "pull.json").read_text())
    assert pull["source"] == "inferred" and pull["notes"]["grippers"][0]["direction_from"] == "matches"
    g = pull["grippers"][0]
    assert g["position"][0] > 280 and g["direction"][0] > 0.99
    errors = res["report"]["errors"]
    assert errors["correspondence_rmse"] >= 0.0 and 0.0 < errors["mask_iou"] <= 1.0


def test_bad_input_is_a_clear_error(pair_files, tmp_path):
    folder, _, _ = pair_files
    b, a = folder / "before.png", folder / "after.png"
    kw = {**SMALL, "animation": False, "params": FAST}
    with pytest.raises(ConfigError, match="youngs_modulus"):
        run_simulation(b, a, tmp_path / "x", pull=PULL, **{**kw, "params": {"youngs_modulus": -1}})
    outside = {"grippers": [{**PULL["grippers"][0], "position": [400, 120]}]}
    with pytest.raises(ConfigError, match="outside the 360x240 photo"):
        run_simulation(b, a, tmp_path / "x", pull=outside, **kw)
    background = {"grippers": [{**PULL["grippers"][0], "position": [5, 5]}]}
    with pytest.raises(ConfigError, match="holds no wool"):
        run_simulation(b, a, tmp_path / "x", pull=background, **kw)
    g = PULL["grippers"][0]
    crossing = {"grippers": [{**g, "position": [200, 120]},
                             {**g, "position": [300, 120], "direction": [-1, 0]}]}
    with pytest.raises(ConfigError, match="grippers 1 and 2 come within one simulation cell"):
        run_simulation(b, a, tmp_path / "x", pull=crossing, **kw)
    # the same two in turn: the first lets go before the second takes hold
    turns = {"grippers": [{**g, "position": [200, 120], "release": g["duration"]},
                          {**g, "position": [300, 120], "direction": [-1, 0],
                           "start": g["duration"]}]}
    res = run_simulation(b, a, tmp_path / "turns", pull=turns, **{**kw, "frames": 1})
    assert res["report"]["simulation"]["simulated_seconds"] == pytest.approx(
        2 * g["duration"] + FAST["solver"]["hold_time"])
    with pytest.raises(ConfigError, match="needs a registration"):
        run_simulation(b, a, tmp_path / "x", pull="auto", **kw)
    with pytest.raises(SimulationError, match="became unstable"):
        run_simulation(b, a, tmp_path / "x", pull=PULL,
                       **{**kw, "params": {"solver": {"dt": 0.004, "hold_time": 0.0}}})
    assert not (tmp_path / "x" / "report.json").exists()


def test_errors_of_a_perfect_simulation_are_zero():
    before, _, inside, _ = synthetic_pair()
    body = build_body(before, inside, particles=800, mm_per_px=MM_PER_PX, n_clusters=10)
    pull = parse_pull({**PULL["grippers"][0], "speed": 0.05, "duration": 0.05})
    res = simulate(body, pull, frames=1, track_px=body.rest_px[:50], device=sim_device())
    final = res.positions_px(-1)
    spacing = body.spacing / body.m_per_px
    errors = simulation_errors(res, after_mask=particle_mask(final, inside.shape, radius_px=spacing),
                               before_xy=body.rest_px[:50], after_xy=final[:50], spacing_px=spacing)
    assert errors["pixel_similarity"] == 1.0 and errors["mask_iou"] == 1.0
    assert errors["correspondence_mse"] == 0.0
    before_xy, after_xy = res.correspondences(max_damage=1.0)
    assert before_xy.shape == after_xy.shape == (len(body), 2)
    assert np.allclose(res.final_tracks_px(), final[res.track_index])


def test_worker_thread_cancels_cleanly(pair_files, tmp_path):
    folder, _, _ = pair_files
    token = CancelToken()
    started = threading.Event()
    outcome = {}

    def progress(stage, fraction):
        if stage == "simulate":
            started.set()

    def work():
        try:
            run_simulation(folder / "before.png", folder / "after.png", tmp_path / "c", pull=PULL,
                           params={"solver": {"hold_time": 2.0}}, progress=progress,
                           cancel=token, **{**SMALL, "frames": 50})
            outcome["result"] = "finished"
        except Cancelled as exc:
            outcome["result"] = exc

    worker = threading.Thread(target=work)
    worker.start()
    assert started.wait(60)
    token.cancel()
    worker.join(60)
    assert not worker.is_alive()
    assert isinstance(outcome["result"], Cancelled)
    assert not (tmp_path / "c" / "report.json").exists()


def test_cli_simulate(pair_files, tmp_path):
    from typer.main import get_command
    from typer.testing import CliRunner

    from woolview.cli import app

    if "simulate" not in get_command(app).commands:
        pytest.skip("woolview simulate is not wired into woolview/cli.py yet")
    folder, _, _ = pair_files
    params = tmp_path / "p.json"
    params.write_text(json.dumps(FAST))
    result = CliRunner().invoke(app, [
        "simulate", str(folder / "before.png"), str(folder / "after.png"), "-o", str(tmp_path / "cli"),
        "--particles", "1500", "--device", sim_device(), "--params", str(params),
        "--pull", str(folder / "pull.json"), "--frames", "2"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "cli" / "report.json").exists()
    bad = CliRunner().invoke(app, [
        "simulate", str(folder / "before.png"), str(folder / "after.png"), "-o", str(tmp_path / "bad"),
        "--pull", str(tmp_path / "missing.json")])
    assert bad.exit_code != 0 and "not found" in bad.output


def test_frames_stream_as_the_run_goes(pair_files):
    """on_frame sees every recorded frame, in order, equal to the result's frames."""
    from woolview.io import load_image
    from woolview.physics import build_body, load_pull, simulate
    from woolview.physics.material import parse_params

    folder, inside, _ = pair_files
    params = parse_params(FAST)
    body = build_body(load_image(folder / "before.png"), inside, particles=SMALL["particles"],
                      n_clusters=SMALL["clusters"], mm_per_px=MM_PER_PX, seed=0)
    seen = []
    res = simulate(body, load_pull(folder / "pull.json"), material=params.material,
                   solver=params.solver, frames=3, device=sim_device(),
                   on_frame=lambda k, t, p, d: seen.append((k, t, p, d)))
    assert [k for k, *_ in seen] == [0, 1, 2, 3]
    for k, t, p, d in seen:
        assert t == res.times[k]
        np.testing.assert_array_equal(p, res.positions[k])
        np.testing.assert_array_equal(d, res.damage[k])


def test_a_cancelled_write_leaves_the_folder_marked_incomplete(pair_files, tmp_path):
    """write_simulation drops an old report.json first, writes the new one last and keeps
    INCOMPLETE.txt until then: a cancelled write is visibly incomplete."""
    from woolview.core.errors import Cancelled
    from woolview.io import load_pair
    from woolview.physics import build_body, load_pull, simulate, write_simulation
    from woolview.physics.driver import INCOMPLETE
    from woolview.physics.material import parse_params

    folder, inside, _ = pair_files
    pair = load_pair(folder / "before.png", folder / "after.png")
    params = parse_params(FAST)
    body = build_body(pair.before, inside, particles=SMALL["particles"],
                      n_clusters=SMALL["clusters"], mm_per_px=MM_PER_PX, seed=0)
    pull = load_pull(folder / "pull.json")
    res = simulate(body, pull, material=params.material, solver=params.solver, frames=3,
                   device=sim_device())
    out = tmp_path / "sim"
    done = write_simulation(out, res, body, pull, params, pair, inside, inside)
    assert (out / "report.json").exists() and not (out / INCOMPLETE).exists()
    with np.load(done["files"]["particles"]) as written:
        np.testing.assert_array_equal(written["positions_m"], res.positions)
    calls = []

    def stop_after_a_frame() -> bool:
        calls.append(1)
        return len(calls) > 1

    with pytest.raises(Cancelled):
        write_simulation(out, res, body, pull, params, pair, inside, inside,
                         cancel=stop_after_a_frame)
    assert (out / INCOMPLETE).exists() and not (out / "report.json").exists()
