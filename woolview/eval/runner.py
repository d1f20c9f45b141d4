"""Run several methods on every pair of a dataset and score them against the markers."""

from __future__ import annotations

import csv
import functools
import io
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..core.errors import Cancelled, WoolviewError
from ..core.progress import CancelArg
from ..core.types import ImagePair
from ..core.errors import ConfigError
from ..dense.model import classifier_card, held_out_model_path
from ..executor import Executor, SerialExecutor, current_cancel, failure_message
from ..io.dataset import DatasetPair
from ..markers.match import MarkerCorrespondences
from ..markers.truth import load_marker_truths
from ..segment import edge_distance
from ..refine.confidence import LOW_CONFIDENCE
from . import bootstrap
from .markers_error import (
    EDGE_BAND_PX,
    FAR_MOVED_PX,
    MISS_PX,
    MOVED_PX,
    MarkerErrors,
    confidence_split,
    marker_errors,
    shortfall,
    summarise,
)
from .methods import MaskCache, method_config, run_method, validate_spec
from .metrics import error_stats


@dataclass
class PairRun:
    """One method on one pair."""

    pair: str
    method: str
    ok: bool
    seconds: float
    error: str | None = None
    n_matches: int | None = None
    n_putative: int | None = None
    n_edge_matches: int | None = None
    markers: MarkerErrors | None = None
    markers_unmarked: MarkerErrors | None = None
    """Scored against the marker truth moved onto the unmarked photos
    (:mod:`woolview.markers.unmarked`), where the pair has one."""
    matches_after_xy: np.ndarray | None = None
    matches_before_xy: np.ndarray | None = None
    matches_origin: np.ndarray | None = None
    matches_near_edge: np.ndarray | None = None
    timings: dict[str, float] = field(default_factory=dict)


