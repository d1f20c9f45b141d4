"""Shared synthetic data for the unit tests."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def fresh_python(code: str, env: dict[str, str] | None = None) -> list[str]:
    """What a fresh interpreter running ``code`` in the checkout prints, split into
    words (``env``: its whole environment; default this one's). A failure raises."""
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, cwd=ROOT, check=True).stdout.split()


def sim_device() -> str:
    """Warp device the simulator tests run on: ``WOOLVIEW_TEST_DEVICE`` (``cpu`` unless
    set; ``cuda`` or ``cuda:N`` on a machine with an NVIDIA GPU). A device that is not
    there fails the tests that ask for it, with Warp's reason."""
    return os.environ.get("WOOLVIEW_TEST_DEVICE", "cpu")


def blob_texture(h: int = 400, w: int = 600, seed: int = 0) -> np.ndarray:
    """A random texture of blurred blobs and strokes: rich in keypoints, RGB uint8."""
    rng = np.random.default_rng(seed)
    img = np.full((h, w), 90, np.uint8)
    for _ in range(1500):
        x, y = rng.integers(0, w), rng.integers(0, h)
        r = int(rng.integers(2, 9))
        cv2.circle(img, (int(x), int(y)), r, int(rng.integers(0, 255)), -1)
    for _ in range(300):
        p = rng.integers(0, [w, h], size=(2, 2))
        cv2.line(img, tuple(map(int, p[0])), tuple(map(int, p[1])),
                 int(rng.integers(0, 255)), int(rng.integers(1, 3)))
    img = cv2.GaussianBlur(img, (0, 0), 1.0)
    return np.dstack([img, (img * 0.8).astype(np.uint8), (img * 0.6).astype(np.uint8)])


def smooth_warp(xy: np.ndarray, amplitude: float = 12.0) -> np.ndarray:
    """A smooth non-rigid before->after motion (shift, rotation, bend, local stretch)."""
    x, y = xy[:, 0], xy[:, 1]
    th = np.deg2rad(2.0)
    xr = np.cos(th) * x - np.sin(th) * y + 15
    yr = np.sin(th) * x + np.cos(th) * y - 8
    xr = xr + amplitude * np.sin(y / 90.0) + 0.1 * np.maximum(x - 400, 0) ** 1.2 / 10
    yr = yr + amplitude * 0.6 * np.cos(x / 120.0)
    return np.column_stack([xr, yr])


def striped_fleece_pair(shape=(240, 360), seed=0):
    """An elliptic fleece with fibres at 20 degrees on the left and 100 on the right,
    on a dark background; the after photo lacks the right cap (x > 280).

    Returns ``before, after, inside, cut`` (the photos and the fleece and cap masks).
    """
    h, w = shape
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    inside = ((xx - 180) / 150) ** 2 + ((yy - 120) / 90) ** 2 <= 1.0
    a = np.where(xx < 180, np.deg2rad(20.0), np.deg2rad(100.0))
    across = xx * -np.sin(a) + yy * np.cos(a)
    wool = 150 + 50 * np.sin(2 * np.pi * across / 6.0) + rng.normal(0, 8, xx.shape)
    grey = np.where(inside, wool, 12 + rng.normal(0, 2, xx.shape))
    before = np.clip(np.dstack([grey, grey * 0.85, grey * 0.6]), 0, 255).astype(np.uint8)
    after = before.copy()
    cut = inside & (xx > 280)
    after[cut] = (12, 10, 7)
    return before, after, inside, cut


def write_synthetic_dataset(root):
    """Two synthetic 924 x 386 pairs with markers in the dataset layout
    (fleeceNN/SS_00[_markers].png ...) under ``root``; returns ``root``."""
    from woolview.io import save_image
    from woolview.synthetic import make_sample_pair

    for k, seed in enumerate((3, 4)):
        sp = make_sample_pair(seed, size=(924, 386))
        folder = root / f"fleece{k:02d}"
        save_image(folder / "00_00.png", sp.before)
        save_image(folder / "00_02.png", sp.after)
        save_image(folder / "00_00_markers.png", sp.before_markers)
        save_image(folder / "00_02_markers.png", sp.after_markers)
    return root
