"""The output folder of a registration: the map contract files, pictures, a report
and the manifest that says they belong together.

``save_result`` writes what ``woolview register`` promises (see the README):
``registration.npz`` and ``skirting_line.geojson`` (the contract), the overlay,
matches, warped-after, removed and confidence pictures, ``report.json``, and last
``manifest.json``: the size and SHA-256 of each of those files. ``load_result``
reads a folder back and accepts it only when the manifest is there and every
file matches it.

Each file is written atomically, but a set of files cannot be, so a folder is
marked while it is written:

1. the folder is checked before any work (:func:`prepare_output_dir`): it is a
   folder or can be made, it is writable, and no output would overwrite an input;
   temporaries of these files left by a killed run are removed then, so a run
   interrupted later leaves none;
2. ``INCOMPLETE.txt`` is written and an older ``manifest.json`` removed, so a
   rerun that is killed half-way cannot leave an old manifest beside new files;
3. the files are written, the folder synced, ``manifest.json`` written;
4. ``INCOMPLETE.txt`` is removed.

A kill at any moment leaves either a complete folder or one that
:func:`load_result` refuses (``INCOMPLETE.txt`` present or no manifest), and the
next run cleans it. A folder written by a woolview without manifests reads as
unverified. One writer per folder at a time.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .core.atomic import atomic_write_bytes, atomic_write_json, atomic_write_text, json_bytes
from .core.errors import IncompleteResultError, OutputError
from .core.types import ImagePair
from .core.encode import npz_bytes, png_bytes
from .io.images import save_image
from .refine.confidence import (
    LOW_CONFIDENCE,
    confidence_summary,
    line_confidence,
    registration_confidence,
)
from .viz import draw_confidence, draw_matches, draw_overlay

if TYPE_CHECKING:
    from .fitting import RegistrationResult

__all__ = ["CONTRACT_FILES", "INCOMPLETE", "MANIFEST", "RESULT_FILES", "ResultFolder",
           "clean_temporaries", "claimed_output_dir", "load_registration_npz", "load_result",
           "prepare_output_dir", "save_masks", "save_registration_npz", "save_result",
           "verify_result"]

CONTRACT_FILES = ("registration.npz", "skirting_line.geojson")
RESULT_FILES: dict[str, str] = {
    "registration": "registration.npz",
    "skirting_line": "skirting_line.geojson",
    "overlay": "overlay.png",
    "matches": "matches.png",
    "warped_after": "warped_after.png",
    "removed": "removed.png",
    "confidence": "confidence.png",
    "report": "report.json",
}
"""The files of a register folder that the manifest covers, by short name."""
MANIFEST = "manifest.json"
INCOMPLETE = "INCOMPLETE.txt"
MANIFEST_KIND = "woolview-register-result"
MANIFEST_FORMAT = 2
"""2: ``confidence.png`` and the ``confidence`` array; folders of format 1 (without
them) still verify and load."""
_FILES_OF_FORMAT = {1: tuple(n for k, n in RESULT_FILES.items() if k != "confidence"),
                    2: tuple(RESULT_FILES.values())}
REGISTRATION_ARRAYS = ("map_x", "map_y", "removed", "before_mask", "after_mask")
"""Arrays every ``registration.npz`` holds; format 2 adds ``confidence``."""
_OWN_NAMES = (*RESULT_FILES.values(), MANIFEST, INCOMPLETE)
_PROBE_PREFIX = ".woolview-probe-"
_INCOMPLETE_TEXT = (
    "woolview register is writing this folder, or was interrupted while writing it:\n"
    "its files may not belong together. Run woolview register again.\n"
)


# ---------------------------------------------------------------------------
# the folder, before any work


def prepare_output_dir(out_dir: str | Path, *, inputs: Sequence[str | Path | None] = (),
                       names: Sequence[str] = _OWN_NAMES) -> Path:
    """Check that ``out_dir`` can take the outputs, creating it if needed, and remove
    the temporaries of ``names`` that a killed run left in it (:func:`clean_temporaries`;
    one writer per folder at a time).

    Parameters
    ----------
    out_dir : the output folder
    inputs : paths of the inputs (photos); None entries are ignored
    names : file names that will be written into ``out_dir``

    Returns
    -------
    Path of the folder.

    Raises
    ------
    OutputError
        ``out_dir`` is a file or lies below one, cannot be created or written, or
        one of ``names`` in it is one of ``inputs`` (the same file, by
        :func:`os.path.samefile`: links included).
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise OutputError(f"output folder {out} is a file; give a folder")
    for name in names:
        target = out / name
        for source in inputs:
            if source is not None and _same_file(target, Path(source)):
                raise OutputError(f"writing {target} would overwrite the input {source}; "
                                  "choose another output folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise OutputError(f"cannot create output folder {out}: part of its path is a file"
                          ) from None
    except OSError as exc:
        raise OutputError(f"cannot create output folder {out}: {exc.strerror or exc}") from None
    try:
        fd, probe = tempfile.mkstemp(prefix=_PROBE_PREFIX, suffix=".tmp", dir=out)
        try:
            os.write(fd, b"probe")
        finally:
            os.close(fd)
            os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"output folder {out} is not writable: {exc.strerror or exc}") from None
    clean_temporaries(out, names)
    return out


