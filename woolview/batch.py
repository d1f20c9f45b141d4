"""Registering every pair of a dataset and exporting the results with the marker truth."""

from __future__ import annotations

import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .core.atomic import atomic_write_json
from .core.config import RegistrationConfig
from .core.errors import Cancelled, WoolviewError
from .core.progress import CancelArg, ProgressCallback, check_cancel, report
from .io.dataset import discover_dataset
from .io.formats import save_skirting_line_svg
from .markers.export import export_markers
from .outputs import save_result
from .pipeline import register

__all__ = ["export_dataset"]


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
    progress : ``progress(stage, fraction)`` with stage ``"<pair> register"`` or ``"markers"``
    cancel : CancelToken; raises :class:`~woolview.core.errors.Cancelled`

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
    for k, dp in enumerate(found):
        check_cancel(cancel)
        if not registrations:
            break
        report(progress, f"{dp.name} register", k / max(n, 1))
        try:
            pair = dp.load()
            result = register(pair, config, cancel=cancel)
            folder = out / dp.fleece / dp.step
            paths = save_result(result, pair, folder)
            paths["skirting_line_svg"] = save_skirting_line_svg(
                folder / "skirting_line.svg", result.skirting_line, pair.shape[1], pair.shape[0],
                removed=result.removed, title=f"skirting line {dp.name}",
            )
            done.append({"pair": dp.name, "folder": folder.relative_to(out).as_posix(),
                         "removed_px": int(result.removed.sum()),
                         "seconds": round(sum(result.timings.values()), 3)})
        except Cancelled:
            raise
        except Exception as exc:  # one pair failing must not end the export
            msg = str(exc) if isinstance(exc, WoolviewError) else (
                f"{type(exc).__name__}: {exc} ({traceback.format_exc(limit=1).splitlines()[-1]})")
            failed.append({"pair": dp.name, "error": msg})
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
