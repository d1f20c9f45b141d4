"""Training data and training of the dense-correspondence classifier (thesis 4.7.1).

Every sparse inlier match ``s1 -> s2`` of a pair becomes training samples whose
neighbours are the ``k`` colour markers nearest to ``s1`` in the before image,
with their ground-truth positions in the after image:

* **inliers** (label 1): the match itself;
* **displaced outliers** (label 0): the source point moved to another location
  ``s1 + delta`` inside the fleece (``|delta|`` log-uniform in
  ``displacement``, from a few pixels to far away), keeping the markers of the
  original point and the unchanged target. Its descriptor distance is that of
  the patch at the new location. A fraction ``hard_fraction`` of them instead
  take, as the wrong location, the after position at ``hard_radius`` from
  ``s2`` whose descriptor matches ``s1`` best: the kind of outlier the
  windowed search at inference actually proposes (a look-alike nearby), not a
  random patch;
* **noisy inliers** (label 1): a random fraction of the inliers with one of
  their source neighbours replaced by another marker (one of the next-nearest
  ones, so the wrong neighbour has the scale of the others), so that ``k - 1``
  residuals stay small and one is large. For half of them the swap is made on
  the target side (the neighbour's after position), which keeps the wrong
  neighbour at its rank in the nearest-first order rather than always last.

Outliers are as many as inliers and noisy inliers together. The inputs come
from :func:`woolview.dense.features.input_vector` and the descriptors from
:mod:`woolview.dense.descriptors`, exactly as at inference.
"""

from __future__ import annotations

import io
import time
import warnings
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from scipy.spatial import cKDTree

from ..core.atomic import atomic_write_bytes, atomic_write_json
from ..core.errors import DatasetError, WoolviewError
from ..core.progress import CancelArg, ProgressCallback, check_cancel, report
from ..core.types import Matches
from ..dense.candidates import _distances, _valid
from ..dense.descriptors import DescriptorField, describe, descriptor_field
from ..dense.features import RESIDUAL_SCALE, input_vector
from ..dense.model import Classifier, MLPEnsemble, MLPWeights, held_out_model_path, save_weights
from .mlp import DenseMLP, weights_of

__all__ = [
    "KIND_INLIER",
    "KIND_NOISY",
    "KIND_OUTLIER",
    "TrainingPair",
    "build_training_set",
    "cross_validate_by_fleece",
    "roc_auc",
    "roc_curve",
    "roc_curve_plot",
    "split_by_group",
    "train_dense_model",
    "train_mlp",
    "training_pair",
    "training_samples",
]

KIND_INLIER, KIND_OUTLIER, KIND_NOISY = 0, 1, 2
"""Sample kinds: inlier (label 1), displaced outlier (label 0), noisy inlier (label 1)."""

DEFAULT_DISPLACEMENT = (6.0, 240.0)
"""Range of the random outlier displacement, px (log-uniform): from beyond the
marker noise (~4-5 px) to well past the marker spacing, so that the MLP has seen
residuals as large as any at inference."""

DEFAULT_HARD_RADIUS = (6.0, 32.0)
"""Where look-alike outliers are searched around the true target, px: the search
window at inference."""


@dataclass
class TrainingPair:
    """What the training-set generator needs of one pair.

    Attributes
    ----------
    name : str
        ``fleeceNN/SS``.
    group : str
        The fleece; the validation split never puts one group on both sides.
    before, after : (H, W, 3) uint8
        The registration inputs (no markers).
    before_mask, after_mask : (H, W) bool
    sparse : Matches
        Sparse inlier matches (the ARAP-filtered SIFT matches).
    markers_before, markers_after : (M, 2)
        Ground-truth positions of the markers seen in both images.
    """

    name: str
    group: str
    before: np.ndarray
    after: np.ndarray
    before_mask: np.ndarray
    after_mask: np.ndarray
    sparse: Matches
    markers_before: np.ndarray
    markers_after: np.ndarray


TRUTHS = ("markers", "unmarked")
"""Where the training neighbours' positions come from: the markers as found in the marker
photos, or that truth moved onto the unmarked photos the features are computed on
(:func:`woolview.markers.unmarked.unmarked_truth`)."""


