"""Kill test (issue 11): ``woolview register`` interrupted at random moments.

The bundled sample pair is registered in a subprocess, which is sent SIGINT,
SIGKILL or SIGTERM after a delay drawn from a seeded RNG, either anywhere in the
run or while it writes its folder (the interesting part, a few tenths of a
second). Some runs start in a fresh folder, some rerun a finished ``rigid``
folder with the ``sparse`` preset, some go on in whatever the last kill left.
After every kill the folder must be absent or empty, or complete and
self-consistent (:func:`woolview.outputs.load_result` verifies it, and it
is one of the presets run into it, never a mix), or refused as incomplete and
marked with ``INCOMPLETE.txt``. A Ctrl-C or SIGTERM must print ``error:
interrupted`` with exit code 130 / 143 and leave no temporary file. A last,
uninterrupted run must clean what SIGKILL left.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from woolview.core.errors import IncompleteResultError
from woolview.outputs import INCOMPLETE, MANIFEST, RESULT_FILES, load_result

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_data"
SHAPE = (514, 1232)

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")


def _start(out: Path, preset: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "woolview.cli", "register", str(SAMPLE / "before.png"),
         str(SAMPLE / "after.png"), "-o", str(out), "-q", "--preset", preset],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        # a shell that started pytest in the background may have left SIGINT ignored
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


@dataclass
class Timing:
    first_write: float
    """Seconds from start to the first result file landing, in an uninterrupted run."""
    last_write: float
    """Seconds from start to the manifest landing (the folder complete)."""


def _reference(out: Path, preset: str) -> Timing:
    start = time.time()
    proc = _start(out, preset)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    result = load_result(out)
    assert result.manifest["preset"] == preset
    first = (out / "registration.npz").stat().st_mtime - start
    last = (out / MANIFEST).stat().st_mtime - start
    return Timing(max(first, 0.0), max(last, first, 0.0))


def _listing(out: Path) -> dict[str, int]:
    """Names and modification times (ns) of what is in ``out``."""
    return {p.name: p.stat().st_mtime_ns for p in out.iterdir()} if out.is_dir() else {}


def _temporaries(out: Path) -> list[Path]:
    return sorted(out.glob(".*.tmp")) if out.is_dir() else []


def _check(out: Path, possible: set[str]) -> str:
    """The folder's state after a kill: ``absent``, ``complete <preset>`` or ``incomplete``."""
    visible = [p for p in out.iterdir() if not p.name.startswith(".")] if out.is_dir() else []
    if not visible:
        return "absent"
    try:
        result = load_result(out)
    except IncompleteResultError:
        assert (out / INCOMPLETE).is_file(), sorted(p.name for p in visible)
        return "incomplete"
    preset = result.manifest["preset"]
    assert preset in possible and result.report["config"]["preset"] == preset
    assert set(result.manifest["files"]) == set(RESULT_FILES.values())
    assert result.arrays["map_x"].shape == SHAPE and not (out / INCOMPLETE).exists()
    return f"complete {preset}"


# (start, preset, signal, window): start "fresh" (no folder), "finished" (a copy of a
# finished rigid result) or "left" (what the previous kill left)
EVENTS = [
    ("fresh", "rigid", signal.SIGINT, "write"),
    ("left", "sparse", signal.SIGKILL, "write"),
    ("finished", "sparse", signal.SIGINT, "write"),
    ("finished", "sparse", signal.SIGKILL, "write"),
    ("left", "rigid", signal.SIGKILL, "run"),
    ("fresh", "sparse", signal.SIGINT, "run"),
    ("finished", "sparse", signal.SIGTERM, "write"),
    ("left", "rigid", signal.SIGINT, "run"),
    ("finished", "sparse", signal.SIGKILL, "run"),
    ("left", "sparse", signal.SIGKILL, "write"),
    ("left", "rigid", signal.SIGINT, "write"),
    ("finished", "sparse", signal.SIGTERM, "run"),
]


def test_register_killed_at_random_moments(tmp_path: Path) -> None:
    finished = tmp_path / "finished_rigid"
    timing = {"rigid": _reference(finished, "rigid"),
              "sparse": _reference(tmp_path / "reference_sparse", "sparse")}
    print("\nuninterrupted runs:", timing)
    rng = np.random.default_rng(11)
    outcomes: Counter[str] = Counter()
    out = tmp_path / "out"
    possible: set[str] = set()
    for k, (start, preset, sig, window) in enumerate(EVENTS):
        if start != "left":
            shutil.rmtree(out, ignore_errors=True)
            possible = set()
            if start == "finished":
                shutil.copytree(finished, out)
                possible = {"rigid"}
        possible.add(preset)
        untouched = _listing(out)
        t = timing[preset]
        low = 0.0 if window == "run" else max(0.0, t.first_write - 0.15)
        delay = float(rng.uniform(low, t.last_write + 0.05))
        proc = _start(out, preset)
        time.sleep(delay)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        rc = proc.returncode
        state = _check(out, possible)
        what = f"event {k}: {start} {preset} {sig.name} at {delay:.2f} s -> rc {rc}, {state}"
        if rc == 0:
            assert state == f"complete {preset}", what
        elif sig == signal.SIGKILL:
            assert rc == -signal.SIGKILL, what
        elif rc == -signal.SIGINT:
            # Ctrl-C while the interpreter starts, before it reaches the command line
            # (whose imports turn Ctrl-C into "interrupted"): Python's own exit, and
            # nothing touched
            assert "woolview/cli.py" not in err and _listing(out) == untouched, (what, err)
        else:
            expected = 130 if sig == signal.SIGINT else 143
            assert rc == expected, (what, err)
            assert err.strip().splitlines()[-1] == "error: interrupted", (what, err)
            assert "Traceback" not in err, (what, err)
            assert not _temporaries(out), (what, _temporaries(out))
        print(what)
        outcomes[f"{sig.name} rc={rc} {state}"] += 1
        outcomes["temporaries left"] += len(_temporaries(out))
    # the next, uninterrupted run cleans what the kills left, a stale temporary included
    out.mkdir(exist_ok=True)
    (out / ".registration.npz.deadbeef.tmp").write_bytes(b"left by a killed run")
    proc = _start(out, "sparse")
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert not _temporaries(out) and not (out / INCOMPLETE).exists()
    assert load_result(out).manifest["preset"] == "sparse"
    print("\nkill outcomes:", dict(sorted(outcomes.items())))
    assert sum(v for k, v in outcomes.items() if k != "temporaries left") == len(EVENTS)
