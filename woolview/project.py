"""Project files: a whole review session saved as schema-versioned JSON.

A project holds everything needed to pick a session up again: the image paths,
the registration configuration, every correspondence with its origin, filter
verdict, active flag and whether it was edited by hand, the markers and their
pairing, the photometric refinement's flow disagreement, and a summary of the last
result. Maps and masks are not stored: they are recomputed from the images, the
correspondences and the disagreement (which places the spline blend where the fit is
unsure, as the run did).

Files are written atomically. (The desktop app keeps autosave copies and the
recent-projects list: :mod:`woolview.app.state`.)

Schema 2 added the ``weight`` column of the correspondences (schema 1
documents are migrated with weight 1).

Layout (``schema`` 2)::

    {"schema": 2, "kind": "woolview-project", "saved": ISO time, "name": str,
     "images": {"before": {"path": rel, "absolute": abs}, "after": {...},
                "before_markers": {...} | null, "after_markers": {...} | null},
     "config": RegistrationConfig,
     "matches": {"columns": [...MATCH_COLUMNS], "rows": [[...], ...]},
     "markers": {"before": [[x, y, colour], ...], "after": [[x, y, colour], ...],
                 "pairs": [[before_id, after_id], ...]} | null,
     "flow_disagreement": {"shape": [h, w], "dtype": "float32",
                           "data": base64 of the zlib-compressed raster} | null,
     "summary": {...} | null, "ui": {...}, "autosave_of": abs path | null}

``flow_disagreement`` (optional: absent from files written before it existed,
which older readers ignore) is the refinement's forward-backward disagreement on the
cells the fit reads it on (:func:`woolview.deform.support.disagreement_cells`),
little-endian, NaN where it was not measured.

Paths are stored relative to the project's folder (so a project moves with its
images) and absolute (so it still opens when moved alone).

Reading validates the whole document against a schema (:class:`ProjectDocument`)
before anything is built from it: every field's type (no number where a path
belongs, no ``true`` for a schema version), finite coordinates within
:data:`MAX_COORDINATE` px, origins, flags and weights of every correspondence,
marker pairs that name existing markers once each, and the file's size
(:data:`MAX_PROJECT_BYTES`) and nesting depth (:data:`MAX_DEPTH`). Whatever is
wrong comes out as one :class:`ProjectError` naming the field.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
import os
import re
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_validator,
)

from .core.atomic import atomic_write_json
from .core.config import MAX_ORIGIN_WEIGHT, RegistrationConfig, preset
from .core.errors import ImageLoadError, WoolviewError
from .core.tables import MATCH_COLUMNS, MarkerTable, MatchTable
from .core.types import ORIGINS

SCHEMA = 2
"""Version of the project layout this module writes."""

KIND = "woolview-project"
SUFFIX = ".woolview"
AUTOSAVE_SUFFIX = ".autosave"


MAX_PROJECT_BYTES = 512 << 20
"""Largest project file read (a million correspondences take about 100 MB)."""
MAX_DEPTH = 32
"""Deepest nesting of lists and objects read (a project's own layout is 4 deep)."""
MAX_COORDINATE = 1e7
"""Largest magnitude of a correspondence or marker coordinate, px."""
MAX_RASTER_CELLS = 1 << 26
"""Most values of a raster read (the flow disagreement; a 2464 x 1028 pair has 158,000)."""


class ProjectError(WoolviewError):
    """A project file cannot be read: corrupt, not a project, or from a newer woolview."""


# ---------------------------------------------------------------------------
# the document schema


class _Strict(BaseModel):
    # strict: no "5" for 5, no true for 1, no number for a path; unknown keys are
    # ignored (a later schema may add some without breaking older readers)
    model_config = ConfigDict(strict=True, allow_inf_nan=False, extra="ignore")


class ImageEntry(_Strict):
    """Where an image lies: relative to the project's folder and/or absolute."""

    path: str | None = None
    absolute: str | None = None

    @model_validator(mode="before")
    @classmethod
    def _from_path(cls, value: Any) -> Any:
        if isinstance(value, str):
            return {"path": value}
        if not isinstance(value, dict):
            raise ValueError(f"must be a path or an object with 'path' and 'absolute', "
                             f"got {_kind(value)}")
        return value

    @model_validator(mode="after")
    def _has_a_path(self) -> "ImageEntry":
        if not self.path and not self.absolute:
            raise ValueError("has no path")
        return self


class ImagesDoc(_Strict):
    before: ImageEntry
    after: ImageEntry
    before_markers: ImageEntry | None = None
    after_markers: ImageEntry | None = None


def _coordinate(value: Any, where: str) -> float:
    if type(value) not in (int, float) or not math.isfinite(value) or abs(value) > MAX_COORDINATE:
        raise ValueError(f"{where} must be a finite coordinate within {MAX_COORDINATE:g} px, "
                         f"got {_short(value)}")
    return float(value)


def _check_match_row(row: Any, i: int, col: dict[str, int]) -> None:
    if not isinstance(row, list) or len(row) != len(col):
        raise ValueError(f"rows[{i}] must be a list of {len(col)} values, got {_short(row)}")
    for name in ("before_x", "before_y", "after_x", "after_y"):
        _coordinate(row[col[name]], f"rows[{i}] {name}")
    score = row[col["score"]]
    if score is not None and (type(score) not in (int, float) or not math.isfinite(score)):
        raise ValueError(f"rows[{i}] score must be a finite number or null, got {_short(score)}")
    if row[col["origin"]] not in ORIGINS:
        raise ValueError(f"rows[{i}] origin must be one of {', '.join(ORIGINS)}, "
                         f"got {_short(row[col['origin']])}")
    for name in ("active", "kept", "edited"):
        if type(row[col[name]]) is not bool:
            raise ValueError(f"rows[{i}] {name} must be true or false, got {_short(row[col[name]])}")
    weight = row[col["weight"]]
    if type(weight) not in (int, float) or not 0 <= weight <= MAX_ORIGIN_WEIGHT:
        raise ValueError(f"rows[{i}] weight must be a number in [0, {MAX_ORIGIN_WEIGHT:g}], "
                         f"got {_short(weight)}")


class MatchesDoc(_Strict):
    """``{"columns": [...], "rows": [[...], ...]}`` (:data:`MATCH_COLUMNS`, any order)."""

    columns: list[str] = Field(default_factory=lambda: list(MATCH_COLUMNS))
    rows: list[Any] = Field(default_factory=list)

    @model_validator(mode="after")
    def _rows_fit_columns(self) -> "MatchesDoc":
        missing = [c for c in MATCH_COLUMNS if c not in self.columns]
        if missing:
            raise ValueError(f"columns lack {', '.join(missing)}")
        if len(set(self.columns)) != len(self.columns):
            raise ValueError("columns name a column twice")
        col = {c: k for k, c in enumerate(self.columns)}
        for i, row in enumerate(self.rows):
            _check_match_row(row, i, col)
        return self


def _check_marker(row: Any, side: str, i: int) -> None:
    if not isinstance(row, list) or len(row) != 3:
        raise ValueError(f"{side}[{i}] must be [x, y, colour], got {_short(row)}")
    _coordinate(row[0], f"{side}[{i}] x")
    _coordinate(row[1], f"{side}[{i}] y")
    if not isinstance(row[2], str):
        raise ValueError(f"{side}[{i}] colour must be text, got {_short(row[2])}")


class MarkersDoc(_Strict):
    """Markers of both photos, ``[x, y, colour]`` each, and ``[before, after]`` index pairs."""

    before: list[Any] = Field(default_factory=list)
    after: list[Any] = Field(default_factory=list)
    pairs: list[list[int]] = Field(default_factory=list)

    @model_validator(mode="after")
    def _pairs_in_range(self) -> "MarkersDoc":
        for side, rows in (("before", self.before), ("after", self.after)):
            for i, row in enumerate(rows):
                _check_marker(row, side, i)
        seen_b: set[int] = set()
        seen_a: set[int] = set()
        for k, pair in enumerate(self.pairs):
            if len(pair) != 2:
                raise ValueError(f"pairs[{k}] must be [before index, after index], got {pair}")
            i, j = pair
            if not 0 <= i < len(self.before) or not 0 <= j < len(self.after):
                raise ValueError(f"pairs[{k}] = [{i}, {j}] names a marker that does not exist "
                                 f"({len(self.before)} before, {len(self.after)} after)")
            if i in seen_b or j in seen_a:
                raise ValueError(f"pairs[{k}] = [{i}, {j}] pairs a marker twice")
            seen_b.add(i)
            seen_a.add(j)
        return self


class RasterDoc(_Strict):
    """A float32 raster: ``{"shape": [h, w], "dtype": "float32", "data": base64}``,
    the data the zlib-compressed little-endian values (NaN allowed, not inf or < 0)."""

    shape: list[int]
    dtype: Literal["float32"] = "float32"
    data: str
    _values: np.ndarray = PrivateAttr()

    @model_validator(mode="after")
    def _decodes(self) -> "RasterDoc":
        self._values = self._decode()
        return self

    def values(self) -> np.ndarray:
        """The raster, decoded and checked once when the document was read."""
        return self._values

    def _decode(self) -> np.ndarray:
        """The raster from ``data`` (raises ValueError naming what is wrong)."""
        if len(self.shape) != 2 or min(self.shape) < 1 or math.prod(self.shape) > MAX_RASTER_CELLS:
            raise ValueError(f"shape must be [rows, columns], at most {MAX_RASTER_CELLS} values, "
                             f"got {_short(self.shape)}")
        expected = math.prod(self.shape) * 4
        try:
            packed = base64.b64decode(self.data, validate=True)
            inflate = zlib.decompressobj()
            raw = inflate.decompress(packed, expected + 1)
        except (binascii.Error, zlib.error, ValueError):
            raise ValueError("data is not base64 of zlib-compressed values") from None
        if len(raw) != expected or inflate.unconsumed_tail or not inflate.eof:
            raise ValueError(f"data does not hold {self.shape[0]} x {self.shape[1]} float32 values")
        values = np.frombuffer(raw, "<f4").reshape(self.shape).astype(np.float32)
        finite = np.isfinite(values)
        if np.isinf(values).any() or (values[finite] < 0).any():
            raise ValueError("values must be non-negative or NaN")
        return values

    @classmethod
    def encode(cls, values: np.ndarray) -> dict[str, Any]:
        """The document of a 2-D raster (written as float32)."""
        a = np.ascontiguousarray(values, "<f4")
        if a.ndim != 2:
            raise ValueError(f"a raster must be 2-D, got shape {a.shape}")
        return {"shape": list(a.shape), "dtype": "float32",
                "data": base64.b64encode(zlib.compress(a.tobytes(), 6)).decode("ascii")}


class ProjectDocument(_Strict):
    """A project file (schema :data:`SCHEMA`, after migration), as read."""

    schema_: int = Field(alias="schema")
    kind: Literal["woolview-project"] = KIND
    name: str | None = None
    images: ImagesDoc
    config: dict[str, Any] | None = None
    matches: MatchesDoc | None = None
    markers: MarkersDoc | None = None
    flow_disagreement: RasterDoc | None = None
    summary: dict[str, Any] | None = None
    ui: dict[str, Any] | None = None
    autosave_of: str | None = None

    @field_validator("autosave_of")
    @classmethod
    def _a_path(cls, value: str | None) -> str | None:
        return value or None


def _kind(value: Any) -> str:
    return "null" if value is None else {bool: "true/false", int: "a number", float: "a number",
                                         str: "text", list: "a list", dict: "an object"}.get(
        type(value), type(value).__name__)


def _short(value: Any) -> str:
    text = json.dumps(value, allow_nan=True, default=str) if not isinstance(value, float) else (
        repr(value) if math.isfinite(value) else str(value).replace("nan", "NaN"))
    return text if len(text) <= 40 else text[:37] + "..."


def _depth(obj: Any) -> int:
    """Nesting depth of lists and objects, without recursion."""
    deepest, stack = 0, [(obj, 1)]
    while stack:
        node, d = stack.pop()
        if isinstance(node, dict):
            children = node.values()
        elif isinstance(node, list):
            children = node
        else:
            continue
        deepest = max(deepest, d)
        if deepest > MAX_DEPTH:
            break
        stack.extend((c, d + 1) for c in children if isinstance(c, (dict, list)))
    return deepest


_PLAIN = {
    "dict_type": "must be an object ({...})",
    "model_type": "must be an object ({...})",
    "model_attributes_type": "must be an object ({...})",
    "list_type": "must be a list ([...])",
    "string_type": "must be text",
    "bool_type": "must be true or false",
    "int_type": "must be a whole number",
    "int_parsing": "must be a whole number",
    "float_type": "must be a number",
    "float_parsing": "must be a number",
    "finite_number": "must be a finite number",
}
"""Plain words for pydantic's error types a user meets in a damaged project."""


def _validation_message(exc: ValidationError, source: str) -> str:
    first = exc.errors()[0]
    loc = [str(x) for x in first["loc"]]
    where = ".".join(loc).replace("schema_", "schema")
    msg = re.sub(r" or instance of \w+", "", str(first["msg"]).removeprefix("Value error, "))
    msg = _PLAIN.get(str(first["type"]), msg)
    if first["type"] == "missing":
        return f"{source} is damaged: the entry {where!r} is missing"
    if first["type"] not in ("value_error", "assertion_error") and "input" in first:
        msg += f", got {_short(first['input'])}"
    return f"{source} is damaged: {where}: {msg}" if where else f"{source} is damaged: {msg}"


def validate_document(doc: Any, source: str = "project") -> ProjectDocument:
    """Check a (migrated) project document against the schema.

    Raises
    ------
    ProjectError
        One line naming the first field that is wrong.
    """
    if not isinstance(doc, dict):
        raise ProjectError(f"{source} is not a woolview project (not a JSON object)")
    if _depth(doc) > MAX_DEPTH:
        raise ProjectError(f"{source} is damaged: nested more than {MAX_DEPTH} levels deep")
    try:
        return ProjectDocument.model_validate(doc)
    except ValidationError as exc:
        raise ProjectError(_validation_message(exc, source)) from None


def _v1_to_v2(doc: dict[str, Any]) -> dict[str, Any]:
    """Schema 1 had no correspondence weights: every row gets weight 1."""
    matches = doc.get("matches")
    if isinstance(matches, dict) and isinstance(matches.get("rows"), list):
        columns = list(matches.get("columns", MATCH_COLUMNS[:-1]))
        if "weight" not in columns:
            rows = [list(r) + [1.0] if isinstance(r, (list, tuple)) else r
                    for r in matches["rows"]]
            doc["matches"] = {**matches, "columns": columns + ["weight"], "rows": rows}
    doc["schema"] = 2
    return doc


MIGRATIONS: dict[int, Callable[[dict[str, Any]], dict[str, Any]]] = {1: _v1_to_v2}
"""``MIGRATIONS[v]`` turns a schema ``v`` document into schema ``v + 1``."""


# ---------------------------------------------------------------------------
# the project


@dataclass
class Project:
    """A saved review session (see the module docstring for the file layout)."""

    before: Path
    after: Path
    name: str = "pair"
    config: RegistrationConfig = field(default_factory=lambda: preset("sparse"))
    matches: MatchTable = field(default_factory=MatchTable)
    markers: MarkerTable | None = None
    marker_images: dict[str, Path] | None = None
    summary: dict[str, Any] | None = None
    ui: dict[str, Any] = field(default_factory=dict)
    autosave_of: Path | None = None
    """For an autosave: the project it belongs to (None for an unsaved session)."""
    flow_disagreement: np.ndarray | None = None
    """The photometric refinement's flow disagreement the correspondences were fitted
    with (:attr:`woolview.fitting.RegistrationResult.disagreement`; None: not refined)."""

    def to_json(self, folder: Path | None = None) -> dict[str, Any]:
        """The project document, with paths relative to ``folder`` where possible."""
        images: dict[str, Any] = {
            "before": _path_entry(self.before, folder),
            "after": _path_entry(self.after, folder),
        }
        for key in ("before_markers", "after_markers"):
            p = (self.marker_images or {}).get(key)
            images[key] = None if p is None else _path_entry(p, folder)
        return {
            "schema": SCHEMA,
            "kind": KIND,
            "saved": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "name": self.name,
            "images": images,
            "config": self.config.model_dump(),
            "matches": self.matches.to_json(),
            "markers": None if self.markers is None else self.markers.to_json(),
            "flow_disagreement": (None if self.flow_disagreement is None
                                  else RasterDoc.encode(self.flow_disagreement)),
            "summary": _jsonable(self.summary),
            "ui": _jsonable(self.ui),
            "autosave_of": None if self.autosave_of is None else str(self.autosave_of),
        }

    @classmethod
    def from_json(cls, doc: dict[str, Any], folder: Path | None = None,
                  source: str = "project") -> "Project":
        """A project from its document (already migrated to :data:`SCHEMA`)."""
        parsed = validate_document(doc, source)
        images = parsed.images
        before = _resolve_entry(images.before, folder)
        after = _resolve_entry(images.after, folder)
        marker_images = None
        if images.before_markers and images.after_markers:
            marker_images = {"before_markers": _resolve_entry(images.before_markers, folder),
                             "after_markers": _resolve_entry(images.after_markers, folder)}
        try:
            config = RegistrationConfig.model_validate(parsed.config or {})
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(x) for x in first["loc"])
            msg = str(first["msg"]).removeprefix("Value error, ")
            raise ProjectError(
                f"{source}: its configuration is invalid ({where}: {msg})"
            ) from None
        try:
            matches = MatchTable.from_json(
                parsed.matches.model_dump() if parsed.matches else {})
            markers = None if not parsed.markers else MarkerTable.from_json(
                parsed.markers.model_dump())
        except (TypeError, ValueError, IndexError) as exc:  # the schema should catch all
            raise ProjectError(f"{source} is damaged: {exc}") from None
        autosave_of = parsed.autosave_of
        return cls(
            before=before, after=after, name=parsed.name or before.stem,
            config=config, matches=matches, markers=markers, marker_images=marker_images,
            summary=parsed.summary, ui=dict(parsed.ui or {}),
            autosave_of=Path(autosave_of) if autosave_of else None,
            flow_disagreement=(None if parsed.flow_disagreement is None
                               else parsed.flow_disagreement.values()),
        )

    def missing_images(self) -> list[tuple[str, Path]]:
        """``(role, path)`` of every image of the project that is not on disk."""
        out = [(role, p) for role, p in (("before", self.before), ("after", self.after))
               if not Path(p).is_file()]
        for role, p in (self.marker_images or {}).items():
            if not Path(p).is_file():
                out.append((role.replace("_", " "), p))
        return out


