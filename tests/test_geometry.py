import numpy as np

from woolview.core.geometry import best_rotation, clip_singular_values, rotation_from_sums


def _rot(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def test_best_rotation_recovers_rotations_in_batches():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(7, 4, 2))
    thetas = rng.uniform(-np.pi, np.pi, 7)
    truth = np.stack([_rot(t) for t in thetas])
    dst = np.einsum("nij,nkj->nki", truth, src)
    np.testing.assert_allclose(best_rotation(src, dst), truth, atol=1e-12)


def test_best_rotation_is_proper_on_a_mirrored_set():
    src = np.random.default_rng(1).normal(size=(6, 2))
    rot = best_rotation(src, src * np.array([1.0, -1.0]))
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)


def test_weights_and_valid_ignore_outliers_even_nan():
    rng = np.random.default_rng(2)
    src = rng.normal(size=(10, 2))
    dst = src @ _rot(0.7).T
    dst[0] = [50.0, -80.0]
    dst[1] = np.nan
    w = np.ones(10)
    w[:2] = 0.0
    np.testing.assert_allclose(best_rotation(src, dst, weights=w), _rot(0.7), atol=1e-12)
    valid = w > 0
    np.testing.assert_allclose(best_rotation(src, dst, valid=valid), _rot(0.7), atol=1e-12)


def test_undetermined_rotation_is_identity():
    np.testing.assert_array_equal(rotation_from_sums(0.0, 0.0), np.eye(2))
    np.testing.assert_array_equal(best_rotation(np.zeros((3, 2)), np.ones((3, 2))), np.eye(2))


def test_clip_singular_values_is_the_svd_clip_and_keeps_orientation():
    rng = np.random.default_rng(3)
    m = rng.normal(size=(500, 2, 2)) * rng.uniform(0.05, 4.0, (500, 1, 1))
    m[:3] = [np.eye(2), np.diag([3.0, 3.0]), np.diag([1.0, -0.2])]  # repeated and mirrored
    u, s, vt = np.linalg.svd(m)
    ref = u @ (np.clip(s, 0.5, 2.0)[..., None] * vt)
    out = clip_singular_values(m, 0.5, 2.0)
    np.testing.assert_allclose(out, ref, atol=1e-12)
    np.testing.assert_allclose(np.sign(np.linalg.det(out)), np.sign(np.linalg.det(m)))
    np.testing.assert_allclose(clip_singular_values(m, 0.0, np.inf), m, atol=1e-12)
    np.testing.assert_allclose(np.linalg.svd(out, compute_uv=False),
                               np.clip(s, 0.5, 2.0), atol=1e-12)
