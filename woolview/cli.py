"""The ``woolview`` command line.

Every command ends in one of three ways: its results and exit code 0; one line
``error: ...`` on stderr and exit code 2 (bad input, an unusable output folder,
nothing that succeeded); or ``error: interrupted`` and exit code 130 on Ctrl-C
(143 on SIGTERM), leaving any result folder marked incomplete
(:mod:`woolview.outputs`).
"""

from __future__ import annotations

import functools
import math
import os
import signal
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import NoReturn, Optional

try:
    import typer
    from rich.console import Console
    from rich.markup import escape

    from .core.errors import WoolviewError
except KeyboardInterrupt:
    # Ctrl-C while the command line itself loads (typer and rich take a few tenths of a
    # second): nothing has been read or written yet
    sys.stderr.write("error: interrupted\n")
    raise SystemExit(130) from None

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Find the skirting line on wool fleeces from a before and an after photo.",
    pretty_exceptions_enable=False,
)
console = Console(stderr=True)
out_console = Console(soft_wrap=True, highlight=False)


class _StageProgress:
    """A rich progress bar fed by the pipeline's ``progress(stage, fraction)``; nothing
    (and no ``rich.progress`` import) when not ``enabled`` (``-q``)."""

    def __init__(self, enabled: bool) -> None:
        self.bar = None
        if enabled:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self.bar = Progress(
                TextColumn("{task.description:<10}"),
                BarColumn(),
                TextColumn("{task.percentage:>3.0f}%"),
                TimeElapsedColumn(),
                console=console,
                transient=False,
            )
        self.tasks: dict[str, int] = {}

    def __call__(self, stage: str, fraction: float) -> None:
        if self.bar is None:
            return
        if stage not in self.tasks:
            self.tasks[stage] = self.bar.add_task(stage, total=1.0)
        self.bar.update(self.tasks[stage], completed=fraction)

    def __enter__(self) -> "_StageProgress":
        if self.bar is not None:
            self.bar.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.__exit__(*exc)


EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143
_interrupt_exit = EXIT_INTERRUPTED
_interrupt_reported = False
_finished_cleanly = False
"""Set by a command whose every file is written and synced, that started no process and
left no temporary behind: :func:`main` may then skip the interpreter's shutdown."""


def _nothing_left_to_do() -> None:
    global _finished_cleanly
    _finished_cleanly = True


def _quick_exit_allowed(code: object) -> bool:
    """After a clean command, the interpreter's own shutdown (finalising numba, SciPy,
    OpenCV and a few hundred thousand objects: about 0.4 s on 2 cores) does nothing the
    user needs; ``WOOLVIEW_FULL_EXIT=1`` keeps it, and so does coverage measurement."""
    return (code in (0, None) and _finished_cleanly
            and not os.environ.get("WOOLVIEW_FULL_EXIT") and "coverage" not in sys.modules)


def _keep_freed_memory() -> None:
    """Let glibc keep freed memory for reuse instead of returning it to the system.

    A registration allocates and frees many full-resolution temporaries (10-20 MB
    each); above glibc's default 128 KB-to-32 MB threshold each one is a fresh
    ``mmap`` whose pages fault in again, about 0.1 s of system time per pair. For a
    one-pair command that exits soon after, the heap may as well keep them. Not
    glibc (or no ``mallopt``): nothing to tune, and nothing changes.
    """
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return
    m_trim_threshold, m_mmap_threshold = -1, -3
    mallopt(m_mmap_threshold, 32 << 20)  # glibc's largest
    mallopt(m_trim_threshold, 256 << 20)


def _fail(message: str) -> NoReturn:
    """One line ``error: message`` on stderr, exit code 2."""
    _print_error(message)
    raise typer.Exit(code=EXIT_BAD_INPUT)


def _print_error(message: str) -> None:
    text = " ".join(str(message).split()) or "failed"
    console.print(f"[bold red]error:[/] {escape(text)}", highlight=False, soft_wrap=True)


def _warn(message: str) -> None:
    console.print(f"[yellow]warning:[/] {escape(' '.join(message.split()))}", highlight=False,
                  soft_wrap=True)


@contextmanager
def _user_errors() -> Iterator[None]:
    """Turn what a user can cause into one line and an exit code, never a traceback.

    Bad input (:class:`WoolviewError`) and the system refusing a read or write
    (``OSError``, ``MemoryError``) exit 2; Ctrl-C prints ``interrupted`` and exits
    130 (typer would swallow it silently).
    """
    try:
        yield
    except WoolviewError as exc:
        _fail(str(exc))
    except KeyboardInterrupt:
        global _interrupt_reported
        _interrupt_reported = True
        _print_error("interrupted")
        raise typer.Exit(code=_interrupt_exit) from None
    except MemoryError:
        _fail("not enough memory (is an image or a setting far larger than intended?)")
    except OSError as exc:
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        _fail(f"{exc.strerror or exc}{where}")


def _guarded(command: Callable[..., None]) -> Callable[..., None]:
    """A command whose whole body runs under :func:`_user_errors` (results printed included)."""

    @functools.wraps(command)
    def run(*args: object, **kwargs: object) -> None:
        with _user_errors():
            command(*args, **kwargs)

    return run


def _build_config(preset_name: Optional[str], detector: Optional[str], filter_: Optional[str],
                  deform: Optional[str], config_file: Optional[Path], seed: Optional[int]):
    from .core.config import load_config, preset

    if config_file:
        cfg = load_config(config_file, preset_name)
    else:
        cfg = preset(preset_name or "sparse")
    overrides = {}
    if detector:
        overrides["features.detector"] = detector.lower()
    if filter_:
        overrides["filter.method"] = filter_.lower()
    if deform:
        overrides["deform.method"] = deform.lower()
    if seed is not None:
        overrides["seed"] = seed
    return cfg.with_overrides(overrides) if overrides else cfg


