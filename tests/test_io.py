import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from woolview.core.atomic import atomic_write_bytes, atomic_write_json
from woolview.core.errors import ConfigError, DatasetError, ImageLoadError, ImageMismatchError
from woolview.io import (
    discover_dataset,
    find_pair_in_folder,
    load_image,
    load_pair,
    pair_from_arrays,
    save_image,
)
from woolview.io.images import DEFAULT_MAX_PIXELS, MAX_PIXELS_ENV, max_pixels, read_image_size


def _rgb(h=40, w=60, seed=0):
    return np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8)


@pytest.mark.parametrize("suffix", [".png", ".jpg", ".tif"])
def test_load_rgb_roundtrip(tmp_path, suffix):
    im = _rgb()
    path = tmp_path / f"a{suffix}"
    save_image(path, im)
    out = load_image(path)
    assert out.shape == im.shape and out.dtype == np.uint8
    if suffix != ".jpg":
        np.testing.assert_array_equal(out, im)


def test_load_grey_and_16bit(tmp_path):
    g = np.random.default_rng(1).integers(0, 255, (30, 50), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "g.png"), g)
    out = load_image(tmp_path / "g.png")
    assert out.shape == (30, 50, 3)
    np.testing.assert_array_equal(out[:, :, 0], g)
    np.testing.assert_array_equal(out[:, :, 2], g)
    g16 = (g.astype(np.uint16) * 257)
    cv2.imwrite(str(tmp_path / "g16.png"), g16)
    np.testing.assert_array_equal(load_image(tmp_path / "g16.png")[:, :, 0], g)


def test_bgr_order_is_converted(tmp_path):
    im = np.zeros((20, 20, 3), np.uint8)
    im[:, :, 0] = 255  # red in RGB
    save_image(tmp_path / "r.png", im)
    raw = cv2.imread(str(tmp_path / "r.png"))
    assert raw[0, 0, 2] == 255  # on disk it is red
    assert load_image(tmp_path / "r.png")[0, 0, 0] == 255


@pytest.mark.parametrize(
    "make,msg",
    [
        (lambda p: None, "not found"),
        (lambda p: p.write_bytes(b""), "empty"),
        (lambda p: p.write_bytes(b"not an image at all"), "cannot decode"),
    ],
)
def test_bad_files_give_clear_errors(tmp_path, make, msg):
    p = tmp_path / "x.png"
    make(p)
    with pytest.raises(ImageLoadError, match=msg):
        load_image(p)


@pytest.mark.parametrize("suffix", [".png", ".jpg", ".tif"])
def test_header_size_matches_the_decoded_image(tmp_path, suffix):
    path = tmp_path / f"a{suffix}"
    cv2.imwrite(str(path), _rgb(37, 91))
    assert read_image_size(path) == (91, 37)


def test_16_bit_and_progressive_headers(tmp_path):
    tif = tmp_path / "a.tif"
    cv2.imwrite(str(tif), (_rgb(33, 44).astype(np.uint16) * 257))
    assert read_image_size(tif) == (44, 33)
    jpg = tmp_path / "p.jpg"
    cv2.imwrite(str(jpg), _rgb(35, 47), [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])
    assert read_image_size(jpg) == (47, 35)


def test_pixel_limit_keyword_and_environment(tmp_path, monkeypatch):
    path = tmp_path / "a.png"
    save_image(path, _rgb(40, 60))
    assert load_image(path, max_pixels=2400).shape == (40, 60, 3)
    with pytest.raises(ImageLoadError, match="above the limit"):
        load_image(path, max_pixels=2399)
    monkeypatch.setenv(MAX_PIXELS_ENV, "2399")
    with pytest.raises(ImageLoadError, match=MAX_PIXELS_ENV):
        load_image(path)
    assert load_image(path, max_pixels=10_000).shape == (40, 60, 3)  # the keyword wins
    monkeypatch.setenv(MAX_PIXELS_ENV, "-3")
    with pytest.raises(ConfigError, match=MAX_PIXELS_ENV):
        load_image(path)
    monkeypatch.delenv(MAX_PIXELS_ENV)
    assert max_pixels() == DEFAULT_MAX_PIXELS


