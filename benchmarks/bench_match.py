"""The descriptor search: exact against FLANN, its speed and how far a few keypoints reach.

    python benchmarks/bench_match.py [DATASET] [--pairs fleece00/00,fleece01/01] [--runs 7]
                                     [--drop 10]

Per pair, the SIFT features of both photos are detected as the ``sparse`` preset does,
then ``match_features`` is timed with ``matcher="exact"`` and with ``matcher="flann"``
(the baseline, the search before the exact one; median of ``--runs``). Also printed:

- how many before descriptors FLANN gives another nearest neighbour than the exact
  search (OpenCV's brute force, ``cv2.BFMatcher``, is checked to agree with it);
- what ``--drop`` after keypoints do: the ``--drop`` after keypoints nearest the
  after-fleece edge are taken away and the photo matched again; the putative matches
  whose after keypoint lies more than 100 px from every dropped keypoint, and so
  cannot have lost its own match, are compared with those of the whole set. With an
  exact search they change only where a dropped keypoint was the nearest or second
  nearest neighbour; with FLANN the forest changes, and so do matches anywhere.
"""

from __future__ import annotations

import argparse
import statistics
import time

import cv2
import numpy as np
from _common import dataset_path, machine

from woolview.core.config import preset
from woolview.features import detect_pair, match_features
from woolview.features.match import _knn
from woolview.io import discover_dataset
from woolview.pipeline import detection_scale
from woolview.segment import fleece_masks


def _timed(fn, runs: int) -> tuple[float, object]:
    seconds, out = [], None
    for _ in range(runs):
        t0 = time.perf_counter()
        out = fn()
        seconds.append(time.perf_counter() - t0)
    return statistics.median(seconds), out


def _far_from(matches, points: np.ndarray, distance: float = 100.0):
    """The matches whose after position is more than ``distance`` px from every point."""
    gap = np.hypot(matches.after_xy[:, None, 0] - points[None, :, 0],
                   matches.after_xy[:, None, 1] - points[None, :, 1]).min(axis=1)
    return matches.subset(gap > distance)


def _pairs_of(matches) -> set[tuple]:
    return {tuple(np.round(np.r_[b, a], 2)) for b, a in zip(matches.before_xy, matches.after_xy)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--pairs", default="fleece00/00,fleece01/01")
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--drop", type=int, default=10)
    args = ap.parse_args()
    wanted = args.pairs.split(",")
    pairs = [p for p in discover_dataset(dataset_path(args.dataset)) if p.name in wanted]
    if not pairs:
        names = ", ".join(p.name for p in discover_dataset(dataset_path(args.dataset)))
        raise SystemExit(f"no pair {args.pairs!r}; the dataset has {names}")
    cfg = preset("sparse")
    print(f"machine: {machine()}; OpenCV {cv2.__version__}; {args.runs} runs each\n")
    print("| pair | descriptors before x after | exact s | FLANN s (baseline) | FLANN's nearest "
          "neighbour not the exact one | putative exact / FLANN | matches > 100 px from "
          f"{args.drop} dropped edge keypoints that change: exact / FLANN |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for entry in pairs:
        pair = entry.load()
        before_mask, after_mask = fleece_masks(pair, cfg.segment)
        fb, fa = detect_pair(pair.before, pair.after, before_mask, after_mask,
                             method=cfg.features.detector,
                             scale=detection_scale(pair.shape, cfg.features.detect_size),
                             max_features=cfg.features.max_features)
        t_exact, exact = _timed(lambda: match_features(fb, fa, matcher="exact"), args.runs)
        t_flann, flann = _timed(lambda: match_features(fb, fa, matcher="flann"), args.runs)

        nearest_exact = _knn(fb, fa, k=2, matcher="exact")[0][:, 0]
        brute = cv2.BFMatcher(cv2.NORM_L2).knnMatch(fb.descriptors, fa.descriptors, k=1)
        if not np.array_equal(nearest_exact, [row[0].trainIdx for row in brute]):
            raise SystemExit(f"{entry.name}: the exact search disagrees with OpenCV's brute force")
        nearest_flann = _knn(fb, fa, k=2, matcher="flann")[0][:, 0]
        missed = float(np.mean(nearest_flann != nearest_exact))

        edge = cv2.morphologyEx(after_mask.astype(np.uint8), cv2.MORPH_GRADIENT,
                                np.ones((3, 3), np.uint8))
        to_edge = cv2.distanceTransform(1 - edge, cv2.DIST_L2, 5)
        xi = np.clip(np.round(fa.xy).astype(int), 0, [to_edge.shape[1] - 1, to_edge.shape[0] - 1])
        drop = np.argsort(to_edge[xi[:, 1], xi[:, 0]], kind="stable")[: args.drop]
        keep = np.ones(len(fa), bool)
        keep[drop] = False
        reduced = fa.subset(keep)
        changed = []
        for matcher, whole in (("exact", exact), ("flann", flann)):
            part = match_features(fb, reduced, matcher=matcher)
            a = _pairs_of(_far_from(whole, fa.xy[drop]))
            b = _pairs_of(_far_from(part, fa.xy[drop]))
            changed.append(len(a ^ b))
        print(f"| {entry.name} | {len(fb)} x {len(fa)} | {t_exact:.3f} | {t_flann:.3f} | "
              f"{missed:.1%} | {len(exact)} / {len(flann)} | {changed[0]} / {changed[1]} |")


if __name__ == "__main__":
    main()
