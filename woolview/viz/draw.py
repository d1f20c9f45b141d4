"""Overlay and match drawings written next to every registration."""

from __future__ import annotations

import cv2
import numpy as np

from ..core.types import Matches

LINE_COLOUR = (255, 230, 0)
UNSURE_COLOUR = (255, 0, 255)
"""Skirting-line stretches where the registration is not sure (dashed)."""
REMOVED_TINT = (230, 40, 40)
DASH_PX = 14.0
"""Length of a dash (and of a gap) of an unsure stretch, full-resolution px."""


def draw_overlay(
    before: np.ndarray,
    removed: np.ndarray,
    lines: list[np.ndarray],
    *,
    before_mask: np.ndarray | None = None,
    alpha: float = 0.45,
    thickness: int | None = None,
    line_confidence: list[np.ndarray] | None = None,
    low_confidence: float = 0.5,
) -> np.ndarray:
    """The before photo with removed wool tinted and the skirting line drawn.

    Parameters
    ----------
    before : (H, W, 3) uint8 RGB
    removed : (H, W) bool
    lines : list of (K, 2) ``(x, y)`` polylines
    before_mask : (H, W) bool, optional
        Its outline is drawn thin in white for reference.
    line_confidence : list of (K,) float, optional
        The registration's confidence at each vertex of each line
        (:func:`woolview.refine.line_confidence`): stretches below ``low_confidence``
        are drawn dashed in :data:`UNSURE_COLOUR`, with a legend, so that a wool
        handler checks them by eye.
    """
    out = before.copy()
    if removed.any():
        tint = np.array(REMOVED_TINT, dtype=np.float32)
        sel = removed.astype(bool)
        out[sel] = (out[sel] * (1 - alpha) + tint * alpha).astype(np.uint8)
    thickness = thickness or max(2, round(max(before.shape[:2]) / 600))
    if before_mask is not None:
        cs, _ = cv2.findContours(before_mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                 cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, cs, -1, (255, 255, 255), 1, cv2.LINE_AA)
    shift = 4
    unsure_drawn = False
    for i, line in enumerate(lines):
        pts = np.round(line * (1 << shift)).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(out, [pts], False, (0, 0, 0), thickness + 2, cv2.LINE_AA, shift)
        if line_confidence is None or len(line) < 2:
            cv2.polylines(out, [pts], False, LINE_COLOUR, thickness, cv2.LINE_AA, shift)
            continue
        unsure = np.asarray(line_confidence[i]) < low_confidence
        for run, dashed in _stretches(unsure):
            if run.stop - run.start < 2:  # the last vertex alone: its segment is drawn
                continue
            seg = line[run]
            if dashed:
                unsure_drawn = True
                for dash in _dashes(seg, DASH_PX):
                    dp = np.round(dash * (1 << shift)).astype(np.int32).reshape(-1, 1, 2)
                    cv2.polylines(out, [dp], False, UNSURE_COLOUR, thickness, cv2.LINE_AA, shift)
            else:
                sp = np.round(seg * (1 << shift)).astype(np.int32).reshape(-1, 1, 2)
                cv2.polylines(out, [sp], False, LINE_COLOUR, thickness, cv2.LINE_AA, shift)
    if unsure_drawn:
        _legend(out, f"dashed: registration unsure (confidence < {low_confidence:g}), check by eye")
    return out


def _stretches(flags: np.ndarray) -> list[tuple[slice, bool]]:
    """Runs of equal flags as slices that share their end vertex with the next run."""
    n = len(flags)
    edges = np.flatnonzero(np.diff(flags.astype(np.int8))) + 1
    bounds = [0, *edges.tolist(), n]
    return [(slice(a, min(b + 1, n)), bool(flags[a])) for a, b in zip(bounds[:-1], bounds[1:])
            if b > a]


def _dashes(seg: np.ndarray, dash: float) -> list[np.ndarray]:
    """Every other ``dash``-long piece of a polyline, cut by arc length (a piece may end
    between two vertices: skirting lines have long straight segments)."""
    seg = np.asarray(seg, np.float64)
    d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(seg, axis=0), axis=1))])
    if d[-1] <= dash:
        return [seg]
    out = []
    for start in np.arange(0.0, d[-1], 2.0 * dash):
        stop = min(start + dash, d[-1])
        inner = (d > start) & (d < stop)
        at = np.concatenate([[start], d[inner], [stop]])
        piece = np.column_stack([np.interp(at, d, seg[:, 0]), np.interp(at, d, seg[:, 1])])
        out.append(piece)
    return out


def _legend(image: np.ndarray, text: str) -> None:
    h, w = image.shape[:2]
    size = max(0.5, w / 2600)
    y = h - int(14 * size) - 4
    for colour, t in (((0, 0, 0), 4), (UNSURE_COLOUR, 2)):
        cv2.putText(image, text, (10, y), cv2.FONT_HERSHEY_SIMPLEX, size, colour, t, cv2.LINE_AA)


