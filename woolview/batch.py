"""Registering many pairs on the executor, resumably, and the dataset export.

:func:`run_batch` registers every pair of a dataset folder or of a CSV list of
photo paths; each pair is one task of a :class:`~woolview.executor.Executor`
(:func:`register_pair_task`: it reads the photos on its worker, registers them and
writes the pair's register folder), and results stream back into ``batch.csv``.

Resume: a pair's ``report.json`` records the SHA-256 of its two photos and of the
configuration (``"batch"``). With ``resume`` a pair is skipped when its folder passes
:func:`woolview.outputs.verify_result` (so a folder a killed run left half-written,
marked ``INCOMPLETE.txt`` or without its manifest, is never taken as done) and the
recorded hashes match the photos and configuration of this run.

Memory: a task holds one pair. A registration of the shared 2464 x 1028 photos takes a
Dask worker from 0.19 GB to a peak of about 0.57 GB (``sparse`` and ``dense`` alike; in
one process without Dask's eager release of freed memory, 0.68 GB ``sparse`` and
0.87 GB ``dense``); the default worker count leaves :data:`PAIR_MEMORY_BYTES` per
running pair.

:func:`export_dataset` (the desktop app's dataset export) registers a dataset with
the same task, in this process by default, and adds the marker export.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

from .core.atomic import atomic_write_json, atomic_write_text
from .core.config import RegistrationConfig, as_config
from .core.errors import Cancelled, DatasetError, ImageLoadError, IncompleteResultError
from .core.progress import CancelArg, ProgressCallback, check_cancel, report
from .executor import (
    Executor,
    SerialExecutor,
    current_cancel,
    current_worker,
    failure_message,
)
from .io.dataset import discover_dataset
from .io.formats import save_skirting_line_svg
from .io.images import load_pair
from .markers.export import export_markers
from .outputs import prepare_output_dir, save_result, verify_result
from .pipeline import register

__all__ = ["BATCH_COLUMNS", "BatchPair", "BatchProgress", "PAIR_MEMORY_BYTES", "config_sha256",
           "export_dataset", "finished_pair", "input_sha256", "pairs_from_source",
           "read_pair_list", "register_pair_task", "run_batch"]

PAIR_MEMORY_BYTES = 1 << 30
"""Memory set aside per running pair when sizing a local cluster (see the module
docstring for what a pair was measured to need)."""

BATCH_CSV = "batch.csv"
BATCH_SUMMARY = "batch_summary.json"
BATCH_COLUMNS = [
    "pair", "status", "seconds", "putative_matches", "kept_matches", "dense_matches",
    "removed_px", "removed_fraction", "skirting_line_length_px", "worker", "folder",
    "before", "after", "error",
]
"""Columns of ``batch.csv``; ``status`` is ok, failed, skipped (finished by an
earlier run) or pending (not finished: the batch was stopped)."""
_COUNTS = ("putative_matches", "kept_matches", "dense_matches", "removed_px",
           "removed_fraction", "skirting_line_length_px")


@dataclass(frozen=True)
class BatchPair:
    """One registration of a batch.

    Attributes
    ----------
    name : ``fleece00/00`` for a dataset step, else the list's name
    before, after : the photos
    folder : the pair's output folder, relative to the batch's (POSIX)
    """

    name: str
    before: Path | None
    after: Path | None
    folder: str


# ---------------------------------------------------------------------------
# what to register


def pairs_from_source(source: str | Path) -> list[BatchPair]:
    """The pairs of a dataset folder (layout of :func:`~woolview.io.dataset.discover_dataset`,
    output folders ``<fleece>/<step>``) or of a CSV list (:func:`read_pair_list`).

    Steps of a dataset missing a photo are included (their task fails and says so).

    Raises
    ------
    DatasetError
        ``source`` is neither, or holds no pairs.
    """
    path = Path(source)
    if path.is_file():
        return read_pair_list(path)
    if not path.exists():
        raise DatasetError(f"{path} not found: give a dataset folder or a CSV of before,after "
                           "paths")
    return [BatchPair(dp.name, dp.before, dp.after, f"{dp.fleece}/{dp.step}")
            for dp in discover_dataset(path, include_incomplete=True)]


def read_pair_list(path: str | Path) -> list[BatchPair]:
    """Pairs of a CSV file: rows ``before,after[,name]``, an optional header row
    ``before,after[,name]``; blank rows and rows starting with ``#`` are skipped.

    Relative photo paths are relative to the CSV file's folder. A pair without a
    name is named after its before photo: the relative path as written, less the
    suffix, or ``<folder>/<stem>`` of an absolute one. Its output folder is its name.

    Raises
    ------
    DatasetError
        The file cannot be read, a row has fewer than two paths, a name is not a
        relative path inside the output folder, or two pairs have one name.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"cannot read the pair list {path}: {exc}") from None
    base = path.parent
    pairs: list[BatchPair] = []
    seen: dict[str, int] = {}
    for lineno, row in enumerate(csv.reader(io.StringIO(text)), start=1):
        cells = [c.strip() for c in row]
        if not any(cells) or cells[0].startswith("#"):
            continue
        if not pairs and not seen and [c.lower() for c in cells[:2]] == ["before", "after"]:
            continue  # the header
        if len(cells) < 2 or not cells[0] or not cells[1]:
            raise DatasetError(f"{path}:{lineno}: a row needs the before and the after photo "
                               "(before,after[,name])")
        before, after = (Path(c) if Path(c).is_absolute() else base / c for c in cells[:2])
        written = Path(cells[0])
        name = cells[2] if len(cells) > 2 and cells[2] else (
            written.with_suffix("").as_posix() if not written.is_absolute()
            else f"{written.parent.name}/{written.stem}")
        name = _safe_name(name, f"{path}:{lineno}")
        if name in seen:
            raise DatasetError(f"{path}:{lineno}: a second pair named {name!r} (row "
                               f"{seen[name]}); give each pair a name in a third column")
        seen[name] = lineno
        pairs.append(BatchPair(name, before, after, name))
    if not pairs:
        raise DatasetError(f"the pair list {path} holds no pairs")
    return pairs


