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


def _tables(block: np.ndarray, files: list[str], counts: list[int], ledger: Ledger) -> list[ObjectTable | None]:
    """Per-file columns from one parsed block; None for a file that needs the line-by-line path
    (a NaN, an infinite or fractional flag)."""
    bad_row = ~np.isfinite(block).all(1) | (block[:, 4:] != np.round(block[:, 4:])).any(1)
    offsets = np.cumsum([0] + counts)
    bad_file = np.add.reduceat(bad_row, offsets[:-1]) > 0 if len(counts) else np.zeros(0, bool)
    lines = np.concatenate([np.arange(1, c + 1) for c in counts]) if counts else np.zeros(0, int)
    negative = ((block[:, 2] < 0) | (block[:, 3] < 0)) & ~bad_row
    # a huge or non-finite field makes its row bad (accounted as a drop above); its cast to int is
    # meaningless, and numpy's RuntimeWarning about it would only be noise on the terminal
    with np.errstate(invalid="ignore", over="ignore"):
        labels = [CATEGORIES.get(c, f"unknown:{c}") for c in np.nan_to_num(block[:, 5]).astype(np.int64).tolist()]
        ints = np.nan_to_num(block[:, 4:]).astype(np.int64)
    score, trunc, occl = ints[:, 0].tolist(), ints[:, 2].tolist(), ints[:, 3].tolist()
    line_list = lines.tolist()
    out: list[ObjectTable | None] = []
    for k, (a, b) in enumerate(zip(offsets[:-1].tolist(), offsets[1:].tolist())):
        if bad_file[k]:
            out.append(None)
            continue
        keep = slice(a, b)
        if negative[a:b].any():
            for i in range(a, b):
                if negative[i]:
                    ledger.drop(files[k], "negative_size", line=line_list[i],
                                detail=f"w={block[i, 2]:g} h={block[i, 3]:g}")
            idx = [i for i in range(a, b) if not negative[i]]
            out.append(ObjectTable(labels=[labels[i] for i in idx], boxes=block[idx, :4],
                                   lines=[line_list[i] for i in idx],
                                   fields={"score": [score[i] for i in idx], "truncation": [trunc[i] for i in idx],
                                           "occlusion": [occl[i] for i in idx]}))
            continue
        out.append(ObjectTable(labels=labels[keep], boxes=block[keep, :4], lines=line_list[keep],
                               fields={"score": score[keep], "truncation": trunc[keep], "occlusion": occl[keep]}))
    return out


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
        try:
            block = np.loadtxt(io.StringIO("\n".join(texts[i].rstrip("\n") for i in clean)), delimiter=",",
                               dtype=np.float64, ndmin=2, comments=None)
        except ValueError:
            block = None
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
