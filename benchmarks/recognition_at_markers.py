"""Whether the dense descriptors can still recognise the wool at the markers a method misses.

    python benchmarks/recognition_at_markers.py EVAL_OUT [DATASET] [--method dense]
                                                [--as-found] [--bin-size 8]
                                                [--after-bin-sizes 6,8,10,12,14]

Reads the ``markers.csv`` of a ``woolview eval`` output folder (by default the one in
``unmarked/``: the marker truth moved onto the unmarked photos that the registration
sees; ``--as-found`` for the markers as found) and, for every moved marker of
``--method``, compares the dense stage's descriptor of the before marker
(:func:`woolview.dense.describe`, the cells the growth uses) with the after photo:

- at the true after position (the best of the positions within 4 px, for the truth's
  own error of a pixel or two);
- at every position of a 32 px window around it (2 px apart): whether the best of the
  window lies within 4 px of the truth, as a search centred on the truth would need;
- at the method's own prediction (again the best within 4 px): whether the place the map
  gives looks more like the before wool than the true place does;
- turned by -90 to 90 degrees (10 degree steps) at the true position: the best turn;
- at a random after position of the fleece, for the distance of unrelated wool;
- with the `sparse` preset's SIFT keypoints, which turn and scale with the wool: each
  before keypoint within 25 px of the marker is matched to the nearest after keypoint
  (by descriptor) within 60 px of where the method's map puts it (guided matching), and
  the match with the best ratio to the second nearest places the marker; whether that
  lands within 8 px of the truth.

With ``--after-bin-sizes`` a second table reads the after photo's descriptors at other
cell widths while the before marker keeps ``--bin-size``: wool that the pull lifted
towards the camera or stretched shows larger in the after photo, and one that was
pressed smaller. For each width it gives the distance at the truth and how often the
window's best is the truth, and, over all widths, the distance at the truth of the best
width.

Printed per band of the method's error at the marker: the medians of those distances,
the share whose window best is the truth, the share where the prediction looks more
alike than the truth, and the median best turn. Where a method's error is large and the
true position is no better than its window, a wider or better centred search cannot
help: the wool no longer looks as it did. Where the prediction looks more alike than the
truth, the photos side with the map against the marker.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _common import dataset_path, machine, moved_markers_by_pair
from scipy.spatial import cKDTree

from woolview.core.config import preset
from woolview.dense.candidates import window_distances, window_offsets
from woolview.dense.descriptors import (DescriptorField, describe, describe_turned,
                                        descriptor_field)
from woolview.features import detect_pair
from woolview.io.dataset import discover_dataset
from woolview.pipeline import detection_scale
from woolview.segment import fleece_masks

NEAR_PX = 4
WINDOW_PX = 32
TURNS_DEG = np.arange(-90, 91, 10)
BANDS = ((0.0, 5.0), (5.0, 15.0), (15.0, np.inf))
KEYPOINT_PX = 25
GUIDED_PX = 60
PLACED_PX = 8


def _distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``||a - b||`` of unit descriptors along the last axis (0 vectors give 2)."""
    return np.sqrt(np.maximum(2.0 - 2.0 * np.einsum("...d,...d->...", a, b), 0.0))


def guided_sift(pair, masks: tuple[np.ndarray, np.ndarray], bxy: np.ndarray,
                pxy: np.ndarray, axy: np.ndarray) -> np.ndarray:
    """(N,) bool: the best-ratio guided SIFT match near each before marker ``bxy`` places
    it within :data:`PLACED_PX` of its truth ``axy`` (``pxy``: the method's prediction)."""
    cfg = preset("sparse")
    bm, am = masks
    fb, fa = detect_pair(pair.before, pair.after, bm, am,
                         scale=detection_scale(pair.shape, cfg.features.detect_size))
    db = fb.descriptors / np.linalg.norm(fb.descriptors, axis=1, keepdims=True)
    da = fa.descriptors / np.linalg.norm(fa.descriptors, axis=1, keepdims=True)
    tree_b, tree_a = cKDTree(fb.xy), cKDTree(fa.xy)
    placed = np.zeros(len(bxy), bool)
    for m, near in enumerate(tree_b.query_ball_point(bxy, KEYPOINT_PX)):
        best = (np.inf, False)
        for i in near:
            offset = fb.xy[i] - bxy[m]
            cand = tree_a.query_ball_point(pxy[m] + offset, GUIDED_PX)
            if len(cand) < 2:
                continue
            d = np.linalg.norm(da[cand] - db[i], axis=1)
            first, second = np.argsort(d)[:2]
            ratio = d[first] / max(d[second], 1e-12)
            if ratio < best[0]:
                hit = np.linalg.norm(fa.xy[cand[first]] - offset - axy[m]) < PLACED_PX
                best = (ratio, bool(hit))
        placed[m] = best[1]
    return placed