def training_pair(dp, *, config: Any = "sparse", truth: str = "markers",
                  cancel: CancelArg = None) -> TrainingPair:
    """Register a dataset pair with the sparse pipeline and read its marker ground truth.

    Parameters
    ----------
    dp : DatasetPair
    config : RegistrationConfig or preset name
        The sparse stage whose inliers become the training points.
    truth : {"markers", "unmarked"}
        See :data:`TRUTHS`.
    """
    from ..markers.truth import load_marker_truth, load_marker_truths
    from ..pipeline import register

    if truth not in TRUTHS:
        raise WoolviewError(f"unknown truth {truth!r}; choose from {', '.join(TRUTHS)}")
    pair = dp.load()
    if truth == "unmarked":
        _, moved = load_marker_truths(dp, (pair.before, pair.after), cancel=cancel)
        if moved is None:
            raise DatasetError(f"{dp.name}: a marker photo differs in size from its unmarked "
                               "photo, so the markers cannot be moved onto it")
        gt = moved[0]
    else:
        gt = load_marker_truth(dp, clean=(pair.before, pair.after), cancel=cancel)
    r = register(pair, config, cancel=cancel)
    kept = ~np.asarray(gt.removed, bool)
    return TrainingPair(
        name=dp.name, group=dp.fleece, before=pair.before, after=pair.after,
        before_mask=r.before_mask, after_mask=r.after_mask, sparse=r.matches,
        markers_before=np.asarray(gt.before_xy, np.float64)[kept],
        markers_after=np.asarray(gt.after_xy, np.float64)[kept],
    )


def _annulus(lo: float, hi: float, step: int) -> np.ndarray:
    r = int(np.ceil(hi))
    a = np.arange(-r, r + 1, step)
    oy, ox = np.meshgrid(a, a, indexing="ij")
    off = np.column_stack([ox.ravel(), oy.ravel()])
    n = np.hypot(off[:, 0], off[:, 1])
    return off[(n >= lo) & (n <= hi)].astype(np.int64)