def _run(pair, cfg, out: Path, quiet: bool, extra_report: dict | None = None):
    """Register and save."""
    from .outputs import save_result
    from .pipeline import register

    with _StageProgress(enabled=not quiet) as bar:
        result = register(pair, cfg, progress=bar)
    paths = save_result(result, pair, out, extra_report=extra_report)
    return result, paths


def _output_folder(out: Path, inputs: tuple[Path, ...] = ()):
    """The output folder checked before any work (see :func:`woolview.outputs.claimed_output_dir`)."""
    from .outputs import claimed_output_dir

    return claimed_output_dir(out, inputs=inputs)


@app.command()
@_guarded
def register(
    before: Path = typer.Argument(..., help="photo before skirting (PNG/JPEG/TIFF)"),
    after: Path = typer.Argument(..., help="photo after skirting"),
    out: Path = typer.Option(..., "-o", "--out", help="output folder"),
    preset_name: Optional[str] = typer.Option(
        None, "--preset", help="rigid | sparse | flow | dense (default: sparse, or the --config "
        "file's preset)"),
    detector: Optional[str] = typer.Option(None, help="sift | kaze | akaze | orb | brisk"),
    filter_: Optional[str] = typer.Option(None, "--filter", help="arap | ransac | none"),
    deform: Optional[str] = typer.Option(
        None, help="arap | ed | tps | affine | similarity | rigid | none"
    ),
    config_file: Optional[Path] = typer.Option(None, "--config", help="configuration JSON"),
    seed: Optional[int] = typer.Option(None, help="random seed"),
    quiet: bool = typer.Option(False, "-q", "--quiet", help="no progress bars"),
) -> None:
    """Register AFTER onto BEFORE and write the skirting line, maps and pictures to OUT."""
    from concurrent.futures import ThreadPoolExecutor

    from .core.threads import limit_blas_threads

    limit_blas_threads()
    _keep_freed_memory()

    from .io.images import load_pair

    with ThreadPoolExecutor(max_workers=1) as helper:
        # The photos are decoded (OpenCV, without the GIL) while this thread imports
        # the configuration and the first stages; then the helper imports the filter,
        # the fit and the outputs' SciPy (Python, with the GIL) while the registration
        # segments, detects and matches (mostly OpenCV, without it).
        loading = helper.submit(load_pair, before, after)
        cfg = _build_config(preset_name, detector, filter_, deform, config_file, seed)
        from . import outputs  # noqa: F401  (the light part of both)
        from .pipeline import preload

        helper.submit(preload, cfg)
        with _output_folder(out, inputs=(before, after)):
            pair = loading.result()
            result, paths = _run(pair, cfg, out, quiet)
    out_console.print(summary_line(pair.name, result.summary()))
    names = [p.name for p in paths.values()] + ["manifest.json"]
    out_console.print(f"wrote {out}/ ({', '.join(names)})")
    _nothing_left_to_do()


def summary_line(name: str, summary: dict) -> str:
    """The one line ``register`` prints about a result (``RegistrationResult.summary()``):
    matches (those the dense stage grew and the refinement's flow added apart, and the
    classifier where it is not the shipped one), removed share, the skirting line and how
    much of it is unsure, seconds."""
    from .fitting import added_correspondences, classifier_note

    c = summary["counts"]
    stages = summary.get("stages", {})
    by_origin = {"dense": c.get("dense_matches", 0), **c.get("correspondences_by_origin", {})}
    plus = "".join(f" + {a}" for a in added_correspondences(by_origin, stages))
    unsure = (stages.get("confidence") or {}).get("skirting_line_low_fraction")
    doubt = (f" ({100 * unsure:.0f}% of it unsure: dashed in overlay.png)"
             if isinstance(unsure, float) and unsure > 0 else "")
    plus += classifier_note(stages)
    return (f"{name}: {c['kept_matches']}/{c['putative_matches']} matches kept{plus}, "
            f"{100 * c['removed_fraction']:.1f}% of the fleece removed, "
            f"skirting line {c['skirting_line_length_px']:.0f} px{doubt}, "
            f"{summary['total_seconds']:.2f} s")


@app.command()
@_guarded
def demo(
    out: Path = typer.Option(Path("woolview-demo"), "-o", "--out", help="output folder"),
    preset_name: str = typer.Option("sparse", "--preset", help="rigid | sparse | flow"),
    quiet: bool = typer.Option(False, "-q", "--quiet", help="no progress bars"),
) -> None:
    """Run the main job on the bundled sample pair and compare it with its ground truth."""
    from .core.threads import limit_blas_threads

    limit_blas_threads()
    _keep_freed_memory()
    from .core.atomic import atomic_write_json
    from .demo import evaluate_on_sample, load_bundled_sample

    cfg = _build_config(preset_name, None, None, None, None, None)
    with _output_folder(out):
        sample, source = load_bundled_sample()
        out_console.print(f"sample pair: {source}")
        result, paths = _run(sample.pair, cfg, out, quiet)
        scores = evaluate_on_sample(result, sample)
        atomic_write_json(out / "demo_scores.json", scores)
    out_console.print(f"wrote {out.resolve()}/")
    for name, path in paths.items():
        out_console.print(f"  {name:<13} {path.name}")
    out_console.print("distance from the sample's ground truth:")
    for line in _format_scores(scores):
        out_console.print(f"  {line}")
    _nothing_left_to_do()


