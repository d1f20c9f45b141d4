"""Figures of an evaluation (matplotlib, drawn off-screen with the Agg canvas)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..core.atomic import atomic_write_bytes
from ..segment import edge_distance
from .runner import EDGE_PX, Evaluation, PairRun, origin_counts

NOISE_FLOOR_PX = 5.0
"""Median marker error explained by the markers themselves: pinning and unpinning them
shifts the wool against the unmarked photos (measured with optical flow between each
unmarked photo and its marker twin over the shared dataset: 4.8 px median)."""


def _save(fig: Figure, path: str | Path, dpi: int = 110) -> Path:
    import io

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)


def violin_plot(evaluation: Evaluation, path: str | Path, *, moved_only: bool = True,
                clip: float = 200.0) -> Path:
    """Distribution of marker error per method (thesis fig. 3.13), log-scaled."""
    data, labels = [], []
    for m in evaluation.methods:
        errs = [r.markers.error[r.markers.moved] if moved_only else r.markers.error
                for r in evaluation.by_method(m) if r.ok and r.markers is not None]
        e = np.concatenate(errs) if errs else np.empty(0)
        e = e[np.isfinite(e)]
        if len(e) >= 2:
            data.append(np.clip(e, 0.1, clip))
            labels.append(f"{m}\n(n={len(e)})")
    fig = Figure(figsize=(max(5.0, 1.3 * len(data) + 2), 4.5))
    ax = fig.add_subplot()
    if data:
        parts = ax.violinplot(data, showmedians=True, showextrema=False)
        for body in parts["bodies"]:
            body.set_alpha(0.55)
        for i, e in enumerate(data, start=1):
            ax.scatter(np.full(len(e), i) + np.random.default_rng(i).uniform(-0.08, 0.08, len(e)),
                       e, s=4, c="k", alpha=0.35, linewidths=0)
            ax.text(i, np.percentile(e, 90), f" p90 {np.percentile(e, 90):.0f}", fontsize=7,
                    va="bottom")
        ax.set_xticks(range(1, len(data) + 1), labels, fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("marker error (px, log scale)")
    ax.set_title("Moved markers (true displacement > 20 px)" if moved_only else "All markers")
    ax.axhline(NOISE_FLOOR_PX, color="grey", lw=0.8, ls="--")
    ax.text(0.55, NOISE_FLOOR_PX * 1.05, f"marker noise floor ~{NOISE_FLOOR_PX:.0f} px",
            fontsize=7, color="grey")
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


def marker_error_overlay(
    after_image: np.ndarray,
    evaluation: Evaluation,
    pair: str,
    methods: list[str],
    path: str | Path,
    *,
    vmax: float = 50.0,
) -> Path:
    """Target markers coloured by error, predicted positions as crosses (thesis fig. 4.9).

    One panel per method, on the after photo.
    """
    runs = {r.method: r for r in evaluation.runs if r.pair == pair}
    methods = [m for m in methods if m in runs]
    n = max(1, len(methods))
    cols = min(n, 2)
    rows = int(np.ceil(n / cols))
    h, w = after_image.shape[:2]
    fig = Figure(figsize=(8.0 * cols + 1.0, (8.0 * h / w + 0.45) * rows + 0.4), layout="constrained")
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    sc = ScalarMappable(Normalize(0, vmax), "jet")
    for k, m in enumerate(methods):
        ax = fig.add_subplot(rows, cols, k + 1)
        ax.imshow(after_image, interpolation="bilinear")
        r = runs[m]
        if r.ok and r.markers is not None:
            me = r.markers
            colours = sc.cmap(sc.norm(np.nan_to_num(me.error, nan=vmax)))
            ax.scatter(me.after_xy[:, 0], me.after_xy[:, 1], s=40, facecolors="none",
                       edgecolors=colours, linewidths=1.6)
            ok = np.isfinite(me.predicted[:, 0])
            ax.scatter(me.predicted[ok, 0], me.predicted[ok, 1], marker="x", s=18, c="white",
                       linewidths=1.0)
            ax.plot(np.stack([me.after_xy[ok, 0], me.predicted[ok, 0]]),
                    np.stack([me.after_xy[ok, 1], me.predicted[ok, 1]]), c="white", lw=0.5,
                    alpha=0.7)
            title = f"{m}: median {np.nanmedian(me.error):.1f} px"
            if me.moved.any():
                title += f", moved {np.nanmedian(me.error[me.moved]):.1f} px"
        else:
            title = f"{m}: failed"
        ax.set_title(title, fontsize=9)
        ax.set_axis_off()
    cb = fig.colorbar(sc, ax=fig.axes, shrink=0.8, pad=0.01, aspect=30)
    cb.set_label("marker error (px)")
    fig.suptitle(f"{pair}: target markers (circles, coloured by error) and predictions (x)",
                 fontsize=10)
    return _save(fig, path, dpi=100)


def correspondence_bars(counts: dict[str, list[float]], path: str | Path, *,
                        ylabel: str = "kept correspondences per pair",
                        title: str = "Correspondences per detector") -> Path:
    """Mean and spread of a count per detector over pairs (thesis fig. 3.4)."""
    names = list(counts)
    means = [float(np.mean(counts[n])) if counts[n] else 0.0 for n in names]
    stds = [float(np.std(counts[n])) if counts[n] else 0.0 for n in names]
    fig = Figure(figsize=(1.1 * len(names) + 2.5, 4))
    ax = fig.add_subplot()
    ax.bar(names, means, yerr=stds, capsize=4, color="#4c72b0", alpha=0.85)
    for i, v in enumerate(means):
        ax.text(i, v, f"{v:.0f}", ha="center", va="bottom", fontsize=8)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


ORIGIN_COLOURS = {"sparse": "#33dd33", "dense": "#2f7bff", "physics": "#ff9f1a", "manual": "#ff3df5"}
"""Per origin: the thesis's green for the chapter-3 matches and blue for the added ones."""