def training_samples(
    tp: TrainingPair,
    *,
    k: int = 5,
    rng: np.random.Generator | int = 0,
    field_before: DescriptorField | None = None,
    field_after: DescriptorField | None = None,
    bin_size: int = 8,
    residual_scale: float = RESIDUAL_SCALE,
    max_points: int = 2000,
    noisy_fraction: float = 0.3,
    noisy_pool: int = 5,
    displacement: tuple[float, float] = DEFAULT_DISPLACEMENT,
    hard_fraction: float = 0.5,
    hard_radius: tuple[float, float] = DEFAULT_HARD_RADIUS,
    search_step: int = 2,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inlier, displaced-outlier and noisy-inlier samples of one pair (thesis 4.7.1).

    Parameters
    ----------
    tp : TrainingPair
    k : int
        Marker neighbours per sample.
    rng : Generator or int
    field_before, field_after : DescriptorField, optional
        Precomputed; built with ``bin_size`` otherwise.
    residual_scale : float
        ``c0`` of :func:`~woolview.dense.features.input_vector`.
    max_points : int
        Sparse matches used at most (a random subset above it).
    noisy_fraction : float
        Share of the inliers that also give a noisy inlier.
    noisy_pool : int
        The swapped-in marker is one of the ``noisy_pool`` markers nearest after
        the ``k`` neighbours.
    displacement : (lo, hi)
        Random outlier displacement range, px (log-uniform).
    hard_fraction : float
        Share of the outliers that are nearby look-alikes (see the module docstring).
    hard_radius : (lo, hi)
        Distance range of the look-alikes from the true target, px.
    search_step : int
        Spacing of the positions searched for look-alikes, px.

    Returns
    -------
    X : (N, k + 1) float32
    y : (N,) int64
        1 inlier, 0 outlier.
    kind : (N,) int64
        :data:`KIND_INLIER`, :data:`KIND_OUTLIER` or :data:`KIND_NOISY`.
    """
    rng = np.random.default_rng(rng)
    mb = np.asarray(tp.markers_before, np.float64)
    ma = np.asarray(tp.markers_after, np.float64)
    ok = np.isfinite(mb).all(1) & np.isfinite(ma).all(1)
    mb, ma = mb[ok], ma[ok]
    n_dim = k + 1
    empty = (np.empty((0, n_dim), np.float32), np.empty(0, np.int64), np.empty(0, np.int64))
    if len(mb) < k + 1 or len(tp.sparse) == 0:
        return empty
    fb = field_before or descriptor_field(tp.before, bin_size, roi=tp.before_mask)
    fa = field_after or descriptor_field(tp.after, bin_size, roi=tp.after_mask)
    s1 = np.asarray(tp.sparse.before_xy, np.float64)
    s2 = np.asarray(tp.sparse.after_xy, np.float64)
    if len(s1) > max_points:
        sel = np.sort(rng.choice(len(s1), max_points, replace=False))
        s1, s2 = s1[sel], s2[sel]
    n = len(s1)
    f1 = describe(fb, s1)
    f2 = describe(fa, s2)
    e_in = np.sqrt(np.maximum(2.0 - 2.0 * np.einsum("ij,ij->i", f1, f2), 0.0))
    _, nb = cKDTree(mb).query(s1, k=k)
    nb = nb.reshape(n, k)
    n1, n2 = mb[nb], ma[nb]

    x_in = input_vector(e_in, s1, s2, n1, n2, residual_scale)

    # noisy inliers: one source neighbour swapped for another marker, drawn from the
    # next-nearest markers so the swap looks like one wrong neighbour of the same
    # scale (k - 1 residuals stay small) rather than a far marker that would rotate
    # the whole graph
    n_noisy = int(round(noisy_fraction * n))
    rows = rng.choice(n, n_noisy, replace=False) if n_noisy else np.empty(0, np.int64)
    which = rng.integers(0, k, n_noisy)
    m_alt = min(len(mb), k + max(k, noisy_pool))
    _, far = cKDTree(mb).query(s1[rows], k=m_alt) if n_noisy else (None, np.empty((0, m_alt), np.int64))
    far = np.asarray(far).reshape(n_noisy, m_alt)[:, k:]
    other = far[np.arange(n_noisy), rng.integers(0, far.shape[1], n_noisy)]
    # half of them swap the neighbour's after position instead (same wrong
    # neighbour, but it keeps its rank in the nearest-first order)
    n1_noisy = n1[rows].copy()
    n2_noisy = n2[rows].copy()
    on_target = rng.random(n_noisy) < 0.5
    r_src, r_tgt = np.flatnonzero(~on_target), np.flatnonzero(on_target)
    n1_noisy[r_src, which[r_src]] = mb[other[r_src]]
    n2_noisy[r_tgt, which[r_tgt]] = ma[other[r_tgt]]
    x_noisy = input_vector(e_in[rows], s1[rows], s2[rows], n1_noisy, n2_noisy, residual_scale)

    # displaced outliers, as many as both kinds of inliers
    n_out = n + n_noisy
    src = np.concatenate([np.arange(n), rng.choice(n, n_out - n, replace=True)])
    lo, hi = displacement
    n_hard = int(round(hard_fraction * n_out))
    hard, soft = src[:n_hard], src[n_hard:]
    xs: list[np.ndarray] = []
    # random displacement of the source point, inside the before fleece
    h, w = tp.before_mask.shape
    d1 = s1[soft].copy()
    todo = np.ones(len(soft), bool)
    for _ in range(10):
        m = int(todo.sum())
        if not m:
            break
        ang = rng.uniform(0, 2 * np.pi, m)
        rad = np.exp(rng.uniform(np.log(lo), np.log(hi), m))
        cand = s1[soft[todo]] + np.column_stack([np.cos(ang), np.sin(ang)]) * rad[:, None]
        c = np.rint(cand).astype(np.int64)
        inside = (c[:, 0] >= 0) & (c[:, 0] < w) & (c[:, 1] >= 0) & (c[:, 1] < h)
        inside[inside] = tp.before_mask[c[inside, 1], c[inside, 0]]
        t = np.flatnonzero(todo)
        d1[t[inside]] = cand[inside]
        todo[t[inside]] = False
    keep = ~todo
    soft, d1 = soft[keep], d1[keep]
    if len(soft):
        fd = describe(fb, d1)
        e = np.sqrt(np.maximum(2.0 - 2.0 * np.einsum("ij,ij->i", fd, f2[soft]), 0.0))
        xs.append(input_vector(e, d1, s2[soft], n1[soft], n2[soft], residual_scale))
    # look-alike outliers: the best-matching wrong after position near the target
    if len(hard):
        off = _annulus(hard_radius[0], hard_radius[1], search_step)
        pos = np.rint(s2[hard]).astype(np.int64)[:, None, :] + off[None]
        dist = _distances(fa, f1[hard], pos, _valid(pos, tp.after_mask))
        j = np.argmin(dist, axis=1)
        e = dist[np.arange(len(hard)), j]
        fin = np.isfinite(e)
        d2 = pos[np.arange(len(hard)), j].astype(np.float64)
        hard, d2, e = hard[fin], d2[fin], e[fin]
        xs.append(input_vector(e, s1[hard], d2, n1[hard], n2[hard], residual_scale))
    x_out = np.concatenate(xs) if xs else np.empty((0, n_dim), np.float32)

    X = np.concatenate([x_in, x_noisy, x_out]).astype(np.float32)
    y = np.concatenate([np.ones(len(x_in) + len(x_noisy)), np.zeros(len(x_out))]).astype(np.int64)
    kind = np.concatenate([np.full(len(x_in), KIND_INLIER), np.full(len(x_noisy), KIND_NOISY),
                           np.full(len(x_out), KIND_OUTLIER)]).astype(np.int64)
    return X, y, kind


def build_training_set(
    pairs: Sequence[Any],
    k: int = 5,
    seed: int = 0,
    *,
    bin_size: int = 8,
    residual_scale: float = RESIDUAL_SCALE,
    max_points: int = 2000,
    noisy_fraction: float = 0.3,
    displacement: tuple[float, float] = DEFAULT_DISPLACEMENT,
    hard_fraction: float = 0.5,
    hard_radius: tuple[float, float] = DEFAULT_HARD_RADIUS,
    return_kinds: bool = False,
    skipped: list[dict[str, str]] | None = None,
    truth: str = "markers",
    progress: ProgressCallback | None = None,
    cancel: CancelArg = None,
) -> tuple[np.ndarray, ...]:
    """Training samples of many pairs (thesis 4.7.1), grouped by fleece.

    Parameters
    ----------
    pairs : list of DatasetPair or TrainingPair
        Dataset pairs are registered with the ``sparse`` preset and their markers
        detected (:func:`training_pair`); pairs without marker images are skipped.
    k, seed
        Marker neighbours per sample; the random seed (each pair draws from its
        own stream, so the result does not depend on the order of ``pairs``).
    return_kinds : bool
        Also return the kind of every sample.
    skipped : list, optional
        Receives ``{"pair", "reason"}`` for every pair that gave no samples
        (no marker images, or its registration or ground truth failed).
    truth : {"markers", "unmarked"}
        Where a dataset pair's marker positions come from (:data:`TRUTHS`).
    Other parameters: see :func:`training_samples`.

    Returns
    -------
    X : (N, k + 1) float32
    y : (N,) int64
    groups : (N,) str
        The fleece of each sample.
    kinds : (N,) int64, only with ``return_kinds``
    """
    xs, ys, gs, ks = [], [], [], []
    for i, p in enumerate(pairs):
        check_cancel(cancel)
        report(progress, "training-set", i / max(len(pairs), 1))
        if not isinstance(p, TrainingPair):
            if getattr(p, "before_markers", None) is None or getattr(p, "after_markers", None) is None:
                if skipped is not None:
                    skipped.append({"pair": p.name, "reason": "no marker images"})
                continue
            try:
                p = training_pair(p, truth=truth, cancel=cancel)
            except WoolviewError as exc:
                warnings.warn(f"{p.name}: no training samples ({exc})", stacklevel=2)
                if skipped is not None:
                    skipped.append({"pair": p.name, "reason": str(exc)})
                continue
        rng = np.random.default_rng([int(seed), zlib.crc32(p.name.encode("utf-8"))])
        X, y, kind = training_samples(
            p, k=k, rng=rng, bin_size=bin_size, residual_scale=residual_scale,
            max_points=max_points, noisy_fraction=noisy_fraction, displacement=displacement,
            hard_fraction=hard_fraction, hard_radius=hard_radius,
        )
        xs.append(X)
        ys.append(y)
        ks.append(kind)
        gs.append(np.full(len(y), p.group, dtype=object))
    report(progress, "training-set", 1.0)
    if not xs:
        raise DatasetError("no pair gave training samples (are the marker images present?)")
    out = (np.concatenate(xs), np.concatenate(ys), np.concatenate(gs).astype(str))
    return out + (np.concatenate(ks),) if return_kinds else out


# --------------------------------------------------------------------------- metrics


def roc_curve(y_true: np.ndarray, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """False and true positive rates over all thresholds (ties handled jointly).

    Returns
    -------
    fpr, tpr : (T,) from (0, 0) to (1, 1)
    thresholds : (T,) ``inf`` first
    """
    y = np.asarray(y_true).astype(bool).ravel()
    s = np.asarray(scores, np.float64).ravel()
    order = np.argsort(-s, kind="stable")
    s, y = s[order], y[order]
    last = np.r_[np.flatnonzero(np.diff(s)), len(s) - 1]
    tp = np.cumsum(y)[last]
    fp = (last + 1) - tp
    p, n = max(int(y.sum()), 1), max(int((~y).sum()), 1)
    fpr = np.r_[0.0, fp / n]
    tpr = np.r_[0.0, tp / p]
    return fpr, tpr, np.r_[np.inf, s[last]]


def roc_auc(y_true: np.ndarray, scores: np.ndarray) -> float:
    """Area under the ROC curve (NaN when only one class is present)."""
    y = np.asarray(y_true).astype(bool)
    if y.all() or not y.any():
        return float("nan")
    fpr, tpr, _ = roc_curve(y, scores)
    return float(np.trapezoid(tpr, fpr))


def roc_curve_plot(y_true: np.ndarray, scores: np.ndarray, path: str | Path, *,
                   title: str = "Dense correspondence classifier",
                   threshold: float | None = 0.75) -> float:
    """Write the ROC curve with its AUC to a PNG (thesis fig. 4.7); return the AUC.

    ``threshold`` marks the operating point of that probability on the curve.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    y = np.asarray(y_true).astype(bool)
    s = np.asarray(scores, np.float64)
    fpr, tpr, _ = roc_curve(y, s)
    auc = roc_auc(y, s)
    fig = Figure(figsize=(4.8, 4.4))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(fpr, tpr, color="tab:blue", lw=2, label=f"MLP (AUC = {auc:.3f})")
    ax.plot([0, 1], [0, 1], color="0.6", lw=1, ls="--", label="chance")
    if threshold is not None and y.any() and (~y).any():
        op_t = float((s[y] >= threshold).mean())
        op_f = float((s[~y] >= threshold).mean())
        ax.plot([op_f], [op_t], "o", color="tab:red", label=f"p >= {threshold:g}")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.01)
    ax.set_xlabel("false positive rate")
    ax.set_ylabel("true positive rate")
    ax.set_title(title)
    ax.legend(loc="lower right")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, dpi=110, format="png")
    atomic_write_bytes(path, buf.getvalue())
    return auc


