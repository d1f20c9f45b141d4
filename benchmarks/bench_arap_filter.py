"""Speed and accuracy of the ARAP rigidity outlier filter (thesis Algorithm 1).

Run ``python benchmarks/bench_arap_filter.py``; add ``--tau-sweep`` for the
experiments behind the default ``tau`` (synthetic sweep, plus SIFT matches of the
real fleece pairs when ``../shared/fleece_dataset`` is present).

Synthetic matches: before points uniform in a fleece-like ellipse of a 2464 x 1028
frame; the after points follow a smooth non-rigid warp (sinusoidal bend of 80 px,
a band stretched 30% in x, a bump stretched 30% radially, a 4 degree rotation)
plus 1 px Gaussian noise; 50% of the matches are replaced by uniform random after
points. Times are the median of 5 runs after one warm-up call.

Baseline, measured in the same run: the naive full recompute (numpy; every step
builds a fresh k-d tree on the alive points and recomputes every residual). It runs
to the end for N <= 2000 (one run), where it must prune exactly the same matches as
the fast filter. For larger N it runs its first 100 steps, and its time is
extrapolated to the number of steps the fast filter took, with the per-step cost
taken proportional to the number of alive points (which falls from N to N - steps).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

try:
    import woolview  # noqa: F401
except ImportError:  # running from a checkout without an install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import DATASET, machine  # noqa: E402

from woolview.filtering.arap import (  # noqa: E402
    DEFAULT_K,
    DEFAULT_TAU,
    arap_filter,
    rigidity_residuals,
)

W, H = 2464.0, 1028.0
NAIVE_FULL_MAX_N = 2000
NAIVE_CAPPED_STEPS = 100


def smooth_warp(p: np.ndarray, stretch: float = 0.3) -> np.ndarray:
    x, y = p[:, 0], p[:, 1]
    c, s = 0.6 * W, 150.0
    x2 = x + stretch * s * np.tanh((x - c) / s)
    cx, cy, sb = 0.3 * W, 0.5 * H, 120.0
    g = np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * sb**2))
    x2 = x2 + stretch * (x - cx) * g
    y2 = y + stretch * (y - cy) * g + 80.0 * np.sin(np.pi * x / W)
    a = np.deg2rad(4.0)
    xc, yc = x2 - W / 2, y2 - H / 2
    return np.column_stack(
        [np.cos(a) * xc - np.sin(a) * yc + W / 2 + 15, np.sin(a) * xc + np.cos(a) * yc + H / 2]
    )


def synthetic_matches(n: int, outlier_frac: float, noise: float = 1.0, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 2 * np.pi, n)
    r = np.sqrt(rng.uniform(0, 1, n))
    f1 = np.column_stack([W / 2 + 0.45 * W * r * np.cos(t), H / 2 + 0.45 * H * r * np.sin(t)])
    f2 = smooth_warp(f1) + rng.normal(0, noise, (n, 2))
    outlier = np.zeros(n, bool)
    outlier[rng.permutation(n)[: int(round(outlier_frac * n))]] = True
    f2[outlier] = rng.uniform([0, 0], [W, H], (outlier.sum(), 2))
    return f1, f2, ~outlier


def precision_recall(inliers: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    tp = np.count_nonzero(inliers & truth)
    return tp / max(np.count_nonzero(inliers), 1), tp / np.count_nonzero(truth)


def naive_filter(f1, f2, k, tau, max_steps=None):
    """Algorithm 1 with a full recompute per step; returns (prune order, steps run)."""
    alive = np.ones(len(f1), bool)
    order = []
    while max_steps is None or len(order) < max_steps:
        idx = np.flatnonzero(alive)
        if len(idx) < k + 1:
            break
        _, local = cKDTree(f1[idx]).query(f1[idx], k=k + 1)
        res = rigidity_residuals(f1[idx], f2[idx], local[:, 1:])
        worst = int(np.argmax(res))
        if res[worst] < tau:
            break
        alive[idx[worst]] = False
        order.append(idx[worst])
    return np.array(order, dtype=np.intp)


def timed(fn, repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def speed_table() -> None:
    k, tau = DEFAULT_K, DEFAULT_TAU
    print(f"ARAP filter, k={k}, tau={tau}, 50% outliers, smooth warp, 1 px noise; {machine()}")
    f1, f2, _ = synthetic_matches(500, 0.5)
    t0 = time.perf_counter()
    arap_filter(f1, f2)
    print(f"first call: {time.perf_counter() - t0:.2f} s\n")
    header = (
        f"{'N':>6} {'pruned':>7} {'fast s':>8} {'precision':>9} {'recall':>7} "
        f"{'naive s':>9} {'naive how':>22} {'speed-up':>9}"
    )
    print(header)
    print("-" * len(header))
    for n in (1000, 2000, 5000, 10000):
        f1, f2, truth = synthetic_matches(n, 0.5, seed=n)
        result = arap_filter(f1, f2)
        fast = timed(lambda: arap_filter(f1, f2))
        precision, recall = precision_recall(result.inliers, truth)
        if n <= NAIVE_FULL_MAX_N:
            t0 = time.perf_counter()
            order = naive_filter(f1, f2, k, tau)
            naive = time.perf_counter() - t0
            how = "full run"
            if not np.array_equal(order, result.prune_order):
                how = "full run, DIFFERENT!"
        else:
            t0 = time.perf_counter()
            order = naive_filter(f1, f2, k, tau, max_steps=NAIVE_CAPPED_STEPS)
            per_step = (time.perf_counter() - t0) / len(order)
            steps = result.iterations
            naive = per_step * steps * (n - steps / 2) / (n - len(order) / 2)
            how = f"{NAIVE_CAPPED_STEPS} steps, extrapol."
            if not np.array_equal(order, result.prune_order[: len(order)]):
                how += " DIFF!"
        print(
            f"{n:>6} {result.iterations:>7} {fast:>8.4f} {precision:>9.4f} {recall:>7.4f} "
            f"{naive:>9.2f} {how:>22} {naive / fast:>8.0f}x"
        )


def tau_sweep(taus=(0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 4.0)) -> None:
    print("\nSynthetic sweep (3 seeds each): precision / recall")
    print(f"{'N':>5} {'outl':>5} {'noise':>5}  " + "  ".join(f"{t:>11}" for t in taus))
    for n in (1000, 5000):
        for frac in (0.3, 0.5, 0.6):
            for noise in (0.5, 1.0, 2.0):
                cells = []
                for tau in taus:
                    pr = [
                        precision_recall(arap_filter(f1, f2, tau=tau).inliers, truth)
                        for f1, f2, truth in (
                            synthetic_matches(n, frac, noise, seed) for seed in range(3)
                        )
                    ]
                    p, r = np.mean(pr, axis=0)
                    cells.append(f"{p:.3f}/{r:.3f}")
                print(f"{n:>5} {frac:>5.1f} {noise:>5.1f}  " + "  ".join(cells))
    real_sweep(taus)


def sift_matches(before: Path, after: Path, ratio: float = 0.8):
    import cv2

    a = cv2.imread(str(before), cv2.IMREAD_GRAYSCALE)
    b = cv2.imread(str(after), cv2.IMREAD_GRAYSCALE)
    sift = cv2.SIFT_create()
    ka, da = sift.detectAndCompute(a, None)
    kb, db = sift.detectAndCompute(b, None)
    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2)
    good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < ratio * p[1].distance]
    f1 = np.array([ka[m.queryIdx].pt for m in good], dtype=np.float64)
    f2 = np.array([kb[m.trainIdx].pt for m in good], dtype=np.float64)
    return f1, f2


def disagreement(f1, f2, keep, kk: int = 6) -> np.ndarray:
    """|displacement - median displacement of the kk nearest kept matches (not itself)|."""
    kept = np.flatnonzero(keep)
    disp = f2 - f1
    _, idx = cKDTree(f1[kept]).query(f1, k=kk + 1)
    nb = kept[idx]
    own = nb == np.arange(len(f1))[:, None]
    # Drop the match itself (or the farthest one when it is not kept).
    drop = np.where(own.any(axis=1), own.argmax(axis=1), kk)
    nb = np.array([np.delete(row, d) for row, d in zip(nb, drop)])
    return np.linalg.norm(disp - np.median(disp[nb], axis=1), axis=1)


def real_sweep(taus) -> None:
    if not DATASET.is_dir():
        print(f"\n(real-data sweep skipped: no dataset at {DATASET})")
        return
    print(
        "\nReal fleece pairs, SIFT + Lowe ratio 0.8, no ground truth. Proxy: a match"
        " 'disagrees' when its displacement is > 20 px off the median of its 6 nearest"
        " kept matches, 'agrees' when < 4 px. Columns: kept / kept-but-disagreeing /"
        " pruned-but-agreeing."
    )
    totals = np.zeros((len(taus), 3), dtype=int)
    for before in sorted(DATASET.glob("fleece*/??_00.png")):
        after = before.with_name(before.name.replace("_00.png", "_02.png"))
        if not after.exists():
            continue
        f1, f2 = sift_matches(before, after)
        cells = []
        for t, tau in enumerate(taus):
            keep = arap_filter(f1, f2, tau=tau).inliers
            dev = disagreement(f1, f2, keep)
            row = (keep.sum(), (keep & (dev > 20)).sum(), (~keep & (dev < 4)).sum())
            totals[t] += row
            cells.append("{}/{}/{}".format(*row))
        name = f"{before.parent.name}/{before.name[:2]}"
        print(f"{name:>12} {len(f1):>5}  " + "  ".join(f"{c:>14}" for c in cells))
    print(f"{'total':>12} {'':>5}  " + "  ".join(f"{'/'.join(map(str, r)):>14}" for r in totals))
    print("tau:" + " " * 16 + "  ".join(f"{t:>14}" for t in taus))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tau-sweep", action="store_true", help="also run the tau experiments")
    args = parser.parse_args()
    speed_table()
    if args.tau_sweep:
        tau_sweep()


if __name__ == "__main__":
    main()
