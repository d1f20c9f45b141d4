"""Choose among methods (one setting each) with one fleece left out, from an eval run.

    woolview eval ../shared/fleece_dataset -o OUT --methods "sparse:filter.k=4,sparse:filter.k=5,..."
    python benchmarks/lofo_choice.py OUT [--methods M1,M2,...] [--criterion p90]

Reads ``OUT/markers.csv`` (the markers as found) and, where it exists,
``OUT/unmarked/markers.csv`` (the truth moved onto the unmarked photos). For each
truth and each fleece, the method whose pooled moved-marker figure (``--criterion``)
over the other fleeces is lowest is chosen, and that fleece is scored with it
(:func:`woolview.eval.leave_one_out.leave_one_fleece_out`). Printed: the choice per
fleece, the held-out pooled moved median / mean / p90, and each method's own figures
over all fleeces beside them (those are not held out).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

try:
    import woolview  # noqa: F401
except ImportError:  # running from a checkout without an install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from woolview.eval.leave_one_out import CRITERIA, by_fleece, leave_one_fleece_out  # noqa: E402


def moved_errors(path: Path, methods: list[str] | None) -> dict[str, dict]:
    """``{method: {fleece: errors}}`` of the moved markers in a ``markers.csv``."""
    pairs: dict[str, list[str]] = {}
    values: dict[str, list[float]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            if row["moved"] != "True" or (methods and row["method"] not in methods):
                continue
            pairs.setdefault(row["method"], []).append(row["pair"])
            values.setdefault(row["method"], []).append(float(row["error_px"] or "nan"))
    order = methods or list(pairs)
    missing = [m for m in order if m not in pairs]
    if missing:
        raise SystemExit(f"{path} has no moved markers of {', '.join(missing)}")
    return {m: by_fleece(pairs[m], values[m]) for m in order}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path, help="a `woolview eval` output folder")
    ap.add_argument("--methods", default="", help="candidates, comma-separated (default: all)")
    ap.add_argument("--criterion", default="p90", choices=CRITERIA)
    args = ap.parse_args()
    methods = [m.strip() for m in args.methods.split(",") if m.strip()] or None
    truths = [("as found", args.out / "markers.csv"),
              ("on the unmarked photos", args.out / "unmarked" / "markers.csv")]
    if not truths[0][1].is_file():
        raise SystemExit(f"no markers.csv in {args.out}: pass a `woolview eval` output folder")
    for name, path in truths:
        if not path.is_file():
            continue
        found = leave_one_fleece_out(moved_errors(path, methods), args.criterion)
        print(f"{name}: chosen by the pooled moved {args.criterion} of the other fleeces")
        for fleece, method in found.chosen.items():
            print(f"  without {fleece}: {method}")
        h = found.held_out
        print(f"  held out ({h['n']} moved markers): median {h['median']:.2f}  "
              f"mean {h['mean']:.2f}  p90 {h['p90']:.2f} px")
        for method, c in found.candidates.items():
            print(f"  {method:<40} all fleeces: median {c['median']:.2f}  mean {c['mean']:.2f}  "
                  f"p90 {c['p90']:.2f} px")


if __name__ == "__main__":
    main()