def _safe_name(name: str, where: str) -> str:
    parts = PurePosixPath(name.replace("\\", "/")).parts
    if (not parts or parts[0] == "/" or any(p in ("..", ".") for p in parts)
            or any("\0" in p for p in parts)):
        raise DatasetError(f"{where}: the pair name {name!r} must be a relative path inside "
                           "the output folder")
    return "/".join(parts)


# ---------------------------------------------------------------------------
# fingerprints and resume


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 20):
            digest.update(chunk)
    return digest.hexdigest()


def input_sha256(before: str | Path, after: str | Path) -> dict[str, str]:
    """SHA-256 of the two photo files' contents."""
    return {"before": _sha256(Path(before)), "after": _sha256(Path(after))}


def config_sha256(config: RegistrationConfig | dict[str, Any]) -> str:
    """SHA-256 of the configuration's canonical JSON (keys sorted)."""
    data = config.model_dump(mode="json") if isinstance(config, RegistrationConfig) else config
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode("ascii")).hexdigest()


def finished_pair(folder: str | Path, inputs: dict[str, str], config_hash: str
                  ) -> dict[str, Any] | None:
    """The counts of a register folder that is complete and was made from these photos
    and this configuration, else None.

    Complete: :func:`woolview.outputs.verify_result` passes (manifest present, every
    file as it lists, no ``INCOMPLETE.txt``). Made from: its report's ``"batch"``
    records ``inputs`` and ``config_hash``.
    """
    try:
        verify_result(folder)
        rep = json.loads((Path(folder) / "report.json").read_text(encoding="utf-8"))
    except (IncompleteResultError, OSError, ValueError):
        return None
    made = rep.get("batch") if isinstance(rep, dict) else None
    if not isinstance(made, dict) or made.get("inputs_sha256") != inputs or \
            made.get("config_sha256") != config_hash:
        return None
    counts = rep.get("counts") if isinstance(rep.get("counts"), dict) else {}
    return {k: counts.get(k) for k in _COUNTS}


# ---------------------------------------------------------------------------
# the task