@dataclass
class Evaluation:
    """All runs of an evaluation, plus each pair's ground truth."""

    methods: list[str]
    runs: list[PairRun]
    ground_truth: dict[str, object]
    pairs: dict[str, DatasetPair]
    unmarked_truth: dict[str, object] = field(default_factory=dict)
    """Per pair, the marker truth moved onto the unmarked photos."""
    unmarked_shifts: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Per pair, how far the markers moved: see :func:`marker_truth_task`."""
    classifiers: dict[str, dict[str, dict]] = field(default_factory=dict)
    """Per method that densifies and per fleece, the dense classifier that scored it
    (:func:`dense_classifiers`)."""

    @property
    def has_unmarked(self) -> bool:
        """Every scored run also has a score against the truth on the unmarked photos."""
        scored = [r for r in self.runs if r.ok and r.markers is not None]
        return bool(scored) and all(r.markers_unmarked is not None for r in scored)

    def on_unmarked_photos(self) -> "Evaluation":
        """The same runs scored against the marker truth moved onto the unmarked photos."""
        if not self.has_unmarked:
            raise ValueError("not every run has a score against the truth on the unmarked photos")
        runs = [replace(r, markers=r.markers_unmarked, markers_unmarked=None) for r in self.runs]
        return Evaluation(self.methods, runs, dict(self.unmarked_truth), self.pairs)

    def by_method(self, method: str) -> list[PairRun]:
        return [r for r in self.runs if r.method == method]

    def pooled(self, method: str) -> dict[str, float]:
        runs = self.by_method(method)
        ok = [r for r in runs if r.ok and r.markers is not None]
        out = summarise([r.markers for r in ok])
        out["pairs"] = len(runs)
        out["failed"] = len(runs) - len(ok)
        out["median_seconds"] = float(np.median([r.seconds for r in ok])) if ok else float("nan")
        moved = [r.markers.error[r.markers.moved] for r in ok]
        if len(moved) >= 2:  # how sure: the pairs drawn again (woolview.eval.bootstrap)
            for q, key in ((50.0, "moved_median_interval_px"), (90.0, "moved_p90_interval_px")):
                out[key] = list(bootstrap.pair_bootstrap(moved, q))
        for key, attr in (("median_matches", "n_matches"), ("median_edge_matches", "n_edge_matches")):
            vals = [getattr(r, attr) for r in ok if getattr(r, attr) is not None]
            out[key] = float(np.median(vals)) if vals else float("nan")
        return out


ProgressFn = Callable[[str, float], None]


EDGE_PX = 50.0
"""A match is "near the edge" when its after point is this close to the after-fleece border."""


def near_edge(after_xy: np.ndarray, after_mask: np.ndarray | None, within: float = EDGE_PX, *,
              dist: np.ndarray | None = None) -> np.ndarray:
    """Whether each after point lies on the after fleece within ``within`` px of its edge
    (``dist``: ``edge_distance(after_mask)``, where the caller has it already)."""
    dist = edge_distance(after_mask) if dist is None else dist
    xy = np.round(np.asarray(after_xy, np.float64)).astype(int).reshape(-1, 2)
    h, w = dist.shape
    ok = (xy[:, 0] >= 0) & (xy[:, 0] < w) & (xy[:, 1] >= 0) & (xy[:, 1] < h)
    out = np.zeros(len(xy), bool)
    d = dist[xy[ok, 1], xy[ok, 0]]
    out[ok] = (d > 0) & (d <= within)
    return out


def edge_match_count(matches, after_mask: np.ndarray, within: float = EDGE_PX) -> int | None:
    """How many matches have their after point within ``within`` px of the after-fleece edge."""
    if matches is None:
        return None
    return int(near_edge(matches.after_xy, after_mask, within).sum())


@dataclass(frozen=True)
class MethodJob:
    """One (pair, method) task of :func:`evaluate`: paths and small arrays only, so it
    travels to a worker; the worker reads the photos."""

    pair: DatasetPair
    method: str
    truth: MarkerCorrespondences
    dense_model: Path | None = None
    on_output: Callable[[DatasetPair, object], None] | None = None
    """Only with an in-process executor: the full output never leaves a worker."""
    unmarked: MarkerCorrespondences | None = None
    """The truth moved onto the unmarked photos, when the pair has one."""


def marker_truth_task(dp: DatasetPair) -> dict[str, object]:
    """The marker ground truth of one pair (an executor task, run once per pair).

    Returns
    -------
    ``{"truth": MarkerCorrespondences, "unmarked": MarkerCorrespondences or None,
    "shifts": dict}``, or ``{"error": message}`` when the pair's photos or marker
    photos cannot be used. ``unmarked`` is the truth moved onto the unmarked photos
    (None when a marker photo differs in size from its unmarked photo); ``shifts``
    says how many markers it holds (``kept`` of ``of``) and how far they moved
    (``before_median_px``, ``after_median_px``, ``truth_change_median_px``: how much
    the true displacement changed, over the kept markers seen after), and
    ``moved_truth_change_px``, that change at each kept marker that moved more than
    :data:`MOVED_PX` as found: what a map exact on the unmarked photos would miss that
    marker by as found (:func:`unmarked_markdown`).
    """
    try:
        pair, _ = _loaded_pair(dp, _mtimes(dp))
        truth, on_unmarked = load_marker_truths(dp, (pair.before, pair.after),
                                                cancel=current_cancel())
    except WoolviewError as exc:
        return {"error": str(exc)}
    if on_unmarked is None:
        return {"truth": truth, "unmarked": None, "shifts": {}}
    moved, kept = on_unmarked
    seen = ~moved.removed
    b0, a0 = truth.before_xy[kept], truth.after_xy[kept]
    change = np.linalg.norm((moved.after_xy - moved.before_xy) - (a0 - b0), axis=1)[seen]
    moved_as_found = np.linalg.norm(a0 - b0, axis=1)[seen] > MOVED_PX
    shifts = {
        "of": len(truth), "kept": int(kept.sum()),
        "before_median_px": _median(np.linalg.norm(moved.before_xy - b0, axis=1)),
        "after_median_px": _median(np.linalg.norm(moved.after_xy - a0, axis=1)[seen]),
        "truth_change_median_px": _median(change),
        "moved_truth_change_px": change[moved_as_found],
    }
    return {"truth": truth, "unmarked": moved, "shifts": shifts}


def _median(v: np.ndarray) -> float:
    return float(np.median(v)) if len(v) else float("nan")


def method_task(job: MethodJob) -> PairRun:
    """One method on one pair, scored against the pair's marker truth (an executor task).

    A failing method is a failed :class:`PairRun`, not an exception; a cancel raises.
    """
    dp, m = job.pair, job.method
    t = time.perf_counter()
    try:
        pair, masks = _loaded_pair(dp, _mtimes(dp))
        out = run_method(m, pair, masks, cancel=current_cancel(), dense_model=job.dense_model)
    except Cancelled:
        raise
    except Exception as exc:  # recorded per pair: one failure must not end the run
        return PairRun(dp.name, m, False, time.perf_counter() - t, error=failure_message(exc))
    if job.on_output is not None:
        job.on_output(dp, out)
    mt = out.matches
    dist = edge_distance(out.after_mask)  # once for the matches and both truths
    edge = None if mt is None else near_edge(mt.after_xy, out.after_mask, dist=dist)
    return PairRun(
        dp.name, m, True, out.seconds,
        n_matches=len(mt) if mt is not None else None,
        n_putative=out.putative,
        n_edge_matches=None if edge is None else int(edge.sum()),
        markers=marker_errors(out.map_x, out.map_y, out.removed, job.truth,
                              confidence=out.confidence, after_edge=dist),
        markers_unmarked=None if job.unmarked is None else marker_errors(
            out.map_x, out.map_y, out.removed, job.unmarked, confidence=out.confidence,
            after_edge=dist),
        matches_before_xy=None if mt is None else mt.before_xy,
        matches_after_xy=None if mt is None else mt.after_xy,
        matches_origin=None if mt is None else mt.origin,
        matches_near_edge=edge,
        timings=out.timings,
    )


def _travelling(dp: DatasetPair) -> DatasetPair:
    """The pair with absolute paths, for a worker that has a working directory of its own."""
    return replace(dp, **{k: None if getattr(dp, k) is None else Path(getattr(dp, k)).absolute()
                          for k in ("before", "after", "before_markers", "after_markers")})


def _mtimes(dp: DatasetPair) -> tuple[int, int]:
    return tuple(p.stat().st_mtime_ns if p is not None and p.exists() else -1
                 for p in (dp.before, dp.after))  # type: ignore[return-value]


@functools.lru_cache(maxsize=1)
def _loaded_pair(dp: DatasetPair, mtimes: tuple[int, int]) -> tuple[ImagePair, MaskCache]:
    """The photos and shared fleece masks of the pair a process works on (its methods
    come one after another): loaded and segmented once, one pair held at a time."""
    pair = dp.load()
    return pair, MaskCache(pair)


def evaluate(
    pairs: list[DatasetPair],
    methods: list[str],
    *,
    progress: ProgressFn | None = None,
    cancel: CancelArg = None,
    on_output: Callable[[DatasetPair, object], None] | None = None,
    held_out_models: str | Path | None = None,
    executor: Executor | None = None,
) -> Evaluation:
    """Run every method on every pair; a failing method on one pair is recorded, not fatal.

    The pairs' marker truths are one task per pair (:func:`marker_truth_task`), then
    every (pair, method) is one task (:func:`method_task`) on ``executor``; the runs
    come back in the order of ``pairs`` x ``methods`` whatever order the tasks end in,
    so any executor gives the serial run's results.

    Parameters
    ----------
    pairs : dataset pairs with marker images
    methods : method specs (see :mod:`woolview.eval.methods`)
    held_out_models : path, optional
        A dense model trained with ``--leave-one-out``: methods that densify use,
        for each pair, the model trained without the pair's fleece
        (:func:`woolview.dense.held_out_model_path`), so that no fleece is scored
        by a classifier that saw it. Every such model must exist.
    progress : callable(label, fraction), optional
        Called after each (pair, method) with its ``"pair method"`` label, and with
        ``"done", 1.0`` at the end.
    cancel : CancelToken or callable, optional
        Checked between tasks (and inside them in this process); raises ``Cancelled``.
    on_output : callable(pair, MethodOutput), optional
        Sees each method's full output (dense maps) before it is dropped; needs an
        in-process executor.
    executor : Executor, optional
        Where the tasks run (default :class:`~woolview.executor.SerialExecutor`).
    """
    for m in methods:
        validate_spec(m)
    executor = executor or SerialExecutor()
    if on_output is not None and not executor.in_process:
        raise ValueError("on_output sees full method outputs, which stay on the workers: "
                         "use an in-process executor (SerialExecutor) with it")
    models: dict[str, Path] = {}
    if held_out_models is not None:
        models = {dp.fleece: held_out_model_path(held_out_models, dp.fleece).absolute()
                  for dp in pairs}
        missing = sorted({str(p) for p in models.values() if not p.is_file()})
        if missing:
            raise WoolviewError(f"held-out dense model(s) not found: {', '.join(missing)} "
                                "(train them with woolview train-dense --leave-one-out)")
    runs: dict[tuple[str, str], PairRun] = {}
    truths: dict[str, object] = {}
    unmarked: dict[str, object] = {}
    shifts: dict[str, dict[str, Any]] = {}
    total = max(1, len(pairs) * len(methods))
    try:
        sent = pairs if executor.in_process else [_travelling(dp) for dp in pairs]
        for dp, got in executor.map_unordered(marker_truth_task, sent, cancel=cancel,
                                              label=lambda dp: dp.name):
            error = failure_message(got) if isinstance(got, BaseException) else got.get("error")
            if error is not None:
                for m in methods:
                    runs[(dp.name, m)] = PairRun(dp.name, m, False, 0.0, error=f"input: {error}")
            else:
                truths[dp.name] = got["truth"]
                if got.get("unmarked") is not None:
                    unmarked[dp.name] = got["unmarked"]
                    shifts[dp.name] = got["shifts"]
        jobs = [MethodJob(dp, m, truths[dp.name], models.get(dp.fleece),
                          on_output if executor.in_process else None, unmarked.get(dp.name))
                for dp in sent if dp.name in truths for m in methods]
        for job, got in executor.map_unordered(method_task, jobs, cancel=cancel,
                                               label=lambda j: f"{j.pair.name} {j.method}"):
            if isinstance(got, BaseException):
                got = PairRun(job.pair.name, job.method, False, 0.0, error=failure_message(got))
            runs[(job.pair.name, job.method)] = got
            if progress:
                progress(f"{job.pair.name} {job.method}", len(runs) / total)
    finally:
        if executor.in_process:
            _loaded_pair.cache_clear()  # the last pair's photos are not kept after the run
    if progress:
        progress("done", 1.0)
    return Evaluation(list(methods), [runs[(dp.name, m)] for dp in pairs for m in methods],
                      {dp.name: truths[dp.name] for dp in pairs if dp.name in truths},
                      {p.name: p for p in pairs},
                      {dp.name: unmarked[dp.name] for dp in pairs if dp.name in unmarked},
                      {dp.name: shifts[dp.name] for dp in pairs if dp.name in shifts},
                      dense_classifiers(pairs, methods, held_out_models))


def dense_classifiers(pairs: list[DatasetPair], methods: list[str],
                      held_out_models: str | Path | None = None) -> dict[str, dict[str, dict]]:
    """Per method that densifies and per fleece of ``pairs``, the classifier that scores
    it: :func:`woolview.dense.classifier_card` of the fleece's held-out model, else of the
    method's ``dense.model_path`` (the shipped one when unset), with ``saw_fleece`` where
    the model's metadata says it was trained on that fleece. A model that cannot be read
    gives its ``error`` (its runs fail with it)."""
    out: dict[str, dict[str, dict]] = {}
    fleeces = sorted({dp.fleece for dp in pairs})
    for m in methods:
        cfg = method_config(m)
        if cfg is None or not cfg.densify:
            continue
        out[m] = {}
        for fleece in fleeces:
            path = (held_out_model_path(held_out_models, fleece) if held_out_models is not None
                    else cfg.dense.model_path)
            try:
                card = classifier_card(path)
            except ConfigError as exc:
                out[m][fleece] = {"model": "shipped" if path is None else Path(path).name,
                                  "error": str(exc)}
                continue
            trained = card["trained_on"]
            out[m][fleece] = {**card, "saw_fleece": None if trained is None else fleece in trained}
    return out


def classifiers_markdown(evaluation: Evaluation) -> str:
    """The dense classifiers that scored each fleece, and which fleeces one of them saw
    in training (empty where no method densifies)."""
    if not evaluation.classifiers:
        return ""
    lines = ["### Dense classifiers", "",
             "| method | fleece | classifier | MLPs | trained on | its training's held-out AUC |",
             "| --- | --- | --- | --- | --- | --- |"]
    seen: list[str] = []
    for m, cards in evaluation.classifiers.items():
        for fleece, c in cards.items():
            if "error" in c:
                lines.append(f"| {m} | {fleece} | {c['model']} | unreadable: "
                             f"{' '.join(c['error'].split())} | | |")
                continue
            trained = ", ".join(c["trained_on"]) if c["trained_on"] else "(not recorded)"
            auc = "" if c["heldout_auc"] is None else f"{c['heldout_auc']:.4f}"
            if auc and c.get("heldout_fleeces"):
                auc += f" on {', '.join(c['heldout_fleeces'])}"
            lines.append(f"| {m} | {fleece} | {c['model']} | {c['members']} | {trained} | {auc} |")
            if c.get("saw_fleece"):
                seen.append(f"{m} on {fleece}")
    if seen:
        lines += ["", f"Not held out: {'; '.join(seen)} scored by a classifier trained on "
                  "that fleece (`--held-out-models` scores each fleece with one trained "
                  "without it)."]
    return "\n".join(lines) + "\n"


CSV_FIELDS = [
    "pair", "method", "ok", "error", "seconds", "n_matches", "n_putative", "n_edge_matches",
    "n", "mean_px",
    "median_px", "p90_px", "moved_n", "moved_mean_px", "moved_median_px", "moved_p90_px",
    "mean_mm", "median_mm", "p90_mm", "moved_mean_mm", "moved_median_mm", "moved_p90_mm",
    "undefined", "removed_markers", "removed_precision", "removed_recall",
    "edge_n", "edge_mean_px", "edge_median_px", "edge_p90_px", "edge_moved_n",
    "edge_moved_mean_px", "edge_moved_median_px", "edge_moved_p90_px",
    "far_n", "far_mean_px", "far_median_px", "far_p90_px",
    "moved_low_conf_n", "moved_low_conf_median_px", "moved_high_conf_n",
    "moved_high_conf_median_px",
]
"""``moved_low_conf_*`` / ``moved_high_conf_*``: the moved markers where the
registration's confidence at the before marker is below / at least
:data:`~woolview.refine.confidence.LOW_CONFIDENCE` (empty for methods without one)."""

MARKER_CSV_FIELDS = ["pair", "method", "before_x", "before_y", "after_x", "after_y",
                     "predicted_x", "predicted_y", "error_px", "displacement_px", "moved",
                     "edge_distance_px", "confidence"]


def results_csv(evaluation: Evaluation) -> str:
    """One row per pair and method."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS, extrasaction="ignore")
    w.writeheader()
    for r in evaluation.runs:
        row: dict[str, object] = {
            "pair": r.pair, "method": r.method, "ok": r.ok, "error": r.error or "",
            "seconds": round(r.seconds, 4), "n_matches": "" if r.n_matches is None else r.n_matches,
            "n_putative": "" if r.n_putative is None else r.n_putative,
            "n_edge_matches": "" if r.n_edge_matches is None else r.n_edge_matches,
        }
        if r.markers is not None:
            row.update({k: _fmt(v) for k, v in summarise([r.markers]).items()})
            if r.markers.confidence is not None:
                split = confidence_split([r.markers], LOW_CONFIDENCE)
                row.update({f"moved_{k.replace('_', '_conf_', 1)}": _fmt(v)
                            for k, v in split.items() if k.endswith(("_n", "median_px"))})
        w.writerow(row)
    return buf.getvalue()


