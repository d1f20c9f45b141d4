"""Batch registration throughput on the executor, and its scheduling overhead.

    python benchmarks/bench_batch.py [DATASET] [--preset sparse] [--workers 1,2] [--tasks 1000]

1. Pairs per minute on every pair of the dataset: the serial loop (load, register,
   write the register folder, one pair after another in this process: what a batch
   was before the executor; the baseline), ``run_batch`` in this process
   (``--workers 0``), and ``run_batch`` on a LocalCluster of 1 and 2 worker processes.
   Every run writes every pair's folder. A cluster's pairs/min is given over the batch
   alone and over start + batch; "cores busy" is the CPU time of the processes that
   registered (this one, or the workers) over the batch's wall time; "peak MB" their
   largest resident memory (per worker for a cluster).
2. Scheduling overhead per task on trivial tasks (``abs`` of an int): ``map_unordered``
   against a bare ``client.map`` + ``gather`` on the same cluster (the floor Dask sets),
   with woolview's worker saturation (1.0: a task waits at the scheduler until a thread
   is free) and Dask's default (1.1: a second task is handed over early), and in process.

A warm-up registration first compiles the numba kernels (cached on disk, so the
workers load them too).
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import tempfile
import time
from pathlib import Path

from _common import dataset_path, machine

from woolview.batch import pairs_from_source, run_batch
from woolview.core.config import preset
from woolview.executor import DaskExecutor, SerialExecutor
from woolview.io.images import load_pair
from woolview.outputs import save_result
from woolview.pipeline import register


def _cpu_seconds() -> float:
    t = os.times()
    return t.user + t.system


def _peak_mb() -> float:
    """This process's peak resident memory (VmHWM: a spawned worker's own, where
    ``ru_maxrss`` would carry over the peak of the process that started it)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def serial_loop(pairs, out: Path, cfg) -> None:
    for p in pairs:
        pair = load_pair(p.before, p.after, name=p.name)
        save_result(register(pair, cfg), pair, out / p.folder)


def trivial(executor, n: int) -> float:
    t = time.perf_counter()
    got = sum(1 for _ in executor.map_unordered(abs, range(n)))
    assert got == n
    return (time.perf_counter() - t) / n


def bare_dask(executor: DaskExecutor, n: int) -> float:
    client = executor.client
    t = time.perf_counter()
    client.gather(client.map(abs, range(n), pure=False))
    return (time.perf_counter() - t) / n


def spin(n: int) -> int:
    """Pure-Python CPU work: what two cores can do at once, whatever the libraries do."""
    x = 0
    for i in range(n):
        x += i
    return x


def in_process(name, run) -> tuple:
    cpu, t = _cpu_seconds(), time.perf_counter()
    run()
    wall = time.perf_counter() - t
    return name, None, wall, (_cpu_seconds() - cpu) / wall, _peak_mb()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--preset", default="sparse")
    ap.add_argument("--workers", default="1,2", help="local cluster sizes to time")
    ap.add_argument("--tasks", type=int, default=1000, help="trivial tasks per overhead run")
    args = ap.parse_args()
    root = dataset_path(args.dataset)
    pairs = [p for p in pairs_from_source(root) if p.before and p.after]
    cfg = preset(args.preset)
    sizes = [int(s) for s in args.workers.split(",") if s.strip()]
    print(f"machine: {machine()}; {len(pairs)} pairs of {root}; preset {args.preset}")
    t = time.perf_counter()
    register(load_pair(pairs[0].before, pairs[0].after), cfg)
    print(f"warm-up (JIT compile + first run): {time.perf_counter() - t:.2f} s\n")

    scratch = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    rows, overhead, ceiling = [], [], []

    def batch_in_process() -> None:
        s = run_batch(pairs, scratch / "w0", cfg, executor=SerialExecutor())
        assert s["ok"] == len(pairs), s["failures"]

    try:
        rows.append(in_process("serial loop (baseline)",
                               lambda: serial_loop(pairs, scratch / "loop", cfg)))
        rows.append(in_process("run_batch, in process (--workers 0)", batch_in_process))
        for n in sizes:
            label = f"{n} worker{'s' if n > 1 else ''}"
            t = time.perf_counter()
            with DaskExecutor(n_workers=n, threads_per_worker=1) as ex:
                start = time.perf_counter() - t
                cpu0 = sum(ex.client.run(_cpu_seconds).values())
                tb = time.perf_counter()
                s = run_batch(pairs, scratch / f"w{n}", cfg, executor=ex)
                wall = time.perf_counter() - tb
                assert s["ok"] == len(pairs), s["failures"]
                cpu = sum(ex.client.run(_cpu_seconds).values()) - cpu0
                peak = max(ex.client.run(_peak_mb).values())
                rows.append((f"run_batch, LocalCluster of {label}", start, wall, cpu / wall,
                             peak))
                list(ex.map_unordered(spin, [1000] * n))
                tc = time.perf_counter()
                list(ex.map_unordered(spin, [20_000_000] * max(sizes)))
                ceiling.append((label, time.perf_counter() - tc))
                overhead.append((f"LocalCluster, {label}, saturation 1.0",
                                 trivial(ex, args.tasks), bare_dask(ex, args.tasks)))
            with DaskExecutor(n_workers=n, threads_per_worker=1, worker_saturation=1.1) as ex:
                list(ex.map_unordered(abs, range(4 * n)))  # workers warm
                overhead.append((f"LocalCluster, {label}, saturation 1.1",
                                 trivial(ex, args.tasks), bare_dask(ex, args.tasks)))
        overhead.append(("in process (SerialExecutor)", trivial(SerialExecutor(), args.tasks),
                         None))
    finally:
        shutil.rmtree(scratch, ignore_errors=True)

    base = rows[0][2]
    print(f"{'run':<40}{'start s':>8}{'batch s':>9}{'pairs/min':>10}{'incl. start':>12}"
          f"{'vs loop':>9}{'cores busy':>11}{'peak MB':>9}")
    for name, start, wall, busy, peak in rows:
        total = wall + (start or 0.0)
        print(f"{name:<40}{'-' if start is None else f'{start:.2f}':>8}{wall:9.1f}"
              f"{60 * len(pairs) / wall:10.1f}{60 * len(pairs) / total:12.1f}"
              f"{base / wall:8.2f}x{busy:11.2f}{peak:9.0f}")
    if len(ceiling) > 1:
        print(f"\nthe machine's ceiling: {max(sizes)} pure-Python CPU-bound tasks take "
              + ", ".join(f"{t:.1f} s on {label}" for label, t in ceiling)
              + f" ({ceiling[0][1] / ceiling[-1][1]:.2f}x)")
    print(f"\nscheduling overhead per trivial task ({args.tasks} tasks of abs(int)):")
    print(f"{'executor':<40}{'map_unordered ms':>18}{'bare client.map ms':>20}")
    for name, ours, bare in overhead:
        print(f"{name:<40}{1e3 * ours:18.3f}{'-' if bare is None else f'{1e3 * bare:.3f}':>20}")


if __name__ == "__main__":
    main()
