"""Whether a large-patch correlation search places the moved markers a method misses.

    python benchmarks/patch_search_at_markers.py EVAL_OUT [DATASET] [--method dense]
                                                 [--held-out-models lofo/dense_mlp.npz]
                                                 [--radius 160] [--patches 65,97,129]
                                                 [--as-found]

Reads the ``markers.csv`` of a ``woolview eval`` output folder (by default the one in
``unmarked/``; ``--as-found`` for the markers as found), registers each of its pairs again
with ``--method`` (a preset with overrides; a densifying preset with the classifier of
``--held-out-models`` that never saw the pair's fleece, as ``eval`` does) and, for each
moved marker, searches the after photo for the before wool around it:

- the before patch (``--patches`` wide, px) is band-passed (a Gaussian of 2 px less one of
  24 px: the curls and locks, not the fibres or the light) and warped by the map's own
  local affine at the marker (its finite differences over 8 px), so that it meets the
  after wool turned and stretched as the map says;
- it is correlated (normalised, ``cv2.matchTemplate``) with every place of the after photo
  within ``--radius`` px of where the map puts the marker.

Printed per band of the method's error at the marker: the median error of the best place,
the share within 8 px of the truth, the share better than the method, and the median peak
correlation; then the pooled moved median and p90 when the best place replaces the
method's prediction wherever its correlation passes 0.5 or 0.7. Where the method misses by 15 px or more and the best place is no nearer the
truth, a wider search over larger patches cannot mend the map there.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
from _common import dataset_path, machine, moved_markers_by_pair

from woolview.dense.model import held_out_model_path
from woolview.eval.methods import method_config
from woolview.io.dataset import discover_dataset
from woolview.pipeline import register

BANDS = ((0.0, 5.0), (5.0, 15.0), (15.0, np.inf))
JACOBIAN_PX = 8
PLACED_PX = 8
THRESHOLDS = (0.5, 0.7)


def band_pass(rgb: np.ndarray) -> np.ndarray:
    g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    return cv2.GaussianBlur(g, (0, 0), 2.0) - cv2.GaussianBlur(g, (0, 0), 24.0)


def local_affine(map_x: np.ndarray, map_y: np.ndarray, x: int, y: int) -> np.ndarray:
    """(2, 2) Jacobian of the map at before pixel (x, y); the identity where it is undefined."""
    h = JACOBIAN_PX
    H, W = map_x.shape
    if not (h <= x < W - h and h <= y < H - h):
        return np.eye(2)
    J = np.array([[map_x[y, x + h] - map_x[y, x - h], map_x[y + h, x] - map_x[y - h, x]],
                  [map_y[y, x + h] - map_y[y, x - h], map_y[y + h, x] - map_y[y - h, x]]],
                 np.float64) / (2 * h)
    return J if np.isfinite(J).all() and abs(np.linalg.det(J)) > 1e-3 else np.eye(2)


def search(gb: np.ndarray, ga: np.ndarray, bxy: np.ndarray, pxy: np.ndarray, J: np.ndarray,
           patch: int, radius: int) -> tuple[np.ndarray, float] | None:
    """The after place whose patch correlates best with the before patch at ``bxy`` (warped
    by ``J``) within ``radius`` of ``pxy``, and that correlation; None off the photo."""
    half = patch // 2
    Ji = np.linalg.inv(J)
    # after-patch pixel u -> before pixel bxy + Ji (u - half)
    A = np.hstack([Ji, (bxy - Ji @ np.array([half, half]))[:, None]]).astype(np.float32)
    template = cv2.warpAffine(gb, A, (patch, patch),
                              flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    cx, cy = np.round(pxy).astype(int)
    x0, y0, size = cx - half - radius, cy - half - radius, patch + 2 * radius
    if x0 < 0 or y0 < 0 or x0 + size > ga.shape[1] or y0 + size > ga.shape[0]:
        return None
    cc = cv2.matchTemplate(ga[y0:y0 + size, x0:x0 + size], template, cv2.TM_CCOEFF_NORMED)
    j, i = np.unravel_index(int(np.argmax(cc)), cc.shape)
    return np.array([x0 + i + half, y0 + j + half], np.float64) + (pxy - np.round(pxy)), \
        float(cc[j, i])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("eval_out", type=Path)
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--method", default="dense")
    ap.add_argument("--held-out-models", type=Path)
    ap.add_argument("--radius", type=int, default=160)
    ap.add_argument("--patches", default="65,97,129")
    ap.add_argument("--as-found", action="store_true",
                    help="the markers as found instead of the truth on the unmarked photos")
    args = ap.parse_args()
    patches = [int(p) for p in args.patches.split(",")]
    cfg = method_config(args.method)
    if cfg is None:
        raise SystemExit(f"{args.method!r} is not a preset")
    if cfg.densify and args.held_out_models is None:
        raise SystemExit("a densifying method needs --held-out-models (the eval's classifiers)")
    table, by_pair = moved_markers_by_pair(args.eval_out, args.method, args.as_found)
    pairs = {dp.name: dp for dp in discover_dataset(dataset_path(args.dataset))}
    print(f"machine: {machine()}; {table}, method {args.method}, {len(by_pair)} pairs, "
          f"window +-{args.radius} px")
    rows = []
    for name in sorted(by_pair):
        dp = pairs[name]
        pair_cfg = cfg
        if cfg.densify:
            model = held_out_model_path(args.held_out_models, dp.fleece)
            pair_cfg = cfg.with_overrides({"dense.model_path": str(model)})
        pair = dp.load()
        r = register(pair, pair_cfg)
        gb, ga = band_pass(pair.before), band_pass(pair.after)
        for m in by_pair[name]:
            bxy = np.array([float(m["before_x"]), float(m["before_y"])])
            axy = np.array([float(m["after_x"]), float(m["after_y"])])
            pxy = np.array([float(m["predicted_x"]), float(m["predicted_y"])])
            J = local_affine(r.map_x, r.map_y, *np.round(bxy).astype(int))
            row = [float(m["error_px"])]
            for p in patches:
                found = search(gb, ga, bxy, pxy, J, p, args.radius)
                row += ([np.nan, np.nan] if found is None
                        else [float(np.linalg.norm(found[0] - axy)), found[1]])
            rows.append(row)
        print(f"  {name}: {len(by_pair[name])} moved markers", flush=True)
    o = np.array(rows)
    err = o[:, 0]
    print(f"\n| {args.method} error at the marker | n | patch px | best place: median error "
          f"| within {PLACED_PX} px of the truth | better than {args.method} "
          "| median peak correlation |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for lo, hi in BANDS:
        for k, p in enumerate(patches):
            e, peak = o[:, 1 + 2 * k], o[:, 2 + 2 * k]
            b = (err >= lo) & (err < hi) & np.isfinite(e)
            if not b.any():
                continue
            band = f"{lo:g}-{hi:g} px" if np.isfinite(hi) else f">= {lo:g} px"
            print(f"| {band} | {b.sum()} | {p} | {np.median(e[b]):.1f} "
                  f"| {100 * np.mean(e[b] < PLACED_PX):.0f} % "
                  f"| {100 * np.mean(e[b] < err[b]):.0f} % | {np.median(peak[b]):.2f} |")
    print(f"\nThe best place instead of {args.method}'s where its correlation passes a "
          f"threshold (all {len(err)} moved markers; {args.method}: moved median / p90 "
          f"{np.median(err):.1f} / {np.percentile(err, 90):.1f} px):")
    for k, p in enumerate(patches):
        e, peak = o[:, 1 + 2 * k], o[:, 2 + 2 * k]
        for threshold in THRESHOLDS:
            use = np.isfinite(e) & (peak > threshold)
            mixed = np.where(use, e, err)
            print(f"  {p} px patches, correlation > {threshold}: {100 * use.mean():.0f} % "
                  f"taken, moved median / p90 {np.median(mixed):.1f} / "
                  f"{np.percentile(mixed, 90):.1f} px")


if __name__ == "__main__":
    main()