@contextmanager
def claimed_output_dir(out_dir: str | Path, *, inputs: Sequence[str | Path | None] = (),
                       names: Sequence[str] = _OWN_NAMES) -> Iterator[Path]:
    """:func:`prepare_output_dir`, and remove the folder again if it did not exist,
    the work inside the ``with`` fails and nothing was written into it."""
    out = Path(out_dir)
    existed = out.exists()
    path = prepare_output_dir(out, inputs=inputs, names=names)
    try:
        yield path
    except BaseException:
        if not existed:
            try:
                path.rmdir()  # only succeeds while it is empty
            except OSError:
                pass
        raise


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def clean_temporaries(out_dir: str | Path, names: Sequence[str] = _OWN_NAMES) -> list[Path]:
    """Remove the temporaries of our files (``.<name>.*.tmp``, as the atomic writes
    make them) and writability probes that a killed run left in ``out_dir``.

    Returns
    -------
    The paths removed.
    """
    out = Path(out_dir)
    removed = []
    patterns = [f".{name}.*.tmp" for name in names] + [f"{_PROBE_PREFIX}*.tmp"]
    for pattern in patterns:
        for p in out.glob(pattern):
            try:
                p.unlink()
                removed.append(p)
            except FileNotFoundError:
                pass
    return removed


# ---------------------------------------------------------------------------
# writing


def save_registration_npz(path: str | Path, result: RegistrationResult) -> None:
    """``registration.npz``: ``map_x``, ``map_y`` (float32, NaN outside the before
    fleece) and ``removed`` (uint8), both fleece masks, and ``confidence`` (float16 in
    [0, 1], NaN outside the before fleece) when the result has one."""
    atomic_write_bytes(path, _registration_npz_bytes(result))


def _registration_npz_bytes(result: RegistrationResult) -> bytes:
    """The bytes of :func:`save_registration_npz`'s file."""
    arrays = {
        "map_x": result.map_x.astype(np.float32),
        "map_y": result.map_y.astype(np.float32),
        "removed": result.removed.astype(np.uint8),
        "before_mask": result.before_mask.astype(np.uint8),
        "after_mask": result.after_mask.astype(np.uint8),
    }
    if result.confidence is not None:
        arrays["confidence"] = result.confidence.astype(np.float16)
    return npz_bytes(arrays)