def confidence_colours(confidence: np.ndarray) -> np.ndarray:
    """Red (0) through yellow (0.5) to green (1): ``(..., 3)`` float32 RGB in [0, 255]
    (NaN counts as 0)."""
    c = np.clip(np.nan_to_num(np.asarray(confidence, np.float32), nan=0.0), 0.0, 1.0)
    out = np.empty((*c.shape, 3), np.float32)
    np.multiply(np.minimum(2.0 * (1.0 - c), 1.0), 255.0, out=out[..., 0])
    np.multiply(np.minimum(2.0 * c, 1.0), 255.0, out=out[..., 1])
    out[..., 2] = 0.0
    return out


def draw_confidence(before: np.ndarray, confidence: np.ndarray, *,
                    removed: np.ndarray | None = None, alpha: float = 0.6) -> np.ndarray:
    """The before photo tinted by the registration's confidence: red (0) through
    yellow to green (1) on the fleece (:func:`confidence_colours`), the background
    darkened.

    Parameters
    ----------
    before : (H, W, 3) uint8 RGB
    confidence : (H, W) float in [0, 1], NaN outside the before fleece
    removed : (H, W) bool, optional
        Removed wool, darkened like the background instead of tinted: it has no
        correspondence (it is not in the after photo), so its confidence is low by
        construction and says nothing.
    """
    conf = np.asarray(confidence, np.float32)
    on = np.isfinite(conf)
    if removed is not None:
        on &= ~np.asarray(removed, bool)
    # the colours of 256 confidence levels, looked up per pixel, blended by OpenCV
    lut = np.round(confidence_colours(np.linspace(0.0, 1.0, 256, dtype=np.float32)))
    level = cv2.convertScaleAbs(np.clip(np.nan_to_num(conf, nan=0.0), 0.0, 1.0), alpha=255.0)
    tinted = cv2.addWeighted(before, 1.0 - alpha, lut.astype(np.uint8)[level], alpha, 0.0)
    return np.where(on[..., None], tinted, cv2.convertScaleAbs(before, alpha=0.35))


def _draw_arrows(image: np.ndarray, p: np.ndarray, q: np.ndarray, colour, thick: int,
                 tip_length: float = 0.25) -> None:
    """``cv2.arrowedLine`` from each ``p`` to its ``q`` (int32 ``(N, 2)``): the same three
    lines an arrow, in the same order, given to one ``cv2.polylines`` call instead of
    3 N line calls. The pixels are ``arrowedLine``'s."""
    if len(p) == 0:
        return
    d = (p - q).astype(np.float64)
    size = np.hypot(d[:, 0], d[:, 1]) * tip_length
    angle = np.arctan2(d[:, 1], d[:, 0])
    segments = np.empty((len(p), 3, 2, 2), np.int32)
    segments[:, 0, 0], segments[:, 0, 1] = p, q
    for j, turn in ((1, np.pi / 4), (2, -np.pi / 4)):
        segments[:, j, 0, 0] = np.rint(q[:, 0] + size * np.cos(angle + turn))
        segments[:, j, 0, 1] = np.rint(q[:, 1] + size * np.sin(angle + turn))
        segments[:, j, 1] = q
    cv2.polylines(image, list(segments.reshape(-1, 2, 2)), False, colour, thick, cv2.LINE_AA)


def draw_matches(
    before: np.ndarray,
    after: np.ndarray,
    putative: Matches,
    kept: np.ndarray,
    *,
    max_lines: int = 4000,
    seed: int = 0,
) -> np.ndarray:
    """Match displacements drawn on the before photo, above the after photo.

    Each match is an arrow from its before position to its after position
    (drawn in the before frame), red when the filter rejected it and green when
    kept; the after photo below shows the kept after positions. At most
    ``max_lines`` of each kind are drawn (a random, repeatable subset).
    """
    h, w = before.shape[:2]
    top = cv2.convertScaleAbs(before, alpha=0.55)
    bottom = cv2.convertScaleAbs(after, alpha=0.55)
    rng = np.random.default_rng(seed)
    kept = np.asarray(kept, dtype=bool)
    thick = max(1, round(max(h, w) / 1500))
    for sel, colour in ((~kept, (255, 60, 60)), (kept, (70, 255, 70))):
        idx = np.nonzero(sel)[0]
        if len(idx) > max_lines:
            idx = np.sort(rng.choice(idx, max_lines, replace=False))
        p = np.round(putative.before_xy[idx]).astype(np.int32)
        q = np.round(putative.after_xy[idx]).astype(np.int32)
        _draw_arrows(top, p, q, colour, thick)
        if colour[1] == 255:
            for b in q.tolist():
                cv2.circle(bottom, b, thick + 1, colour, -1, cv2.LINE_AA)
    canvas = np.concatenate([top, np.full((4, w, 3), 255, np.uint8), bottom], axis=0)
    label = f"putative {len(putative)}  kept {int(kept.sum())}  rejected {int((~kept).sum())}"
    size = max(0.6, w / 2000)
    for colour, t in (((0, 0, 0), 4), ((255, 255, 255), 2)):
        cv2.putText(canvas, label, (10, int(30 * size)), cv2.FONT_HERSHEY_SIMPLEX, size, colour,
                    t, cv2.LINE_AA)
    return canvas
