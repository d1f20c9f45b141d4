"""Peer registration methods: what a user would otherwise run instead of woolview.

Every peer is a plain function ``peer_<name>(before, after, before_mask, after_mask,
**params) -> PeerOutput`` that answers the same question as :func:`woolview.pipeline.register`:
for each before pixel, where is that wool in the after image (the before -> after map of
the design contract, NaN outside the before fleece). They are the baselines of the
evaluation report.

- ``dis``        OpenCV DIS optical flow (dense inverse search).
- ``farneback``  OpenCV Farneback polynomial-expansion flow.
- ``tvl1``       scikit-image TV-L1 flow on a downscaled pair.
- ``lk``         pyramidal Lucas-Kanade on a grid of points, interpolated (the thesis baseline).
- ``gms``        ORB (or SIFT) + nearest neighbour + GMS match filter, then woolview's ARAP.

Dense flows are computed as ``flow(before, after)``: for a before pixel ``p`` the flow
``f(p)`` points at the same wool in the after image, so the map is ``p + f(p)``.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Callable

import cv2
import numpy as np
from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator

from ..core.config import preset
from ..core.errors import ConfigError, ImageMismatchError, TooFewMatchesError
from ..core.progress import CancelArg, check_cancel
from ..core.types import Matches
from ..features import to_grey
from ..fitting import fit_deformation, map_wool


@dataclass
class PeerOutput:
    """The result of a peer method.

    Attributes
    ----------
    map_x, map_y : (H, W) float32
        Before -> after map: x / y in the after image of each before pixel; NaN
        outside the before mask.
    matches : Matches or None
        The correspondences the map was built from (sparse peers), else None.
    info : dict
        Counts and the parameters used.
    """

    map_x: np.ndarray
    map_y: np.ndarray
    matches: Matches | None = None
    info: dict = field(default_factory=dict)


DIS_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}


# ---------------------------------------------------------------------------
# shared helpers


def _prepare(
    before: np.ndarray, after: np.ndarray, before_mask: np.ndarray, after_mask: np.ndarray,
    mask_background: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Grey images and bool masks, checked for matching shapes.

    With ``mask_background`` the background (outside each mask) is set to black. It
    is off by default: on the real pairs it gave no consistent gain, since the
    black-out makes the changed fleece outline the strongest edge in the image.
    """
    if before.shape[:2] != after.shape[:2]:
        raise ImageMismatchError(
            f"before {before.shape[:2]} and after {after.shape[:2]} differ in size"
        )
    bm = np.asarray(before_mask, dtype=bool)
    am = np.asarray(after_mask, dtype=bool)
    if bm.shape != before.shape[:2] or am.shape != after.shape[:2]:
        raise ImageMismatchError("the masks must have the shape of their images")
    gb = np.ascontiguousarray(to_grey(before))
    ga = np.ascontiguousarray(to_grey(after))
    if mask_background:
        gb = np.where(bm, gb, 0).astype(np.uint8)
        ga = np.where(am, ga, 0).astype(np.uint8)
    return gb, ga, bm, am


def _resize_for(grey: np.ndarray, scale: float) -> tuple[np.ndarray, float, float]:
    """``grey`` resized by ``scale`` and the exact x / y factors the rounding gave."""
    if not 0.05 <= scale <= 1.0:
        raise ConfigError(f"peer scale must be in [0.05, 1], got {scale}")
    h, w = grey.shape
    if scale == 1.0:
        return grey, 1.0, 1.0
    ws, hs = max(8, round(w * scale)), max(8, round(h * scale))
    small = cv2.resize(grey, (ws, hs), interpolation=cv2.INTER_AREA)
    return small, ws / w, hs / h


