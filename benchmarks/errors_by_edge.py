"""Where a method's moved-marker errors lie: at the torn edge, at the fleece's own edge, inside.

    python benchmarks/errors_by_edge.py EVAL_OUT [DATASET] [--method dense] [--as-found]
                                        [--within 50] [--miss 15]

Reads the ``markers.csv`` of a ``woolview eval`` output folder (by default the one in
``unmarked/``, the truth moved onto the unmarked photos; ``--as-found`` for the markers
as found) and splits the moved markers of ``--method`` by two distances: from the true
after position to the edge of the after fleece, and from the before position to the edge
of the before fleece (both masks as the method's configuration segments the pair's
photos; a peer method's as the presets do). A marker
within ``--within`` px of the after edge but farther than that from the before edge sits
beside the tear (the edge the skirting made); within it of both, at the fleece's own
edge; farther than it from the after edge, inside the kept fleece. Printed per group: the
count, the median and 90th percentile error, the misses (error above ``--miss`` px) and
how many of those have a registration confidence below 0.2. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
from _common import dataset_path

from woolview.core.config import preset
from woolview.eval.methods import method_config
from woolview.io.dataset import discover_dataset
from woolview.io.images import load_pair
from woolview.segment import fleece_masks


def _edge_distance(mask: np.ndarray, xy: np.ndarray) -> np.ndarray:
    d = cv2.distanceTransform(np.ascontiguousarray(mask, np.uint8), cv2.DIST_L2, 5)
    h, w = mask.shape
    x = np.clip(np.rint(xy[:, 0]).astype(int), 0, w - 1)
    y = np.clip(np.rint(xy[:, 1]).astype(int), 0, h - 1)
    return d[y, x]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path, help="a `woolview eval` output folder")
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--method", default="dense")
    ap.add_argument("--as-found", action="store_true")
    ap.add_argument("--within", type=float, default=50.0)
    ap.add_argument("--miss", type=float, default=15.0)
    a = ap.parse_args()
    path = a.out / "markers.csv" if a.as_found else a.out / "unmarked" / "markers.csv"
    if not path.is_file():
        raise SystemExit(f"no {path}: pass a `woolview eval` output folder")
    rows = defaultdict(list)
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            if r["method"] == a.method and r["moved"] == "True" and r["error_px"]:
                rows[r["pair"]].append(r)
    if not rows:
        raise SystemExit(f"{path} has no moved markers of {a.method}")
    pairs = {dp.name: dp for dp in discover_dataset(dataset_path(a.dataset))}
    segment = (method_config(a.method) or preset("sparse")).segment
    groups: dict[str, list[tuple[float, float]]] = defaultdict(list)
    for name, rs in sorted(rows.items()):
        dp = pairs[name]
        before_mask, after_mask = fleece_masks(load_pair(dp.before, dp.after), segment)
        bxy = np.array([[float(r["before_x"]), float(r["before_y"])] for r in rs])
        axy = np.array([[float(r["after_x"]), float(r["after_y"])] for r in rs])
        near_after = _edge_distance(after_mask, axy) <= a.within
        near_before = _edge_distance(before_mask, bxy) <= a.within
        for r, na, nb in zip(rs, near_after, near_before):
            group = ("beside the tear" if na and not nb else
                     "at the fleece's own edge" if na else "inside the kept fleece")
            conf = float(r["confidence"]) if r["confidence"] else float("nan")
            for g in (group, "all moved"):
                groups[g].append((float(r["error_px"]), conf))
    truth = "as found" if a.as_found else "on the unmarked photos"
    print(f"{a.method}, moved markers, truth {truth}; within {a.within:g} px of an edge; "
          f"misses: error > {a.miss:g} px")
    print("| markers | n | median px | p90 px | misses | misses with confidence < 0.2 |")
    print("| --- | --- | --- | --- | --- | --- |")
    for g in ("all moved", "beside the tear", "at the fleece's own edge",
              "inside the kept fleece"):
        v = np.array(groups.get(g, []), float).reshape(-1, 2)
        if not len(v):
            print(f"| {g} | 0 | | | | |")
            continue
        miss = v[:, 0] > a.miss
        print(f"| {g} | {len(v)} | {np.median(v[:, 0]):.1f} | {np.percentile(v[:, 0], 90):.1f} "
              f"| {int(miss.sum())} | {int((miss & (v[:, 1] < 0.2)).sum())} |")


if __name__ == "__main__":
    main()
