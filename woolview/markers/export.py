"""Export of marker ground truth in the formats researchers and labelling tools read.

For each dataset pair the markers are detected and matched with
:func:`~woolview.markers.truth.load_marker_truth`, and written as

``markers.csv``
    One row per before marker of every pair: position before and after (empty
    after coordinates for removed markers), colours, displacement, confidences,
    and the positions moved onto the unmarked photos (``*_unmarked``: where the
    marker's wool lies in the photo without pins, by
    :func:`~woolview.markers.unmarked.unmarked_truth`; empty where the pair has no
    unmarked photo of the same size or the flow around the marker is not reliable).
``after_only.csv``
    After markers that match no before marker.
``correspondences.json``
    All pairs with image paths relative to the dataset root, image sizes and
    every marker (``schema`` 1, pixel units, ``mm_per_px``).
``labelme/<fleece>_<SS>_00_markers.json``, ``labelme/<fleece>_<SS>_02_markers.json``
    One LabelMe (5.x) file per marker image: a ``point`` shape per marker,
    labelled with its colour; ``group_id`` is the marker id, the same in the
    before and the after file for a matched pair. ``imagePath`` is relative to
    the JSON file, as LabelMe itself writes it.
``cvat_annotations.xml``
    "CVAT for images 1.1" XML with every marker image: a ``points`` element per
    marker, labelled with its colour, with ``marker_id``, ``status`` and
    ``pair`` attributes.
``overlays/<fleece>_<SS>.png``
    Before and after marker images side by side, markers drawn with
    :func:`~woolview.markers.match.draw_markers`, about 1600 px wide.

Marker ids are per pair: before marker ``i`` (the row of
:class:`~woolview.markers.match.MarkerCorrespondences`, the number
:func:`~woolview.markers.match.draw_markers` writes) has id ``i``; after markers
matched to no before marker get ids ``N, N + 1, ...`` after the ``N`` before
markers. Coordinates are pixels with ``(0, 0)`` the centre of the top-left pixel.

Readers for the CSV, LabelMe and CVAT files are provided for round trips.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..core.atomic import atomic_write_bytes, atomic_write_json, atomic_write_text
from ..core.errors import DatasetError, WoolviewError
from ..core.progress import CancelArg, ProgressCallback, check_cancel, report
from ..io.dataset import DatasetPair
from ..io.images import load_image, save_image
from .detect import COLOURS, Markers
from .match import MarkerCorrespondences, draw_markers
from .truth import load_marker_truths

FORMATS: tuple[str, ...] = ("csv", "json", "labelme", "cvat")
"""Formats :func:`export_markers` can write."""

MM_PER_PX = 0.54
"""Scale of the dataset rig's camera."""

SCHEMA = 1
"""Version of the ``correspondences.json`` layout."""

LABELME_VERSION = "5.5.0"
CVAT_VERSION = "1.1"
OVERLAY_WIDTH = 1600
"""Overlays are downscaled to at most this width (both panels together)."""

UNKNOWN_LABEL = "unknown"
"""Label of markers whose colour class is unknown (``""``)."""

CSV_FILE = "markers.csv"
AFTER_ONLY_FILE = "after_only.csv"
JSON_FILE = "correspondences.json"
LABELME_DIR = "labelme"
CVAT_FILE = "cvat_annotations.xml"
OVERLAY_DIR = "overlays"

CSV_COLUMNS: tuple[str, ...] = (
    "pair", "marker_id", "colour", "after_colour", "before_x", "before_y",
    "after_x", "after_y", "removed", "displacement_px", "before_confidence",
    "after_confidence", "before_x_unmarked", "before_y_unmarked", "after_x_unmarked",
    "after_y_unmarked",
)
AFTER_ONLY_COLUMNS: tuple[str, ...] = (
    "pair", "marker_id", "colour", "after_x", "after_y", "after_confidence",
)