def register_pair_task(job: dict[str, Any]) -> dict[str, Any]:
    """Register one pair and write its register folder (an executor task).

    Parameters
    ----------
    job : dict
        ``pair`` (name), ``before``, ``after`` (photo paths, read here on the
        worker), ``out`` (the pair's folder), ``config`` (a configuration as
        ``model_dump(mode="json")``), ``resume`` (skip a finished folder made from the
        same photos and configuration), ``svg`` (also write ``skirting_line.svg``).

    Returns
    -------
    dict
        A ``batch.csv`` row: ``status`` ok, skipped or failed (with ``error``: the
        pair's failure is its result, not an exception), ``seconds`` (wall time
        here), the counts, ``worker``; plus ``register_seconds``.

    Raises
    ------
    Cancelled
        The in-process caller cancelled (:func:`woolview.executor.current_cancel`).
    """
    t0 = time.perf_counter()
    row: dict[str, Any] = {"pair": job["pair"], "worker": current_worker()}
    try:
        if job.get("before") is None or job.get("after") is None:
            missing = "before" if job.get("before") is None else "after"
            raise DatasetError(f"the {missing} photo is missing")
        for photo in (job["before"], job["after"]):
            if not Path(photo).is_file():
                raise ImageLoadError(f"image not found: {photo}")
        folder = Path(job["out"])
        inputs = input_sha256(job["before"], job["after"])
        config_hash = config_sha256(job["config"])
        if job.get("resume"):
            done = finished_pair(folder, inputs, config_hash)
            if done is not None:
                return {**row, **done, "status": "skipped",
                        "seconds": round(time.perf_counter() - t0, 3)}
        config = RegistrationConfig.model_validate(job["config"])
        cancel = current_cancel()
        pair = load_pair(job["before"], job["after"], name=job["pair"])
        check_cancel(cancel)
        result = register(pair, config, cancel=cancel)
        save_result(result, pair, folder, extra_report={"batch": {
            "inputs_sha256": inputs, "config_sha256": config_hash}})
        if job.get("svg"):
            save_skirting_line_svg(
                folder / "skirting_line.svg", result.skirting_line, pair.shape[1],
                pair.shape[0], removed=result.removed, title=f"skirting line {pair.name}")
        counts = result.summary()["counts"]
        return {**row, **{k: counts[k] for k in _COUNTS}, "status": "ok",
                "seconds": round(time.perf_counter() - t0, 3),
                "register_seconds": round(sum(result.timings.values()), 3)}
    except Cancelled:
        raise
    except Exception as exc:  # one pair failing is its result, not the batch's end
        return {**row, "status": "failed", "error": failure_message(exc),
                "seconds": round(time.perf_counter() - t0, 3)}


# ---------------------------------------------------------------------------
# the batch


@dataclass
class BatchProgress:
    """Where a batch stands, after each result.

    Attributes
    ----------
    total, ok, failed, skipped : pairs
    running : pairs being registered now (at most the executor's slots)
    last : the row that just came back (None before the first)
    """

    total: int
    ok: int = 0
    failed: int = 0
    skipped: int = 0
    running: int = 0
    last: dict[str, Any] | None = None

    @property
    def finished(self) -> int:
        return self.ok + self.failed + self.skipped


