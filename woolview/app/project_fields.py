"""The parts of a project document that only the app reads: ``ui`` and what it
uses of ``summary``, checked field by field (the library's schema takes them as
free-form objects), and whether the saved flow disagreement fits the photos.

A damaged field is dropped with a one-line reason; the rest of the project
opens. Plain Python, no Qt.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["OVERLAY_MODES", "RESIZE_SIDES", "clean_disagreement", "clean_summary", "clean_ui"]

OVERLAY_MODES = ("blend", "checker", "flicker")
RESIZE_SIDES = ("before", "after")
"""``ui.resize``: which photo the app resized to the other's size when it opened."""


def _kind(value: Any) -> str:
    return "null" if value is None else {bool: "true/false", int: "a number", float: "a number",
                                         str: "text", list: "a list", dict: "an object"}.get(
        type(value), type(value).__name__)


def clean_ui(ui: Any) -> tuple[dict[str, Any], list[str]]:
    """The usable display settings of a project's ``ui`` and what was wrong with the rest.

    Returns
    -------
    ui : dict
        ``layers`` (name -> bool), ``overlay_mode``, ``blend`` in [0, 1] and
        ``resize``, each only where it is well formed.
    problems : list of str
        One line per field dropped.
    """
    if ui is None:
        return {}, []
    if not isinstance(ui, dict):
        return {}, [f"ui must be an object, got {_kind(ui)}"]
    out: dict[str, Any] = {}
    problems: list[str] = []
    layers = ui.get("layers")
    if layers is not None:
        if not isinstance(layers, dict):
            problems.append(f"ui.layers must be an object of true/false, got {_kind(layers)}")
        else:
            good = {str(k): v for k, v in layers.items() if type(v) is bool}
            bad = [str(k) for k, v in layers.items() if type(v) is not bool]
            if bad:
                problems.append(f"ui.layers.{bad[0]} must be true or false")
            out["layers"] = good
    mode = ui.get("overlay_mode")
    if mode is not None:
        if mode in OVERLAY_MODES:
            out["overlay_mode"] = mode
        else:
            problems.append(f"ui.overlay_mode must be one of {', '.join(OVERLAY_MODES)}")
    blend = ui.get("blend")
    if blend is not None:
        if type(blend) in (int, float) and math.isfinite(blend) and 0.0 <= blend <= 1.0:
            out["blend"] = float(blend)
        else:
            problems.append("ui.blend must be a number from 0 to 1")
    resize = ui.get("resize")
    if resize is not None:
        if resize in RESIZE_SIDES:
            out["resize"] = resize
        else:
            problems.append("ui.resize must be 'before' or 'after'")
    return out, problems


def clean_summary(summary: Any) -> tuple[dict[str, Any] | None, list[str]]:
    """A project's ``summary`` with the entries the app reads made safe.

    ``stages`` (the optional stages' reports: name -> object) and ``counts``
    (name -> whole number) are kept where well formed, dropped otherwise; other
    entries pass through untouched.
    """
    if summary is None:
        return None, []
    if not isinstance(summary, dict):
        return None, [f"summary must be an object, got {_kind(summary)}"]
    out = dict(summary)
    problems: list[str] = []
    stages = out.get("stages")
    if stages is not None and not (isinstance(stages, dict)
                                   and all(isinstance(v, dict) for v in stages.values())):
        problems.append("summary.stages must be an object of stage reports")
        del out["stages"]
    counts = out.get("counts")
    if counts is not None:
        if not isinstance(counts, dict):
            problems.append(f"summary.counts must be an object, got {_kind(counts)}")
            del out["counts"]
        else:
            out["counts"] = {k: v for k, v in counts.items()
                             if type(v) is int or (isinstance(v, dict) and k.endswith("origin"))
                             or (type(v) is float and math.isfinite(v))}
    return out, problems


def clean_disagreement(disagreement: np.ndarray | None, shape: tuple[int, int]
                       ) -> tuple[np.ndarray | None, list[str]]:
    """A project's flow disagreement if it fits photos of ``shape`` (H, W): a raster
    no larger than the photos with their proportions (within 2 %), else None and why."""
    if disagreement is None:
        return None, []
    h, w = disagreement.shape
    big_h, big_w = shape
    if h <= big_h and w <= big_w and abs((h / w) / (big_h / big_w) - 1.0) <= 0.02:
        return disagreement, []
    return None, [f"the saved flow disagreement ({h} x {w}) does not fit the {big_h} x {big_w} "
                  "photos, so the re-fit places the spline without it"]
