"""PNG and .npz bytes deflated by ISA-L: standard files that other readers read back."""

from __future__ import annotations

import io
import zipfile

import cv2
import numpy as np
import pytest
from PIL import Image

from woolview.core import encode
from woolview.core.encode import npz_bytes, png_bytes


def _pictures():
    rng = np.random.default_rng(3)
    yield "grey", rng.integers(0, 256, (37, 53), dtype=np.uint8)
    yield "rgb", rng.integers(0, 256, (41, 29, 3), dtype=np.uint8)
    yield "rgba", rng.integers(0, 256, (17, 23, 4), dtype=np.uint8)
    yield "one pixel", np.array([[7]], dtype=np.uint8)
    yield "one row", rng.integers(0, 256, (1, 300, 3), dtype=np.uint8)
    yield "one column", rng.integers(0, 256, (300, 1), dtype=np.uint8)
    smooth = np.add.outer(np.arange(120), np.arange(200)).astype(np.uint8)
    yield "smooth", np.dstack([smooth, smooth[::-1], 255 - smooth])


@pytest.mark.parametrize("name, image", list(_pictures()), ids=[n for n, _ in _pictures()])
@pytest.mark.parametrize("level", [0, 2, 3])
def test_png_reads_back_the_same_pixels_in_opencv_and_pillow(name, image, level):
    data = png_bytes(image, level=level)
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    back = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image.ndim == 3:  # OpenCV gives BGR(A)
        back = back[:, :, [2, 1, 0, 3][: image.shape[2]]]
    np.testing.assert_array_equal(back, image)
    pil = Image.open(io.BytesIO(data))
    pil.load()  # checks every chunk's CRC and the zlib stream's checksum
    assert pil.mode == {2: "L", 3: "RGB", 4: "RGBA"}[image.ndim if image.ndim == 2 else
                                                   image.shape[2]]
    np.testing.assert_array_equal(np.asarray(pil), image)


def test_png_of_a_non_contiguous_view_bool_and_one_channel():
    rgb = np.random.default_rng(1).integers(0, 256, (30, 40, 3), dtype=np.uint8)
    view = rgb[::2, ::-1]
    back = np.asarray(Image.open(io.BytesIO(png_bytes(view))))
    np.testing.assert_array_equal(back, view)
    mask = np.zeros((9, 11), bool)
    mask[2:5, 3:8] = True
    np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(png_bytes(mask)))),
                                  mask.astype(np.uint8) * 255)
    grey = rgb[:, :, :1]
    np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(png_bytes(grey)))),
                                  grey[:, :, 0])


def test_png_splits_a_long_stream_into_several_idat_chunks(monkeypatch):
    image = np.random.default_rng(2).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    monkeypatch.setattr(encode, "_IDAT_BYTES", 1000)
    data = png_bytes(image)
    assert data.count(b"IDAT") > 5
    np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(data))), image)


@pytest.mark.parametrize("bad, message", [
    (np.zeros((4, 4), np.uint16), "uint8"),
    (np.zeros((4, 4), np.float32), "uint8"),
    (np.zeros((4, 4, 2), np.uint8), r"\(H, W\)"),
    (np.zeros(5, np.uint8), r"\(H, W\)"),
    (np.zeros((0, 4, 3), np.uint8), "empty"),
])
def test_png_refuses_what_it_cannot_encode(bad, message):
    with pytest.raises(ValueError, match=message):
        png_bytes(bad)


@pytest.mark.parametrize("level", [-1, 4, 1.5])
def test_levels_outside_isal_s_are_refused(level):
    with pytest.raises(ValueError, match="0-3"):
        png_bytes(np.zeros((2, 2), np.uint8), level=level)
    with pytest.raises(ValueError, match="0-3"):
        npz_bytes({"a": np.zeros(3)}, level=level)


def _arrays():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(50, 70)).astype(np.float32)
    x[:10] = np.nan
    return {
        "map_x": x,
        "removed": rng.random((50, 70)) > 0.5,
        "confidence": rng.random((50, 70)).astype(np.float16),
        "ints": np.arange(-5, 5, dtype=">i4"),
        "fortran": np.asfortranarray(rng.random((6, 9))),
        "strided": rng.random((20, 20))[::3, 1::2],
        "scalar": np.array(3.5),
        "empty": np.zeros((0, 3), np.uint8),
        "record": np.array([(1, 2.0), (3, 4.0)], dtype=[("a", "<i2"), ("b", "<f8")]),
        "ünïcode": np.arange(3),
    }


