"""Reading and validating photographs.

Before an image is decoded its header is read (PNG, JPEG and TIFF, by content,
not by suffix) and an image of more than :func:`max_pixels` pixels is refused,
so that a small file claiming a huge size cannot take gigabytes of memory and
minutes of decoding before failing. The limit is :data:`DEFAULT_MAX_PIXELS`
unless the ``WOOLVIEW_MAX_PIXELS`` environment variable or the ``max_pixels``
argument of :func:`load_image` says otherwise. (OpenCV refuses images above
2**30 pixels whatever the limit, unless ``CV_IO_MAX_IMAGE_PIXELS`` is raised
before woolview starts.)
"""

from __future__ import annotations

import os
import struct
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import BinaryIO

import cv2
import numpy as np

from ..core.errors import ConfigError, ImageLoadError, ImageMismatchError
from ..core.types import ImagePair

SUPPORTED_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff")

DEFAULT_MAX_PIXELS = 100_000_000
"""Largest image woolview decodes by default: 100 megapixels (the rig's photos
are 2.5 MP; a 12000 x 5000 photo is 60 MP). RGB at this size is 300 MB, and a
registration holds several float maps of it."""
MAX_PIXELS_ENV = "WOOLVIEW_MAX_PIXELS"
"""Environment variable that overrides :data:`DEFAULT_MAX_PIXELS` (a positive integer)."""

# A file may hold more than its pixels (metadata, a thumbnail, uncompressed
# 16-bit RGBA is 8 bytes a pixel) but not arbitrarily more.
_MAX_BYTES_PER_PIXEL = 8
_FILE_SLACK = 64 << 20

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_TIFF_TYPES = {3: ("H", 2), 4: ("I", 4), 16: ("Q", 8)}  # SHORT, LONG, LONG8


def max_pixels() -> int:
    """The pixel limit in force: ``WOOLVIEW_MAX_PIXELS`` if set, else :data:`DEFAULT_MAX_PIXELS`.

    Raises
    ------
    ConfigError
        The environment variable is not a positive integer.
    """
    text = os.environ.get(MAX_PIXELS_ENV, "").strip()
    if not text:
        return DEFAULT_MAX_PIXELS
    try:
        value = int(text.replace("_", ""))
    except ValueError:
        value = 0
    if value <= 0:
        raise ConfigError(f"{MAX_PIXELS_ENV} must be a positive whole number of pixels, "
                          f"got {text!r}")
    return value


