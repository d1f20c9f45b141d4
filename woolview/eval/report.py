"""Write an evaluation to a folder: results.csv, summary.md and the figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.atomic import atomic_write_json, atomic_write_text
from ..core.progress import CancelArg
from ..executor import Executor
from ..io.dataset import DatasetPair
from ..io.images import load_image
from ..segment import segment_fleece
from .ablations import ablation_methods
from .plots import added_matches_figure, correspondence_bars, marker_error_overlay, violin_plot
from .runner import (
    Evaluation,
    ProgressFn,
    classifiers_markdown,
    evaluate,
    markers_csv,
    per_fleece_markdown,
    results_csv,
    summary_markdown,
    unmarked_markdown,
)

OVERLAY_METHODS_MAX = 4


def write_evaluation(evaluation: Evaluation, out: str | Path, *, title: str,
                     overlays: bool = True, overlay_methods: list[str] | None = None) -> dict:
    """results.csv, markers.csv (one row per scored marker), summary.md, violin plots and
    per-pair marker overlays into ``out``; where every pair has a marker truth moved onto
    its unmarked photos, the same files scored against it (no overlays) into
    ``out/unmarked``, and its tables appended to summary.md."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "results.csv", results_csv(evaluation))
    atomic_write_text(out / "markers.csv", markers_csv(evaluation))
    md = summary_markdown(evaluation, title)
    if len({r.pair for r in evaluation.runs}) > 1:
        md += "\n" + per_fleece_markdown(evaluation)
    if evaluation.classifiers:
        md += "\n" + classifiers_markdown(evaluation)
    violin_plot(evaluation, out / "violin_moved.png", moved_only=True)
    violin_plot(evaluation, out / "violin_all.png", moved_only=False)
    if overlays:
        methods = overlay_methods or evaluation.methods[:OVERLAY_METHODS_MAX]
        (out / "overlays").mkdir(exist_ok=True)
        for name, dp in evaluation.pairs.items():
            if dp.after is None:
                continue
            after = load_image(dp.after)
            if name in evaluation.ground_truth:
                marker_error_overlay(after, evaluation, name, methods,
                                     out / "overlays" / f"{name.replace('/', '_')}.png")
            _added_matches_figures(evaluation, dp, after, out / "correspondences")
    pooled = {m: evaluation.pooled(m) for m in evaluation.methods}
    result = {"pooled": pooled}
    if evaluation.has_unmarked:
        sub = write_evaluation(evaluation.on_unmarked_photos(), out / "unmarked",
                               title=f"{title}, against the truth on the unmarked photos",
                               overlays=False)
        md += "\n" + "\n".join(unmarked_markdown(evaluation)) + "\n" + sub["summary"]
        result["pooled_unmarked"] = sub["pooled"]
    atomic_write_text(out / "summary.md", f"# {title}\n\n" + md.split("\n", 2)[2])
    atomic_write_json(out / "pooled.json", pooled)
    return {"summary": md, **result}


def _added_matches_figures(evaluation: Evaluation, dp: DatasetPair, after: np.ndarray,
                           folder: Path) -> list[Path]:
    """Fig. 4.10 for every run of a pair whose matches are not all sparse."""
    runs = [r for r in evaluation.runs if r.pair == dp.name and r.ok
            and r.matches_origin is not None and (r.matches_origin != "sparse").any()]
    if not runs or dp.before is None:
        return []
    before = load_image(dp.before)
    after_mask = segment_fleece(after)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for r in runs:
        safe = f"{dp.name}_{r.method}".replace("/", "_").replace(":", "_").replace("=", "-")
        written.append(added_matches_figure(before, after, r, folder / f"{safe}.png",
                                            after_mask=after_mask))
    return written