@app.command()
@_guarded
def simulate(
    before: Path = typer.Argument(..., help="photo before skirting"),
    after: Path = typer.Argument(..., help="photo after skirting"),
    out: Path = typer.Option(..., "-o", "--out", help="output folder"),
    particles: int = typer.Option(50_000, help="particles in the fleece (thesis: 50,000)"),
    device: str = typer.Option("cpu", help="cpu | cuda | cuda:N"),
    params: Optional[Path] = typer.Option(None, "--params", help="material parameters JSON"),
    pull: str = typer.Option("auto", help="auto (inferred from a registration) or a pull JSON"),
    pull_order: str = typer.Option("together", "--pull-order", help="with --pull auto: together "
                                   "(the removed pieces at once) | in_turn (one after the other)"),
    frames: int = typer.Option(20, help="frames recorded after the rest state"),
    registration: Optional[Path] = typer.Option(
        None, help="a `woolview register` output folder for --pull auto (default: the pair is "
        "registered with the dense preset first)"),
    dim: int = typer.Option(2, help="2 (plane stress sheet) or 3 (slab)"),
    mm_per_px: float = typer.Option(0.54, "--mm-per-px", help="pixel size at the fleece, mm"),
    mesh: Optional[Path] = typer.Option(None, help="a fleece scan (.ply/.obj/.stl); implies 3D"),
    seed: int = typer.Option(0, help="particle seed (the same seed gives the same files)"),
    quiet: bool = typer.Option(False, "-q", "--quiet", help="no progress bars"),
) -> None:
    """Simulate the pull that tore the fleece (AnisoMPM fracture on Warp) and write the frames,
    tracks, damage, deformed mesh and a report to OUT."""
    from .physics import run_simulation

    reg = None
    if registration is not None:
        reg = _registration_arrays(registration)
    elif pull == "auto":
        from .core.config import preset
        from .io.images import load_pair
        from .physics import RegistrationArrays
        from .pipeline import register as register_pair

        with _StageProgress(enabled=not quiet) as bar:
            r = register_pair(load_pair(before, after), preset("dense"), progress=bar)
        c = r.correspondences
        reg = RegistrationArrays(r.removed, r.before_mask, r.after_mask, c.before_xy, c.after_xy)
    with _output_folder(out, inputs=(before, after)):
        with _StageProgress(enabled=not quiet) as bar:
            res = run_simulation(
                before, after, out, particles=particles, device=device, params=params,
                pull=pull if pull == "auto" else Path(pull), pull_order=pull_order,
                frames=frames, dim=dim, mesh=mesh,
                mm_per_px=mm_per_px, registration=reg, seed=seed, progress=bar)
    rep = res["report"]
    sim = rep["simulation"]
    out_console.print(
        f"{rep['pair']}: {sim['particles']} particles, {sim['substeps']} substeps on "
        f"{sim['device']} in {sim['run_seconds']:.1f} s, "
        f"{100 * rep['damage']['fraction_over_0.5']:.1f}% of the wool torn")
    out_console.print(f"wrote {out}/ ({', '.join(Path(p).name for p in res['files'].values())})")


def _registration_arrays(folder: Path):
    """The pull-inference input of a verified register folder."""
    from .outputs import load_result
    from .physics import registration_from_maps

    a = load_result(folder).arrays
    return registration_from_maps(a["map_x"], a["map_y"], a["removed"], a["before_mask"],
                                  a["after_mask"])