def markers_csv(evaluation: Evaluation) -> str:
    """One row per scored marker, pair and method: positions, error, true displacement,
    distance to the after-fleece edge and the registration's confidence at the before
    marker (empty where the method has none)."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(MARKER_CSV_FIELDS)
    for r in evaluation.runs:
        e = r.markers
        if not r.ok or e is None:
            continue
        for i in range(len(e.error)):
            edge = "" if e.edge_distance is None else _fmt(float(e.edge_distance[i]))
            conf = "" if e.confidence is None else _fmt(float(e.confidence[i]))
            w.writerow([r.pair, r.method, *(_fmt(float(v)) for v in (
                *e.before_xy[i], *e.after_xy[i], *e.predicted[i], e.error[i], e.displacement[i])),
                bool(e.moved[i]), edge, conf])
    return buf.getvalue()


def confidence_markdown(evaluation: Evaluation, low: float | None = None) -> list[str]:
    """Lines comparing the moved-marker error where the registration's confidence is
    below ``low`` (default :data:`~woolview.refine.confidence.LOW_CONFIDENCE`) with the
    others, per method that has a confidence map; none when no method has one."""
    low = LOW_CONFIDENCE if low is None else low
    lines = []
    for m in evaluation.methods:
        errs = [r.markers for r in evaluation.by_method(m)
                if r.ok and r.markers is not None and r.markers.confidence is not None]
        if not errs:
            continue
        s = confidence_split(errs, low)
        ratio = s["low_median_px"] / s["high_median_px"] if s["high_median_px"] else np.nan
        lines.append(
            f"- {m}: moved markers where the confidence < {low:g}: {s['low_n']}, median "
            f"{_px(s['low_median_px'])} px, mean {_px(s['low_mean_px'])} px; the others: "
            f"{s['high_n']}, median {_px(s['high_median_px'])} px, mean "
            f"{_px(s['high_mean_px'])} px (median ratio {_px(ratio)}).")
    if lines:
        lines = ["### Registration confidence at the moved markers", "", *lines, ""]
    return lines


def shortfall_markdown(evaluation: Evaluation) -> list[str]:
    """Lines on how the moved markers' errors lie along and across their true
    displacement (:func:`~woolview.eval.markers_error.shortfall`), per method."""
    rows = []
    for m in evaluation.methods:
        errs = [r.markers for r in evaluation.by_method(m) if r.ok and r.markers is not None]
        s = shortfall(errs)
        if not s["n"]:
            continue
        rows.append(
            f"| {m} | {s['n']} | {_px(s['along_median_px'])} | {_px(s['across_median_px'])} | "
            f"{_ratio(s['reach_median'])} | {s['miss_n']} | {_px(s['miss_along_median_px'])} | "
            f"{_px(s['miss_across_median_px'])} | {_ratio(s['miss_reach_median'])} | "
            f"{_pct(s['miss_short_fraction'])} |")
    if not rows:
        return []
    return [
        "### Where the moved markers' errors point",
        "",
        f"| method | moved | along median px | across median px | reach | misses (> {MISS_PX:.0f} px) "
        "| their along px | their across px | their reach | fell short |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        *rows,
        "",
        "Each error is split along the marker's true displacement (negative: the map stopped "
        "short of where the wool went) and across it; reach: the predicted displacement along "
        "the true one over its length (1: all the way); fell short: the misses whose shortfall "
        "exceeds their sideways error.",
        "",
    ]


def _ratio(v: float) -> str:
    return "" if not np.isfinite(v) else f"{v:.2f}"


def _fmt(v: float) -> object:
    if isinstance(v, float):
        return "" if np.isnan(v) else round(v, 3)
    return v


def summary_markdown(evaluation: Evaluation, title: str = "Marker error, pooled over all pairs") -> str:
    """The pooled table per method (px; mm in brackets for the moved markers)."""
    lines = [
        f"## {title}",
        "",
        "| method | pairs (failed) | markers | unscored | mean px | median px | p90 px | moved "
        "| moved mean px | moved median px | moved p90 px | moved median mm "
        f"| moved > {FAR_MOVED_PX:.0f} px | their median px | their p90 px | removed P / R "
        "| matches | edge matches | s/pair |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- "
        "| --- | --- | --- | --- |",
    ]
    for m in evaluation.methods:
        s = evaluation.pooled(m)
        lines.append(
            f"| {m} | {s['pairs']} ({s['failed']}) | {s['n']} | {s['undefined']} | "
            f"{s['mean_px']:.1f} | "
            f"{s['median_px']:.1f} | {s['p90_px']:.1f} | {s['moved_n']} | {s['moved_mean_px']:.1f} | "
            f"{s['moved_median_px']:.1f} | {s['moved_p90_px']:.1f} | {s['moved_median_mm']:.1f} | "
            f"{s['far_n']} | {_px(s['far_median_px'])} | {_px(s['far_p90_px'])} | "
            f"{_pct(s['removed_precision'])} / {_pct(s['removed_recall'])} | "
            f"{_num(s['median_matches'])} | {_num(s['median_edge_matches'])} | "
            f"{s['median_seconds']:.2f} |"
        )
    lines += [
        "",
        f"### Markers within {EDGE_BAND_PX:.0f} px of the after-fleece edge",
        "",
        "| method | edge markers | edge mean px | edge median px | edge p90 px | edge moved "
        "| edge moved mean px | edge moved median px | edge moved p90 px | elsewhere median px "
        "| elsewhere p90 px |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for m in evaluation.methods:
        s = evaluation.pooled(m)
        far = _elsewhere(evaluation, m)
        lines.append(
            f"| {m} | {s['edge_n']} | {s['edge_mean_px']:.1f} | {s['edge_median_px']:.1f} | "
            f"{s['edge_p90_px']:.1f} | {s['edge_moved_n']} | {s['edge_moved_mean_px']:.1f} | "
            f"{s['edge_moved_median_px']:.1f} | {s['edge_moved_p90_px']:.1f} | "
            f"{far['median']:.1f} | {far['p90']:.1f} |")
    lines += ["", *confidence_markdown(evaluation), *shortfall_markdown(evaluation),
              *per_pair_markdown(evaluation),
              *intervals_markdown(evaluation)]
    failures = [r for r in evaluation.runs if not r.ok]
    if failures:
        lines += ["", "Failures:", ""]
        lines += [f"- {r.pair} {r.method}: {r.error}" for r in failures]
    lines += [
        "",
        "Moved markers: true displacement > 20 px. Errors are || map(before marker) - after "
        "marker ||; 0.54 mm/px. Markers: scored markers (seen before and after); unscored: "
        "markers of the ground truth where the method's map is undefined (outside its before "
        "fleece), left out of every figure. Pinning and unpinning the markers shifts the wool against the "
        "unmarked photos by ~5 px (median): that is the noise floor of these figures (the tables "
        "against the truth on the unmarked photos, where there are any, take it out). Removed P / R: precision / recall of the removed mask at the markers "
        "seen before and not after (a marker the after detection missed counts as removed "
        "too: on the shared pairs about half of them are still there, see "
        "benchmarks/removed_markers.py). Matches: median kept correspondences per pair; edge "
        "matches: those within 50 px of the after-fleece edge. Edge markers: scored markers "
        f"whose after position lies within {EDGE_BAND_PX:.0f} px of the after-fleece edge "
        "(edge moved: of them, those that moved > 20 px); elsewhere: the other scored markers. "
        f"Moved > {FAR_MOVED_PX:.0f} px: the markers whose wool moved farthest (the tail).",
    ]
    return "\n".join(lines) + "\n"


WORSE_PX = 2.0
"""A pair whose moved median is this much above the reference method's is flagged."""


