"""One ARAP solve on a real pair: this checkout's solver against a baseline commit's.

    python benchmarks/bench_arap_solve.py [DATASET] [--pair fleece00/00] [--baseline REV] [--runs 7]

Registers the pair with the ``sparse`` preset, then builds the ARAP system of its
correspondences on its mesh with the stretch zone of its fit twice: with this
checkout's ``woolview.deform.arap`` and with the baseline commit's copy of that module
(``git show REV:woolview/deform/arap.py``, loaded beside it in the same process), and
times cold solves (affine start, the preset's tolerance), the two solvers alternating,
median of ``--runs``. Also prints the largest vertex difference between the two.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT, dataset_path, machine

from woolview.core.config import preset
from woolview.deform import arap as current
from woolview.deform import model_of
from woolview.io import discover_dataset
from woolview.pipeline import register


def _baseline_module(rev: str):
    source = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:woolview/deform/arap.py"],
                            check=True, capture_output=True, text=True).stdout
    folder = Path(tempfile.mkdtemp(prefix="woolview-bench-arap-"))
    path = folder / "arap.py"
    path.write_text(source)
    name = "woolview.deform._arap_baseline"  # its relative imports resolve in woolview.deform
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--pair", default="fleece00/00")
    ap.add_argument("--baseline", default="4102343")
    ap.add_argument("--runs", type=int, default=7)
    args = ap.parse_args()
    pairs = {p.name: p for p in discover_dataset(dataset_path(args.dataset))}
    if args.pair not in pairs:
        raise SystemExit(f"no pair {args.pair}; the dataset has {', '.join(pairs)}")
    pair = pairs[args.pair].load()
    cfg = preset("sparse")
    result = register(pair, cfg)
    fitted = model_of(result.deformation)  # the ARAP fit under the spline blend
    m = result.correspondences
    baseline = _baseline_module(args.baseline)
    dc = cfg.deform
    solvers = {}
    for name, module in (("baseline", baseline), ("now", current)):
        s = module.build_arap_solver(fitted.mesh, m.before_xy, handle_weight=dc.handle_weight,
                                     allow_scale=dc.allow_scale)
        solvers[name] = s.with_stretch(fitted.solver.stretch)
    print(f"machine: {machine()}; pair {args.pair}: {len(m)} handles, mesh "
          f"{fitted.mesh.n_vertices} vertices, stretch zone "
          f"{0 if fitted.solver.stretch is None else int(fitted.solver.stretch.sum())} vertices; "
          f"baseline {args.baseline}; median of {args.runs}")
    times: dict[str, list[float]] = {name: [] for name in solvers}
    out = {}
    for _ in range(args.runs):
        for name, s in solvers.items():
            t = time.perf_counter()
            out[name] = s.solve(m.after_xy, iterations=dc.iterations, tol=dc.tol)
            times[name].append(time.perf_counter() - t)
    for name in solvers:
        print(f"  {name:8s} cold solve {1e3 * statistics.median(times[name]):7.1f} ms "
              f"({out[name][1]} iterations)")
    speedup = statistics.median(times["baseline"]) / statistics.median(times["now"])
    diff = abs(out["baseline"][0] - out["now"][0]).max()
    print(f"  speed-up {speedup:.2f}x; largest vertex difference {diff:.2e} px")


if __name__ == "__main__":
    main()
