"""Image files: sizes from headers, full decode checks, and paths that never leave their root."""

from __future__ import annotations

import errno
import os
import stat
from contextlib import contextmanager
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING, Iterator

if TYPE_CHECKING:  # numpy is imported where pixels are handled, not on every path lookup
    import numpy as np


def safe_relative(file_name: str) -> str | None:
    """The POSIX relative form of `file_name`, or None if it is absolute, climbs out with '..', or
    holds a NUL byte (no file system names one; the OS call would raise)."""
    name = file_name.replace("\\", "/")
    if not name or "\x00" in name or name.startswith("/") or (len(name) > 1 and name[1] == ":"):
        return None
    parts = name.split("/")
    if ".." in parts:
        return None
    if "" not in parts and "." not in parts:  # already in its POSIX relative form
        return name
    return PurePosixPath(*[p for p in parts if p != "."]).as_posix()


class RootGuard:
    """Whether files, symlinks resolved, lie under one of the allowed roots: folders are resolved
    once, files only when they are links. `also` names further roots a link may resolve into (the
    image roots of a build's `--link` tree)."""

    def __init__(self, root: Path, *also: Path):
        self.root = root
        self.real_roots = tuple(dict.fromkeys(os.path.realpath(r) for r in (root, *also)))
        self._dirs: dict[str, bool] = {}

    def _inside(self, real: str) -> bool:
        return any(_under(real, r) for r in self.real_roots)

    def _folder_allows(self, path: str) -> bool:
        parent = os.path.dirname(path)
        ok = self._dirs.get(parent)
        if ok is None:
            ok = self._dirs[parent] = self._inside(os.path.realpath(parent))
        return ok

    def allows(self, path: Path) -> bool:
        path = str(path)
        if not self._folder_allows(path):
            return False
        if os.path.islink(path):
            return self._inside(os.path.realpath(path))
        return True

    def header_size(self, path: str) -> tuple[bool, tuple[int, int] | None]:
        """(allows(path), header_size(path)) in one step, the size None where not allowed: the
        file is opened without following a link, so a file that is not one is checked and opened
        by one call (what was an lstat and an open, and no window between them); a link is
        opened only when its target lies under a root."""
        if not _NO_FOLLOW:  # no O_NOFOLLOW here (Windows): check, then open
            return (True, header_size(path)) if self.allows(path) else (False, None)
        if not self._folder_allows(path):
            return False, None
        try:
            fd = os.open(path, _HEADER_FLAGS | _NO_FOLLOW)
        except OSError as exc:
            if exc.errno in (errno.ELOOP, errno.EMLINK) and os.path.islink(path):
                return (True, header_size(path)) if self._inside(os.path.realpath(path)) else (False, None)
            return True, None
        except ValueError:
            return True, None
        return True, _header_size_of(fd, path)


def _under(path: str, root: str) -> bool:
    return path == root or path.startswith(root.rstrip(os.sep) + os.sep)


def header_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from the file header, without decoding; None when unreadable. Only regular
    files (and links to them) are opened: a FIFO named like an image would block the read.

    A plain JPEG (no APP1, whose Exif orientation imagesize applies) or PNG is read here from its
    first bytes, in one read; anything else is imagesize's, as before. The fast path answers only
    where imagesize's own walk gives the same size (tests/test_images.py compares the two)."""
    try:  # non-blocking, so a FIFO opens at once; it is then refused as not a regular file
        fd = os.open(path, _HEADER_FLAGS)
    except (OSError, ValueError):
        return None
    return _header_size_of(fd, path)


def _header_size_of(fd: int, path: str | Path) -> tuple[int, int] | None:
    """header_size of the file open as `fd` (closed here)."""
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return None
        head = os.read(fd, HEADER_BYTES)
    except OSError:
        return None
    finally:
        os.close(fd)
    size = _plain_jpeg_size(head) if head[:2] == b"\xff\xd8" else _png_size(head)
    if size is None:
        import imagesize  # here, not at the top: it imports urllib (40 ms), and eval never reads a header

        try:
            size = imagesize.get(str(path))
        except (OSError, ValueError):
            return None
    w, h = size
    return (int(w), int(h)) if w > 0 and h > 0 else None


HEADER_BYTES = 8192
_HEADER_FLAGS = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0)
_NO_FOLLOW = getattr(os, "O_NOFOLLOW", 0)
_NOT_SOF = (0xC4, 0xC8, 0xCC)  # DHT, JPG, DAC: in the SOF range, but no frame header


def _plain_jpeg_size(head: bytes) -> tuple[int, int] | None:
    """The last frame header's size before the first scan, when every segment up to that scan is
    in `head`, each starts right at a marker (no fill bytes or standalone markers) and none is
    APP1; else None (imagesize reads the file)."""
    pos, size, n = 2, None, len(head)
    while pos + 2 <= n:
        if head[pos] != 0xFF:
            return None
        marker = head[pos + 1]
        if marker in (0xDA, 0xD9):
            return size
        if marker == 0xFF or marker == 0x01 or 0xD0 <= marker <= 0xD7 or marker == 0xE1 or pos + 4 > n:
            return None
        length = (head[pos + 2] << 8) | head[pos + 3]
        if length < 2:
            return None
        if 0xC0 <= marker <= 0xCF and marker not in _NOT_SOF:
            if length < 8 or pos + 9 > n:
                return None
            size = ((head[pos + 7] << 8) | head[pos + 8], (head[pos + 5] << 8) | head[pos + 6])
        pos += 2 + length
    return None


def _png_size(head: bytes) -> tuple[int, int] | None:
    if head[:8] != b"\x89PNG\r\n\x1a\n" or len(head) < 26 or head[12:16] != b"IHDR":
        return None
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
TRUNCATED = "image_truncated: the file ends before the image data does"
UNDECODABLE = "image_unreadable: the decoder could not read it"


