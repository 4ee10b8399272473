"""Shared helpers for the benchmark scripts: peak memory and tiny real image headers."""

from __future__ import annotations

import argparse
import resource
import struct
import sys


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, in MiB."""
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kb / 1024 if sys.platform != "darwin" else kb / 1024 / 1024


def jpeg_header(width: int, height: int) -> bytes:
    """A minimal baseline JPEG: SOI, JFIF APP0, SOF0 with the size, EOI. Header readers accept it."""
    app0 = b"\xff\xe0" + struct.pack(">H", 16) + b"JFIF\x00\x01\x01\x00\x00\x01\x00\x01\x00\x00"
    sof0 = b"\xff\xc0" + struct.pack(">HBHHB", 17, 8, height, width, 3) + b"\x01\x11\x00\x02\x11\x01\x03\x11\x01"
    return b"\xff\xd8" + app0 + sof0 + b"\xff\xd9"


def size_arguments(images: int, **counts: int) -> argparse.Namespace:
    """--images N, one --NAME N per count (e.g. annotations=1_500_000), and --workdir DIR."""
    from pathlib import Path

    ap = argparse.ArgumentParser()
    ap.add_argument("--images", type=int, default=images)
    for name, default in counts.items():
        ap.add_argument(f"--{name}", type=int, default=default)
    ap.add_argument("--workdir", type=Path, help="where the generated data goes (default: the temp folder)")
    return ap.parse_args()
