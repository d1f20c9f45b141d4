"""Discovery of before/after pairs in the fleece dataset layout.

The layout (one folder per fleece, several skirting steps each)::

    fleeceNN/
      SS_00.png          before skirting step SS (registration input)
      SS_00_markers.png  same scene with coloured markers (ground truth only)
      SS_02_markers.png  after skirting, markers on (ground truth only)
      SS_02.png          after skirting (registration input)
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import DatasetError
from ..core.types import ImagePair
from .images import SUPPORTED_SUFFIXES, load_pair

_BEFORE = re.compile(r"^(\d+)_00$")


@dataclass(frozen=True)
class DatasetPair:
    """One registration task of a dataset, with the ground-truth images if present."""

    fleece: str
    step: str
    before: Path | None
    after: Path | None
    before_markers: Path | None = None
    after_markers: Path | None = None
    after_stand_in: bool = False
    """The after photo is the next step's before photo (the steps chain)."""
    name_override: str | None = None
    """The name of a pair that is not a dataset step (two photos given by path)."""

    @property
    def name(self) -> str:
        return self.name_override or f"{self.fleece}/{self.step}"

    @property
    def complete(self) -> bool:
        """Both registration inputs exist."""
        return self.before is not None and self.after is not None

    def load(self) -> ImagePair:
        if not self.complete:
            missing = "before" if self.before is None else "after"
            raise DatasetError(f"{self.name}: the {missing} image is missing")
        return load_pair(self.before, self.after, name=self.name)


def _find(folder: Path, stem: str) -> Path | None:
    for suffix in SUPPORTED_SUFFIXES:
        p = folder / f"{stem}{suffix}"
        if p.is_file():
            return p
    return None


def find_pairs(folder: Path) -> list[DatasetPair]:
    """Pairs of one fleece folder, sorted by step.

    Where a step's after photo ``SS_02`` is missing, the next step's before photo
    stands in for it (the skirting steps chain: the after scene of one step is
    the before scene of the next) and ``after_stand_in`` says so.
    """
    folder = Path(folder)
    steps = sorted(
        {m.group(1) for p in folder.iterdir() if (m := _BEFORE.match(_stem_no_markers(p)))}
    )
    pairs = []
    for step in steps:
        after = _find(folder, f"{step}_02")
        stand_in = False
        if after is None and step.isdigit():
            # the after photo of a step is the before photo of the next one
            after = _find(folder, f"{int(step) + 1:0{len(step)}d}_00")
            stand_in = after is not None
        pairs.append(
            DatasetPair(
                fleece=folder.name,
                step=step,
                before=_find(folder, f"{step}_00"),
                after=after,
                before_markers=_find(folder, f"{step}_00_markers"),
                after_markers=_find(folder, f"{step}_02_markers"),
                after_stand_in=stand_in,
            )
        )
    return pairs


def _stem_no_markers(p: Path) -> str:
    if p.suffix.lower() not in SUPPORTED_SUFFIXES:
        return ""
    return p.stem.removesuffix("_markers")


def discover_dataset(root: str | Path, *, include_incomplete: bool = False) -> list[DatasetPair]:
    """All pairs below ``root``: a dataset folder, a single fleece folder, or a pair folder.

    Parameters
    ----------
    root : path
        A folder holding ``fleeceNN`` folders, or one fleece folder itself.
    include_incomplete : bool
        Also return steps whose before or after image is missing.

    Raises
    ------
    DatasetError
        ``root`` is not a folder or holds no pairs.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"dataset folder not found: {root}")
    folders = [root] + sorted(p for p in root.iterdir() if p.is_dir())
    pairs = [pair for f in folders for pair in find_pairs(f)]
    if not include_incomplete:
        pairs = [p for p in pairs if p.complete]
    if not pairs:
        raise DatasetError(
            f"no before/after pairs (SS_00 + SS_02 images) found in {root}"
        )
    return pairs


def dataset_pair_for(before: str | Path, after: str | Path, name: str | None = None
                     ) -> DatasetPair:
    """The :class:`DatasetPair` of two photos given by path, with their marker photos.

    Where the photos belong to a step of a dataset folder (``SS_00`` with its
    ``SS_02``, or the next step's ``SS_00`` standing in), that step is returned,
    marker photos as the dataset names them. Otherwise each photo's marker twin
    is ``<stem>_markers<suffix>`` beside it, where both exist.
    """
    before, after = Path(before), Path(after)
    if before.parent.is_dir():
        for dp in find_pairs(before.parent):
            if _same_file(dp.before, before) and _same_file(dp.after, after):
                return dp
    twins = [p.with_name(f"{p.stem}_markers{p.suffix}") for p in (before, after)]
    have = all(t.is_file() for t in twins)
    return DatasetPair(
        fleece=before.parent.name, step=before.stem, before=before, after=after,
        before_markers=twins[0] if have else None, after_markers=twins[1] if have else None,
        name_override=name or before.stem,
    )


def _same_file(a: Path | None, b: Path) -> bool:
    if a is None or not b.exists():
        return False
    try:
        return a.samefile(b)
    except OSError:
        return False


def find_pair_in_folder(folder: str | Path) -> tuple[Path, Path]:
    """The before and after images of a single-pair folder.

    Accepts ``before.*`` / ``after.*`` names, or exactly one ``SS_00`` / ``SS_02`` step.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"pair folder not found: {folder}")
    b, a = _find(folder, "before"), _find(folder, "after")
    if b is not None and a is not None:
        return b, a
    pairs = [p for p in find_pairs(folder) if p.complete]
    if len(pairs) == 1:
        return pairs[0].before, pairs[0].after  # type: ignore[return-value]
    if len(pairs) > 1:
        raise DatasetError(
            f"{folder} holds {len(pairs)} pairs; pass the before and after images explicitly"
        )
    raise DatasetError(f"no before/after images found in {folder}")