def load_registration_npz(path: str | Path) -> dict[str, np.ndarray]:
    """Arrays of a single ``registration.npz`` file (as the app exports it alone).

    A register folder is read with :func:`load_result`, which checks that the
    file belongs with the rest of the folder.
    """
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def save_result(
    result: RegistrationResult,
    pair: ImagePair,
    out_dir: str | Path,
    *,
    extra_report: dict | None = None,
) -> dict[str, Path]:
    """Write every output of a registration into ``out_dir``, then its manifest.

    Files: :data:`RESULT_FILES`, then ``manifest.json``. While they are written
    ``INCOMPLETE.txt`` marks the folder (see the module docstring). A result without
    a confidence map (a plain :func:`~woolview.fitting.fit`, such as the app's re-fit)
    gets one computed from its correspondences for the files (without the flow term;
    ``result`` itself is left as it is).

    Returns
    -------
    dict mapping a short name to the written path (the manifest not included).

    Raises
    ------
    OutputError
        The folder cannot be written, or an output would overwrite one of the
        pair's photos.
    """
    from .skirting import to_geojson  # SciPy and scikit-image: imported when needed

    out = prepare_output_dir(out_dir, inputs=(pair.before_path, pair.after_path))
    atomic_write_text(out / INCOMPLETE, _INCOMPLETE_TEXT)
    _unlink(out / MANIFEST)
    paths = {key: out / name for key, name in RESULT_FILES.items()}
    if result.confidence is None:  # a fit of given correspondences (the app's re-fit)
        confidence = registration_confidence(result)
        result = replace(result, confidence=confidence, stages={
            **result.stages, "confidence": confidence_summary(
                confidence, result.before_mask, result.removed, result.skirting_line)})
    fingerprints = {}

    def write(key: str, data: bytes) -> None:
        atomic_write_bytes(paths[key], data)
        fingerprints[paths[key].name] = _fingerprint_bytes(data)

    write("skirting_line", json_bytes(to_geojson(
        result.skirting_line, {"pair": result.name, "preset": result.config.preset})))

    def overlay() -> bytes:
        line_conf = line_confidence(result.confidence, result.skirting_line,
                                    removed=result.removed)
        return png_bytes(draw_overlay(
            pair.before, result.removed, result.skirting_line, before_mask=result.before_mask,
            line_confidence=line_conf, low_confidence=LOW_CONFIDENCE))

    # The arrays are compressed and the pictures drawn and encoded on two threads
    # (OpenCV, NumPy and ISA-L let go of the GIL): the files are the same as one by
    # one. Each file's fingerprint is taken from the bytes written.
    jobs = {
        "registration": lambda: _registration_npz_bytes(result),
        "matches": lambda: png_bytes(draw_matches(
            pair.before, pair.after, result.putative, result.inliers)),
        "confidence": lambda: png_bytes(
            draw_confidence(pair.before, result.confidence, removed=result.removed)),
        "overlay": overlay,
        "warped_after": lambda: png_bytes(result.warped_after(pair.after)),
        "removed": lambda: png_bytes(result.removed.astype(np.uint8) * 255),
    }
    with ThreadPoolExecutor(max_workers=2) as pool:
        for f in [pool.submit(lambda k=key, make=make: write(k, make()))
                  for key, make in jobs.items()]:
            f.result()
    report = result.summary()
    report["inputs"] = {
        "before": str(pair.before_path) if pair.before_path else None,
        "after": str(pair.after_path) if pair.after_path else None,
        "width": int(pair.shape[1]),
        "height": int(pair.shape[0]),
    }
    if extra_report:
        report.update(extra_report)
    write("report", json_bytes(report))
    _sync_dir(out)  # the files' renames are durable before the manifest names them
    atomic_write_json(out / MANIFEST, {
        "kind": MANIFEST_KIND,
        "format": MANIFEST_FORMAT,
        "woolview": _version(),
        "written": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "pair": result.name,
        "preset": result.config.preset,
        "files": {p.name: fingerprints[p.name] for p in paths.values()},
    })
    _sync_dir(out)
    _unlink(out / INCOMPLETE)
    return paths


def _fingerprint_bytes(data: bytes) -> dict[str, Any]:
    """:func:`_fingerprint` of a file holding ``data``."""
    return {"bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def _fingerprint(path: Path) -> dict[str, Any]:
    digest = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 20):
            digest.update(chunk)
            size += len(chunk)
    return {"bytes": size, "sha256": digest.hexdigest()}


def _unlink(path: Path) -> None:
    try:
        path.unlink()
    except FileNotFoundError:
        pass


def _sync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("woolview")
    except PackageNotFoundError:
        return "unknown"