# --------------------------------------------------------------------------- training


def split_by_group(groups: np.ndarray, val_groups: Sequence[str] | None
                   ) -> tuple[np.ndarray, list[str], list[str]]:
    """Validation mask of a split by group (fleece).

    ``val_groups=None`` holds out the last fifth of the sorted groups (at least
    one, none when there is a single group); ``[]`` holds out nothing.

    Returns
    -------
    val : (N,) bool
    train_groups, val_groups : list of str
    """
    g = np.asarray(groups).astype(str)
    names = sorted(set(g.tolist()))
    if val_groups is None:
        nv = max(1, len(names) // 5) if len(names) > 1 else 0
        val_groups = names[len(names) - nv:]
    val_groups = [str(v) for v in val_groups]
    unknown = set(val_groups) - set(names)
    if unknown:
        raise ValueError(f"validation groups not in the data: {sorted(unknown)}")
    val = np.isin(g, val_groups)
    return val, [n for n in names if n not in val_groups], sorted(val_groups)


def train_mlp(
    X: np.ndarray,
    y: np.ndarray,
    groups: np.ndarray,
    *,
    val_fleeces: Sequence[str] | None = None,
    epochs: int = 200,
    lr: float = 1e-4,
    batch: int = 250,
    seed: int = 0,
    hidden: tuple[int, ...] = (64, 64),
    num_threads: int = 2,
    progress: ProgressCallback | None = None,
    cancel: CancelArg = None,
) -> tuple[DenseMLP, dict[str, Any]]:
    """Train the classifier with cross-entropy and Adam (thesis 4.7.1.4).

    Parameters
    ----------
    X, y, groups
        From :func:`build_training_set`.
    val_fleeces : list of str, optional
        Fleeces held out for validation (see :func:`split_by_group`; ``[]``
        trains on everything, as for the shipped model).
    epochs, lr, batch
        Thesis defaults: 200 epochs, learning rate 1e-4, batch 250.
    seed : int
        Seeds the initial weights and the batch order; the result is
        reproducible.
    num_threads : int
        Torch CPU threads while training (restored afterwards).

    Returns
    -------
    model : DenseMLP (in eval mode)
    history : dict
        ``train_loss`` / ``val_loss`` / ``val_auc`` per epoch, ``train_fleeces``,
        ``val_fleeces``, ``val_auc`` (final), ``val_scores`` and ``val_y``
        (numpy, for the ROC curve), ``n_train``, ``n_val``, ``seconds``.
    """
    import torch
    from torch import nn

    X = np.asarray(X, np.float32)
    y = np.asarray(y, np.int64)
    val, train_groups, val_groups = split_by_group(groups, val_fleeces)
    if not (~val).any():
        raise ValueError("no training samples left after holding out the validation fleeces")
    old_threads = torch.get_num_threads()
    torch.set_num_threads(max(1, min(num_threads, old_threads)))
    t0 = time.perf_counter()
    try:
        gen = torch.Generator().manual_seed(int(seed))
        torch.manual_seed(int(seed))
        model = DenseMLP(X.shape[1], hidden)
        model.set_normalisation(X[~val])
        xt = torch.from_numpy(X[~val])
        yt = torch.from_numpy(y[~val])
        xv = torch.from_numpy(X[val])
        yv = torch.from_numpy(y[val])
        opt = torch.optim.Adam(model.parameters(), lr=lr)
        loss_fn = nn.CrossEntropyLoss()
        hist: dict[str, Any] = {"train_loss": [], "val_loss": [], "val_auc": []}
        n = len(xt)
        for ep in range(epochs):
            check_cancel(cancel)
            model.train()
            perm = torch.randperm(n, generator=gen)
            total = 0.0
            for s in range(0, n, batch):
                i = perm[s : s + batch]
                opt.zero_grad()
                loss = loss_fn(model(xt[i]), yt[i])
                loss.backward()
                opt.step()
                total += float(loss.detach()) * len(i)
            hist["train_loss"].append(total / n)
            model.eval()
            if len(xv):
                with torch.no_grad():
                    logits = model(xv)
                    hist["val_loss"].append(float(loss_fn(logits, yv)))
                    sc = torch.softmax(logits, 1)[:, 1].numpy()
                hist["val_auc"].append(roc_auc(y[val], sc))
            report(progress, "train", (ep + 1) / epochs)
        model.eval()
        scores = model.predict_proba(X[val]) if val.any() else np.empty(0)
    finally:
        torch.set_num_threads(old_threads)
    hist.update(
        train_fleeces=train_groups, val_fleeces=val_groups, n_train=int((~val).sum()),
        n_val=int(val.sum()), val_scores=scores, val_y=y[val],
        val_auc=roc_auc(y[val], scores) if val.any() else float("nan"),
        seconds=time.perf_counter() - t0,
    )
    return model, hist


def cross_validate_by_fleece(X: np.ndarray, y: np.ndarray, groups: np.ndarray, *,
                             progress: ProgressCallback | None = None,
                             cancel: CancelArg = None, **train_kw: Any) -> dict[str, float]:
    """Held-out AUC of every fleece in turn (leave one fleece out).

    ``train_kw`` go to :func:`train_mlp` (``epochs``, ``lr``, ``batch``, ``seed``...).

    Returns
    -------
    dict
        ``{fleece: auc}`` plus ``"mean"``.
    """
    names = sorted(set(np.asarray(groups).astype(str).tolist()))
    out: dict[str, float] = {}
    for i, g in enumerate(names):
        check_cancel(cancel)
        _, hist = train_mlp(X, y, groups, val_fleeces=[g], cancel=cancel, **train_kw)
        out[g] = float(hist["val_auc"])
        report(progress, "cross-validation", (i + 1) / len(names))
    out["mean"] = float(np.mean([out[g] for g in names]))
    return out


def _train_classifier(X: np.ndarray, y: np.ndarray, groups: np.ndarray, *, members: int = 1,
                      seed: int = 0, progress: ProgressCallback | None = None,
                      **train_kw: Any) -> tuple[Classifier, dict[str, Any]]:
    """One MLP (``members=1``) or an ensemble of ``members`` MLPs trained with seeds
    ``seed, seed + 1, ...`` on the same samples, in numpy form.

    The history is the first member's, with ``val_scores`` and ``val_auc`` the
    ensemble's and ``seconds`` summed over the members.
    """
    if members < 1:
        raise WoolviewError(f"an ensemble needs at least one member, got {members}")
    trained: list[MLPWeights] = []
    hists: list[dict[str, Any]] = []
    for j in range(members):
        step = None if progress is None else (
            lambda stage, f, j=j: progress(stage, (j + f) / members))
        model, h = train_mlp(X, y, groups, seed=seed + j, progress=step, **train_kw)
        trained.append(weights_of(model))
        hists.append(h)
    hist = dict(hists[0])
    if members == 1:
        return trained[0], hist
    scores = np.mean([h["val_scores"] for h in hists], axis=0)
    hist.update(val_scores=scores,
                val_auc=roc_auc(hist["val_y"], scores) if len(scores) else float("nan"),
                member_aucs=[h["val_auc"] for h in hists],
                seconds=sum(h["seconds"] for h in hists))
    meta = {**trained[0].meta, "members": members, "seeds": [seed + j for j in range(members)]}
    return MLPEnsemble(trained, meta), hist


def _accuracy(y: np.ndarray, s: np.ndarray, t: float) -> dict[str, float]:
    y = np.asarray(y).astype(bool)
    p = np.asarray(s) >= t
    tp = float((p & y).sum())
    return {
        "threshold": t,
        "accuracy": float((p == y).mean()) if len(y) else float("nan"),
        "precision": tp / max(float(p.sum()), 1.0),
        "recall": tp / max(float(y.sum()), 1.0),
        "false_positive_rate": float((p & ~y).sum()) / max(float((~y).sum()), 1.0),
    }


def train_dense_model(
    dataset_root: str | Path,
    out_path: str | Path,
    *,
    val_fleeces: Sequence[str] | None = None,
    k: int = 5,
    seed: int = 0,
    epochs: int = 200,
    lr: float = 1e-4,
    batch: int = 250,
    hidden: tuple[int, ...] = (64, 64),
    bin_size: int = 8,
    residual_scale: float = RESIDUAL_SCALE,
    max_points: int = 2000,
    noisy_fraction: float = 0.3,
    displacement: tuple[float, float] = DEFAULT_DISPLACEMENT,
    hard_fraction: float = 0.5,
    hard_radius: tuple[float, float] = DEFAULT_HARD_RADIUS,
    leave_one_out: bool = False,
    members: int = 3,
    truth: str = "markers",
    command: str | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelArg = None,
) -> dict[str, Any]:
    """Build the training set of a dataset, validate by fleece, train the final model.

    Every model (the validation run's, each left-out fleece's and the final one) is
    an ensemble of ``members`` MLPs (3 by default, as shipped) trained on the same
    samples with seeds ``seed, seed + 1, ...``
    (:class:`woolview.dense.model.MLPEnsemble`; ``members=1``: one MLP); the AUCs
    are the ensemble's.

    1. :func:`build_training_set` on every pair with marker images;
    2. a run holding out ``val_fleeces`` (default: the last fifth of the
       fleeces) gives the held-out AUC and the ROC curve;
    3. with ``leave_one_out``, one model per fleece trained on all the others
       (``<stem>_without_<fleece>.npz``), so that each fleece can be scored by
       a classifier that never saw it (``woolview eval --held-out-models``);
    4. the final model is trained on all fleeces and saved to ``out_path``.

    Writes ``out_path`` (the model, ``.npz``), ``<stem>.json`` (metrics and
    training metadata) and ``<stem>_roc.png`` (ROC of the held-out run) next to
    it; every file is written atomically.

    Returns
    -------
    dict
        The metrics written to the JSON file.
    """
    from ..io.dataset import discover_dataset

    t0 = time.perf_counter()
    out_path = Path(out_path)
    if truth not in TRUTHS:
        raise WoolviewError(f"unknown truth {truth!r}; choose from {', '.join(TRUTHS)}")
    if out_path.suffix != ".npz":
        raise WoolviewError(f"dense model files end in .npz, not {out_path.suffix or 'nothing'}: "
                            f"{out_path}")
    pairs = discover_dataset(dataset_root)
    skipped: list[dict[str, str]] = []
    def sub(stage: str) -> ProgressCallback | None:
        if progress is None:
            return None
        return lambda _stage, f: progress(stage, f)

    X, y, groups, kinds = build_training_set(
        pairs, k=k, seed=seed, bin_size=bin_size, residual_scale=residual_scale,
        max_points=max_points, noisy_fraction=noisy_fraction, displacement=displacement,
        hard_fraction=hard_fraction, hard_radius=hard_radius, return_kinds=True,
        skipped=skipped, truth=truth, progress=sub("training-set"),
        cancel=cancel,
    )
    t_data = time.perf_counter() - t0
    common = dict(epochs=epochs, lr=lr, batch=batch, seed=seed, hidden=hidden,
                  members=members, cancel=cancel)
    _, hist = _train_classifier(X, y, groups, val_fleeces=val_fleeces,
                                progress=sub("train-heldout"), **common)
    roc_path = out_path.with_name(out_path.stem + "_roc.png")
    auc = roc_curve_plot(hist["val_y"], hist["val_scores"], roc_path,
                         title=f"held out: {', '.join(hist['val_fleeces'])}")
    vk = kinds[np.isin(groups, hist["val_fleeces"])]
    vs = hist["val_scores"]
    by_kind = {
        name: float((vs[vk == kd] >= 0.75).mean()) if (vk == kd).any() else float("nan")
        for name, kd in (("inlier", KIND_INLIER), ("noisy_inlier", KIND_NOISY),
                         ("outlier", KIND_OUTLIER))
    }
    meta = {
        "k": k, "bin_size": bin_size, "residual_scale": residual_scale,
        "features": "e_sift + residual / (residual + distance + residual_scale), nearest first",
        "trim": 1, "n_samples": int(len(y)),
        "seed": seed, "epochs": epochs, "lr": lr, "batch": batch,
        "heldout_fleeces": hist["val_fleeces"], "heldout_auc": auc,
    }
    fleeces = sorted(set(groups.tolist()))
    held_out_models: dict[str, Any] = {}
    if leave_one_out:
        for g in fleeces:
            check_cancel(cancel)
            model, h = _train_classifier(X, y, groups, val_fleeces=[g],
                                         progress=sub(f"without-{g}"), **common)
            path = held_out_model_path(out_path, g)
            model.meta = {**meta, **model.meta, "trained_on": h["train_fleeces"],
                          "heldout_fleeces": [g], "heldout_auc": h["val_auc"]}
            save_weights(path, model)
            held_out_models[g] = {"model": path.name, "auc": h["val_auc"],
                                  **({"member_aucs": h["member_aucs"]}
                                     if "member_aucs" in h else {})}
    final, fhist = _train_classifier(X, y, groups, val_fleeces=[],
                                     progress=sub("train-final"), **common)
    final.meta = {**meta, **final.meta, "trained_on": fleeces}
    save_weights(out_path, final)
    metrics: dict[str, Any] = {
        "model": out_path.name,
        "command": command,
        "dataset_pairs": [p.name for p in pairs],
        "samples": {
            "total": int(len(y)),
            "inlier": int((kinds == KIND_INLIER).sum()),
            "noisy_inlier": int((kinds == KIND_NOISY).sum()),
            "outlier": int((kinds == KIND_OUTLIER).sum()),
            "per_fleece": {g: int((groups == g).sum()) for g in sorted(set(groups.tolist()))},
        },
        "generator": {
            "k": k, "seed": seed, "bin_size": bin_size, "residual_scale": residual_scale,
            "max_points_per_pair": max_points, "noisy_fraction": noisy_fraction,
            "displacement_px": list(displacement), "hard_fraction": hard_fraction,
            "hard_radius_px": list(hard_radius), "truth": truth,
        },
        "training": {"epochs": epochs, "lr": lr, "batch": batch, "hidden": list(hidden),
                     "optimizer": "Adam", "loss": "cross-entropy", "seed": seed,
                     "members": members},
        "validation": {
            "train_fleeces": hist["train_fleeces"], "heldout_fleeces": hist["val_fleeces"],
            "n_train": hist["n_train"], "n_heldout": hist["n_val"], "auc": auc,
            "at_0.5": _accuracy(hist["val_y"], vs, 0.5),
            "at_0.75": _accuracy(hist["val_y"], vs, 0.75),
            "accepted_at_0.75_by_kind": by_kind,
            "final_train_loss": hist["train_loss"][-1] if hist["train_loss"] else None,
            "final_val_loss": hist["val_loss"][-1] if hist["val_loss"] else None,
            "roc_png": roc_path.name,
            **({"member_aucs": hist["member_aucs"]} if "member_aucs" in hist else {}),
        },
        "final_model": {"train_fleeces": fhist["train_fleeces"], "n_train": fhist["n_train"],
                        "final_train_loss": fhist["train_loss"][-1]},
        "seconds": {"training_set": round(t_data, 2),
                    "train_heldout": round(hist["seconds"], 2),
                    "train_final": round(fhist["seconds"], 2),
                    "total": round(time.perf_counter() - t0, 2)},
    }
    if held_out_models:
        aucs = [m["auc"] for m in held_out_models.values()]
        metrics["leave_one_fleece_out"] = {**held_out_models, "mean_auc": float(np.mean(aucs))}
    if skipped:
        metrics["skipped_pairs"] = skipped
    atomic_write_json(out_path.with_suffix(".json"), metrics)
    return metrics

