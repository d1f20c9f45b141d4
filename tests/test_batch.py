"""woolview batch: every pair registered on a real Dask LocalCluster or an external
`dask scheduler` + `dask worker`, failures recorded, killed workers' pairs retried,
resume by content hash (a half-written folder is redone), cancel, the CSV pair list."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from woolview.batch import (
    BatchPair,
    config_sha256,
    input_sha256,
    read_pair_list,
    run_batch,
)
from woolview.core.config import preset
from woolview.core.errors import Cancelled, DatasetError
from woolview.core.progress import CancelToken
from woolview.executor import DaskExecutor, SerialExecutor
from woolview.outputs import INCOMPLETE, load_result

pytest.importorskip("distributed")

ROOT = Path(__file__).resolve().parents[1]
GOOD = ["fleece00/00", "fleece01/00", "fleece02/00"]
BAD = "fleece03/00"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """Three synthetic 924 x 386 pairs in the dataset layout, and a fourth whose before
    photo is not an image."""
    from woolview.io import save_image
    from woolview.synthetic import make_sample_pair

    root = tmp_path_factory.mktemp("batch_data")
    for k, seed in enumerate((3, 4, 5)):
        sp = make_sample_pair(seed, size=(924, 386))
        save_image(root / f"fleece{k:02d}" / "00_00.png", sp.before)
        save_image(root / f"fleece{k:02d}" / "00_02.png", sp.after)
    (root / "fleece03").mkdir()
    (root / "fleece03" / "00_00.png").write_bytes(b"\x89PNG this is not an image")
    shutil.copy(root / "fleece00" / "00_02.png", root / "fleece03" / "00_02.png")
    return root


@pytest.fixture(scope="module")
def cluster():
    """A real LocalCluster of two worker processes, started once for the module."""
    with DaskExecutor(n_workers=2, threads_per_worker=1) as ex:
        yield ex


@pytest.fixture(scope="module")
def first_batch(dataset, cluster, tmp_path_factory):
    out = tmp_path_factory.mktemp("batch_out")
    states = []
    summary = run_batch(dataset, out, "sparse", executor=cluster,
                        progress=lambda s: states.append((s.finished, s.running, s.last)))
    return out, summary, states


def _table(out: Path) -> dict[str, dict[str, str]]:
    with open(out / "batch.csv", newline="", encoding="utf-8") as fh:
        return {r["pair"]: r for r in csv.DictReader(fh)}


def test_every_pair_registered_on_a_local_cluster(dataset, cluster, first_batch):
    from woolview.io.images import load_pair
    from woolview.pipeline import register

    out, summary, states = first_batch
    counts = tuple(summary[k] for k in ("ok", "failed", "skipped", "pending"))
    assert counts == (3, 1, 0, 0)
    rows = _table(out)
    assert list(rows) == GOOD + [BAD]  # the pairs' order, not the order they finished in
    workers = set(cluster.client.scheduler_info()["workers"])
    for name in GOOD:
        row = rows[name]
        assert row["status"] == "ok" and float(row["seconds"]) > 0
        assert int(row["kept_matches"]) >= 100 and row["worker"] in workers
        res = load_result(out / name)  # verified against its manifest
        before = dataset / name.split("/")[0] / "00_00.png"
        after = before.with_name("00_02.png")
        made = res.report["batch"]
        assert made["inputs_sha256"] == input_sha256(before, after)
        assert made["config_sha256"] == config_sha256(preset("sparse"))
    # the worker's registration is the one this process makes of the same photos
    pair = load_pair(dataset / "fleece01" / "00_00.png", dataset / "fleece01" / "00_02.png")
    here = register(pair, "sparse")
    arrays = load_result(out / "fleece01/00").arrays
    np.testing.assert_array_equal(arrays["map_x"], here.map_x.astype(np.float32))
    np.testing.assert_array_equal(arrays["removed"], here.removed.astype(np.uint8))
    # a bad photo is that pair's failure, with its message; the batch went on
    assert rows[BAD]["status"] == "failed" and "cannot decode image" in rows[BAD]["error"]
    assert summary["failures"] == [{"pair": BAD, "error": rows[BAD]["error"]}]
    assert not (out / BAD / "manifest.json").exists()
    # progress after each result, at most two running on two workers
    assert [f for f, _, _ in states] == [0, 1, 2, 3, 4]
    assert all(r <= 2 for _, r, _ in states) and states[-1][1] == 0
    assert json.loads((out / "batch_summary.json").read_text())["finished"] is True


def test_resume_skips_finished_pairs_and_redoes_the_rest(dataset, cluster, first_batch,
                                                         tmp_path):
    from woolview.io import load_image, save_image

    data = tmp_path / "data"
    shutil.copytree(dataset, data)
    out = tmp_path / "out"
    shutil.copytree(first_batch[0], out)
    # pairs are matched by the contents of their photos: the copies are the same photos
    (out / "fleece01/00" / INCOMPLETE).write_text("half written")  # a kill mid-write
    # fleece02's after photo: the same picture, other bytes (new content hash)
    photo = data / "fleece02" / "00_02.png"
    img = load_image(photo)
    photo.unlink()
    save_image(photo.with_suffix(".tif"), img)
    s = run_batch(data, out, "sparse", executor=cluster, resume=True)
    rows = _table(out)
    assert rows["fleece00/00"]["status"] == "skipped"  # same photos (copied), same config
    assert rows["fleece01/00"]["status"] == "ok"  # the half-written folder was redone
    assert not (out / "fleece01/00" / INCOMPLETE).exists()
    load_result(out / "fleece01/00")
    assert rows["fleece02/00"]["status"] == "ok"  # other inputs: registered again
    made = load_result(out / "fleece02/00").report["batch"]
    assert made["inputs_sha256"]["after"] == input_sha256(
        data / "fleece02" / "00_00.png", photo.with_suffix(".tif"))["after"]
    assert rows[BAD]["status"] == "failed"  # an unfinished pair is tried again
    assert (s["ok"], s["skipped"], s["failed"]) == (2, 1, 1)
    # another configuration matches no finished folder
    s = run_batch(data, out, "rigid", executor=cluster, resume=True)
    assert (s["ok"], s["skipped"]) == (3, 0)


def test_cancel_stops_the_batch_and_resume_finishes_it(dataset, cluster, tmp_path):
    token = CancelToken()

    def cancel_after_first(state):
        if state.finished:
            token.cancel()

    with pytest.raises(Cancelled):
        run_batch(dataset, tmp_path, "sparse", executor=SerialExecutor(),
                  progress=cancel_after_first, cancel=token)
    rows = _table(tmp_path)  # written when the batch stopped: readable, partial
    assert [r["status"] for r in rows.values()] == ["ok", "pending", "pending", "pending"]
    assert json.loads((tmp_path / "batch_summary.json").read_text())["finished"] is False
    s = run_batch(dataset, tmp_path, "sparse", executor=cluster, resume=True)
    assert (s["skipped"], s["ok"], s["failed"]) == (1, 2, 1)


def test_a_worker_killed_mid_pair_is_retried_and_nothing_is_lost(dataset, cluster, tmp_path):
    client = cluster.client
    killed: dict[str, object] = {}

    def kill_a_worker_registering() -> None:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not killed:
            for addr, tasks in client.call_stack().items():
                running = [str(k) for k in tasks if str(k).startswith("register_pair_task")]
                if running:
                    pid = client.run(os.getpid, workers=[addr])[addr]
                    os.kill(pid, signal.SIGKILL)
                    killed.update(addr=addr, pid=pid, pair=running[0].split("-", 3)[3])
                    return
            time.sleep(0.02)

    killer = threading.Thread(target=kill_a_worker_registering)
    killer.start()
    s = run_batch(dataset, tmp_path, "sparse", executor=cluster)
    killer.join()
    assert killed, "no worker was seen registering a pair"
    rows = _table(tmp_path)
    assert [rows[p]["status"] for p in GOOD] == ["ok"] * 3 and rows[BAD]["status"] == "failed"
    assert killed["pair"] in rows
    assert rows[killed["pair"]]["worker"] != killed["addr"]  # finished by another worker
    if killed["pair"] != BAD:
        load_result(tmp_path / killed["pair"])
    assert (s["ok"], s["failed"], s["pending"]) == (3, 1, 0)
    client.wait_for_workers(2, timeout=60)  # the nanny restarted the killed one


def test_a_killed_batch_resumes_only_what_was_unfinished(dataset, cluster, tmp_path):
    """SIGKILL a `woolview batch` process (its local workers die with it); --resume then
    skips the pairs it finished and redoes the others, half-written ones included."""
    import psutil

    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get(
        "PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-m", "woolview.cli", "batch", str(dataset),
                             "-o", str(out), "--workers", "1", "-q"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if (out / "batch.csv").is_file() and any(
                    r["status"] == "ok" for r in _table(out).values()):
                break
            time.sleep(0.05)
        children = psutil.Process(proc.pid).children(recursive=True)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    _, alive = psutil.wait_procs(children, timeout=15)
    assert not alive, "workers outlived their killed batch"
    before = _table(out)
    done = {p for p, r in before.items() if r["status"] == "ok"}
    assert 1 <= len(done) < 3
    s = run_batch(dataset, out, "sparse", executor=cluster, resume=True)
    after = _table(out)
    assert all(after[p]["status"] == "skipped" for p in done)
    assert all(after[p]["status"] in ("ok", "skipped") for p in GOOD)
    assert s["ok"] == 3 - s["skipped"] and s["skipped"] >= len(done)
    for p in GOOD:
        load_result(out / p)


def test_cli_batch_and_eval_on_a_dask_scheduler_and_worker(dataset, tmp_path):
    """A real `dask scheduler` and `dask worker` on localhost; the batch (from a CSV list)
    and eval reach them with --scheduler, and the worker process registers the pairs."""
    from typer.testing import CliRunner

    from woolview.cli import app

    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get(
        "PYTHONPATH", "")])}
    sched_file = tmp_path / "scheduler.json"
    dask = [sys.executable, "-m", "dask"]
    logs = open(tmp_path / "dask.log", "w")
    procs = [subprocess.Popen([*dask, "scheduler", "--scheduler-file", str(sched_file),
                               "--host", "127.0.0.1", "--port", "0", "--no-dashboard"],
                              env=env, stdout=logs, stderr=subprocess.STDOUT)]
    try:
        deadline = time.monotonic() + 30
        while not sched_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.05)
        address = json.loads(sched_file.read_text())["address"]
        procs.append(subprocess.Popen(
            [*dask, "worker", "--scheduler-file", str(sched_file), "--nworkers", "1",
             "--nthreads", "1", "--no-dashboard", "--name", "external"],
            env=env, stdout=logs, stderr=subprocess.STDOUT))
        from distributed import Client

        with Client(address, set_as_default=False, timeout=30) as c:
            c.wait_for_workers(1, timeout=60)
            worker_addr = next(iter(c.scheduler_info()["workers"]))
        listing = tmp_path / "pairs.csv"
        listing.write_text("before,after,name\n" + "".join(
            f"{dataset / f}/00_00.png,{dataset / f}/00_02.png,shed/{f}\n"
            for f in ("fleece00", "fleece01")) + f"missing.png,{dataset}/fleece00/00_02.png,"
            "shed/missing\n")
        out = tmp_path / "out"
        res = CliRunner().invoke(app, ["batch", str(listing), "-o", str(out), "--preset",
                                       "rigid", "--scheduler", address])
        assert res.exit_code == 0, res.output
        assert f"the Dask cluster at {address}" in res.output
        assert "3 pairs: 2 registered, 1 failed" in res.output
        rows = _table(out)
        assert [r["status"] for r in rows.values()] == ["ok", "ok", "failed"]
        assert {rows[f"shed/{f}"]["worker"] for f in ("fleece00", "fleece01")} == {worker_addr}
        load_result(out / "shed" / "fleece01")
        assert "image" in rows["shed/missing"]["error"]
        # eval takes the same option; its report has every pair x method
        from woolview.io import save_image
        from woolview.synthetic import make_sample_pair

        ev_data = tmp_path / "ev"
        sp = make_sample_pair(6, size=(924, 386))
        for name, img in (("00_00", sp.before), ("00_02", sp.after),
                          ("00_00_markers", sp.before_markers),
                          ("00_02_markers", sp.after_markers)):
            save_image(ev_data / "fleece00" / f"{name}.png", img)
        res = CliRunner().invoke(app, ["eval", str(ev_data), "-o", str(tmp_path / "report"),
                                       "--methods", "identity,rigid", "--no-overlays",
                                       "--scheduler", address])
        assert res.exit_code == 0, res.output
        with open(tmp_path / "report" / "results.csv", newline="") as fh:
            ev_rows = list(csv.DictReader(fh))
        assert [(r["method"], r["ok"]) for r in ev_rows] == [("identity", "True"),
                                                             ("rigid", "True")]
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        logs.close()


def test_cli_batch_errors_are_one_line(tmp_path):
    from typer.testing import CliRunner

    from woolview.cli import app

    run = CliRunner().invoke
    res = run(app, ["batch", str(tmp_path / "nowhere"), "-o", str(tmp_path / "o")])
    assert res.exit_code == 2 and "not found" in res.output
    listing = tmp_path / "pairs.csv"
    listing.write_text("a.png,b.png\n")
    res = run(app, ["batch", str(listing), "-o", str(tmp_path / "o"), "--workers", "-1"])
    assert res.exit_code == 2 and "--workers" in res.output
    res = run(app, ["batch", str(listing), "-o", str(tmp_path / "o"), "--workers", "1",
                    "--scheduler", "tcp://127.0.0.1:9"])
    assert res.exit_code == 2 and "not both" in res.output
    res = run(app, ["batch", str(listing), "-o", str(tmp_path / "o"), "--workers", "0", "-q"])
    assert res.exit_code == 2 and "no pair could be registered" in res.output
    assert _table(tmp_path / "o")["a"]["status"] == "failed"


def test_pair_list_csv(tmp_path):
    (tmp_path / "sub").mkdir()
    listing = tmp_path / "list.csv"
    listing.write_text("before,after\n# a comment\n\nsub/x_00.png, sub/x_02.png\n"
                       f"{tmp_path}/y.png,{tmp_path}/z.png,shed/one\n")
    pairs = read_pair_list(listing)
    assert pairs == [BatchPair("sub/x_00", tmp_path / "sub" / "x_00.png",
                               tmp_path / "sub" / "x_02.png", "sub/x_00"),
                     BatchPair("shed/one", tmp_path / "y.png", tmp_path / "z.png", "shed/one")]
    for text, why in (("a.png,b.png\nx.png,y.png,a\n", "second pair named"),
                      ("a.png\n", "needs the before and the after"),
                      ("a.png,b.png,../up\n", "relative path inside"),
                      ("before,after\n", "holds no pairs")):
        listing.write_text(text)
        with pytest.raises(DatasetError, match=why):
            read_pair_list(listing)
    # two pairs that would write one folder
    with pytest.raises(DatasetError, match="one folder"):
        run_batch([BatchPair("A", None, None, "x"), BatchPair("B", None, None, "X")],
                  tmp_path / "o")
