import numpy as np
import pytest

from helpers import smooth_warp
from woolview.core.errors import EmptyMaskError, TooFewMatchesError
from woolview.deform import (
    build_arap_solver,
    fit_affine,
    fit_arap,
    fit_tps,
    grid_mesh,
)
from woolview.deform.arap import cotangent_weights

H, W = 500, 800


def _mask():
    yy, xx = np.mgrid[0:H, 0:W]
    return ((xx - 400) / 360.0) ** 2 + ((yy - 250) / 220.0) ** 2 < 1


def _points(n, seed=0, mask=None):
    rng = np.random.default_rng(seed)
    mask = _mask() if mask is None else mask
    pts = rng.uniform([0, 0], [W - 1, H - 1], (n * 4, 2))
    pts = pts[mask[pts[:, 1].astype(int), pts[:, 0].astype(int)]]
    return pts[:n]


def _rigid(xy, deg=7.0, t=(20.0, -11.0)):
    th = np.deg2rad(deg)
    r = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    return xy @ r.T + np.asarray(t)


def test_mesh_covers_mask_and_interpolates_linear_functions():
    mask = _mask()
    mesh = grid_mesh(mask, 16)
    ys, xs = np.nonzero(mask)
    pts = np.column_stack([xs, ys]).astype(float)
    ids, w = mesh.locate(pts)
    assert (ids >= 0).all()
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    assert (w > -1e-9).all(), "every mask pixel must fall inside a mesh triangle"
    f = mesh.vertices @ np.array([[0.3, -1.2], [2.0, 0.7]]) + [5.0, -3.0]
    np.testing.assert_allclose(
        mesh.interpolate(f, pts[::97]), pts[::97] @ np.array([[0.3, -1.2], [2.0, 0.7]]) + [5, -3],
        atol=1e-9,
    )
    # outside the mesh the nearest triangle's affine map is extended
    far = np.array([[0.0, 0.0], [W - 1.0, H - 1.0]])
    np.testing.assert_allclose(mesh.interpolate(mesh.vertices, far), far, atol=1e-9)


def test_mesh_keeps_largest_component_and_rejects_empty():
    mask = np.zeros((200, 300), bool)
    mask[20:120, 20:150] = True
    mask[150:170, 250:280] = True
    mesh = grid_mesh(mask, 10)
    assert mesh.vertices[:, 0].max() <= 160
    with pytest.raises(EmptyMaskError):
        grid_mesh(np.zeros((50, 50), bool))


def test_cotangent_weights_on_lattice():
    mesh = grid_mesh(np.ones((100, 100), bool), 20)
    w = cotangent_weights(mesh.vertices, mesh.triangles)
    np.testing.assert_allclose(w.toarray(), w.toarray().T)
    # axis edges of a right-isoceles lattice weigh 1 inside, diagonals 0
    assert set(np.round(np.unique(w.data), 6)) <= {0.5, 1.0}


@pytest.mark.parametrize("kind", ["rigid", "similarity", "affine"])
def test_global_fits_are_exact(kind):
    p = _points(50)
    a = {"rigid": np.array([[0.96, -0.28], [0.28, 0.96]]),
         "similarity": 1.3 * np.array([[0.96, -0.28], [0.28, 0.96]]),
         "affine": np.array([[1.1, 0.2], [-0.1, 0.9]])}[kind]
    q = p @ a.T + [3.0, 4.0]
    model = fit_affine(p, q, kind=kind)
    np.testing.assert_allclose(model.transform(p), q, atol=1e-8)


def test_rigid_fit_has_no_reflection():
    p = _points(30)
    q = p * [-1.0, 1.0]
    m = fit_affine(p, q, kind="rigid")
    assert np.linalg.det(m.matrix[:, :2]) > 0


def test_arap_reproduces_a_rigid_motion():
    mask = _mask()
    p = _points(300)
    d = fit_arap(p, _rigid(p), mask, spacing=16, iterations=100, tol=1e-4)
    test = _points(500, seed=9)
    err = np.linalg.norm(d.transform(test) - _rigid(test), axis=1)
    assert err.max() < 0.02, err.max()


def test_arap_reproduces_a_smooth_nonrigid_motion():
    mask = _mask()
    p = _points(800)
    d = fit_arap(p, smooth_warp(p), mask, spacing=12, iterations=100, tol=1e-3)
    test = _points(1000, seed=5)
    err = np.linalg.norm(d.transform(test) - smooth_warp(test), axis=1)
    print("ARAP smooth warp held-out error mean %.3f p99 %.3f" % (err.mean(), np.percentile(err, 99)))
    assert err.mean() < 0.6
    assert np.percentile(err, 99) < 3.0


