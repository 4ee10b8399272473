"""VisDrone-DET txt: one file per image, ``x,y,w,h,score,category,truncation,occlusion`` per line."""

from __future__ import annotations

import io
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..ledger import Ledger
from ..source import ObjectTable, SourceImage, SourceLayout, SourceObject
from ._common import (
    background_images,
    find_image,
    finite_floats,
    index_images,
    read_text,
)

NAME = "visdrone_txt"

CATEGORIES = {
    0: "ignored regions", 1: "pedestrian", 2: "people", 3: "bicycle", 4: "car", 5: "van",
    6: "truck", 7: "tricycle", 8: "awning-tricycle", 9: "bus", 10: "motor", 11: "others",
}


def detect(path: Path) -> bool:
    path = Path(path)
    files = sorted(path.glob("annotations/*.txt"))[:3] if path.is_dir() else [path]
    for f in files:
        if f.suffix != ".txt" or not f.is_file():
            continue
        for line in read_text(f).splitlines()[:5]:
            parts = line.strip().rstrip(",").split(",")
            if len(parts) == 8 and finite_floats(parts) is not None:
                return True
    return False


def parse_file(text: str, rel: str, ledger: Ledger) -> list[SourceObject]:
    objects: list[SourceObject] = []
    for lineno, line in enumerate(text.split("\n"), start=1):
        line = line.strip()
        if not line:
            continue
        # Some public copies end lines with a comma; it carries no field.
        parts = line.rstrip(",").split(",")
        if len(parts) != 8:
            ledger.drop(rel, "malformed_line", line=lineno,
                        detail=f"expected 8 comma-separated fields, found {len(parts)}")
            continue
        values = finite_floats(parts)
        if values is None:
            ledger.drop(rel, "malformed_line", line=lineno, detail=f"non-numeric field in {line!r}")
            continue
        x, y, w, h, score, cat, trunc, occl = values
        if w < 0 or h < 0:
            ledger.drop(rel, "negative_size", line=lineno, detail=f"w={w:g} h={h:g}")
            continue
        label = CATEGORIES.get(int(cat), f"unknown:{int(cat)}") if cat == int(cat) else f"unknown:{cat:g}"
        objects.append(SourceObject(
            label=label, bbox=(x, y, w, h), line=lineno,
            fields={"score": int(score), "truncation": int(trunc), "occlusion": int(occl)},
        ))
    return objects


def _clean(text: str) -> int:
    """Rows in `text` when every line is 8 plain comma-separated fields (the fast path), else 0."""
    if not text or "\n\n" in text or text.startswith("\n") or ",\n" in text or " " in text:
        return 0
    rows = text.count("\n") + (0 if text.endswith("\n") else 1)
    return rows if text.count(",") == 7 * rows else 0


_NAMES = np.array([CATEGORIES[c] for c in range(len(CATEGORIES))], object)


def _labels(codes: np.ndarray) -> list[str]:
    """Category names of integer codes, one numpy gather for the known ones."""
    known = (codes >= 0) & (codes < len(_NAMES))
    names = _NAMES[np.where(known, codes, 0)]
    for i in np.flatnonzero(~known).tolist():
        names[i] = f"unknown:{codes[i]}"
    return names.tolist()


