"""The AnisoMPM solver on Warp's CPU backend (or the device ``WOOLVIEW_TEST_DEVICE``
names): settling, fracture along fibres, damage bounds, determinism and blow-up
detection, on small lattices."""

import math
from functools import partial

import numpy as np
import pytest
from helpers import sim_device

pytest.importorskip("warp")

from woolview.core.errors import ConfigError  # noqa: E402
from woolview.physics.material import MaterialParams  # noqa: E402
from woolview.physics.mpm import Ground, Grippers, SimulationError, stable_dt  # noqa: E402
from woolview.physics.mpm import MPMSolver as _MPMSolver  # noqa: E402

MPMSolver = partial(_MPMSolver, device=sim_device())

SPACING = 0.004  # m between particles; the grid is twice that
DX = 2 * SPACING


def lattice(lo, size, spacing=SPACING):
    axes = [np.arange(0.0, s, spacing) + spacing / 2 + o for o, s in zip(lo, size)]
    grids = np.meshgrid(*axes, indexing="xy")
    return np.column_stack([g.ravel() for g in grids]), [len(a) for a in axes]


def pull_bar(fibre_deg, *, frames=8, duration=0.4, speed=0.2, material=None):
    """A 24 x 8 cm sheet held by a fixed gripper on the left and pulled to the right
    by another, lying on a table (top view, plane stress)."""
    material = material or MaterialParams()
    pos, (nx, ny) = lattice((0.05, 0.05), (0.24, 0.08))
    a = np.deg2rad(fibre_deg)
    fibres = np.tile([np.cos(a), np.sin(a)], (len(pos), 1))
    r, cy = 0.02, 0.09
    grippers = Grippers(
        centres=np.array([[0.05 + r, cy], [0.29 - r, cy]]),
        velocities=np.array([[0.0, 0.0], [speed, 0.0]]),
        start=np.zeros(2), duration=np.full(2, duration), radius=np.full(2, r))
    dt = stable_dt(material, dx=DX, plane_stress=True, pull_speed=speed)
    sim = MPMSolver(pos, np.full(len(pos), SPACING**2 * 0.04), fibres, material, dx=DX,
                    lo=[0.0, 0.0], hi=[0.5, 0.18], dt=dt, grippers=grippers,
                    support_friction=True)
    per_frame = math.ceil(duration / dt / frames)
    history = [sim.damage()]
    for _ in range(frames):
        sim.step(per_frame)
        sim.check()
        history.append(sim.damage())
    return pos, (nx, ny), np.array(history), sim


def crack_tangent(damage, shape):
    """Orientation (degrees, [0, 180)) of the crack on the rest lattice: the structure
    tensor of the damage field, whose leading axis is across the crack."""
    nx, ny = shape
    gy, gx = np.gradient(damage.reshape(ny, nx))
    jxx, jyy, jxy = (gx * gx).sum(), (gy * gy).sum(), (gx * gy).sum()
    across = 0.5 * np.arctan2(2 * jxy, jxx - jyy)
    coherence = np.hypot(jxx - jyy, 2 * jxy) / (jxx + jyy)
    return (np.degrees(across) + 90.0) % 180.0, coherence


def angle_between(a, b):
    return abs((a - b + 90.0) % 180.0 - 90.0)


