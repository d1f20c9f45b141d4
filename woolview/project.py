"""Project files: a whole review session saved as schema-versioned JSON.

A project holds everything needed to pick a session up again: the image paths,
the registration configuration, every correspondence with its origin, filter
verdict, active flag and whether it was edited by hand, the markers and their
pairing, and a summary of the last result. Maps and masks are not stored: they
are recomputed from the images and the correspondences.

Files are written atomically. (The desktop app keeps autosave copies and the
recent-projects list: :mod:`woolview.app.state`.)

Schema 2 added the ``weight`` column of the correspondences (schema 1
documents are migrated with weight 1).

Layout (``schema`` 2)::

    {"schema": 1, "kind": "woolview-project", "saved": ISO time, "name": str,
     "images": {"before": {"path": rel, "absolute": abs}, "after": {...},
                "before_markers": {...} | null, "after_markers": {...} | null},
     "config": RegistrationConfig,
     "matches": {"columns": [...MATCH_COLUMNS], "rows": [[...], ...]},
     "markers": {"before": [[x, y, colour], ...], "after": [[x, y, colour], ...],
                 "pairs": [[before_id, after_id], ...]} | null,
     "summary": {...} | null, "ui": {...}, "autosave_of": abs path | null}

Paths are stored relative to the project's folder (so a project moves with its
images) and absolute (so it still opens when moved alone).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from .core.atomic import atomic_write_json
from .core.config import RegistrationConfig, preset
from .core.errors import ImageLoadError, WoolviewError
from .core.tables import MATCH_COLUMNS, MarkerTable, MatchTable

SCHEMA = 2
"""Version of the project layout this module writes."""

KIND = "woolview-project"
SUFFIX = ".woolview"
AUTOSAVE_SUFFIX = ".autosave"


class ProjectError(WoolviewError):
    """A project file cannot be read: corrupt, not a project, or from a newer woolview."""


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
            "summary": _jsonable(self.summary),
            "ui": _jsonable(self.ui),
            "autosave_of": None if self.autosave_of is None else str(self.autosave_of),
        }

    @classmethod
    def from_json(cls, doc: dict[str, Any], folder: Path | None = None,
                  source: str = "project") -> "Project":
        """A project from its document (already migrated to :data:`SCHEMA`)."""
        try:
            images = doc["images"]
            before = _resolve_entry(images["before"], folder)
            after = _resolve_entry(images["after"], folder)
            marker_images = None
            if images.get("before_markers") and images.get("after_markers"):
                marker_images = {k: _resolve_entry(images[k], folder)
                                 for k in ("before_markers", "after_markers")}
            config = RegistrationConfig.model_validate(doc.get("config") or {})
            matches = MatchTable.from_json(doc.get("matches") or {})
            markers = None if not doc.get("markers") else MarkerTable.from_json(doc["markers"])
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(x) for x in first["loc"])
            raise ProjectError(
                f"{source}: its configuration is invalid ({where}: {first['msg']})"
            ) from None
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise ProjectError(f"{source} is damaged: {_describe(exc)}") from None
        autosave_of = doc.get("autosave_of")
        return cls(
            before=before, after=after, name=str(doc.get("name") or before.stem),
            config=config, matches=matches, markers=markers, marker_images=marker_images,
            summary=doc.get("summary"), ui=dict(doc.get("ui") or {}),
            autosave_of=Path(autosave_of) if autosave_of else None,
        )

    def missing_images(self) -> list[tuple[str, Path]]:
        """``(role, path)`` of every image of the project that is not on disk."""
        out = [(role, p) for role, p in (("before", self.before), ("after", self.after))
               if not Path(p).is_file()]
        for role, p in (self.marker_images or {}).items():
            if not Path(p).is_file():
                out.append((role.replace("_", " "), p))
        return out


def _describe(exc: Exception) -> str:
    if isinstance(exc, KeyError):
        return f"the entry {exc.args[0]!r} is missing"
    return str(exc) or type(exc).__name__


def _path_entry(path: Path, folder: Path | None) -> dict[str, str]:
    absolute = Path(os.path.abspath(path))
    entry = {"absolute": absolute.as_posix()}
    if folder is not None:
        try:
            entry["path"] = Path(os.path.relpath(absolute, os.path.abspath(folder))).as_posix()
        except ValueError:  # another drive
            pass
    return entry


def _resolve_entry(entry: Any, folder: Path | None) -> Path:
    if isinstance(entry, str):
        entry = {"path": entry}
    rel, absolute = entry.get("path"), entry.get("absolute")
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
    version = doc.get("schema")
    if not isinstance(version, int):
        raise ProjectError(f"{source} has no schema version; it is not a woolview project")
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
    try:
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


