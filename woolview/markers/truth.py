"""Marker ground truth of one pair: the single loader every caller uses.

The evaluation, the marker export, the dense classifier's training and the
desktop app all score or label a pair against the correspondences returned by
:func:`load_marker_truth`, which reads the files a
:class:`~woolview.io.dataset.DatasetPair` names (its own paths, whatever their
format, including an after photo stood in for by the next step's before photo),
so that one pair always has one truth.
"""

from __future__ import annotations

import warnings

import numpy as np

from ..core.errors import DatasetError, ImageLoadError
from ..core.progress import CancelArg, ProgressCallback, check_cancel, report
from ..io.dataset import DatasetPair
from ..io.images import load_image
from .detect import detect_markers
from .match import MarkerCorrespondences, match_markers

__all__ = ["load_marker_truth", "load_marker_truths"]


def load_marker_truth(
    pair: DatasetPair,
    *,
    clean: tuple[np.ndarray | None, np.ndarray | None] | None = None,
    marked: tuple[np.ndarray, np.ndarray] | None = None,
    read_clean: bool = True,
    max_distance: float = 40.0,
    rough_transform: str | np.ndarray = "affine",
    progress: ProgressCallback | None = None,
    cancel: CancelArg = None,
) -> MarkerCorrespondences:
    """Detect the markers in a pair's marker photos and pair them before -> after.

    Parameters
    ----------
    pair : DatasetPair
        Its ``before_markers`` and ``after_markers`` photos are read; its
        ``before`` and ``after`` photos (the same scenes without markers) make
        the detection reliable (:func:`~woolview.markers.detect_markers`).
    clean : (before, after) arrays, optional
        The unmarked photos already in memory (skips reading them again); an
        entry whose shape differs from its marker photo is not used.
    marked : (before_markers, after_markers) arrays, optional
        The marker photos already in memory (e.g. resized to the pair); then the
        pair's marker paths are not read and need not exist.
    read_clean : bool
        Read the unmarked photos ``clean`` does not give (False: the markers of those
        photos are found by colour alone).
    max_distance, rough_transform
        See :func:`~woolview.markers.match_markers`.
    progress : callable(stage, fraction), optional
        Called with stage ``"markers"``.
    cancel : CancelToken or callable, optional
        Checked between the two detections; raises ``Cancelled``.

    Returns
    -------
    MarkerCorrespondences

    Raises
    ------
    DatasetError
        The pair has no marker photos.
    ImageLoadError
        A marker photo cannot be read.
    """
    if marked is None:
        if pair.before_markers is None or pair.after_markers is None:
            missing = "before" if pair.before_markers is None else "after"
            raise DatasetError(f"{pair.name}: the {missing} marker photo is missing")
        marked = (load_image(pair.before_markers), load_image(pair.after_markers))
    report(progress, "markers", 0.0)
    given = clean if clean is not None else (None, None)
    found = []
    for k, (image, path) in enumerate(zip(marked, (pair.before, pair.after))):
        check_cancel(cancel)
        reference = given[k]
        if reference is None and read_clean:
            reference = _optional_image(path)
        if reference is not None and reference.shape != image.shape:
            reference = None
        found.append(detect_markers(image, clean=reference))
        report(progress, "markers", 0.4 * (k + 1))
    check_cancel(cancel)
    corr = match_markers(found[0], found[1], max_distance=max_distance,
                         rough_transform=rough_transform)
    report(progress, "markers", 1.0)
    return corr


def _optional_image(path) -> np.ndarray | None:
    """An unmarked photo, or None where there is none (markers are then found by
    colour alone, which :func:`detect_markers` handles)."""
    if path is None:
        return None
    try:
        return load_image(path)
    except ImageLoadError as exc:
        warnings.warn(f"{path}: {exc}; markers are found by colour alone", stacklevel=3)
        return None


def load_marker_truths(
    pair: DatasetPair,
    clean: tuple[np.ndarray | None, np.ndarray | None] | None = None,
    *,
    cancel: CancelArg = None,
) -> tuple[MarkerCorrespondences, tuple[MarkerCorrespondences, np.ndarray] | None]:
    """The pair's marker truth as found, and moved onto its unmarked photos.

    Parameters
    ----------
    pair : DatasetPair
    clean : (before, after) arrays, optional
        The unmarked photos already in memory (the registration's inputs); a missing
        entry is read from the pair (with a warning where it cannot be, as in
        :func:`load_marker_truth`).
    cancel : CancelToken or callable, optional

    Returns
    -------
    (truth, moved)
        ``truth`` as :func:`load_marker_truth` finds it; ``moved`` is
        :func:`~woolview.markers.unmarked.unmarked_truth`'s ``(truth, kept)``, or None
        when an unmarked photo is missing or differs in size from its marker photo.

    Raises
    ------
    DatasetError, ImageLoadError
        As :func:`load_marker_truth`.
    """
    from .unmarked import unmarked_truth

    marked = None
    if pair.before_markers is not None and pair.after_markers is not None:
        marked = (load_image(pair.before_markers), load_image(pair.after_markers))
    given = clean if clean is not None else (None, None)
    clean = tuple(c if c is not None else _optional_image(path)
                  for c, path in zip(given, (pair.before, pair.after)))
    # without marker photos this raises the DatasetError that says which is missing
    truth = load_marker_truth(pair, clean=clean, marked=marked, read_clean=False,
                              cancel=cancel)
    if any(c is None or m.shape[:2] != c.shape[:2] for m, c in zip(marked, clean)):
        return truth, None
    return truth, unmarked_truth(truth, marked, clean)
