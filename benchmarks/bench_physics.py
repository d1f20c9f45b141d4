"""Speed of the AnisoMPM fracture simulator (thesis ch. 5) on Warp, with a plain
NumPy MLS-MPM step as the baseline in the same run.

Run ``python benchmarks/bench_physics.py`` (CPU) or, on a GPU machine,
``python benchmarks/bench_physics.py --devices cpu,cuda --full-run``.

Scene: a 2D plane-stress sheet shaped like a fleece (an ellipse of 1.2 x 0.5 m, the
size of a fleece on the rig) with N particles on a jittered lattice, fibre
directions drawn per 5 cm patch, default material, two grippers pulling its right
end at 0.1 m/s; dx is twice the particle spacing.  Each size is timed after a
warm-up (compilation and, on CUDA, the CUDA-graph capture are not counted): the
median of 5 timings of ``--steps`` substeps, each followed by a device sync.

Baseline: one explicit MLS-MPM substep written in NumPy (fixed-corotated
elasticity, APIC, quadratic B-splines, ``np.add.at`` scatter; no fibres, no
damage), timed over a few substeps on the same particles.  It does less physics
than the Warp step, so the speed-up is a lower bound.

``--full-run`` times what the issue asks for: one 50,000-particle run of 7,000
substeps through :func:`woolview.physics.simulate` (20 frames recorded, one CUDA
graph per frame), reported as wall time with and without preparation.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

try:
    import woolview  # noqa: F401
except ImportError:  # running from a checkout without an install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import machine  # noqa: E402

from woolview.physics.material import MaterialParams  # noqa: E402
from woolview.physics.mpm import Grippers, MPMSolver, stable_dt  # noqa: E402

WIDTH, HEIGHT = 1.2, 0.5  # m
THICKNESS = 0.04


def fleece_sheet(n: int, seed: int = 0):
    """About ``n`` particles in an ellipse, with patchy fibre directions."""
    area = math.pi * WIDTH * HEIGHT / 4
    s = math.sqrt(area / n)
    xs = np.arange(s / 2, WIDTH, s)
    ys = np.arange(s / 2, HEIGHT, s)
    gx, gy = np.meshgrid(xs, ys)
    inside = ((gx - WIDTH / 2) / (WIDTH / 2)) ** 2 + ((gy - HEIGHT / 2) / (HEIGHT / 2)) ** 2 <= 1
    rng = np.random.default_rng(seed)
    pos = np.column_stack([gx[inside], gy[inside]]) + rng.uniform(-0.25, 0.25, (inside.sum(), 2)) * s
    patch = (pos // 0.05).astype(int)
    angle = np.random.default_rng(seed + 1).uniform(0, np.pi, (100, 100))[patch[:, 0], patch[:, 1]]
    fibres = np.column_stack([np.cos(angle), np.sin(angle)])
    return pos + 0.1, fibres, s


def make_solver(n: int, device: str, material: MaterialParams):
    pos, fibres, s = fleece_sheet(n)
    dx = 2 * s
    speed = 0.1
    r = 0.03
    grippers = Grippers(
        centres=np.array([[0.1 + WIDTH - 0.08, 0.1 + HEIGHT * 0.35],
                          [0.1 + WIDTH - 0.08, 0.1 + HEIGHT * 0.65]]),
        velocities=np.array([[speed, 0.0], [speed, 0.0]]),
        start=np.zeros(2), duration=np.full(2, 10.0), radius=np.full(2, r))
    dt = stable_dt(material, dx=dx, plane_stress=True, pull_speed=speed)
    lo = np.array([0.0, 0.0])
    hi = np.array([0.2 + WIDTH + 1.2, 0.2 + HEIGHT])
    sim = MPMSolver(pos, np.full(len(pos), s * s * THICKNESS), fibres, material, dx=dx, lo=lo,
                    hi=hi, dt=dt, grippers=grippers, support_friction=True, device=device)
    return sim, pos, dx, dt


def time_warp(n: int, device: str, steps: int, repeats: int = 5) -> tuple[float, int, str]:
    material = MaterialParams()
    sim, pos, _, _ = make_solver(n, device, material)
    sim.prepare(steps)
    sim.step(steps)  # warm-up: caches, first graph launch
    sim.synchronize()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        sim.step(steps)
        sim.synchronize()
        times.append(time.perf_counter() - t)
    sim.check()
    return steps / statistics.median(times), len(pos), str(sim.device)


# ---- the NumPy baseline: a plain MLS-MPM substep --------------------------------

class NumpyMPM:
    """Explicit 2D MLS-MPM, fixed-corotated, APIC, quadratic B-splines."""

    def __init__(self, pos, dx, dt, material: MaterialParams, shape):
        self.x = pos.copy()
        self.v = np.zeros_like(pos)
        self.C = np.zeros((len(pos), 2, 2))
        self.F = np.tile(np.eye(2), (len(pos), 1, 1))
        self.dx, self.dt, self.shape = dx, dt, shape
        self.mu = material.shear_modulus
        self.lam = material.lame_lambda(plane_stress=True)
        s = dx / 2
        self.vol = s * s * THICKNESS
        self.m = material.density * self.vol

    def step(self):
        dx, dt = self.dx, self.dt
        inv = 1.0 / dx
        base = (self.x * inv - 0.5).astype(int)
        fx = self.x * inv - base
        w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1) ** 2, 0.5 * (fx - 0.5) ** 2]
        U, sig, Vt = np.linalg.svd(self.F)
        R = U @ Vt
        J = sig.prod(axis=1)
        P = 2 * self.mu * (self.F - R) + (self.lam * (J - 1) * J)[:, None, None] * np.linalg.inv(
            self.F).transpose(0, 2, 1)
        stress = -dt * self.vol * 4 * inv * inv * (P @ self.F.transpose(0, 2, 1))
        affine = stress + self.m * self.C
        nx, ny = self.shape
        gm = np.zeros(nx * ny)
        gp = np.zeros((nx * ny, 2))
        for i in range(3):
            for j in range(3):
                wt = w[i][:, 0] * w[j][:, 1]
                dpos = (np.array([i, j]) - fx) * dx
                idx = (base[:, 0] + i) * ny + base[:, 1] + j
                np.add.at(gm, idx, wt * self.m)
                np.add.at(gp, idx, wt[:, None] * (self.m * self.v + np.einsum("nab,nb->na", affine, dpos)))
        ok = gm > 0
        gv = np.zeros_like(gp)
        gv[ok] = gp[ok] / gm[ok, None]
        new_v = np.zeros_like(self.v)
        B = np.zeros_like(self.C)
        for i in range(3):
            for j in range(3):
                wt = w[i][:, 0] * w[j][:, 1]
                dpos = (np.array([i, j]) - fx) * dx
                g = gv[(base[:, 0] + i) * ny + base[:, 1] + j]
                new_v += wt[:, None] * g
                B += wt[:, None, None] * np.einsum("na,nb->nab", g, dpos)
        self.v = new_v
        self.C = 4 * inv * inv * B
        self.x = self.x + dt * new_v
        self.F = (np.eye(2) + dt * self.C) @ self.F


def time_numpy(n: int, steps: int = 3) -> tuple[float, int]:
    material = MaterialParams()
    pos, _, s = fleece_sheet(n)
    dx = 2 * s
    dt = stable_dt(material, dx=dx, plane_stress=True)
    shape = (int((0.2 + WIDTH + 1.2) / dx) + 2, int((0.2 + HEIGHT) / dx) + 2)
    sim = NumpyMPM(pos, dx, dt, material, shape)
    sim.step()
    t = time.perf_counter()
    for _ in range(steps):
        sim.step()
    return steps / (time.perf_counter() - t), len(pos)


def full_run(device: str, particles: int = 50_000, substeps: int = 7_000, frames: int = 20) -> None:
    from woolview.physics import SolverSettings, build_body, parse_pull, simulate

    h, w = 1028, 2464
    yy, xx = np.mgrid[0:h, 0:w]
    mask = ((xx - 1300) / 1050.0) ** 2 + ((yy - 514) / 480.0) ** 2 <= 1
    rng = np.random.default_rng(0)
    grey = (120 + 60 * np.sin(xx / 3.0 + np.sin(yy / 40.0) * 4) + rng.normal(0, 10, (h, w)))
    image = np.clip(np.dstack([grey, grey * 0.8, grey * 0.6]), 0, 255).astype(np.uint8)
    t0 = time.perf_counter()
    body = build_body(image, mask, particles=particles)
    t_body = time.perf_counter() - t0
    material = MaterialParams()
    dx = 2 * body.spacing
    dt = stable_dt(material, dx=dx, plane_stress=True, pull_speed=0.1)
    duration = substeps * dt  # grippers move for the whole run: 7000 substeps exactly
    pull = parse_pull({"grippers": [
        {"position": [2250, 350], "radius": 40, "direction": [1, 0], "speed": 0.1, "duration": duration},
        {"position": [2250, 680], "radius": 40, "direction": [1, 0], "speed": 0.1, "duration": duration},
    ]})
    solver = SolverSettings(dt=dt * 1.0000001, hold_time=0.0)
    t1 = time.perf_counter()
    res = simulate(body, pull, solver=solver, frames=frames, device=device)
    wall = time.perf_counter() - t1
    info = res.info
    print(f"\nfull run on {info['device']}: {info['particles']} particles, {info['substeps']} substeps, "
          f"{frames} frames, grid {info['grid']}, dt {info['dt_s']:.2e} s, simulated "
          f"{info['simulated_seconds']:.2f} s")
    print(f"  body (SLIC, directions, particles): {t_body:.2f} s")
    print(f"  simulate(): {wall:.2f} s wall, of which prepare (compile/load + graph capture) "
          f"{info['prepare_seconds']:.2f} s and stepping {info['run_seconds']:.2f} s "
          f"({info['steps_per_second']:.0f} steps/s, {info['particle_steps_per_second']:.3g} "
          "particle-steps/s, frames copied to the host included)")
    print(f"  damage: max {res.damage[-1].max():.3f}, fraction > 0.5: {np.mean(res.damage[-1] > 0.5):.4f}")


def check(device: str) -> None:
    """The fracture checks of tests/test_physics_mpm.py on ``device``: a sheet pulled
    with fibres at +45 and -45 degrees (crack tangent from the structure tensor of
    the damage on the rest lattice), twice, to show the run repeats bit for bit."""
    material = MaterialParams()
    s, speed, duration = 0.004, 0.2, 0.4
    ax = np.arange(0.0, 0.24, s) + s / 2 + 0.05
    ay = np.arange(0.0, 0.08, s) + s / 2 + 0.05
    gx, gy = np.meshgrid(ax, ay)
    pos = np.column_stack([gx.ravel(), gy.ravel()])
    out = []
    for deg in (45.0, -45.0, 45.0):
        a = np.deg2rad(deg)
        grippers = Grippers(np.array([[0.07, 0.09], [0.27, 0.09]]), np.array([[0.0, 0.0], [speed, 0.0]]),
                            np.zeros(2), np.full(2, duration), np.full(2, 0.02))
        dt = stable_dt(material, dx=2 * s, plane_stress=True, pull_speed=speed)
        sim = MPMSolver(pos, np.full(len(pos), s * s * THICKNESS), np.tile([np.cos(a), np.sin(a)], (len(pos), 1)),
                        material, dx=2 * s, lo=[0.0, 0.0], hi=[0.5, 0.18], dt=dt, grippers=grippers,
                        support_friction=True, device=device)
        per = math.ceil(duration / dt / 8)
        for _ in range(8):
            sim.step(per)
        sim.check()
        d = sim.damage().reshape(len(ay), len(ax))
        dy, dxg = np.gradient(d)
        jxx, jyy, jxy = (dxg * dxg).sum(), (dy * dy).sum(), (dxg * dy).sum()
        tangent = (np.degrees(0.5 * np.arctan2(2 * jxy, jxx - jyy)) + 90.0) % 180.0
        out.append((deg, tangent, sim.positions(), sim.damage()))
    same = np.array_equal(out[0][2], out[2][2]) and np.array_equal(out[0][3], out[2][3])
    print(f"check on {device}: fibres +45 -> crack {out[0][1]:.1f} deg, fibres -45 -> crack "
          f"{out[1][1]:.1f} deg; repeated run identical: {same}")
    moved = {}
    for name, start, release in (("held", 0.0, np.inf), ("let go", 0.0, 0.05),
                                 ("taking hold later", 0.03, np.inf)):
        grippers = Grippers(np.array([[0.07, 0.09], [0.27, 0.09]]), np.array([[0.0, 0.0], [speed, 0.0]]),
                            np.array([0.0, start]), np.full(2, 0.05), np.full(2, 0.02),
                            release=np.array([np.inf, release]))
        dt = stable_dt(material, dx=2 * s, plane_stress=True, pull_speed=speed)
        sim = MPMSolver(pos, np.full(len(pos), s * s * THICKNESS), np.tile([1.0, 0.0], (len(pos), 1)),
                        material, dx=2 * s, lo=[0.0, 0.0], hi=[0.5, 0.18], dt=dt, grippers=grippers,
                        support_friction=True, device=device)
        under = grippers.held_by(pos) == 1
        per = math.ceil((start + 0.15) / dt / 4)
        for _ in range(4):
            sim.step(per)
        sim.check()
        moved[name] = 1000.0 * float((sim.positions()[under] - pos[under])[:, 0].mean())
    print(f"check on {device}: wool under a gripper pulled 10 mm moved "
          + ", ".join(f"{v:.2f} mm {k}" for k, v in moved.items()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--devices", default="cpu", help="comma-separated Warp devices (cpu, cuda)")
    ap.add_argument("--sizes", default="10000,50000,200000", help="particle counts")
    ap.add_argument("--steps", type=int, default=0, help="substeps per timing (default: by device)")
    ap.add_argument("--numpy-max", type=int, default=200_000, help="largest size for the NumPy baseline")
    ap.add_argument("--full-run", action="store_true", help="time a 50k-particle, 7000-substep run")
    ap.add_argument("--check", action="store_true", help="fracture and repeatability checks per device")
    ap.add_argument("--full-run-devices", default="", help="only these devices for --full-run")
    args = ap.parse_args()
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    print(f"machine: {machine()}; Warp {wp.__version__}")
    devices = [d.strip() for d in args.devices.split(",") if d.strip()]
    for d in devices:
        if d.startswith("cuda"):
            print(f"  {d}: {wp.get_device(d).name}")
    sizes = [int(s) for s in args.sizes.split(",")]
    rows = []
    for n in sizes:
        if n <= args.numpy_max:
            sps, count = time_numpy(n)
            rows.append(("numpy (baseline)", count, sps))
        for d in devices:
            steps = args.steps or (1000 if d.startswith("cuda") else max(5, int(4e6 / n)))
            try:
                sps, count, name = time_warp(n, d, steps)
            except Exception as exc:  # report and go on with the other devices and sizes
                print(f"warp on {d} with {n} particles failed: {type(exc).__name__}: {exc}")
                continue
            rows.append((f"warp {name}", count, sps))
    print()
    print(f"| {'backend':<18} | {'particles':>9} | {'steps/s':>9} | {'particle-steps/s':>16} |")
    print(f"| {'-' * 18} | {'-' * 9}:| {'-' * 9}:| {'-' * 16}:|")
    for name, n, sps in rows:
        print(f"| {name:<18} | {n:>9,} | {sps:>9.1f} | {sps * n:>16.3g} |")
    for wanted, run in ((args.check, check), (args.full_run, full_run)):
        if not wanted:
            continue
        for d in devices:
            if run is full_run and args.full_run_devices and d not in args.full_run_devices.split(","):
                continue
            try:
                run(d)
            except Exception as exc:
                import traceback

                traceback.print_exc()
                print(f"{run.__name__} on {d} failed: {type(exc).__name__}: {exc}")


if __name__ == "__main__":
    main()
