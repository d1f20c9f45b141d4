"""Fibre clusters, fibre directions (structure tensor vs thesis eq. 5.1), particles
and the body builder."""

import numpy as np
import pytest

from woolview.core.errors import ConfigError, EmptyMaskError
from woolview.physics.body import (
    build_body,
    fibre_clusters,
    fibre_directions,
    sample_in_mask,
    to_grey,
)


def stripes(angle_deg, shape=(300, 400), period=7.0, seed=0):
    """Grey stripes running along ``angle_deg`` (image axes, y down) plus noise."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    a = np.deg2rad(angle_deg)
    across = xx * -np.sin(a) + yy * np.cos(a)
    rng = np.random.default_rng(seed)
    g = 0.5 + 0.4 * np.sin(2 * np.pi * across / period) + rng.normal(0, 0.05, xx.shape)
    return (np.clip(g, 0, 1) * 255).astype(np.uint8)


def inner_mask(shape=(300, 400), border=20):
    m = np.zeros(shape, bool)
    m[border:-border, border:-border] = True
    return m


def angle_error(a, b):
    return np.abs((np.asarray(a) - b + 90.0) % 180.0 - 90.0)


@pytest.mark.parametrize("angle", [0.0, 30.0, 90.0, 120.0])
def test_structure_tensor_finds_stripe_direction(angle):
    img = stripes(angle)
    labels = fibre_clusters(np.dstack([img] * 3), inner_mask(), n_clusters=40)
    assert labels.max() >= 15
    field = fibre_directions(to_grey(img), labels)
    err = angle_error(field.angles_deg()[1:], angle)
    assert err.max() < 3.0  # measured: under 1 degree
    assert np.median(field.coherence[1:]) > 0.9


@pytest.mark.parametrize("angle", [0.0, 30.0, 90.0, 120.0])
def test_gradient_sum_of_eq_5_1_cancels_and_points_across(angle):
    img = stripes(angle)
    labels = fibre_clusters(np.dstack([img] * 3), inner_mask(), n_clusters=40)
    field = fibre_directions(to_grey(img), labels, method="gradient_sum")
    # the two sides of every stripe cancel: what is left is a few percent of the
    # gradient magnitude (measured: median 1-3%) ...
    assert field.coherence[1:].max() < 0.1
    assert np.median(field.coherence[1:]) < 0.04
    # ... and it points across the stripes, not along them (measured: median 88 deg)
    err = angle_error(field.angles_deg()[1:], angle)
    assert np.median(err) > 60.0


def test_clusters_cover_the_mask_only():
    img = stripes(45.0)
    mask = inner_mask()
    labels = fibre_clusters(img, mask, n_clusters=60)
    assert np.all(labels[~mask] == 0) and np.all(labels[mask] > 0)
    assert set(np.unique(labels[mask])) == set(range(1, labels.max() + 1))


def test_sample_in_mask_count_spacing_seed():
    mask = inner_mask()
    pts, spacing = sample_in_mask(mask, count=5000, seed=3)
    assert abs(len(pts) - 5000) / 5000 < 0.01
    inside = mask[np.clip(pts[:, 1].astype(int), 0, 299), np.clip(pts[:, 0].astype(int), 0, 399)]
    assert inside.mean() > 0.99
    assert abs(spacing - np.sqrt(mask.sum() / 5000)) < 0.05 * spacing
    again, _ = sample_in_mask(mask, count=5000, seed=3)
    other, _ = sample_in_mask(mask, count=5000, seed=4)
    assert np.array_equal(pts, again) and not np.array_equal(pts, other)


def test_build_body_2d_and_3d():
    img = np.dstack([stripes(60.0)] * 3)
    mask = inner_mask()
    body = build_body(img, mask, particles=3000, mm_per_px=1.0, thickness=0.03, n_clusters=30)
    assert body.dim == 2 and abs(len(body) - 3000) < 60
    assert np.allclose(np.linalg.norm(body.fibres, axis=1), 1.0)
    assert angle_error(np.degrees(np.arctan2(body.fibres[:, 1], body.fibres[:, 0])), 60.0).max() < 3
    area = mask.sum() * 1e-6
    assert abs(body.volumes.sum() - area * 0.03) < 0.03 * area * 0.03
    assert np.allclose(body.positions, body.rest_px * 1e-3)
    slab = build_body(img, mask, particles=3000, dim=3, mm_per_px=1.0, thickness=0.03, n_clusters=30)
    assert slab.dim == 3 and slab.positions.shape[1] == 3
    assert 0.0 <= slab.positions[:, 2].min() and slab.positions[:, 2].max() <= 0.03
    assert abs(slab.volumes.sum() - area * 0.03) < 0.05 * area * 0.03
    assert np.allclose(slab.fibres[:, 2], 0.0)


def test_build_body_bad_inputs():
    img = np.dstack([stripes(0.0)] * 3)
    with pytest.raises(EmptyMaskError):
        build_body(img, np.zeros(img.shape[:2], bool), particles=100)
    with pytest.raises(ConfigError, match="differ in size"):
        build_body(img, np.ones((10, 10), bool), particles=100)
    with pytest.raises(ConfigError, match="particle count"):
        build_body(img, inner_mask(), particles=0)
    with pytest.raises(ConfigError, match="dim"):
        build_body(img, inner_mask(), particles=100, dim=4)
    with pytest.raises(ConfigError, match="method"):
        fibre_directions(to_grey(img), np.ones(img.shape[:2], int), method="sobel")
