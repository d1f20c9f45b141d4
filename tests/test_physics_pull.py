"""Pull paths: JSON, validation, and inference from a registration (thesis 6.2)."""

import json

import numpy as np
import pytest

from woolview.core.errors import ConfigError, EmptyMaskError
from woolview.physics.pull import (
    PullPath,
    RegistrationArrays,
    first_meeting,
    gripper_tracks,
    in_turn,
    infer_pull,
    load_pull,
    load_registration,
    parse_pull,
    stop_before_meeting,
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


M_PER_PX = 0.001


def head_on(gap=200.0, radius=20.0, speed=0.1, duration=2.0):
    """Two grippers ``gap`` px apart (centres) moving straight at each other."""
    return parse_pull([
        {"position": [100, 50], "radius": radius, "direction": [1, 0], "speed": speed,
         "duration": duration},
        {"position": [100 + gap, 50], "radius": radius, "direction": [-1, 0], "speed": speed,
         "duration": duration},
    ])


def test_grippers_closing_in_meet_when_their_rims_do():
    pull = head_on()
    # rims 160 px apart, closing at 2 x 100 px/s: they overlap by the 0.5 px allowed at
    # 0.8025 s and are less than 29.5 px apart from 0.6525 s
    t, i, j = first_meeting(pull, m_per_px=M_PER_PX)
    assert (i, j) == (0, 1) and t == pytest.approx(0.8025, abs=1.5e-3)
    t30, _, _ = first_meeting(pull, m_per_px=M_PER_PX, gap_px=30.0)
    assert t30 == pytest.approx(0.6525, abs=1.5e-3)
    tracks = gripper_tracks(pull, np.array([0.0, 0.5, 5.0]), m_per_px=M_PER_PX)
    assert np.allclose(tracks[:, 0, 0], [100, 150, 300])
    assert np.allclose(tracks[:, 1, 0], [300, 250, 100])
    # they stop before: 0.6 s x 100 px/s each leaves the rims 40 px apart
    assert first_meeting(head_on(duration=0.6), m_per_px=M_PER_PX, gap_px=30.0) is None


def test_discs_moving_together_never_meet():
    one = {"radius": 30, "direction": [1, 1], "speed": 0.1, "duration": 3.0}
    overlapping = parse_pull([{**one, "position": [100, 100]}, {**one, "position": [140, 100]}])
    assert first_meeting(overlapping, m_per_px=M_PER_PX, gap_px=50.0) is None
    parting = parse_pull([{**one, "position": [100, 100], "direction": [-1, 0]},
                          {**one, "position": [140, 100], "direction": [1, 0]}])
    assert first_meeting(parting, m_per_px=M_PER_PX, gap_px=50.0) is None
    assert first_meeting(parse_pull({**one, "position": [1, 1]}), m_per_px=M_PER_PX) is None


def test_a_later_start_delays_the_meeting():
    pull = head_on()
    second = pull.grippers[1].model_copy(update={"start": 1.0})
    late = pull.model_copy(update={"grippers": [pull.grippers[0], second]})
    t, _, _ = first_meeting(late, m_per_px=M_PER_PX)
    assert t == pytest.approx(1.3025, abs=2e-3)  # 100 t + 100 (t - 1) = 160.5


def test_stopping_before_the_meeting():
    pull = head_on()
    assert stop_before_meeting(head_on(duration=0.6), m_per_px=M_PER_PX, gap_px=30.0).notes == {}
    stopped = stop_before_meeting(pull, m_per_px=M_PER_PX, gap_px=30.0)
    assert first_meeting(stopped, m_per_px=M_PER_PX, gap_px=30.0) is None
    durations = [g.duration for g in stopped.grippers]
    assert durations[0] == durations[1] and 0.649 < durations[0] < 0.6525
    assert stopped.notes["stopped"]["grippers"] == [1, 2]
    assert pull.grippers[0].duration == 2.0  # the pull given is left as it was


def two_pieces_registration(depth=50):
    """Two strips ``depth`` px deep pulled off a fleece, one at the top and one at the
    bottom, whose edge wool moved towards each other: the inferred grippers would cross
    the fleece and meet."""
    shape = (300, 300)
    before = np.zeros(shape, bool)
    before[30:270, 30:270] = True
    removed = np.zeros(shape, bool)
    removed[30:30 + depth, 60:240] = True
    removed[270 - depth:270, 60:240] = True
    after = before & ~removed
    ys, xs = np.mgrid[35:270:5, 35:270:5]
    b = np.column_stack([xs.ravel(), ys.ravel()]).astype(float)
    keep = ~removed[b[:, 1].astype(int), b[:, 0].astype(int)]
    b = b[keep]
    a = b.copy()
    a[b[:, 1] < 150] += (0.0, 10.0)
    a[b[:, 1] >= 150] += (0.0, -10.0)
    return RegistrationArrays(removed, before, after, b, a)


def test_inferred_grippers_stop_before_they_meet():
    reg = two_pieces_registration()
    free = infer_pull(reg, m_per_px=M_PER_PX, min_gap_px=None)
    assert first_meeting(free, m_per_px=M_PER_PX, gap_px=60.0) is not None
    assert "stopped" not in free.notes
    pull = infer_pull(reg, m_per_px=M_PER_PX)
    assert first_meeting(pull, m_per_px=M_PER_PX, gap_px=60.0) is None
    assert pull.notes["stopped"]["grippers"] == [1, 2]
    assert pull.end_time < free.end_time
    from woolview.physics.correspond import infer_pull_as

    region = infer_pull_as(reg, "region", speed=0.1, m_per_px=M_PER_PX, particles=4000)
    gap = 4 * np.sqrt(reg.before_mask.sum() / 4000)
    assert region.notes["stopped"]["gap_px"] == pytest.approx(gap, abs=0.05)
    assert first_meeting(region, m_per_px=M_PER_PX, gap_px=gap) is None


def test_a_gripper_that_let_go_meets_nothing():
    pull = head_on()
    # the second lets go at 0.5 s, its rim then 60 px from the first's: no meeting after
    data = json.loads(pull.model_dump_json())
    data["grippers"][1].update(duration=0.5, release=0.5)
    gone = parse_pull(data)
    assert gone.grippers[1].release_time == 0.5 and pull.grippers[1].release_time == np.inf
    assert first_meeting(gone, m_per_px=M_PER_PX, gap_px=30.0) is None
    data["grippers"][1].update(release=1.0)  # still held when the first comes by at 0.805 s
    t, _, _ = first_meeting(parse_pull(data), m_per_px=M_PER_PX, gap_px=30.0)
    assert t == pytest.approx(0.805, abs=1.5e-3)
    grippers = parse_pull(data).to_grippers(m_per_px=M_PER_PX, dim=2)
    assert list(grippers.release) == [np.inf, 1.0]


def test_release_cannot_come_before_the_move_ends():
    one = {"position": [10, 10], "direction": [1, 0], "start": 1.0, "duration": 2.0}
    with pytest.raises(ConfigError, match="let go .*before the end of its move"):
        parse_pull({**one, "release": 2.5})
    assert parse_pull({**one, "release": 3.0}).grippers[0].release == 3.0


def test_pieces_in_turn():
    pull = parse_pull([
        {"position": [100, 50], "direction": [1, 0], "duration": 2.0},
        {"position": [300, 50], "direction": [-1, 0], "duration": 1.0},
        {"position": [300, 90], "direction": [-1, 0], "duration": 1.5, "start": 0.5},
    ])
    turns = in_turn(pull, [[1, 2], [0]])
    starts = [g.start for g in turns.grippers]
    assert starts == pytest.approx([2.0, 0.0, 0.5])  # the piece of 2 and 3 first
    assert [g.release for g in turns.grippers] == [None, 2.0, 2.0]
    assert turns.end_time == pytest.approx(4.0)
    assert turns.notes["order"] == [[2, 3], [1]]
    assert first_meeting(turns, m_per_px=M_PER_PX) is None
    assert first_meeting(pull, m_per_px=M_PER_PX) is not None
    with pytest.raises(ConfigError, match="exactly once"):
        in_turn(pull, [[0, 1]])
    with pytest.raises(ConfigError, match="exactly once"):
        in_turn(pull, [[0, 1], [1, 2]])


def test_inferred_pieces_in_turn_need_no_stop():
    from woolview.physics.correspond import infer_pull_as

    reg = two_pieces_registration()
    together = infer_pull(reg, m_per_px=M_PER_PX)
    turns = infer_pull(reg, m_per_px=M_PER_PX, order="in_turn")
    assert "stopped" in together.notes and "stopped" not in turns.notes
    assert turns.notes["order"] == [[1], [2]]
    free = infer_pull(reg, m_per_px=M_PER_PX, min_gap_px=None)
    for g, f in zip(turns.grippers, free.grippers):  # each piece goes all the way
        assert g.duration == f.duration and g.position == f.position
    assert turns.end_time == pytest.approx(sum(g.duration for g in free.grippers))
    region = infer_pull_as(two_pieces_registration(depth=80), "region", speed=0.1,
                           m_per_px=M_PER_PX, particles=4000, order="in_turn")
    assert "stopped" not in region.notes and len(region.notes["order"]) == 2
    first, second = region.notes["order"]
    assert len(first) + len(second) == len(region.grippers) and len(first) > 1
    assert {region.grippers[i - 1].release for i in first} == {region.grippers[first[0] - 1].duration}
    assert all(region.grippers[i - 1].release is None for i in second)
    with pytest.raises(ConfigError, match="pull order"):
        infer_pull(reg, m_per_px=M_PER_PX, order="sideways")
