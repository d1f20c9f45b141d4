"""``register()`` called from Python with NumPy's default BLAS threads: one BLAS thread
for the registration (now) against the default threads (the baseline).

    python benchmarks/bench_blas_threads.py [DATASET] [--pair fleece03/02]
                                            [--presets sparse,dense] [--runs 3]

A script or notebook imports NumPy before woolview can set ``OPENBLAS_NUM_THREADS``, so
its BLAS starts a thread per core. ``woolview.pipeline.register`` now runs with one BLAS
thread (:func:`woolview.core.threads.one_blas_thread`); the baseline is the same
registration without that limit (``woolview.pipeline._register``, what ``register`` ran
before). Each run is a fresh interpreter with the BLAS variables removed from its
environment: it loads the pair, registers it once (numba's cache, first calls), then
times a second registration. Baseline and now alternate; the figure is the median.
Also printed: the dense stage's search seconds and whether both maps are the same bits.
Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

from _common import ROOT, dataset_path, machine

_SCRIPT = """
import hashlib, json, sys, time
import numpy as np
from woolview.io.images import load_pair
from woolview.pipeline import _register, preload, register
from woolview.core.config import as_config
before, after, preset, limited = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4] == "1"
pair = load_pair(before, after)
cfg = as_config(preset)
preload(cfg)
run = (lambda: register(pair, cfg)) if limited else (lambda: _register(pair, cfg, None, None))
run()
t = time.perf_counter()
r = run()
seconds = time.perf_counter() - t
digest = hashlib.sha256(np.ascontiguousarray(r.map_x).tobytes()
                        + np.ascontiguousarray(r.map_y).tobytes()).hexdigest()
search = r.stages.get("dense", {}).get("seconds", {}).get("search")
print(json.dumps({"seconds": seconds, "search": search, "digest": digest}))
"""

_BLAS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _run(before: str, after: str, preset: str, limited: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in _BLAS}
    env["PYTHONPATH"] = str(ROOT)
    out = subprocess.run([sys.executable, "-c", _SCRIPT, before, after, preset,
                          "1" if limited else "0"], capture_output=True, text=True, env=env,
                         check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--pair", default="fleece03/02", help="fleeceNN/SS: SS_00.png -> SS_02.png")
    ap.add_argument("--presets", default="sparse,dense")
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args()
    root = dataset_path(a.dataset)
    fleece, stem = a.pair.split("/")
    before, after = str(root / fleece / f"{stem}_00.png"), str(root / fleece / f"{stem}_02.png")
    print(f"{machine()}; {a.pair}, the second register() of a fresh interpreter, "
          f"median of {a.runs}")
    print("| preset | default BLAS threads s | one BLAS thread s | speed-up | dense search s "
          "(default -> one) | maps equal |")
    print("| --- | --- | --- | --- | --- | --- |")
    for preset in a.presets.split(","):
        runs: dict[bool, list[dict]] = {False: [], True: []}
        for _ in range(a.runs):
            for limited in (False, True):
                runs[limited].append(_run(before, after, preset, limited))
        med = {k: statistics.median(r["seconds"] for r in v) for k, v in runs.items()}
        searches = {k: [r["search"] for r in v if r["search"] is not None]
                    for k, v in runs.items()}
        search = (f"{statistics.median(searches[False]):.2f} -> "
                  f"{statistics.median(searches[True]):.2f}" if searches[True] else "-")
        equal = len({r["digest"] for v in runs.values() for r in v}) == 1
        print(f"| {preset} | {med[False]:.2f} | {med[True]:.2f} | "
              f"{med[False] / med[True]:.2f}x | {search} | {'yes' if equal else 'no'} |")


if __name__ == "__main__":
    main()
