"""The registration core: correspondences of any origin -> the whole result.

:func:`fit` is the one place where correspondences (sparse, dense, physics,
manual; each with its weight) become a deformation, the before -> after map,
the removed wool and the skirting line. :func:`woolview.pipeline.register` is
matching + filtering + densifying + :func:`fit`; the desktop app's re-fit of a
saved project and its live re-solve after an edit, the dense stage's re-fits
and the evaluation's correspondence-based peers call the same functions, so a
set of correspondences gives the same registration whoever asks.

The three steps are public so that callers can stop early or resume:

* :func:`fleece_masks` segments both photos;
* :func:`fit_deformation` fits the configured model (warm-started from an
  earlier deformation where the model can be: ARAP on the same mesh);
* :func:`map_wool` turns a deformation into the dense map, the removed mask
  and the skirting line, at full resolution or every ``scale``-th pixel.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from .core.config import RegistrationConfig, SkirtingConfig, as_config
from .core.errors import ConfigError, TooFewMatchesError
from .core.progress import CancelArg, ProgressCallback, timed
from .core.types import Features, ImagePair, Matches
from .deform import (
    ARAPDeformation,
    Deformation,
    GapStretch,
    IdentityDeformation,
    SplineBlend,
    blend_spline,
    fit_affine,
    fit_arap,
    layer_of,
    model_of,
    stretch_at_tear,
    stretch_gaps,
)
from .segment import fleece_masks
from .skirting import line_length, removed_mask, skirting_line, warp_to_before

__all__ = [
    "FIT_STAGES",
    "MappedWool",
    "RegistrationResult",
    "added_correspondences",
    "classifier_note",
    "correspondence_weights",
    "fit",
    "fit_and_map",
    "fit_deformation",
    "fleece_masks",
    "map_wool",
    "support_weights",
]

FIT_STAGES = ("segment", "deform", "map", "skirting")
"""Progress stages of :func:`fit`, in order."""

_ZONE_SCALE = 4
"""The stretch zone of :func:`fit_and_map` is found on every 4th before pixel."""


@dataclass
class RegistrationResult:
    """Everything a registration produced, in the before frame where it applies.

    Attributes
    ----------
    name : str
    config : RegistrationConfig
    before_mask, after_mask : (H, W) bool
    correspondences : Matches
        Every correspondence the deformation was fitted to, with its origin
        and weight (kept sparse matches first, then dense, physics, manual).
    deformation : Deformation
        The fitted model, or with ``deform.unsure_spline`` a
        :class:`~woolview.deform.SplineBlend` over it (:func:`~woolview.deform.model_of`
        gives the model).
    map_x, map_y : (H, W) float32
        Where each before pixel is in the after photo; NaN outside the before fleece.
    removed : (H, W) bool
    skirting_line : list of (K, 2) float arrays
    timings : dict
        Seconds per stage.
    features_before, features_after : Features or None
        The sparse stage's keypoints (None for a fit of given correspondences).
    putative : Matches
        The sparse stage's ratio-test matches (empty for a fit of given correspondences).
    inliers : (len(putative),) bool
        The filter's verdict on ``putative``.
    stages : dict
        Reports of optional stages (``"dense"``: :meth:`DenseResult.summary`).
    confidence : (H, W) float32 or None
        How sure the registration is per before pixel, in [0, 1], NaN outside the
        before fleece (:func:`woolview.refine.registration_confidence`).
        :func:`woolview.pipeline.register` fills it in; :func:`fit` leaves it None
        (the app's live re-solve does not pay for it).
    disagreement : float array or None
        The photometric refinement's forward-backward flow disagreement the fit was
        given (:func:`fit`), kept so that re-solves of the same registration (the
        app's) place the spline blend as the run did.
    """

    name: str
    config: RegistrationConfig
    before_mask: np.ndarray
    after_mask: np.ndarray
    correspondences: Matches
    deformation: Deformation
    map_x: np.ndarray
    map_y: np.ndarray
    removed: np.ndarray
    skirting_line: list[np.ndarray]
    timings: dict[str, float] = field(default_factory=dict)
    features_before: Features | None = None
    features_after: Features | None = None
    putative: Matches = field(default_factory=Matches.empty)
    inliers: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    stages: dict[str, dict] = field(default_factory=dict)
    confidence: np.ndarray | None = None
    disagreement: np.ndarray | None = None

    @property
    def matches(self) -> Matches:
        """The correspondences the deformation was fitted to (``correspondences``)."""
        return self.correspondences

    @property
    def dense_matches(self) -> Matches:
        """The correspondences the dense stage added."""
        return self.correspondences.of_origin("dense")

    def warped_after(self, after: np.ndarray) -> np.ndarray:
        """The after photo drawn in the before frame."""
        return warp_to_before(after, self.map_x, self.map_y)

    def summary(self) -> dict:
        """Counts and timings for ``report.json``."""
        fleece = int(self.before_mask.sum())
        by_origin = self.correspondences.counts()
        return {
            "pair": self.name,
            "preset": self.config.preset,
            "deformation": self.deformation.name,
            "counts": {
                "features_before": len(self.features_before) if self.features_before else 0,
                "features_after": len(self.features_after) if self.features_after else 0,
                "putative_matches": len(self.putative),
                "kept_matches": int(np.count_nonzero(self.inliers)),
                "dense_matches": by_origin["dense"],
                "correspondences": len(self.correspondences),
                "correspondences_by_origin": by_origin,
                "before_fleece_px": fleece,
                "after_fleece_px": int(self.after_mask.sum()),
                "removed_px": int(self.removed.sum()),
                "removed_fraction": float(self.removed.sum() / max(fleece, 1)),
                "skirting_line_segments": len(self.skirting_line),
                "skirting_line_length_px": line_length(self.skirting_line),
            },
            "stages": self.stages,
            **{key: layer.notes for key, layer in (
                ("spline_blend", layer_of(self.deformation, SplineBlend)),
                ("gap_stretch", layer_of(self.deformation, GapStretch))) if layer is not None},
            "seconds": {k: round(v, 4) for k, v in self.timings.items()},
            "total_seconds": round(sum(self.timings.values()), 4),
            "config": self.config.model_dump(mode="json"),
        }


def classifier_note(stages: Mapping[str, dict]) -> str:
    """`` (classifier NAME)`` where the dense stage's candidates were judged by a
    classifier other than the shipped one (``stages["dense"]["classifier"]``), else
    ``""``: the command line and the desktop app end a run's line with it."""
    model = ((stages.get("dense") or {}).get("classifier") or {}).get("model")
    return f" (classifier {model})" if model not in (None, "shipped") else ""


def added_correspondences(by_origin: Mapping[str, int], stages: Mapping[str, dict]) -> list[str]:
    """What a registration added to its kept sparse matches, as ``"N what"`` phrases.

    The rows of origin ``dense`` are told apart by the stages' reports into those
    the dense stage grew (``stages["dense"]["accepted"]``) and those the
    refinement's flow added (``stages["refine"]["matches"]``); without either
    report they are counted as one (``"N dense"``). The simulation's and the
    hand-placed correspondences follow. A stage that ran is said even when it
    added none (``"0 from the simulation"``: the time it took gave nothing);
    other origins only where they have rows.

    Parameters
    ----------
    by_origin : mapping
        Correspondences per origin (:meth:`Matches.counts`).
    stages : mapping
        The optional stages' reports (:attr:`RegistrationResult.stages`).

    Returns
    -------
    list of str
        E.g. ``["3227 grown", "5778 from the flow"]``; the command line and the
        desktop app both say a run's counts with these words.
    """
    grown = (stages.get("dense") or {}).get("accepted")
    flow = (stages.get("refine") or {}).get("matches")
    ran = {"grown": grown is not None, "from the flow": flow is not None,
           "from the simulation": "physics" in stages}
    if grown is None and flow is None:
        parts = [(by_origin.get("dense", 0), "dense")]
    else:
        parts = [(grown or 0, "grown"), (flow or 0, "from the flow")]
    parts += [(by_origin.get("physics", 0), "from the simulation"),
              (by_origin.get("manual", 0), "placed by hand")]
    return [f"{n} {what}" for n, what in parts if n or ran.get(what, False)]


@dataclass
class MappedWool:
    """A deformation turned into the map contract, at full or preview resolution.

    Attributes
    ----------
    scale : int
        Pixel ``(i, j)`` of the arrays is before pixel ``(scale*i, scale*j)``.
    map_x, map_y : (ceil(H/scale), ceil(W/scale)) float32
        Full-resolution after-image coordinates; NaN outside the before fleece.
    removed : same shape, bool
    skirting_line : list of (K, 2) arrays
        In full-resolution before-image pixels whatever the scale.
    """

    scale: int
    map_x: np.ndarray
    map_y: np.ndarray
    removed: np.ndarray
    skirting_line: list[np.ndarray]


def correspondence_weights(correspondences: Matches, config: RegistrationConfig) -> np.ndarray:
    """Each row's weight times the configured weight of its origin."""
    if not len(correspondences):
        return np.zeros(0)
    per_origin = np.empty(len(correspondences), np.float64)
    for origin, w in config.deform.origin_weights.items():  # every row's origin is one of them
        per_origin[correspondences.origin == origin] = w
    return correspondences.weight * per_origin


def support_weights(correspondences: Matches, config: RegistrationConfig) -> np.ndarray:
    """:func:`correspondence_weights`, 0 for the rows whose origin is not one of
    ``deform.support_origins``: the rows that hold the wool where they lie, for the
    spline where the fit is unsure, the gaps' stretch and the confidence. A simulated
    correspondence is fitted like any other but is not evidence of where the wool went,
    so the wool beside it is still stretched and counted as unsure."""
    w = correspondence_weights(correspondences, config)
    if not len(w):
        return w
    return w * np.isin(correspondences.origin, config.deform.support_origins)


def fit_deformation(
    correspondences: Matches,
    before_mask: np.ndarray,
    config: RegistrationConfig,
    *,
    warm_start: Deformation | None = None,
    iterations: int | None = None,
    tol: float | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelArg = None,
) -> Deformation:
    """Fit the configured deformation model to weighted correspondences.

    Parameters
    ----------
    correspondences : Matches
        Rows whose weight (see :func:`correspondence_weights`) is 0 are left out.
    before_mask : (H, W) bool
        The before fleece (the ARAP mesh and the Embedded Deformation nodes cover it).
    config : RegistrationConfig
        ``deform`` names the model and its settings; ``seed`` seeds TPS thinning.
    warm_start : Deformation, optional
        A deformation of the same session: an ARAP one with the configured mesh
        spacing and handle settings is re-fitted on its mesh starting from its
        solution (:meth:`ARAPDeformation.refit`); other models are fitted anew.
    iterations, tol : optional
        Override ``deform.iterations`` / ``deform.tol`` (a quick preview solve).

    Raises
    ------
    TooFewMatchesError
        Fewer usable correspondences than the model needs.
    Cancelled
    """
    dc = config.deform
    if dc.method == "none":
        return IdentityDeformation()
    p, q, w = _usable(correspondences, config)
    iterations = dc.iterations if iterations is None else iterations
    tol = dc.tol if tol is None else tol
    if dc.method in ("rigid", "similarity", "affine"):
        return fit_affine(p, q, kind=dc.method, weights=w)
    if dc.method == "tps":
        from .deform.tps import fit_tps  # scipy.interpolate: imported when used

        return fit_tps(p, q, smoothing=dc.tps_smoothing, weights=w, seed=config.seed)
    if dc.method == "ed":
        from .deform.embedded import fit_embedded_deformation

        return fit_embedded_deformation(
            p, q, mask=before_mask, node_spacing=dc.ed_node_spacing, w_rot=dc.ed_w_rot,
            w_reg=dc.ed_w_reg, weights=w, iterations=iterations, progress=progress,
            cancel=cancel,
        )
    if len(p) < 3:
        raise TooFewMatchesError(f"ARAP deformation needs at least 3 matches, got {len(p)}")
    warm_start = None if warm_start is None else model_of(warm_start)
    if _warm_startable(warm_start, config):
        return warm_start.refit(p, q, confidence=w, iterations=iterations, tol=tol,  # type: ignore[union-attr]
                                progress=progress, cancel=cancel)
    return fit_arap(
        p, q, before_mask, spacing=dc.mesh_spacing, handle_weight=dc.handle_weight,
        confidence=w, allow_scale=dc.allow_scale, iterations=iterations, tol=tol,
        progress=progress, cancel=cancel,
    )


def _usable(correspondences: Matches, config: RegistrationConfig, *, support: bool = False
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Before and after points and weights of the rows a deformation is fitted to (with
    ``support``, of those that also hold the wool: :func:`support_weights`)."""
    w = (support_weights if support else correspondence_weights)(correspondences, config)
    use = w > 0
    return correspondences.before_xy[use], correspondences.after_xy[use], w[use]


def fit_and_map(
    correspondences: Matches,
    before_mask: np.ndarray,
    after_mask: np.ndarray,
    config: RegistrationConfig,
    *,
    warm_start: Deformation | None = None,
    iterations: int | None = None,
    tol: float | None = None,
    scale: int = 1,
    stretch: bool = True,
    disagreement: np.ndarray | None = None,
    timings: dict[str, float] | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelArg = None,
) -> tuple[Deformation, MappedWool]:
    """:func:`fit_deformation`, then :func:`map_wool`. With ``deform.tear_stretch_px``
    an ARAP fit is first mapped coarsely and fitted again with the cells near its
    removed wool free to stretch (:func:`woolview.deform.stretch_at_tear`). With
    ``deform.unsure_spline`` the map then follows a local spline through the
    correspondences where the fit is unsure (:func:`woolview.deform.blend_spline`), and
    with ``deform.tear_gap_stretch`` it stretches on into the gaps beside the tear that no
    correspondence holds (:func:`woolview.deform.stretch_gaps`). The spline and the
    stretch take only the correspondences that hold the wool (:func:`support_weights`).

    Parameters are those of :func:`fit_deformation` and :func:`map_wool`;
    ``stretch=False`` leaves the second fit, the spline and the gaps' stretch out (a
    quick preview), and ``disagreement`` (the photometric refinement's, optional) joins
    the confidence that places the spline.
    """
    t = {} if timings is None else timings
    with timed(t, "deform", progress, cancel):
        deformation = fit_deformation(correspondences, before_mask, config,
                                      warm_start=warm_start, iterations=iterations, tol=tol,
                                      progress=progress, cancel=cancel)
        dc = config.deform
        if stretch:  # the rows the second fit, the spline and the stretch take
            q = _usable(correspondences, config)[1]
            held_p, held_q, _ = _usable(correspondences, config, support=True)
        zone = dc.tear_stretch_px
        if (stretch and zone > 0 and isinstance(deformation, ARAPDeformation)
                and deformation.solver is not None):
            # the first fit's removed wool, every 4th pixel (enough for a zone this wide)
            coarse = map_wool(deformation, before_mask, after_mask, config.skirting,
                              scale=max(int(scale), _ZONE_SCALE), cancel=cancel)
            deformation = stretch_at_tear(
                deformation, coarse.removed, q, zone, scale=coarse.scale,
                iterations=dc.iterations if iterations is None else iterations,
                tol=dc.tol if tol is None else tol, cancel=cancel)
        if stretch and dc.unsure_spline and not isinstance(deformation, IdentityDeformation):
            gone = None
            if disagreement is not None:
                gone = map_wool(deformation, before_mask, after_mask, config.skirting,
                                scale=_ZONE_SCALE, cancel=cancel).removed
            deformation = blend_spline(deformation, held_p, held_q, before_mask,
                                       disagreement=disagreement, removed=gone)
        if stretch and dc.tear_gap_stretch != 1.0 and not isinstance(deformation,
                                                                    IdentityDeformation):
            coarse = map_wool(deformation, before_mask, after_mask, config.skirting,
                              scale=_ZONE_SCALE, cancel=cancel)
            deformation = stretch_gaps(
                deformation, held_p, coarse.map_x, coarse.map_y, coarse.removed, after_mask,
                stretch=dc.tear_gap_stretch,
                support_px=dc.tear_gap_support_px, band_px=dc.tear_gap_band_px,
                spread_px=dc.tear_gap_spread_px, scale=coarse.scale)
    wool = map_wool(deformation, before_mask, after_mask, config.skirting, scale=scale,
                    timings=t, progress=progress, cancel=cancel)
    return deformation, wool


def _warm_startable(deformation: Deformation | None, config: RegistrationConfig) -> bool:
    if not isinstance(deformation, ARAPDeformation) or deformation.solver is None:
        return False
    dc, s = config.deform, deformation.solver
    return (deformation.mesh.spacing == dc.mesh_spacing and s.handle_weight == dc.handle_weight
            and s.allow_scale == dc.allow_scale)


def map_wool(
    deformation: Deformation,
    before_mask: np.ndarray,
    after_mask: np.ndarray,
    config: SkirtingConfig | None = None,
    *,
    scale: int = 1,
    timings: dict[str, float] | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelArg = None,
) -> MappedWool:
    """The dense map, the removed wool and the skirting line of a deformation.

    Parameters
    ----------
    deformation : Deformation
    before_mask, after_mask : (H, W) bool
        Full-resolution fleece masks.
    config : SkirtingConfig, optional
        Removed-region cleaning and line settings (areas and radii are in
        full-resolution pixels and scaled down with ``scale``).
    scale : int
        1 for the result; k > 1 samples every k-th before pixel (the app's
        preview while a handle is dragged).
    """
    sk = config or SkirtingConfig()
    k = int(scale)
    t = {} if timings is None else timings
    shape = before_mask.shape
    with timed(t, "map", progress, cancel):
        map_x, map_y = deformation.dense_map(shape, before_mask, scale=k)
    with timed(t, "skirting", progress, cancel):
        small = np.ascontiguousarray(np.asarray(before_mask, bool)[::k, ::k])
        removed = removed_mask(
            small, after_mask, map_x, map_y, min_area=int(round(sk.min_area / (k * k))),
            smooth_radius=max(1, int(round(sk.smooth_radius / k))) if sk.smooth_radius else 0,
            beyond_frame=sk.beyond_frame,
        )
        lines = skirting_line(small, removed, edge_margin=sk.edge_margin / k)
        if k > 1:
            lines = [ln * k for ln in lines]
    return MappedWool(k, map_x, map_y, removed, lines)


def fit(
    pair: ImagePair,
    correspondences: Matches,
    config: RegistrationConfig | str | None = None,
    *,
    masks: tuple[np.ndarray, np.ndarray] | None = None,
    warm_start: Deformation | None = None,
    disagreement: np.ndarray | None = None,
    timings: dict[str, float] | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelArg = None,
) -> RegistrationResult:
    """Register a pair from given correspondences: deformation, map, removed wool, line.

    Parameters
    ----------
    pair : ImagePair
    correspondences : Matches
        Of any origin, with weights (see :func:`correspondence_weights`).
    config : RegistrationConfig or preset name, optional
        Default: the ``sparse`` preset. Only ``segment``, ``deform``,
        ``skirting`` and ``seed`` are used here.
    masks : (before_mask, after_mask), optional
        Fleece masks already computed for ``pair`` (else segmented).
    warm_start : Deformation, optional
        See :func:`fit_deformation`.
    disagreement : float array, optional
        The photometric refinement's flow disagreement, for ``deform.unsure_spline``
        (see :func:`fit_and_map`).
    timings : dict, optional
        Seconds per stage are added to it (and become the result's timings).
    progress : callable(stage, fraction), optional
        Stages :data:`FIT_STAGES` (``segment`` only without ``masks``).
    cancel : CancelToken or callable, optional
        Checked between and inside stages; raises ``Cancelled``.

    Returns
    -------
    RegistrationResult
        With ``putative``/``inliers`` empty; :func:`woolview.pipeline.register`
        fills them in for its own sparse stage.

    Raises
    ------
    TooFewMatchesError, ConfigError, EmptyMaskError, Cancelled
    """
    config = as_config(config)
    if not isinstance(correspondences, Matches):
        raise ConfigError("correspondences must be a woolview.Matches")
    t = {} if timings is None else timings
    if masks is None:
        with timed(t, "segment", progress, cancel):
            masks = fleece_masks(pair, config.segment)
    before_mask, after_mask = (np.asarray(m, bool) for m in masks)
    if before_mask.shape != pair.shape or after_mask.shape != pair.shape:
        raise ConfigError(f"masks of shape {before_mask.shape} / {after_mask.shape} do not "
                          f"fit the pair's {pair.shape}")
    deformation, wool = fit_and_map(correspondences, before_mask, after_mask, config,
                                    warm_start=warm_start, disagreement=disagreement,
                                    timings=t, progress=progress, cancel=cancel)
    return RegistrationResult(
        name=pair.name, config=config, before_mask=before_mask, after_mask=after_mask,
        correspondences=correspondences, deformation=deformation, map_x=wool.map_x,
        map_y=wool.map_y, removed=wool.removed, skirting_line=wool.skirting_line, timings=t,
        disagreement=disagreement,
    )
