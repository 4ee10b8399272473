"""Convert one split of one source dataset into the COCO person format, with a full accounting."""

from __future__ import annotations

import glob
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from . import __version__
from .cards import DatasetCard
from .errors import FlyposeError
from .formats import get_reader
from .images import decode_many, header_size, inside, safe_relative
from .io import dumps_json, gc_paused, read_text_lines, write_json
from .keypoints import PERSON_CATEGORY
from .ledger import Ledger
from .source import SourceImage, SourceLayout, SourceObject

AREA_RULE = "area = w * h of the box after clipping to the image (no masks)"


@dataclass
class ConversionResult:
    coco: dict[str, Any]
    ledger: Ledger
    card: DatasetCard
    layout: SourceLayout

    def report(self) -> dict[str, Any]:
        return {
            "card": self.card.name,
            "card_sha256": self.card.sha256,
            "split": self.layout.split,
            "images": len(self.coco["images"]),
            "annotations": len(self.coco["annotations"]),
            **self.ledger.to_dict(),
        }


def _first_existing(patterns: list[str], source: Path, split: str, want_files: bool) -> tuple[str, list[Path]]:
    for pattern in patterns:
        pat = pattern.format(split=split)
        if want_files:
            hits = sorted(Path(p) for p in glob.glob(os.path.join(glob.escape(str(source)), pat)) if os.path.isfile(p))
            if hits:
                return pat, hits
        else:
            dirs = sorted(Path(p) for p in glob.glob(os.path.join(glob.escape(str(source)), pat)) if os.path.isdir(p))
            if dirs:
                return pat, dirs[:1]
    return patterns[0].format(split=split), []


def resolve_layout(card: DatasetCard, source: str | Path, split: str | None = None,
                   images_root: str | Path | None = None,
                   annotations: str | None = None) -> SourceLayout:
    """Find the annotation files and image folder of one split, as the card says they lie."""
    source = Path(source)
    split = split or card.default_split
    if split not in card.splits:
        raise FlyposeError(f"card {card.name!r} has no split {split!r}; its splits: "
                           f"{', '.join(card.splits)} (see 'flypose-data convert {card.name} --help')")
    if not source.exists():
        raise FlyposeError(f"{source}: source not found; pass the root of one {card.name} split")
    lay = card.layout
    exts = tuple(lay.get("image_exts", [".jpg", ".jpeg", ".png"]))
    if source.is_file():
        files = [source]
        root = Path(images_root) if images_root else source.parent
    else:
        if annotations:
            pat, files = _first_existing([annotations], source, split, want_files=True)
        else:
            pat, files = _first_existing(lay["annotations"], source, split, want_files=True)
        if not files:
            raise FlyposeError(
                f"{source}: no annotation files match {pat!r}; expected layout:\n"
                + card.describe_layout())
        if images_root:
            root = Path(images_root)
        else:
            _, dirs = _first_existing(lay["images"], source, split, want_files=False)
            root = dirs[0] if dirs else source / lay["images"][0].format(split=split)
    split_list = None
    if lay.get("split_list") and source.is_dir():
        list_file = source / lay["split_list"].format(split=split)
        if list_file.is_file():
            split_list = {ln.strip() for ln in read_text_lines(list_file) if ln.strip()}
    return SourceLayout(annotation_files=files, images_root=root, image_exts=exts,
                        split=split, split_list=split_list)


def _metadata(card: DatasetCard, image: SourceImage) -> dict[str, Any]:
    meta: dict[str, Any] = {}
    spec = card.data.get("metadata", {})
    rx = card.filename_regex
    if rx is not None:
        m = rx.search(Path(image.file_name).name)
        if m:
            values = spec.get("values", {})
            for key, val in m.groupdict().items():
                if val is None:
                    continue
                meta[key] = _number(values.get(key, {}).get(val, val))
    for key, paths in spec.get("fields", {}).items():
        for dotted in paths:
            val: Any = image.fields
            for part in dotted.split("."):
                val = val.get(part) if isinstance(val, dict) else None
            val = _number(val)
            if isinstance(val, (int, float)) and not isinstance(val, bool) and math.isfinite(val):
                meta[key] = val
                break
            if isinstance(val, str) and val:
                meta[key] = val
                break
    return meta


