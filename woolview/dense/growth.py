"""Greedy sparse-to-dense growth (thesis section 4.5) and the stage entry point.

Dense grid points outside the sparse coverage are processed nearest to the
current inlier set first. In each step a batch of the nearest pending points is
predicted into the after image, a few candidates per point are found by
windowed descriptor search around the prediction, every candidate gets the MLP
input of eq. 4.1-4.3 against the ``k`` nearest inliers, and the most probable
candidate of a point is accepted when the MLP gives it at least ``threshold``
and, with ``growth_ratio`` < 1, when no other candidate of its window is nearly as
alike (:func:`woolview.dense.candidates.distinctive`: wool whose look repeats within
the window would otherwise carry its neighbours' motion on, right or wrong).
Accepted matches join the inlier set (the k-d tree is rebuilt per batch), so
the next batch sees them as neighbours and the front moves outward into the
deformed regions; a rejected point is tried again (``retries``) once the
inliers have come closer to it.

The window is centred on the rigid fit of the point's ``k`` nearest inliers
(``predict="neighbours"``, the default), which follows the growing set at once,
or on the current deformation re-fitted to all inliers every ``refit_every``
accepted matches (``predict="deformation"``; the configured model through
:func:`woolview.fitting.fit_deformation`, warm-started where it can be).
On the 15 real pairs the first gives far fewer gross errors (moved-marker p90
29 px against 56 px): ARAP, being rigid, lags behind the matches where the
wool stretches. Where that rigid fit turned by more than ``turn_deg``, the
point's descriptor is read turned with it
(:func:`woolview.dense.descriptors.describe_turned`), so that wool which
rotated between the photos is compared as unturned wool is. After the growth the rigidity filter of chapter 3 (eq. 3.2) is
run once over sparse + added matches and the added ones it prunes are dropped.
The deformation of sparse + added matches is then fitted by the caller with
:func:`woolview.fitting.fit`, with whatever model the configuration names.

Wool the growth did not reach (typically a flap that slid or tore loose and
moved far against its neighbours) is then seeded (``seed_rounds``,
:mod:`woolview.dense.seeds`): a wide-window search with a ratio test and the
rigidity filter over the seed candidates alone; the accepted seeds join the
inliers and the growth resumes from them.
"""

from __future__ import annotations

import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from ..core.config import DenseConfig, RegistrationConfig, preset
from ..core.errors import ConfigError, TooFewMatchesError
from ..core.geometry import best_rotation
from ..core.progress import CancelArg, ProgressCallback, check_cancel, report
from ..core.types import ImagePair, Matches
from ..deform import Deformation
from ..filtering import arap_filter
from ..fitting import fit_deformation
from ..segment import edge_distance
from .candidates import distinctive, search_candidates
from .coverage import coverage_mask, dense_grid
from .descriptors import DescriptorField, describe, describe_turned, descriptor_field
from .features import RESIDUAL_SCALE, input_vector
from .model import Classifier, classifier_info, load_weights
from .seeds import spread_out, wide_seeds
from .taken import taken_by_others

__all__ = ["DenseResult", "densify"]

STAGE = "dense"
TURN_MAX_RMS = 2.0
"""Largest RMS residual (px) of the neighbours' rigid fit whose rotation turns a
descriptor (``dense.turn_deg``)."""


