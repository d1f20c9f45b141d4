"""Two ``woolview eval`` folders of one method side by side: per pair, pooled, and how sure.

    python benchmarks/compare_evals.py BASELINE_OUT OUT [--method dense] [--baseline-method M]
                                       [--as-found]

For runs that differ in what one ``eval`` cannot put side by side, such as the
classifiers (``--held-out-models`` applies to every method of a run): one dense
classifier set in BASELINE_OUT, another in OUT. Reads each folder's moved markers
(``unmarked/markers.csv``, the truth on the unmarked photos; ``--as-found``: the
markers as found) and prints per pair the moved median of both and its change, then the
pooled moved median, mean and p90 of both with the change's 95 % interval, drawing
whole pairs again, the same pairs for both runs
(:func:`woolview.eval.bootstrap.paired_difference`), and how many pairs got worse by
more than 2 px. The two runs must score the same markers of the same pairs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

try:
    import woolview  # noqa: F401
except ImportError:  # running from a checkout without an install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import moved_markers_by_pair  # noqa: E402

from woolview.eval.bootstrap import paired_difference  # noqa: E402

WORSE_PX = 2.0
"""A pair whose moved median rises by more than this counts as worse."""


def errors_by_pair(out: Path, method: str, as_found: bool) -> dict[str, np.ndarray]:
    """Per pair, the errors of ``method``'s moved markers in the order of ``markers.csv``."""
    _, rows = moved_markers_by_pair(out, method, as_found)
    return {pair: np.array([float(r["error_px"]) for r in rs]) for pair, rs in rows.items()}


def _pooled_mean(values: list[np.ndarray], draws: np.ndarray) -> np.ndarray:
    sums = np.array([v.sum() for v in values])[draws].sum(axis=1)
    counts = np.array([len(v) for v in values])[draws].sum(axis=1)
    return sums / np.maximum(counts, 1)


def mean_difference(values: list[np.ndarray], reference: list[np.ndarray],
                    seed: int = 0) -> tuple[float, float]:
    """95 % interval of the change in the pooled mean, the same pairs drawn for both."""
    from woolview.eval.bootstrap import interval, pair_draws

    picks = pair_draws(len(values), seed=seed)
    return interval(_pooled_mean(values, picks) - _pooled_mean(reference, picks))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("baseline", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--method", default="dense")
    ap.add_argument("--baseline-method", default=None, help="default: --method")
    ap.add_argument("--as-found", action="store_true",
                    help="the markers as found, not the truth on the unmarked photos")
    args = ap.parse_args(argv)
    base = errors_by_pair(args.baseline, args.baseline_method or args.method, args.as_found)
    now = errors_by_pair(args.out, args.method, args.as_found)
    if set(base) != set(now):
        raise SystemExit(f"the runs score other pairs: {sorted(set(base) ^ set(now))}")
    pairs = sorted(base)
    for p in pairs:
        if len(base[p]) != len(now[p]):
            raise SystemExit(f"{p}: {len(base[p])} moved markers against {len(now[p])}")
    truth = "markers as found" if args.as_found else "truth on the unmarked photos"
    print(f"{args.method}: {args.out} against {args.baseline}, moved markers, {truth}")
    print()
    print("| pair | moved | baseline median px | now median px | change px |")
    print("| --- | --- | --- | --- | --- |")
    worse = []
    for p in pairs:
        b, n = float(np.median(base[p])), float(np.median(now[p]))
        if n - b > WORSE_PX:
            worse.append(p)
        print(f"| {p} | {len(now[p])} | {b:.1f} | {n:.1f} | {n - b:+.1f} |")
    b_all, n_all = np.concatenate([base[p] for p in pairs]), np.concatenate([now[p] for p in pairs])
    bv, nv = [base[p] for p in pairs], [now[p] for p in pairs]
    print()
    print("| pooled | baseline px | now px | change px | 95 % interval of the change |")
    print("| --- | --- | --- | --- | --- |")
    for name, q in (("median", 50.0), ("p90", 90.0)):
        b, n = np.percentile(b_all, q), np.percentile(n_all, q)
        lo, hi = paired_difference(nv, bv, q)
        print(f"| {name} | {b:.1f} | {n:.1f} | {n - b:+.1f} | [{lo:+.1f}, {hi:+.1f}] |")
    lo, hi = mean_difference(nv, bv)
    print(f"| mean | {b_all.mean():.1f} | {n_all.mean():.1f} | {n_all.mean() - b_all.mean():+.1f} "
          f"| [{lo:+.1f}, {hi:+.1f}] |")
    print()
    print(f"{len(pairs)} pairs, {len(n_all)} moved markers; worse by more than {WORSE_PX:.0f} px: "
          f"{', '.join(worse) if worse else 'none'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
