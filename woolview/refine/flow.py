"""Photometric refinement: the last pixels, from the photos themselves.

The registration (sparse + dense correspondences and the deformation fitted to
them) takes the large motion. What it leaves is small: the after photo warped onto
the before photo by the registration's map is nearly the before photo. A dense
optical flow between the two (OpenCV DIS, coarse to fine) measures that residual
at every pixel, and composing it with the map moves each pixel to where its wool
really is. The flow is trusted only where

* the wool is kept: the map takes it inside the after fleece, at least
  ``margin_px`` from removed wool and from the fleece's edge (so removed wool is
  never filled in: nothing there is measured, and nothing is moved into it), and
  at least ``removed_margin_px`` from removed wool: across the tear the before
  photo has wool and the after photo cloth, and the flow of the wool beside it,
  smoothed over that, falls short of the tear (on generated pairs with an exact
  map, the correspondences within 30 px of the tear had a p90 error of 1.8 px
  with no such margin and 0.2-0.5 px with 24 px);
* the forward flow (before -> warped after) and the backward flow (warped after
  -> before) agree to ``consistency_px`` (occlusions, wool that turned over or came
  from underneath, and texture-less stretched fibres fail this);
* the refined position lands on kept wool too.

One pixel per ``spacing`` cell of that trusted wool becomes a correspondence of
origin ``dense`` (weight ``weight``, score the agreement) that joins the fit: the
map stays the deformation's, so the desktop app's re-fit of the correspondences
gives the same registration. The forward-backward disagreement is kept for the
confidence map (:mod:`woolview.refine.confidence`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..core.config import RefineConfig
from ..core.errors import ConfigError
from ..core.progress import CancelArg, check_cancel
from ..core.types import Matches
from ..features import to_grey

__all__ = ["FlowRefinement", "ORIGIN", "dis_flow", "flow_refinement", "kept_wool"]

ORIGIN = "dense"
"""Origin of the refinement's correspondences: dense correspondences, found
photometrically instead of by descriptors."""

_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}


@dataclass
class FlowRefinement:
    """What :func:`flow_refinement` measured.

    Attributes
    ----------
    matches : Matches
        The correspondences it adds (origin :data:`ORIGIN`), before -> refined after.
    scale : float
        Working resolution of the arrays below (1: the photos' own).
    residual : (h, w, 2) float32
        Forward flow at the working scale, in full-resolution pixels: before pixel
        ``p`` (at ``p / scale`` in full resolution) is at ``map(p + residual)``.
    disagreement : (h, w) float32
        Forward-backward disagreement, full-resolution px; NaN where the wool is not
        kept (removed wool, the fleece's edge band, outside the fleece).
    trusted : (h, w) bool
        Kept wool whose flows agree and whose refined position lands on kept wool.
    kept_px : int
        Full-resolution before pixels of kept wool (the margin excluded).
    timings : dict
        Seconds of ``warp``, ``flow``, ``check`` and ``sample``.
    """

    matches: Matches
    scale: float
    residual: np.ndarray
    disagreement: np.ndarray
    trusted: np.ndarray
    kept_px: int
    timings: dict[str, float] = field(default_factory=dict)

    def disagreement_at(self, shape: tuple[int, int]) -> np.ndarray:
        """:attr:`disagreement` resampled to a full-resolution ``shape`` (NaN kept)."""
        h, w = shape
        d = self.disagreement
        if d.shape == (h, w):
            return d
        finite = np.isfinite(d)
        up = cv2.resize(np.where(finite, d, 0.0).astype(np.float32), (w, h),
                        interpolation=cv2.INTER_LINEAR)
        inside = cv2.resize(finite.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)
        return np.where(inside > 0, up, np.nan).astype(np.float32)

    def summary(self) -> dict:
        """Counts and seconds for ``report.json``."""
        return {
            "matches": len(self.matches),
            "scale": self.scale,
            "kept_px": self.kept_px,
            "trusted_fraction": round(float(self.trusted.sum())
                                      / max(int(np.isfinite(self.disagreement).sum()), 1), 4),
            "median_residual_px": round(float(np.median(np.hypot(*self.residual[self.trusted].T)))
                                        if self.trusted.any() else 0.0, 3),
            "seconds": {k: round(v, 4) for k, v in self.timings.items()},
        }


def dis_flow(reference: np.ndarray, moving: np.ndarray, preset: str = "medium") -> np.ndarray:
    """Dense flow ``(H, W, 2)`` float32 with ``reference(p) ~ moving(p + flow(p))``.

    Parameters
    ----------
    reference, moving : (H, W) uint8
    preset : {"ultrafast", "fast", "medium"}
    """
    if preset not in _PRESETS:
        raise ConfigError(f"unknown DIS preset {preset!r}; choose one of {', '.join(_PRESETS)}")
    dis = cv2.DISOpticalFlow_create(_PRESETS[preset])
    return dis.calc(np.ascontiguousarray(reference), np.ascontiguousarray(moving), None)


def kept_wool(before_mask: np.ndarray, after_mask: np.ndarray, map_x: np.ndarray,
              map_y: np.ndarray, margin: int = 0, removed_margin: int = 0) -> np.ndarray:
    """Before pixels whose mapped position lies on the after fleece, at least ``margin``
    px from wool that does not (removed wool, the outside) and at least
    ``removed_margin`` px from removed wool."""
    mx = np.nan_to_num(map_x, nan=-1e6).astype(np.float32)
    my = np.nan_to_num(map_y, nan=-1e6).astype(np.float32)
    on_after = cv2.remap(np.asarray(after_mask, np.uint8) * 255, mx, my, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0) >= 128
    kept = np.asarray(before_mask, bool) & on_after & np.isfinite(map_x) & np.isfinite(map_y)
    if margin > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin + 1, 2 * margin + 1))
        kept = cv2.erode(kept.astype(np.uint8), k, borderValue=0).astype(bool)
    if removed_margin > 0:
        removed = np.asarray(before_mask, bool) & ~on_after
        if removed.any():
            near = cv2.distanceTransform((~removed).astype(np.uint8), cv2.DIST_L2, 5)
            kept &= near > removed_margin
    return kept


def _resize(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    if image.shape[1::-1] == size:
        return image
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)


def _bilinear(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """``image`` (h, w[, c]) float32 at points ``xy`` (N, 2), edge values replicated."""
    pts = np.asarray(xy, np.float32).reshape(-1, 2)
    n = len(pts)
    if n == 0:
        return np.zeros((0, image.shape[2] if image.ndim == 3 else 1), image.dtype)
    # remap's maps must stay under SHRT_MAX rows and columns: lay the points out in rows
    cols = 1024 if n > 1024 else max(n, 1)
    rows = -(-n // cols)
    grid = np.zeros((rows * cols, 2), np.float32)
    grid[:n] = pts
    grid = grid.reshape(rows, cols, 2)
    out = cv2.remap(image, grid[..., 0], grid[..., 1], cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(rows * cols, -1)[:n]


def flow_refinement(
    before: np.ndarray,
    after: np.ndarray,
    before_mask: np.ndarray,
    after_mask: np.ndarray,
    map_x: np.ndarray,
    map_y: np.ndarray,
    *,
    config: RefineConfig | None = None,
    cancel: CancelArg = None,
) -> FlowRefinement:
    """Correspondences from the consistent optical flow between before and warped after.

    Parameters
    ----------
    before, after : (H, W, 3) uint8 RGB or (H, W) grey
    before_mask, after_mask : (H, W) bool
        The fleece masks.
    map_x, map_y : (H, W) float32
        The registration's before -> after map (NaN outside the before fleece).
    config : RefineConfig, optional
        Flow preset, working scale, consistency tolerance, margin, spacing, weight.
    cancel : CancelToken or callable, optional
        Checked between the steps; raises ``Cancelled``.

    Returns
    -------
    FlowRefinement

    Raises
    ------
    ConfigError
        Photos, masks and map of different shapes.
    Cancelled
    """
    cfg = config or RefineConfig()
    h, w = before.shape[:2]
    shapes = {after.shape[:2], np.shape(before_mask), np.shape(after_mask), np.shape(map_x),
              np.shape(map_y)}
    if shapes != {(h, w)}:
        raise ConfigError(f"the refinement needs photos, masks and map of one shape, got "
                          f"{sorted(shapes)}")
    t = {}
    t0 = time.perf_counter()
    check_cancel(cancel)
    map_x = np.asarray(map_x, np.float32)
    map_y = np.asarray(map_y, np.float32)
    grey_b = to_grey(before)
    warped = cv2.remap(to_grey(after), np.nan_to_num(map_x, nan=-1e6),
                       np.nan_to_num(map_y, nan=-1e6), cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    kept = kept_wool(before_mask, after_mask, map_x, map_y, cfg.margin_px,
                     cfg.removed_margin_px)
    s = float(cfg.scale)
    size = (max(8, round(w * s)), max(8, round(h * s)))
    sx, sy = size[0] / w, size[1] / h
    small_b = _resize(grey_b, size)
    small_w = _resize(warped, size)
    small_kept = cv2.resize(kept.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
    t["warp"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    check_cancel(cancel)
    fwd = dis_flow(small_b, small_w, cfg.preset)
    check_cancel(cancel)
    bwd = dis_flow(small_w, small_b, cfg.preset)
    t["flow"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    check_cancel(cancel)
    hs, ws = small_b.shape
    gx, gy = np.meshgrid(np.arange(ws, dtype=np.float32), np.arange(hs, dtype=np.float32))
    tx, ty = gx + fwd[..., 0], gy + fwd[..., 1]
    back = cv2.remap(bwd, tx, ty, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    # in full-resolution pixels: the working grid is 1/scale coarser
    disagree = np.hypot((fwd[..., 0] + back[..., 0]) / sx, (fwd[..., 1] + back[..., 1]) / sy)
    lands = cv2.remap(small_kept.astype(np.uint8), tx, ty, cv2.INTER_NEAREST,
                      borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0
    trusted = small_kept & lands & (disagree <= cfg.consistency_px)
    residual = np.dstack([fwd[..., 0] / sx, fwd[..., 1] / sy]).astype(np.float32)
    disagreement = np.where(small_kept, disagree, np.nan).astype(np.float32)
    t["check"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    matches = _sample(trusted, residual, disagree, map_x, map_y, kept, (sx, sy), cfg)
    t["sample"] = time.perf_counter() - t0
    return FlowRefinement(matches, s, residual, disagreement, trusted, int(kept.sum()), t)


def _sample(trusted: np.ndarray, residual: np.ndarray, disagree: np.ndarray, map_x: np.ndarray,
            map_y: np.ndarray, kept: np.ndarray, factors: tuple[float, float],
            cfg: RefineConfig) -> Matches:
    """One correspondence per ``spacing`` cell centre that is trusted wool."""
    h, w = map_x.shape
    sx, sy = factors
    step = int(cfg.spacing)
    ys, xs = np.mgrid[step // 2 : h : step, step // 2 : w : step]
    xs, ys = xs.ravel(), ys.ravel()
    # the working-scale pixel under each full-resolution cell centre
    ix = np.clip(np.floor((xs + 0.5) * sx).astype(np.int64), 0, trusted.shape[1] - 1)
    iy = np.clip(np.floor((ys + 0.5) * sy).astype(np.int64), 0, trusted.shape[0] - 1)
    use = trusted[iy, ix] & kept[ys, xs]
    xs, ys, ix, iy = xs[use], ys[use], ix[use], iy[use]
    if len(xs) == 0:
        return Matches.empty(ORIGIN)
    before_xy = np.column_stack([xs, ys]).astype(np.float64)
    # flow of the working grid at the centre's own position (pixel-centre convention)
    wxy = np.column_stack([(xs + 0.5) * sx - 0.5, (ys + 0.5) * sy - 0.5])
    res = _bilinear(residual, wxy).astype(np.float64)
    target = before_xy + res
    mxy = np.column_stack([_bilinear(np.nan_to_num(map_x, nan=0.0), target)[:, 0],
                           _bilinear(np.nan_to_num(map_y, nan=0.0), target)[:, 0]])
    tx = np.clip(np.rint(target[:, 0]).astype(np.int64), 0, w - 1)
    ty = np.clip(np.rint(target[:, 1]).astype(np.int64), 0, h - 1)
    ok = kept[ty, tx] & np.isfinite(mxy).all(axis=1)
    score = 1.0 - np.clip(disagree[iy, ix] / cfg.consistency_px, 0.0, 1.0)
    return Matches(before_xy[ok], mxy[ok].astype(np.float64), score[ok].astype(np.float64),
                   origin=ORIGIN, weight=float(cfg.weight))