def test_arap_allow_scale_follows_uniform_stretch():
    mask = _mask()
    p = _points(300)
    q = 1.25 * p + [10.0, 5.0]
    classic = fit_arap(p, q, mask, iterations=200, tol=1e-4)
    scaled = fit_arap(p, q, mask, allow_scale=True, iterations=200, tol=1e-4)
    test = _points(300, seed=4)
    truth = 1.25 * test + [10.0, 5.0]
    e_scaled = np.linalg.norm(scaled.transform(test) - truth, axis=1).max()
    e_classic = np.linalg.norm(classic.transform(test) - truth, axis=1).max()
    assert e_scaled < 0.05
    assert e_scaled < e_classic


def _stretch_along_x(xy, x0=400.0, factor=1.35):
    """Points right of ``x0`` stretched along x by ``factor``; the rest moved rigidly."""
    out = np.asarray(xy, np.float64).copy()
    right = out[:, 0] > x0
    out[right, 0] = x0 + factor * (out[right, 0] - x0)
    return out + [6.0, -4.0]


def test_stretch_zone_follows_an_anisotropic_stretch_where_rigid_cells_cannot():
    from woolview.deform import stretch_at_tear

    mask = _mask()
    p = _points(500)
    q = _stretch_along_x(p)
    rigid = fit_arap(p, q, mask, iterations=300, tol=1e-4)
    removed = np.zeros(mask.shape, bool)
    removed[:, 700:] = mask[:, 700:]  # "removed wool" at the stretched end
    stretched = stretch_at_tear(rigid, removed, q, 330.0, iterations=300, tol=1e-4)
    zone = stretched.solver.stretch
    v = stretched.mesh.vertices
    assert zone[v[:, 0] > 500].all() and not zone[v[:, 0] < 300].any()
    assert stretched.solver._lu is rigid.solver._lu  # the same factorised system
    assert rigid.solver.stretch is None
    test = _points(400, seed=5)
    test = test[test[:, 0] > 520]
    truth = _stretch_along_x(test)
    e_rigid = np.linalg.norm(rigid.transform(test) - truth, axis=1)
    e_stretch = np.linalg.norm(stretched.transform(test) - truth, axis=1)
    assert np.median(e_stretch) < 0.5 * np.median(e_rigid)
    assert np.median(e_stretch) < 1.0
    # a refit starts without the zone (it belongs to the fit that found it)
    again = stretched.refit(p, q, iterations=300, tol=1e-4)
    assert again.solver.stretch is None
    np.testing.assert_allclose(again.transform(test), rigid.transform(test), atol=0.5)


def test_stretch_zone_needs_removed_wool_near_the_mesh():
    from woolview.deform import stretch_at_tear

    mask = _mask()
    p = _points(200)
    q = _rigid(p)
    d = fit_arap(p, q, mask)
    assert stretch_at_tear(d, np.zeros(mask.shape, bool), q, 50.0) is d
    far = np.zeros(mask.shape, bool)
    far[0, 0] = True  # outside the fleece, farther than the zone from every vertex
    assert stretch_at_tear(d, far, q, 5.0) is d


def test_arap_refit_matches_a_fresh_solve():
    mask = _mask()
    p = _points(400)
    q = smooth_warp(p)
    d = fit_arap(p, q, mask, iterations=200, tol=1e-5)
    q2 = q.copy()
    q2[10] += [25.0, -10.0]
    moved = d.refit(p, q2, iterations=200, tol=1e-5)
    assert moved.solver is d.solver  # same handles: the factorisation is reused
    fresh = fit_arap(p, q2, mask, iterations=200, tol=1e-5)
    test = _points(400, seed=2)
    np.testing.assert_allclose(moved.transform(test), fresh.transform(test), atol=0.05)
    # the handle pulled its surroundings, far parts stay
    near = np.linalg.norm(test - p[10], axis=1) < 30
    far = np.linalg.norm(test - p[10], axis=1) > 300
    shift = np.linalg.norm(moved.transform(test) - d.transform(test), axis=1)
    assert shift[near].mean() > 3 * shift[far].mean()


def test_arap_refit_with_new_handles_rebuilds_on_the_same_mesh():
    mask = _mask()
    p = _points(400)
    d = fit_arap(p, smooth_warp(p), mask, iterations=200, tol=1e-5)
    p2 = np.vstack([p, [[300.0, 200.0]]])
    q2 = smooth_warp(p2)
    q2[-1] += [15.0, 0.0]
    w = np.ones(len(p2))
    w[-1] = 5.0
    moved = d.refit(p2, q2, confidence=w, iterations=200, tol=1e-5)
    assert moved.mesh is d.mesh and moved.solver is not d.solver
    assert moved.solver.n_handles == len(p2)
    fresh = fit_arap(p2, q2, mask, confidence=w, iterations=200, tol=1e-5)
    test = _points(200, seed=3)
    np.testing.assert_allclose(moved.transform(test), fresh.transform(test), atol=0.05)


