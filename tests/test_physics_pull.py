"""Pull paths: JSON, validation, and inference from a registration (thesis 6.2)."""

import json

import numpy as np
import pytest

from woolview.core.errors import ConfigError, EmptyMaskError
from woolview.physics.pull import (
    PullPath,
    RegistrationArrays,
    infer_pull,
    load_pull,
    load_registration,
    parse_pull,
)


def strip_registration(*, edge_shift=(12.0, 3.0), matches=True, shape=(200, 300)):
    """A rectangular fleece whose right strip (x >= 220) was pulled off; the kept
    wool next to the cut moved by ``edge_shift``, the rest stayed."""
    h, w = shape
    before = np.zeros(shape, bool)
    before[40:160, 30:280] = True
    removed = before.copy()
    removed[:, :220] = False
    after = before & ~removed
    if not matches:
        return RegistrationArrays(removed, before, after, np.empty((0, 2)), np.empty((0, 2)))
    ys, xs = np.mgrid[45:160:6, 35:220:6]
    b = np.column_stack([xs.ravel(), ys.ravel()]).astype(float)
    near = b[:, 0] > 180
    a = b.copy()
    a[near] += edge_shift
    return RegistrationArrays(removed, before, after, b, a)


def test_parse_and_load(tmp_path):
    one = {"position": [10, 20], "direction": [3, 4], "speed": 0.2, "duration": 1.5}
    pull = parse_pull(one)
    assert pull.grippers[0].direction == pytest.approx((0.6, 0.8))
    assert pull.end_time == 1.5 and pull.source == "user"
    path = tmp_path / "pull.json"
    path.write_text(json.dumps({"grippers": [one, {**one, "start": 1.0}]}))
    two = load_pull(path)
    assert len(two.grippers) == 2 and two.end_time == 2.5
    assert PullPath.model_validate_json(two.model_dump_json()) == two
    g = two.to_grippers(m_per_px=0.001, dim=3)
    assert g.centres.shape == (2, 3) and np.allclose(g.velocities[0], [0.12, 0.16, 0.0])
    assert np.allclose(two.end_positions_px(m_per_px=0.001)[0], [10 + 0.6 * 300, 20 + 0.8 * 300])


@pytest.mark.parametrize("bad,match", [
    ({"position": [1, 1], "direction": [0, 0]}, "non-zero"),
    ({"position": [1, 1], "direction": [1, 0], "speed": -1}, "speed"),
    ({"position": [1, 1], "direction": [1, 0], "radius": 0}, "radius"),
    ({"position": [1, 1], "direction": [1, 0], "duration": 0}, "duration"),
    ({"grippers": []}, "grippers"),
    ("left", "JSON object"),
])
def test_bad_pulls(bad, match):
    with pytest.raises(ConfigError, match=match):
        parse_pull(bad)


def test_pull_outside_the_photo():
    pull = parse_pull({"position": [500, 20], "direction": [1, 0]})
    with pytest.raises(ConfigError, match="outside the 300x200 photo"):
        pull.check_inside((200, 300))


def test_infer_from_edge_matches():
    pull = infer_pull(strip_registration(), m_per_px=0.001, speed=0.1)
    assert pull.source == "inferred" and len(pull.grippers) == 1
    g = pull.grippers[0]
    assert 220 <= g.position[0] < 280 and 40 <= g.position[1] < 160  # on the removed strip
    expected = np.degrees(np.arctan2(3.0, 12.0))
    assert abs(np.degrees(np.arctan2(g.direction[1], g.direction[0])) - expected) < 2.0
    assert pull.notes["grippers"][0]["direction_from"] == "matches"
    # the strip's length along the pull plus the edge band
    u = np.radians(expected)
    length = 59.0 * np.cos(u) + 119.0 * np.sin(u)
    assert g.distance_m == pytest.approx((length + 60.0) * 0.001, rel=0.05)


def test_infer_without_matches_says_so():
    pull = infer_pull(strip_registration(matches=False), m_per_px=0.001)
    g = pull.grippers[0]
    assert pull.notes["grippers"][0]["direction_from"] == "geometry"
    assert g.direction[0] > 0.99  # from the kept wool towards the strip


def test_infer_needs_removed_wool():
    reg = strip_registration()
    reg.removed[:] = False
    with pytest.raises(EmptyMaskError, match="removed no wool"):
        infer_pull(reg)


def test_registration_npz(tmp_path):
    reg = strip_registration()
    h, w = reg.removed.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    map_x = np.where(reg.before_mask, xx + 5.0, np.nan).astype(np.float32)
    path = tmp_path / "registration.npz"
    np.savez(path, map_x=map_x, map_y=np.where(reg.before_mask, yy, np.nan).astype(np.float32),
             removed=reg.removed.astype(np.uint8), before_mask=reg.before_mask.astype(np.uint8),
             after_mask=reg.after_mask.astype(np.uint8))
    back = load_registration(path, step=10)
    assert len(back.before_xy) > 50
    assert np.allclose(back.after_xy - back.before_xy, [5.0, 0.0])
    assert not back.removed[back.before_xy[:, 1].astype(int), back.before_xy[:, 0].astype(int)].any()
    np.savez(tmp_path / "partial.npz", map_x=map_x)
    with pytest.raises(ConfigError, match="lacks"):
        load_registration(tmp_path / "partial.npz")
