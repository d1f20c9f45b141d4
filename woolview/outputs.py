"""The output folder of a registration: the map contract files, pictures and a report.

``save_result`` writes what ``woolview register`` promises (see the README):
``registration.npz`` and ``skirting_line.geojson`` (the contract), the overlay,
matches, warped-after and removed pictures, and ``report.json``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .core.atomic import atomic_save_npz, atomic_write_json
from .core.types import ImagePair
from .fitting import RegistrationResult
from .io.images import save_image
from .skirting import to_geojson
from .viz import draw_matches, draw_overlay

__all__ = ["CONTRACT_FILES", "load_registration_npz", "save_masks", "save_registration_npz",
           "save_result"]

CONTRACT_FILES = ("registration.npz", "skirting_line.geojson")


def save_registration_npz(path: str | Path, result: RegistrationResult) -> None:
    """``registration.npz``: ``map_x``, ``map_y`` (float32, NaN outside the before
    fleece) and ``removed`` (uint8), plus both fleece masks."""
    atomic_save_npz(
        path,
        map_x=result.map_x.astype(np.float32),
        map_y=result.map_y.astype(np.float32),
        removed=result.removed.astype(np.uint8),
        before_mask=result.before_mask.astype(np.uint8),
        after_mask=result.after_mask.astype(np.uint8),
    )


def load_registration_npz(path: str | Path) -> dict[str, np.ndarray]:
    """Arrays of a ``registration.npz``."""
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def save_result(
    result: RegistrationResult,
    pair: ImagePair,
    out_dir: str | Path,
    *,
    extra_report: dict | None = None,
) -> dict[str, Path]:
    """Write every output of a registration into ``out_dir``.

    Files: ``registration.npz``, ``skirting_line.geojson``, ``overlay.png``,
    ``matches.png``, ``warped_after.png``, ``removed.png``, ``report.json``.
    Each file is written atomically.

    Returns
    -------
    dict mapping a short name to the written path.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "registration": out / "registration.npz",
        "skirting_line": out / "skirting_line.geojson",
        "overlay": out / "overlay.png",
        "matches": out / "matches.png",
        "warped_after": out / "warped_after.png",
        "removed": out / "removed.png",
        "report": out / "report.json",
    }
    save_registration_npz(paths["registration"], result)
    atomic_write_json(
        paths["skirting_line"],
        to_geojson(result.skirting_line, {"pair": result.name, "preset": result.config.preset}),
    )
    save_image(
        paths["overlay"],
        draw_overlay(pair.before, result.removed, result.skirting_line,
                     before_mask=result.before_mask),
    )
    save_image(paths["matches"], draw_matches(pair.before, pair.after, result.putative,
                                              result.inliers))
    save_image(paths["warped_after"], result.warped_after(pair.after))
    save_image(paths["removed"], result.removed.astype(np.uint8) * 255)
    report = result.summary()
    report["inputs"] = {
        "before": str(pair.before_path) if pair.before_path else None,
        "after": str(pair.after_path) if pair.after_path else None,
        "width": int(pair.shape[1]),
        "height": int(pair.shape[0]),
    }
    if extra_report:
        report.update(extra_report)
    atomic_write_json(paths["report"], report)
    return paths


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