@pytest.mark.parametrize("scale", [2, 4, 3])
def test_dense_map_preview_samples_the_full_map(scale):
    """A preview map is the full map at every scale-th pixel (exact for ARAP lattices
    the scale divides, the generic path otherwise), for ARAP and TPS alike."""
    mask = _mask()
    p = _points(300)
    for d in (fit_arap(p, smooth_warp(p), mask), fit_tps(p, smooth_warp(p))):
        full = d.dense_map(mask.shape, mask)
        small = d.dense_map(mask.shape, mask, scale=scale)
        assert small[0].shape == full[0][::scale, ::scale].shape
        np.testing.assert_allclose(small[0], full[0][::scale, ::scale], atol=0.05, equal_nan=True)
        np.testing.assert_allclose(small[1], full[1][::scale, ::scale], atol=0.05, equal_nan=True)


def test_arap_dense_map_contract():
    mask = _mask()
    p = _points(300)
    d = fit_arap(p, smooth_warp(p), mask)
    mx, my = d.dense_map(mask.shape, mask)
    assert mx.dtype == np.float32 and mx.shape == mask.shape
    assert np.isnan(mx[~mask]).all() and np.isfinite(mx[mask]).all()
    ys, xs = np.nonzero(mask)
    sel = np.random.default_rng(0).choice(len(xs), 2000)
    ref = d.transform(np.column_stack([xs[sel], ys[sel]]).astype(float))
    np.testing.assert_allclose(mx[ys[sel], xs[sel]], ref[:, 0], atol=1e-3)
    np.testing.assert_allclose(my[ys[sel], xs[sel]], ref[:, 1], atol=1e-3)


def test_arap_solver_energy_decreases():
    mask = _mask()
    p = _points(300)
    q = smooth_warp(p)
    solver = build_arap_solver(grid_mesh(mask, 16), p)
    x = solver.initial_guess(q)
    energies = []
    for _ in range(8):
        rot = solver.local_step(x)
        energies.append(solver.energy(x, rot, q))
        x = solver.global_step(rot, q)
    assert all(b <= a + 1e-6 for a, b in zip(energies, energies[1:]))


def test_arap_local_energy_from_edge_sums_equals_the_direct_energy():
    # the solver takes its energies from the local step's sums; they must be the
    # module docstring's energy, with rigid, scaled and stretching cells alike
    mask = _mask()
    p = _points(300)
    q = smooth_warp(p)
    rng = np.random.default_rng(5)
    for allow_scale in (False, True):
        solver = build_arap_solver(grid_mesh(mask, 16), p, allow_scale=allow_scale)
        zone = rng.random(solver.mesh.n_vertices) < 0.3
        for s in (solver, solver.with_stretch(zone)):
            x = s.initial_guess(q) + rng.normal(scale=2.0, size=(s.mesh.n_vertices, 2))
            rot, e = s._local(x, q)
            np.testing.assert_allclose(rot, s.local_step(x))
            np.testing.assert_allclose(e, s.energy(x, rot, q), rtol=1e-10)
            # the global step's right-hand side: sum_j w (R_i + R_j) e_ij / 2
            r = 0.5 * (rot[s.edge_i] + rot[s.edge_j])
            b = s.edge_w[:, None] * np.einsum("nab,nb->na", r, s.rest_edges)
            rhs = np.column_stack([np.bincount(s.edge_i, b[:, k], s.mesh.n_vertices)
                                   for k in range(2)]) + s.handle_rhs(q)
            np.testing.assert_allclose(s.global_step(rot, q), s._lu.solve(rhs), atol=1e-8)


def test_too_few_matches():
    with pytest.raises(TooFewMatchesError):
        fit_arap(np.zeros((2, 2)), np.zeros((2, 2)), _mask())
    with pytest.raises(TooFewMatchesError):
        fit_tps(np.zeros((2, 2)), np.zeros((2, 2)))
    with pytest.raises(TooFewMatchesError):
        fit_affine(np.zeros((2, 2)), np.zeros((2, 2)))
    with pytest.raises(TooFewMatchesError, match="collinear"):
        line = np.column_stack([np.arange(10.0), np.arange(10.0)])
        fit_affine(line, line)


def test_tps_exact_on_affine_and_close_on_smooth():
    p = _points(400)
    q = p @ np.array([[1.05, 0.1], [-0.05, 0.95]]).T + [4.0, 2.0]
    t = fit_tps(p, q, smoothing=0.0)
    test = _points(300, seed=7)
    np.testing.assert_allclose(
        t.transform(test), test @ np.array([[1.05, 0.1], [-0.05, 0.95]]).T + [4.0, 2.0], atol=1e-4
    )
    s = fit_tps(p, smooth_warp(p), smoothing=1.0)
    err = np.linalg.norm(s.transform(test) - smooth_warp(test), axis=1)
    assert err.mean() < 0.5


def test_tps_thins_large_match_sets():
    p = _points(3000)
    t = fit_tps(p, smooth_warp(p), max_controls=500)
    assert len(t.controls) <= 500
    mx, my = t.dense_map((H, W), _mask(), step=8)
    assert np.isfinite(mx[_mask()]).all()
