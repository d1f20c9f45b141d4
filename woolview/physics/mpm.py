"""The AnisoMPM solver: explicit MLS-MPM with APIC transfers on Warp, 2D and 3D.

One substep (Hu et al. 2018 MLS-MPM, quadratic B-splines, APIC affine velocity):

1. particle to grid: the phase-field damage of each particle is advanced
   (AnisoMPM, Wolper et al. 2020: driving force from the tensile part of the
   undegraded Cauchy stress seen through ``A = I + alpha a a^T``, with ``a`` the
   fibre director rotated by the polar rotation of ``F``; ``d`` relaxes towards it
   at rate ``1/eta`` against the ``l0^2`` Laplacian regulariser), then mass,
   momentum, MLS stress and damage are scattered to the grid;
2. grid update: velocities, gravity, table friction, grippers (sticky kinematic
   colliders), a ground plane with Coulomb friction, slip walls;
3. grid to particle: velocity, APIC matrix ``C``, ``F <- (I + dt C) F``, positions
   and the damage Laplacian for the next substep.

Departures from the AnisoMPM reference code (``ziran2020/Projects/anisofracture``):
the damage update is explicit in the same substep loop (AnisoMPM's explicit
variant) but uses the Laplacian gathered in the previous substep's grid-to-particle
pass, which saves a grid pass; the fibre-stretch term is degraded by
``fibre_degradation * (1 - g)`` (AnisoMPM never degrades it, i.e. 0); plane stress
in 2D uses ``lambda = E nu / (1 - nu^2)``; ``inextensibility`` adds a cubic
stiffening of fibre stretch; grid sums are 64-bit fixed point so that GPU runs
repeat bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.errors import ConfigError, WoolviewError
from .material import MaterialParams

_FIXED = float(2**32)
GROUND_SLACK = 0.5
"""Grid nodes deeper than this many cells below a ground plane are held by it.
Holding the nodes on the plane itself would stop the wool a cell above it; the
particles themselves are kept out of the ground in the grid-to-particle pass."""


class SimulationError(WoolviewError):
    """The simulation cannot run or became unstable (NaN, particles left the grid)."""


@dataclass(frozen=True)
class Ground:
    """A half-space collider: points with ``normal . x < offset`` are inside the ground.

    Attributes
    ----------
    normal : (dim,) float
        Unit normal pointing out of the ground, into the air.
    offset : float
        ``normal . x`` on the ground surface, m.
    friction : float
        Coulomb coefficient (0: slip).
    """

    normal: tuple[float, ...]
    offset: float = 0.0
    friction: float = 0.4


@dataclass(frozen=True)
class Grippers:
    """Kinematic colliders in metres: discs (2D) or vertical cylinders (3D).

    Gripper ``k`` takes hold at ``centres[k]`` at ``start[k]``, moves with
    ``velocities[k]`` for ``duration[k]`` seconds, then stays until it lets go at
    ``release[k]``.  While it holds, grid nodes within ``radius[k]`` take its
    velocity (a sticky collider), and the particles inside it as it takes hold
    are held: they move with it and take no damage.  Before it starts and after it
    has let go it is not there: the nodes and the wool under it are free.

    Attributes
    ----------
    centres, velocities : (G, dim) float
        Start positions (m) and velocities (m/s); in 3D only x and y are used.
    start, duration, radius : (G,) float
        Seconds, seconds, metres.
    release : (G,) float, optional
        When each gripper lets go, s, no earlier than the end of its move; default
        infinity (it holds to the end).
    """

    centres: np.ndarray
    velocities: np.ndarray
    start: np.ndarray
    duration: np.ndarray
    radius: np.ndarray
    release: np.ndarray | None = None

    def __post_init__(self) -> None:
        c = np.asarray(self.centres, float)
        if c.ndim != 2 or c.shape[1] not in (2, 3):
            raise ConfigError(f"gripper centres must be (G, 2) or (G, 3), got {c.shape}")
        g = len(c)
        for name in ("velocities",):
            if np.asarray(getattr(self, name)).shape != c.shape:
                raise ConfigError(f"gripper {name} must have shape {c.shape}")
        for name in ("start", "duration", "radius"):
            if np.asarray(getattr(self, name)).shape != (g,):
                raise ConfigError(f"gripper {name} must have shape ({g},)")
        if np.any(np.asarray(self.radius) <= 0):
            raise ConfigError("gripper radius must be positive")
        if np.any(np.asarray(self.duration) < 0) or np.any(np.asarray(self.start) < 0):
            raise ConfigError("gripper start and duration must not be negative")
        rel = np.full(g, np.inf) if self.release is None else np.asarray(self.release, float)
        if rel.shape != (g,):
            raise ConfigError(f"gripper release must have shape ({g},)")
        ends = np.asarray(self.start, float) + np.asarray(self.duration, float)
        if np.any(np.isnan(rel)) or np.any(rel < ends - 1e-9):
            raise ConfigError("a gripper cannot let go before the end of its move")
        object.__setattr__(self, "release", rel)  # frozen

    def __len__(self) -> int:
        return len(self.centres)

    @property
    def end_time(self) -> float:
        if len(self) == 0:
            return 0.0
        return float(np.max(np.asarray(self.start) + np.asarray(self.duration)))

    def centres_at(self, t: float) -> np.ndarray:
        """``(G, dim)`` gripper positions at time ``t`` (s), m."""
        s = np.clip(t - np.asarray(self.start), 0.0, np.asarray(self.duration))
        return np.asarray(self.centres) + np.asarray(self.velocities) * s[:, None]

    def held_by(self, positions: np.ndarray, *, at_start: bool = False) -> np.ndarray:
        """``(N,)`` int32: the gripper holding each particle at rest (the nearest whose
        disc it lies in), or -1. With ``at_start``, only the grippers that take hold
        at t = 0 count (the others take hold later, in the solver)."""
        pos = np.asarray(positions, float)
        held = np.full(len(pos), -1, np.int32)
        if len(self) == 0:
            return held
        best = np.full(len(pos), np.inf)
        starts = np.asarray(self.start, float)
        for k in range(len(self)):  # a handful of grippers, vectorised over particles
            if at_start and starts[k] > 0.0:
                continue
            d = np.linalg.norm(pos[:, :2] - np.asarray(self.centres)[k, :2], axis=1)
            take = (d < self.radius[k]) & (d < best)
            held[take] = k
            best[take] = d[take]
        return held


def stable_dt(material: MaterialParams, *, dx: float, plane_stress: bool,
              pull_speed: float = 0.0, cfl: float = 0.35) -> float:
    """The largest substep (s) the explicit scheme takes for this material and grid.

    ``cfl * dx / (c + pull_speed)`` with ``c`` the fastest elastic wave, capped by
    the viscous limit ``rho dx^2 / (8 viscosity)`` and the phase-field limit
    ``eta / (1 + 8 l0^2/dx^2)`` of the explicit damage update.
    """
    c = material.wave_speed(plane_stress=plane_stress)
    dt = cfl * dx / (c + pull_speed)
    if material.viscosity > 0:
        dt = min(dt, material.density * dx * dx / (8.0 * material.viscosity))
    dt = min(dt, 0.5 * material.eta / (1.0 + 8.0 * (material.l0 / dx) ** 2))
    return dt


class MPMSolver:
    """State and substep of one AnisoMPM simulation on a Warp device.

    Parameters
    ----------
    positions : (N, dim) float
        Particle positions at rest, m; ``dim`` is 2 or 3.
    volumes : (N,) float
        Rest volumes, m^3 (2D: area times the sheet thickness).
    fibres : (N, dim) float
        Unit fibre directions at rest.
    material : MaterialParams
    dx : float
        Grid spacing, m.
    lo, hi : (dim,) float
        Corners of the simulation domain, m; particles may not leave it.
    dt : float
        Substep, s (see :func:`stable_dt`).
    grippers : Grippers, optional
    gravity : (dim,) float, optional
        Gravity vector, m/s^2 (default zero).
    ground : Ground, optional
    support_friction : bool
        2D top view: Coulomb friction ``material.friction * material.gravity``
        against a table under the sheet (gravity is out of the plane).
    plane_stress : bool
        2D only: plane-stress Lamé lambda.
    damage : bool
        Evolve the phase field (False: elasticity only).
    device : str
        ``"cpu"`` or ``"cuda"`` / ``"cuda:N"``.
    """

    def __init__(
        self,
        positions: np.ndarray,
        volumes: np.ndarray,
        fibres: np.ndarray,
        material: MaterialParams,
        *,
        dx: float,
        lo: np.ndarray,
        hi: np.ndarray,
        dt: float,
        grippers: Grippers | None = None,
        gravity: np.ndarray | None = None,
        ground: Ground | None = None,
        support_friction: bool = False,
        plane_stress: bool = True,
        damage: bool = True,
        device: str = "cpu",
    ) -> None:
        pos = np.ascontiguousarray(positions, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] not in (2, 3):
            raise ConfigError(f"positions must be (N, 2) or (N, 3), got {pos.shape}")
        n, dim = pos.shape
        if n == 0:
            raise SimulationError("no particles to simulate")
        vol = np.asarray(volumes, np.float64).reshape(-1)
        fib = np.asarray(fibres, np.float64)
        if vol.shape != (n,) or fib.shape != (n, dim):
            raise ConfigError("volumes must be (N,) and fibres (N, dim) like positions")
        if not np.all(np.isfinite(pos)) or not np.all(vol > 0):
            raise ConfigError("particle positions must be finite and volumes positive")
        norm = np.linalg.norm(fib, axis=1)
        if np.any(norm < 1e-9):
            raise ConfigError("every particle needs a non-zero fibre direction")
        fib = fib / norm[:, None]
        if not (dx > 0 and math.isfinite(dx)):
            raise ConfigError(f"grid spacing must be positive, got {dx}")
        if not (dt > 0 and math.isfinite(dt)):
            raise ConfigError(f"time step must be positive, got {dt}")
        lo = np.asarray(lo, np.float64).reshape(dim)
        hi = np.asarray(hi, np.float64).reshape(dim)
        if np.any(pos.min(0) < lo + dx) or np.any(pos.max(0) > hi - dx):
            raise ConfigError("particles must lie inside the domain, one cell from its border")

        import warp as wp

        if wp.config.log_level == wp.LOG_INFO:
            # Warp's start-up banner and per-module load lines would land on the
            # command line's stdout; warnings and errors still show
            wp.config.log_level = wp.LOG_WARNING
        wp.init()
        try:
            self.device = wp.get_device(device)
        except (RuntimeError, ValueError) as exc:
            raise ConfigError(f"Warp device {device!r} is not available: {exc}") from None
        self.dim = dim
        self.dt = float(dt)
        self.dx = float(dx)
        self.material = material
        self.lo, self.hi = lo, hi
        self.shape = tuple(int(math.ceil((hi[d] - lo[d]) / dx)) + 1 for d in range(dim))
        if int(np.prod(self.shape)) > 400_000_000:
            raise SimulationError(f"grid of {self.shape} nodes is too large; use fewer particles")
        self.grippers = grippers if grippers is not None else Grippers(
            np.zeros((0, dim)), np.zeros((0, dim)), np.zeros(0), np.zeros(0), np.zeros(0)
        )
        self.held = self.grippers.held_by(pos, at_start=True)
        self.steps = 0
        self._graphs: dict[int, object] = {}
        self._wp = wp

        if dim == 2:
            from . import _kernels2d as K
        else:
            from . import _kernels3d as K
        self._K = K
        mat_t = wp.mat22 if dim == 2 else wp.mat33
        vec_t = wp.vec2 if dim == 2 else wp.vec3
        dev = self.device
        rho = material.density
        mass = rho * vol
        m_ref = float(mass.mean())

        ident = np.tile(np.eye(dim, dtype=np.float32), (n, 1, 1))
        self.x = wp.array(pos.astype(np.float32), dtype=vec_t, device=dev)
        self.v = wp.zeros(n, dtype=vec_t, device=dev)
        self.C = wp.zeros(n, dtype=mat_t, device=dev)
        self.F = wp.array(ident, dtype=mat_t, device=dev)
        if dim == 2:
            self.fibre = wp.array(fib.astype(np.float32), dtype=vec_t, device=dev)
        else:
            self.fibre = wp.array(_fibre_frames(fib).astype(np.float32), dtype=mat_t, device=dev)
        self.d = wp.zeros(n, dtype=float, device=dev)
        self.lap = wp.zeros(n, dtype=float, device=dev)
        self.drive = wp.zeros(n, dtype=float, device=dev)
        self.vol0 = wp.array(vol.astype(np.float32), dtype=float, device=dev)
        self.mass = wp.array(mass.astype(np.float32), dtype=float, device=dev)
        self.held_wp = wp.array(self.held, dtype=wp.int32, device=dev)
        self.step_wp = wp.zeros(1, dtype=wp.int32, device=dev)
        self.flag = wp.zeros(1, dtype=wp.int32, device=dev)
        self.gsum = wp.zeros((*self.shape, dim + 3), dtype=wp.int64, device=dev)
        self.gv = wp.zeros(self.shape, dtype=vec_t, device=dev)
        self.gd = wp.zeros(self.shape, dtype=float, device=dev)
        g = self.grippers
        gc = np.zeros((max(len(g), 1), dim), np.float32)
        gvel = np.zeros_like(gc)
        if len(g):
            gc[: len(g)] = np.asarray(g.centres, np.float32)[:, :dim]
            gvel[: len(g)] = np.asarray(g.velocities, np.float32)[:, :dim]
        pad = max(len(g), 1)
        self.g_c0 = wp.array(gc, dtype=vec_t, device=dev)
        self.g_vel = wp.array(gvel, dtype=vec_t, device=dev)
        self.g_start = wp.array(_padded(g.start, pad), dtype=float, device=dev)
        self.g_dur = wp.array(_padded(g.duration, pad), dtype=float, device=dev)
        self.g_radius = wp.array(_padded(g.radius, pad), dtype=float, device=dev)
        # float32 has no trouble with inf: "holds to the end" compares as never released
        self.g_release = wp.array(_padded(g.release, pad), dtype=float, device=dev)

        mu = material.shear_modulus
        k = K.Constants()
        k.dt = self.dt
        k.mu = mu
        k.lam = material.lame_lambda(plane_stress=plane_stress and dim == 2)
        k.kf = material.fibre_scale * mu
        k.ks = mu
        k.kt = mu
        k.rho_f = material.inextensibility
        k.fibre_deg = material.fibre_degradation
        k.alpha = material.alpha
        k.inv_sigc2 = 1.0 / material.sigma_crit**2
        k.l0sq = material.l0**2
        k.dt_over_eta = self.dt / material.eta
        k.zeta = material.zeta
        k.residual = material.residual
        k.viscosity = material.viscosity
        k.damping_factor = math.exp(-material.damping * self.dt)
        k.support_mu_g_dt = (
            material.friction * material.gravity * self.dt if support_friction else 0.0
        )
        k.ground_mu = ground.friction if ground is not None else 0.0
        k.damage_on = 1 if damage else 0
        self._k = k
        gi = K.GridInfo()
        gi.lo = vec_t(*lo.astype(np.float32))
        gi.dx = self.dx
        gi.inv_dx = 1.0 / self.dx
        gi.nx, gi.ny = self.shape[0], self.shape[1]
        if dim == 3:
            gi.nz = self.shape[2]
        gi.wall = 2
        gi.ground_slack = GROUND_SLACK
        gi.scale_m = _FIXED / m_ref
        gi.scale_p = _FIXED / m_ref  # momentum resolution: m_ref * 1 m/s / 2^32
        gi.scale_w = _FIXED
        self._gi = gi
        grav = np.zeros(dim, np.float32) if gravity is None else np.asarray(gravity, np.float32)
        self._gravity = vec_t(*grav)
        if ground is not None:
            gn = np.asarray(ground.normal, np.float64).reshape(dim)
            gn = gn / np.linalg.norm(gn)
            self._ground = (vec_t(*gn.astype(np.float32)), float(ground.offset), 1)
        else:
            self._ground = (vec_t(*np.zeros(dim, np.float32)), 0.0, 0)

    # ---- stepping --------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated time, s."""
        return self.steps * self.dt

    @property
    def num_particles(self) -> int:
        return self.x.shape[0]

    def _substep(self) -> None:
        wp, K = self._wp, self._K
        n = self.num_particles
        self.gsum.zero_()
        wp.launch(K.p2g, dim=n, device=self.device, inputs=[
            self.x, self.v, self.C, self.F, self.fibre, self.d, self.lap, self.drive,
            self.vol0, self.mass, self.held_wp, self._k, self._gi, self.gsum])
        gn, goff, gon = self._ground
        wp.launch(K.grid_update, dim=self.shape, device=self.device, inputs=[
            self.gsum, self.step_wp, self._k, self._gi, self.g_c0, self.g_vel, self.g_start,
            self.g_dur, self.g_radius, self.g_release, len(self.grippers), self._gravity, gn,
            goff, gon, self.gv, self.gd])
        wp.launch(K.g2p, dim=n, device=self.device, inputs=[
            self.x, self.v, self.C, self.F, self.lap, self.held_wp, self.step_wp, self.g_vel,
            self.g_start, self.g_dur, self.g_release, self.g_c0, self.g_radius,
            len(self.grippers), self._k, self._gi, self.gv, self.gd, gn, goff, gon, self.flag])
        wp.launch(K.advance_step, dim=1, device=self.device, inputs=[self.step_wp])

    def prepare(self, count: int | None = None) -> None:
        """Compile the kernels now (Warp compiles on first use, and caches) and, on
        CUDA, capture the graph of ``count`` substeps, so that timing the steps
        afterwards measures only the simulation."""
        self._wp.load_module(self._K, device=self.device)
        if count and self.device.is_cuda and int(count) not in self._graphs:
            self._capture(int(count))

    def _capture(self, count: int):
        wp = self._wp
        with wp.ScopedCapture(device=self.device) as capture:
            for _ in range(count):
                self._substep()
        self._graphs[count] = capture.graph
        return capture.graph

    def step(self, count: int = 1) -> None:
        """Advance ``count`` substeps.

        On CUDA the ``count`` substeps are captured once into a CUDA graph and
        replayed, with every array staying on the device.
        """
        count = int(count)
        if count <= 0:
            return
        wp = self._wp
        if self.device.is_cuda:
            graph = self._graphs.get(count)
            if graph is None:
                wp.load_module(self._K, device=self.device)
                graph = self._capture(count)
            wp.capture_launch(graph)
        else:
            for _ in range(count):
                self._substep()
        self.steps += count

    def check(self) -> None:
        """Raise :class:`SimulationError` if the state went non-finite or left the grid."""
        flag = int(self.flag.numpy()[0])
        if flag & 1:
            raise SimulationError(
                f"simulation became unstable by t = {self.time:.4f} s (NaN positions, or wool "
                "moving more than a grid cell in one substep); "
                "lower solver.cfl or the stiffness, or raise the viscosity"
            )
        if flag & 2:
            raise SimulationError(
                f"particles left the simulation domain by t = {self.time:.4f} s; "
                "the pull moves the wool beyond the grid or the simulation blew up"
            )

    def synchronize(self) -> None:
        self._wp.synchronize_device(self.device)

    # ---- state ---------------------------------------------------------------
    def positions(self) -> np.ndarray:
        """``(N, dim)`` float32 particle positions, m."""
        return self.x.numpy()

    def velocities(self) -> np.ndarray:
        """``(N, dim)`` float32 particle velocities, m/s."""
        return self.v.numpy()

    def damage(self) -> np.ndarray:
        """``(N,)`` float32 phase-field damage in [0, 1]."""
        return self.d.numpy()

    def driving_force(self) -> np.ndarray:
        """``(N,)`` float32: the largest crack driving force ``D~`` each particle saw
        (0 where the stress never passed ``sigma_crit``)."""
        return self.drive.numpy()

    def deformation_gradients(self) -> np.ndarray:
        """``(N, dim, dim)`` float32 deformation gradients."""
        return self.F.numpy()


def _padded(values: np.ndarray, size: int) -> np.ndarray:
    out = np.zeros(size, np.float32)
    v = np.asarray(values, np.float32).reshape(-1)
    out[: len(v)] = v
    return out


def _fibre_frames(fibres: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` orthonormal frames with the fibre as first column."""
    a = fibres / np.linalg.norm(fibres, axis=1, keepdims=True)
    helper = np.where(np.abs(a[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    c = np.cross(a, helper)
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    b = np.cross(c, a)
    return np.stack([a, b, c], axis=2)
