"""The matches picture (woolview.viz.draw.draw_matches)."""

import cv2
import numpy as np
import pytest

from woolview.core.types import Matches
from woolview.viz import draw_matches
from woolview.viz.draw import _draw_arrows


@pytest.mark.parametrize("thick", [1, 2, 3])
def test_arrows_are_opencvs_arrowed_lines_to_the_pixel(thick):
    """One polylines call draws what ``cv2.arrowedLine`` draws arrow by arrow, overlaps,
    zero-length and out-of-image arrows included."""
    rng = np.random.default_rng(thick)
    p = rng.integers(-20, 220, (300, 2)).astype(np.int32)
    q = (p + rng.normal(0, 25, (300, 2))).astype(np.int32)
    q[:5] = p[:5]
    want = np.zeros((200, 240, 3), np.uint8)
    for a, b in zip(p.tolist(), q.tolist()):
        cv2.arrowedLine(want, tuple(a), tuple(b), (255, 60, 60), thick, cv2.LINE_AA,
                        tipLength=0.25)
    got = np.zeros_like(want)
    _draw_arrows(got, p, q, (255, 60, 60), thick)
    np.testing.assert_array_equal(got, want)
    _draw_arrows(got, p[:0], q[:0], (0, 0, 0), thick)  # none: nothing drawn
    np.testing.assert_array_equal(got, want)


def test_matches_picture_stacks_both_photos_and_colours_kept_and_rejected():
    rng = np.random.default_rng(0)
    before = rng.integers(0, 255, (120, 200, 3), dtype=np.uint8)
    after = rng.integers(0, 255, (120, 200, 3), dtype=np.uint8)
    p = rng.uniform(10, 190, (40, 2))
    m = Matches(p, p + [24.0, 18.0])
    kept = np.arange(40) % 4 != 0
    img = draw_matches(before, after, m, kept)
    assert img.shape == (244, 200, 3) and img.dtype == np.uint8
    top = img[:120].reshape(-1, 3).astype(int)  # the photos are dimmed below 141
    assert ((top[:, 1] > 200) & (top[:, 0] < 141)).any()  # kept arrows green
    assert ((top[:, 0] > 200) & (top[:, 1] < 141)).any()  # rejected ones red
    assert (img[120:124] == 255).all()  # the white band between the photos
