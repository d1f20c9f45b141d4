"""Helpers shared by the benchmark scripts."""

from __future__ import annotations

import csv
import os
import platform
import subprocess
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATASET = ROOT.parent / "shared" / "fleece_dataset"


def dataset_path(arg: str | None = None) -> Path:
    path = Path(arg) if arg else Path(os.environ.get("WOOLVIEW_DATASET", DATASET))
    if not path.is_dir():
        raise SystemExit(f"dataset not found at {path}; pass its folder as the first argument")
    return path


def git(*args: str) -> str:
    """``git -C ROOT ARGS``'s output, stripped (a failure raises)."""
    return subprocess.run(["git", "-C", str(ROOT), *args], check=True, capture_output=True,
                          text=True).stdout.strip()


def machine() -> str:
    return f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}"


def moved_markers_by_pair(eval_out: Path, method: str,
                          as_found: bool) -> tuple[Path, dict[str, list[dict]]]:
    """The ``markers.csv`` rows of ``method``'s scored moved markers in a ``woolview eval``
    folder, by pair: the truth on the unmarked photos (``unmarked/``) or, with
    ``as_found``, the markers as found. Exits with a message where there are none."""
    table = eval_out / ("markers.csv" if as_found else "unmarked/markers.csv")
    if not table.is_file():
        raise SystemExit(f"no {table}; run woolview eval first")
    by_pair: dict[str, list[dict]] = defaultdict(list)
    with open(table, newline="") as f:
        for row in csv.DictReader(f):
            if (row["method"] == method and row["moved"] == "True" and row["error_px"]
                    and row["predicted_x"]):
                by_pair[row["pair"]].append(row)
    if not by_pair:
        raise SystemExit(f"no moved markers of method {method!r} in {table}")
    return table, by_pair