@app.command("fit-material")
@_guarded
def fit_material_(
    sources: list[Path] = typer.Argument(
        ..., help="dataset folders (fleeceNN/SS_00.png ...), fleece folders or pair folders"),
    out: Path = typer.Option(..., "-o", "--out", help="material file to write (.json); its "
                             "fit (state, history, loss plot, best simulation) goes to "
                             "<stem>_fit/ beside it"),
    generations: int = typer.Option(8, help="CMA-ES generations (thesis: 8)"),
    popsize: int = typer.Option(9, help="candidates per generation (thesis: 9)"),
    device: str = typer.Option("cpu", help="cpu | cuda | cuda:N (one candidate per GPU on a cluster)"),
    particles: int = typer.Option(50_000, help="particles per fleece (thesis: 50,000)"),
    pairs: str = typer.Option("", help="only these pairs, e.g. fleece00/00,fleece02 (default all)"),
    exclude: str = typer.Option("", help="leave these fleeces or pairs out, e.g. fleece04 (held out "
                                "for the evaluation)"),
    fit_params: str = typer.Option(
        "youngs_modulus,fibre_scale,eta,inextensibility,sigma_crit", "--fit-params",
        help="material parameters to fit (default the thesis's five, in their default bounds)"),
    preset_name: str = typer.Option("dense", "--preset",
                                    help="registration giving the correspondences and the pull"),
    dense_model: Optional[Path] = typer.Option(
        None, "--dense-model", help="dense classifier for those registrations (default: shipped)"),
    held_out_models: Optional[Path] = typer.Option(
        None, "--held-out-models", help="a dense model trained with --leave-one-out: each "
        "training pair is registered with the model trained without its fleece, as "
        "eval --held-out-models registers it"),
    pull_speed: float = typer.Option(0.1, "--pull-speed", help="gripper speed of the inferred pulls, m/s"),
    pull_model: str = typer.Option("region", "--pull-model", help="region (hold the whole "
                                   "removed piece) | point (one disc per removed region)"),
    pull_order: str = typer.Option("together", "--pull-order", help="together (pull the "
                                   "removed pieces at once) | in_turn (one after the other)"),
    hold_time: float = typer.Option(0.1, "--hold-time", help="time simulated after the pull, s"),
    max_substeps: int = typer.Option(
        100_000, "--max-substeps", help="a candidate needing more substeps scores as failed"),
    clusters: int = typer.Option(800, help="SLIC fibre clusters"),
    sigma0: float = typer.Option(0.25, "--sigma0", help="initial CMA-ES step in [0, 1] units"),
    seed: int = typer.Option(0, help="seeds CMA-ES and the particles"),
    start: Optional[Path] = typer.Option(None, "--start", help="start material JSON (default: "
                                         "woolview's defaults)"),
    restart: bool = typer.Option(False, "--restart", help="discard a stopped fit's state and "
                                 "start again (default: resume it)"),
    workers: Optional[int] = typer.Option(
        None, "--workers", help="local Dask worker processes (0: this process, one candidate "
        "at a time; default: sized to the machine)"),
    scheduler: Optional[str] = typer.Option(
        None, "--scheduler", help="address of a running Dask scheduler instead of a local cluster"),
    workers_per_gpu: int = typer.Option(
        1, "--workers-per-gpu", help="with --device cuda: local workers bound to each GPU, "
        "so that this many candidates share a GPU at a time (default: one per GPU)"),
    best_frames: int = typer.Option(10, "--best-frames", help="frames of the best candidate's "
                                    "simulation (0: do not write it)"),
    prepare_only: bool = typer.Option(
        False, "--prepare-only", help="register the training pairs, write their fit cases "
        "to <stem>_fit/cases/ and stop (fit them elsewhere, e.g. on a GPU machine, with "
        "woolview.physics.fit_material or benchmarks/bench_fit.py)"),
    quiet: bool = typer.Option(False, "-q", "--quiet", help="no progress bars"),
) -> None:
    """Fit the fracture simulation's material by CMA-ES so that simulated pulls look like the
    real ones (thesis 5.3-5.6); resumable: run it again to go on after a stop."""
    import shlex
    import shutil
    import time

    from .core.atomic import atomic_write_json, atomic_write_text
    from .core.config import preset
    from .io.dataset import dataset_pair_for, discover_dataset, find_pair_in_folder
    from .physics.fit import (
        DEFAULT_SPACE,
        FitSettings,
        ParamRange,
        fit_material,
        fit_settings,
        load_case,
        plot_history,
        prepare_case,
        save_case,
    )
    from .physics.material import load_params
    from .physics.pull import RegistrationArrays
    from .pipeline import register as register_pair

    if out.suffix.lower() != ".json":
        raise WoolviewError(f"--out must name a .json file, got {out}")
    if out.is_dir():
        raise WoolviewError(f"--out {out} is a folder; give a .json file")
    work = out.with_name(f"{out.stem}_fit")
    found = []
    for src in sources:
        try:
            found += discover_dataset(src)
        except WoolviewError:
            b, a = find_pair_in_folder(src)
            found.append(dataset_pair_for(b, a, name=Path(src).name))
    found = _select_pairs(found, pairs, sources[0]) if pairs.strip() else found
    drop = [w.strip() for w in exclude.split(",") if w.strip()]
    chosen = [p for p in found if not any(p.name == w or p.fleece == w for w in drop)]
    chosen = list({p.name: p for p in chosen}.values())
    if not chosen:
        raise WoolviewError("no training pair left (check --pairs and --exclude)")
    known = {r.name: r for r in DEFAULT_SPACE}
    space = []
    for name in [n.strip() for n in fit_params.split(",") if n.strip()]:
        if name not in known:
            raise WoolviewError(f"no default bounds for --fit-params {name!r}; choose from "
                                f"{', '.join(known)} (or fit from Python with your own ParamRange)")
        space.append(known[name])
    start_material = load_params(start).material if start is not None else None
    base = FitSettings()
    settings = fit_settings(
        space=[ParamRange(**r.model_dump()) for r in space], popsize=popsize,
        generations=generations, sigma0=sigma0, seed=seed,
        start=start_material or base.start,
        solver=base.solver.model_copy(update={"hold_time": hold_time}),
        max_substeps=max_substeps, particles=particles, clusters=clusters, pull_speed=pull_speed,
        pull_model=pull_model, pull_order=pull_order)
    if restart and work.exists():
        shutil.rmtree(work)
    state = work / "state.json"
    cases_dir = work / "cases"
    if dense_model is not None and held_out_models is not None:
        raise WoolviewError("give either --dense-model or --held-out-models, not both")
    cfg = preset(preset_name)
    if dense_model is not None:
        cfg = cfg.with_overrides({"dense.model_path": str(dense_model)})
    models = {}
    if held_out_models is not None:
        from .dense.model import held_out_model_path

        models = {dp.fleece: held_out_model_path(held_out_models, dp.fleece) for dp in chosen}
        missing = sorted({str(p) for p in models.values() if not p.is_file()})
        if missing:
            raise WoolviewError(f"held-out dense model(s) not found: {', '.join(missing)}")
    case_paths = []
    with _StageProgress(enabled=not quiet) as bar:
        for dp in chosen:
            path = cases_dir / f"{dp.name.replace('/', '_')}.npz"
            if not path.is_file():
                pair = dp.load()
                pcfg = (cfg.with_overrides({"dense.model_path": str(models[dp.fleece])})
                        if dp.fleece in models and cfg.densify else cfg)
                t_reg = time.perf_counter()
                r = register_pair(pair, pcfg, progress=bar)
                c = r.correspondences
                reg = RegistrationArrays(r.removed, r.before_mask, r.after_mask, c.before_xy,
                                         c.after_xy)
                case = prepare_case(dp.name, pair.before, reg, settings)
                case.info["registration_seconds"] = round(time.perf_counter() - t_reg, 2)
                save_case(case, path)
            case_paths.append(path)
    if prepare_only:
        for path in case_paths:
            out_console.print(str(path), highlight=False)
        return
    if state.exists() and not quiet:
        console.print(f"resuming the fit in {escape(str(work))} (--restart to start again)",
                      highlight=False)

    def show(rec: dict) -> None:
        if quiet:
            return
        values = "  ".join(f"{k}={v:.4g}" for k, v in rec["params"].items())
        if rec["ok"]:
            terms = (f"corr {rec['corr']:.3f} pixel {rec['pixel']:.3f} "
                     f"(RMSE {rec['corr_rmse_px']:.1f} px)")
        else:
            errs = {t.get("error", "") for t in rec["cases"].values() if not t["ok"]}
            terms = "failed: " + "; ".join(sorted(errs))[:120]
        out_console.print(f"g{rec['generation']} c{rec['index']}: loss {rec['loss']:.4f}  "
                          f"{terms}  {values}  [{rec['seconds']:.1f} s]")

    with _executor(workers, 1, scheduler, None, max_workers=popsize * len(case_paths),
                   workers_per_gpu=workers_per_gpu, quiet=quiet) as executor:
        where = executor.describe()
        t1 = time.perf_counter()
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        bar = Progress(TextColumn("{task.description:<10}"), BarColumn(),
                       TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn(),
                       console=console, disable=quiet)
        with bar:
            task = bar.add_task("fit", total=1.0)
            result = fit_material(case_paths, settings, state_path=state, executor=executor,
                                  device=device, on_candidate=show,
                                  progress=lambda _s, f: bar.update(task, completed=f))
        t_fit = time.perf_counter() - t1
    atomic_write_text(out, result.params().model_dump_json(indent=2) + "\n")
    rows = result.history_rows()
    keys = list(rows[0]) if rows else []
    atomic_write_text(work / "history.csv", "\n".join(
        [",".join(keys)] + [",".join("" if r[k] is None else str(r[k]) for k in keys)
                            for r in rows]) + "\n")
    plot_history(result, work / "loss.png")
    seconds = [t.get("seconds", 0.0) for c in (
        ([result.start] if result.start else []) + [c for g in result.generations
                                                    for c in g["candidates"]])
               for t in c["cases"].values()]
    card = {
        "material": out.name,
        "command": shlex.join([
            "woolview", "fit-material", *map(str, sources), "-o", str(out),
            "--generations", str(generations), "--popsize", str(popsize), "--device", device,
            "--particles", str(particles), *(["--pairs", pairs] if pairs.strip() else []),
            *(["--exclude", exclude] if drop else []), "--fit-params", fit_params,
            "--preset", preset_name, *(["--dense-model", str(dense_model)] if dense_model else []),
            *(["--held-out-models", str(held_out_models)] if held_out_models else []),
            "--pull-speed", str(pull_speed), "--pull-model", pull_model,
            "--pull-order", pull_order, "--hold-time", str(hold_time),
            "--max-substeps", str(max_substeps), "--clusters", str(clusters),
            "--sigma0", str(sigma0), "--seed", str(seed),
            *(["--start", str(start)] if start else [])]),
        "pairs": [dp.name for dp in chosen],
        "excluded": drop,
        "registration": {"preset": preset_name, "dense_model": (
            str(dense_model) if dense_model else
            {f: str(p) for f, p in models.items()} if models else "(shipped)")},
        "settings": {**settings.fingerprint(), "generations": settings.generations},
        "device": device,
        "executor": where,
        "best": result.best | {"cases": {k: {kk: vv for kk, vv in v.items() if kk != "key"}
                                         for k, v in result.best["cases"].items()}},
        "start": None if result.start is None else {
            k: result.start.get(k) for k in ("loss", "corr", "pixel", "corr_rmse_px",
                                             "pixel_error")},
        "best_per_generation": [g.get("best_loss") for g in result.generations],
        "seconds": {"registrations": round(sum(load_case(p).info.get("registration_seconds", 0.0)
                                               for p in case_paths), 1),
                    "fit_wall": round(float(result.state.get("wall_seconds", t_fit)), 1),
                    "tasks": len(seconds), "task_mean": round(sum(seconds) / max(len(seconds), 1), 2),
                    "task_total": round(sum(seconds), 1)},
        "cma": result.state.get("cma"),
    }
    atomic_write_json(work / "card.json", card)
    out_console.print(
        f"best loss {result.loss:.4f} (start {card['start']['loss'] if card['start'] else float('nan'):.4f})"
        f" at generation {result.best['generation']} candidate {result.best['index']}: "
        + "  ".join(f"{k}={v:.4g}" for k, v in result.best["params"].items()))
    out_console.print(f"{card['seconds']['tasks']} simulations, fit {card['seconds']['fit_wall']:.1f} s "
                      f"(this run {t_fit:.1f} s) on {where}")
    if best_frames > 0:
        from .physics import run_simulation

        first = chosen[0]
        case = load_case(case_paths[0])
        reg = RegistrationArrays(case.removed, case.before_mask, case.after_mask,
                                 case.before_xy, case.after_xy)
        best_dir = work / "best"
        with _StageProgress(enabled=not quiet) as bar:
            run_simulation(first.before, first.after, best_dir, particles=particles, device=device,
                           params=result.params(), pull=case.pull, frames=best_frames,
                           clusters=clusters, registration=reg, seed=seed, progress=bar)
        out_console.print(f"best candidate's simulation of {first.name}: {best_dir}/")
    out_console.print(f"wrote {out} and {work}/ (state.json, history.csv, loss.png, card.json"
                      f"{', best/' if best_frames > 0 else ''})")


