"""Per-stage timings of the whole registration on every pair of the shared dataset.

    python benchmarks/bench_register.py [DATASET] [--presets rigid,sparse]

Each pair is timed from loading the two PNGs to the skirting line, for every
preset in the same run (``rigid`` is the baseline). A warm-up registration
first loads what a first call loads (the dense stage's numba loops, OpenCV's and
SciPy's first-use set-up), so the figures are steady-state.
"""

from __future__ import annotations

import argparse
import statistics
import time

from _common import dataset_path, machine

from woolview.core.config import preset
from woolview.io import discover_dataset
from woolview.pipeline import STAGES, register


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--presets", default="rigid,sparse")
    ap.add_argument("--limit", type=int, default=0, help="only the first N pairs")
    args = ap.parse_args()
    presets = args.presets.split(",")
    pairs = discover_dataset(dataset_path(args.dataset))
    if args.limit:
        pairs = pairs[: args.limit]
    print(f"machine: {machine()}; {len(pairs)} pairs; presets {', '.join(presets)}")

    t0 = time.perf_counter()
    register(pairs[0].load(), preset("sparse"))
    print(f"warm-up (JIT compile + first run): {time.perf_counter() - t0:.2f} s\n")

    cols = ["load"] + list(STAGES) + ["total"]
    header = f"{'pair':<14}{'preset':<8}" + "".join(f"{c:>9}" for c in cols) + f"{'kept':>7}"
    print(header)
    print("-" * len(header))
    totals: dict[str, list[float]] = {p: [] for p in presets}
    stage_times: dict[str, dict[str, list[float]]] = {p: {c: [] for c in cols} for p in presets}
    for dp in pairs:
        for name in presets:
            t = time.perf_counter()
            pair = dp.load()
            load_s = time.perf_counter() - t
            result = register(pair, preset(name))
            total = time.perf_counter() - t
            row = {"load": load_s, **result.timings, "total": total}
            for c in cols:
                stage_times[name][c].append(row.get(c, 0.0))
            totals[name].append(total)
            print(
                f"{dp.name:<14}{name:<8}" + "".join(f"{row.get(c, 0.0):9.3f}" for c in cols)
                + f"{int(result.inliers.sum()):7d}"
            )
    print()
    for name in presets:
        med = {c: statistics.median(v) for c, v in stage_times[name].items()}
        print(
            f"{'median':<14}{name:<8}" + "".join(f"{med[c]:9.3f}" for c in cols)
        )
    print()
    for name in presets:
        print(f"{name}: median {statistics.median(totals[name]):.2f} s per pair "
              f"(min {min(totals[name]):.2f}, max {max(totals[name]):.2f}) load to skirting line")


if __name__ == "__main__":
    main()