@dataclass
class DenseResult:
    """What :func:`densify` produced.

    Attributes
    ----------
    matches : Matches
        The added correspondences (origin ``"dense"``, score = MLP probability).
    candidates : int
        Grid points that were classified (had at least one candidate), retries included.
    accepted : int
        ``len(matches)``.
    points : int
        Dense grid points outside the sparse coverage.
    steps : list of dict
        Per growth step: batch size, classified, accepted, inliers so far,
        nearest-inlier distance of the batch, whether the deformation was
        re-fitted, seconds.
    covered : (H, W) bool
        The sparse coverage (no dense points inside).
    timings : dict
        Seconds per part (descriptors, search, classify, refit, total).
    inputs : (accepted, k + 1) float32, optional
        The MLP input of every added match when it was accepted.
    pruned : int
        Matches the growth accepted but the final rigidity filter dropped
        (not in ``matches``).
    seeds : list of dict
        Per seeding round (:mod:`woolview.dense.seeds`): points searched, passing
        the ratio test, passing the rigidity filter, seeds dropped as taken, seeds
        added, seconds.
    taken : int
        Matches the growth accepted but dropped at the end because other wool's
        correspondences took their after place (:mod:`woolview.dense.taken`; not in
        ``matches``).
    classifier : dict
        The classifier that judged the candidates: ``model`` (its file's name,
        ``"shipped"``) and :func:`woolview.dense.model.classifier_info`.
    not_distinctive : int
        Candidates the classifier took but the ratio test turned down
        (``dense.growth_ratio``: another place of the window looked nearly as alike),
        retries included.
    """

    matches: Matches
    candidates: int
    accepted: int
    points: int
    steps: list[dict[str, Any]] = field(default_factory=list)
    covered: np.ndarray | None = None
    timings: dict[str, float] = field(default_factory=dict)
    inputs: np.ndarray | None = None
    pruned: int = 0
    seeds: list[dict[str, Any]] = field(default_factory=list)
    taken: int = 0
    classifier: dict[str, Any] = field(default_factory=dict)
    not_distinctive: int = 0

    def all_matches(self, sparse: Matches) -> Matches:
        """``sparse`` followed by the added matches."""
        return Matches.concatenate([sparse, self.matches])

    def summary(self) -> dict[str, Any]:
        return {
            "points": self.points,
            "candidates": self.candidates,
            "accepted": self.accepted,
            "pruned": self.pruned,
            "steps": len(self.steps),
            "seeds": sum(r["seeds"] for r in self.seeds),
            "seeds_taken": sum(r["taken"] for r in self.seeds),
            "taken": self.taken,
            "not_distinctive": self.not_distinctive,
            "classifier": self.classifier,
            "seconds": {k: round(v, 4) for k, v in self.timings.items()},
        }


def _model_settings(weights: Classifier, config: DenseConfig) -> tuple[float, int]:
    """``(residual_scale, trim)`` of the model's inputs; checks ``k`` and the descriptor."""
    meta = weights.meta
    k = int(meta.get("k", config.k))
    if k != config.k or weights.n_inputs != config.k + 1:
        raise ConfigError(
            f"dense model {config.model_path or '(shipped)'} was trained with k={k} neighbours, "
            f"the configuration asks for k={config.k}"
        )
    trained_bin = meta.get("bin_size")
    if trained_bin is not None and int(trained_bin) != config.bin_size:
        warnings.warn(
            f"dense model was trained with SIFT cells of {trained_bin} px, the configuration "
            f"uses {config.bin_size} px: descriptor distances will not match the training "
            "ones (fine for images at another resolution with the same physical cell size)",
            stacklevel=3,
        )
    return float(meta.get("residual_scale", RESIDUAL_SCALE)), int(meta.get("trim", 1))


