"""Decode only a window of a JPEG frame: libjpeg-turbo 3's TurboJPEG API (`tj3SetCroppingRegion`,
partial decompression) through ctypes. The pose loader reads a 30-200 px person out of a
1920x1080 frame; a whole-frame decode is most of its time (4.6-5.8 ms here), a window's 1.5 ms.

Optional: `region_decoder()` is None where no libturbojpeg 3 is found (Debian bookworm ships
2.1.5, which has no cropping region), and the loader decodes the whole frame with OpenCV as
before. It looks, in order, at $FLYPOSE_TURBOJPEG (a library's path), the system's libturbojpeg,
and the one the `turbojpeg` wheel bundles (`pip install flypose-data[fastjpeg]`).

The pixels are OpenCV's: both are libjpeg-turbo with the same IDCT and chroma upsampling, and the
window is decoded with 8 px more on each side (the upsampling reads across a crop's edge;
tests/test_pose_loader.py compares every window with OpenCV's whole frame). Anything this does not
decode the way OpenCV does (not an 8-bit baseline YCbCr or grey JPEG, an EXIF orientation
other than 1, which OpenCV applies, any decoder warning or error) returns None, and the caller
decodes the file the usual way, with the usual errors.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import glob
import os
import struct
from pathlib import Path

import numpy as np

MARGIN = 8  # px decoded beyond the window on each side: chroma upsampling reads one sample across
_MCU_WIDTH = (8, 16, 16, 8, 8, 32, 8)  # by TurboJPEG subsampling id (444, 422, 420, gray, 440, 411, 441)
_INIT_DECOMPRESS, _PIXEL_BGR = 1, 1
_P_SUBSAMP, _P_WIDTH, _P_HEIGHT, _P_STOP_ON_WARNING, _P_COLORSPACE = 4, 5, 6, 0, 8
_P_PRECISION, _P_PROGRESSIVE, _P_ARITHMETIC, _P_LOSSLESS = 7, 12, 14, 15
_YCBCR, _GRAY = 1, 2


class _Region(ctypes.Structure):
    _fields_ = [("x", ctypes.c_int), ("y", ctypes.c_int), ("w", ctypes.c_int), ("h", ctypes.c_int)]


class RegionDecoder:
    """One TurboJPEG 3 decompressor (per process: a DataLoader worker makes its own)."""

    def __init__(self, library: str):
        lib = ctypes.CDLL(library)
        lib.tj3Init.restype, lib.tj3Init.argtypes = ctypes.c_void_p, [ctypes.c_int]
        lib.tj3Set.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
        lib.tj3Get.argtypes = [ctypes.c_void_p, ctypes.c_int]
        lib.tj3DecompressHeader.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_size_t]
        lib.tj3SetCroppingRegion.argtypes = [ctypes.c_void_p, _Region]
        lib.tj3Decompress8.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_size_t, ctypes.c_void_p,
                                       ctypes.c_int, ctypes.c_int]
        self.library, self._lib, self._pid, self._handle = library, lib, None, None

    def _tj(self):
        if self._pid != os.getpid():  # a forked worker: a handle of its own
            self._handle, self._pid = self._lib.tj3Init(_INIT_DECOMPRESS), os.getpid()
            self._lib.tj3Set(self._handle, _P_STOP_ON_WARNING, 1)  # a warning is a failure: OpenCV decides
        return self._handle

    def size(self, data: bytes) -> tuple[int, int] | None:
        """(width, height) when this decoder reads `data` as OpenCV does, else None."""
        h, get = self._tj(), self._lib.tj3Get
        if data[:2] != b"\xff\xd8" or self._lib.tj3DecompressHeader(h, data, len(data)) != 0:
            return None
        if get(h, _P_COLORSPACE) not in (_YCBCR, _GRAY) or exif_orientation(data) not in (None, 1):
            return None
        if not 0 <= get(h, _P_SUBSAMP) < len(_MCU_WIDTH):
            return None
        # what the tests compare with OpenCV: 8-bit baseline Huffman (a progressive file decodes
        # all its coefficients for any window: little to gain)
        if (get(h, _P_PRECISION), get(h, _P_PROGRESSIVE), get(h, _P_ARITHMETIC), get(h, _P_LOSSLESS)) != (8, 0, 0, 0):
            return None
        return get(h, _P_WIDTH), get(h, _P_HEIGHT)

    def window(self, data: bytes, x0: int, y0: int, x1: int, y1: int) -> np.ndarray | None:
        """The BGR pixels [y0:y1, x0:x1] of the decoded frame (a view), or None where the decoder
        stops (then decode the whole file). `size` says first whether the file is one to read so."""
        h, lib = self._tj(), self._lib
        if lib.tj3DecompressHeader(h, data, len(data)) != 0:  # the region is checked against it
            return None
        width, height = lib.tj3Get(h, _P_WIDTH), lib.tj3Get(h, _P_HEIGHT)
        mcu = _MCU_WIDTH[lib.tj3Get(h, _P_SUBSAMP)]
        left = max(x0 - MARGIN, 0) // mcu * mcu  # the region's left edge must fall on an MCU
        top, right, bottom = max(y0 - MARGIN, 0), min(x1 + MARGIN, width), min(y1 + MARGIN, height)
        out = np.empty((bottom - top, right - left, 3), np.uint8)
        try:
            if lib.tj3SetCroppingRegion(h, _Region(left, top, right - left, bottom - top)) != 0:
                return None
            if lib.tj3Decompress8(h, data, len(data), out.ctypes.data, 0, _PIXEL_BGR) != 0:
                return None
        finally:
            lib.tj3SetCroppingRegion(h, _Region(0, 0, 0, 0))
        return out[y0 - top:y1 - top, x0 - left:x1 - left]


def exif_orientation(data: bytes) -> int | None:
    """The EXIF orientation tag of a JPEG (1-8), or None when it has none. Read from APP1 'Exif'
    segments before the image data; an unreadable one answers 0 (not 1: the caller decodes as usual)."""
    pos = 2
    while pos + 4 <= len(data) and data[pos] == 0xFF:
        marker, length = data[pos + 1], struct.unpack(">H", data[pos + 2:pos + 4])[0]
        if marker == 0xDA:  # start of scan: no more header segments
            return None
        seg = data[pos + 4:pos + 2 + length]
        if marker == 0xE1 and seg[:6] == b"Exif\0\0":
            try:
                return _orientation_in(seg[6:])
            except (struct.error, IndexError):
                return 0
        pos += 2 + length
    return None


def _orientation_in(tiff: bytes) -> int | None:
    order = {b"II": "<", b"MM": ">"}[tiff[:2]]
    ifd = struct.unpack(order + "I", tiff[4:8])[0]
    for i in range(struct.unpack(order + "H", tiff[ifd:ifd + 2])[0]):
        entry = tiff[ifd + 2 + 12 * i: ifd + 14 + 12 * i]
        if struct.unpack(order + "H", entry[:2])[0] == 0x0112:
            return struct.unpack(order + "H", entry[8:10])[0]
    return None


def _candidates() -> list[str]:
    found = [os.environ["FLYPOSE_TURBOJPEG"]] if os.environ.get("FLYPOSE_TURBOJPEG") else []
    system = ctypes.util.find_library("turbojpeg")
    if system:
        found.append(system)
    try:
        import importlib.util

        spec = importlib.util.find_spec("turbojpeg")
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.origin:  # the wheel keeps its libturbojpeg 3 beside the module
        found += sorted(glob.glob(str(Path(spec.origin).parent / "turbojpeg.libs" / "libturbojpeg*.so*")))
    return found


@functools.cache
def region_decoder() -> RegionDecoder | None:
    """The first libturbojpeg with the TurboJPEG 3 API among the candidates, or None; found once."""
    for path in _candidates():
        try:
            return RegionDecoder(path)
        except (OSError, AttributeError):  # not loadable, or a TurboJPEG 2 (no tj3 functions)
            continue
    return None
