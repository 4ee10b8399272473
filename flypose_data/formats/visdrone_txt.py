"""VisDrone-DET txt: one file per image, ``x,y,w,h,score,category,truncation,occlusion`` per line."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from ..ledger import Ledger
from ..source import SourceImage, SourceLayout, SourceObject
from ._common import background_images, finite_floats, index_images, read_text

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


def read(layout: SourceLayout, ledger: Ledger, options: dict) -> Iterator[SourceImage]:
    index = index_images(layout.images_root, layout.image_exts)
    used: set[str] = set()
    for ann_path in layout.annotation_files:
        rel = ann_path.name
        stem = ann_path.stem
        if layout.split_list is not None and stem not in layout.split_list:
            continue
        objects = parse_file(read_text(ann_path), rel, ledger)
        file_name = index.get(stem.lower())
        if file_name is not None:
            used.add(file_name)
        yield SourceImage(file_name=file_name or f"{stem}{layout.image_exts[0]}",
                          annotation_file=rel, objects=objects)
    yield from background_images(layout, index, used, annotation_file="")
