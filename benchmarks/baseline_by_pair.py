"""Each pair's moved median, this checkout against a baseline commit, on today's marker truth.

    python benchmarks/baseline_by_pair.py [DATASET] [--baseline 2037ec6] [--preset dense]
                                          [--eval OUT --method dense] [--work DIR]
                                          [--pairs fleece03/00,fleece04] [--held-out-train]

A baseline's own ``woolview eval`` scores it against the marker truth of its own day. The
truth has changed since (the marker detection and pairing, and the truth on the unmarked
photos), so a pair's figure from then and one from now can differ by the truth alone. This
script registers every pair with both trees, then scores both maps with this checkout's
truth, as found and on the unmarked photos (``woolview.markers.truth.load_marker_truths``,
the same as ``woolview eval``): a marker counts as moved when its true displacement on that
truth passes ``MOVED_PX``, each map is read at the markers as ``eval`` reads it
(``woolview.eval.metrics.sample_map``), and markers it leaves undefined are left out.

The baseline (default ``2037ec6``, the code as of issue 15) is checked out with ``git
worktree add --detach`` into ``--work`` and registers each pair with ``python -m
woolview.cli register BEFORE AFTER -o DIR --preset P -q`` and ``PYTHONPATH`` at it; this
checkout does the same. Both use their shipped dense classifier, trained on all the shared
fleeces. With ``--held-out-train`` the baseline scores each fleece with a classifier of its
own code trained without it instead: per fleece, a worktree of its own, a folder that
links the other fleeces, and the baseline's training command run on it, which writes over
the worktree's shipped classifier (the default suits ``2037ec6``; for another baseline
give its ``woolview.cli`` arguments, with ``{dataset}``, ``{tree}`` and ``{val}``, a fleece
for the AUC it reports). ``--eval OUT`` also lists ``--method``'s figures from a
``woolview eval`` folder, such as one scored with classifiers that never saw the pair's
fleece (``--held-out-models``). With ``--work`` the registrations are kept there and not
made again on the next run (delete the folder after a code change).

Printed: per pair, the moved markers and their median error for each tree and truth, the
change, the pooled moved median, mean and p90, and the pairs more than 2 px worse than the
baseline.
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import subprocess
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

import numpy as np

from _common import ROOT, dataset_path, git, machine

DEFAULT_BASELINE = "2037ec6"
DEFAULT_TRAIN = "train-dense {dataset} -o {tree}/resources/dense_mlp.pt --val-fleeces {val} -q"
"""``2037ec6``'s ``train-dense``, writing over its shipped classifier (another baseline may
keep its classifier elsewhere: give its arguments)."""
WORSE_PX = 2.0
"""A pair whose moved median rises by more than this is listed (issue 15's limit)."""


def _register(tree: Path, before: Path, after: Path, preset: str, out: Path) -> None:
    if (out / "registration.npz").is_file():
        return
    env = {**os.environ, "PYTHONPATH": str(tree)}
    done = subprocess.run(
        [sys.executable, "-m", "woolview.cli", "register", str(before), str(after), "-o",
         str(out), "--preset", preset, "-q"],
        env=env, cwd=tempfile.gettempdir(), capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{tree.name}: register {before} failed:\n{done.stderr[-2000:]}")


def _train_without(tree: Path, ds: Path, root: Path, fleece: str, fleeces: list[str],
                   template: str) -> None:
    """The baseline's own classifier, trained on a folder that links every fleece but
    ``fleece``, written where the baseline reads its shipped one."""
    others = [f for f in fleeces if f != fleece]
    if not others:
        raise SystemExit(f"no fleece besides {fleece} to train on")
    ds.mkdir(parents=True, exist_ok=True)
    for f in others:
        link = ds / f
        if not link.exists():
            link.symlink_to(root.resolve() / f, target_is_directory=True)
    cmd = template.format(dataset=ds, tree=tree, val=others[-1]).split()
    env = {**os.environ, "PYTHONPATH": str(tree)}
    print(f"  training {tree.name}'s classifier without {fleece}", flush=True)
    done = subprocess.run([sys.executable, "-m", "woolview.cli", *cmd], env=env,
                          cwd=tempfile.gettempdir(), capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"training without {fleece} failed:\n{done.stderr[-2000:]}")


def moved_errors(map_x: np.ndarray, map_y: np.ndarray, truth) -> np.ndarray:
    """The errors of a map at a truth's moved markers seen after (NaN-free)."""
    from woolview.eval.markers_error import MOVED_PX
    from woolview.eval.metrics import sample_map

    seen = ~truth.removed
    b, a = truth.before_xy[seen], truth.after_xy[seen]
    if not len(b):
        return np.zeros(0)
    pred = sample_map(map_x, map_y, b)
    err = np.linalg.norm(pred - a, axis=1)
    moved = (np.linalg.norm(a - b, axis=1) > MOVED_PX) & np.isfinite(err)
    return err[moved]


def _from_eval(out: Path, method: str) -> dict[tuple[str, str], list[float]]:
    errors: dict[tuple[str, str], list[float]] = defaultdict(list)
    for truth, table in (("found", out / "markers.csv"), ("unmarked", out / "unmarked/markers.csv")):
        if not table.is_file():
            raise SystemExit(f"no {table}")
        with open(table, newline="") as f:
            for row in csv.DictReader(f):
                if row["method"] == method and row["moved"] == "True" and row["error_px"]:
                    errors[(row["pair"], truth)].append(float(row["error_px"]))
    if not errors:
        raise SystemExit(f"no moved markers of method {method!r} in {out}")
    return errors


def _median(v) -> float:
    return float(np.median(v)) if len(v) else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--baseline", default=DEFAULT_BASELINE)
    ap.add_argument("--preset", default="dense")
    ap.add_argument("--eval", type=Path, help="a woolview eval folder to list beside")
    ap.add_argument("--method", default="dense", help="the --eval folder's method")
    ap.add_argument("--work", type=Path, help="keep the registrations here")
    ap.add_argument("--pairs", help="only these pairs or fleeces, comma-separated")
    ap.add_argument("--held-out-train", nargs="?", const=DEFAULT_TRAIN, default=None,
                    metavar="ARGS", help="train the baseline's classifier without each "
                    f"scored fleece: its CLI's arguments (default {DEFAULT_TRAIN!r})")
    args = ap.parse_args()

    from woolview.io.dataset import discover_dataset
    from woolview.markers.truth import load_marker_truths

    root = dataset_path(args.dataset)
    pairs = discover_dataset(root)
    if args.pairs:
        want = [p.strip() for p in args.pairs.split(",") if p.strip()]
        pairs = [p for p in pairs if any(p.name == w or p.fleece == w for w in want)]
    if not pairs:
        raise SystemExit("no pairs")
    if git("cat-file", "-t", args.baseline) != "commit":
        raise SystemExit(f"--baseline {args.baseline} is not a commit")
    rev = git("rev-parse", "--short", args.baseline)
    head = git("rev-parse", "--short", "HEAD")
    dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    work = args.work or Path(tempfile.mkdtemp(prefix="woolview-baseline-by-pair-"))
    listed = _from_eval(args.eval, args.method) if args.eval else None
    held_out = args.held_out_train is not None
    print(f"machine: {machine()}; preset {args.preset}; baseline {args.baseline}"
          f"{' with a classifier trained without each fleece' if held_out else ''}, now the "
          f"working tree of {head}{' + uncommitted edits' if dirty else ''}; both scored "
          "on this checkout's marker truth")
    made: list[Path] = []

    def baseline_tree(fleece: str) -> tuple[Path, Path]:
        """The baseline's tree for a fleece and the folder of its registrations."""
        fold = work / f"without-{fleece}" if held_out else work
        tree = fold / f"tree-{rev}"
        if not tree.is_dir():
            git("worktree", "add", "--detach", str(tree), args.baseline)
            made.append(tree)
        if held_out and not (fold / "trained").is_file():
            _train_without(tree, fold / "ds", root, fleece, fleeces, args.held_out_train)
            (fold / "trained").write_text("")
        return tree, fold / "baseline"

    fleeces = sorted({p.fleece for p in discover_dataset(root)})
    errors: dict[tuple[str, str, str], np.ndarray] = {}
    try:
        for dp in pairs:
            pair = dp.load()
            truth, on_unmarked = load_marker_truths(dp, (pair.before, pair.after))
            truths = {"found": truth, "unmarked": None if on_unmarked is None else on_unmarked[0]}
            for name in ("baseline", "now"):
                tree, outs = baseline_tree(dp.fleece) if name == "baseline" else (ROOT, work / "now")
                out = outs / dp.name.replace("/", "_")
                _register(tree, dp.before, dp.after, args.preset, out)
                with np.load(out / "registration.npz") as z:
                    mx, my = z["map_x"], z["map_y"]
                for t, tr in truths.items():
                    errors[(dp.name, name, t)] = (np.zeros(0) if tr is None
                                                  else moved_errors(mx, my, tr))
            print(f"  {dp.name} registered and scored", flush=True)
    finally:
        if args.work is None:
            for tree in made:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force",
                                str(tree)], capture_output=True)
            shutil.rmtree(work, ignore_errors=True)

    cols = ["baseline", "now"] + (["eval"] if listed else [])
    for t, title in (("found", "markers as found"), ("unmarked", "truth on the unmarked photos")):
        print(f"\nmoved median px, {title} (moved markers in brackets; change against the "
              "baseline):\n")
        head_cells = ["baseline", "now", "now - baseline"]
        if listed:
            head_cells += [f"eval {args.method}", "eval - baseline"]
        print("| pair | " + " | ".join(head_cells) + " |")
        print("|" + " --- |" * (len(head_cells) + 1))
        worse: dict[str, list[str]] = {c: [] for c in cols[1:]}
        pooled: dict[str, list[float]] = {c: [] for c in cols}
        for dp in pairs:
            b = errors[(dp.name, "baseline", t)]
            n = errors[(dp.name, "now", t)]
            e = np.asarray(listed.get((dp.name, t), [])) if listed else None
            row = [f"{_median(b):.1f} ({len(b)})", f"{_median(n):.1f} ({len(n)})",
                   f"{_median(n) - _median(b):+.1f}"]
            pooled["baseline"].extend(b)
            pooled["now"].extend(n)
            if _median(n) - _median(b) > WORSE_PX:
                worse["now"].append(f"{dp.name} {_median(n) - _median(b):+.1f}")
            if e is not None:
                pooled["eval"].extend(e)
                row += [f"{_median(e):.1f} ({len(e)})", f"{_median(e) - _median(b):+.1f}"]
                if _median(e) - _median(b) > WORSE_PX:
                    worse["eval"].append(f"{dp.name} {_median(e) - _median(b):+.1f}")
            print(f"| {dp.name} | " + " | ".join(row) + " |")
        cells = [f"{_median(pooled[c]):.1f} ({len(pooled[c])})" for c in cols]
        print("| pooled | " + " | ".join(
            [cells[0], cells[1], f"{_median(pooled['now']) - _median(pooled['baseline']):+.1f}"]
            + ([cells[2], f"{_median(pooled['eval']) - _median(pooled['baseline']):+.1f}"]
               if listed else [])) + " |")
        print("\npooled moved median / mean / p90 px: " + ", ".join(
            f"{c} {_median(v):.1f} / {np.mean(v):.1f} / {np.percentile(v, 90):.1f}"
            for c, v in pooled.items() if len(v)))
        for c, items in worse.items():
            print(f"\n{c}: pairs more than {WORSE_PX:g} px worse than the baseline: "
                  f"{', '.join(items) if items else 'none'}")


if __name__ == "__main__":
    main()
