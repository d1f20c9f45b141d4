"""Writing a registration's outputs: ISA-L's deflate against OpenCV's PNG and zipfile's.

    python benchmarks/bench_encode.py [DATASET] [--pair fleece00/00] [--preset sparse]
                                      [--runs 7]

The pair is registered once. Then each file ``save_result`` encodes is encoded by the
baseline, what woolview used before (``cv2.imencode`` with OpenCV's default PNG
settings; ``registration.npz`` through :mod:`zipfile` at zlib level 1), and by
:func:`woolview.core.encode.png_bytes` / :func:`~woolview.core.encode.npz_bytes`, the two
alternating, on one thread; the figure is the median of ``--runs``. The pictures are
drawn once beforehand, so only the encoding is timed. Printed: seconds and bytes per
file, whether both decode to the same pixels and arrays, and the whole
``save_result`` (drawing included, on its two threads) with either encoder, and
``atomic_save_npz``'s encoding of a simulation-like track (60 frames of 20,000 particles,
float64, random walks): ``np.savez_compressed``, what it used before, against
``npz_bytes``.
"""

from __future__ import annotations

import argparse
import io
import statistics
import tempfile
import time
import zipfile

import cv2
import numpy as np
from _common import dataset_path, machine

from woolview import outputs
from woolview.core.config import preset
from woolview.io import discover_dataset, load_pair
from woolview.core.encode import npz_bytes, png_bytes
from woolview.pipeline import register
from woolview.refine.confidence import line_confidence
from woolview.viz import draw_confidence, draw_matches, draw_overlay


def baseline_png(image: np.ndarray) -> bytes:
    arr = np.asarray(image)
    if arr.ndim == 3:
        arr = arr[:, :, ::-1]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(arr))
    assert ok
    return buf.tobytes()


def baseline_npz(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        for name, arr in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asanyarray(arr), allow_pickle=False)
            z.writestr(name + ".npy", member.getvalue())
    return buf.getvalue()


def _median_time(fn, runs: int) -> float:
    seconds = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        seconds.append(time.perf_counter() - t0)
    return statistics.median(seconds)


def _alternate(a, b, runs: int) -> tuple[float, float]:
    ta, tb = [], []
    for _ in range(runs):
        ta.append(_median_time(a, 1))
        tb.append(_median_time(b, 1))
    return statistics.median(ta), statistics.median(tb)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--pair", default="fleece00/00")
    ap.add_argument("--preset", default="sparse")
    ap.add_argument("--runs", type=int, default=7)
    args = ap.parse_args()
    pairs = {p.name: p for p in discover_dataset(dataset_path(args.dataset))}
    dp = pairs[args.pair]
    pair = load_pair(dp.before, dp.after)
    result = register(pair, preset(args.preset))
    print(f"{machine()}; {args.pair} ({pair.shape[1]} x {pair.shape[0]}), {args.preset}")

    pictures = {
        "matches.png": draw_matches(pair.before, pair.after, result.putative, result.inliers),
        "confidence.png": draw_confidence(pair.before, result.confidence, removed=result.removed),
        "overlay.png": draw_overlay(
            pair.before, result.removed, result.skirting_line, before_mask=result.before_mask,
            line_confidence=line_confidence(result.confidence, result.skirting_line,
                                            removed=result.removed),
            low_confidence=outputs.LOW_CONFIDENCE),
        "warped_after.png": result.warped_after(pair.after),
        "removed.png": result.removed.astype(np.uint8) * 255,
    }
    arrays = {
        "map_x": result.map_x.astype(np.float32), "map_y": result.map_y.astype(np.float32),
        "removed": result.removed.astype(np.uint8),
        "before_mask": result.before_mask.astype(np.uint8),
        "after_mask": result.after_mask.astype(np.uint8),
        "confidence": result.confidence.astype(np.float16),
    }

    print("\n| file | baseline s | now s | speed-up | baseline MB | now MB | same content |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    totals = np.zeros(4)
    for name, image in pictures.items():
        tb, tn = _alternate(lambda: baseline_png(image), lambda: png_bytes(image), args.runs)
        b, n = baseline_png(image), png_bytes(image)
        same = all(np.array_equal(cv2.imdecode(np.frombuffer(x, np.uint8), cv2.IMREAD_UNCHANGED),
                                  cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_UNCHANGED))
                   for x in (n,))
        totals += (tb, tn, len(b), len(n))
        print(f"| {name} | {tb:.3f} | {tn:.3f} | {tb / tn:.1f}x | {len(b) / 1e6:.2f} | "
              f"{len(n) / 1e6:.2f} | {'yes' if same else 'NO'} |")
    tb, tn = _alternate(lambda: baseline_npz(arrays), lambda: npz_bytes(arrays), args.runs)
    b, n = baseline_npz(arrays), npz_bytes(arrays)
    with np.load(io.BytesIO(b)) as x, np.load(io.BytesIO(n)) as y:
        same = all(np.array_equal(x[k], y[k], equal_nan=True) for k in arrays)
    totals += (tb, tn, len(b), len(n))
    print(f"| registration.npz | {tb:.3f} | {tn:.3f} | {tb / tn:.1f}x | {len(b) / 1e6:.2f} | "
          f"{len(n) / 1e6:.2f} | {'yes' if same else 'NO'} |")
    print(f"| all | {totals[0]:.3f} | {totals[1]:.3f} | {totals[0] / totals[1]:.1f}x | "
          f"{totals[2] / 1e6:.2f} | {totals[3] / 1e6:.2f} | |")

    with tempfile.TemporaryDirectory() as tmp:
        def save(encoders) -> None:
            outputs.png_bytes, outputs.npz_bytes = encoders
            outputs.save_result(result, pair, tmp)

        tb, tn = _alternate(lambda: save((baseline_png, baseline_npz)),
                            lambda: save((png_bytes, npz_bytes)), args.runs)
        outputs.png_bytes, outputs.npz_bytes = png_bytes, npz_bytes
    print(f"\nsave_result (drawing and encoding on two threads, files written): "
          f"baseline {tb:.3f} s, now {tn:.3f} s ({tb / tn:.1f}x)")

    rng = np.random.default_rng(0)
    track = {"times": np.arange(60.0),
             "positions_m": np.cumsum(rng.normal(0.0, 1e-4, (60, 20_000, 2)), axis=0)
             + rng.random((1, 20_000, 2)),
             "damage": rng.random((60, 20_000)).astype(np.float32)}

    def savez_compressed() -> bytes:
        buf = io.BytesIO()
        np.savez_compressed(buf, **track)
        return buf.getvalue()

    tb, tn = _alternate(savez_compressed, lambda: npz_bytes(track), args.runs)
    print(f"atomic_save_npz's encoding of a 60-frame, 20,000-particle track: "
          f"np.savez_compressed {tb:.3f} s ({len(savez_compressed()) / 1e6:.2f} MB), "
          f"npz_bytes {tn:.3f} s ({len(npz_bytes(track)) / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