def _tables(block: np.ndarray, files: list[str], counts: list[int], ledger: Ledger) -> list[ObjectTable | None]:
    """Per-file columns from one parsed block; None for a file that needs the line-by-line path
    (a NaN, an infinite, fractional or huge flag)."""
    # a flag past int64 too: its cast would be a meaningless integer (the line parser names it)
    flags = block[:, 4:]
    bad_row = ~np.isfinite(block).all(1) | (flags != np.round(flags)).any(1) | (np.abs(flags) >= 2.0**63).any(1)
    starts = np.cumsum([0] + counts[:-1]) if counts else np.zeros(0, np.int64)
    lines = np.arange(len(block)) - np.repeat(starts, counts) + 1
    negative = ((block[:, 2] < 0) | (block[:, 3] < 0)) & ~bad_row
    per_file = (lambda rows: np.add.reduceat(rows, starts) > 0) if counts else (lambda rows: np.zeros(0, bool))
    # a huge or non-finite field makes its row bad (accounted as a drop above); its cast to int is
    # meaningless, and numpy's RuntimeWarning about it would only be noise on the terminal
    with np.errstate(invalid="ignore", over="ignore"):
        ints = np.nan_to_num(block[:, 4:]).astype(np.int64)
    labels = _labels(ints[:, 1])
    score, trunc, occl = ints[:, 0].tolist(), ints[:, 2].tolist(), ints[:, 3].tolist()
    line_list = lines.tolist()
    out: list[ObjectTable | None] = []
    for name, a, n, bad, neg in zip(files, starts.tolist(), counts, per_file(bad_row).tolist(),
                                    per_file(negative).tolist()):
        b = a + n
        if bad:
            out.append(None)
            continue
        if neg:
            for i in range(a, b):
                if negative[i]:
                    ledger.drop(name, "negative_size", line=line_list[i],
                                detail=f"w={block[i, 2]:g} h={block[i, 3]:g}")
            idx = [i for i in range(a, b) if not negative[i]]
            out.append(ObjectTable(labels=[labels[i] for i in idx], boxes=block[idx, :4],
                                   lines=[line_list[i] for i in idx],
                                   fields={"score": [score[i] for i in idx], "truncation": [trunc[i] for i in idx],
                                           "occlusion": [occl[i] for i in idx]}))
            continue
        out.append(ObjectTable(labels=labels[a:b], boxes=block[a:b, :4], lines=line_list[a:b],
                               fields={"score": score[a:b], "truncation": trunc[a:b], "occlusion": occl[a:b]}))
    return out


_INTEGER_BYTES = b"0123456789,\n+-"
_DIGITS_TO_ZERO = bytes.maketrans(b"123456789", b"000000000")


def _int64_text(text: str) -> bool:
    """Only integers that fit int64 (no other character, never 19 digits in a row: int64 holds
    every 18-digit number) and no "-0". Bytes translations, not a regex: a scan of the 7 MB of a
    VisDrone split's labels takes milliseconds instead of a third of a second."""
    if "-0" in text or not text.isascii():
        return False
    raw = text.encode("ascii")
    return not raw.translate(None, _INTEGER_BYTES) and raw.translate(_DIGITS_TO_ZERO).find(b"0" * 19) < 0


def _parse_block(text: str) -> np.ndarray | None:
    """Comma-separated rows as float64, or None when numpy refuses the text. VisDrone's fields are
    integers, and numpy's integer parser is about 4x its float parser, so a text of integers that
    fit int64 goes to it. Anything else goes to the float parser: the integer parser reads a float
    token (1e400) or an overflowing one through a float and casts it to a meaningless integer,
    with only a DeprecationWarning. A "-0" goes to the float parser too, which keeps its sign as
    float() does."""
    integers = _int64_text(text)
    try:
        block = np.loadtxt(io.StringIO(text), delimiter=",", dtype=np.int64 if integers else np.float64, ndmin=2,
                           comments=None)
    except ValueError:
        return None
    return block.astype(np.float64, copy=False)


def read(layout: SourceLayout, ledger: Ledger, options: dict) -> Iterator[SourceImage]:
    index = index_images(layout.images_root, layout.image_exts)
    used: set[str] = set()
    files = [p for p in layout.annotation_files if layout.split_list is None or p.stem in layout.split_list]
    texts = [read_text(p) for p in files]
    rows = [_clean(t) for t in texts]
    # Clean files are parsed in one C call; a file it rejects falls back to the line-by-line parser.
    tables: dict[int, ObjectTable | None] = {}
    clean = [i for i, r in enumerate(rows) if r]
    if clean:
        block = _parse_block("\n".join(texts[i].rstrip("\n") for i in clean))
        if block is not None and block.shape == (sum(rows[i] for i in clean), 8):
            found = _tables(block, [files[i].name for i in clean], [rows[i] for i in clean], ledger)
            tables = dict(zip(clean, found))
    for i, ann_path in enumerate(files):
        rel, stem = ann_path.name, ann_path.stem
        table = tables.get(i)
        objects = [] if table is not None else parse_file(texts[i], rel, ledger)
        yield SourceImage(file_name=find_image(index, stem, layout, used),
                          annotation_file=rel, objects=objects, table=table)
    yield from background_images(layout, index, used, annotation_file="", ledger=ledger)
