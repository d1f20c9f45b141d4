"""The dense stage's windowed descriptor search on one thread against all of numba's.

    python benchmarks/bench_dense_search.py [DATASET] [--pairs fleece00/00,fleece03/02]
                                            [--repeats 3]

Per pair, one ``dense`` registration records every call of the compiled search loop
(:func:`woolview.dense._kernels.window_distances`: the seed search, the growth's
windows and their 1 px refinement) with its arguments. Each call is then run again,
``--repeats`` times, on one numba thread (the baseline: the loop as it ran before it
was shared out) and on all of them, alternating; the figure is the sum over the calls
of each call's fastest run, by call shape. The distances of both are compared to the
bit. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

import numba
import numpy as np
from _common import dataset_path, machine

import woolview.dense.candidates as candidates
from woolview.core.config import preset
from woolview.io.images import load_pair
from woolview.pipeline import preload, register


def _calls(pair) -> list[tuple]:
    loop = candidates._search
    calls: list[tuple] = []

    def record(*args):
        calls.append(args)
        return loop(*args)

    candidates._search = record
    try:
        register(pair, preset("dense"))
    finally:
        candidates._search = loop
    return calls


def _best(args: tuple, threads: int, repeats: int) -> tuple[float, np.ndarray]:
    every = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        best, out = np.inf, None
        for _ in range(repeats):
            t = time.perf_counter()
            out = candidates._search(*args)
            best = min(best, time.perf_counter() - t)
        return best, out
    finally:
        numba.set_num_threads(every)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--pairs", default="fleece00/00,fleece03/02")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    root = dataset_path(a.dataset)
    threads = numba.get_num_threads()
    print(f"{machine()}; numba {numba.__version__}, {threads} threads")
    cfg = preset("dense")
    preload(cfg)
    for name in a.pairs.split(","):
        fleece, stem = name.split("/")
        pair = load_pair(root / fleece / f"{stem}_00.png", root / fleece / f"{stem}_02.png")
        calls = _calls(pair)
        if threads > 1:
            _best(calls[0], threads, 1)  # the thread pool started
        by_shape: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0, 0])
        same = True
        for args in calls:
            one, d1 = _best(args, 1, a.repeats)
            every, dn = _best(args, threads, a.repeats)
            same &= np.array_equal(d1, dn)
            row = by_shape[f"{args[3].shape[0]} points x {args[5].shape[0]} positions"]
            row[0] += one
            row[1] += every
            row[2] += 1
        t1 = sum(r[0] for r in by_shape.values())
        tn = sum(r[1] for r in by_shape.values())
        print(f"\n{name}: {len(calls)} calls, distances {'equal' if same else 'DIFFERENT'}")
        print(f"| calls | shape | 1 thread s | {threads} threads s | speed-up |")
        print("| --- | --- | --- | --- | --- |")
        for shape, (one, every, n) in sorted(by_shape.items(), key=lambda kv: -kv[1][0])[:6]:
            print(f"| {n} | {shape} | {one:.3f} | {every:.3f} | {one / every:.2f}x |")
        print(f"| {len(calls)} | all | {t1:.3f} | {tn:.3f} | {t1 / tn:.2f}x |")


if __name__ == "__main__":
    main()
