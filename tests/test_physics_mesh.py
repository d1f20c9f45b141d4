"""Fleece meshes: extruded from a mask, sampled, aligned, deformed, written."""

import numpy as np
import pytest
from skimage.draw import ellipse

from woolview.core.errors import ConfigError, EmptyMaskError
from woolview.physics.mesh import (
    align_mesh,
    deform_mesh,
    export_mesh,
    load_mesh,
    mesh_from_mask,
    sample_in_mesh,
)

M_PER_PX = 0.001


@pytest.fixture(scope="module")
def mask():
    m = np.zeros((300, 500), bool)
    rr, cc = ellipse(150, 250, 100, 200)
    m[rr, cc] = True
    m[140:160, 240:270] = False  # a hole
    return m


@pytest.fixture(scope="module")
def prism(mask):
    return mesh_from_mask(mask, thickness=0.04, m_per_px=M_PER_PX)


def test_extruded_mask_is_closed_and_has_the_mask_volume(mask, prism):
    assert prism.is_watertight and prism.is_winding_consistent
    assert prism.volume == pytest.approx(mask.sum() * M_PER_PX**2 * 0.04, rel=0.02)
    lo, hi = prism.bounds
    assert lo[2] == 0.0 and hi[2] == pytest.approx(0.04)
    # the hole stays a hole: no vertex of the top face inside it
    top = prism.vertices[prism.vertices[:, 2] > 0.02][:, :2] / M_PER_PX
    assert not np.any((top[:, 0] > 243) & (top[:, 0] < 267) & (top[:, 1] > 143) & (top[:, 1] < 157))


def test_particles_sampled_inside(mask, prism):
    pts, spacing, how = sample_in_mesh(prism, count=3000, seed=0)
    assert how == "volume" and abs(len(pts) - 3000) / 3000 < 0.1
    px = np.round(pts[:, :2] / M_PER_PX).astype(int)
    assert mask[px[:, 1].clip(0, 299), px[:, 0].clip(0, 499)].mean() > 0.93
    # a quarter spacing from the half-pitch voxels plus a quarter from the jitter
    assert pts[:, 2].min() > -0.5 * spacing and pts[:, 2].max() < 0.04 + 0.5 * spacing
    # an open scan (no underside) is filled down to the table as a height field
    open_scan = prism.copy()
    open_scan.update_faces(open_scan.face_normals[:, 2] > -0.5)
    open_scan.remove_unreferenced_vertices()
    assert not open_scan.is_watertight
    pts2, _, how2 = sample_in_mesh(open_scan, count=3000, seed=0)
    assert how2 == "height_field" and abs(len(pts2) - 3000) / 3000 < 0.1
    px = np.round(pts2[:, :2] / M_PER_PX).astype(int)
    assert mask[px[:, 1].clip(0, 299), px[:, 0].clip(0, 499)].mean() > 0.85


def test_align_recovers_a_moved_scan(mask, prism):
    moved = prism.copy()
    rot = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # thickness -> x
    moved.vertices = (moved.vertices - moved.vertices.mean(0)) @ rot.T * 3.0 + 5.0
    aligned = align_mesh(moved, mask, m_per_px=M_PER_PX)
    assert np.allclose(aligned.bounds, prism.bounds, atol=0.003)
    assert aligned.volume == pytest.approx(prism.volume, rel=0.02)


def test_deform_moves_vertices_and_drops_torn_faces(prism):
    rng = np.random.default_rng(0)
    rest = rng.uniform(prism.bounds[0][:2], prism.bounds[1][:2], (4000, 2))
    same = deform_mesh(prism, rest, rest)
    assert np.allclose(same.vertices, prism.vertices) and len(same.faces) == len(prism.faces)
    shifted = deform_mesh(prism, rest, rest + [0.01, -0.02])
    assert np.allclose(shifted.vertices[:, :2], prism.vertices[:, :2] + [0.01, -0.02])
    torn = np.where(rest[:, 0] > 0.25, 1.0, 0.0)
    cut = deform_mesh(prism, rest, rest, damage=torn)
    assert 0 < len(cut.faces) < len(prism.faces)
    assert cut.vertices[np.unique(cut.faces)][:, 0].min() < 0.2
    assert "damage" in cut.vertex_attributes


def test_export_load_round_trip_and_errors(tmp_path, prism):
    for suffix in (".ply", ".obj", ".stl"):
        path = export_mesh(prism, tmp_path / f"m{suffix}")
        back = load_mesh(path)
        assert back.volume == pytest.approx(prism.volume, rel=1e-4)
    with pytest.raises(ConfigError, match="not found"):
        load_mesh(tmp_path / "nope.ply")
    (tmp_path / "m.xyz").write_text("1 2 3")
    with pytest.raises(ConfigError, match="unsupported"):
        load_mesh(tmp_path / "m.xyz")
    (tmp_path / "broken.ply").write_text("ply\nthis is not a mesh\n")
    with pytest.raises(ConfigError):
        load_mesh(tmp_path / "broken.ply")
    with pytest.raises(EmptyMaskError):
        mesh_from_mask(np.zeros((50, 50), bool), thickness=0.01, m_per_px=M_PER_PX)
