"""PNG pictures and ``.npz`` archives as bytes, deflated by ISA-L.

Both formats are plain deflate streams in a simple container; the time goes into the
deflate. ISA-L (through ``isal``) deflates a 2464 x 1028 pair's ``registration.npz``
in 0.07 s against 0.44 s for :mod:`zipfile` with the system zlib, and each picture
3.5-4 times faster than OpenCV's PNG encoder, for files 2-6 % larger
(``benchmarks/bench_encode.py``). The files are standard: any PNG reader and
:func:`numpy.load` read them, and the same arrays give the same bytes.

- :func:`png_bytes`: 8-bit grey, RGB or RGBA, every row with PNG's "up" filter
  (each byte minus the one above it), computed at once with NumPy.
- :func:`npz_bytes`: what :func:`numpy.savez_compressed` writes (one ``.npy`` member
  per array, deflated), dated 1980-01-01 so that it repeats byte for byte. Archives
  past the classic zip format's 4 GiB limits are written by :mod:`zipfile` instead
  (ZIP64, with zlib: slower, the same arrays).
"""

from __future__ import annotations

import io
import struct
import zipfile
import zlib
from collections.abc import Mapping

import numpy as np
from isal import isal_zlib

__all__ = ["NPZ_LEVEL", "PNG_LEVEL", "npz_bytes", "png_bytes"]

PNG_LEVEL = 2
"""ISA-L level (0-3) of :func:`png_bytes`: 2 is ISA-L's default and as fast as 1 here."""
NPZ_LEVEL = 2
"""ISA-L level (0-3) of :func:`npz_bytes`."""

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_COLOUR_TYPE = {1: 0, 3: 2, 4: 6}  # channels -> grey, RGB, RGBA
_PNG_FILTER_UP = 2
_IDAT_BYTES = 1 << 30
"""Largest IDAT chunk written (PNG allows up to 2^31 - 1 bytes a chunk)."""

_ZIP_LIMIT = 0xFFFFFFFF
"""Sizes and offsets from which a zip archive needs ZIP64 (:mod:`zipfile` then)."""
_ZIP_DOS_DATE = (0 << 9) | (1 << 5) | 1  # 1980-01-01
_ZIP_VERSION = 20  # deflate
_ZIP_MADE_BY = (3 << 8) | _ZIP_VERSION  # Unix, as zipfile writes
_ZIP_EXTERNAL_ATTR = 0o600 << 16  # as zipfile.ZipFile.writestr gives a name


def png_bytes(image: np.ndarray, *, level: int = PNG_LEVEL) -> bytes:
    """Encode an 8-bit picture as PNG.

    Parameters
    ----------
    image : (H, W), (H, W, 1), (H, W, 3) or (H, W, 4) uint8 array
        Grey, RGB or RGBA (RGB order, not OpenCV's BGR); bool is taken as 0/255.
    level : int
        ISA-L deflate level, 0 (fastest) to 3 (smallest).

    Returns
    -------
    bytes
        The PNG file.

    Raises
    ------
    ValueError
        Not an 8-bit picture of one of those shapes, or an empty one.
    """
    arr = np.asarray(image)
    if arr.dtype == bool:
        arr = arr.astype(np.uint8) * 255
    if arr.dtype != np.uint8:
        raise ValueError(f"a PNG picture must be uint8, not {arr.dtype}")
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    channels = 1 if arr.ndim == 2 else arr.shape[2] if arr.ndim == 3 else 0
    if channels not in _PNG_COLOUR_TYPE:
        raise ValueError(f"a PNG picture is (H, W), (H, W, 3) or (H, W, 4), not {arr.shape}")
    h, w = arr.shape[:2]
    if h == 0 or w == 0:
        raise ValueError(f"cannot encode an empty picture ({h} x {w})")
    if h >= 2**31 or w >= 2**31:
        raise ValueError(f"a PNG picture is at most 2^31 - 1 pixels a side, not {h} x {w}")
    rows = arr.reshape(h, w * channels)
    filtered = np.empty((h, w * channels + 1), dtype=np.uint8)
    filtered[:, 0] = _PNG_FILTER_UP
    filtered[0, 1:] = rows[0]
    np.subtract(rows[1:], rows[:-1], out=filtered[1:, 1:])
    data = isal_zlib.compress(filtered, _level(level))
    header = struct.pack(">IIBBBBB", w, h, 8, _PNG_COLOUR_TYPE[channels], 0, 0, 0)
    parts = [_PNG_SIGNATURE, _png_chunk(b"IHDR", header)]
    parts += [_png_chunk(b"IDAT", data[i:i + _IDAT_BYTES])
              for i in range(0, len(data), _IDAT_BYTES)]
    parts.append(_png_chunk(b"IEND", b""))
    return b"".join(parts)