class TestSettle:
    def test_block_settles_on_the_ground_2d(self):
        mat = MaterialParams(youngs_modulus=2e4, density=100.0, fibre_scale=1.0, damping=5.0)
        pos, _ = lattice((0.1, 0.02), (0.2, 0.08))  # 2 cm above the ground y = 0
        dt = stable_dt(mat, dx=DX, plane_stress=True)
        sim = MPMSolver(pos, np.full(len(pos), SPACING**2 * 0.04), np.tile([1.0, 0.0], (len(pos), 1)),
                        mat, dx=DX, lo=[0.0, -0.04], hi=[0.4, 0.2], dt=dt, gravity=[0.0, -9.81],
                        ground=Ground((0.0, 1.0), 0.0, 0.5), damage=False)
        sim.step(math.ceil(0.6 / dt))
        low1 = sim.positions()[:, 1].min()
        sim.step(math.ceil(0.4 / dt))
        sim.check()
        p = sim.positions()
        # the lowest particles sit half a spacing above the plane, as at rest: no
        # sinking into it, no hovering above it, no creeping down once settled
        assert 0.0 <= p[:, 1].min() <= SPACING
        assert abs(p[:, 1].min() - low1) < 0.05 * DX
        assert np.abs(sim.velocities()).max() < 0.02
        height = np.ptp(p[:, 1])
        assert abs(height - (0.08 - SPACING)) < 0.05 * 0.08  # it did not collapse

    def test_slab_settles_on_the_table_3d(self):
        mat = MaterialParams(youngs_modulus=2e4, density=100.0, fibre_scale=1.0, damping=5.0)
        s = 0.01
        pos, _ = lattice((0.1, 0.1, 0.02), (0.12, 0.08, 0.05), spacing=s)
        dt = stable_dt(mat, dx=2 * s, plane_stress=False)
        sim = MPMSolver(pos, np.full(len(pos), s**3), np.tile([1.0, 0.0, 0.0], (len(pos), 1)), mat,
                        dx=2 * s, lo=[0.0, 0.0, -0.06], hi=[0.32, 0.28, 0.2], dt=dt,
                        gravity=[0.0, 0.0, -9.81], ground=Ground((0.0, 0.0, 1.0), 0.0, 0.5),
                        damage=False)
        sim.step(math.ceil(0.6 / dt))
        sim.check()
        p = sim.positions()
        assert 0.0 <= p[:, 2].min() <= s
        assert np.abs(sim.velocities()).max() < 0.02

    def test_unloaded_sheet_stays_whole(self):
        # a sheet lying on the table with a gripper that never moves: no stress, no damage
        mat = MaterialParams()
        pos, _ = lattice((0.05, 0.05), (0.1, 0.06))
        dt = stable_dt(mat, dx=DX, plane_stress=True)
        sim = MPMSolver(pos, np.full(len(pos), SPACING**2 * 0.04), np.tile([1.0, 0.0], (len(pos), 1)),
                        mat, dx=DX, lo=[0.0, 0.0], hi=[0.2, 0.16], dt=dt, support_friction=True,
                        grippers=Grippers(np.array([[0.1, 0.08]]), np.zeros((1, 2)), np.zeros(1),
                                          np.ones(1), np.array([0.015])))
        sim.step(400)
        sim.check()
        assert sim.damage().max() == 0.0 and sim.driving_force().max() == 0.0
        assert np.abs(sim.positions() - pos).max() < 1e-6


@pytest.fixture(scope="module")
def runs():
    """The bar pulled with its fibres at 0, 90, 45 and -45 degrees, once for the module."""
    return {deg: pull_bar(deg) for deg in (0, 90, 45, -45)}


class TestFracture:
    def test_pull_across_fibres_cuts_the_bar_along_them(self, runs):
        pos, shape, hist, _ = runs[90]
        tangent, coherence = crack_tangent(hist[-1], shape)
        assert angle_between(tangent, 90.0) < 10.0 and coherence > 0.5
        torn = pos[hist[-1] > 0.5]
        # a clean cut through the whole width, away from the grippers
        mid = torn[(torn[:, 0] > 0.12) & (torn[:, 0] < 0.26)]
        assert np.ptp(mid[:, 1]) > 0.9 * (0.08 - SPACING)

    def test_pull_along_fibres_splits_along_them(self, runs):
        pos, shape, hist, _ = runs[0]
        tangent, _ = crack_tangent(hist[-1], shape)
        assert angle_between(tangent, 0.0) < 20.0
        tangent90, _ = crack_tangent(runs[90][2][-1], runs[90][1])
        assert angle_between(tangent, tangent90) > 70.0

    def test_turning_the_fibres_turns_the_crack(self, runs):
        t_pos, _ = crack_tangent(runs[45][2][-1], runs[45][1])
        t_neg, _ = crack_tangent(runs[-45][2][-1], runs[-45][1])
        # the crack follows the fibres, bent a little towards the perpendicular of
        # the pull (measured: 57 and 120 degrees)
        assert angle_between(t_pos, 45.0) < 20.0 and 35.0 < t_pos < 70.0
        assert angle_between(t_neg, 135.0) < 20.0 and 110.0 < t_neg < 145.0
        assert abs((t_pos + t_neg) - 180.0) < 4.0  # mirror images
        assert angle_between(t_pos, t_neg) > 50.0

    def test_damage_is_bounded_monotone_and_only_where_stressed(self, runs):
        from scipy.spatial import cKDTree

        for deg, (pos, _, hist, sim) in runs.items():
            assert hist.min() >= 0.0 and hist.max() <= 1.0
            assert hist[-1].max() > 0.99  # it did break
            assert np.all(np.diff(hist, axis=0) >= 0.0)  # damage never heals
            stressed = pos[sim.driving_force() > 0]
            assert len(stressed) < 0.7 * len(pos)
            # the l0 regulariser widens a crack by a cell or two, no further
            dist, _ = cKDTree(stressed).query(pos[hist[-1] > 0.05])
            assert dist.max() <= 2.0 * DX, deg


