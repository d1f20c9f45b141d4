"""The markers counted as removed, one by one: where the registration maps each, and what
the after marker photo holds there.

    python benchmarks/removed_markers.py [DATASET] [--held-out-models MODEL.npz]
                                         [--preset dense] [--pairs fleece00/00,...]
                                         [-o removed_markers.png]

A marker seen in the before marker photo and not matched in the after one is counted as
removed (``woolview.markers``). For each such marker this registers its pair (``dense``
with, given ``--held-out-models``, the classifier trained without the pair's fleece) and
prints: whether the map puts the marker on removed wool, the confidence there, where the
map takes it, and the after detection nearest that place (distance, colour, and whether
the matcher paired it with another before marker). It writes a picture, one tile per
marker: the before marker photo around the marker beside the after marker photo around
the mapped place (a yellow ring of 18 px radius at each), to judge by eye whether the pin
is still there.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
from _common import dataset_path

from woolview.core.config import preset
from woolview.dense.model import held_out_model_path
from woolview.io import discover_dataset
from woolview.io.images import load_image
from woolview.markers.truth import load_marker_truths
from woolview.pipeline import register

TILE = 160


def _tile(image_bgr: np.ndarray, x: float, y: float) -> np.ndarray:
    """``TILE`` px of ``image_bgr`` around ``(x, y)`` (black beyond the photo), ringed."""
    out = np.zeros((TILE, TILE, 3), np.uint8)
    if not (np.isfinite(x) and np.isfinite(y)):
        return out
    h, w = image_bgr.shape[:2]
    x0, y0 = int(round(x)) - TILE // 2, int(round(y)) - TILE // 2
    sx0, sy0 = max(x0, 0), max(y0, 0)
    sx1, sy1 = min(x0 + TILE, w), min(y0 + TILE, h)
    if sx1 > sx0 and sy1 > sy0:
        out[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = image_bgr[sy0:sy1, sx0:sx1]
    cv2.circle(out, (TILE // 2, TILE // 2), 18, (0, 255, 255), 2)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--held-out-models", help="classifiers trained with --leave-one-out")
    ap.add_argument("--preset", default="dense")
    ap.add_argument("--pairs", help="comma-separated fleeceNN/SS (default: every pair)")
    ap.add_argument("-o", "--out", default="removed_markers.png")
    args = ap.parse_args()

    pairs = discover_dataset(dataset_path(args.dataset))
    if args.pairs:
        wanted = {p.strip() for p in args.pairs.split(",") if p.strip()}
        pairs = [p for p in pairs if p.name in wanted]
    tiles = []
    counts = {"on removed wool": 0, "kept, an after detection within 25 px": 0,
              "kept, the map leaves the photo": 0, "kept, no after detection within 25 px": 0}
    print("| pair | marker | colour | map on removed wool | confidence | mapped to | nearest after "
          "detection | its colour | it is paired with |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for dp in pairs:
        if dp.before_markers is None or dp.after_markers is None:
            continue
        pair = dp.load()
        truth, _ = load_marker_truths(dp, (pair.before, pair.after))
        if not truth.removed.any():
            continue
        config = preset(args.preset)
        if args.held_out_models:
            config = config.with_overrides({"dense.model_path": str(
                held_out_model_path(args.held_out_models, dp.fleece))})
        result = register(pair, config)
        before_bgr = cv2.cvtColor(load_image(dp.before_markers), cv2.COLOR_RGB2BGR)
        after_bgr = cv2.cvtColor(load_image(dp.after_markers), cv2.COLOR_RGB2BGR)
        after = truth.after
        paired = {int(j): int(i) for i, j in enumerate(truth.after_index) if j >= 0}
        h, w = result.removed.shape
        for i in np.flatnonzero(truth.removed):
            x, y = truth.before_xy[i]
            xi, yi = min(max(int(round(x)), 0), w - 1), min(max(int(round(y)), 0), h - 1)
            mx, my = float(result.map_x[yi, xi]), float(result.map_y[yi, xi])
            on_removed = bool(result.removed[yi, xi])
            conf = float(result.confidence[yi, xi]) if result.confidence is not None else np.nan
            near = ""
            dist = np.inf
            if after is not None and len(after.xy) and np.isfinite(mx):
                d = np.hypot(after.xy[:, 0] - mx, after.xy[:, 1] - my)
                j = int(np.argmin(d))
                dist = float(d[j])
                owner = paired.get(j)
                near = (f"{dist:.0f} px | {after.colour[j]} | "
                        + ("none" if owner is None else f"#{owner} ({truth.colour[owner]})"))
            inside = np.isfinite(mx) and 0 <= mx < w and 0 <= my < h
            if on_removed:
                counts["on removed wool"] += 1
            elif not inside:
                counts["kept, the map leaves the photo"] += 1
            elif dist <= 25:
                counts["kept, an after detection within 25 px"] += 1
            else:
                counts["kept, no after detection within 25 px"] += 1
            print(f"| {dp.name} | #{i} | {truth.colour[i]} | {'yes' if on_removed else 'no'} | "
                  f"{conf:.2f} | ({mx:.0f}, {my:.0f}) | {near or '- | - | -'} |", flush=True)
            tile = np.concatenate([_tile(before_bgr, x, y),
                                   np.full((TILE, 3, 3), 255, np.uint8),
                                   _tile(after_bgr, mx, my)], axis=1)
            cv2.putText(tile, f"{dp.name} #{i} {truth.colour[i]}", (3, 12),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(tile)
    print()
    for k, v in counts.items():
        print(f"{k}: {v}")
    if not tiles:
        print("no marker is counted as removed")
        return
    while len(tiles) % 3:
        tiles.append(np.zeros_like(tiles[0]))
    grid = np.concatenate([np.concatenate(tiles[k:k + 3], axis=1)
                           for k in range(0, len(tiles), 3)], axis=0)
    out = Path(args.out)
    if not cv2.imwrite(str(out), grid):
        raise SystemExit(f"could not write {out}")
    print(f"wrote {out} ({len(tiles)} tiles: before marker photo | after marker photo at the "
          "mapped place)")


if __name__ == "__main__":
    main()