def detector_table(evaluation: Evaluation, labels: dict[str, str]) -> str:
    """Inliers, share near the edge and error per detector (thesis section 3.6.1)."""
    lines = ["| detector | kept matches (median) | near edge (median) | share near edge "
             "| moved median px | moved p90 px | s/pair |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for m in evaluation.methods:
        s = evaluation.pooled(m)
        share = s["median_edge_matches"] / s["median_matches"] if s["median_matches"] else np.nan
        lines.append(f"| {labels.get(m, m)} | {s['median_matches']:.0f} | {s['median_edge_matches']:.0f} "
                     f"| {100 * share:.1f}% | {s['moved_median_px']:.1f} | {s['moved_p90_px']:.1f} "
                     f"| {s['median_seconds']:.2f} |")
    return "\n".join(lines) + "\n"


def run_report(
    pairs: list[DatasetPair],
    methods: list[str],
    out: str | Path,
    *,
    ablations: list[str] = (),
    overlays: bool = True,
    synthetic_seeds: list[int] = (),
    held_out_models: str | Path | None = None,
    progress: ProgressFn | None = None,
    cancel: CancelArg = None,
    executor: Executor | None = None,
) -> dict:
    """The whole evaluation: the method comparison, the requested ablations and,
    for ``synthetic_seeds``, the same methods on generated pairs with exact truth.

    ``executor`` runs the pairs x methods of the comparison and of each ablation
    (:func:`~woolview.eval.runner.evaluate`; default: this process); the synthetic
    pairs, generated in memory, run here."""
    out = Path(out)
    sections = []
    main = evaluate(pairs, methods, progress=_sub(progress, "methods"), cancel=cancel,
                    held_out_models=held_out_models, executor=executor)
    res = write_evaluation(main, out, title="Methods, pooled over all pairs", overlays=overlays)
    sections.append(res["summary"])
    results = {"methods": res["pooled"]}
    if main.classifiers:
        results["dense_classifiers"] = main.classifiers
    if "pooled_unmarked" in res:
        results["methods_unmarked_photos"] = res["pooled_unmarked"]
    for name in ablations:
        labels = ablation_methods(name)
        ev = evaluate(pairs, list(labels), progress=_sub(progress, name), cancel=cancel,
                      executor=executor)
        sub = out / f"ablation_{name}"
        r = write_evaluation(ev, sub, title=f"Ablation: {name}", overlays=False)
        md = r["summary"].replace("| method |", "| variant |")
        for spec, label in labels.items():
            md = md.replace(f"| {spec} |", f"| {label} (`{spec}`) |")
        sections.append(md.replace(f"## Ablation: {name}", f"## Ablation: {name}"))
        if name == "detectors":
            table = detector_table(ev, labels)
            sections.append("### Detectors: correspondences\n\n" + table)
            atomic_write_text(sub / "detectors.md", table)
            counts = {labels[m]: [r.n_matches for r in ev.by_method(m) if r.ok] for m in labels}
            correspondence_bars(counts, sub / "correspondences.png")
            edge = {labels[m]: [r.n_edge_matches for r in ev.by_method(m) if r.ok] for m in labels}
            correspondence_bars(edge, sub / "edge_correspondences.png",
                                ylabel="kept matches within 50 px of the after-fleece edge",
                                title="Correspondences near the edge per detector")
        results[name] = r["pooled"]
    if synthetic_seeds:
        from .synthetic import evaluate_synthetic, synthetic_markdown

        rows = evaluate_synthetic(methods, list(synthetic_seeds), progress=_sub(progress, "synthetic"),
                                  cancel=cancel)
        sections.append(synthetic_markdown(rows))
        atomic_write_json(out / "synthetic.json", rows)
        results["synthetic"] = rows
    atomic_write_text(out / "summary.md", "# woolview evaluation\n\n" + "\n".join(sections))
    atomic_write_json(out / "pooled.json", results)
    return results


def _sub(progress: ProgressFn | None, label: str) -> ProgressFn | None:
    if progress is None:
        return None
    return lambda text, frac: progress(f"{label}: {text}", frac)
