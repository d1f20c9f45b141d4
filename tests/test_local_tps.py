"""The batched local thin-plate spline (woolview.deform.local_tps) against SciPy's
RBFInterpolator with the same neighbours, kernel and polynomial."""

import numpy as np
import pytest
from scipy.interpolate import RBFInterpolator

import woolview.deform.local_tps as local_tps
from woolview.deform.local_tps import local_thin_plate_spline


def _scipy(points, values, at, k):
    return RBFInterpolator(points, values, neighbors=k, kernel="thin_plate_spline")(at)


def _data(n, seed=0, extent=2000.0):
    rng = np.random.default_rng(seed)
    p = rng.uniform(0, extent, (n, 2))
    v = np.column_stack([20 * np.sin(p[:, 0] / 300), 0.05 * p[:, 1] + rng.normal(0, 1, n)])
    return p, v, rng


@pytest.mark.parametrize("n, q, k", [(40, 60, 32), (600, 3000, 32), (200, 500, 8), (35, 80, 35)])
def test_equals_scipy_rbf_interpolator(n, q, k):
    p, v, rng = _data(n)
    at = rng.uniform(-100, 2100, (q, 2))  # extrapolation too
    got = local_thin_plate_spline(p, v, at, k)
    want = _scipy(p, v, at, k)
    assert got.shape == (q, 2)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-8 * np.abs(want).max())


def test_ties_for_the_kth_neighbour_are_broken_as_scipy_breaks_them():
    """On a regular grid many points tie for the k-th nearest; another pick is another
    spline (px apart where it extrapolates)."""
    yy, xx = np.mgrid[0:400:8, 0:640:8]
    p = np.column_stack([xx.ravel(), yy.ravel()]).astype(np.float64)
    v = np.column_stack([0.001 * (p[:, 0] - 300) ** 2, np.sin(p[:, 1] / 40) * 5])
    gy, gx = np.mgrid[0:480:16, 0:720:16]
    at = np.column_stack([gx.ravel(), gy.ravel()]).astype(np.float64)
    np.testing.assert_allclose(local_thin_plate_spline(p, v, at, 32), _scipy(p, v, at, 32),
                               rtol=0, atol=1e-7)


def test_one_value_per_point_and_more_neighbours_than_points():
    p, v, rng = _data(20, seed=3)
    at = rng.uniform(0, 2000, (50, 2))
    got = local_thin_plate_spline(p, v[:, 0], at, 32)  # k is cut to the 20 points
    np.testing.assert_allclose(got[:, 0], _scipy(p, v[:, 0], at, 20), atol=1e-8)


def test_chunks_and_threads_change_nothing(monkeypatch):
    p, v, rng = _data(900, seed=1)
    at = rng.uniform(0, 2000, (4000, 2))
    many = local_thin_plate_spline(p, v, at, 32)
    monkeypatch.setattr(local_tps, "_CHUNK", 10**6)
    one = local_thin_plate_spline(p, v, at, 32)
    np.testing.assert_array_equal(many, one)


def test_interpolates_its_points_and_reproduces_an_affine_map():
    p, _, rng = _data(300, seed=2)
    a = np.array([[1.02, 0.1], [-0.05, 0.97]])
    v = p @ a.T + [4.0, -7.0]
    np.testing.assert_allclose(local_thin_plate_spline(p, v, p, 32), v, atol=1e-6)
    at = rng.uniform(0, 2000, (400, 2))
    np.testing.assert_allclose(local_thin_plate_spline(p, v, at, 32), at @ a.T + [4.0, -7.0],
                               atol=1e-6)


def test_points_on_one_line_are_singular():
    p = np.column_stack([np.linspace(0, 100, 40), np.full(40, 5.0)])
    with pytest.raises(np.linalg.LinAlgError):
        local_thin_plate_spline(p, p, [[50.0, 20.0]], 32)
    with pytest.raises(np.linalg.LinAlgError):  # as SciPy says
        _scipy(p, p, [[50.0, 20.0]], 32)


def test_bad_input():
    p, v, _ = _data(10)
    with pytest.raises(ValueError, match="at least 3"):
        local_thin_plate_spline(p, v, p, 2)
    with pytest.raises(ValueError, match="10 points but 9 values"):
        local_thin_plate_spline(p, v[:9], p, 5)
    assert local_thin_plate_spline(p, v, np.zeros((0, 2)), 5).shape == (0, 2)
    inf_point = p.copy()
    inf_point[3, 0] = np.inf
    nan_value = v.copy()
    nan_value[2, 1] = np.nan
    for bad in ((p, v, [[np.nan, 1.0]]), (inf_point, v, p), (p, nan_value, p)):
        with pytest.raises(ValueError, match="finite"):
            local_thin_plate_spline(*bad, 5)