# status of a marker in LabelMe "description" and the CVAT "status" attribute
MATCHED, REMOVED, AFTER_ONLY = "matched", "removed", "after_only"
_STATUSES = (MATCHED, REMOVED, AFTER_ONLY)

_LABEL_RGB = {
    "red": (230, 30, 30), "orange": (255, 150, 0), "yellow": (255, 255, 0),
    "green": (0, 200, 60), "blue": (40, 140, 255), "navy": (90, 90, 255),
    "purple": (200, 60, 220), "pink": (255, 120, 200), "white": (255, 255, 255),
    UNKNOWN_LABEL: (128, 128, 128),
}

_STR_COLUMNS = {"pair", "colour", "after_colour"}
_INT_COLUMNS = {"marker_id"}
_BOOL_COLUMNS = {"removed"}


# ---------------------------------------------------------------------------
# one pair's ground truth as plain records


@dataclass
class _PairRecord:
    """A pair's ground truth, ready to be written in any format."""

    name: str
    fleece: str
    step: str
    root: Path
    images: dict[str, Path | None]
    size: dict[str, tuple[int, int]]  # marker image -> (width, height)
    markers: list[dict[str, Any]]
    after_only: list[dict[str, Any]]
    corr: MarkerCorrespondences
    after_stand_in: bool = False
    warnings: list[str] = field(default_factory=list)


def _xy(v: np.ndarray) -> list[float] | None:
    if not np.all(np.isfinite(v)):
        return None
    return [float(v[0]), float(v[1])]


