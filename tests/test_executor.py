"""The executor: in-process and on a real Dask LocalCluster (worker processes), results
streamed as tasks finish, raising tasks recorded once, killed workers' tasks run
elsewhere, GPU-bound workers, cancel; and eval's pairs x methods on one worker equal to
the serial run."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import write_synthetic_dataset

from woolview.core.errors import Cancelled
from woolview.core.progress import CancelToken
from woolview.executor import (
    DaskExecutor,
    ExecutorError,
    SerialExecutor,
    current_cancel,
    default_worker_count,
    failure_message,
    make_executor,
    visible_gpus,
)

pytest.importorskip("distributed")


# tasks: top-level functions, so that the workers unpickle them by reference

def sleep_then_pid(item: tuple[int, float]) -> int:
    time.sleep(item[1])
    return os.getpid()


def note_then_raise(path: str) -> None:
    with open(path, "a", encoding="utf-8") as fh:
        fh.write(f"{os.getpid()}\n")
    raise ValueError(f"bad item {Path(path).name}")


def touch_after(item: tuple[str, float]) -> str:
    time.sleep(item[1])
    Path(item[0]).touch()
    return item[0]


def device_span(seconds: float) -> tuple[str | None, float, float]:
    start = time.monotonic()
    time.sleep(seconds)
    return os.environ.get("CUDA_VISIBLE_DEVICES"), start, time.monotonic()


def reciprocal(x: float) -> float:
    return 1.0 / x


@pytest.fixture(scope="module")
def cluster():
    """A real LocalCluster: two worker processes of one thread, started once."""
    with DaskExecutor(n_workers=2, threads_per_worker=1) as ex:
        yield ex


def _worker_pids(ex: DaskExecutor) -> dict[str, int]:
    return ex.client.run(os.getpid)


# ---------------------------------------------------------------------------
# in this process


def test_serial_executor_keeps_order_records_raises_and_honours_cancel():
    ex = SerialExecutor()
    out = list(ex.map_unordered(reciprocal, [2.0, 0.0, 4.0]))
    assert [item for item, _ in out] == [2.0, 0.0, 4.0]
    assert out[0][1] == 0.5 and out[2][1] == 0.25
    assert isinstance(out[1][1], ZeroDivisionError)
    assert "ZeroDivisionError" in failure_message(out[1][1])
    assert ex.slots == 1 and ex.in_process

    token = CancelToken()
    seen = []

    def cancels_in_first(x):
        seen.append((x, current_cancel()))
        token.cancel()
        return x

    with pytest.raises(Cancelled):
        list(ex.map_unordered(cancels_in_first, [1, 2, 3], cancel=token))
    assert seen == [(1, token)]  # the task saw the caller's token; nothing ran after it
    assert current_cancel() is None

    def raises_cancelled(x):
        raise Cancelled("stop")

    with pytest.raises(Cancelled):
        list(ex.map_unordered(raises_cancelled, [1]))


def test_make_executor_choices_and_machine_sizing(monkeypatch):
    assert isinstance(make_executor(0), SerialExecutor)
    with pytest.raises(ExecutorError, match="0 .*or more"):
        make_executor(-1)
    with pytest.raises(ExecutorError, match="not both"):
        make_executor(2, scheduler="tcp://127.0.0.1:1")
    with pytest.raises(ExecutorError, match="cannot reach the Dask scheduler"):
        DaskExecutor(scheduler="tcp://127.0.0.1:9", connect_timeout=1)
    with pytest.raises(ExecutorError, match="no size"):
        DaskExecutor(n_workers=1, memory_limit="lots")
    cores = len(os.sched_getaffinity(0))
    assert 1 <= default_worker_count(1) <= cores
    assert default_worker_count(cores + 1) == 1
    assert default_worker_count(1, task_bytes=1 << 50) == 1  # memory bounds the count
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "2,3")
    assert visible_gpus() == ["2", "3"]
    for none in ("", "-1"):
        monkeypatch.setenv("CUDA_VISIBLE_DEVICES", none)
        assert visible_gpus() == []


# ---------------------------------------------------------------------------
# a real local cluster


def _thread_settings() -> tuple[str | None, str | None, int]:
    import numba

    return (os.environ.get("OPENCV_FOR_THREADS_NUM"), os.environ.get("NUMBA_NUM_THREADS"),
            numba.get_num_threads())


def test_local_workers_share_the_cores_among_their_thread_pools(cluster):
    """Each of the two workers gets half the cores for OpenCV's and numba's pools (the
    dense search would otherwise start a thread per core in every worker)."""
    from woolview.executor import _cpu_count

    share = max(1, _cpu_count() // 2)
    settings = cluster.client.run(_thread_settings)
    assert sorted(settings.values()) == [(str(share), str(share), share)] * 2


def test_results_stream_back_as_tasks_finish(cluster):
    pids = set(_worker_pids(cluster).values())
    assert cluster.slots == 2 and os.getpid() not in pids
    items = [(0, 1.5)] + [(k, 0.05) for k in range(1, 8)]
    list(cluster.map_unordered(sleep_then_pid, [(0, 0.0)] * 2))  # workers warm
    t0 = time.monotonic()
    order, when = [], {}
    for item, pid in cluster.map_unordered(sleep_then_pid, items, label=lambda it: f"i{it[0]}"):
        order.append(item[0])
        when[item[0]] = time.monotonic() - t0
        assert pid in pids  # run in a worker process, not here
    assert sorted(order) == list(range(8))
    # the slow task came back last; the quick ones, on the other worker, long before
    assert order[-1] == 0
    assert max(when[k] for k in range(1, 8)) < when[0] - 0.5


def test_a_raising_task_is_recorded_once_not_retried(cluster, tmp_path):
    notes = [str(tmp_path / f"task{k}.txt") for k in range(2)]
    out = dict(cluster.map_unordered(note_then_raise, notes))
    for path in notes:
        exc = out[path]
        assert isinstance(exc, ValueError) and str(exc) == f"bad item {Path(path).name}"
        assert len(Path(path).read_text().splitlines()) == 1  # one attempt only
    msg = failure_message(out[notes[0]])
    assert msg.startswith("ValueError: bad item task0.txt (") and "note_then_raise" in msg


def test_a_worker_killed_mid_task_has_the_task_run_elsewhere(cluster):
    """SIGKILL the worker process running a task: the scheduler runs it on another worker
    and every task comes back with a result."""
    client = cluster.client
    killed: dict[str, object] = {}

    def kill_first_running() -> None:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            for addr, tasks in client.call_stack().items():
                running = [k for k in tasks if str(k).endswith("-slow")]
                if running:
                    pid = client.run(os.getpid, workers=[addr])[addr]
                    os.kill(pid, signal.SIGKILL)
                    killed.update(addr=addr, pid=pid, key=str(running[0]))
                    return
            time.sleep(0.02)

    items = [(0, 2.0), (1, 0.3), (2, 0.3), (3, 0.3)]
    killer = threading.Thread(target=kill_first_running)
    killer.start()
    labels = {0: "slow", 1: "quick", 2: "quick", 3: "quick"}
    results = dict(cluster.map_unordered(sleep_then_pid, items,
                                         label=lambda it: labels[it[0]]))
    killer.join()
    assert killed, "no task was seen running to kill"
    assert all(isinstance(v, int) for v in results.values()), results
    assert results[(0, 2.0)] != killed["pid"]  # the killed task finished in another process
    client.wait_for_workers(2, timeout=60)  # the nanny restarted the killed worker


def test_cancel_releases_the_tasks_not_finished(cluster, tmp_path):
    items = [(str(tmp_path / f"done{k}"), 0.4) for k in range(10)]
    token = CancelToken()
    got = []
    with pytest.raises(Cancelled):
        for item, result in cluster.map_unordered(touch_after, items, cancel=token):
            got.append(result)
            token.cancel()
    assert len(got) == 1
    time.sleep(1.0)
    assert len(list(tmp_path.iterdir())) <= 5  # the rest never ran
    assert not any(cluster.client.processing().values())  # nothing left on the workers


def test_gpu_workers_run_one_gpu_task_each():
    """Workers bound to GPUs (here two made-up ones) offer GPU=1 and see only their own
    device; tasks asking for a GPU run there, one per GPU at a time."""
    with DaskExecutor(n_workers=3, gpus=["0", "1"]) as ex:
        assert "2 bound to a GPU each" in ex.describe()
        spans = [r for _, r in ex.map_unordered(device_span, [0.3] * 6,
                                                resources={"GPU": 1})]
        assert {dev for dev, _, _ in spans} == {"0", "1"}
        for dev in ("0", "1"):
            mine = sorted((s, e) for d, s, e in spans if d == dev)
            assert all(b[0] >= a[1] - 1e-3 for a, b in zip(mine, mine[1:]))  # never two at once
        devices = {d for _, (d, _, _) in ex.map_unordered(device_span, [0.0] * 6)}
        assert devices <= {"0", "1", ""}
        assert ex.offers({"GPU": 1}) and not ex.offers({"GPU": 2})
        assert not ex.offers({"TPU": 1}) and SerialExecutor().offers({"TPU": 1})
        with pytest.raises(ExecutorError, match="offers the resources TPU=1"):
            list(ex.map_unordered(device_span, [0.0], resources={"TPU": 1}))


# ---------------------------------------------------------------------------
# eval's pairs x methods


@pytest.fixture(scope="module")
def synthetic_dataset(tmp_path_factory):
    """tests/test_eval.py's dataset: two synthetic 924 x 386 pairs with markers."""
    return write_synthetic_dataset(tmp_path_factory.mktemp("dataset"))