def test_npz_loads_back_every_array_exactly():
    arrays = _arrays()
    data = npz_bytes(arrays)
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        assert z.testzip() is None  # every member's CRC
        assert all(i.compress_type == zipfile.ZIP_DEFLATED for i in z.infolist())
    with np.load(io.BytesIO(data), allow_pickle=False) as back:
        assert sorted(back.files) == sorted(arrays)
        for name, arr in arrays.items():
            got = back[name]
            assert got.dtype == arr.dtype and got.shape == arr.shape, name
            np.testing.assert_array_equal(got, arr, err_msg=name)


def test_npz_repeats_byte_for_byte_and_compresses():
    arrays = {"zeros": np.zeros((300, 400), np.float32), "ramp": np.arange(10_000.0)}
    assert npz_bytes(arrays) == npz_bytes(arrays)
    assert len(npz_bytes(arrays)) < 0.1 * sum(a.nbytes for a in arrays.values())
    assert len(npz_bytes(arrays, level=0)) < sum(a.nbytes for a in arrays.values())


def test_npz_refuses_object_arrays():
    with pytest.raises(ValueError, match="[Oo]bject"):
        npz_bytes({"o": np.array([{"a": 1}], dtype=object)})


def test_npz_past_the_zip_limits_is_written_as_zip64(monkeypatch):
    arrays = {"noise": np.random.default_rng(6).random(600), "zeros": np.zeros(5000, np.uint8)}
    monkeypatch.setattr(encode, "_ZIP_LIMIT", 10_000)
    data = npz_bytes(arrays)
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        assert z.testzip() is None
        assert all(i.compress_type == zipfile.ZIP_DEFLATED for i in z.infolist())
        assert all(i.extract_version >= zipfile.ZIP64_VERSION for i in z.infolist())
    with np.load(io.BytesIO(data), allow_pickle=False) as back:
        for name, arr in arrays.items():
            np.testing.assert_array_equal(back[name], arr)


def test_save_image_writes_png_and_keeps_other_formats(tmp_path):
    from woolview.core.errors import ImageLoadError
    from woolview.io.images import load_image, save_image

    rgb = np.random.default_rng(5).integers(0, 256, (20, 30, 3), dtype=np.uint8)
    save_image(tmp_path / "a.png", rgb)
    np.testing.assert_array_equal(load_image(tmp_path / "a.png"), rgb)
    save_image(tmp_path / "a.tif", rgb)
    np.testing.assert_array_equal(load_image(tmp_path / "a.tif"), rgb)
    with pytest.raises(ImageLoadError, match="PNG"):
        save_image(tmp_path / "b.png", rgb.astype(np.float64))
    assert not (tmp_path / "b.png").exists()


def test_png_reads_back_in_qt(qapp):
    """The desktop app shows these pictures through Qt's own PNG reader."""
    from PySide6.QtGui import QImage

    rgb = np.random.default_rng(7).integers(0, 256, (41, 29, 3), dtype=np.uint8)
    image = QImage.fromData(png_bytes(rgb)).convertToFormat(QImage.Format.Format_RGB888)
    assert (image.width(), image.height()) == (29, 41)
    rows = np.frombuffer(image.constBits(), np.uint8).reshape(41, image.bytesPerLine())
    np.testing.assert_array_equal(rows[:, :29 * 3].reshape(41, 29, 3), rgb)


def test_atomic_save_npz_deflates_through_npz_bytes_or_stores(tmp_path):
    from woolview.core.atomic import atomic_save_npz

    arrays = {"zeros": np.zeros((200, 300)), "ramp": np.arange(1000, dtype=np.int32)}
    for compressed, kind in ((True, zipfile.ZIP_DEFLATED), (False, zipfile.ZIP_STORED)):
        path = tmp_path / f"{compressed}.npz"
        atomic_save_npz(path, compressed=compressed, **arrays)
        with zipfile.ZipFile(path) as z:
            assert {i.compress_type for i in z.infolist()} == {kind}
        with np.load(path) as back:
            for name, arr in arrays.items():
                np.testing.assert_array_equal(back[name], arr)
    assert (tmp_path / "True.npz").read_bytes() == npz_bytes(arrays)
