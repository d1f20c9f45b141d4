"""The bundled sample pair and how far a registration of it is from the truth."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .core.types import ImagePair
from .eval import error_stats, map_error, mask_iou, sample_map
from .skirting import distance_between_lines

if TYPE_CHECKING:
    from .fitting import RegistrationResult
    from .synthetic import SampleTruth

SAMPLE_DIR = Path(__file__).resolve().parents[1] / "sample_data"


@dataclass
class BundledSample:
    pair: ImagePair
    truth: "SampleTruth"


def load_bundled_sample(folder: Path | None = None) -> tuple[BundledSample, str]:
    """The sample pair from ``sample_data/`` with its truth.

    When the package runs from an installation without the repository's
    ``sample_data/`` folder, the same pair is generated from its seed (0) and
    the returned description says so.

    Returns
    -------
    sample : BundledSample
    source : str
        Where the pair came from, for the user.
    """
    from .io.images import load_pair
    from .synthetic import load_sample_truth, make_sample_pair

    folder = SAMPLE_DIR if folder is None else Path(folder)
    if (folder / "before.png").is_file():
        pair = load_pair(folder / "before.png", folder / "after.png", name="sample")
        return BundledSample(pair, load_sample_truth(folder)), str(folder)
    sp = make_sample_pair(0)
    truth = _truth_from_pair(sp)
    return BundledSample(sp.image_pair(), truth), "generated in memory (seed 0; no sample_data/ found)"


def _truth_from_pair(sp) -> "SampleTruth":
    from .synthetic import SampleTruth

    return SampleTruth(
        map_x=sp.map_x, map_y=sp.map_y, before_mask=sp.before_mask, after_mask=sp.after_mask,
        removed=sp.removed, skirting_line=sp.skirting_line, markers=sp.markers, warp=sp.warp,
        seed=sp.seed,
    )


def evaluate_on_sample(result: "RegistrationResult", sample: BundledSample) -> dict:
    """Distances of a registration from the sample's exact ground truth.

    Returns a dict with ``skirting_line_px`` (symmetric vertex-to-line distances),
    ``marker_error_px`` (kept markers: mapped before position vs true after
    position), ``map_error_px`` (dense map on kept wool), ``removed_iou``.
    """
    t = sample.truth
    line = np.concatenate([
        distance_between_lines(result.skirting_line, t.skirting_line),
        distance_between_lines(t.skirting_line, result.skirting_line),
    ]) if result.skirting_line else np.array([np.inf])
    m = t.markers
    kept = ~m.removed
    pred = sample_map(result.map_x, result.map_y, m.before_xy[kept])
    marker_err = np.linalg.norm(pred - m.after_xy[kept], axis=1)
    region = t.before_mask & ~t.removed
    return {
        "skirting_line_px": error_stats(line),
        "marker_error_px": error_stats(marker_err),
        "map_error_px": error_stats(map_error(result.map_x, result.map_y, t.map_x, t.map_y,
                                              region)),
        "removed_iou": mask_iou(result.removed, t.removed),
        "before_mask_iou": mask_iou(result.before_mask, t.before_mask),
    }