def stretch_and_let_go(release, *, hold=0.1, start=0.0):
    """The 24 x 8 cm sheet stretched by 1 cm between a fixed gripper and a moving one,
    which takes hold at ``start`` and lets go at ``release``: how far the wool under
    it moved, mean x, m."""
    material = MaterialParams()
    pos, _ = lattice((0.05, 0.05), (0.24, 0.08))
    r, cy, speed, duration = 0.02, 0.09, 0.2, 0.05
    grippers = Grippers(
        centres=np.array([[0.05 + r, cy], [0.29 - r, cy]]),
        velocities=np.array([[0.0, 0.0], [speed, 0.0]]), start=np.array([0.0, start]),
        duration=np.full(2, duration), radius=np.full(2, r), release=np.array([np.inf, release]))
    dt = stable_dt(material, dx=DX, plane_stress=True, pull_speed=speed)
    sim = MPMSolver(pos, np.full(len(pos), SPACING**2 * 0.04), np.tile([1.0, 0.0], (len(pos), 1)),
                    material, dx=DX, lo=[0.0, 0.0], hi=[0.5, 0.18], dt=dt, grippers=grippers,
                    support_friction=True)
    under = grippers.held_by(pos) == 1
    assert np.any(sim.held == 1) == (start == 0.0)  # a later gripper takes hold as it starts
    sim.step(math.ceil((start + duration + hold) / dt))
    sim.check()
    return float((sim.positions()[under] - pos[under])[:, 0].mean())


class TestRuns:
    def test_a_gripper_lets_go(self):
        kept = stretch_and_let_go(np.inf)
        assert kept == pytest.approx(0.01, abs=2e-4)  # held: moved with the gripper
        let_go = stretch_and_let_go(0.05)
        assert let_go < 0.005  # the stretched sheet pulled its wool back
        assert stretch_and_let_go(np.inf, start=0.03) == pytest.approx(0.01, abs=2e-4)
        # where a later gripper's disc overlaps one that holds from the start, the wool
        # in the overlap is held by the first from the start
        pos, _ = lattice((0.05, 0.05), (0.1, 0.05))
        overlap = Grippers(np.array([[0.08, 0.075], [0.10, 0.075]]), np.zeros((2, 2)),
                           np.array([0.0, 0.5]), np.ones(2), np.full(2, 0.02))
        sim = MPMSolver(pos, np.full(len(pos), SPACING**2 * 0.04),
                        np.tile([1.0, 0.0], (len(pos), 1)), MaterialParams(), dx=DX,
                        lo=[0.0, 0.0], hi=[0.2, 0.15], dt=1e-4, grippers=overlap)
        in_first = np.linalg.norm(pos - [0.08, 0.075], axis=1) < 0.02
        assert np.all(sim.held[in_first] == 0) and np.all(sim.held[~in_first] == -1)
        assert np.any(overlap.held_by(pos)[in_first] == 1)  # at rest, the nearest disc
        with pytest.raises(ConfigError, match="let go before the end"):
            Grippers(np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1), np.ones(1), np.ones(1),
                     release=np.array([0.5]))

    def test_same_input_same_bits(self):
        a = pull_bar(90, frames=2, duration=0.15)
        b = pull_bar(90, frames=2, duration=0.15)
        assert np.array_equal(a[3].positions(), b[3].positions())
        assert np.array_equal(a[2], b[2])

    def test_blow_up_raises(self):
        mat = MaterialParams()
        pos, _ = lattice((0.05, 0.05), (0.1, 0.05))
        sim = MPMSolver(pos, np.full(len(pos), SPACING**2 * 0.04), np.tile([1.0, 0.0], (len(pos), 1)),
                        mat, dx=DX, lo=[0.0, 0.0], hi=[0.2, 0.15],
                        dt=40 * stable_dt(mat, dx=DX, plane_stress=True),
                        grippers=Grippers(np.array([[0.1, 0.075]]), np.array([[2.0, 0.0]]),
                                          np.zeros(1), np.ones(1), np.array([0.02])))
        with pytest.raises(SimulationError, match="became unstable by t = .* grid cell in one substep"):
            for _ in range(50):
                sim.step(20)
                sim.check()

    def test_bad_inputs(self):
        mat = MaterialParams()
        pos, _ = lattice((0.05, 0.05), (0.04, 0.04))
        fib = np.tile([1.0, 0.0], (len(pos), 1))
        vol = np.full(len(pos), 1e-6)
        with pytest.raises(SimulationError, match="no particles"):
            MPMSolver(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), mat, dx=DX, lo=[0, 0],
                      hi=[1, 1], dt=1e-4)
        with pytest.raises(ConfigError, match="inside the domain"):
            MPMSolver(pos, vol, fib, mat, dx=DX, lo=[0.06, 0.0], hi=[1, 1], dt=1e-4)
        with pytest.raises(ConfigError, match="fibre direction"):
            MPMSolver(pos, vol, np.zeros_like(fib), mat, dx=DX, lo=[0, 0], hi=[1, 1], dt=1e-4)
        with pytest.raises(ConfigError, match="time step"):
            MPMSolver(pos, vol, fib, mat, dx=DX, lo=[0, 0], hi=[1, 1], dt=-1.0)
        with pytest.raises(ConfigError, match="radius"):
            Grippers(np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1), np.ones(1), np.zeros(1))