def pair_rows(pair, markers: list[dict], fb: DescriptorField, rng: np.random.Generator
              ) -> np.ndarray:
    """(N, 9): method error, distance at the truth, best of the window, whether that best
    is the truth, best turned distance at the truth, its turn (deg), random distance,
    distance at the method's prediction, whether guided SIFT places the marker
    (``fb``: the before photo's descriptor field)."""
    fa = descriptor_field(pair.after, fb.bin_size)
    masks = fleece_masks(pair, preset("sparse").segment)
    bxy = np.array([[float(m["before_x"]), float(m["before_y"])] for m in markers])
    axy = np.array([[float(m["after_x"]), float(m["after_y"])] for m in markers])
    pxy = np.array([[float(m["predicted_x"]), float(m["predicted_y"])] for m in markers])
    err = np.array([float(m["error_px"]) for m in markers])
    b_int = np.round(bxy).astype(np.int64)
    a_int = np.round(axy).astype(np.int64)
    desc = describe(fb, b_int)
    allowed = np.ones(pair.shape, bool)

    near = window_offsets(NEAR_PX, 2)
    at_truth = window_distances(fa, desc, a_int, near, allowed).min(1)
    at_prediction = window_distances(fa, desc, np.round(pxy).astype(np.int64), near,
                                     allowed).min(1)
    window = window_offsets(WINDOW_PX, 2)
    d = window_distances(fa, desc, a_int, window, allowed)
    best = d.min(1)
    best_is_truth = np.hypot(*window[np.argmin(d, 1)].T) <= NEAR_PX

    after_desc = np.stack([describe(fa, a_int + o) for o in near], 1)
    turned = np.full(len(markers), np.inf)
    turn = np.zeros(len(markers))
    for deg in TURNS_DEG:
        th = np.full(len(markers), np.radians(deg))
        db = describe_turned(fb, bxy, th) if deg else desc
        dist = _distance(after_desc, db[:, None, :]).min(1)
        better = dist < turned
        turned[better], turn[better] = dist[better], deg

    fleece = np.argwhere(masks[1])[:, ::-1]
    random = _distance(describe(fa, fleece[rng.integers(0, len(fleece), len(markers))]), desc)
    return np.column_stack([err, at_truth, best, best_is_truth, turned, turn, random,
                            at_prediction, guided_sift(pair, masks, bxy, pxy, axy)])


def scaled_rows(pair, markers: list[dict], fb: DescriptorField,
                after_bins: list[int]) -> np.ndarray:
    """(N, 1 + 2 * len(after_bins)): method error, then per after cell width the
    distance at the truth and whether the window's best is the truth."""
    bxy = np.array([[float(m["before_x"]), float(m["before_y"])] for m in markers])
    axy = np.array([[float(m["after_x"]), float(m["after_y"])] for m in markers])
    desc = describe(fb, np.round(bxy).astype(np.int64))
    a_int = np.round(axy).astype(np.int64)
    allowed = np.ones(pair.shape, bool)
    near, window = window_offsets(NEAR_PX, 2), window_offsets(WINDOW_PX, 2)
    cols = [np.array([float(m["error_px"]) for m in markers])]
    for bins in after_bins:
        fa = descriptor_field(pair.after, bins)
        cols.append(window_distances(fa, desc, a_int, near, allowed).min(1))
        d = window_distances(fa, desc, a_int, window, allowed)
        cols.append(np.hypot(*window[np.argmin(d, 1)].T) <= NEAR_PX)
    return np.column_stack(cols)