def save_masks(out_dir: str | Path, result: RegistrationResult) -> dict[str, Path]:
    """``removed.png``, ``before_mask.png`` and ``after_mask.png`` (0 / 255)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, mask in (("removed", result.removed), ("before_mask", result.before_mask),
                       ("after_mask", result.after_mask)):
        paths[name] = out / f"{name}.png"
        save_image(paths[name], np.asarray(mask, bool).astype(np.uint8) * 255)
    return paths


# ---------------------------------------------------------------------------
# reading


@dataclass
class ResultFolder:
    """A register folder that :func:`load_result` verified.

    Attributes
    ----------
    folder : Path
    manifest : dict
        ``manifest.json``: the files with their size and SHA-256, the pair, the preset.
    paths : dict of short name (see :data:`RESULT_FILES`) to path
    arrays : dict of str to ndarray
        ``registration.npz``: ``map_x``, ``map_y`` (H, W) float32, ``removed``,
        ``before_mask``, ``after_mask`` (H, W) uint8, and (format 2) ``confidence``
        (H, W) float16 in [0, 1], NaN outside the before fleece.
    report : dict
        ``report.json``.
    skirting_line : dict
        ``skirting_line.geojson`` as GeoJSON.
    """

    folder: Path
    manifest: dict[str, Any]
    paths: dict[str, Path]
    arrays: dict[str, np.ndarray]
    report: dict[str, Any]
    skirting_line: dict[str, Any]


def verify_result(folder: str | Path) -> dict[str, Any]:
    """Check a register folder against its manifest without loading it.

    Returns
    -------
    The manifest.

    Raises
    ------
    IncompleteResultError
        The folder is missing, marked incomplete, has no (readable) manifest, or
        a file is missing or differs from the manifest.
    """
    out = Path(folder)
    if not out.is_dir():
        raise IncompleteResultError(f"result folder not found: {out}")
    if (out / INCOMPLETE).exists():
        raise IncompleteResultError(
            f"{out} is incomplete: woolview register was interrupted while writing it "
            f"({INCOMPLETE}); run it again")
    manifest_path = out / MANIFEST
    if not manifest_path.is_file():
        if any((out / name).exists() for name in RESULT_FILES.values()):
            raise IncompleteResultError(
                f"{out} is unverified: it has no {MANIFEST} (written by an older woolview, "
                "or interrupted); run woolview register again")
        raise IncompleteResultError(f"{out} holds no woolview register result")
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        raise IncompleteResultError(f"{out}: its {MANIFEST} is damaged; run woolview "
                                    "register again") from None
    if not isinstance(manifest, dict) or manifest.get("kind") != MANIFEST_KIND:
        raise IncompleteResultError(f"{out}: {MANIFEST} is not a woolview register manifest")
    fmt = manifest.get("format")
    if type(fmt) is not int or fmt > MANIFEST_FORMAT:
        raise IncompleteResultError(f"{out}: {MANIFEST} has format {fmt!r}, which this "
                                    f"woolview does not read (up to {MANIFEST_FORMAT})")
    files = manifest.get("files")
    expected = _FILES_OF_FORMAT.get(fmt, ())
    if not isinstance(files, dict) or set(files) != set(expected):
        raise IncompleteResultError(f"{out}: {MANIFEST} does not list the register files")
    for name, listed in files.items():
        path = out / name
        if not path.is_file():
            raise IncompleteResultError(f"{out} is incomplete: {name} is missing")
        if not isinstance(listed, dict) or _fingerprint(path) != {
                "bytes": listed.get("bytes"), "sha256": listed.get("sha256")}:
            raise IncompleteResultError(
                f"{out} is inconsistent: {name} differs from the one its {MANIFEST} lists "
                "(changed or replaced after the run); run woolview register again")
    return manifest


def load_result(folder: str | Path) -> ResultFolder:
    """Read a register folder, verified against its manifest.

    Raises
    ------
    IncompleteResultError
        See :func:`verify_result`; also when the verified files do not agree
        (arrays missing or of different shapes, a size other than the report's).
    """
    out = Path(folder)
    manifest = verify_result(out)
    paths = {key: out / name for key, name in RESULT_FILES.items() if name in manifest["files"]}
    try:
        arrays = load_registration_npz(paths["registration"])
        report = json.loads(paths["report"].read_text(encoding="utf-8"))
        line = json.loads(paths["skirting_line"].read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise IncompleteResultError(f"{out} is damaged: {exc}") from None
    missing = [k for k in REGISTRATION_ARRAYS + (("confidence",) if manifest["format"] >= 2 else ())
               if k not in arrays]
    if missing:
        raise IncompleteResultError(f"{out}: registration.npz lacks {', '.join(missing)}")
    shapes = {arrays[k].shape for k in REGISTRATION_ARRAYS if k in arrays}
    if "confidence" in arrays:
        shapes.add(arrays["confidence"].shape)
    inputs = report.get("inputs") if isinstance(report, dict) else None
    size = (inputs.get("height"), inputs.get("width")) if isinstance(inputs, dict) else None
    if len(shapes) != 1 or shapes != {size}:
        raise IncompleteResultError(
            f"{out} is inconsistent: registration.npz arrays {sorted(shapes)} do not match the "
            f"report's image size {size}")
    return ResultFolder(out, manifest, paths, arrays, report, line)