def _num(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def _label(colour: str) -> str:
    return str(colour) or UNKNOWN_LABEL


def _records(corr: MarkerCorrespondences, moved: MarkerCorrespondences | None = None,
             kept: np.ndarray | None = None) -> tuple[list[dict], list[dict]]:
    """Marker rows (one per before marker) and after-only rows of a correspondence set;
    ``moved`` / ``kept`` (:func:`~woolview.markers.unmarked.unmarked_truth`) give the
    rows' positions on the unmarked photos."""
    n = len(corr)
    row_of = {} if kept is None else {int(i): j for j, i in enumerate(np.flatnonzero(kept))}
    after_colour = corr.after_colour
    disp = corr.displacement_norm
    before, after = corr.before, corr.after
    rows = []
    for i in range(n):
        removed = bool(corr.removed[i])
        bi, ai = int(corr.before_index[i]), int(corr.after_index[i])
        rows.append({
            "id": i,
            "colour": str(corr.colour[i]),
            "after_colour": "" if removed else str(after_colour[i]),
            "before": _xy(corr.before_xy[i]),
            "after": None if removed else _xy(corr.after_xy[i]),
            "removed": removed,
            "displacement_px": None if removed else _num(disp[i]),
            "before_confidence": None if before is None else _num(before.confidence[bi]),
            "after_confidence": (
                None if removed or after is None or ai < 0 else _num(after.confidence[ai])
            ),
            "before_radius": None if before is None else _num(before.radius[bi]),
            "after_radius": (
                None if removed or after is None or ai < 0 else _num(after.radius[ai])
            ),
            "before_unmarked": None if i not in row_of else _xy(moved.before_xy[row_of[i]]),
            "after_unmarked": (None if removed or i not in row_of
                               else _xy(moved.after_xy[row_of[i]])),
        })
    extra = []
    if after is not None:
        for k, j in enumerate(corr.after_unmatched):
            j = int(j)
            extra.append({
                "id": n + k,
                "colour": str(after.colour[j]),
                "after": _xy(after.xy[j]),
                "after_confidence": _num(after.confidence[j]),
                "after_radius": _num(after.radius[j]),
            })
    return rows, extra


def _pair_folder(pair: DatasetPair) -> Path:
    for p in (pair.before_markers, pair.after_markers, pair.before, pair.after):
        if p is not None:
            return Path(p).parent
    raise DatasetError(f"{pair.name}: no image of this pair exists")


def _image_size(path: Path) -> tuple[int, int]:
    """``(width, height)`` of an image (from the PNG header when it is a PNG)."""
    with open(path, "rb") as fh:
        head = fh.read(24)
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    h, w = load_image(path).shape[:2]
    return int(w), int(h)


def _load_record(pair: DatasetPair, cancel: CancelArg = None) -> _PairRecord:
    folder = _pair_folder(pair)
    step = str(pair.step)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        corr, on_unmarked = load_marker_truths(pair, cancel=cancel)
        moved, kept = on_unmarked if on_unmarked is not None else (None, None)
    images: dict[str, Path | None] = {
        "before": pair.before,
        "after": pair.after,
        "before_markers": pair.before_markers,
        "after_markers": pair.after_markers,
    }
    size = {k: _image_size(images[k]) for k in ("before_markers", "after_markers")}
    rows, extra = _records(corr, moved, kept)
    messages = [str(w.message) for w in caught]
    for m in messages:
        warnings.warn(f"{pair.name}: {m}", stacklevel=3)
    return _PairRecord(
        name=pair.name, fleece=pair.fleece, step=step, root=folder.parent,
        images=images, size=size, markers=rows, after_only=extra, corr=corr,
        after_stand_in=bool(pair.after_stand_in), warnings=messages,
    )


# ---------------------------------------------------------------------------
# paths


def _relpath(path: Path | None, start: Path) -> str | None:
    """``path`` relative to the folder ``start`` (POSIX separators), absolute only
    where no relative path exists (another drive)."""
    if path is None:
        return None
    try:
        return Path(os.path.relpath(os.path.abspath(path), os.path.abspath(start))).as_posix()
    except ValueError:
        return Path(os.path.abspath(path)).as_posix()


def _labelme_name(rec: _PairRecord, key: str) -> str:
    return f"{rec.fleece}_{Path(rec.images[key]).stem}.json"  # type: ignore[arg-type]


# ---------------------------------------------------------------------------
# writers


def _fmt(v: float | None, digits: int = 3) -> str:
    return "" if v is None else f"{v:.{digits}f}"


def _csv_text(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    out = io.StringIO()
    wr = csv.writer(out, lineterminator="\n")
    wr.writerow(header)
    wr.writerows(rows)
    return out.getvalue()


def _write_markers_csv(path: str | Path, records: Sequence[_PairRecord]) -> None:
    """``markers.csv``: one row per before marker of every pair (see :data:`CSV_COLUMNS`)."""
    rows = []
    for rec in records:
        for m in rec.markers:
            b, a = m["before"] or [None, None], m["after"] or [None, None]
            rows.append([
                rec.name, m["id"], m["colour"], m["after_colour"],
                _fmt(b[0]), _fmt(b[1]), _fmt(a[0]), _fmt(a[1]), int(m["removed"]),
                _fmt(m["displacement_px"]), _fmt(m["before_confidence"]),
                _fmt(m["after_confidence"]),
                *(_fmt(v) for v in (m["before_unmarked"] or [None, None])),
                *(_fmt(v) for v in (m["after_unmarked"] or [None, None])),
            ])
    atomic_write_text(path, _csv_text(CSV_COLUMNS, rows))


def _write_after_only_csv(path: str | Path, records: Sequence[_PairRecord]) -> None:
    """``after_only.csv``: after markers matched to no before marker."""
    rows = []
    for rec in records:
        for m in rec.after_only:
            a = m["after"] or [None, None]
            rows.append([rec.name, m["id"], m["colour"], _fmt(a[0]), _fmt(a[1]),
                         _fmt(m["after_confidence"])])
    atomic_write_text(path, _csv_text(AFTER_ONLY_COLUMNS, rows))


def _finite(obj: Any) -> Any:
    """``obj`` with non-finite floats replaced by ``None`` (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def _round(v: list[float] | float | None, digits: int = 4) -> Any:
    if v is None:
        return None
    if isinstance(v, list):
        return [round(x, digits) for x in v]
    return round(v, digits)


def _correspondences_json(records: Sequence[_PairRecord], out_dir: Path) -> dict[str, Any]:
    """The ``correspondences.json`` document of ``records`` (written into ``out_dir``)."""
    pairs = []
    for rec in records:
        w, h = rec.size["before_markers"]
        aw, ah = rec.size["after_markers"]
        pairs.append({
            "pair": rec.name,
            "fleece": rec.fleece,
            "step": rec.step,
            **{f"{k}_image": _relpath(rec.images[k], rec.root)
               for k in ("before", "after", "before_markers", "after_markers")},
            "after_stand_in": rec.after_stand_in,
            "width": w,
            "height": h,
            **({"after_width": aw, "after_height": ah} if (aw, ah) != (w, h) else {}),
            "transform": rec.corr.transform.tolist(),
            "summary": rec.corr.summary(),
            "markers": [{
                "id": m["id"], "colour": m["colour"], "after_colour": m["after_colour"],
                "before": _round(m["before"]), "after": _round(m["after"]),
                "removed": m["removed"], "displacement_px": _round(m["displacement_px"]),
                "before_confidence": _round(m["before_confidence"]),
                "after_confidence": _round(m["after_confidence"]),
                "before_radius": _round(m["before_radius"], 2),
                "after_radius": _round(m["after_radius"], 2),
                "before_unmarked": _round(m["before_unmarked"]),
                "after_unmarked": _round(m["after_unmarked"]),
            } for m in rec.markers],
            "after_only": [{
                "id": m["id"], "colour": m["colour"], "after": _round(m["after"]),
                "after_confidence": _round(m["after_confidence"]),
                "after_radius": _round(m["after_radius"], 2),
            } for m in rec.after_only],
        })
    roots = {rec.root.resolve() for rec in records}
    return _finite({
        "pairs": pairs,
        "dataset_root": _relpath(roots.pop(), out_dir) if len(roots) == 1 else None,
        "units": "px",
        "mm_per_px": MM_PER_PX,
        "schema": SCHEMA,
    })


def _labelme_doc(rec: _PairRecord, key: str, json_dir: Path) -> dict[str, Any]:
    shapes = []

    def shape(colour: str, xy: list[float], mid: int, status: str) -> dict[str, Any]:
        return {
            "label": _label(colour), "points": [_round(xy)], "group_id": int(mid),
            "description": status, "shape_type": "point", "flags": {}, "mask": None,
        }

    if key == "before_markers":
        for m in rec.markers:
            if m["before"] is not None:
                shapes.append(shape(m["colour"], m["before"], m["id"],
                                    REMOVED if m["removed"] else MATCHED))
    else:
        for m in rec.markers:
            if m["after"] is not None:
                shapes.append(shape(m["after_colour"], m["after"], m["id"], MATCHED))
        for m in rec.after_only:
            if m["after"] is not None:
                shapes.append(shape(m["colour"], m["after"], m["id"], AFTER_ONLY))
    w, h = rec.size[key]
    return {
        "version": LABELME_VERSION,
        "flags": {},
        "shapes": shapes,
        "imagePath": _relpath(rec.images[key], json_dir),
        "imageData": None,
        "imageHeight": h,
        "imageWidth": w,
    }


def _write_labelme(rec: _PairRecord, out_dir: Path) -> list[Path]:
    """The two LabelMe files of one pair in ``out_dir``; returns their paths."""
    paths = []
    for key in ("before_markers", "after_markers"):
        path = out_dir / _labelme_name(rec, key)
        atomic_write_json(path, _finite(_labelme_doc(rec, key, out_dir)))
        paths.append(path)
    return paths


def _sub(parent: ET.Element, tag: str, text: Any = None, **attrib: str) -> ET.Element:
    el = ET.SubElement(parent, tag, attrib)
    if text is not None:
        el.text = str(text)
    return el


def _cvat_xml(records: Sequence[_PairRecord]) -> bytes:
    """"CVAT for images 1.1" XML of the marker images of ``records``."""
    used = {_label(m["colour"]) for r in records for m in r.markers + r.after_only}
    used |= {_label(m["after_colour"]) for r in records for m in r.markers if not m["removed"]}
    labels = list(COLOURS) + ([UNKNOWN_LABEL] if UNKNOWN_LABEL in used else [])
    max_id = max([m["id"] for r in records for m in r.markers + r.after_only] + [9999])

    root = ET.Element("annotations")
    _sub(root, "version", CVAT_VERSION)
    task = _sub(_sub(root, "meta"), "task")
    _sub(task, "name", "woolview marker ground truth")
    _sub(task, "size", 2 * len(records))
    _sub(task, "mode", "annotation")
    _sub(task, "overlap", 0)
    _sub(task, "flipped", "False")
    xml_labels = _sub(task, "labels")
    for name in labels:
        lab = _sub(xml_labels, "label")
        _sub(lab, "name", name)
        _sub(lab, "color", "#{:02x}{:02x}{:02x}".format(*_LABEL_RGB[name]))
        _sub(lab, "type", "points")
        attrs = _sub(lab, "attributes")
        for aname, itype, default, values in (
            ("marker_id", "number", "0", f"0\n{max_id}\n1"),
            ("status", "select", MATCHED, "\n".join(_STATUSES)),
            ("pair", "text", "", ""),
        ):
            a = _sub(attrs, "attribute")
            _sub(a, "name", aname)
            _sub(a, "mutable", "False")
            _sub(a, "input_type", itype)
            _sub(a, "default_value", default)
            _sub(a, "values", values)

    def points(image: ET.Element, colour: str, xy: list[float], mid: int, status: str,
               pair: str) -> None:
        p = _sub(image, "points", label=_label(colour), source="auto", occluded="0",
                 points=f"{xy[0]:.2f},{xy[1]:.2f}", z_order="0")
        _sub(p, "attribute", mid, name="marker_id")
        _sub(p, "attribute", status, name="status")
        _sub(p, "attribute", pair, name="pair")

    image_id = 0
    for rec in records:
        for key in ("before_markers", "after_markers"):
            w, h = rec.size[key]
            name = _relpath(rec.images[key], rec.root)
            image = _sub(root, "image", id=str(image_id), name=str(name), width=str(w),
                         height=str(h))
            image_id += 1
            if key == "before_markers":
                for m in rec.markers:
                    if m["before"] is not None:
                        points(image, m["colour"], m["before"], m["id"],
                               REMOVED if m["removed"] else MATCHED, rec.name)
            else:
                for m in rec.markers:
                    if m["after"] is not None:
                        points(image, m["after_colour"], m["after"], m["id"], MATCHED,
                               rec.name)
                for m in rec.after_only:
                    if m["after"] is not None:
                        points(image, m["colour"], m["after"], m["id"], AFTER_ONLY, rec.name)
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="utf-8", xml_declaration=True) + b"\n"


def _scaled(corr: MarkerCorrespondences, s: float) -> MarkerCorrespondences:
    def markers(m: Markers | None) -> Markers | None:
        return None if m is None else Markers(m.xy * s, m.colour, m.confidence, m.radius * s)

    return MarkerCorrespondences(
        corr.before_xy * s, corr.after_xy * s, corr.colour, corr.removed,
        corr.after_unmatched, corr.before_index, corr.after_index, corr.transform,
        markers(corr.before), markers(corr.after),
    )


def _overlay_image(rec: _PairRecord, width: int = OVERLAY_WIDTH) -> np.ndarray:
    """Before and after marker images side by side with the markers drawn.

    Both images are downscaled first (to at most ``width`` px together) and the
    markers drawn at the small scale, so circles and ids stay legible.
    """
    imgs = [load_image(rec.images[k])  # type: ignore[arg-type]
            for k in ("before_markers", "after_markers")]
    gap = 8
    s = min(1.0, (width - gap) / sum(im.shape[1] for im in imgs))
    if s < 1.0:
        imgs = [cv2.resize(im, (max(1, round(im.shape[1] * s)), max(1, round(im.shape[0] * s))),
                           interpolation=cv2.INTER_AREA) for im in imgs]
    corr = _scaled(rec.corr, s) if s < 1.0 else rec.corr
    panels = [draw_markers(imgs[0], corr, side="before"),
              draw_markers(imgs[1], corr, side="after")]
    h = max(p.shape[0] for p in panels)
    out = np.full((h, panels[0].shape[1] + gap + panels[1].shape[1], 3), 40, np.uint8)
    out[: panels[0].shape[0], : panels[0].shape[1]] = panels[0]
    out[: panels[1].shape[0], panels[0].shape[1] + gap:] = panels[1]
    return out


# ---------------------------------------------------------------------------
# the export


def _check_formats(formats: Sequence[str]) -> tuple[str, ...]:
    formats = tuple(dict.fromkeys(str(f).lower() for f in formats))
    bad = [f for f in formats if f not in FORMATS]
    if bad:
        raise ValueError(f"unknown marker export format(s) {bad}; choose from {list(FORMATS)}")
    return formats


def _write_tables(records: list[_PairRecord], out: Path, formats: tuple[str, ...],
                  files: dict[str, list[Path]]) -> None:
    """The dataset-wide files of ``formats`` (CSV, JSON, CVAT) for ``records``."""
    if "csv" in formats:
        _write_markers_csv(out / CSV_FILE, records)
        _write_after_only_csv(out / AFTER_ONLY_FILE, records)
        files["csv"] += [out / CSV_FILE, out / AFTER_ONLY_FILE]
    if "json" in formats:
        atomic_write_json(out / JSON_FILE, _correspondences_json(records, out))
        files["json"].append(out / JSON_FILE)
    if "cvat" in formats:
        atomic_write_bytes(out / CVAT_FILE, _cvat_xml(records))
        files["cvat"].append(out / CVAT_FILE)


def export_markers(
    pairs: Sequence[DatasetPair],
    out_dir: str | Path,
    *,
    formats: Sequence[str] = FORMATS,
    progress: ProgressCallback | None = None,
    overlays: bool = True,
    cancel: CancelArg = None,
) -> dict[str, Any]:
    """Detect, match and export the marker ground truth of dataset pairs.

    Parameters
    ----------
    pairs : list of DatasetPair
        Pairs from :func:`~woolview.io.dataset.discover_dataset`. The marker
        images are read from each pair's fleece folder.
    out_dir : path
        Output folder (created). Files: ``markers.csv`` and ``after_only.csv``
        (``"csv"``), ``correspondences.json`` (``"json"``),
        ``labelme/<fleece>_<SS>_0{0,2}_markers.json`` (``"labelme"``),
        ``cvat_annotations.xml`` (``"cvat"``) and ``overlays/<fleece>_<SS>.png``
        (``overlays``). Every file is written atomically.
    formats : sequence of str
        Any of :data:`FORMATS`.
    progress : callable, optional
        ``progress(stage, fraction)``, called before each pair and at the end.
    overlays : bool
        Also draw a side-by-side overlay per pair.
    cancel : CancelToken or callable, optional
        Checked between pairs and inside each pair's detection; raises
        ``Cancelled`` (files of earlier pairs stay; the tables are not written).

    Returns
    -------
    dict
        ``n_pairs``, ``n_exported``, ``n_failed``, ``n_markers`` (before
        markers), ``n_matched``, ``n_removed``, ``n_after_only``; ``pairs``:
        one entry per pair (its counts, or its ``error``, and any detector
        ``warnings``); ``failed``: ``{"pair", "error"}`` per pair whose ground
        truth could not be built (skipped); ``files``: the written paths per
        format (``"csv"``, ``"json"``, ``"labelme"``, ``"cvat"``, ``"overlays"``).

    Raises
    ------
    ValueError
        An unknown format.
    """
    formats = _check_formats(formats)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, list[Path]] = {k: [] for k in (*formats, *(["overlays"] if overlays else []))}
    records: list[_PairRecord] = []
    per_pair: list[dict[str, Any]] = []
    failed: list[dict[str, str]] = []
    n = len(pairs)
    for k, pair in enumerate(pairs):
        check_cancel(cancel)
        report(progress, "markers", k / max(n, 1))
        try:
            rec = _load_record(pair, cancel)
        except (WoolviewError, OSError) as exc:
            failed.append({"pair": pair.name, "error": str(exc)})
            per_pair.append({"pair": pair.name, "error": str(exc)})
            continue
        records.append(rec)
        s = rec.corr.summary()
        per_pair.append({
            "pair": rec.name,
            "n_markers": len(rec.markers),
            "n_matched": s["n_matched"],
            "n_removed": s["n_removed"],
            "n_after_only": len(rec.after_only),
            "disp_median": s["disp_median"],
            "warnings": rec.warnings,
        })
        if "labelme" in formats:
            files["labelme"] += _write_labelme(rec, out / LABELME_DIR)
        if overlays:
            path = out / OVERLAY_DIR / f"{rec.fleece}_{rec.step}.png"
            save_image(path, _overlay_image(rec))
            files["overlays"].append(path)
    _write_tables(records, out, formats, files)
    report(progress, "markers", 1.0)
    return {
        "out_dir": out,
        "n_pairs": n,
        "n_exported": len(records),
        "n_failed": len(failed),
        "n_markers": sum(len(r.markers) for r in records),
        "n_matched": sum(r.corr.n_matched for r in records),
        "n_removed": sum(r.corr.n_removed for r in records),
        "n_after_only": sum(len(r.after_only) for r in records),
        "pairs": per_pair,
        "failed": failed,
        "files": files,
    }


# ---------------------------------------------------------------------------
# readers


def _parse_cell(column: str, text: str) -> Any:
    if column in _STR_COLUMNS:
        return text
    if text == "":
        return None
    if column in _INT_COLUMNS:
        return int(text)
    if column in _BOOL_COLUMNS:
        return text.strip().lower() in ("1", "true", "yes")
    try:
        return float(text)
    except ValueError:
        return text


def read_markers_csv(path: str | Path) -> list[dict[str, Any]]:
    """Rows of a ``markers.csv`` or ``after_only.csv``.

    Returns
    -------
    list of dict
        One dict per row keyed by column: ``pair``, colours as str,
        ``marker_id`` int, ``removed`` bool, numbers as float, empty cells None.
    """
    with open(path, newline="", encoding="utf-8") as fh:
        return [{k: _parse_cell(k, v) for k, v in row.items()} for row in csv.DictReader(fh)]


def read_labelme(path: str | Path) -> dict[str, Any]:
    """The point shapes of a LabelMe JSON file.

    Returns
    -------
    dict
        ``version``, ``image_path`` (as stored, relative to the JSON file),
        ``width``, ``height`` and ``markers``: ``{"id", "colour", "x", "y",
        "status"}`` per point shape (``id`` is the ``group_id``, ``colour`` the
        label, ``status`` the description).
    """
    doc = json.loads(Path(path).read_text(encoding="utf-8"))
    markers = []
    for s in doc.get("shapes", []):
        if s.get("shape_type") != "point" or not s.get("points"):
            continue
        x, y = s["points"][0]
        markers.append({"id": s.get("group_id"), "colour": s.get("label"), "x": float(x),
                        "y": float(y), "status": s.get("description") or ""})
    return {
        "version": doc.get("version"),
        "image_path": doc.get("imagePath"),
        "width": doc.get("imageWidth"),
        "height": doc.get("imageHeight"),
        "markers": markers,
    }


def read_cvat(path: str | Path) -> dict[str, Any]:
    """The images and point annotations of a "CVAT for images" XML file.

    Returns
    -------
    dict
        ``version``, ``labels`` (names from the meta) and ``images``: per image
        ``{"id", "name", "width", "height", "markers"}`` with per ``points``
        element ``{"id", "colour", "x", "y", "points", "attributes"}``: ``id``
        the ``marker_id`` attribute (None without it), ``x, y`` its first point,
        ``points`` all its points.
    """
    root = ET.parse(path).getroot()
    if root.tag != "annotations":
        raise ValueError(f"{path}: not a CVAT annotations file (root <{root.tag}>)")
    labels = [el.text or "" for el in root.iterfind("meta/*/labels/label/name")]
    images = []
    for im in root.iterfind("image"):
        markers = []
        for p in im.iterfind("points"):
            pts = [tuple(float(c) for c in xy.split(","))
                   for xy in p.get("points", "").split(";") if xy.strip()]
            attrs = {a.get("name", ""): a.text or "" for a in p.iterfind("attribute")}
            mid = attrs.get("marker_id")
            markers.append({
                "id": int(mid) if mid not in (None, "") else None,
                "colour": p.get("label"),
                "x": pts[0][0] if pts else None,
                "y": pts[0][1] if pts else None,
                "points": pts,
                "attributes": attrs,
            })
        images.append({
            "id": int(im.get("id", len(images))),
            "name": im.get("name"),
            "width": int(im.get("width", 0)),
            "height": int(im.get("height", 0)),
            "markers": markers,
        })
    return {"version": root.findtext("version"), "labels": labels, "images": images}


def export_pair_markers(
    corr: Any,
    out_dir: str | Path,
    *,
    name: str,
    before_image: str | Path,
    after_image: str | Path,
    before_markers: str | Path | None = None,
    after_markers: str | Path | None = None,
    size: tuple[int, int] | None = None,
    formats: Sequence[str] = ("csv", "json", "labelme", "cvat"),
) -> dict[str, list[Path]]:
    """Write one pair's marker correspondences in the formats of
    :func:`export_markers` (same files and layouts).

    ``export_markers`` detects the markers of dataset pairs itself; this writes
    a given :class:`~woolview.markers.MarkerCorrespondences` instead, e.g. the
    markers a user corrected in the app.

    Parameters
    ----------
    corr : MarkerCorrespondences
    name : pair name (``fleece/step`` in dataset exports)
    before_image, after_image : the registration inputs
    before_markers, after_markers : the marker photos (default: the inputs)
    size : (width, height) of the marker photos; read from them when omitted
    """
    formats = _check_formats(formats)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    bm = Path(before_markers or before_image)
    am = Path(after_markers or after_image)
    images: dict[str, Path | None] = {"before": Path(before_image), "after": Path(after_image),
                                      "before_markers": bm, "after_markers": am}
    sizes = {k: size if size is not None else _image_size(images[k])  # type: ignore[arg-type]
             for k in ("before_markers", "after_markers")}
    fleece, _, step = name.rpartition("/")
    rows, extra = _records(corr)
    rec = _PairRecord(
        name=name, fleece=fleece or Path(bm).parent.name or "pair", step=step or name,
        root=bm.parent, images=images, size=sizes, markers=rows, after_only=extra, corr=corr,
    )
    files: dict[str, list[Path]] = {k: [] for k in formats}
    _write_tables([rec], out, formats, files)
    if "labelme" in formats:
        files["labelme"] += _write_labelme(rec, out / LABELME_DIR)
    return files