def _path_entry(path: Path, folder: Path | None) -> dict[str, str]:
    absolute = Path(os.path.abspath(path))
    entry = {"absolute": absolute.as_posix()}
    if folder is not None:
        try:
            entry["path"] = Path(os.path.relpath(absolute, os.path.abspath(folder))).as_posix()
        except ValueError:  # another drive
            pass
    return entry


def _resolve_entry(entry: ImageEntry, folder: Path | None) -> Path:
    rel, absolute = entry.path, entry.absolute
    candidates = []
    if rel is not None:
        candidates.append(Path(rel) if folder is None else Path(folder) / rel)
    if absolute is not None:
        candidates.append(Path(absolute))
    if not candidates:
        raise ValueError("an image entry has no path")
    for c in candidates:
        if c.is_file():
            return Path(os.path.normpath(c))
    return Path(os.path.normpath(candidates[0]))


def _jsonable(obj: Any) -> Any:
    """``obj`` with numpy values and paths turned into JSON types, NaN into null."""
    if obj is None or isinstance(obj, (str, bool, int)):
        return obj
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, Path):
        return obj.as_posix()
    return str(obj)


# ---------------------------------------------------------------------------
# reading and writing


def migrate(doc: dict[str, Any], source: str = "project") -> dict[str, Any]:
    """Bring a project document of any known schema up to :data:`SCHEMA`."""
    if "schema" not in doc:
        raise ProjectError(f"{source} has no schema version; it is not a woolview project")
    version = doc["schema"]
    if type(version) is not int:  # not bool either: ``true`` is no version
        raise ProjectError(f"{source} is damaged: its schema version must be a whole number, "
                           f"got {_short(version)}")
    if version > SCHEMA:
        raise ProjectError(
            f"{source} was written by a newer woolview (project schema {version}; "
            f"this version reads up to {SCHEMA}); please update woolview"
        )
    while version < SCHEMA:
        step = MIGRATIONS.get(version)
        if step is None:
            raise ProjectError(f"{source} uses project schema {version}, which is no longer read")
        doc = step(dict(doc))
        version = int(doc.get("schema", version + 1))
    return doc


