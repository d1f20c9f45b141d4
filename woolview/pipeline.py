"""Run the registration stages a configuration names.

``register(pair, config)`` = segment + detect + match + filter (+ densify)
(+ simulate) (+ refine) + :func:`woolview.fitting.fit`. It is the single entry point of the command line,
the batch tools, the evaluation and the desktop app; everything after the
correspondences is the fit any caller of :mod:`woolview.fitting` gets.

Importing this module loads only what the first stages need (segmentation, features
and matching: NumPy and OpenCV); the filter, the fit and the confidence are imported
where they are first used. So a caller can start a registration while another thread
imports those (SciPy: about half a second on 2 cores), as ``woolview register`` does
(:func:`preload`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ._lazy import lazy_getattr
from .core.config import RegistrationConfig, as_config
from .core.errors import TooFewMatchesError
from .core.progress import CancelArg, ProgressCallback, timed
from .core.threads import one_blas_thread
from .core.types import ImagePair, Matches
from .features import detect_pair, match_features
from .segment import fleece_masks

if TYPE_CHECKING:
    from .fitting import RegistrationResult
    from .refine.flow import FlowRefinement

__all__ = ["OPTIONAL_STAGES", "STAGES", "RegistrationResult", "detection_scale",
           "filter_matches", "preload", "register", "run_stages"]

__getattr__ = lazy_getattr(__package__, {"RegistrationResult": ".fitting"})

_FIT_STAGES = ("deform", "map", "skirting")
""":data:`woolview.fitting.FIT_STAGES` after its ``segment`` (a test holds them equal)."""
STAGES = ("segment", "features", "match", "filter", "dense", "physics", "refine",
          *_FIT_STAGES)
"""Progress stages of :func:`register`, in order (``dense`` only when densifying,
``physics`` only when simulating, ``refine`` only when refining)."""
OPTIONAL_STAGES = ("dense", "physics", "refine")


def run_stages(config: RegistrationConfig) -> tuple[str, ...]:
    """The progress stages :func:`register` reports for ``config``, in order."""
    if config.deform.method == "none":
        return ("segment", *_FIT_STAGES)
    return tuple(s for s in STAGES if (s != "dense" or config.densify)
                 and (s != "physics" or config.simulate) and (s != "refine" or config.refine))


def detection_scale(shape: tuple[int, int], detect_size: int) -> float:
    """Resize factor that brings the long side of ``shape`` to ``detect_size`` (never up)."""
    if detect_size <= 0:
        return 1.0
    return min(1.0, detect_size / max(shape))


def filter_matches(putative: Matches, config: RegistrationConfig, *,
                   progress: ProgressCallback | None = None,
                   cancel: CancelArg = None) -> np.ndarray:
    """The inlier mask the configured filter gives for ``putative``."""
    fc = config.filter
    n = len(putative)
    if fc.method == "none":
        return np.ones(n, dtype=bool)
    if n < max(3, fc.min_matches):
        raise TooFewMatchesError(
            f"only {n} putative matches (need at least {fc.min_matches}); "
            "are both photos of the same fleece?"
        )
    from .filtering import arap_filter, ransac_filter, refilter_pruned

    if fc.method == "ransac":
        inliers, _ = ransac_filter(
            putative.before_xy, putative.after_xy, model=fc.ransac_model,
            threshold=fc.ransac_threshold, seed=config.seed,
        )
        return inliers
    result = arap_filter(
        putative.before_xy, putative.after_xy, k=fc.k, tau=fc.tau,
        progress=progress, cancel=cancel,
    )
    return refilter_pruned(putative.before_xy, putative.after_xy, result.inliers, k=fc.k,
                           tau=fc.tau, rounds=fc.pruned_rounds, reach=fc.pruned_reach,
                           cancel=cancel)


def register(
    pair: ImagePair,
    config: RegistrationConfig | str | None = None,
    *,
    progress: ProgressCallback | None = None,
    cancel: CancelArg = None,
) -> RegistrationResult:
    """Register the after photo onto the before photo and find the removed wool.

    Parameters
    ----------
    pair : ImagePair
    config : RegistrationConfig or preset name, optional
        Default: the ``sparse`` preset.
    progress : callable(stage, fraction), optional
        Stages :data:`STAGES`.
    cancel : CancelToken or callable returning bool, optional
        Checked between stages and inside long stages; raises ``Cancelled``.

    Returns
    -------
    RegistrationResult

    Raises
    ------
    EmptyMaskError, TooFewMatchesError, Cancelled, ConfigError

    Notes
    -----
    The registration runs with NumPy's and SciPy's BLAS on one thread
    (:func:`woolview.core.threads.one_blas_thread`), as the command line and the app
    start them: its matrix products are small, and idle BLAS threads would take the
    cores from the dense stage's compiled search and OpenCV's threads.
    """
    config = as_config(config)
    with one_blas_thread():
        return _register(pair, config, progress, cancel)


def _register(pair: ImagePair, config: RegistrationConfig, progress: ProgressCallback | None,
              cancel: CancelArg) -> RegistrationResult:
    timings: dict[str, float] = {}
    with timed(timings, "segment", progress, cancel):
        masks = fleece_masks(pair, config.segment)
    before_mask, after_mask = masks

    if config.deform.method == "none":
        from .fitting import fit

        result = fit(pair, Matches.empty(), config, masks=masks, timings=timings,
                     progress=progress, cancel=cancel)
        return _with_confidence(result, None, cancel)

    with timed(timings, "features", progress, cancel):
        fcfg = config.features
        fb, fa = detect_pair(
            pair.before, pair.after, before_mask, after_mask, method=fcfg.detector,
            scale=detection_scale(pair.shape, fcfg.detect_size), max_features=fcfg.max_features,
        )
    with timed(timings, "match", progress, cancel):
        putative = match_features(fb, fa, ratio=fcfg.ratio, mutual=fcfg.mutual, seed=config.seed,
                                  matcher=fcfg.matcher)
    from .fitting import fit, fit_deformation

    with timed(timings, "filter", progress, cancel):
        inliers = filter_matches(putative, config, progress=progress, cancel=cancel)
    kept = putative.subset(inliers)
    if len(kept) < config.filter.min_matches:
        raise TooFewMatchesError(
            f"only {len(kept)} of {len(putative)} matches survived the "
            f"{config.filter.method} filter (need {config.filter.min_matches})"
        )

    correspondences = kept
    stages: dict[str, dict] = {}
    if config.densify:
        from .dense import densify

        with timed(timings, "dense", progress, cancel):
            predictor = None
            if config.dense.predict == "deformation":
                predictor = fit_deformation(kept, before_mask, config, cancel=cancel)
            grown = densify(pair, before_mask, after_mask, kept, config=config,
                            deformation=predictor, progress=progress, cancel=cancel)
        correspondences = Matches.concatenate([kept, grown.matches])
        stages["dense"] = grown.summary()
    if config.simulate:
        with timed(timings, "physics", progress, cancel):
            added, stages["physics"] = _physics_stage(pair, correspondences, masks, config,
                                                      progress=progress, cancel=cancel)
        correspondences = Matches.concatenate([correspondences, added])
    refinement = None
    if config.refine:
        with timed(timings, "refine", progress, cancel):
            refinement = _refine_stage(pair, correspondences, masks, config, cancel=cancel)
        correspondences = Matches.concatenate([correspondences, refinement.matches])
        stages["refine"] = refinement.summary()

    result = fit(pair, correspondences, config, masks=masks, timings=timings,
                 disagreement=None if refinement is None else refinement.disagreement,
                 progress=progress, cancel=cancel)
    result.features_before, result.features_after = fb, fa
    result.putative, result.inliers = putative, inliers
    result.stages = stages
    return _with_confidence(result, refinement, cancel)


def _with_confidence(result: RegistrationResult, refinement: "FlowRefinement | None",
                     cancel: CancelArg) -> RegistrationResult:
    """Fill in ``result.confidence`` (:mod:`woolview.refine.confidence`) and its summary
    (``stages["confidence"]``); its seconds are the timing ``confidence``."""
    from .refine.confidence import confidence_summary, registration_confidence

    with timed(result.timings, "confidence", None, cancel):
        result.confidence = registration_confidence(result, refinement=refinement)
        result.stages["confidence"] = confidence_summary(
            result.confidence, result.before_mask, result.removed, result.skirting_line)
    return result


def _physics_stage(pair: ImagePair, correspondences: Matches,
                   masks: tuple[np.ndarray, np.ndarray], config: RegistrationConfig, *,
                   progress: ProgressCallback | None, cancel: CancelArg
                   ) -> tuple[Matches, dict]:
    """Physics correspondences (thesis fig. 5.1): the sparse + dense correspondences
    are fitted once to find the removed wool, the pull inferred from that
    registration is simulated with the fitted material, and the stretched wool
    near the tear with no match near it becomes ``physics`` matches. A pair whose
    registration removed no wool has no tear to simulate: the stage adds nothing
    and says so."""
    from .core.errors import EmptyMaskError
    from .fitting import fit
    from .physics.correspond import load_material, physics_correspondences
    from .physics.pull import RegistrationArrays

    pc = config.physics
    params = load_material(pc.material_path)
    interim = fit(pair, correspondences, config, masks=masks, cancel=cancel)
    reg = RegistrationArrays(interim.removed, masks[0], masks[1], correspondences.before_xy,
                             correspondences.after_xy)
    material = str(pc.material_path) if pc.material_path is not None else "(shipped)"
    try:
        out = physics_correspondences(
            pair.before, reg, params=params, particles=pc.particles, device=pc.device,
            pull_speed=pc.pull_speed, pull_model=pc.pull_model, pull_order=pc.pull_order,
            clusters=pc.clusters, band_px=pc.band_px,
            max_damage=pc.max_damage, min_stretch=pc.min_stretch, gap_px=pc.gap_px,
            spacing_px=pc.spacing_px, anchor_k=pc.anchor_k, max_travel=pc.max_travel,
            weight=pc.weight, seed=config.seed, progress=progress, cancel=cancel)
    except EmptyMaskError as exc:
        return Matches.empty("physics"), {"matches": 0, "skipped": str(exc), "material": material}
    return out.matches, {**out.summary(), "material": material}


def _refine_stage(pair: ImagePair, correspondences: Matches,
                  masks: tuple[np.ndarray, np.ndarray], config: RegistrationConfig, *,
                  cancel: CancelArg) -> "FlowRefinement":
    """Refinement correspondences (:mod:`woolview.refine.flow`): the correspondences so
    far are fitted and mapped once, and the consistent optical flow between the before
    photo and the after photo warped by that map adds correspondences on kept wool.
    With ``flow.passes`` > 1 each later pass fits them with the correspondences so far,
    warps again and measures the flow again; only the last pass's correspondences are
    returned. The final fit then takes them with the others (cold, so that fitting the result's
    correspondences again gives the same registration)."""
    from .fitting import fit_deformation
    from .refine import flow_refinement

    before_mask, after_mask = masks
    out = None
    for _ in range(config.flow.passes):
        fitted = correspondences if out is None else Matches.concatenate([correspondences,
                                                                          out.matches])
        interim = fit_deformation(fitted, before_mask, config, cancel=cancel)
        map_x, map_y = interim.dense_map(pair.shape, before_mask)
        out = flow_refinement(pair.before, pair.after, before_mask, after_mask, map_x, map_y,
                              config=config.flow, cancel=cancel)
    return out


def preload(config: RegistrationConfig) -> None:
    """Import what :func:`register` needs after matching for ``config`` (the filter, the
    dense stage's compiled loops, the fit with the skirting line's SciPy and
    scikit-image, the confidence), to be run on a helper thread while the registration
    segments, detects and matches. A failure here is left for the registration itself
    to meet."""
    try:
        if config.deform.method != "none" and config.filter.method == "arap":
            from . import filtering  # noqa: F401  (the first needed, the first loaded)
        if config.densify:
            from .dense._kernels import load_kernels

            load_kernels()
        from . import fitting  # noqa: F401
        from .refine import confidence  # noqa: F401
    except Exception:
        pass
