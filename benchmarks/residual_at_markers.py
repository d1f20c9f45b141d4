"""How far a registration's map still disagrees with the photos at the markers.

    python benchmarks/residual_at_markers.py [DATASET] --held-out-models lofo/dense_mlp.npz
                                             [--preset dense] [--pairs fleece00,fleece01/02]

For each pair: the preset registers the unmarked photos (with ``--held-out-models``,
each fleece's dense classifier trained without it); the marker truth is moved onto the
unmarked photos (:func:`woolview.markers.unmarked.unmarked_truth`); the after photo is
warped onto the before photo with the map, and a DIS optical flow (medium, full
resolution) from the before photo to the warped one measures the misalignment the
photos still show at each marker's before position. Printed: per group of markers
(moved or not, the registration confident or not), the marker error and that photometric
residual, and the error after moving the map by the residual, so that one can tell a map
that is off where the wool's texture says so from one that agrees with the texture where
the markers say otherwise.
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np
from _common import dataset_path, machine

from woolview.core.config import preset
from woolview.dense import held_out_model_path
from woolview.eval.markers_error import MOVED_PX
from woolview.eval.metrics import sample_map
from woolview.io.dataset import discover_dataset
from woolview.io.images import load_image
from woolview.markers.truth import load_marker_truth
from woolview.markers.unmarked import unmarked_truth
from woolview.pipeline import register
from woolview.refine.confidence import LOW_CONFIDENCE


def _grey(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


def pair_rows(dp, cfg) -> np.ndarray:
    """(N, 5): error, true displacement, residual, error after the residual, confidence."""
    pair = dp.load()
    marked = (load_image(dp.before_markers), load_image(dp.after_markers))
    truth, _ = unmarked_truth(load_marker_truth(dp, clean=(pair.before, pair.after),
                                                marked=marked), marked,
                              (pair.before, pair.after))
    r = register(pair, cfg)
    mx = np.nan_to_num(r.map_x, nan=-1).astype(np.float32)
    my = np.nan_to_num(r.map_y, nan=-1).astype(np.float32)
    warped = cv2.remap(pair.after, mx, my, cv2.INTER_LINEAR)
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    flow = dis.calc(_grey(pair.before), _grey(warped), None)
    seen = ~truth.removed
    b, a = truth.before_xy[seen], truth.after_xy[seen]
    h, w = r.map_x.shape
    ix = np.clip(np.rint(b).astype(int), 0, [w - 1, h - 1])
    f = flow[ix[:, 1], ix[:, 0]].astype(np.float64)
    err = np.linalg.norm(sample_map(r.map_x, r.map_y, b) - a, axis=1)
    err_after = np.linalg.norm(sample_map(r.map_x, r.map_y, b + f) - a, axis=1)
    conf = r.confidence[ix[:, 1], ix[:, 0]].astype(np.float64)
    return np.column_stack([err, np.linalg.norm(a - b, axis=1), np.linalg.norm(f, axis=1),
                            err_after, conf])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--preset", default="dense")
    ap.add_argument("--held-out-models", default=None)
    ap.add_argument("--pairs", default="", help="only these pairs or fleeces, comma separated")
    args = ap.parse_args()
    wanted = [p.strip() for p in args.pairs.split(",") if p.strip()]
    pairs = [dp for dp in discover_dataset(dataset_path(args.dataset))
             if not wanted or dp.name in wanted or dp.fleece in wanted]
    print(f"machine: {machine()}; preset {args.preset}; {len(pairs)} pairs")
    rows = []
    for dp in pairs:
        cfg = preset(args.preset)
        if args.held_out_models and cfg.densify:
            cfg = cfg.with_overrides(
                {"dense.model_path": str(held_out_model_path(args.held_out_models, dp.fleece))})
        rows.append(pair_rows(dp, cfg))
        print(f"  {dp.name}: {len(rows[-1])} markers", flush=True)
    err, disp, res, after, conf = np.concatenate(rows).T
    moved = disp > MOVED_PX
    sure = conf >= LOW_CONFIDENCE
    print("\n| markers | n | error median / p90 px | photometric residual median / p90 px "
          "| error after moving by it, median px |")
    print("| --- | --- | --- | --- | --- |")
    groups = [("not moved", ~moved), (f"moved, confidence >= {LOW_CONFIDENCE:g}", moved & sure),
              ("  of them, error 3-10 px", moved & sure & (err > 3) & (err < 10)),
              (f"moved, confidence < {LOW_CONFIDENCE:g}", moved & ~sure)]
    for name, k in groups:
        if not k.any():
            continue
        print(f"| {name} | {k.sum()} | {np.nanmedian(err[k]):.1f} / "
              f"{np.nanpercentile(err[k], 90):.1f} | {np.nanmedian(res[k]):.2f} / "
              f"{np.nanpercentile(res[k], 90):.2f} | {np.nanmedian(after[k]):.1f} |")


if __name__ == "__main__":
    main()
