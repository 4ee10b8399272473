"""Image files: sizes from headers, full decode checks, and paths that never leave their root."""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path, PurePosixPath
from typing import Iterator


def safe_relative(file_name: str) -> str | None:
    """The POSIX relative form of `file_name`, or None if it is absolute, climbs out with '..', or
    holds a NUL byte (no file system names one; the OS call would raise)."""
    name = file_name.replace("\\", "/")
    if not name or "\x00" in name or name.startswith("/") or (len(name) > 1 and name[1] == ":"):
        return None
    parts = PurePosixPath(name).parts
    if any(p == ".." for p in parts):
        return None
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

    def allows(self, path: Path) -> bool:
        parent = os.path.dirname(str(path))
        ok = self._dirs.get(parent)
        if ok is None:
            ok = self._dirs[parent] = self._inside(os.path.realpath(parent))
        if not ok:
            return False
        if os.path.islink(path):
            return self._inside(os.path.realpath(path))
        return True


def _under(path: str, root: str) -> bool:
    return path == root or path.startswith(root.rstrip(os.sep) + os.sep)


def header_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from the file header, without decoding; None when unreadable. Only regular
    files (and links to them) are opened: a FIFO named like an image would block the read."""
    import imagesize  # here, not at the top: it imports urllib (40 ms), and eval never reads a header

    if not os.path.isfile(path):
        return None
    try:
        w, h = imagesize.get(str(path))
    except (OSError, ValueError):
        return None
    return (int(w), int(h)) if w > 0 and h > 0 else None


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

    if not boxes:
        return img
    out = img.copy()
    mean = img.reshape(-1, img.shape[2]).mean(0).round().astype(img.dtype)
    h, w = img.shape[:2]
    for x, y, bw, bh in boxes:
        x0, y0 = max(0, int(np.floor(x))), max(0, int(np.floor(y)))
        x1, y1 = min(w, int(np.ceil(x + bw))), min(h, int(np.ceil(y + bh)))
        if x1 > x0 and y1 > y0:
            out[y0:y1, x0:x1] = mean
    return out