def _png_chunk(tag: bytes, data: bytes) -> bytes:
    return (struct.pack(">I", len(data)) + tag + data
            + struct.pack(">I", zlib.crc32(data, zlib.crc32(tag))))


def npz_bytes(arrays: Mapping[str, np.ndarray], *, level: int = NPZ_LEVEL) -> bytes:
    """An ``.npz`` archive of ``arrays``, each member deflated.

    Parameters
    ----------
    arrays : mapping of name to array
        Stored as ``name.npy`` (:func:`numpy.load` gives them back under ``name``);
        object arrays are refused, as ``allow_pickle=False`` would.
    level : int
        ISA-L deflate level, 0 (fastest) to 3 (smallest).

    Returns
    -------
    bytes
        The archive.
    """
    level = _level(level)
    arrays = {name: np.asanyarray(arr) for name, arr in arrays.items()}
    # deflate adds at most 5 bytes a 64 KiB block to incompressible data, and a member's
    # headers about 100 bytes: so the archive's sizes and offsets stay below the limit
    if (len(arrays) >= 0xFFFF
            or sum(a.nbytes * 1.001 + 4096 for a in arrays.values()) >= _ZIP_LIMIT):
        return _zip64_npz(arrays)
    members = []
    for name, arr in arrays.items():
        header, data = _npy_parts(arr)
        deflate = isal_zlib.compressobj(level, isal_zlib.DEFLATED, -15)
        comp = [deflate.compress(header), deflate.compress(data), deflate.flush()]
        members.append(((name + ".npy").encode("utf-8"), len(header) + len(data),
                        isal_zlib.crc32(data, isal_zlib.crc32(header)),
                        sum(map(len, comp)), comp))
    parts: list[bytes] = []
    central: list[bytes] = []
    offset = 0
    for name, raw, crc, size, comp in members:
        flags = 0 if name.isascii() else 0x800  # UTF-8 name
        fields = (_ZIP_VERSION, flags, zipfile.ZIP_DEFLATED, 0, _ZIP_DOS_DATE, crc,
                  size, raw, len(name))
        central += [struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, _ZIP_MADE_BY, *fields,
                                0, 0, 0, 0, _ZIP_EXTERNAL_ATTR, offset), name]
        parts += [struct.pack("<IHHHHHIIIHH", 0x04034B50, *fields, 0), name, *comp]
        offset += 30 + len(name) + size
    end = struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, len(members), len(members),
                      sum(map(len, central)), offset, 0)
    return b"".join([*parts, *central, end])


def _npy_parts(arr: np.ndarray) -> tuple[bytes, memoryview | bytes]:
    """The ``.npy`` file of ``arr`` as its header and its data (the array's own memory
    where it is C-contiguous)."""
    if arr.flags.c_contiguous and not arr.dtype.hasobject:
        head = io.BytesIO()
        try:
            np.lib.format.write_array_header_1_0(
                head, np.lib.format.header_data_from_array_1_0(arr))
        except ValueError:  # a header too long for format 1.0
            pass
        else:
            return head.getvalue(), memoryview(arr.reshape(-1).view(np.uint8))
    buf = io.BytesIO()
    np.lib.format.write_array(buf, arr, allow_pickle=False)
    return buf.getvalue(), b""


def _zip64_npz(arrays: Mapping[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        for name, arr in arrays.items():
            with z.open(name + ".npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, arr, allow_pickle=False)
    return buf.getvalue()


def _level(level: int) -> int:
    if not isinstance(level, (int, np.integer)) or not 0 <= level <= 3:
        raise ValueError(f"an ISA-L deflate level is 0-3, not {level!r}")
    return int(level)
