"""Speed of the material fit (thesis 5.5: CMA-ES over simulated pulls) on one or more
GPUs, with one candidate at a time on one device as the baseline in the same run.

Prepare the cases where the photos are (registration needs the dataset)::

    woolview fit-material ../shared/fleece_dataset -o m.json --pairs fleece00/00 \\
        --held-out-models lofo/dense_mlp.npz --prepare-only

then, on the GPU machine::

    python benchmarks/bench_fit.py m_fit/cases/fleece00_00.npz --device cuda \\
        --layouts serial,dask:1,dask:3

Layouts: ``serial`` evaluates the candidates one after the other in this process on
``--device`` (the baseline); ``dask:K`` starts a local Dask cluster of K workers per
visible GPU, each bound to its GPU (``CUDA_VISIBLE_DEVICES``) and offering ``GPU=1``,
so that K candidates share each GPU at a time (on an 8-GPU machine ``dask:1`` is one
candidate per GPU). Every layout runs the same fit from the same seed into its own
state file under ``--work``; a layout stopped by ``--max-seconds`` resumes from its
state when the script is run again (its per-generation times are then those of the
generations this run simulated). GPU utilisation is sampled with ``nvidia-smi``
every second while a layout runs.

Prints per layout: wall time of each generation (the start candidate is generation 0),
in all, per candidate simulation, mean GPU utilisation, the best loss and parameters,
and whether they equal the baseline's.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

try:
    import woolview  # noqa: F401
except ImportError:  # running from a checkout without an install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import machine  # noqa: E402

from woolview.core.errors import Cancelled  # noqa: E402
from woolview.executor import DaskExecutor, SerialExecutor, visible_gpus  # noqa: E402
from woolview.physics.fit import fit_material, fit_settings  # noqa: E402


class GpuSampler:
    """Mean utilisation and peak memory per GPU from ``nvidia-smi``, once a second."""

    def __init__(self) -> None:
        self.samples: dict[str, list[tuple[float, float]]] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        exe = shutil.which("nvidia-smi")
        while exe and not self._stop.wait(1.0):
            try:
                out = subprocess.run([exe, "--query-gpu=index,utilization.gpu,memory.used",
                                      "--format=csv,noheader,nounits"], capture_output=True,
                                     text=True, timeout=5, check=False).stdout
            except (OSError, subprocess.SubprocessError):
                continue
            for line in out.splitlines():
                parts = [p.strip() for p in line.split(",")]
                if len(parts) == 3 and parts[1].isdigit():
                    self.samples.setdefault(parts[0], []).append((float(parts[1]), float(parts[2])))

    def __enter__(self) -> "GpuSampler":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=10)

    def summary(self) -> str:
        if not self.samples:
            return "no nvidia-smi"
        return ", ".join(f"gpu{k} {statistics.fmean(u for u, _ in v):.0f}% "
                         f"(peak {max(m for _, m in v) / 1024:.1f} GiB)"
                         for k, v in sorted(self.samples.items()))


def _finished_candidates(state: Path) -> set[tuple[int, int]]:
    """(generation, index) of the candidates a stopped run of this layout finished."""
    if not state.is_file():
        return set()
    data = json.loads(state.read_text())
    recs = ([data["start"]] if data.get("start") else []) + [
        c for g in data.get("generations", []) for c in g["candidates"]]
    return {(c["generation"], c["index"]) for c in recs if c.get("loss") is not None}


def run_layout(layout: str, cases: list[Path], settings, device: str, work: Path,
               max_seconds: float) -> dict:
    state = work / layout.replace(":", "_") / "state.json"
    state.parent.mkdir(parents=True, exist_ok=True)
    finished: dict[int, float] = {}
    sims: list[float] = []
    resumed = _finished_candidates(state)
    t0 = time.perf_counter()

    def on_candidate(rec: dict) -> None:
        if (rec["generation"], rec["index"]) in resumed:
            return  # simulated by an earlier run: not timed here
        now = time.perf_counter() - t0
        finished[rec["generation"]] = now
        sims.extend(t.get("seconds", 0.0) for t in rec["cases"].values())
        print(f"  {layout} g{rec['generation']} c{rec['index']}: loss {rec['loss']:.4f} "
              f"[{rec.get('seconds', 0.0):.1f} s, {now:.0f} s in]", flush=True)

    if layout == "serial":
        executor = SerialExecutor()
    elif layout.startswith("dask:"):
        per_gpu = int(layout.split(":", 1)[1])
        gpus = visible_gpus() if device.startswith("cuda") else []
        if device.startswith("cuda") and not gpus:
            raise SystemExit("dask layouts on cuda need visible GPUs")
        bound = [g for g in gpus for _ in range(per_gpu)]
        executor = DaskExecutor(n_workers=max(len(bound), per_gpu), gpus=bound)
    else:
        raise SystemExit(f"unknown layout {layout!r} (serial or dask:K)")
    deadline = time.monotonic() + max_seconds
    stopped = False
    with executor, GpuSampler() as gpu:
        where = executor.describe()
        t_ready = time.perf_counter()
        try:
            result = fit_material(cases, settings, state_path=state, executor=executor,
                                  device=device, on_candidate=on_candidate,
                                  cancel=lambda: time.monotonic() > deadline)
        except Cancelled:
            result, stopped = None, True
        wall = time.perf_counter() - t_ready
    gens = sorted(finished)
    per_gen = {g: finished[g] - (finished[gens[i - 1]] if i else t_ready - t0)
               for i, g in enumerate(gens)}
    out = {"layout": layout, "executor": where, "wall_s": round(wall, 1),
           "stopped": stopped, "generations_s": {g: round(v, 1) for g, v in per_gen.items()},
           "simulations": len(sims), "sim_mean_s": round(statistics.fmean(sims), 2) if sims else None,
           "gpu": gpu.summary()}
    if result is not None:
        out.update(best_loss=result.loss, best=result.best["params"], best_x=result.best["x"],
                   best_at=[result.best["generation"], result.best["index"]])
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("cases", nargs="+", type=Path, help="fit cases (fit-material --prepare-only)")
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--layouts", default="serial,dask:1")
    ap.add_argument("--generations", type=int, default=8)
    ap.add_argument("--popsize", type=int, default=9)
    ap.add_argument("--particles", type=int, default=50_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", type=Path, default=Path("bench_fit_work"))
    ap.add_argument("--max-seconds", type=float, default=float("inf"),
                    help="stop each layout between candidates after this long (resumable)")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args(argv)

    settings = fit_settings(generations=args.generations, popsize=args.popsize,
                            particles=args.particles, seed=args.seed)
    print(f"{machine()}; device {args.device}; GPUs visible: {visible_gpus() or 'none'}")
    print(f"fit: {len(args.cases)} case(s) {[p.stem for p in args.cases]}, "
          f"{args.generations} x {args.popsize} candidates + start, {args.particles} particles")
    rows = []
    for layout in [s.strip() for s in args.layouts.split(",") if s.strip()]:
        print(f"{layout}:", flush=True)
        rows.append(run_layout(layout, args.cases, settings, args.device, args.work,
                               args.max_seconds))
        if args.json:
            args.json.write_text(json.dumps(rows, indent=2))
    base = rows[0]
    print(f"\n{'layout':<10} {'wall s':>8} {'x base':>7} {'sims':>5} {'s/sim':>6} "
          f"{'median gen s':>12}  same best as {base['layout']}  GPU")
    for r in rows:
        gens = [v for g, v in r["generations_s"].items() if g > 0]
        speed = base["wall_s"] / r["wall_s"] if r["wall_s"] else float("nan")
        same = ("stopped" if r["stopped"] or base["stopped"] else
                "yes" if r.get("best_x") == base.get("best_x") else
                f"no (loss {r['best_loss']:.4f} vs {base['best_loss']:.4f})")
        print(f"{r['layout']:<10} {r['wall_s']:>8.1f} {speed:>7.2f} {r['simulations']:>5} "
              f"{r['sim_mean_s'] or float('nan'):>6.2f} "
              f"{statistics.median(gens) if gens else float('nan'):>12.1f}  {same}  {r['gpu']}")
        print(f"  per generation (s): {r['generations_s']}")
        if "best" in r:
            print(f"  best loss {r['best_loss']:.4f} at g{r['best_at'][0]} c{r['best_at'][1]}: "
                  + "  ".join(f"{k}={v:.4g}" for k, v in r["best"].items()))


if __name__ == "__main__":
    main()
