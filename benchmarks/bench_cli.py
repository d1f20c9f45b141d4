"""Wall time of the whole ``woolview register`` process, this checkout against a baseline.

    python benchmarks/bench_cli.py [DATASET] [--pair fleece00/00] [--presets rigid,sparse,dense]
                                   [--baseline 2037ec6] [--baseline-python PYTHON] [--runs 3]

Each run is a fresh process, ``python -m woolview.cli register BEFORE AFTER -o OUT
--preset P -q``, into a fresh output folder, timed from its start to its exit
(interpreter start, imports, loading the photos, the registration, writing every
output and the manifest). Per preset and tree: one warm-up run first (so numba's and
OpenCV's caches exist, and the page cache holds the photos), then ``--runs`` timed
runs, baseline and this checkout alternating; the figure is their median.

The baseline is a commit (default ``2037ec6``, the code as of issue 15) checked out
with ``git worktree add --detach`` into a temporary folder, removed afterwards; each
tree is run with ``PYTHONPATH`` pointing at it (and the working directory outside
both), and a process started the same way prints which ``woolview`` it imports
before any timing. ``--baseline-python`` runs the baseline with another interpreter
(another environment's libraries: ``--baseline HEAD --baseline-python V/bin/python``
times one tree under two environments). "now" is this checkout's working tree as it is, uncommitted
edits included.

The paired saving is the median over the runs of each baseline run's seconds minus
those of the run of this checkout right after it, with how many of those pairs this
checkout won: a slow spell of a shared VM shifts both runs of a pair alike, so it is
steadier than the difference of the two medians.

Each process's CPU seconds (user + system of all its threads, from
``getrusage(RUSAGE_CHILDREN)``) are printed beside its wall time: the work done,
where the wall time also shows how well the two cores were kept busy. (On a shared
VM both stretch alike when another tenant is busy.)

Also printed: ``register()``'s own stage seconds (``report.json``, median of the
timed runs) and whether the last run's ``registration.npz`` arrays and skirting line
equal the baseline's. Timings are printed, never asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT, dataset_path, git, machine

DEFAULT_BASELINE = "2037ec6"


def _env(tree: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree)
    env.pop("PYTHONSTARTUP", None)
    return env


def _imported_from(tree: Path, cwd: Path, python: str) -> str:
    """The ``woolview`` package a process started like the timed ones imports, and the
    versions of the libraries it uses."""
    code = ("import woolview, woolview.cli, numpy, scipy, cv2; print(woolview.__file__); "
            "print(f'numpy {numpy.__version__}, scipy {scipy.__version__}, "
            "opencv {cv2.__version__}')")
    lines = subprocess.run([python, "-c", code], env=_env(tree), cwd=cwd, check=True,
                           capture_output=True, text=True).stdout.strip().splitlines()
    out, versions = lines[0], lines[-1]
    if Path(out).resolve().parent != (tree / "woolview").resolve():
        raise SystemExit(f"a process with PYTHONPATH={tree} imports woolview from {out}, "
                         "not from that tree")
    return f"{out} ({python}: {versions})"


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _run_once(tree: Path, python: str, cwd: Path, before: Path, after: Path, preset: str,
              out: Path) -> tuple[float, float, dict]:
    """Wall seconds and CPU seconds (user + system, all threads) of one whole
    ``woolview register`` process, and its report.json."""
    cmd = [python, "-m", "woolview.cli", "register", str(before), str(after),
           "-o", str(out), "--preset", preset, "-q"]
    cpu0 = _children_cpu()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=_env(tree), cwd=cwd, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    cpu = _children_cpu() - cpu0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} (PYTHONPATH={tree}) failed with exit code "
                         f"{proc.returncode}:\n{proc.stderr[-2000:]}")
    report = json.loads((out / "report.json").read_text(encoding="utf-8"))
    return seconds, cpu, report


def _same_results(a: Path, b: Path) -> str:
    """Whether two register folders hold the same map arrays and skirting line."""
    import numpy as np

    with np.load(a / "registration.npz") as za, np.load(b / "registration.npz") as zb:
        common = sorted(set(za.files) & set(zb.files))
        differ = [k for k in common if not np.array_equal(za[k], zb[k], equal_nan=True)]
        only = sorted(set(za.files) ^ set(zb.files))
    line_a = json.loads((a / "skirting_line.geojson").read_text())["features"]
    line_b = json.loads((b / "skirting_line.geojson").read_text())["features"]
    geometry = [f["geometry"] for f in line_a] == [f["geometry"] for f in line_b]
    text = "arrays " + ("equal" if not differ else "differ: " + ", ".join(differ))
    if only:
        text += f" (only in one: {', '.join(only)})"
    return text + "; skirting line " + ("equal" if geometry else "differs")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--pair", default="fleece00/00", help="fleeceNN/SS: SS_00.png -> SS_02.png")
    ap.add_argument("--presets", default="rigid,sparse,dense")
    ap.add_argument("--baseline", default=DEFAULT_BASELINE,
                    help="commit to time beside this checkout (default %(default)s)")
    ap.add_argument("--baseline-python", default=sys.executable,
                    help="interpreter that runs the baseline (default: this one)")
    ap.add_argument("--no-baseline", action="store_true", help="time this checkout only")
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()

    fleece, session = args.pair.split("/")
    folder = dataset_path(args.dataset) / fleece
    before, after = folder / f"{session}_00.png", folder / f"{session}_02.png"
    for p in (before, after):
        if not p.is_file():
            raise SystemExit(f"no photo {p}")
    presets = [p.strip() for p in args.presets.split(",") if p.strip()]

    tmp = Path(tempfile.mkdtemp(prefix="woolview-bench-cli-"))
    cwd = tmp / "cwd"
    cwd.mkdir()
    trees: dict[str, Path] = {"now": ROOT}
    pythons = {"now": sys.executable, "baseline": args.baseline_python}
    worktree = None
    try:
        if not args.no_baseline:
            if git("cat-file", "-t", args.baseline) != "commit":
                raise SystemExit(f"--baseline {args.baseline} is not a commit")
            rev = git("rev-parse", "--short", args.baseline)
            worktree = tmp / f"baseline-{rev}"
            git("worktree", "add", "--detach", str(worktree), args.baseline)
            trees = {"baseline": worktree, "now": ROOT}
        head = git("rev-parse", "--short", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
        print(f"machine: {machine()}; pair {args.pair} ({before.name} -> {after.name}); "
              f"median of {args.runs} runs after 1 warm-up, per preset and tree")
        labels = {"now": f"now = working tree of {head}{' + uncommitted edits' if dirty else ''}"}
        if worktree is not None:
            labels["baseline"] = f"baseline = {args.baseline} ({git('log', '-1', '--format=%cs', args.baseline)})"
        for name, tree in trees.items():
            print(f"  {labels[name]}: imports {_imported_from(tree, cwd, pythons[name])}")
        print()

        seconds: dict[tuple[str, str], list[float]] = {}
        cpu: dict[tuple[str, str], list[float]] = {}
        stages: dict[tuple[str, str], dict[str, list[float]]] = {}
        same: dict[str, str] = {}
        n = 0
        for preset in presets:
            for name, tree in trees.items():
                n += 1
                t, _, _ = _run_once(tree, pythons[name], cwd, before, after, preset,
                                    tmp / f"out{n}")
                print(f"{preset:<7} {name:<9} warm-up {t:6.2f} s", flush=True)
                shutil.rmtree(tmp / f"out{n}")
            last: dict[str, Path] = {}
            for i in range(args.runs):
                for name, tree in trees.items():
                    n += 1
                    out = tmp / f"out{n}"
                    t, c, report = _run_once(tree, pythons[name], cwd, before, after, preset,
                                             out)
                    seconds.setdefault((preset, name), []).append(t)
                    cpu.setdefault((preset, name), []).append(c)
                    st = stages.setdefault((preset, name), {})
                    for k, v in report["seconds"].items():
                        st.setdefault(k, []).append(v)
                    st.setdefault("register()", []).append(report["total_seconds"])
                    print(f"{preset:<7} {name:<9} run {i + 1}  {t:6.2f} s  ({c:.2f} s CPU)",
                          flush=True)
                    if name in last:
                        shutil.rmtree(last[name])
                    last[name] = out
            if "baseline" in last:
                same[preset] = _same_results(last["baseline"], last["now"])
            for out in last.values():
                shutil.rmtree(out)

        print("\nregister()'s own stage seconds (report.json, median of the timed runs):")
        for (preset, name), st in stages.items():
            cells = "  ".join(f"{k} {statistics.median(v):.2f}" for k, v in st.items())
            print(f"  {preset:<7} {name:<9} {cells}")
        if same:
            print("\nresults of the last run, now against baseline:")
            for preset, text in same.items():
                print(f"  {preset:<7} {text}")

        print("\nwhole `woolview register` process, seconds (median of "
              f"{args.runs}; min-max), and its CPU seconds (user + system of all its "
              "threads, median):\n")
        if worktree is not None:
            print("| preset | baseline s | now s | speed-up | paired saving s | baseline CPU s "
                  "| now CPU s |")
            print("| --- | --- | --- | --- | --- | --- | --- |")
        else:
            print("| preset | now s | now CPU s |")
            print("| --- | --- | --- |")

        def cell(values: list[float]) -> str:
            return f"{statistics.median(values):.2f} ({min(values):.2f}-{max(values):.2f})"

        for preset in presets:
            now, cpu_now = seconds[(preset, "now")], statistics.median(cpu[(preset, "now")])
            if worktree is None:
                print(f"| {preset} | {cell(now)} | {cpu_now:.2f} |")
                continue
            base = seconds[(preset, "baseline")]
            cpu_base = statistics.median(cpu[(preset, "baseline")])
            speed = statistics.median(base) / statistics.median(now)
            saved = [b - n for b, n in zip(base, now)]
            wins = sum(d > 0 for d in saved)
            print(f"| {preset} | {cell(base)} | {cell(now)} | {speed:.2f}x | "
                  f"{statistics.median(saved):+.2f} ({wins}/{len(saved)} faster) | "
                  f"{cpu_base:.2f} | {cpu_now:.2f} |")
    finally:
        if worktree is not None and worktree.exists():
            done = subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force",
                                   str(worktree)], capture_output=True, text=True)
            if done.returncode != 0:
                print(f"warning: could not remove the worktree {worktree}: "
                      f"{done.stderr.strip()}", file=sys.stderr)
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