def _number(val: Any) -> Any:
    if isinstance(val, str):
        try:
            f = float(val)
        except ValueError:
            return val
        return int(f) if f.is_integer() and "." not in val else f
    return val


def _ignore_reason(card: DatasetCard, obj: SourceObject) -> str | None:
    if obj.label in card.ignore_labels:
        return f"class:{obj.label}"
    if obj.fields.get("iscrowd") in (1, True):
        return "iscrowd"
    for rule in card.data.get("ignore_when", []):
        if rule["field"] in obj.fields and obj.fields[rule["field"]] == rule["equals"]:
            return f"{rule['field']}={rule['equals']}"
    return None


@gc_paused()
def convert(card: DatasetCard, source: str | Path, *, split: str | None = None,
            images_root: str | Path | None = None, annotations: str | None = None,
            strict: bool = False, verify_images: bool = False,
            point_box_size: float | None = None, images_root_label: str | None = None) -> ConversionResult:
    """Convert one split. Lenient by default: problems go to the ledger; strict raises at the first."""
    layout = resolve_layout(card, source, split, images_root, annotations)
    if card.format == "points_xml" and not point_box_size:
        raise FlyposeError(
            f"{card.name} has point labels, not boxes: converting it invents box sizes. Pass an "
            "explicit --point-box-size PX (e.g. 10) to make PX x PX pseudo boxes centred on each point")
    ledger = Ledger(strict=strict)
    reader = get_reader(card.format)
    options = dict(card.reader_options)

    by_name: dict[str, SourceImage] = {}
    for image in reader.read(layout, ledger, options):
        rel = safe_relative(image.file_name)
        if rel is None:
            ledger.image_problem(image.annotation_file, "unsafe_file_name",
                                 f"{image.file_name!r} is absolute or climbs out with '..'; refused")
            _drop_all(ledger, image, "unsafe_file_name")
            continue
        if rel in by_name:
            ledger.image_problem(image.annotation_file, "duplicate_file_name",
                                 f"{rel!r} is listed twice; the second record's objects are dropped")
            _drop_all(ledger, image, "duplicate_file_name")
            continue
        image.file_name = rel
        by_name[rel] = image

    names = sorted(by_name)
    root = layout.images_root
    decoded: dict[str, tuple] = {}
    if verify_images:
        paths = [root / n for n in names]
        decoded = dict(zip(names, decode_many(paths)))

    images_out: list[dict] = []
    anns_out: list[dict] = []
    for name in names:
        image = by_name[name]
        path = root / name
        w, h = image.width, image.height
        if path.exists() and not inside(path, root):
            ledger.image_problem(name, "outside_root", f"{path} resolves outside {root}; refused")
            _drop_all(ledger, image, "outside_root")
            continue
        if verify_images:
            size, problem = decoded[name]
            if problem:
                code, detail = problem.split(": ", 1)
                ledger.image_problem(name, code, detail)
                if size is None:
                    _drop_all(ledger, image, code)
                    continue
            if w and h and size != (w, h):
                ledger.image_problem(name, "image_size_mismatch",
                                     f"annotation says {w}x{h}, the file decodes to {size[0]}x{size[1]}; "
                                     "the decoded size is used")
            w, h = size
        elif not (w and h):
            size = header_size(path) if path.is_file() else None
            if size is None:
                reason = "image_not_found" if not path.is_file() else "image_unreadable"
                ledger.image_problem(name, reason,
                                     f"no size in the annotation and none readable from {path}")
                _drop_all(ledger, image, reason)
                continue
            w, h = size
        image_id = len(images_out) + 1
        attrs: dict[str, Any] = {"source": card.name, "split": layout.split,
                                 "modality": card.modality, "original_file": name}
        if image.source_id is not None:
            attrs["original_id"] = image.source_id
        if image.annotation_file:
            attrs["annotation_file"] = image.annotation_file
        attrs.update(_metadata(card, image))
        images_out.append({"id": image_id, "file_name": name, "width": w, "height": h,
                           "attributes": attrs})
        for obj in image.objects:
            ann = _annotation(card, obj, image, w, h, ledger, point_box_size)
            if ann is not None:
                ann["id"] = len(anns_out) + 1
                ann["image_id"] = image_id
                anns_out.append(ann)

    coco = {
        "info": {
            "description": f"{card.data['title']} ({layout.split}) in the flypose-data COCO person format",
            "flypose": {
                "tool_version": __version__,
                "card": card.name,
                "card_sha256": card.sha256,
                "split": layout.split,
                "images_root": images_root_label if images_root_label is not None else str(root),
                "area_rule": AREA_RULE,
                "accounting": {k: getattr(ledger, k) for k in ("read", "kept", "ignored", "dropped")},
            },
        },
        "licenses": [{"id": 1, "name": card.data["licence"], "url": card.data["homepage"]}],
        "categories": [PERSON_CATEGORY],
        "images": images_out,
        "annotations": anns_out,
    }
    assert ledger.balanced(), "accounting invariant broken: read != kept + ignored + dropped"
    return ConversionResult(coco=coco, ledger=ledger, card=card, layout=layout)