def _local_rigid(d1: np.ndarray, n1: np.ndarray, n2: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """After position of ``d1`` under the rigid fit of its neighbours (B, k, 2), and
    that fit's rotation angle (radians) where the neighbours agree with it (RMS
    residual at most :data:`TURN_MAX_RMS`), else 0: a neighbour set holding a wrong
    match gives the centre roughly but its angle at random."""
    c1 = n1.mean(1)
    c2 = n2.mean(1)
    rot = best_rotation(n1 - c1[:, None], n2 - c2[:, None])
    fitted = c2[:, None] + np.einsum("bij,bkj->bki", rot, n1 - c1[:, None])
    rms = np.sqrt(((n2 - fitted) ** 2).sum(-1).mean(-1))
    angle = np.where(rms <= TURN_MAX_RMS, np.arctan2(rot[:, 1, 0], rot[:, 0, 0]), 0.0)
    return c2 + np.einsum("bij,bj->bi", rot, d1 - c1), angle


def densify(
    pair: ImagePair,
    before_mask: np.ndarray,
    after_mask: np.ndarray,
    sparse: Matches,
    *,
    config: RegistrationConfig | None = None,
    deformation: Deformation | None = None,
    weights: Classifier | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelArg = None,
) -> DenseResult:
    """Grow the sparse inliers into a dense set of correspondences.

    Parameters
    ----------
    pair : ImagePair
    before_mask, after_mask : (H, W) bool
        Fleece masks of the two photos.
    sparse : Matches
        Inlier matches of the sparse stage (after the ARAP filter).
    config : RegistrationConfig, optional
        ``dense`` holds this stage's settings; ``deform`` the model re-fitted
        while growing with ``dense.predict="deformation"``. Default: the
        ``dense`` preset.
    deformation : Deformation, optional
        With ``predict="deformation"``: the deformation of ``sparse`` to start
        from (fitted here when None). Not used otherwise.
    weights : MLPWeights or MLPEnsemble, optional
        A classifier already in memory (default: loaded from
        ``config.dense.model_path``, the shipped model when that is None).
    progress : callable(stage, fraction), optional
        Called with stage ``"dense"`` between batches.
    cancel : CancelToken or callable, optional
        Checked between batches; raises ``Cancelled``.

    Returns
    -------
    DenseResult

    Raises
    ------
    TooFewMatchesError
        Fewer sparse matches than ``k``.
    ConfigError
        The model is missing, damaged or was trained with another ``k``.
    Cancelled
    """
    t_start = time.perf_counter()
    reg = config or preset("dense")
    cfg = reg.dense
    check_cancel(cancel)
    report(progress, STAGE, 0.0)
    if weights is None:
        weights = load_weights(cfg.model_path)
        name = "shipped" if cfg.model_path is None else Path(cfg.model_path).name
    else:
        name = "given"
    about = {"model": name, **classifier_info(weights)}
    c0, trim = _model_settings(weights, cfg)
    before_mask = np.asarray(before_mask, bool)
    after_mask = np.asarray(after_mask, bool)
    if len(sparse) < cfg.k:
        raise TooFewMatchesError(
            f"the dense stage needs at least k={cfg.k} sparse matches, got {len(sparse)}"
        )
    if cfg.predict == "deformation" and deformation is None:
        deformation = fit_deformation(sparse, before_mask, reg, cancel=cancel)
    timings = {"descriptors": 0.0, "search": 0.0, "classify": 0.0, "refit": 0.0,
               "seeds": 0.0, "post_filter": 0.0}

    shape = pair.shape
    covered, _ = coverage_mask(sparse.before_xy, shape, cfg.cover_radius)
    pts = dense_grid(before_mask, cfg.grid_step, exclude=covered)
    if len(pts) > cfg.max_points:
        step = int(np.ceil(cfg.grid_step * np.sqrt(len(pts) / cfg.max_points)))
        pts = dense_grid(before_mask, step, exclude=covered)
    empty = DenseResult(Matches.empty("dense"), 0, 0, len(pts), [], covered, timings,
                        classifier=about)
    if len(pts) == 0:
        timings["total"] = time.perf_counter() - t_start
        report(progress, STAGE, 1.0)
        return empty

    t = time.perf_counter()
    allowed = after_mask
    if cfg.min_edge_distance > 0:
        allowed = edge_distance(after_mask) > cfg.min_edge_distance
    # both photos' fields at once (OpenCV and the compiled loop let go of the GIL)
    with ThreadPoolExecutor(max_workers=1) as helper:
        after_field = helper.submit(descriptor_field, pair.after, cfg.bin_size, roi=after_mask)
        fb = descriptor_field(pair.before, cfg.bin_size, roi=_roi(pts, shape))
        desc_b = describe(fb, pts)
        fa: DescriptorField = after_field.result()
    turn = np.radians(cfg.turn_deg) if cfg.turn_deg < 180.0 else None
    if turn is None:
        del fb
    has_desc = np.einsum("ij,ij->i", desc_b, desc_b) > 0.5
    pts, desc_b = pts[has_desc], desc_b[has_desc]
    timings["descriptors"] = time.perf_counter() - t

    st = _Front(np.asarray(sparse.before_xy, np.float64), np.asarray(sparse.after_xy, np.float64))
    pf = pts.astype(np.float64)
    n_pts = len(pts)
    pending = np.ones(n_pts, bool)
    accepted = np.zeros(n_pts, bool)
    tries = np.zeros(n_pts, np.int64)
    last_dist = np.full(n_pts, np.inf)
    steps: list[dict[str, Any]] = []
    seed_log: list[dict[str, Any]] = []
    counters = {"classified": 0, "dropped": 0, "taken": 0, "since_refit": 0, "since_filter": 0,
                "not_distinctive": 0}

    def grow() -> None:
        nonlocal deformation
        while True:
            check_cancel(cancel)
            idx = np.flatnonzero(pending)
            if len(idx) == 0:
                return
            dist, _ = st.tree.query(pf[idx], k=1)
            # a retried point must have come closer to the inliers than at its last try
            eligible = (dist <= cfg.max_gap) & (dist < last_dist[idx] - 0.5 * cfg.grid_step)
            if not eligible.any():
                return
            idx, dist = idx[eligible], dist[eligible]
            order = np.argsort(dist, kind="stable")[: cfg.batch_size]
            batch, bdist = idx[order], dist[order]
            t0 = time.perf_counter()
            d1 = pf[batch]
            _, nb = st.tree.query(d1, k=cfg.k)
            nb = nb.reshape(len(batch), cfg.k)
            n1, n2 = st.inl_b[nb], st.inl_a[nb]
            centres, angle = _local_rigid(d1, n1, n2)
            if cfg.predict == "deformation":
                centres = deformation.transform(d1)
            desc = desc_b[batch]
            if turn is not None:
                turned = np.abs(angle) > turn
                if turned.any():
                    desc = desc.copy()
                    desc[turned] = describe_turned(fb, d1[turned], angle[turned])
            t1 = time.perf_counter()
            cxy, e = search_candidates(fa, desc, centres, allowed,
                                       radius=cfg.search_radius, step=cfg.search_step,
                                       keep=cfg.candidates, refine=cfg.refine)
            t2 = time.perf_counter()
            finite = np.isfinite(e)
            x = input_vector(np.where(finite, e, 2.0), d1[:, None, :], cxy.astype(np.float64),
                             n1[:, None], n2[:, None], c0, trim)
            prob = weights.predict_proba(x.reshape(-1, x.shape[-1])).reshape(e.shape)
            prob = np.where(finite, prob, 0.0)
            j = np.argmax(prob, axis=1)
            best = prob[np.arange(len(batch)), j]
            ok = best >= cfg.threshold
            if cfg.growth_ratio < 1.0:
                alike = ok & ~distinctive(e, j, cfg.growth_ratio)
                counters["not_distinctive"] += int(alike.sum())
                ok &= ~alike
            t3 = time.perf_counter()
            timings["search"] += t2 - t1
            timings["classify"] += (t1 - t0) + (t3 - t2)
            tried = finite.any(1)
            counters["classified"] += int(tried.sum())
            tries[batch] += 1
            last_dist[batch] = bdist
            pending[batch] = False
            retry = ~ok & (tries[batch] <= cfg.retries)
            pending[batch[retry]] = True
            accepted[batch[ok]] = True
            n_ok = int(ok.sum())
            refit = False
            if n_ok:
                st.add(d1[ok], cxy[np.arange(len(batch)), j][ok].astype(np.float64), best[ok],
                       x[np.arange(len(batch)), j][ok])
                counters["since_refit"] += n_ok
                counters["since_filter"] += n_ok
                if (cfg.post_filter_tau > 0 and cfg.filter_every
                        and counters["since_filter"] >= cfg.filter_every):
                    t4 = time.perf_counter()
                    counters["dropped"] += st.prune(cfg, cancel)
                    counters["since_filter"] = 0
                    timings["post_filter"] += time.perf_counter() - t4
                if (cfg.predict == "deformation" and cfg.refit_every
                        and counters["since_refit"] >= cfg.refit_every):
                    t4 = time.perf_counter()
                    deformation = fit_deformation(
                        Matches(st.inl_b, st.inl_a), before_mask, reg, warm_start=deformation,
                        iterations=cfg.arap_iterations, tol=cfg.arap_tol, cancel=cancel)
                    timings["refit"] += time.perf_counter() - t4
                    counters["since_refit"] = 0
                    refit = True
            steps.append({
                "batch": len(batch), "classified": int(tried.sum()), "accepted": n_ok,
                "inliers": len(st.inl_b), "nearest_inlier_px": float(np.median(bdist)),
                "refit": refit, "seconds": time.perf_counter() - t0,
            })
            report(progress, STAGE, min(0.99, float((~pending).sum()) / n_pts))

    grow()
    seed_fields: tuple[np.ndarray, DescriptorField] | None = None
    for _ in range(cfg.seed_rounds):
        check_cancel(cancel)
        t4 = time.perf_counter()
        dist, _ = st.tree.query(pf, k=1)
        left = np.flatnonzero(~accepted & (dist > cfg.cover_radius))
        left = left[spread_out(pf[left], cfg.seed_spacing)]
        if len(left) <= cfg.k:
            break
        _, nb = st.tree.query(pf[left], k=cfg.k)
        centres, _ = _local_rigid(pf[left], st.inl_b[nb], st.inl_a[nb])
        if seed_fields is None:
            if cfg.seed_bin_size in (None, cfg.bin_size):
                seed_fields = (desc_b, fa)
            else:
                # other descriptors for the wide search (bigger cells: more distinctive)
                fs = descriptor_field(pair.before, cfg.seed_bin_size, roi=_roi(pts, shape))
                seed_fields = (describe(fs, pts),
                               descriptor_field(pair.after, cfg.seed_bin_size, roi=after_mask))
                del fs
        seeds = wide_seeds(seed_fields[1], seed_fields[0][left], pf[left], centres, allowed,
                           weights, radius=cfg.seed_radius, step=cfg.seed_step,
                           ratio=cfg.seed_ratio, filter_k=cfg.post_filter_k,
                           tau=cfg.post_filter_tau, k=cfg.k, threshold=cfg.seed_threshold,
                           residual_scale=c0, trim=trim, taken=(st.inl_b, st.inl_a),
                           taken_px=cfg.taken_px, cancel=cancel)
        timings["seeds"] += time.perf_counter() - t4
        seed_log.append({"searched": seeds.searched, "distinctive": seeds.distinctive,
                         "rigid": seeds.rigid, "taken": seeds.taken, "seeds": len(seeds.index),
                         "seconds": time.perf_counter() - t4})
        if len(seeds.index) == 0:
            break
        rows = left[seeds.index]
        st.add(pf[rows], seeds.after_xy, seeds.prob, seeds.inputs)
        accepted[rows] = True
        pending[:] = ~accepted
        tries[pending] = 0
        grow()

    if st.n_added and cfg.post_filter_tau > 0:
        # a last rigidity check of all matches together (thesis eq. 3.2): drops added
        # matches that the growth accepted but that their final neighbours disagree with
        t4 = time.perf_counter()
        counters["dropped"] += st.prune(cfg, cancel)
        timings["post_filter"] += time.perf_counter() - t4
    if st.n_added and cfg.taken_px > 0:
        counters["taken"] = st.drop_taken(cfg.taken_px)
    added = Matches(st.inl_b[st.n_sparse:], st.inl_a[st.n_sparse:], st.prob, origin="dense")
    timings["total"] = time.perf_counter() - t_start
    report(progress, STAGE, 1.0)
    return DenseResult(added, counters["classified"], len(added), n_pts, steps, covered, timings,
                       st.inputs if st.inputs is not None else np.empty((0, cfg.k + 1), np.float32),
                       counters["dropped"], seed_log, counters["taken"], about,
                       counters["not_distinctive"])


class _Front:
    """The inlier set of the growth: sparse matches first, then the added ones."""

    def __init__(self, before_xy: np.ndarray, after_xy: np.ndarray) -> None:
        self.inl_b = before_xy
        self.inl_a = after_xy
        self.n_sparse = len(before_xy)
        self.prob = np.zeros(0)
        self.inputs: np.ndarray | None = None
        self.tree = cKDTree(before_xy)

    @property
    def n_added(self) -> int:
        return len(self.inl_b) - self.n_sparse

    def add(self, b: np.ndarray, a: np.ndarray, prob: np.ndarray, inputs: np.ndarray) -> None:
        self.inl_b = np.concatenate([self.inl_b, b])
        self.inl_a = np.concatenate([self.inl_a, a])
        self.prob = np.concatenate([self.prob, prob])
        self.inputs = inputs if self.inputs is None else np.concatenate([self.inputs, inputs])
        self.tree = cKDTree(self.inl_b)

    def drop_taken(self, radius: float) -> int:
        """Drop the added matches whose after place other wool's correspondences took
        (:func:`woolview.dense.taken.taken_by_others`)."""
        taken = taken_by_others(self.inl_b, self.inl_a, radius)
        taken[: self.n_sparse] = False
        if not taken.any():
            return 0
        added = ~taken[self.n_sparse :]
        self.inl_b, self.inl_a = self.inl_b[~taken], self.inl_a[~taken]
        self.prob = self.prob[added]
        self.inputs = self.inputs[added]
        self.tree = cKDTree(self.inl_b)
        return int(taken.sum())

    def prune(self, cfg: DenseConfig, cancel: CancelArg) -> int:
        """Drop the added matches the rigidity filter prunes from sparse + added."""
        if len(self.inl_b) <= cfg.post_filter_k + 1 or not self.n_added:
            return 0
        keep = arap_filter(self.inl_b, self.inl_a, k=cfg.post_filter_k, tau=cfg.post_filter_tau,
                           cancel=cancel).inliers
        keep[: self.n_sparse] = True
        added = keep[self.n_sparse :]
        self.inl_b, self.inl_a = self.inl_b[keep], self.inl_a[keep]
        self.prob = self.prob[added]
        self.inputs = self.inputs[added]
        self.tree = cKDTree(self.inl_b)
        return int((~keep).sum())


def _roi(pts: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    roi = np.zeros(shape, bool)
    roi[pts[:, 1], pts[:, 0]] = True
    return roi
