"""Interactive ARAP re-solve after moving one handle, on a real 2464x1028 pair.

    python benchmarks/bench_arap_resolve.py [DATASET]

Registers one pair with the ``sparse`` preset, then drags one handle by 5-40 px
twenty times and times (a) the warm-started re-solve of the prefactorised
system, (b) that plus the full-resolution dense map, against the baseline of a
from-scratch fit (mesh, assembly, factorisation, cold solve) in the same run.
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np
from _common import dataset_path, machine

from woolview.core.config import preset
from woolview.deform import fit_arap
from woolview.io import discover_dataset
from woolview.pipeline import register


def main() -> None:
    pairs = discover_dataset(dataset_path(sys.argv[1] if len(sys.argv) > 1 else None))
    dp = pairs[0]
    pair = dp.load()
    cfg = preset("sparse")
    result = register(pair, cfg)
    deform = result.deformation
    kept = result.matches
    dc = cfg.deform
    print(f"machine: {machine()}; pair {dp.name}, {len(kept)} handles, "
          f"mesh {deform.mesh.n_vertices} vertices at {dc.mesh_spacing} px")
    rng = np.random.default_rng(0)
    resolve, with_map, scratch, iters = [], [], [], []
    for _ in range(20):
        targets = kept.after_xy.copy()
        i = rng.integers(len(targets))
        targets[i] += rng.uniform(-40, 40, 2)
        t = time.perf_counter()
        moved = deform.refit(kept.before_xy, targets, iterations=dc.iterations)
        t1 = time.perf_counter()
        moved.dense_map(pair.shape, result.before_mask)
        t2 = time.perf_counter()
        resolve.append(t1 - t)
        with_map.append(t2 - t)
        iters.append(moved.iterations)
    for _ in range(5):
        targets = kept.after_xy.copy()
        t = time.perf_counter()
        fit_arap(kept.before_xy, targets, result.before_mask, spacing=dc.mesh_spacing,
                 handle_weight=dc.handle_weight, iterations=dc.iterations)
        scratch.append(time.perf_counter() - t)
    ms = lambda v: 1000 * statistics.median(v)  # noqa: E731
    print(f"re-solve after moving one handle: median {ms(resolve):.1f} ms "
          f"(max {1000 * max(resolve):.1f} ms, median {statistics.median(iters):.0f} iterations)")
    print(f"re-solve + full-resolution dense map: median {ms(with_map):.1f} ms")
    print(f"baseline, fit from scratch: median {ms(scratch):.1f} ms")


if __name__ == "__main__":
    main()