def run_batch(
    source: str | Path | Sequence[BatchPair],
    out_dir: str | Path,
    config: RegistrationConfig | str | None = None,
    *,
    executor: Executor | None = None,
    resume: bool = False,
    progress: Callable[[BatchProgress], None] | None = None,
    cancel: CancelArg = None,
) -> dict[str, Any]:
    """Register every pair and write ``batch.csv`` and ``batch_summary.json``.

    Parameters
    ----------
    source : a dataset folder, a CSV pair list (see :func:`pairs_from_source`) or pairs
    out_dir : the batch's folder; pair ``p`` is written to ``out_dir / p.folder``
    config : configuration or preset name (default ``sparse``)
    executor : where the tasks run (default :class:`~woolview.executor.SerialExecutor`)
    resume : skip pairs whose folder is finished and made from the same photos and
        configuration (see :func:`finished_pair`); redo the others
    progress : called with a :class:`BatchProgress` when the batch starts and after
        each result
    cancel : CancelToken or callable, checked between results; raises ``Cancelled``
        after writing ``batch.csv`` (unfinished pairs ``pending``)

    Returns
    -------
    dict
        The summary (``batch_summary.json``): counts by status, ``wall_seconds``,
        ``pairs_per_minute`` (registered pairs, skipped ones left out), the
        executor, the configuration and its hash, ``failures``, and ``rows``
        (``batch.csv``, in the order of the pairs).

    Raises
    ------
    DatasetError
        No pairs; two pairs write one folder.
    OutputError
        ``out_dir`` cannot take the outputs.
    """
    t0 = time.perf_counter()
    pairs = list(source) if not isinstance(source, (str, Path)) else pairs_from_source(source)
    if not pairs:
        raise DatasetError("no pairs to register")
    folders: dict[str, str] = {}
    for p in pairs:
        key = p.folder.lower()
        if key in folders:
            raise DatasetError(f"pairs {folders[key]!r} and {p.name!r} would write one folder "
                               f"{p.folder!r}")
        folders[key] = p.name
    cfg = as_config(config)
    cfg_data = cfg.model_dump(mode="json")
    out = prepare_output_dir(out_dir, names=(BATCH_CSV, BATCH_SUMMARY))
    executor = executor or SerialExecutor()
    # absolute paths: a worker elsewhere has a working directory of its own
    jobs = [{"pair": p.name, "before": _str(p.before), "after": _str(p.after),
             "out": str((out / p.folder).absolute()), "config": cfg_data, "resume": resume,
             "svg": False} for p in pairs]
    rows = {p.name: {"pair": p.name, "status": "pending", "folder": p.folder,
                     "before": _str(p.before) or "", "after": _str(p.after) or ""}
            for p in pairs}
    state = BatchProgress(total=len(pairs))
    slots = executor.slots
    state.running = min(slots, state.total)
    _write_table(out / BATCH_CSV, rows)
    if progress:
        progress(state)
    finished = False
    try:
        for job, result in executor.map_unordered(register_pair_task, jobs, cancel=cancel,
                                                  label=lambda j: j["pair"]):
            row = rows[job["pair"]]
            if isinstance(result, BaseException):
                row.update(status="failed", error=failure_message(result), seconds="")
            else:
                row.update({k: v for k, v in result.items() if k in BATCH_COLUMNS})
            setattr(state, row["status"], getattr(state, row["status"]) + 1)
            state.running = min(slots, state.total - state.finished)
            state.last = dict(row)
            _write_table(out / BATCH_CSV, rows)
            if progress:
                progress(state)
        finished = True
    finally:
        _write_table(out / BATCH_CSV, rows)
        summary = _summary(pairs, rows, cfg_data, executor, time.perf_counter() - t0, finished,
                           source)
        atomic_write_json(out / BATCH_SUMMARY, {k: v for k, v in summary.items() if k != "rows"})
    return summary


def _str(path: Path | None) -> str | None:
    return None if path is None else str(Path(path).absolute())


