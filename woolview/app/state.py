"""What the desktop app keeps between sessions: autosave copies, recovery files
and the recent-projects list.

While a session runs, an autosave copy is kept beside the project
(``<project>.autosave``) or, for a project never saved, in a recovery folder;
after a crash the newer autosave is offered on open.
"""

from __future__ import annotations

import json
import os
import re
import uuid
from pathlib import Path

from ..core.atomic import atomic_write_json
from ..project import AUTOSAVE_SUFFIX, SUFFIX, Project, read_document


def state_dir() -> Path:
    """Where woolview keeps recovery files and the recent-projects list.

    ``$WOOLVIEW_STATE_DIR``, else ``$XDG_STATE_HOME/woolview``, else
    ``~/.local/state/woolview``.
    """
    env = os.environ.get("WOOLVIEW_STATE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_STATE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".local" / "state") / "woolview"


def recovery_dir() -> Path:
    return state_dir() / "recovery"


def new_session_id() -> str:
    return uuid.uuid4().hex[:12]


def autosave_path(project_path: str | Path | None, name: str = "untitled",
                  session: str = "") -> Path:
    """The autosave file of a project, or of an unsaved session in :func:`recovery_dir`."""
    if project_path is not None:
        p = Path(project_path)
        return p.with_name(p.name + AUTOSAVE_SUFFIX)
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "untitled"
    return recovery_dir() / f"{safe}-{session or new_session_id()}{SUFFIX}{AUTOSAVE_SUFFIX}"


def write_autosave(project: Project, project_path: str | Path | None, *, name: str = "",
                   session: str = "") -> Path:
    """Write the autosave copy of ``project``; returns its path."""
    target = autosave_path(project_path, name or project.name, session)
    doc = project.to_json(folder=Path(project_path).parent if project_path else None)
    doc["autosave_of"] = None if project_path is None else os.path.abspath(project_path)
    atomic_write_json(target, doc)
    return target


def newer_autosave(project_path: str | Path) -> Path | None:
    """The autosave of ``project_path`` if it is newer than the project itself."""
    p = Path(project_path)
    a = autosave_path(p)
    if not a.is_file():
        return None
    if not p.is_file() or a.stat().st_mtime > p.stat().st_mtime:
        return a
    return None


def load_autosave(path: str | Path) -> Project:
    """An autosave file as a project (its images are not checked)."""
    path = Path(path)
    doc = read_document(path)
    owner = doc.get("autosave_of")
    folder = Path(owner).parent if owner else path.parent
    return Project.from_json(doc, folder=folder, source=f"autosave {path.name}")


def remove_autosave(path: str | Path) -> None:
    try:
        Path(path).unlink()
    except FileNotFoundError:
        pass


def recovery_files() -> list[Path]:
    """Autosaves of sessions that were never saved (newest first)."""
    d = recovery_dir()
    if not d.is_dir():
        return []
    files = [p for p in d.glob(f"*{SUFFIX}{AUTOSAVE_SUFFIX}") if p.is_file()]
    return sorted(files, key=lambda p: p.stat().st_mtime, reverse=True)


def _recent_file() -> Path:
    return state_dir() / "recent.json"


def recent_projects(limit: int = 10) -> list[Path]:
    """Recently opened or saved projects that still exist, newest first."""
    try:
        items = json.loads(_recent_file().read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []
    if not isinstance(items, list):
        return []
    return [Path(p) for p in items if isinstance(p, str) and Path(p).is_file()][:limit]


def add_recent(path: str | Path, limit: int = 10) -> None:
    """Put ``path`` first in the recent-projects list."""
    p = os.path.abspath(path)
    items = [str(x) for x in recent_projects(limit=100) if os.path.abspath(x) != p]
    atomic_write_json(_recent_file(), [p, *items][:limit])