def per_pair_markdown(evaluation: Evaluation) -> list[str]:
    """Moved median per pair and method, each against the first method (the reference).

    Lines of a markdown table: one row per pair, one column per method, then for each
    other method its largest per-pair rise of the moved median over the reference
    and the pairs where it is more than :data:`WORSE_PX` worse.
    """
    methods = evaluation.methods
    pairs = list(dict.fromkeys(r.pair for r in evaluation.runs))
    if len(pairs) < 2 and len(methods) < 2:
        return []
    med: dict[tuple[str, str], float] = {}
    for r in evaluation.runs:
        if r.ok and r.markers is not None:
            med[(r.pair, r.method)] = summarise([r.markers])["moved_median_px"]
    ref = methods[0]
    lines = [f"### Moved median per pair (px; change against {ref})", "",
             "| pair | " + " | ".join(methods) + " |",
             "| --- |" + " --- |" * len(methods)]
    for p in pairs:
        cells = []
        for m in methods:
            v = med.get((p, m), float("nan"))
            d = v - med.get((p, ref), float("nan"))
            flag = " (!)" if m != ref and d > WORSE_PX else ""
            cells.append(_px(v) if m == ref or np.isnan(d) else f"{_px(v)} ({d:+.1f}){flag}")
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    for m in methods[1:]:
        diffs = {p: med.get((p, m), np.nan) - med.get((p, ref), np.nan) for p in pairs}
        diffs = {p: d for p, d in diffs.items() if not np.isnan(d)}
        if not diffs:
            continue
        worst = max(diffs, key=diffs.get)
        bad = [p for p, d in diffs.items() if d > WORSE_PX]
        lines.append("")
        lines.append(f"{m} against {ref}: largest rise {diffs[worst]:+.1f} px ({worst}); "
                     f"pairs more than {WORSE_PX:.0f} px worse: {', '.join(bad) if bad else 'none'}.")
    lines += ["", f"(!): more than {WORSE_PX:.0f} px above {ref} on this pair's moved markers "
              f"(> {MOVED_PX:.0f} px). Pairs with no moved marker show nan."]
    return lines


