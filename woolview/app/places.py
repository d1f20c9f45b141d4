"""Where the app proposes to write (projects, exports) and what it will not overwrite.

Save and export dialogs start in the project's folder, else the folder last
written to (remembered between sessions), else the user's documents folder:
never the photos' folder, which for the bundled sample is the installation and
holds its ground truth. A proposed file name is one that does not exist yet;
a chosen file or folder that would replace files is confirmed first, and the
pair's own photos and anything inside the installation are never written.
Plain Python, no Qt.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterable
from pathlib import Path

from ..markers.export import (
    AFTER_ONLY_FILE,
    CSV_FILE,
    CVAT_FILE,
    JSON_FILE,
    LABELME_DIR,
)
from ..outputs import INCOMPLETE, MANIFEST, RESULT_FILES
from .session import Session

__all__ = ["EXPORT_FOLDER_FILES", "Places", "installation_dirs", "safe_stem", "unused_path"]

_MASKS = ("removed.png", "before_mask.png", "after_mask.png")
_MARKERS = (CSV_FILE, AFTER_ONLY_FILE, JSON_FILE, CVAT_FILE, LABELME_DIR)
EXPORT_FOLDER_FILES: dict[str, tuple[str, ...]] = {
    "masks": _MASKS,
    "markers": _MARKERS,
    "all": (*RESULT_FILES.values(), MANIFEST, INCOMPLETE, "skirting_line.svg", *_MASKS,
            "correspondences.csv", "correspondences.json", "markers"),
}
"""What a folder export writes into its folder, by kind."""


def installation_dirs() -> list[Path]:
    """Folders that belong to woolview itself: the package and the bundled sample."""
    from .. import __file__ as package_init
    from ..demo import SAMPLE_DIR

    return [Path(package_init).resolve().parent, Path(SAMPLE_DIR).resolve()]


def safe_stem(name: str) -> str:
    """``name`` as a file name stem (``fleece00/00`` -> ``fleece00_00``)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "pair"


def unused_path(folder: Path, name: str) -> Path:
    """``folder / name``, or ``name`` with `` (2)``, `` (3)``… before its suffix if taken."""
    p = Path(folder) / name
    k = 2
    while p.exists():
        p = Path(folder) / f"{Path(name).stem} ({k}){Path(name).suffix}"
        k += 1
    return p


def _inside(path: Path, folder: Path) -> bool:
    try:
        Path(os.path.abspath(path)).resolve().relative_to(folder)
        return True
    except ValueError:
        return False


def _writable_dir(d: Path | None) -> bool:
    return d is not None and d.is_dir() and os.access(d, os.W_OK)


class Places:
    """Output folders and write checks for the current session.

    Parameters
    ----------
    session : callable() -> Session or None
    load_remembered : callable() -> str or None
        The folder last written to, from the app's settings.
    store_remembered : callable(str)
        Remember a folder written to.
    home : Path, optional
        Where to start when nothing else fits (default: ``~/Documents`` if it
        exists, else ``~``).
    """

    def __init__(self, session: Callable[[], Session | None],
                 load_remembered: Callable[[], str | None],
                 store_remembered: Callable[[str], None], home: Path | None = None) -> None:
        self.session = session
        self.load_remembered = load_remembered
        self.store_remembered = store_remembered
        self.home = home

    def _home(self) -> Path:
        if self.home is not None:
            return self.home
        docs = Path.home() / "Documents"
        return docs if docs.is_dir() else Path.home()

    def output_dir(self) -> Path:
        """The project's folder, else the last folder written to, else :attr:`home`."""
        s = self.session()
        candidates = []
        if s is not None and s.project_path is not None:
            candidates.append(Path(s.project_path).parent)
        remembered = self.load_remembered()
        if remembered:
            candidates.append(Path(remembered))
        for d in candidates:
            if _writable_dir(d) and self.refusal(d) is None:
                return d
        return self._home()

    def propose_file(self, name: str) -> Path:
        """A new file called ``name`` (prefixed with the pair's name) in :meth:`output_dir`."""
        s = self.session()
        prefix = f"{safe_stem(s.pair.name)}_" if s is not None else ""
        return unused_path(self.output_dir(), prefix + name)

    def propose_project(self) -> Path:
        s = self.session()
        from ..project import SUFFIX

        return unused_path(self.output_dir(), f"{safe_stem(s.pair.name if s else 'pair')}{SUFFIX}")

    def remember(self, written: Path) -> None:
        """Remember the folder of ``written`` (a file) or ``written`` itself (a folder)."""
        folder = written if written.is_dir() else written.parent
        self.store_remembered(str(Path(os.path.abspath(folder))))

    def _inputs(self) -> list[Path]:
        s = self.session()
        if s is None:
            return []
        paths = [s.pair.before_path, s.pair.after_path, *(s.marker_images or {}).values()]
        return [Path(p) for p in paths if p is not None]

    def refusal(self, path: Path) -> str | None:
        """Why the app will not write ``path`` (a file or folder), or None."""
        for d in installation_dirs():
            if _inside(path, d):
                return (f"{path} is inside woolview's own installation (the bundled sample "
                        "and its ground truth); choose another folder")
        for p in self._inputs():
            if Path(os.path.abspath(path)) == Path(os.path.abspath(p)):
                return f"{path} is one of the pair's photos"
        return None

    def clashes(self, folder: Path, names: Iterable[str]) -> list[str]:
        """The names in ``folder`` that an export writing ``names`` would replace."""
        folder = Path(folder)
        if not folder.is_dir():
            return []
        return [n for n in names if (folder / n).exists()]