def read_image_size(path: str | Path) -> tuple[int, int]:
    """``(width, height)`` from the header of a PNG, JPEG or TIFF file, without decoding it.

    The format is told from the file's first bytes, as OpenCV does, not from its suffix.

    Raises
    ------
    ImageLoadError
        The file is not a PNG, JPEG or TIFF, or its header is truncated or corrupt.
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            start = fh.read(32)
            if start.startswith(_PNG_SIGNATURE):
                size = _png_size(start)
            elif start.startswith(b"\xff\xd8"):
                size = _jpeg_size(fh)
            elif start[:4] in (b"II*\0", b"MM\0*", b"II+\0", b"MM\0+"):
                size = _tiff_size(fh, start)
            else:
                size = None
    except OSError as exc:
        raise ImageLoadError(f"cannot read image {path}: {exc.strerror or exc}") from None
    except struct.error:
        size = None
    if size is None or min(size) <= 0:
        raise ImageLoadError(f"cannot decode image (corrupt or not a PNG, JPEG or TIFF): {path}")
    return size


def _png_size(start: bytes) -> tuple[int, int] | None:
    if len(start) < 24 or start[12:16] != b"IHDR":
        return None
    width, height = struct.unpack(">II", start[16:24])
    return width, height


def _jpeg_size(fh: BinaryIO) -> tuple[int, int] | None:
    """Walk the marker segments to the first start-of-frame (the one OpenCV decodes)."""
    fh.seek(2)
    for _ in range(100_000):
        byte = fh.read(1)
        if byte != b"\xff":
            return None
        marker = fh.read(1)
        while marker == b"\xff":  # fill bytes
            marker = fh.read(1)
        if not marker:
            return None
        m = marker[0]
        if m == 0x01 or 0xD0 <= m <= 0xD8:  # no length field
            continue
        if m in (0xD9, 0xDA):  # end of image, start of scan: no frame header before it
            return None
        (length,) = struct.unpack(">H", fh.read(2))
        if length < 2:
            return None
        if m in _JPEG_SOF:
            _precision, height, width = struct.unpack(">BHH", fh.read(5))
            return width, height
        fh.seek(length - 2, os.SEEK_CUR)
    return None


def _tiff_size(fh: BinaryIO, start: bytes) -> tuple[int, int] | None:
    """Width and height tags (256, 257) of the first image directory."""
    order = "<" if start[:2] == b"II" else ">"
    big = start[2:4] in (b"+\0", b"\0+")
    if big:
        (offset,) = struct.unpack(order + "Q", start[8:16])
        count_fmt, entry_size, value_size = "Q", 20, 8
    else:
        (offset,) = struct.unpack(order + "I", start[4:8])
        count_fmt, entry_size, value_size = "H", 12, 4
    fh.seek(offset)
    raw = fh.read(struct.calcsize(count_fmt))
    (count,) = struct.unpack(order + count_fmt, raw)
    if count > 10_000:
        return None
    entries = fh.read(count * entry_size)
    found: dict[int, int] = {}
    for k in range(min(count, len(entries) // entry_size)):
        e = entries[k * entry_size:(k + 1) * entry_size]
        tag, kind = struct.unpack(order + "HH", e[:4])
        if tag in (256, 257) and kind in _TIFF_TYPES:
            fmt, size = _TIFF_TYPES[kind]
            if size <= value_size:
                value = e[entry_size - value_size:entry_size - value_size + size]
                (found[tag],) = struct.unpack(order + fmt, value)
    if 256 not in found or 257 not in found:
        return None
    return found[256], found[257]


def check_image_size(path: str | Path, *, max_pixels: int | None = None) -> tuple[int, int]:
    """Read the header of ``path`` and refuse an image above the pixel limit.

    Parameters
    ----------
    path : image file
    max_pixels : int, optional
        The limit; default :func:`max_pixels` (``WOOLVIEW_MAX_PIXELS`` or 100 MP).

    Returns
    -------
    (width, height)

    Raises
    ------
    ImageLoadError
        Not a readable PNG, JPEG or TIFF, more pixels than the limit, or a file far
        larger than an image of its size can be.
    """
    path = Path(path)
    limit = _limit(max_pixels)
    width, height = read_image_size(path)
    if width * height > limit:
        raise ImageLoadError(
            f"{path.name} is {width}x{height} ({_megapixels(width * height)} megapixels), above "
            f"the limit of {_megapixels(limit)} megapixels; downscale it, or raise the limit "
            f"with {MAX_PIXELS_ENV}"
        )
    if path.stat().st_size > _MAX_BYTES_PER_PIXEL * width * height + _FILE_SLACK:
        raise ImageLoadError(f"{path.name} is far larger than a {width}x{height} image can be "
                             "(corrupt?)")
    return width, height


def _megapixels(n: int) -> str:
    return f"{n / 1e6:.0f}" if n >= 10_000_000 else f"{n / 1e6:.2g}"


def _limit(max_pixels_: int | None) -> int:
    if max_pixels_ is None:
        return max_pixels()
    if int(max_pixels_) <= 0:
        raise ValueError(f"max_pixels must be positive, got {max_pixels_}")
    return int(max_pixels_)


def load_image(path: str | Path, *, max_pixels: int | None = None) -> np.ndarray:
    """Read an 8-bit image as RGB uint8 ``(H, W, 3)``.

    Grey images are expanded to three identical channels; an alpha channel is
    dropped. 16-bit images are scaled to 8 bits. The header is checked first
    (:func:`check_image_size`): nothing above the pixel limit is decoded.

    Parameters
    ----------
    path : PNG, JPEG or TIFF file
    max_pixels : int, optional
        Largest width x height accepted; default ``WOOLVIEW_MAX_PIXELS`` or
        :data:`DEFAULT_MAX_PIXELS`.

    Raises
    ------
    ImageLoadError
        The file is missing, not an image, empty, too large, or of an unsupported kind.
    """
    path = Path(path)
    if not path.exists():
        raise ImageLoadError(f"image not found: {path}")
    if not path.is_file():
        raise ImageLoadError(f"not a file: {path}")
    if path.suffix.lower() not in SUPPORTED_SUFFIXES:
        raise ImageLoadError(
            f"unsupported image type {path.suffix!r} for {path.name} "
            f"(use one of {', '.join(SUPPORTED_SUFFIXES)})"
        )
    if path.stat().st_size == 0:
        raise ImageLoadError(f"image file is empty: {path}")
    check_image_size(path, max_pixels=max_pixels)
    try:
        data = np.fromfile(str(path), dtype=np.uint8)
        image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    except MemoryError:
        raise ImageLoadError(f"not enough memory to decode {path}") from None
    except (cv2.error, OSError) as exc:
        detail = " ".join(str(getattr(exc, "strerror", None) or exc).split())[:200]
        raise ImageLoadError(f"cannot decode image {path}: {detail}") from None
    if image is None:
        raise ImageLoadError(f"cannot decode image (corrupt or not an image): {path}")
    return as_rgb8(image, source=str(path), bgr=True)


def as_rgb8(image: np.ndarray, *, source: str = "image", bgr: bool = False) -> np.ndarray:
    """Convert a grey, RGB or RGBA array to contiguous RGB uint8."""
    image = np.asarray(image)
    if image.dtype == np.uint16:
        # rounds like x / 257 + 0.5, without a float copy of a large image
        image = cv2.convertScaleAbs(image, alpha=1.0 / 257.0)
    elif image.dtype != np.uint8:
        raise ImageLoadError(f"{source}: expected 8-bit data, got {image.dtype}")
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    elif image.ndim == 3 and image.shape[2] in (3, 4) and bgr:
        # one pass (OpenCV) instead of a strided numpy copy: the same bytes, 8 ms less
        # on a 2464 x 1028 photo
        code = cv2.COLOR_BGR2RGB if image.shape[2] == 3 else cv2.COLOR_BGRA2RGB
        image = cv2.cvtColor(image, code)
    elif image.ndim == 3 and image.shape[2] in (3, 4):
        image = image[:, :, :3]
    elif image.ndim == 3 and image.shape[2] == 1:
        image = np.repeat(image, 3, axis=2)
    else:
        raise ImageLoadError(f"{source}: unsupported image shape {image.shape}")
    if image.shape[0] < 16 or image.shape[1] < 16:
        raise ImageLoadError(f"{source}: image too small ({image.shape[1]}x{image.shape[0]})")
    return np.ascontiguousarray(image)


def validate_pair(before: np.ndarray, after: np.ndarray) -> None:
    """Check that two RGB images can be registered together."""
    if before.shape != after.shape:
        bh, bw = before.shape[:2]
        ah, aw = after.shape[:2]
        raise ImageMismatchError(
            f"before and after images differ in size ({bw}x{bh} vs {aw}x{ah}); "
            "photograph both with the same camera setting"
        )
    for name, im in (("before", before), ("after", after)):
        if int(im.max()) - int(im.min()) < 8:
            raise ImageMismatchError(f"the {name} image is blank (almost constant)")


def load_pair(before: str | Path, after: str | Path, name: str | None = None, *,
              max_pixels: int | None = None) -> ImagePair:
    """Load and validate a before/after pair (``max_pixels``: see :func:`load_image`).

    The two photos are decoded at the same time, on two threads (OpenCV lets go of
    the GIL): 0.1 s instead of 0.19 s for a 2464 x 1028 PNG pair. A failure is the
    before photo's when both fail, as if they were read one after the other.
    """
    with ThreadPoolExecutor(max_workers=2) as pool:
        loading = [pool.submit(load_image, p, max_pixels=max_pixels) for p in (before, after)]
        b, a = (f.result() for f in loading)
    validate_pair(b, a)
    return ImagePair(
        before=b,
        after=a,
        name=name or Path(before).stem,
        before_path=Path(before),
        after_path=Path(after),
    )


def pair_from_arrays(before: np.ndarray, after: np.ndarray, name: str = "pair") -> ImagePair:
    """Build a validated :class:`ImagePair` from in-memory RGB (or grey) arrays."""
    b = as_rgb8(before, source="before")
    a = as_rgb8(after, source="after")
    validate_pair(b, a)
    return ImagePair(before=b, after=a, name=name)


def save_image(path: str | Path, image: np.ndarray) -> None:
    """Write an RGB (or grey) uint8 image atomically; the format follows the suffix."""
    from ..core.atomic import atomic_write_bytes
    from ..core.encode import png_bytes

    path = Path(path)
    arr = np.asarray(image)
    if path.suffix.lower() in ("", ".png"):
        try:
            data = png_bytes(arr)
        except ValueError as exc:
            raise ImageLoadError(f"cannot encode image as PNG: {exc}") from exc
        atomic_write_bytes(path, data)
        return
    if arr.ndim == 3:
        arr = arr[:, :, ::-1]
    ok, buf = cv2.imencode(path.suffix, np.ascontiguousarray(arr))
    if not ok:
        raise ImageLoadError(f"cannot encode image as {path.suffix}")
    atomic_write_bytes(path, buf.tobytes())