@app.command("eval")
@_guarded
def eval_(
    dataset: Path = typer.Argument(..., help="dataset folder (fleeceNN/SS_00.png ...) or one fleece"),
    out: Path = typer.Option(..., "-o", "--out", help="output folder"),
    methods: str = typer.Option(
        "identity,rigid,sparse,dis",
        help="comma-separated: identity, presets (rigid, sparse, with :key=value overrides), "
             "peers (dis, farneback, tvl1, lk, gms)",
    ),
    ablation: str = typer.Option(
        "", help="comma-separated ablations: filters, detectors, deformations (or 'all')"
    ),
    pairs: str = typer.Option("", help="only these pairs, e.g. fleece00/00,fleece02 (default all)"),
    overlays: bool = typer.Option(True, help="draw per-pair marker-error overlays"),
    synthetic: int = typer.Option(
        0, help="also run the methods on this many generated pairs with exact truth"
    ),
    held_out_models: Optional[Path] = typer.Option(
        None, "--held-out-models", help="a dense model trained with --leave-one-out: each "
        "fleece is scored with the model trained without it"),
    workers: Optional[int] = typer.Option(
        None, "--workers", help="local Dask worker processes (0: this process, one task at "
        "a time; default: sized to the machine)"),
    threads_per_worker: int = typer.Option(1, "--threads-per-worker",
                                           help="tasks each local worker runs at a time"),
    scheduler: Optional[str] = typer.Option(
        None, "--scheduler", help="address of a running Dask scheduler (tcp://HOST:PORT) "
        "instead of a local cluster"),
    quiet: bool = typer.Option(False, "-q", "--quiet", help="no progress bar"),
) -> None:
    """Run methods on every pair, score them against the markers and write a report."""
    from .eval.ablations import ABLATIONS
    from .eval.methods import validate_spec
    from .eval.report import run_report
    from .io.dataset import discover_dataset

    specs = _split_specs(methods)
    for spec in specs:
        validate_spec(spec)
    names = list(ABLATIONS) if ablation.strip() == "all" else [
        a.strip() for a in ablation.split(",") if a.strip()]
    for a in names:
        if a not in ABLATIONS:
            raise WoolviewError(f"unknown ablation {a!r}; choose from {', '.join(ABLATIONS)}")
    found = _complete_pairs(
        _select_pairs(discover_dataset(dataset, include_incomplete=True), pairs, dataset),
        dataset)
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(TextColumn("{task.description:<40}"), BarColumn(),
                   TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn(),
                   console=console, disable=quiet)
    with _output_folder(out), _executor(workers, threads_per_worker, scheduler, None,
                                        max_workers=len(found) * len(specs),
                                        quiet=quiet) as executor, bar:
        task = bar.add_task("eval", total=1.0)
        results = run_report(
            found, specs, out, ablations=names, overlays=overlays,
            synthetic_seeds=list(range(synthetic)), held_out_models=held_out_models,
            progress=lambda text, frac: bar.update(task, description=text[:40], completed=frac),
            executor=executor,
        )
    out_console.print(f"evaluated {len(found)} pairs; wrote {out}/ (results.csv, summary.md, plots)")
    for m, s in results["methods"].items():
        out_console.print(
            f"  {m:<28} moved median {_with_interval(s, 'median')}  p90 {_with_interval(s, 'p90')}"
            f"  all median {s['median_px']:5.1f} px  failed {s['failed']}", markup=False)
    if results.get("methods_unmarked_photos"):
        out_console.print("against the marker truth moved onto the unmarked photos (unmarked/):")
        for m, s in results["methods_unmarked_photos"].items():
            out_console.print(
                f"  {m:<28} moved median {_with_interval(s, 'median')}  p90 "
                f"{_with_interval(s, 'p90')}  all median {s['median_px']:5.1f} px", markup=False)
    if any("moved_median_interval_px" in s for s in results["methods"].values()):
        out_console.print("(in brackets: where 95 % of the figures lie when the pairs are drawn "
                          "again; summary.md gives the changes between methods)")
    seen = sorted({f for cards in results.get("dense_classifiers", {}).values()
                   for f, c in cards.items() if c.get("saw_fleece")})
    if seen:
        out_console.print(f"not held out: the dense classifier was trained on {', '.join(seen)}; "
                          "--held-out-models scores each fleece with one trained without it",
                          markup=False)
    if all(s["failed"] >= s["pairs"] for s in results["methods"].values()):
        n = len(found)
        _fail(f"no method succeeded on {'the pair' if n == 1 else f'any of the {n} pairs'}; "
              f"the errors are in {out / 'results.csv'}")


