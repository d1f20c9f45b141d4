"""Extra export formats: the skirting line as SVG and the correspondence tables.

Coordinates are before-image pixels, ``(x, y)``, x right, y down, pixel centres
at integers (the OpenCV convention), as everywhere in woolview.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape, quoteattr

import cv2
import numpy as np

from ..core.atomic import atomic_write_json, atomic_write_text
from ..core.tables import MATCH_COLUMNS, MatchTable

MATCH_CSV_COLUMNS: tuple[str, ...] = ("id", *MATCH_COLUMNS, "layer", "residual_px")
"""Columns of :func:`save_matches_csv`."""

MATCHES_SCHEMA = 1


# ---------------------------------------------------------------------------
# skirting line as SVG


def _svg_points(line: np.ndarray, decimals: int) -> str:
    # +0.5: pixel centres sit at integers, SVG user units start at the pixel corner
    return " ".join(f"{x + 0.5:.{decimals}f},{y + 0.5:.{decimals}f}" for x, y in line)


def skirting_line_svg(
    lines: Sequence[np.ndarray],
    width: int,
    height: int,
    *,
    removed: np.ndarray | None = None,
    image_href: str | None = None,
    stroke: str = "#ffe600",
    stroke_width: float = 3.0,
    fill: str = "#e62828",
    fill_opacity: float = 0.35,
    decimals: int = 2,
    title: str = "skirting line",
) -> str:
    """An SVG document of the skirting line in before-image pixels.

    Parameters
    ----------
    lines : list of (K, 2) polylines
    width, height : size of the before image (the SVG's viewBox)
    removed : (H, W) bool, optional
        Removed wool, drawn as filled regions (holes kept, even-odd rule).
    image_href : str, optional
        Link to the before photo (e.g. a path relative to the SVG) drawn underneath.
    """
    parts = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" xmlns:xlink="http://www.w3.org/1999/xlink" '
        f'width="{int(width)}" height="{int(height)}" viewBox="0 0 {int(width)} {int(height)}">',
        f"  <title>{escape(title)}</title>",
    ]
    if image_href:
        parts.append(f'  <image id="before" x="0" y="0" width="{int(width)}" '
                     f'height="{int(height)}" xlink:href={quoteattr(image_href)} '
                     f'href={quoteattr(image_href)}/>')
    if removed is not None and np.any(removed):
        contours, _ = cv2.findContours(np.asarray(removed, np.uint8), cv2.RETR_CCOMP,
                                       cv2.CHAIN_APPROX_SIMPLE)
        d = " ".join(
            "M " + _svg_points(c.reshape(-1, 2).astype(np.float64), 1) + " Z"
            for c in contours if len(c) >= 3
        )
        parts.append(f'  <path id="removed" d="{d}" fill="{fill}" fill-opacity="{fill_opacity}" '
                     'fill-rule="evenodd" stroke="none"/>')
    parts.append(f'  <g id="skirting_line" fill="none" stroke="{stroke}" '
                 f'stroke-width="{stroke_width}" stroke-linejoin="round" stroke-linecap="round">')
    for k, line in enumerate(lines):
        line = np.asarray(line, np.float64).reshape(-1, 2)
        if len(line) >= 2:
            parts.append(f'    <polyline id="segment{k}" points="{_svg_points(line, decimals)}"/>')
    parts += ["  </g>", "</svg>", ""]
    return "\n".join(parts)


def save_skirting_line_svg(path: str | Path, lines: Sequence[np.ndarray], width: int,
                           height: int, **kwargs: Any) -> Path:
    """Write :func:`skirting_line_svg` atomically."""
    path = Path(path)
    atomic_write_text(path, skirting_line_svg(lines, width, height, **kwargs))
    return path


def read_skirting_line_svg(path: str | Path) -> list[np.ndarray]:
    """The polylines of an SVG written by :func:`save_skirting_line_svg`."""
    import xml.etree.ElementTree as ET

    root = ET.parse(path).getroot()
    lines = []
    for el in root.iter():
        if el.tag.rsplit("}", 1)[-1] == "polyline":
            pts = [tuple(float(v) for v in p.split(",")) for p in el.get("points", "").split()]
            lines.append(np.asarray(pts, np.float64).reshape(-1, 2) - 0.5)
    return lines


# ---------------------------------------------------------------------------
# correspondences


def _num(v: float, digits: int = 3) -> str:
    v = float(v)
    return f"{v:.{digits}f}" if math.isfinite(v) else ""


def matches_csv_text(table: MatchTable, residual: np.ndarray | None = None) -> str:
    """CSV of every correspondence (see :data:`MATCH_CSV_COLUMNS`)."""
    out = io.StringIO()
    wr = csv.writer(out, lineterminator="\n")
    wr.writerow(MATCH_CSV_COLUMNS)
    layers = table.layers()
    res = np.full(len(table), np.nan) if residual is None else np.asarray(residual, float)
    for i in range(len(table)):
        wr.writerow([
            i, _num(table.before_xy[i, 0]), _num(table.before_xy[i, 1]),
            _num(table.after_xy[i, 0]), _num(table.after_xy[i, 1]), _num(table.score[i], 4),
            table.origin[i], int(table.active[i]), int(table.kept[i]), int(table.edited[i]),
            _num(table.weight[i], 6), layers[i], _num(res[i]),
        ])
    return out.getvalue()


def save_matches_csv(path: str | Path, table: MatchTable,
                     residual: np.ndarray | None = None) -> Path:
    path = Path(path)
    atomic_write_text(path, matches_csv_text(table, residual))
    return path


def read_matches_csv(path: str | Path) -> MatchTable:
    """A :class:`MatchTable` back from :func:`save_matches_csv`."""
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))

    def f(v: str) -> float:
        return float(v) if v != "" else float("nan")

    def b(v: str) -> bool:
        return v.strip().lower() in ("1", "true", "yes")

    return MatchTable(
        [[f(r["before_x"]), f(r["before_y"])] for r in rows],
        [[f(r["after_x"]), f(r["after_y"])] for r in rows],
        [f(r["score"]) for r in rows], [r["origin"] for r in rows],
        [b(r["active"]) for r in rows], [b(r["kept"]) for r in rows],
        [b(r["edited"]) for r in rows], [f(r.get("weight", "1")) for r in rows],
    )


def save_matches_json(path: str | Path, table: MatchTable, *, pair: str = "",
                      width: int | None = None, height: int | None = None,
                      residual: np.ndarray | None = None) -> Path:
    """JSON of every correspondence: ``{"schema", "pair", "width", "height",
    "units", "counts", "columns", "rows"}`` (rows as in the project file, plus
    the residual in px)."""
    path = Path(path)
    doc = table.to_json()
    res = np.full(len(table), np.nan) if residual is None else np.asarray(residual, float)
    doc["columns"] = [*doc["columns"], "residual_px"]
    for row, r in zip(doc["rows"], res):
        row.append(round(float(r), 4) if math.isfinite(r) else None)
    atomic_write_json(path, {
        "schema": MATCHES_SCHEMA, "pair": pair, "width": width, "height": height,
        "units": "px", "counts": table.layer_counts(), **doc,
    })
    return path


def read_matches_json(path: str | Path) -> MatchTable:
    return MatchTable.from_json(json.loads(Path(path).read_text(encoding="utf-8")))