def _write_table(path: Path, rows: dict[str, dict[str, Any]]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=BATCH_COLUMNS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for row in rows.values():
        w.writerow({k: _cell(row.get(k)) for k in BATCH_COLUMNS})
    atomic_write_text(path, buf.getvalue())


def _cell(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, float):
        return round(v, 6)
    return " ".join(str(v).split()) if isinstance(v, str) else v


def _summary(pairs: list[BatchPair], rows: dict[str, dict[str, Any]], cfg_data: dict,
             executor: Executor, wall: float, finished: bool, source: Any) -> dict[str, Any]:
    by = {s: sum(r["status"] == s for r in rows.values())
          for s in ("ok", "failed", "skipped", "pending")}
    registered = by["ok"] + by["failed"]
    return {
        "source": str(source) if isinstance(source, (str, Path)) else None,
        "n_pairs": len(pairs),
        **by,
        "finished": finished,
        "wall_seconds": round(wall, 3),
        "pairs_per_minute": round(60.0 * registered / wall, 2) if wall > 0 else None,
        "executor": executor.describe(),
        "preset": cfg_data.get("preset"),
        "config_sha256": config_sha256(cfg_data),
        "config": cfg_data,
        "failures": [{"pair": r["pair"], "error": r.get("error", "")}
                     for r in rows.values() if r["status"] == "failed"],
        "rows": [dict(r) for r in rows.values()],
    }


# ---------------------------------------------------------------------------
# the dataset export


def export_dataset(
    root: str | Path,
    out_dir: str | Path,
    config: "RegistrationConfig | str | None" = None,
    *,
    registrations: bool = True,
    marker_formats: Sequence[str] = ("csv", "json", "labelme", "cvat"),
    pairs: Sequence[str] | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelArg = None,
    executor: Executor | None = None,
) -> dict[str, Any]:
    """Register every pair of a dataset and export the results and the marker truth.

    Writes ``<out>/<fleece>/<step>/`` (the files of
    :func:`woolview.outputs.save_result` plus ``skirting_line.svg``) for every
    pair, ``<out>/markers/`` (:func:`woolview.markers.export.export_markers`) and
    ``<out>/dataset_export.json`` (what was written, and per-pair failures: a
    pair that fails is recorded, not fatal).

    Parameters
    ----------
    root : a dataset folder (see :func:`woolview.io.dataset.discover_dataset`)
    config : configuration or preset name (default ``sparse``)
    registrations : register the pairs (False: markers only)
    marker_formats : formats of the marker export; empty for none
    pairs : names (``fleece00/00``) to restrict to
    progress : ``progress(stage, fraction)`` with stage ``"<pair> register"`` (after
        each pair) or ``"markers"``
    cancel : CancelToken; raises :class:`~woolview.core.errors.Cancelled`
    executor : where the registrations run (default: this process, one at a time)

    Raises
    ------
    DatasetError
        ``root`` holds no pairs.
    """
    found = discover_dataset(root)
    if pairs:
        wanted = set(pairs)
        found = [p for p in found if p.name in wanted]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n = len(found)
    done: list[dict[str, Any]] = []
    failed: list[dict[str, str]] = []
    check_cancel(cancel)
    if registrations and found:
        cfg_data = as_config(config).model_dump(mode="json")
        jobs = [{"pair": dp.name, "before": _str(dp.before), "after": _str(dp.after),
                 "out": str((out / dp.fleece / dp.step).absolute()), "config": cfg_data,
                 "resume": False, "svg": True} for dp in found]
        by_name = {dp.name: dp for dp in found}
        results: dict[str, dict[str, Any]] = {}
        report(progress, f"{found[0].name} register", 0.0)
        for job, result in (executor or SerialExecutor()).map_unordered(
                register_pair_task, jobs, cancel=cancel, label=lambda j: j["pair"]):
            results[job["pair"]] = (result if not isinstance(result, BaseException) else
                                    {"status": "failed", "error": failure_message(result)})
            report(progress, f"{job['pair']} register", len(results) / n)
        for name, dp in by_name.items():  # in the dataset's order
            r = results[name]
            if r["status"] == "ok":
                done.append({"pair": name, "folder": f"{dp.fleece}/{dp.step}",
                             "removed_px": int(r["removed_px"]),
                             "seconds": r["register_seconds"]})
            else:
                failed.append({"pair": name, "error": r["error"]})
    markers: dict[str, Any] | None = None
    if marker_formats:
        check_cancel(cancel)
        with_markers = [p for p in found if p.before_markers and p.after_markers]
        if with_markers:
            summary = export_markers(with_markers, out / "markers", formats=marker_formats,
                                     progress=progress, cancel=cancel)
            markers = {k: v for k, v in summary.items() if k not in ("files", "out_dir")}
    report(progress, "done", 1.0)
    summary_doc = {
        "dataset": str(Path(root)),
        "n_pairs": n,
        "registered": done,
        "failed": failed,
        "markers": markers,
        "config": None if config is None or isinstance(config, str) else config.model_dump(),
        "preset": config if isinstance(config, str) else (
            "sparse" if config is None else config.preset),
    }
    atomic_write_json(out / "dataset_export.json", summary_doc)
    return summary_doc