def _with_interval(stats: dict, key: str) -> str:
    """``9.1 px [7.9, 10.3]``: a pooled moved figure and its interval where there is one."""
    text = f"{stats[f'moved_{key}_px']:6.1f} px"
    lo, hi = stats.get(f"moved_{key}_interval_px", (float("nan"), float("nan")))
    return text + (f" [{lo:.1f}, {hi:.1f}]" if math.isfinite(lo) and math.isfinite(hi) else "")


@contextmanager
def _executor(workers: Optional[int], threads_per_worker: int, scheduler: Optional[str],
              memory_limit: Optional[str], *, max_workers: int, task_bytes: int = 0,
              workers_per_gpu: int = 1, quiet: bool = False) -> Iterator[object]:
    """The executor the options ask for (:func:`woolview.executor.make_executor`), said
    where it runs and its dashboard, and closed after the command."""
    from .executor import make_executor

    executor = make_executor(workers, threads_per_worker=threads_per_worker,
                             scheduler=scheduler, memory_limit=memory_limit,
                             task_bytes=task_bytes, max_workers=max_workers,
                             workers_per_gpu=workers_per_gpu)
    with executor:
        if not quiet:
            where = "in" if executor.in_process else "on"
            console.print(f"running {where} {escape(executor.describe())}", highlight=False)
            if executor.dashboard_link:
                console.print(f"Dask dashboard: {executor.dashboard_link}", highlight=False)
        yield executor


