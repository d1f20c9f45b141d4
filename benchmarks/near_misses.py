"""What lies near the moved markers a registration misses, and near those it places.

    python benchmarks/near_misses.py OUT --held-out-models lofo/dense_mlp.npz
                                     [--method dense] [--register SPEC] [--as-found]
                                     [--pairs fleece03/01]

Reads ``--method``'s moved markers from a ``woolview eval`` folder (the truth on the
unmarked photos; ``--as-found``: the markers as found) and registers each pair again with
that method's configuration (``--register``: another spec's, e.g. the eval's method as it
was before a preset changed, ``dense:dense.growth_ratio=1``; with ``--held-out-models``,
each fleece's classifier trained without it, as ``eval`` used it; the script says how far
its map is from the eval's at the markers). Printed per group of marker error:

- how many markers have no correspondence within 12 px (and 20 px);
- how many have only wrong ones there: correspondences whose motion differs from the
  marker's true motion by 12 px or more, none closer; and of which origin those are;
- how many have a putative SIFT match within 40 px that the filter pruned and that moved
  as the marker did (within 12 px);
- how far the marker's true after place lies from after wool that no kept before wool
  maps to (where the map left part of the after fleece unclaimed).
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

import numpy as np
from _common import dataset_path, machine, moved_markers_by_pair
from scipy import ndimage as ndi

from woolview.dense import held_out_model_path
from woolview.eval.methods import method_config
from woolview.eval.metrics import sample_map
from woolview.io.dataset import discover_dataset
from woolview.pipeline import register

AGREE_PX = 12.0
"""A correspondence moved as the marker did when their motions differ by less than this."""

GROUPS = ((0.0, 5.0), (5.0, 15.0), (15.0, np.inf))


def _unclaimed_distance(r) -> np.ndarray:
    """Distance of each after pixel to after fleece no kept before pixel maps to."""
    h, w = r.before_mask.shape
    ys, xs = np.nonzero(r.before_mask & ~r.removed)
    ax, ay = np.rint(r.map_x[ys, xs]), np.rint(r.map_y[ys, xs])
    ok = np.isfinite(ax) & np.isfinite(ay) & (ax >= 0) & (ax < w) & (ay >= 0) & (ay < h)
    claimed = np.zeros((h, w), bool)
    claimed[ay[ok].astype(int), ax[ok].astype(int)] = True
    claimed = ndi.binary_closing(claimed, iterations=2) | claimed
    unclaimed = ndi.binary_opening(r.after_mask & ~claimed, iterations=2)
    if not unclaimed.any():
        return np.full((h, w), np.inf)
    return ndi.distance_transform_edt(~unclaimed)


def pair_rows(rows: list[dict], r) -> tuple[list[dict], float]:
    """Per marker: its error under this registration and what lies near it."""
    b = np.array([[float(x["before_x"]), float(x["before_y"])] for x in rows])
    a = np.array([[float(x["after_x"]), float(x["after_y"])] for x in rows])
    eval_pred = np.array([[float(x["predicted_x"]), float(x["predicted_y"])] for x in rows])
    pred = sample_map(r.map_x, r.map_y, b)
    c, put, inl = r.correspondences, r.putative, r.inliers
    moved_c = c.after_xy - c.before_xy
    moved_p = put.after_xy - put.before_xy
    unclaimed = _unclaimed_distance(r)
    h, w = unclaimed.shape
    out = []
    for k in range(len(b)):
        truth = a[k] - b[k]
        d = np.linalg.norm(c.before_xy - b[k], axis=1)
        agree = np.linalg.norm(moved_c - truth, axis=1) < AGREE_PX
        near = {rad: d < rad for rad in (12, 20)}
        dp = np.linalg.norm(put.before_xy - b[k], axis=1)
        pruned_agree = (dp < 40) & ~inl & (np.linalg.norm(moved_p - truth, axis=1) < AGREE_PX)
        ix = np.clip(np.rint(a[k]).astype(int), 0, [w - 1, h - 1])
        out.append({
            "error": float(np.linalg.norm(pred[k] - a[k])),
            **{f"none_{rad}": not m.any() for rad, m in near.items()},
            **{f"wrong_{rad}": bool(m.any() and not (m & agree).any()) for rad, m in near.items()},
            "wrong_origins": Counter(map(str, np.asarray(c.origin)[near[12] & ~agree])),
            "agree_12": bool((near[12] & agree).any()),
            "pruned_agree": bool(pruned_agree.any()),
            "unclaimed_px": float(unclaimed[ix[1], ix[0]]),
        })
    return out, float(np.nanmax(np.linalg.norm(pred - eval_pred, axis=1)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path, help="a `woolview eval` output folder")
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--method", default="dense")
    ap.add_argument("--register", default=None, help="the spec to register with "
                    "(default: --method)")
    ap.add_argument("--held-out-models", default=None)
    ap.add_argument("--as-found", action="store_true")
    ap.add_argument("--pairs", default="", help="only these pairs or fleeces, comma separated")
    args = ap.parse_args()
    spec = args.register or args.method
    cfg0 = method_config(spec)
    if cfg0 is None:
        raise SystemExit(f"{spec!r} is no preset-based method")
    table, by_pair = moved_markers_by_pair(args.out, args.method, args.as_found)
    wanted = [p.strip() for p in args.pairs.split(",") if p.strip()]
    pairs = [dp for dp in discover_dataset(dataset_path(args.dataset)) if dp.name in by_pair
             and (not wanted or dp.name in wanted or dp.fleece in wanted)]
    print(f"machine: {machine()}; {spec} against {args.method} of {table}; {len(pairs)} pairs")
    markers = []
    for dp in pairs:
        cfg = cfg0
        if args.held_out_models and cfg.densify:
            cfg = cfg.with_overrides(
                {"dense.model_path": str(held_out_model_path(args.held_out_models, dp.fleece))})
        got, off = pair_rows(by_pair[dp.name], register(dp.load(), cfg))
        markers += got
        print(f"  {dp.name}: {len(got)} moved markers, map at most {off:.2f} px from the "
              "eval's there", flush=True)
    print(f"\n| error | markers | no correspondence within 12 / 20 px | only wrong ones within "
          f"12 / 20 px | one that moved as the marker did within 12 px | a pruned match "
          f"within 40 px that did | true place within 10 px of unclaimed after wool "
          f"(median distance px) |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for lo, hi in GROUPS:
        g = [m for m in markers if lo <= m["error"] < hi]
        if not g:
            continue
        n = len(g)

        def share(key: str) -> str:
            return f"{100 * np.mean([m[key] for m in g]):.0f} %"

        dist = np.array([m["unclaimed_px"] for m in g])
        print(f"| {lo:g}-{hi:g} px | {n} | {share('none_12')} / {share('none_20')} | "
              f"{share('wrong_12')} / {share('wrong_20')} | {share('agree_12')} | "
              f"{sum(m['pruned_agree'] for m in g)} | {100 * np.mean(dist < 10):.0f} % "
              f"({np.median(dist):.0f}) |")
    wrong = sum((m["wrong_origins"] for m in markers if m["error"] >= GROUPS[-1][0]
                 and m["wrong_12"]), Counter())
    print(f"\nwrong correspondences within 12 px of the misses (>= {GROUPS[-1][0]:g} px), "
          f"by origin: {dict(wrong) or 'none'}")


if __name__ == "__main__":
    main()