def read_document(path: str | Path) -> dict[str, Any]:
    """The migrated JSON document of a project file (raises :class:`ProjectError`)."""
    path = Path(path)
    if not path.exists():
        raise ProjectError(f"project file not found: {path}")
    if path.is_dir():
        raise ProjectError(f"{path} is a folder, not a project file")
    if not path.is_file():
        raise ProjectError(f"{path} is not a regular file, not a project file")
    try:
        if path.stat().st_size > MAX_PROJECT_BYTES:
            raise ProjectError(f"project file {path.name} is larger than "
                               f"{MAX_PROJECT_BYTES >> 20} MB; it is not a woolview project")
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ProjectError(f"{path.name} is not a woolview project (not a text file)") from None
    except OSError as exc:
        raise ProjectError(f"cannot read {path}: {exc.strerror or exc}") from None
    if not text.strip():
        raise ProjectError(f"project file {path.name} is empty (damaged or incompletely copied)")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ProjectError(
            f"project file {path.name} is damaged (invalid JSON at line {exc.lineno}, "
            f"column {exc.colno}); an autosave copy may still be available"
        ) from None
    except RecursionError:
        raise ProjectError(f"project file {path.name} is damaged: nested more than "
                           f"{MAX_DEPTH} levels deep") from None
    if not isinstance(doc, dict) or doc.get("kind", KIND) != KIND:
        raise ProjectError(f"{path.name} is not a woolview project")
    return migrate(doc, source=f"project file {path.name}")