def test_oversized_header_is_refused_before_decoding(tmp_path, monkeypatch):
    path = tmp_path / "huge.png"
    ihdr = struct.pack(">IIBBBBB", 30000, 30000, 8, 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr
                     + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr)))

    def no_decoding(*args, **kwargs):
        raise AssertionError("decoded an image above the limit")

    monkeypatch.setattr(cv2, "imdecode", no_decoding)
    with pytest.raises(ImageLoadError, match="30000x30000"):
        load_image(path)


def test_unsupported_suffix(tmp_path):
    p = tmp_path / "x.gif"
    p.write_bytes(b"GIF89a")
    with pytest.raises(ImageLoadError, match="unsupported"):
        load_image(p)


def test_pair_size_mismatch_and_blank():
    with pytest.raises(ImageMismatchError, match="differ in size"):
        pair_from_arrays(_rgb(40, 60), _rgb(40, 61))
    with pytest.raises(ImageMismatchError, match="blank"):
        pair_from_arrays(_rgb(), np.full((40, 60, 3), 7, np.uint8))


def _layout(root: Path):
    im = _rgb()
    for fleece, steps in {"fleece00": ["00", "01"], "fleece01": ["00"]}.items():
        for s in steps:
            for suffix in ["_00", "_00_markers", "_02_markers"] + (
                ["_02"] if (fleece, s) != ("fleece01", "00") else []
            ):
                save_image(root / fleece / f"{s}{suffix}.png", im)


def test_dataset_discovery(tmp_path):
    _layout(tmp_path)
    pairs = discover_dataset(tmp_path)
    assert [p.name for p in pairs] == ["fleece00/00", "fleece00/01"]
    everything = discover_dataset(tmp_path, include_incomplete=True)
    incomplete = [p for p in everything if not p.complete]
    assert [p.name for p in incomplete] == ["fleece01/00"]
    assert incomplete[0].after is None and incomplete[0].after_markers is not None
    with pytest.raises(DatasetError, match="missing"):
        incomplete[0].load()
    single = discover_dataset(tmp_path / "fleece00")
    assert len(single) == 2
    assert single[0].load().before.shape == (40, 60, 3)


def test_dataset_errors(tmp_path):
    with pytest.raises(DatasetError, match="not found"):
        discover_dataset(tmp_path / "nope")
    with pytest.raises(DatasetError, match="no before/after"):
        discover_dataset(tmp_path)


def test_find_pair_in_folder(tmp_path):
    save_image(tmp_path / "before.png", _rgb())
    save_image(tmp_path / "after.jpg", _rgb())
    b, a = find_pair_in_folder(tmp_path)
    assert b.name == "before.png" and a.name == "after.jpg"
    pair = load_pair(b, a)
    assert pair.shape == (40, 60)


def test_atomic_write_keeps_old_file_on_failure(tmp_path, monkeypatch):
    target = tmp_path / "report.json"
    atomic_write_json(target, {"v": 1})

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr("os.replace", boom)
    with pytest.raises(OSError):
        atomic_write_bytes(target, b"new content")
    assert target.read_text().strip().startswith("{")
    assert "1" in target.read_text()
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]


def test_missing_after_photo_takes_the_next_steps_before(tmp_path):
    im = _rgb()
    for stem in ["00_00", "00_00_markers", "00_02_markers", "01_00", "01_02"]:
        save_image(tmp_path / "fleece05" / f"{stem}.png", im)
    pairs = discover_dataset(tmp_path)
    first = [p for p in pairs if p.step == "00"][0]
    assert first.after_stand_in and first.after.name == "01_00.png"
    second = [p for p in pairs if p.step == "01"][0]
    assert not second.after_stand_in and second.after.name == "01_02.png"


def test_load_pair_reports_the_before_photo_first(tmp_path: Path):
    """The two photos are decoded on two threads; when both are bad the error is the
    before photo's, as when they were read one after the other."""
    bad_before, bad_after = tmp_path / "b.png", tmp_path / "a.png"
    bad_before.write_bytes(b"not a png at all")
    bad_after.write_bytes(b"")
    with pytest.raises(ImageLoadError, match="b.png"):
        load_pair(bad_before, bad_after)
    good = tmp_path / "good.png"
    cv2.imwrite(str(good), np.random.default_rng(0).integers(0, 255, (40, 50, 3), np.uint8))
    with pytest.raises(ImageLoadError, match="a.png"):
        load_pair(good, bad_after)