def _image_bytes(path: Path) -> tuple[bytes | None, str | None]:
    """The file's bytes, or what stops them being read (a problem code as the reports give it).
    Only regular files are opened: a FIFO named like an image would block the read."""
    if os.path.lexists(path) and not os.path.isfile(path):
        return None, "image_unreadable: not a regular file (a FIFO, a device or a folder); not opened"
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None, f"image_not_found: {path} does not exist"
    except OSError as exc:
        return None, f"image_unreadable: {exc.strerror}"
    if not data:
        return None, "image_unreadable: the file is empty"
    return data, None


def _imdecode(data: bytes, flags: int):
    import cv2
    import numpy as np

    try:
        return cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    except cv2.error:
        return None


def decode_check(path: Path) -> tuple[tuple[int, int] | None, str | None]:
    """Decode fully. Returns ((w, h), None) or (None|size, problem) for unreadable/truncated files."""
    import cv2

    data, problem = _image_bytes(path)
    if problem is not None:
        return None, problem
    img = _imdecode(data, cv2.IMREAD_UNCHANGED)
    size = None if img is None else (int(img.shape[1]), int(img.shape[0]))
    if is_truncated(data):
        return size, TRUNCATED
    if img is None:
        return None, UNDECODABLE
    return size, None


def is_truncated(data: bytes) -> bool:
    """A JPEG without its end marker, or a PNG without IEND. libjpeg decodes a truncated file with
    grey fill and only a warning on stderr, so the bytes are checked before decoding."""
    return (data[:2] == b"\xff\xd8" and not data.rstrip(b"\0").endswith(b"\xff\xd9")) or (
        data[:4] == b"\x89PNG" and b"IEND" not in data[-16:])


def decode_image(path: str | os.PathLike, flags: int | None = None):
    """The image at `path` decoded (BGR, as cv2.imread gives it), or FlyposeError naming the file:
    missing, not a regular file, empty, truncated (checked before decoding, so libjpeg's warning
    never reaches the terminal) or undecodable."""
    import cv2

    from .errors import FlyposeError

    path = Path(path)
    data, problem = _image_bytes(path)
    img = None
    if problem is None and is_truncated(data):
        problem = TRUNCATED  # said before decoding: decoding it is what makes libjpeg warn
    if problem is None:
        img = _imdecode(data, cv2.IMREAD_COLOR if flags is None else flags)
        problem = UNDECODABLE if img is None else None
    if problem is not None:
        raise FlyposeError(f"{path}: {problem}")
    return img


def decode_many(paths: list[Path]) -> list[tuple[tuple[int, int] | None, str | None]]:
    """decode_check over all cores (OpenCV releases the GIL while decoding).

    libjpeg and libpng print their warnings straight to the process's stderr ("Corrupt JPEG data:
    premature end of data segment"), and a JPEG they warn about may still decode. Their output is
    captured instead; when there was any, the files that decoded are decoded again one by one, so
    each warning becomes a problem of its own file and nothing reaches the terminal.
    """
    from .io import thread_map

    with decoder_output() as chatter:
        results = thread_map(decode_check, paths)
    if chatter and chatter[0].strip():
        results = [checked_quietly(path) if problem is None else (size, problem)
                   for path, (size, problem) in zip(paths, results)]
    return results


def checked_quietly(path: Path) -> tuple[tuple[int, int] | None, str | None]:
    """decode_check of one file, with what the decoder printed made its problem."""
    with decoder_output() as chatter:
        size, problem = decode_check(path)
    said = " ".join(chatter[0].split())
    if problem is None and said:
        problem = f"image_corrupt: the decoder warned: {said[:200]}"
    return size, problem


@contextmanager
def decoder_output() -> Iterator[list[str]]:
    """Capture what C libraries write to file descriptor 2 while the block runs (OpenCV's own log
    is silenced too); the text is in the yielded list after the block."""
    import sys
    import tempfile

    import cv2

    out: list[str] = []
    # cv2.getLogLevel/setLogLevel exist in every 4.x wheel (cv2.utils.logging only in some); 0 is
    # LOG_LEVEL_SILENT
    level = cv2.getLogLevel()
    cv2.setLogLevel(0)
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with tempfile.TemporaryFile() as tmp:
            os.dup2(tmp.fileno(), 2)
            try:
                yield out
            finally:
                os.dup2(saved, 2)
                tmp.seek(0)
                out.append(tmp.read().decode("utf-8", "replace"))
    finally:
        os.close(saved)
        cv2.setLogLevel(level)


def fill_dont_care(img: np.ndarray, boxes: list[list[float]]) -> np.ndarray:
    """The image with every don't-care box filled with the image's mean colour (a copy)."""
    import numpy as np

    import cv2

    if not boxes:
        return img
    out = img.copy()
    c = img.shape[2]
    if img.dtype == np.uint8 and c <= 4 and img.flags.c_contiguous:
        # the exact per-channel sum (OpenCV sums 8-bit pixels in integers), over the count: the same
        # float as numpy's mean (its float64 sum of these integers is exact too), a tenth of its time
        mean = (np.array(cv2.sumElems(img)[:c]) / (img.shape[0] * img.shape[1])).round().astype(img.dtype)
    else:
        mean = img.reshape(-1, c).mean(0).round().astype(img.dtype)
    h, w = img.shape[:2]
    for x, y, bw, bh in boxes:
        x0, y0 = max(0, int(np.floor(x))), max(0, int(np.floor(y)))
        x1, y1 = min(w, int(np.ceil(x + bw))), min(h, int(np.ceil(y + bh)))
        if x1 > x0 and y1 > y0:
            out[y0:y1, x0:x1] = mean
    return out