def _flow_to_map(
    flow: np.ndarray, shape: tuple[int, int], fx: float, fy: float, mask: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Before -> after map from a before-frame flow ``(h, w, 2)`` (x, y) at scale ``fx, fy``.

    cv2.resize samples the small grid at ``(x + 0.5) * f - 0.5``, the same
    pixel-centre convention the images were shrunk with, so the full-resolution
    displacement is the interpolated small one divided by the scale.
    """
    h, w = shape
    flow = np.asarray(flow, dtype=np.float32)
    if flow.shape[:2] != (h, w):
        flow = cv2.resize(flow, (w, h), interpolation=cv2.INTER_LINEAR)
        flow[..., 0] /= fx
        flow[..., 1] /= fy
    map_x = flow[..., 0] + np.arange(w, dtype=np.float32)[None, :]
    map_y = flow[..., 1] + np.arange(h, dtype=np.float32)[:, None]
    map_x[~mask] = np.nan
    map_y[~mask] = np.nan
    return map_x, map_y


def _scattered_to_map(
    before_xy: np.ndarray, after_xy: np.ndarray, shape: tuple[int, int], mask: np.ndarray,
    step: int = 4,
) -> tuple[np.ndarray, np.ndarray]:
    """Dense map interpolating point displacements: linear in their Delaunay hull,
    nearest point outside, evaluated every ``step`` px and bilinearly upsampled."""
    h, w = shape
    d = after_xy - before_xy
    gx = np.arange(0, w + step, step, dtype=np.float64)
    gy = np.arange(0, h + step, step, dtype=np.float64)
    xx, yy = np.meshgrid(gx, gy)
    nodes = np.column_stack([xx.ravel(), yy.ravel()])
    lin = LinearNDInterpolator(before_xy, d)(nodes)
    hole = ~np.isfinite(lin).all(axis=1)
    if hole.any():
        lin[hole] = NearestNDInterpolator(before_xy, d)(nodes[hole])
    coarse = lin.reshape(len(gy), len(gx), 2).astype(np.float32)
    sx, sy = np.meshgrid(np.arange(w, dtype=np.float32) / step,
                         np.arange(h, dtype=np.float32) / step)
    flow = np.dstack([
        cv2.remap(coarse[..., k], sx, sy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        for k in range(2)
    ])
    return _flow_to_map(flow, shape, 1.0, 1.0, mask)


# ---------------------------------------------------------------------------
# dense optical flow peers


def peer_dis(
    before: np.ndarray,
    after: np.ndarray,
    before_mask: np.ndarray,
    after_mask: np.ndarray,
    *,
    preset: str = "medium",
    scale: float = 1.0,
    mask_background: bool = False,
) -> PeerOutput:
    """OpenCV DIS (dense inverse search) optical flow on the grey images.

    Parameters
    ----------
    before, after : (H, W, 3) uint8
        RGB photographs.
    before_mask, after_mask : (H, W) bool
        Fleece masks.
    preset : {"ultrafast", "fast", "medium"}
        The OpenCV DIS preset.
    scale : float
        Compute the flow on the pair resized by this factor (1: full resolution).
    mask_background : bool
        Black out the background of both images first.

    Returns
    -------
    PeerOutput
    """
    key = str(preset).lower()
    if key not in DIS_PRESETS:
        raise ConfigError(f"unknown DIS preset {preset!r}; choose one of {', '.join(DIS_PRESETS)}")
    gb, ga, bm, _ = _prepare(before, after, before_mask, after_mask, mask_background)
    sb, fx, fy = _resize_for(gb, scale)
    sa, _, _ = _resize_for(ga, scale)
    flow = cv2.DISOpticalFlow_create(DIS_PRESETS[key]).calc(sb, sa, None)
    map_x, map_y = _flow_to_map(flow, gb.shape, fx, fy, bm)
    info = {"preset": key, "scale": scale, "flow_shape": list(sb.shape),
            "mask_background": mask_background}
    return PeerOutput(map_x, map_y, None, info)


def peer_farneback(
    before: np.ndarray,
    after: np.ndarray,
    before_mask: np.ndarray,
    after_mask: np.ndarray,
    *,
    scale: float = 1.0,
    pyr_scale: float = 0.5,
    levels: int = 3,
    winsize: int = 61,
    iterations: int = 5,
    poly_n: int = 7,
    poly_sigma: float = 1.5,
    gaussian: bool = True,
    mask_background: bool = False,
) -> PeerOutput:
    """OpenCV Farneback dense optical flow on the grey images.

    Defaults suit 50-100 px motion at full resolution: three pyramid levels halve
    the image down to 1/8, where such motion is 6-12 px, well inside the 61 px
    averaging window, which also keeps the estimate stable on fine wool texture.
    Deeper pyramids did worse on the real pairs (marker error near the skirting line
    roughly doubled at five levels): at coarse levels the changed fleece outline
    dominates the image and drags the flow with it.

    Parameters
    ----------
    before, after, before_mask, after_mask
        See :func:`peer_dis`.
    scale : float
        Compute the flow on the pair resized by this factor.
    pyr_scale, levels, winsize, iterations, poly_n, poly_sigma
        ``cv2.calcOpticalFlowFarneback`` parameters.
    gaussian : bool
        Gaussian rather than box averaging window.
    mask_background : bool
        Black out the background of both images first.

    Returns
    -------
    PeerOutput
    """
    gb, ga, bm, _ = _prepare(before, after, before_mask, after_mask, mask_background)
    sb, fx, fy = _resize_for(gb, scale)
    sa, _, _ = _resize_for(ga, scale)
    flags = cv2.OPTFLOW_FARNEBACK_GAUSSIAN if gaussian else 0
    flow = cv2.calcOpticalFlowFarneback(
        sb, sa, None, pyr_scale, int(levels), int(winsize), int(iterations), int(poly_n),
        poly_sigma, flags,
    )
    map_x, map_y = _flow_to_map(flow, gb.shape, fx, fy, bm)
    info = {"scale": scale, "pyr_scale": pyr_scale, "levels": levels, "winsize": winsize,
            "iterations": iterations, "poly_n": poly_n, "poly_sigma": poly_sigma,
            "flow_shape": list(sb.shape), "mask_background": mask_background}
    return PeerOutput(map_x, map_y, None, info)


def peer_tvl1(
    before: np.ndarray,
    after: np.ndarray,
    before_mask: np.ndarray,
    after_mask: np.ndarray,
    *,
    scale: float | None = None,
    long_side: int = 616,
    attachment: float = 15.0,
    tightness: float = 0.3,
    num_warp: int = 5,
    num_iter: int = 10,
    tol: float = 1e-4,
    prefilter: bool = False,
    mask_background: bool = False,
) -> PeerOutput:
    """scikit-image TV-L1 optical flow, computed on a downscaled pair and upsampled.

    ``optical_flow_tvl1(reference, moving)`` returns the ``(row, col)`` flow that
    warps ``moving`` onto ``reference``: ``reference(p) ~ moving(p + flow(p))``. With
    the before image as reference that is exactly the before -> after displacement.

    Parameters
    ----------
    before, after, before_mask, after_mask
        See :func:`peer_dis`.
    scale : float, optional
        Resize factor for the flow computation; by default the one bringing the
        long side to ``long_side`` px (TV-L1 in pure numpy is slow at full size).
    long_side : int
        Target long side when ``scale`` is not given.
    attachment, tightness, num_warp, num_iter, tol, prefilter
        ``skimage.registration.optical_flow_tvl1`` parameters.
    mask_background : bool
        Black out the background of both images first.

    Returns
    -------
    PeerOutput
    """
    from skimage.registration import optical_flow_tvl1

    gb, ga, bm, _ = _prepare(before, after, before_mask, after_mask, mask_background)
    if scale is None:
        scale = min(1.0, long_side / max(gb.shape))
    sb, fx, fy = _resize_for(gb, scale)
    sa, _, _ = _resize_for(ga, scale)
    v, u = optical_flow_tvl1(
        sb.astype(np.float32) / 255.0, sa.astype(np.float32) / 255.0, attachment=attachment,
        tightness=tightness, num_warp=int(num_warp), num_iter=int(num_iter), tol=tol,
        prefilter=prefilter, dtype=np.float32,
    )
    map_x, map_y = _flow_to_map(np.dstack([u, v]), gb.shape, fx, fy, bm)
    info = {"scale": float(scale), "flow_shape": list(sb.shape), "attachment": attachment,
            "tightness": tightness, "num_warp": num_warp, "num_iter": num_iter,
            "mask_background": mask_background}
    return PeerOutput(map_x, map_y, None, info)


# ---------------------------------------------------------------------------
# sparse peers


def grid_points(mask: np.ndarray, step: int) -> np.ndarray:
    """``(N, 2)`` float32 points ``(x, y)`` of a regular grid with spacing ``step``
    (offset by half a step) that fall inside ``mask``."""
    h, w = mask.shape
    step = int(step)
    if step < 1:
        raise ConfigError(f"grid step must be a positive number of pixels, got {step}")
    ys, xs = np.mgrid[step // 2 : h : step, step // 2 : w : step]
    inside = mask[ys, xs]
    return np.column_stack([xs[inside], ys[inside]]).astype(np.float32)


def _consistent(xy: np.ndarray, d: np.ndarray, k: int, threshold: float) -> np.ndarray:
    """True where displacement ``d`` is within ``threshold`` of its ``k`` neighbours' median."""
    from scipy.spatial import cKDTree

    _, nb = cKDTree(xy).query(xy, k=k + 1)
    med = np.median(d[nb[:, 1:]], axis=1)
    return np.linalg.norm(d - med, axis=1) <= threshold


def peer_lk(
    before: np.ndarray,
    after: np.ndarray,
    before_mask: np.ndarray,
    after_mask: np.ndarray,
    *,
    step: int = 16,
    win_size: int = 21,
    max_level: int = 3,
    fb_threshold: float = 1.0,
    consistency: float = 10.0,
    neighbours: int = 8,
    min_points: int = 3,
    map_step: int = 4,
    mask_background: bool = False,
) -> PeerOutput:
    """Pyramidal Lucas-Kanade tracks of a point grid, interpolated to a dense map.

    Points on a ``step`` px grid inside the before fleece are tracked before -> after
    and back; tracks that fail or do not return within ``fb_threshold`` px of their
    start are dropped. The kept displacements are interpolated linearly over their
    Delaunay triangulation (nearest track outside its hull).

    Parameters
    ----------
    before, after, before_mask, after_mask
        See :func:`peer_dis`.
    step : int
        Grid spacing in pixels.
    win_size : int
        Lucas-Kanade window side in pixels.
    max_level : int
        Pyramid levels above the full image; 3 (down to 1/8) lets a 21 px window
        follow 80 px and more of motion, and deeper pyramids did worse on the real
        pairs (the changed fleece outline misleads the coarse levels).
    fb_threshold : float
        Forward-backward error above which a track is dropped, px.
    consistency : float
        A kept track whose displacement differs by more than this many px from the
        median of its ``neighbours`` nearest kept tracks is dropped too (0: off).
        Forward-backward consistent but wrong tracks do occur where the fleece
        outline changed, and one of them would otherwise spread over a whole
        triangle fan of the interpolation.
    neighbours : int
        Neighbourhood size of the consistency check.
    min_points : int
        Fewer kept tracks raise TooFewMatchesError.
    map_step : int
        Spacing of the interpolation grid before bilinear upsampling.
    mask_background : bool
        Black out the background of both images first.

    Returns
    -------
    PeerOutput
        ``matches`` holds the kept tracks (origin "sparse", score = forward-backward error).
    """
    gb, ga, bm, _ = _prepare(before, after, before_mask, after_mask, mask_background)
    pts = grid_points(bm, step)
    lk = dict(winSize=(int(win_size), int(win_size)), maxLevel=int(max_level),
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    n_grid = len(pts)
    if n_grid:
        fwd, st1, _ = cv2.calcOpticalFlowPyrLK(gb, ga, pts.reshape(-1, 1, 2), None, **lk)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(ga, gb, fwd, None, **lk)
        fwd = fwd.reshape(-1, 2).astype(np.float64)
        fb_err = np.linalg.norm(back.reshape(-1, 2) - pts, axis=1)
        ok = (st1.ravel() == 1) & (st2.ravel() == 1) & np.isfinite(fb_err)
        ok &= fb_err < fb_threshold
    else:
        fwd, fb_err, ok = np.empty((0, 2)), np.empty(0), np.zeros(0, bool)
    n_fb = int(ok.sum())
    if consistency > 0 and n_fb > neighbours:
        idx = np.nonzero(ok)[0]
        ok[idx[~_consistent(pts[idx], fwd[idx] - pts[idx], neighbours, consistency)]] = False
    if ok.sum() < max(3, min_points):
        raise TooFewMatchesError(
            f"Lucas-Kanade kept only {int(ok.sum())} of {n_grid} grid tracks"
        )
    matches = Matches(pts[ok], fwd[ok], fb_err[ok], "sparse")
    map_x, map_y = _scattered_to_map(matches.before_xy, matches.after_xy, gb.shape, bm,
                                     step=map_step)
    info = {"grid_points": n_grid, "fb_kept": n_fb, "tracked": int(ok.sum()), "step": step,
            "win_size": win_size, "max_level": max_level, "fb_threshold": fb_threshold,
            "consistency": consistency, "mask_background": mask_background}
    return PeerOutput(map_x, map_y, matches, info)


def _gms_detector(detector: str, n_features: int,
                  fast_threshold: int) -> tuple[cv2.Feature2D, int]:
    """The detector/descriptor and the descriptor norm GMS matching uses."""
    detector = detector.lower()
    if detector == "orb":
        orb = cv2.ORB_create(nfeatures=int(n_features), fastThreshold=int(fast_threshold))
        return orb, cv2.NORM_HAMMING
    if detector == "sift":
        return cv2.SIFT_create(nfeatures=int(n_features)), cv2.NORM_L2
    raise ConfigError(f"unknown GMS detector {detector!r}; choose 'orb' or 'sift'")


def peer_gms(
    before: np.ndarray,
    after: np.ndarray,
    before_mask: np.ndarray,
    after_mask: np.ndarray,
    *,
    detector: str = "orb",
    n_features: int = 10000,
    fast_threshold: int = 0,
    scale: float = 1.0,
    with_rotation: bool = False,
    with_scale: bool = False,
    threshold_factor: float = 6.0,
    spacing: int = 16,
    handle_weight: float = 10.0,
    min_matches: int = 3,
    cancel: CancelArg = None,
) -> PeerOutput:
    """Grid-based motion statistics (GMS) match filter, then woolview's ARAP deformation.

    Features are detected inside the masks on the grey images, matched by brute-force
    nearest neighbour (Hamming for ORB, L2 for SIFT), filtered by
    ``cv2.xfeatures2d.matchGMS`` and fitted by woolview's ARAP deformation
    (:func:`woolview.fitting.fit_deformation`), as woolview's own pipeline does
    with its filtered matches.

    Parameters
    ----------
    before, after, before_mask, after_mask
        See :func:`peer_dis`.
    detector : {"orb", "sift"}
    n_features : int
        Features per image (GMS relies on many).
    fast_threshold : int
        ORB FAST threshold; 0 lets low-contrast wool yield the full ``n_features``.
    scale : float
        Detect on the pair resized by this factor; positions are returned in
        full-resolution pixels.
    with_rotation, with_scale : bool
        GMS rotation / scale invariance.
    threshold_factor : float
        GMS threshold factor.
    spacing, handle_weight
        ARAP mesh spacing and handle weight (see :func:`woolview.deform.fit_arap`).
    min_matches : int
        Fewer GMS matches raise TooFewMatchesError.

    Returns
    -------
    PeerOutput
        ``matches`` holds the GMS matches (origin "sparse", score = descriptor distance).
    """
    gb, ga, bm, am = _prepare(before, after, before_mask, after_mask, False)
    sb, fx, fy = _resize_for(gb, scale)
    sa, _, _ = _resize_for(ga, scale)
    mb = cv2.resize(bm.astype(np.uint8) * 255, sb.shape[::-1], interpolation=cv2.INTER_NEAREST)
    ma = cv2.resize(am.astype(np.uint8) * 255, sa.shape[::-1], interpolation=cv2.INTER_NEAREST)
    feat, norm = _gms_detector(detector, n_features, fast_threshold)
    kb, db = feat.detectAndCompute(sb, mb)
    ka, da = feat.detectAndCompute(sa, ma)
    n_b, n_a = len(kb), len(ka)
    if db is None or da is None or n_b < min_matches or n_a < min_matches:
        raise TooFewMatchesError(f"GMS: only {n_b} / {n_a} features detected")
    nn = cv2.BFMatcher(norm, crossCheck=False).match(db, da)
    size_b = (sb.shape[1], sb.shape[0])
    size_a = (sa.shape[1], sa.shape[0])
    good = cv2.xfeatures2d.matchGMS(
        size_b, size_a, kb, ka, nn, withRotation=with_rotation, withScale=with_scale,
        thresholdFactor=threshold_factor,
    )
    if len(good) < max(3, min_matches):
        raise TooFewMatchesError(f"GMS kept only {len(good)} of {len(nn)} matches")
    qi = np.fromiter((m.queryIdx for m in good), np.int64, len(good))
    ti = np.fromiter((m.trainIdx for m in good), np.int64, len(good))
    dist = np.fromiter((m.distance for m in good), np.float64, len(good))
    pb = cv2.KeyPoint_convert(kb)[qi].astype(np.float64)
    pa = cv2.KeyPoint_convert(ka)[ti].astype(np.float64)
    f = np.array([fx, fy])
    # OpenCV keypoint centres sit on pixel centres: x_full = (x_small + 0.5) / s - 0.5
    matches = Matches((pb + 0.5) / f - 0.5, (pa + 0.5) / f - 0.5, dist, "sparse")
    config = preset("sparse", deform__mesh_spacing=spacing, deform__handle_weight=handle_weight)
    deformation = fit_deformation(matches, bm, config, cancel=cancel)
    wool = map_wool(deformation, bm, am, config.skirting, cancel=cancel)
    map_x, map_y = wool.map_x, wool.map_y
    info = {"detector": detector.lower(), "features_before": n_b, "features_after": n_a,
            "nn_matches": len(nn), "gms_matches": len(good), "scale": scale,
            "with_rotation": with_rotation, "with_scale": with_scale,
            "threshold_factor": threshold_factor, "arap_iterations": deformation.iterations}
    return PeerOutput(map_x, map_y, matches, info)


# ---------------------------------------------------------------------------
# registry


def peer_identity(
    before: np.ndarray,
    after: np.ndarray,
    before_mask: np.ndarray,
    after_mask: np.ndarray,
) -> PeerOutput:
    """The no-registration baseline: every before pixel maps to itself."""
    _, _, bm, _ = _prepare(before, after, before_mask, after_mask, False)
    h, w = bm.shape
    return PeerOutput(*_flow_to_map(np.zeros((h, w, 2), np.float32), (h, w), 1.0, 1.0, bm))


PEERS: dict[str, Callable[..., PeerOutput]] = {
    "identity": peer_identity,
    "dis": peer_dis,
    "farneback": peer_farneback,
    "tvl1": peer_tvl1,
    "lk": peer_lk,
    "gms": peer_gms,
}
"""Peer methods by name."""


def run_peer(
    name: str,
    before: np.ndarray,
    after: np.ndarray,
    before_mask: np.ndarray,
    after_mask: np.ndarray,
    *,
    cancel: CancelArg = None,
    **params,
) -> PeerOutput:
    """Run the peer method ``name`` (a key of :data:`PEERS`) with ``params``.

    ``cancel`` is checked before and after the method (each peer is one library
    call, except GMS, whose deformation fit checks it as it iterates).

    Raises
    ------
    ConfigError
        ``name`` is not a known peer, or a parameter is not one it takes.
    Cancelled
    """
    fn = PEERS.get(str(name).lower())
    if fn is None:
        raise ConfigError(f"unknown peer method {name!r}; choose one of {', '.join(PEERS)}")
    try:
        inspect.signature(fn).bind(before, after, before_mask, after_mask, **params)
    except TypeError as exc:
        raise ConfigError(f"peer {name!r}: {exc}") from exc
    check_cancel(cancel)
    if "cancel" in inspect.signature(fn).parameters:
        params["cancel"] = cancel
    out = fn(before, after, before_mask, after_mask, **params)
    check_cancel(cancel)
    return out
