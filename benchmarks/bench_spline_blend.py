"""The spline blend's local thin-plate splines: batched (woolview.deform.local_tps)
against SciPy's ``RBFInterpolator`` loop, on real pairs.

    python benchmarks/bench_spline_blend.py [DATASET] [--pairs fleece00/00,fleece03/02]
                                            [--presets sparse,dense] [--runs 7]

Registers each pair with each preset, keeps the correspondences, model and masks its
final fit blended, then times :func:`woolview.deform.blend_spline` on them twice per
run: with the splines solved in batches, and with ``RBFInterpolator(points, values,
neighbors=32, kernel="thin_plate_spline")`` (what the blend called before), the two
alternating, median of ``--runs``, with NumPy's BLAS on one thread as in a
registration. Prints the spline's points, nodes and distinct neighbourhoods, both
times and the largest difference between the two corrections. Last, in fresh
processes, what importing ``scipy.interpolate`` costs once the fit's modules are
loaded (which the batched splines spare a ``sparse`` registration).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

import numpy as np
from _common import dataset_path, machine

import woolview.deform.spline_blend as spline_blend
from woolview.core.config import preset
from woolview.core.threads import one_blas_thread
from woolview.deform import blend_spline
from woolview.io import discover_dataset
from woolview.pipeline import register

_IMPORT_COST = (
    "import os, time\n"
    "import woolview.filtering, woolview.fitting, woolview.refine.confidence\n"
    "t = os.times(); c = t.user + t.system; w = time.perf_counter()\n"
    "import scipy.interpolate\n"
    "t = os.times(); print(t.user + t.system - c, time.perf_counter() - w)\n"
)


def _scipy_spline(points, values, at, neighbours):
    from scipy.interpolate import RBFInterpolator

    return RBFInterpolator(points, values, neighbors=neighbours,
                           kernel="thin_plate_spline")(at)


def _blend_inputs(pair, config):
    """The arguments of the final fit's ``blend_spline`` call in ``register``."""
    seen = []
    original = spline_blend.blend_spline
    import woolview.fitting as fitting

    def spy(model, p, q, mask, **kwargs):
        seen.append((model, p, q, mask, kwargs))
        return original(model, p, q, mask, **kwargs)

    fitting.blend_spline = spy
    try:
        register(pair, config)
    finally:
        fitting.blend_spline = original
    if not seen:
        raise SystemExit(f"{pair.name}: the {config.preset} fit made no spline blend")
    return seen[-1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--pairs", default="fleece00/00,fleece03/02,fleece04/02")
    ap.add_argument("--presets", default="sparse,dense")
    ap.add_argument("--runs", type=int, default=7)
    args = ap.parse_args()

    by_name = {p.name: p for p in discover_dataset(dataset_path(args.dataset))}
    print(f"machine: {machine()}; median of {args.runs} runs, the two splines alternating\n")
    print("| pair | preset | points | nodes | neighbourhoods | RBFInterpolator ms | batched ms "
          "| speed-up | largest difference px |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    batched = spline_blend.local_thin_plate_spline
    for name in [s.strip() for s in args.pairs.split(",") if s.strip()]:
        if name not in by_name:
            raise SystemExit(f"no pair {name}; the dataset has {', '.join(by_name)}")
        pair = by_name[name].load()
        for preset_name in [s.strip() for s in args.presets.split(",") if s.strip()]:
            model, p, q, mask, kwargs = _blend_inputs(pair, preset(preset_name))
            counted = {}

            def counting(points, values, at, neighbours, _counted=counted):
                from scipy.spatial import KDTree

                _, idx = KDTree(points).query(at, k=neighbours)
                _counted.update(points=len(points), nodes=len(at), sets=len(
                    np.unique(np.sort(idx, axis=1), axis=0)))
                return batched(points, values, at, neighbours)

            times = {"scipy": [], "batched": []}
            out = {}
            with one_blas_thread():
                for warm_up in (counting, _scipy_spline):  # SciPy's import not timed
                    spline_blend.local_thin_plate_spline = warm_up
                    blend_spline(model, p, q, mask, **kwargs)
                for _ in range(args.runs):
                    for label, spline in (("scipy", _scipy_spline), ("batched", batched)):
                        spline_blend.local_thin_plate_spline = spline
                        t0 = time.perf_counter()
                        out[label] = blend_spline(model, p, q, mask, **kwargs)
                        times[label].append(time.perf_counter() - t0)
            spline_blend.local_thin_plate_spline = batched
            diff = float(np.abs(out["scipy"].correction - out["batched"].correction).max())
            a, b = (statistics.median(times[k]) * 1e3 for k in ("scipy", "batched"))
            print(f"| {name} | {preset_name} | {counted.get('points', 0)} | "
                  f"{counted.get('nodes', 0)} | {counted.get('sets', 0)} | {a:.1f} | {b:.1f} | "
                  f"{a / b:.2f}x | {diff:.1e} |", flush=True)

    costs = []
    for _ in range(3):
        line = subprocess.run([sys.executable, "-c", _IMPORT_COST], check=True,
                              capture_output=True, text=True).stdout.split()
        costs.append((float(line[0]), float(line[1])))
    cpu, wall = (statistics.median(c[i] for c in costs) for i in (0, 1))
    print(f"\nimporting scipy.interpolate after the fit's modules (fresh process, median of 3): "
          f"{cpu:.3f} s CPU, {wall:.3f} s wall")


if __name__ == "__main__":
    main()