def _moved_errors(evaluation: Evaluation, method: str) -> dict[str, np.ndarray]:
    """Per scored pair of ``method``, the errors of its moved markers."""
    return {r.pair: r.markers.error[r.markers.moved] for r in evaluation.by_method(method)
            if r.ok and r.markers is not None}


def intervals_markdown(evaluation: Evaluation) -> list[str]:
    """How sure the pooled moved median and p90 are (:mod:`woolview.eval.bootstrap`):
    per method, and each method's change against the first, the pairs drawn again."""
    methods = evaluation.methods
    per_method = {m: _moved_errors(evaluation, m) for m in methods}
    if max((len(v) for v in per_method.values()), default=0) < 2:
        return []
    ref = methods[0]
    level = f"{100 * bootstrap.LEVEL:.0f} %"
    lines = ["", f"### How sure the pooled figures are ({level} intervals, pairs drawn again)", "",
             "| method | pairs | moved median px | moved p90 px "
             f"| moved median change against {ref} px | moved p90 change against {ref} px |",
             "| --- | --- | --- | --- | --- | --- |"]
    for m in methods:
        errs = per_method[m]
        if not errs:
            continue
        pooled = evaluation.pooled(m)
        cells = [f"{_px(pooled[f'moved_{k}_px'])} "
                 f"{_span(pooled.get(f'moved_{k}_interval_px', _NO_SPAN))}"
                 for k in ("median", "p90")]
        common = [p for p in errs if p in per_method[ref]]
        for q in (50.0, 90.0):
            if m == ref or len(common) < 2:
                cells.append("-")
                continue
            key = "median" if q == 50 else "p90"
            change = (error_stats(np.concatenate([errs[p] for p in common]))[key]
                      - error_stats(np.concatenate([per_method[ref][p] for p in common]))[key])
            span = bootstrap.paired_difference([errs[p] for p in common],
                                               [per_method[ref][p] for p in common], q)
            cells.append(f"{change:+.1f} {_span(span, signed=True)}")
        lines.append(f"| {m} | {len(errs)} | " + " | ".join(cells) + " |")
    lines += ["", f"The pairs are drawn with replacement {bootstrap.DRAWS} times (seed 0), "
              f"each draw pooling the moved markers of as many pairs as there are; {level} of "
              "the draws' figures lie in the brackets. Whole pairs are drawn because the "
              "markers of a pair share its pins, photos and pull. A change is computed on the "
              "pairs both methods scored, the same pairs drawn for both; one whose bracket "
              "holds 0 is within what another choice of pairs would give. The brackets leave "
              "out the methods' own noise: a small change of a setting can move a pair's "
              "moved median by a pixel or more."]
    return lines


