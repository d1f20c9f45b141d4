"""The long jobs the app runs in background workers, as plain functions.

Each takes ``progress(stage, fraction)`` and a cancel token last, calls the
library, and returns plain data; :mod:`.workers` runs them off the UI thread.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..core.config import RegistrationConfig
from ..core.progress import CancelArg, ProgressCallback, check_cancel, report
from ..core.tables import MarkerTable, MatchTable
from ..core.types import ImagePair, Matches
from ..fitting import RegistrationResult, fit
from ..io.dataset import DatasetPair
from ..markers import MarkerCorrespondences
from ..pipeline import register
from ..skirting import to_geojson


def run_registration(pair: ImagePair, config: RegistrationConfig,
                     progress: ProgressCallback | None = None,
                     cancel: CancelArg = None) -> RegistrationResult:
    """The full pipeline (``woolview.pipeline.register``)."""
    return register(pair, config, progress=progress, cancel=cancel)


def refit(pair: ImagePair, table: MatchTable, config: RegistrationConfig,
          progress: ProgressCallback | None = None,
          cancel: CancelArg = None, *,
          disagreement: np.ndarray | None = None) -> RegistrationResult:
    """A registration from the session's active correspondences (a reopened
    project): ``woolview.fitting.fit``, no feature detection.

    The result's ``putative`` and ``inliers`` are the table's sparse rows and
    the filter's verdict on them, as the run that made the table had them, so
    that its summary counts what the table holds. ``disagreement`` is the flow
    disagreement of the run that made the table (:attr:`Session.disagreement`).
    """
    result = fit(pair, table.handles(), config, disagreement=disagreement,
                 progress=progress, cancel=cancel)
    sparse = np.flatnonzero(table.origin == "sparse")
    result.putative = Matches(table.before_xy[sparse], table.after_xy[sparse],
                              table.score[sparse], table.origin[sparse], table.weight[sparse])
    result.inliers = table.kept[sparse].copy()
    return result


def load_markers(pair: DatasetPair, clean: tuple[np.ndarray, np.ndarray],
                 progress: ProgressCallback | None = None,
                 cancel: CancelArg = None, scale: tuple[float, float] = (1.0, 1.0)
                 ) -> MarkerTable:
    """The marker ground truth of the session's pair (the loader ``eval`` uses too).

    ``scale`` says how much the app resized the before / after photo; the marker
    photo of a resized one is resized the same way (a copy in a temporary
    folder), so that markers are found at the size the session shows.
    """
    import dataclasses
    import tempfile

    from ..io.images import load_image, save_image
    from ..markers import load_marker_truth

    if scale == (1.0, 1.0):
        return load_marker_truth(pair, clean=clean, progress=progress, cancel=cancel).to_table()
    with tempfile.TemporaryDirectory(prefix="woolview-markers-") as tmp:
        paths = {}
        for key, factor, shape in (("before_markers", scale[0], clean[0].shape),
                                   ("after_markers", scale[1], clean[1].shape)):
            path = getattr(pair, key)
            if factor != 1.0 and path is not None:
                import cv2

                image = cv2.resize(load_image(path), (shape[1], shape[0]),
                                   interpolation=cv2.INTER_AREA if factor < 1 else cv2.INTER_CUBIC)
                paths[key] = Path(tmp) / f"{key}.png"
                save_image(paths[key], image)
        resized = dataclasses.replace(pair, **paths)
        return load_marker_truth(resized, clean=clean, progress=progress,
                                 cancel=cancel).to_table()


@dataclass
class ExportInputs:
    """A snapshot of the session for an export (the UI may change meanwhile)."""

    pair: ImagePair
    result: RegistrationResult
    matches: MatchTable
    residual: np.ndarray | None
    markers: MarkerTable | None
    marker_images: dict[str, Path] | None
    counts: dict[str, Any] | None = None
    """``report.json``'s counts (:meth:`Session.report`: a re-fit's keep the run's features)."""


def export_skirting_line(path: Path, inp: ExportInputs) -> Path:
    from ..core.atomic import atomic_write_json

    atomic_write_json(path, to_geojson(inp.result.skirting_line,
                                       {"pair": inp.pair.name,
                                        "preset": inp.result.config.preset}))
    return path


def export_svg(path: Path, inp: ExportInputs) -> Path:
    from ..io.formats import save_skirting_line_svg

    h, w = inp.pair.shape
    href = None
    if inp.pair.before_path is not None:
        import os

        href = Path(os.path.relpath(inp.pair.before_path.resolve(),
                                    path.resolve().parent)).as_posix()
    return save_skirting_line_svg(path, inp.result.skirting_line, w, h,
                                  removed=inp.result.removed, image_href=href,
                                  title=f"skirting line {inp.pair.name}")


def export_markers(out_dir: Path, inp: ExportInputs,
                   formats: tuple[str, ...] = ("csv", "json", "labelme", "cvat")
                   ) -> dict[str, list[Path]]:
    from ..markers.export import export_pair_markers

    if inp.markers is None:
        raise ValueError("this session has no markers to export")
    imgs = inp.marker_images or {}
    h, w = inp.pair.shape
    before = inp.pair.before_path or Path("before.png")
    after = inp.pair.after_path or Path("after.png")
    return export_pair_markers(
        MarkerCorrespondences.from_table(inp.markers), out_dir, name=inp.pair.name, before_image=before,
        after_image=after, before_markers=imgs.get("before_markers", before),
        after_markers=imgs.get("after_markers", after), size=(w, h), formats=formats,
    )


def export_everything(out_dir: Path, inp: ExportInputs,
                      progress: ProgressCallback | None = None,
                      cancel: CancelArg = None) -> dict[str, Any]:
    """Every export of one pair into ``out_dir``: the files of ``save_result``,
    ``skirting_line.svg``, masks, ``correspondences.csv`` / ``.json`` and, with
    markers, the marker files under ``markers/``."""
    from ..io.formats import save_matches_csv, save_matches_json
    from ..outputs import save_masks, save_result

    out_dir = Path(out_dir)
    report(progress, "export", 0.0)
    extra = {"counts": inp.counts} if inp.counts else None
    files: dict[str, Any] = dict(save_result(inp.result, inp.pair, out_dir, extra_report=extra))
    check_cancel(cancel)
    report(progress, "export", 0.6)
    files["skirting_line_svg"] = export_svg(out_dir / "skirting_line.svg", inp)
    files.update({f"mask_{k}": v for k, v in save_masks(out_dir, inp.result).items()})
    h, w = inp.pair.shape
    files["correspondences_csv"] = save_matches_csv(out_dir / "correspondences.csv",
                                                    inp.matches, inp.residual)
    files["correspondences_json"] = save_matches_json(
        out_dir / "correspondences.json", inp.matches, pair=inp.pair.name, width=w, height=h,
        residual=inp.residual)
    if inp.markers is not None:
        files["markers"] = export_markers(out_dir / "markers", inp)
    report(progress, "export", 1.0)
    return files


def export_dataset(root: Path, out_dir: Path, config: RegistrationConfig,
                   marker_formats: tuple[str, ...], registrations: bool = True,
                   progress: ProgressCallback | None = None,
                   cancel: CancelArg = None) -> dict[str, Any]:
    from ..batch import export_dataset as export

    return export(root, out_dir, config, registrations=registrations,
                  marker_formats=marker_formats, progress=progress, cancel=cancel)