def _drop_all(ledger: Ledger, image: SourceImage, reason: str) -> None:
    for obj in image.objects:
        ledger.drop(image.annotation_file or image.file_name, reason, line=obj.line,
                    source_id=obj.source_id)


def _annotation(card: DatasetCard, obj: SourceObject, image: SourceImage, w: int, h: int,
                ledger: Ledger, point_box_size: float | None) -> dict[str, Any] | None:
    where = image.annotation_file or image.file_name
    label = obj.label
    if label not in card.person_labels and label not in card.ignore_labels:
        ledger.drop(where, "non_person_class", line=obj.line, source_id=obj.source_id,
                    detail=label)
        return None
    attrs: dict[str, Any] = {"source_class": label}
    if obj.bbox is None:
        px, py = obj.point
        s = float(point_box_size)
        x, y, bw, bh = px - s / 2, py - s / 2, s, s
        attrs["pseudo_box"] = True
    else:
        x, y, bw, bh = obj.bbox
        if image.normalised:
            x, y, bw, bh = x * w, y * h, bw * w, bh * h
    x0, y0 = max(0.0, x), max(0.0, y)
    x1, y1 = min(float(w), x + bw), min(float(h), y + bh)
    cw, ch = x1 - x0, y1 - y0
    if cw < 1 or ch < 1:
        ledger.drop(where, "degenerate_box", line=obj.line, source_id=obj.source_id,
                    detail=f"box [{x:g}, {y:g}, {bw:g}, {bh:g}] is under 1 px after clipping to {w}x{h}")
        return None
    if (x0, y0, cw, ch) != (x, y, bw, bh):
        attrs["clipped"] = True
    reason = _ignore_reason(card, obj)
    if reason is not None:
        attrs["ignore_reason"] = reason
        ledger.ignore()
    else:
        ledger.keep()
    for key in ("occlusion", "truncation"):
        if key in obj.fields:
            attrs[key] = obj.fields[key]
    if obj.source_id is not None:
        attrs["source_id"] = obj.source_id
    if obj.line is not None:
        attrs["source_line"] = obj.line
    ann: dict[str, Any] = {
        "category_id": 1, "bbox": [x0, y0, cw, ch], "area": cw * ch,
        "iscrowd": 1 if reason is not None else 0, "attributes": attrs,
    }
    if obj.keypoints is not None:
        ann["keypoints"] = obj.keypoints
        ann["num_keypoints"] = sum(1 for v in obj.keypoints[2::3] if v > 0)
    return ann


def write_result(result: ConversionResult, out: str | Path, report: str | Path | None = None) -> Path:
    """Write the COCO file and its report (default OUT.report.json), each atomically."""
    out = Path(out)
    write_json(out, result.coco)
    report_path = Path(report) if report else out.with_name(out.name.removesuffix(".json") + ".report.json")
    rep = result.report()
    rep["output"] = out.name
    write_json(report_path, rep, indent=True)
    return report_path


def coco_bytes(result: ConversionResult) -> bytes:
    return dumps_json(result.coco)