def test_eval_on_one_worker_equals_the_serial_run(synthetic_dataset):
    from woolview.eval.runner import evaluate, results_csv
    from woolview.io import discover_dataset

    pairs = discover_dataset(synthetic_dataset)
    methods = ["identity", "sparse"]
    serial = evaluate(pairs, methods)
    labels = []
    with DaskExecutor(n_workers=1) as one:
        pids = set(one.client.run(os.getpid).values())
        spread = evaluate(pairs, methods, executor=one, progress=lambda t, f: labels.append(t))
        with pytest.raises(ValueError, match="in-process"):
            evaluate(pairs, methods, executor=one, on_output=lambda dp, out: None)

    def without_seconds(ev):
        lines = results_csv(ev).splitlines()
        col = lines[0].split(",").index("seconds")
        return [",".join(c for k, c in enumerate(ln.split(",")) if k != col) for ln in lines]

    assert all(r.ok for r in serial.runs)
    assert without_seconds(spread) == without_seconds(serial)  # same rows, same order
    for a, b in zip(serial.runs, spread.runs):
        np.testing.assert_array_equal(a.markers.error, b.markers.error)
        np.testing.assert_array_equal(a.matches_after_xy if a.matches_after_xy is not None
                                      else np.zeros(0),
                                      b.matches_after_xy if b.matches_after_xy is not None
                                      else np.zeros(0))
    assert list(spread.ground_truth) == list(serial.ground_truth) == [p.name for p in pairs]
    for name, gt in serial.ground_truth.items():
        np.testing.assert_array_equal(gt.before_xy, spread.ground_truth[name].before_xy)
    assert len(labels) == len(pairs) * len(methods) + 1 and labels[-1] == "done"
    assert os.getpid() not in pids


def test_workers_per_gpu_binds_several_workers_to_each_gpu(monkeypatch):
    """make_executor(workers_per_gpu=2) on a machine showing one GPU: two workers bound
    to it, both offering GPU=1, so two GPU tasks share it at a time."""
    from woolview.executor import make_executor

    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "0")
    with make_executor(workers_per_gpu=2) as ex:
        assert "2 bound to a GPU each" in ex.describe()
        spans = [r for _, r in ex.map_unordered(device_span, [0.5] * 2, resources={"GPU": 1})]
        assert {dev for dev, _, _ in spans} == {"0"}
        (s0, e0), (s1, e1) = sorted((s, e) for _, s, e in spans)
        assert s1 < e0  # ran at the same time
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "")
    with pytest.raises(ExecutorError, match="needs a GPU"):
        make_executor(workers_per_gpu=2)
    with pytest.raises(ExecutorError, match="neither"):
        make_executor(0, workers_per_gpu=2)
    with pytest.raises(ExecutorError, match="1 or more"):
        make_executor(workers_per_gpu=0)