_NO_SPAN = (float("nan"), float("nan"))


def _span(bounds: tuple[float, float], signed: bool = False) -> str:
    fmt = "{:+.1f}" if signed else "{:.1f}"
    lo, hi = bounds
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return "[-]"
    return f"[{fmt.format(lo)}, {fmt.format(hi)}]"


def _px(v: float) -> str:
    return "-" if np.isnan(v) else f"{v:.1f}"


def _elsewhere(evaluation: Evaluation, method: str) -> dict[str, float]:
    """Error statistics of the scored markers farther than the edge band from the edge."""
    from .metrics import error_stats

    ok = [r.markers for r in evaluation.by_method(method)
          if r.ok and r.markers is not None and r.markers.edge_distance is not None]
    far = np.concatenate([e.error[~e.near_edge] for e in ok]) if ok else np.empty(0)
    return error_stats(far)


def unmarked_markdown(evaluation: Evaluation) -> list[str]:
    """Lines saying how far the markers moved onto the unmarked photos, per pair."""
    if not evaluation.unmarked_shifts:
        return []
    lines = [
        "### The marker truth moved onto the unmarked photos",
        "",
        "Each marker is moved by the optical flow of the wool around it from its marker photo "
        "to the unmarked photo the registration ran on (`woolview.markers.unmarked`); markers "
        "whose surroundings have too little consistent flow are left out.",
        "",
        "| pair | markers kept | before shift median px | after shift median px "
        "| change of the true displacement median px |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, s in evaluation.unmarked_shifts.items():
        lines.append(f"| {name} | {s['kept']} / {s['of']} | {_px(s['before_median_px'])} | "
                     f"{_px(s['after_median_px'])} | {_px(s['truth_change_median_px'])} |")
    changes = [np.asarray(s["moved_truth_change_px"], float)
               for s in evaluation.unmarked_shifts.values() if "moved_truth_change_px" in s]
    moved = np.concatenate(changes) if changes else np.empty(0)
    if len(moved):
        lines += [
            "",
            f"A map exact on the unmarked photos would miss each marker as found by the change "
            f"of its true displacement (to within the map's stretch over the before shift): "
            f"over the {len(moved)} kept markers that moved more than {MOVED_PX:.0f} px as "
            f"found, a median of {np.median(moved):.1f} px and a p90 of "
            f"{np.percentile(moved, 90):.1f} px: as far as the truth moved onto the unmarked "
            "photos is right, no registration of those photos can expect moved figures "
            "against the markers as found much below these.",
        ]
    return lines + [""]


def fleece_of(pair: str) -> str:
    """``"fleece03/01"`` -> ``"fleece03"``."""
    return pair.split("/", 1)[0]


def per_fleece_markdown(evaluation: Evaluation) -> str:
    """Moved-marker error and edge matches per fleece and method (pairs of a fleece pooled)."""
    fleeces = sorted({fleece_of(r.pair) for r in evaluation.runs})
    lines = [
        "## Per fleece",
        "",
        "| fleece | method | pairs | moved | moved median px | moved mean px | moved p90 px "
        "| all median px | matches | edge matches | edge markers | edge median px "
        f"| edge moved | edge moved median px | moved > {FAR_MOVED_PX:.0f} px | their median px |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- "
        "| --- | --- |",
    ]
    for f in fleeces:
        for m in evaluation.methods:
            ok = [r for r in evaluation.by_method(m)
                  if fleece_of(r.pair) == f and r.ok and r.markers is not None]
            if not ok:
                lines.append(f"| {f} | {m} | 0 |" + " - |" * 13)
                continue
            s = summarise([r.markers for r in ok])
            n_m = [r.n_matches for r in ok if r.n_matches is not None]
            n_e = [r.n_edge_matches for r in ok if r.n_edge_matches is not None]
            lines.append(
                f"| {f} | {m} | {len(ok)} | {s['moved_n']} | {s['moved_median_px']:.1f} | "
                f"{s['moved_mean_px']:.1f} | {s['moved_p90_px']:.1f} | {s['median_px']:.1f} | "
                f"{_num(float(np.median(n_m)) if n_m else np.nan)} | "
                f"{_num(float(np.median(n_e)) if n_e else np.nan)} | {s['edge_n']} | "
                f"{s['edge_median_px']:.1f} | {s['edge_moved_n']} | "
                f"{s['edge_moved_median_px']:.1f} | {s['far_n']} | {_px(s['far_median_px'])} |"
            )
    lines += ["", "Matches and edge matches: median over the fleece's pairs. Edge markers: "
              f"within {EDGE_BAND_PX:.0f} px of the after-fleece edge (moved: > 20 px)."]
    return "\n".join(lines) + "\n"


def origin_counts(run: PairRun) -> dict[str, tuple[int, int]]:
    """``{origin: (matches, of them near the after-fleece edge)}`` of one run."""
    if run.matches_origin is None:
        return {}
    edge = (run.matches_near_edge if run.matches_near_edge is not None
            else np.zeros(len(run.matches_origin), bool))
    return {str(o): (int((run.matches_origin == o).sum()),
                     int(((run.matches_origin == o) & edge).sum()))
            for o in dict.fromkeys(run.matches_origin.tolist())}


def _pct(v: float) -> str:
    return "-" if np.isnan(v) else f"{100 * v:.0f}%"


def _num(v: float) -> str:
    return "-" if np.isnan(v) else f"{v:.0f}"