@app.command()
@_guarded
def batch(
    source: Path = typer.Argument(
        ..., help="dataset folder (fleeceNN/SS_00.png ...) or a CSV of before,after[,name] "
        "photo paths"),
    out: Path = typer.Option(..., "-o", "--out", help="output folder (a folder per pair)"),
    preset_name: Optional[str] = typer.Option(
        None, "--preset", help="rigid | sparse | flow | dense (default: sparse, or the --config "
        "file's preset)"),
    config_file: Optional[Path] = typer.Option(None, "--config", help="configuration JSON"),
    workers: Optional[int] = typer.Option(
        None, "--workers", help="local Dask worker processes (0: this process, one pair at "
        "a time; default: sized to the machine's cores and memory)"),
    threads_per_worker: int = typer.Option(1, "--threads-per-worker",
                                           help="pairs each local worker registers at a time"),
    memory_limit: Optional[str] = typer.Option(
        None, "--memory-limit", help="memory per local worker, e.g. 4GiB (default: the "
        "machine's shared by the workers); a worker past it is restarted"),
    scheduler: Optional[str] = typer.Option(
        None, "--scheduler", help="address of a running Dask scheduler (tcp://HOST:PORT) "
        "instead of a local cluster"),
    resume: bool = typer.Option(
        False, "--resume", help="skip pairs already finished in OUT from the same photos and "
        "configuration"),
    quiet: bool = typer.Option(False, "-q", "--quiet", help="no progress bar"),
) -> None:
    """Register every pair of a dataset or list: a register folder per pair, batch.csv and
    batch_summary.json in OUT."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from .batch import BATCH_CSV, BATCH_SUMMARY, PAIR_MEMORY_BYTES, pairs_from_source, run_batch

    cfg = _build_config(preset_name, None, None, None, config_file, None)
    pairs = pairs_from_source(source)
    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                   TextColumn("{task.fields[counts]}"), TimeRemainingColumn(),
                   TimeElapsedColumn(), console=console, disable=quiet)

    def show(state) -> None:
        bar.update(task, completed=state.finished, counts=(
            f"ok {state.ok}  failed {state.failed}  skipped {state.skipped}  "
            f"running {state.running}"))

    with _output_folder(out), _executor(workers, threads_per_worker, scheduler, memory_limit,
                                        max_workers=len(pairs), task_bytes=PAIR_MEMORY_BYTES,
                                        quiet=quiet) as executor, bar:
        task = bar.add_task("pairs", total=len(pairs), counts="")
        summary = run_batch(source, out, cfg, executor=executor, resume=resume, progress=show)
    out_console.print(
        f"{summary['n_pairs']} pairs: {summary['ok']} registered, {summary['failed']} failed, "
        f"{summary['skipped']} already done, in {summary['wall_seconds']:.1f} s "
        f"({summary['pairs_per_minute']:.1f} pairs/min)")
    for f in summary["failures"]:
        out_console.print(f"  failed {f['pair']}: {' '.join(str(f['error']).split())}")
    out_console.print(f"wrote {out}/ ({BATCH_CSV}, {BATCH_SUMMARY}, a folder per pair)")
    if summary["ok"] + summary["skipped"] == 0:
        _fail(f"no pair could be registered; the errors are in {out / BATCH_CSV}")


@app.command("train-dense")
@_guarded
def train_dense(
    dataset: Path = typer.Argument(..., help="dataset folder with marker photos"),
    out: Path = typer.Option(..., "-o", "--out", help="model file to write (.npz)"),
    epochs: int = typer.Option(200, help="training epochs (thesis: 200)"),
    seed: int = typer.Option(0, help="random seed"),
    val_fleeces: str = typer.Option("", help="comma-separated fleeces held out for validation"),
    leave_one_out: bool = typer.Option(
        False, "--leave-one-out", help="also write one model per fleece trained without it "
        "(<stem>_without_<fleece>.npz), for eval --held-out-models"),
    members: int = typer.Option(
        3, min=1, help="MLPs per model, trained with seeds seed, seed+1, ...; the model's "
        "inlier probability is their mean"),
    truth: str = typer.Option(
        "markers", help="markers: the markers as found; unmarked: moved onto the unmarked "
        "photos by the wool's flow around them"),
    quiet: bool = typer.Option(False, "-q", "--quiet", help="no progress bars"),
) -> None:
    """Train the dense-match classifier from the marker ground truth (thesis 4.7.1)."""
    held = [v.strip() for v in val_fleeces.split(",") if v.strip()] or None
    if out.is_dir():
        raise WoolviewError(f"model file {out} is a folder; give a .npz file")
    from .training.dense import train_dense_model

    with _StageProgress(enabled=not quiet) as bar:
        command = " ".join(["woolview", "train-dense", *sys.argv[2:]])
        metrics = train_dense_model(dataset, out, val_fleeces=held, epochs=epochs, seed=seed,
                                    leave_one_out=leave_one_out, members=members,
                                    truth=truth, command=command, progress=bar)
    auc = metrics.get("validation", {}).get("auc", metrics.get("auc"))
    out_console.print(f"wrote {out} (held-out AUC {auc})")
    lofo = metrics.get("leave_one_fleece_out")
    if lofo:
        out_console.print(f"leave-one-fleece-out models: mean AUC {lofo['mean_auc']:.4f}")


@app.command("markers")
@_guarded
def markers_(
    dataset: Path = typer.Argument(..., help="dataset folder, or one fleece folder"),
    out: Path = typer.Option(..., "-o", "--out", help="output folder"),
    formats: str = typer.Option("csv,json,labelme,cvat", help="comma-separated export formats"),
    pairs: str = typer.Option("", help="only these pairs, e.g. fleece00/00,fleece02"),
    overlays: bool = typer.Option(True, help="draw side-by-side marker overlays"),
    quiet: bool = typer.Option(False, "-q", "--quiet", help="no progress bar"),
) -> None:
    """Detect the coloured markers, pair them before->after and export the ground truth."""
    from .io.dataset import discover_dataset
    from .markers.export import FORMATS, export_markers

    wanted = [f.strip().lower() for f in formats.split(",") if f.strip()]
    bad = [f for f in wanted if f not in FORMATS]
    if bad or not wanted:
        raise WoolviewError(f"unknown export format(s) {bad or formats!r}; choose from "
                            f"{', '.join(FORMATS)}")
    found = _select_pairs(discover_dataset(dataset, include_incomplete=True), pairs, dataset)
    bar = _StageProgress(enabled=not quiet)
    with _output_folder(out), bar:
        summary = export_markers(found, out, formats=tuple(wanted), progress=bar,
                                 overlays=overlays)
    out_console.print(
        f"{summary['n_exported']} pairs exported ({summary['n_failed']} failed): "
        f"{summary['n_markers']} before markers, {summary['n_matched']} matched, "
        f"{summary['n_removed']} removed, {summary['n_after_only']} seen only after"
    )
    for f in summary["failed"]:
        out_console.print(f"  failed {f['pair']}: {f['error']}")
    if not summary["n_exported"]:
        first = summary["failed"][0] if summary["failed"] else None
        why = ""
        if first:
            error = str(first["error"])
            why = "; " + (error if error.startswith(first["pair"]) else
                          f"{first['pair']}: {error}")
        _fail(f"no pair could be exported ({summary['n_failed']} failed{why})")
    out_console.print(f"wrote {out}/")


def _select_pairs(found: list, pairs: str, dataset: Path) -> list:
    if not pairs.strip():
        return found
    wanted = [p.strip() for p in pairs.split(",") if p.strip()]
    chosen = [p for p in found if any(p.name == w or p.fleece == w for w in wanted)]
    if not chosen:
        raise WoolviewError(f"no pair of {dataset} matches {pairs!r}")
    return chosen


def _complete_pairs(found: list, dataset: Path) -> list:
    """The pairs with both photos; each one without is reported as skipped."""
    complete = [p for p in found if p.complete]
    skipped = [f"{p.name}: its {'before' if p.before is None else 'after'} photo is missing"
               for p in found if not p.complete]
    if not complete:
        raise WoolviewError(f"no pair of {dataset} has both a before and an after photo "
                            f"(skipped {'; '.join(skipped)})")
    for line in skipped:
        _warn(f"skipped {line}")
    return complete


def _split_specs(text: str) -> list[str]:
    """Split a method list on commas that are not inside a ``name:k=v,k=v`` override list."""
    specs: list[str] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        if specs and ":" in specs[-1] and "=" in part and ":" not in part:
            specs[-1] += "," + part
        else:
            specs.append(part)
    if not specs:
        raise WoolviewError("no methods given")
    return specs


def _format_scores(scores: dict) -> list[str]:
    sl = scores["skirting_line_px"]
    mk = scores["marker_error_px"]
    mp = scores["map_error_px"]
    return [
        f"skirting line: median {sl['median']:.2f} px, p90 {sl['p90']:.2f} px, "
        f"max {sl['max']:.2f} px",
        f"markers ({mk['n']} kept): mean {mk['mean']:.2f} px, p90 {mk['p90']:.2f} px",
        f"dense map on kept wool: mean {mp['mean']:.2f} px, p90 {mp['p90']:.2f} px",
        f"removed wool IoU: {scores['removed_iou']:.3f}",
    ]


@app.command(
    context_settings={"allow_extra_args": True, "ignore_unknown_options": True},
    add_help_option=False,
)
def gui(ctx: typer.Context) -> None:
    """Open the desktop app: woolview gui [PAIR_DIR | BEFORE AFTER | PROJECT.woolview]."""
    from .app import main as app_main

    raise typer.Exit(code=app_main(list(ctx.args)))


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``woolview`` console script."""
    args = sys.argv[1:] if argv is None else list(argv)
    if args[:1] == ["gui"]:
        # before anything imports numpy, so the app can choose its threading
        from .app import main as app_main

        sys.exit(app_main(args[1:]))
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        app(args=argv, prog_name="woolview")
    except SystemExit as exc:
        # The command is over and its files are complete (or marked): a Ctrl-C during
        # the interpreter's shutdown must not turn a finished run into a killed one.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if exc.code == EXIT_INTERRUPTED and not _interrupt_reported:
            # interrupted while typer parsed the arguments, before the command ran
            # (typer exits 130 without a word): nothing was touched
            _print_error("interrupted")
            raise SystemExit(_interrupt_exit) from None
        if argv is None and _quick_exit_allowed(exc.code):
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(0)
        raise
    finally:
        if signal.getsignal(signal.SIGTERM) is _on_sigterm:
            signal.signal(signal.SIGTERM, previous)


def _on_sigterm(signum: int, frame: object) -> None:
    """SIGTERM ends a command like Ctrl-C (files cleaned, folder marked), with exit code 143."""
    global _interrupt_exit
    _interrupt_exit = EXIT_TERMINATED
    raise KeyboardInterrupt


if __name__ == "__main__":
    main()