def added_matches_figure(
    before_image: np.ndarray,
    after_image: np.ndarray,
    run: PairRun,
    path: str | Path,
    *,
    after_mask: np.ndarray | None = None,
    edge_px: float = EDGE_PX,
) -> Path:
    """Correspondences of one run by origin, on both photos (thesis fig. 4.10).

    Sparse matches green, added (dense) matches blue; the legend gives each
    origin's count and how many of them lie within ``edge_px`` of the after-fleece
    edge, whose band is outlined on the after photo when ``after_mask`` is given.
    """
    if run.matches_before_xy is None or run.matches_origin is None:
        raise ValueError(f"{run.pair} {run.method}: the run kept no correspondences")
    counts = origin_counts(run)
    h, w = before_image.shape[:2]
    fig = Figure(figsize=(9.0, 2 * 9.0 * h / w + 0.9), layout="constrained")
    axes = [fig.add_subplot(2, 1, i + 1) for i in range(2)]
    for ax, img, xy, label in ((axes[0], before_image, run.matches_before_xy, "before"),
                               (axes[1], after_image, run.matches_after_xy, "after")):
        ax.imshow(img, interpolation="bilinear")
        for origin in ORIGIN_COLOURS:
            sel = run.matches_origin == origin
            if sel.any():
                n, n_edge = counts[origin]
                ax.scatter(xy[sel, 0], xy[sel, 1], s=1.5, c=ORIGIN_COLOURS[origin],
                           linewidths=0, label=f"{origin}: {n} ({n_edge} near the edge)")
        ax.set_title(f"{label} photo", fontsize=9)
        ax.set_axis_off()
    if after_mask is not None:
        band = edge_distance(after_mask) > edge_px
        axes[1].contour(after_mask.astype(float), levels=[0.5], colors="white", linewidths=0.6)
        axes[1].contour(band.astype(float), levels=[0.5], colors="white", linewidths=0.6,
                        linestyles="--")
    axes[0].legend(loc="lower right", fontsize=7, markerscale=6, framealpha=0.8)
    fig.suptitle(f"{run.pair} {run.method}: correspondences by origin "
                 f"(near the edge: within {edge_px:.0f} px of the after-fleece border, dashed)",
                 fontsize=9)
    return _save(fig, path, dpi=110)