def print_scaled(rows: np.ndarray, method: str, bin_size: int, after_bins: list[int]) -> None:
    err, per = rows[:, 0], rows[:, 1:]
    at_truth, is_truth = per[:, 0::2], per[:, 1::2]
    print(f"\nthe before marker's descriptor at {bin_size} px cells against the after "
          "photo's at other widths: distance at the truth / window best is the truth")
    print(f"| {method} error at the marker | n | "
          + " | ".join(f"after cells {b} px" for b in after_bins)
          + " | the best width's distance at the truth |")
    print("| --- | --- | " + " | ".join("---" for _ in after_bins) + " | --- |")
    for lo, hi in BANDS:
        k = (err >= lo) & (err < hi)
        if not k.any():
            continue
        band = f"{lo:g}-{hi:g} px" if np.isfinite(hi) else f">= {lo:g} px"
        cells = " | ".join(f"{np.median(at_truth[k, i]):.3f} / {100 * is_truth[k, i].mean():.0f} %"
                           for i in range(len(after_bins)))
        print(f"| {band} | {k.sum()} | {cells} | {np.median(at_truth[k].min(1)):.3f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("eval_out", type=Path, help="a `woolview eval` output folder")
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--method", default="dense")
    ap.add_argument("--as-found", action="store_true",
                    help="the markers as found instead of the truth on the unmarked photos")
    ap.add_argument("--bin-size", type=int, default=8, help="SIFT cell width (dense.bin_size)")
    ap.add_argument("--after-bin-sizes", default="",
                    help="comma-separated cell widths for the after photo's descriptors "
                         "(a second table; e.g. 6,8,10,12,14)")
    args = ap.parse_args()
    after_bins = [int(b) for b in args.after_bin_sizes.split(",") if b.strip()]
    table, by_pair = moved_markers_by_pair(args.eval_out, args.method, args.as_found)
    pairs = {dp.name: dp for dp in discover_dataset(dataset_path(args.dataset))}
    print(f"machine: {machine()}; {table}, method {args.method}, {len(by_pair)} pairs")
    rng = np.random.default_rng(0)
    rows, scaled = [], []
    for name in sorted(by_pair):
        if name not in pairs:
            raise SystemExit(f"pair {name} of {table} is not in the dataset")
        pair = pairs[name].load()
        fb = descriptor_field(pair.before, args.bin_size)
        rows.append(pair_rows(pair, by_pair[name], fb, rng))
        if after_bins:
            scaled.append(scaled_rows(pair, by_pair[name], fb, after_bins))
        print(f"  {name}: {len(rows[-1])} moved markers", flush=True)
    err, at_truth, best, is_truth, turned, turn, random, at_pred, guided = np.concatenate(rows).T
    print(f"\n| {args.method} error at the marker | n | descriptor distance at the truth "
          f"| best of a {WINDOW_PX} px window around it | window best is the truth "
          "| best turned at the truth (turn) | unrelated wool | at the prediction "
          "| prediction more alike than the truth "
          f"| guided SIFT within {PLACED_PX} px of the truth |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for lo, hi in BANDS:
        k = (err >= lo) & (err < hi)
        if not k.any():
            continue
        band = f"{lo:g}-{hi:g} px" if np.isfinite(hi) else f">= {lo:g} px"
        print(f"| {band} | {k.sum()} | {np.median(at_truth[k]):.3f} | {np.median(best[k]):.3f} "
              f"| {100 * is_truth[k].mean():.0f} % | {np.median(turned[k]):.3f} "
              f"({np.median(np.abs(turn[k])):.0f} deg) | {np.median(random[k]):.3f} "
              f"| {np.median(at_pred[k]):.3f} | {100 * (at_pred[k] < at_truth[k]).mean():.0f} % "
              f"| {100 * guided[k].mean():.0f} % |")
    if after_bins:
        print_scaled(np.concatenate(scaled), args.method, args.bin_size, after_bins)


if __name__ == "__main__":
    main()
