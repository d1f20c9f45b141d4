"""Sparse vs sparse + dense on every pair of the shared dataset (marker error, edge matches, time).

    python benchmarks/bench_dense.py [DATASET] [--limit N] [--config JSON] [--json OUT]

For each pair, in the same run: the ``sparse`` preset (SIFT + ARAP filter + ARAP
deformation) is the baseline; then :func:`woolview.dense.densify` grows its
inliers and the final ARAP deformation is fitted afresh to sparse + dense
matches with the preset's deformation settings (what the pipeline does). Both
maps are scored against the marker ground truth with
:func:`woolview.eval.markers_error.marker_errors` (removed mask from
:func:`woolview.skirting.removed_mask`), and the matches within 50 px of the
after-fleece edge are counted (:func:`woolview.eval.runner.edge_match_count`).
The dense-stage seconds exclude the sparse registration and the final fit.
A warm-up pair first compiles the numba kernels.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict

import numpy as np
from _common import dataset_path, machine

from woolview.core.config import preset
from woolview.core.types import Matches
from woolview.dense import densify
from woolview.eval.markers_error import marker_errors
from woolview.eval.runner import edge_match_count
from woolview.fitting import fit
from woolview.io import discover_dataset
from woolview.markers import load_marker_truth
from woolview.pipeline import register


def _stats(v: np.ndarray) -> dict[str, float]:
    v = v[np.isfinite(v)]
    if not len(v):
        return {"n": 0, "median": float("nan"), "mean": float("nan"), "p90": float("nan")}
    return {"n": int(len(v)), "median": float(np.median(v)), "mean": float(v.mean()),
            "p90": float(np.percentile(v, 90))}


def _fmt(s: dict[str, float]) -> str:
    return f"{s['median']:6.1f} {s['mean']:6.1f} {s['p90']:6.1f}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--limit", type=int, default=0, help="only the first N pairs")
    ap.add_argument("--config", default="{}", help="dense-stage overrides as JSON, e.g. "
                    '{"grid_step": 8}')
    ap.add_argument("--json", default=None, help="write per-pair results to this file")
    args = ap.parse_args()
    reg_cfg = preset("sparse")
    dense_cfg = preset("dense").with_overrides(
        {f"dense.{k}": v for k, v in json.loads(args.config).items()})
    cfg = dense_cfg.dense
    pairs = [p for p in discover_dataset(dataset_path(args.dataset))
             if p.before_markers is not None and p.after_markers is not None]
    if args.limit:
        pairs = pairs[: args.limit]
    print(f"machine: {machine()}; {len(pairs)} pairs; dense config {cfg.model_dump_json()}")

    t0 = time.perf_counter()
    warm = pairs[0].load()
    r = register(warm, reg_cfg)
    densify(warm, r.before_mask, r.after_mask, r.matches, config=dense_cfg)
    print(f"warm-up: {time.perf_counter() - t0:.1f} s\n")

    head = (f"{'pair':<13}{'moved':>6} | {'sparse med mean p90':>21} | {'dense med mean p90':>21}"
            f" | {'matches':>11} {'added':>6} | {'edge sp->all':>13} | {'dense s':>7}")
    print(head)
    print("-" * len(head))
    rows = []
    moved: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    every: dict[str, list] = defaultdict(list)
    for dp in pairs:
        pair = dp.load()
        gt = load_marker_truth(dp, clean=(pair.before, pair.after))
        r = register(pair, reg_cfg)
        e_sp = marker_errors(r.map_x, r.map_y, r.removed, gt)
        t = time.perf_counter()
        res = densify(pair, r.before_mask, r.after_mask, r.matches, config=dense_cfg)
        dense_s = time.perf_counter() - t
        allm = Matches.concatenate([r.matches, res.matches])
        final = fit(pair, allm, dense_cfg, masks=(r.before_mask, r.after_mask))
        e_dn = marker_errors(final.map_x, final.map_y, final.removed, gt)
        edge_sp = edge_match_count(r.matches, r.after_mask)
        edge_all = edge_match_count(allm, r.after_mask)
        s_sp, s_dn = _stats(e_sp.error[e_sp.moved]), _stats(e_dn.error[e_dn.moved])
        for name, e in (("sparse", e_sp), ("dense", e_dn)):
            moved[name][dp.fleece].append(e.error[e.moved])
            every[name].append(e.error)
        rows.append({
            "pair": dp.name, "moved_markers": s_sp["n"], "sparse_moved": s_sp,
            "dense_moved": s_dn, "sparse_matches": len(r.matches), "dense_added": res.accepted,
            "dense_pruned": res.pruned, "dense_points": res.points,
            "edge_sparse": edge_sp, "edge_all": edge_all, "dense_seconds": dense_s,
            "sparse_seconds": sum(r.timings.values()), "dense_timings": res.timings,
        })
        print(f"{dp.name:<13}{s_sp['n']:>6} | {_fmt(s_sp):>21} | {_fmt(s_dn):>21} | "
              f"{len(r.matches):>5}+{res.accepted:<5} {res.pruned:>6} | "
              f"{edge_sp:>5} -> {edge_all:<5} | {dense_s:7.2f}", flush=True)

    print("\nmoved markers (true displacement > 20 px), pooled per fleece: median mean p90, px")
    for fleece in sorted(moved["sparse"]):
        sp = _stats(np.concatenate(moved["sparse"][fleece]))
        dn = _stats(np.concatenate(moved["dense"][fleece]))
        print(f"  {fleece:<10} n={sp['n']:<4} sparse {_fmt(sp)}   dense {_fmt(dn)}")
    pooled = {}
    for name in ("sparse", "dense"):
        pooled[name] = {
            "moved": _stats(np.concatenate([v for f in moved[name].values() for v in f])),
            "all": _stats(np.concatenate(every[name])),
        }
    for name in ("sparse", "dense"):
        p = pooled[name]
        print(f"POOLED {name:<6} moved n={p['moved']['n']}: median {p['moved']['median']:.1f}"
              f"  mean {p['moved']['mean']:.1f}  p90 {p['moved']['p90']:.1f}   | all markers"
              f" n={p['all']['n']}: median {p['all']['median']:.1f}  p90 {p['all']['p90']:.1f}")
    edge = np.array([[r["edge_sparse"], r["edge_all"]] for r in rows], float)
    secs = np.array([r["dense_seconds"] for r in rows])
    print(f"edge matches (<= 50 px of the after edge), median per pair: sparse {np.median(edge[:, 0]):.0f}"
          f", sparse + dense {np.median(edge[:, 1]):.0f}")
    print(f"dense stage seconds: median {np.median(secs):.2f}, max {secs.max():.2f}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"machine": machine(), "config": json.loads(cfg.model_dump_json()),
                       "pairs": rows, "pooled": pooled}, fh, indent=2)


if __name__ == "__main__":
    main()