def load_project(path: str | Path, *, check_images: bool = True) -> Project:
    """Read a project file.

    Parameters
    ----------
    path : path of a ``.woolview`` file (or of an autosave)
    check_images : bool
        Raise :class:`~woolview.core.errors.ImageLoadError` if an image the
        project names is missing; pass False to inspect such a project (e.g. to
        let the user locate the images with :meth:`Project.missing_images`).

    Raises
    ------
    ProjectError
        The file is missing, corrupt, not a project, or from a newer woolview.
    ImageLoadError
        ``check_images`` and an image is missing.
    """
    path = Path(path)
    doc = read_document(path)
    project = Project.from_json(doc, folder=path.parent, source=f"project file {path.name}")
    if check_images:
        missing = project.missing_images()
        if missing:
            role, p = missing[0]
            more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
            raise ImageLoadError(
                f"the {role} image of project {path.name} was not found: {p}{more}. "
                "Move it back, or open the project and locate it."
            )
    return project


def save_project(path: str | Path, project: Project) -> Path:
    """Write ``project`` to ``path`` atomically (adds the ``.woolview`` suffix if missing)."""
    path = Path(path)
    if path.suffix != SUFFIX and not path.name.endswith(AUTOSAVE_SUFFIX):
        path = path.with_name(path.name + SUFFIX)
    atomic_write_json(path, project.to_json(folder=path.parent))
    return path


