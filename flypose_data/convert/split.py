"""Convert one split of one source dataset into the COCO person format, with a full accounting."""

from __future__ import annotations

import math
import os
from collections import Counter
from dataclasses import dataclass
from itertools import chain, count, repeat
from operator import itemgetter
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..sources.cards import DatasetCard
from ..core.geometry import AREA_RULE, clip_xywh, num_keypoints
from ..core.person_set import coco_document
from ..utils.errors import FlyposeError
from ..sources.formats import get_reader
from ..utils.images import RootGuard, decode_many, safe_relative
from ..utils.io import gc_paused, read_json, write_json
from ..sources.ledger import Ledger
from ..sources.layout import resolve_layout
from ..sources.objects import ObjectTable, SourceImage, SourceLayout, SourceObject, TableRows

__all__ = ["AREA_RULE", "ConversionResult", "convert", "report_path_for", "write_result"]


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
            "images_root": str(self.layout.images_root),
            **self.ledger.to_dict(),
        }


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


@gc_paused()
def convert(card: DatasetCard, source: str | Path, *, split: str | None = None,
            images_root: str | Path | None = None, annotations: str | None = None,
            strict: bool = False, verify_images: bool = False,
            point_box_size: float | None = None, images_root_label: str | None = None,
            progress: bool = False) -> ConversionResult:
    """Convert one split. Lenient by default: problems go to the ledger; strict raises at the first.

    `progress` shows a bar over the images on stderr (the CLI turns it on for a terminal).
    """
    layout = resolve_layout(card, source, split, images_root, annotations)
    if card.format == "points_xml" and not point_box_size:
        raise FlyposeError(
            f"{card.name} has point labels, not boxes: converting it invents box sizes. Pass an "
            "explicit --point-box-size PX (e.g. 10) to make PX x PX pseudo boxes centred on each point")
    ledger = Ledger(strict=strict, source=str(source))
    reader = get_reader(card.format)
    options = dict(card.reader_options)
    if Path(source).is_file() and not reader.detect(Path(source)):
        if Path(source).suffix.lower() == ".json":
            read_json(source)  # a file that does not parse gets its own error, with the position
        raise FlyposeError(f"{source}: not a {card.format} annotation file, which card {card.name!r} reads "
                           f"(see 'flypose-data convert {card.name} --help' for the layout it expects)")

    by_name: dict[str, SourceImage] = {}
    for image in reader.read(layout, ledger, options):
        rel = safe_relative(image.file_name)
        if rel is None:
            ledger.image_problem(image.annotation_file, "unsafe_file_name",
                                 f"{image.file_name!r} is absolute, climbs out with '..' or holds a NUL byte; refused")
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
    kept_images: list[SourceImage] = []
    sizes: list[tuple[int, int]] = []
    guard = RootGuard(root)
    shown = names
    if progress:  # tqdm only when asked for: its import (multiprocessing among others) is 50 ms
        from tqdm import tqdm

        shown = tqdm(names, desc=card.name, unit="img", leave=False)
    root_s = str(root)
    for name in shown:
        image = by_name[name]
        # a string, not root / name: a Path per image is most of this loop's own time (the names
        # are safe_relative's POSIX form, so on POSIX the join is the Path's own text)
        path = os.path.join(root_s, name) if os.sep == "/" else str(root / name)
        w, h = image.width, image.height
        needs_header = not verify_images and not (w and h)
        if needs_header:  # checked and read in one step (RootGuard.header_size)
            allowed, size = guard.header_size(path)
        else:
            allowed = guard.allows(path)
        if not allowed:
            ledger.image_problem(name, "outside_root", f"{path} resolves outside {root}; refused")
            _drop_all(ledger, image, "outside_root")
            continue
        if verify_images:
            size, problem = decoded[name]
            if problem:
                code, detail = problem.split(": ", 1)
                ledger.image_problem(name, code, detail, image="dropped" if size is None else "kept")
                if size is None:
                    _drop_all(ledger, image, code)
                    continue
            if w and h and size != (w, h):
                ledger.image_problem(name, "image_size_mismatch",
                                     f"annotation says {w}x{h}, the file decodes to {size[0]}x{size[1]}; "
                                     "the decoded size is used")
            w, h = size
        elif needs_header:
            if size is None:
                reason = "image_unreadable" if os.path.isfile(path) else "image_not_found"
                ledger.image_problem(name, reason, f"{path} does not exist, and the annotation gives no size"
                                     if reason == "image_not_found" else
                                     f"no size in the annotation and none readable from {path}", image="dropped")
                _drop_all(ledger, image, reason)
                continue
            w, h = size
        elif not os.path.isfile(path):  # the size is the annotation's; the image's absence is still a fact
            ledger.image_problem(name, "image_not_found", f"{path} does not exist; kept with the annotation's "
                                 f"size {w}x{h}", image="kept")
        attrs: dict[str, Any] = {"source": card.name, "split": layout.split, "modality": card.modality,
                                 "original_file": name}
        if image.source_id is not None:
            attrs["original_id"] = image.source_id
        if image.annotation_file:
            attrs["annotation_file"] = image.annotation_file
        attrs.update(_metadata(card, image))
        images_out.append({"id": len(images_out) + 1, "file_name": name, "width": w, "height": h,
                           "attributes": attrs})
        kept_images.append(image)
        sizes.append((w, h))
    anns_out = _annotations(card, kept_images, sizes, ledger, point_box_size)
    # A named card may meet a split without persons; for generic the classes are the user's own
    # words, and not one object matching them means the words are wrong, not the data.
    if (card.name == "generic" and ledger.read and not (ledger.kept or ledger.ignored)
            and set(ledger.dropped_by_reason) == {"non_person_class"}):
        seen = Counter(e["detail"] for e in ledger.drops)
        raise FlyposeError(
            f"{source}: none of the {ledger.read} objects is a person or don't-care class of card {card.name!r}; "
            f"the classes seen: {', '.join(f'{c!r} x{k}' for c, k in seen.most_common())}. Name the person "
            "class (--person-class for generic), or check that this is the right card")

    coco = coco_document(
        images_out, anns_out,
        info={
            "description": f"{card.data['title']} ({layout.split}) in the flypose-data COCO person format",
            "flypose": {
                "tool_version": __version__,
                "card": card.name,
                "card_sha256": card.sha256,
                "split": layout.split,
                "images_root": images_root_label if images_root_label is not None else str(root),
                "accounting": {k: getattr(ledger, k) for k in ("read", "kept", "ignored", "dropped")},
            },
        },
        licenses=[{"id": 1, "name": card.data["licence"], "url": card.data["homepage"]}])
    assert ledger.balanced(), "accounting invariant broken: read != kept + ignored + dropped"
    return ConversionResult(coco=coco, ledger=ledger, card=card, layout=layout)


def _drop_all(ledger: Ledger, image: SourceImage, reason: str) -> None:
    for line, source_id in image.refs():
        ledger.drop(image.annotation_file or image.file_name, reason, line=line, source_id=source_id)


def _point_box(point: tuple[float, float], size: float | None) -> tuple[float, float, float, float]:
    """An explicit pseudo box of side `size` centred on a point label."""
    s = float(size)
    return (point[0] - s / 2, point[1] - s / 2, s, s)


class _Columns:
    """Every object of a split as numpy columns, in image order then source order. Each image's
    objects and table are kept as they come (a segment) and every column is joined once at the
    end: a split has a table per label file, thousands of them. A table's columns stay numpy
    arrays (its integer fields int64) from the reader to the records; objects' values are Python
    objects in object arrays. A column no object has is None."""

    def __init__(self, field_names: set[str]):
        self.field_names = sorted(field_names)
        self.label_codes: np.ndarray | None = None  # labels == label_names[label_codes], where known
        self.label_names: np.ndarray | None = None
        # objects: (image row, count, labels, boxes, lines, source ids, pseudo flags, keypoints,
        # fields); a table: (image row, count, table), laid out so in join() (_table_segment), with
        # None for the columns a table does not have (no ids, real boxes, no keypoints)
        self._segments: list[tuple] = []

    def add_objects(self, k: int, objects: list[SourceObject], point_box_size: float | None) -> None:
        if not objects:
            return
        boxes = np.array([o.bbox if o.bbox is not None else _point_box(o.point, point_box_size) for o in objects],
                         np.float64).reshape(-1, 4)
        self._segments.append((k, len(objects), [o.label for o in objects], boxes, [o.line for o in objects],
                               [o.source_id for o in objects], [o.bbox is None for o in objects],
                               [o.keypoints for o in objects],
                               {key: [o.fields.get(key) for o in objects] for key in self.field_names}))

    def add_table(self, k: int, t: ObjectTable | TableRows) -> None:
        self._segments.append((k, len(t), t))  # its columns are taken in join()

    def join(self) -> None:
        """The columns: image (int64), labels, lines, source_ids, fields (one per name; each an
        array or None), pseudo (bool), keypoints (a list, its values are lists; None where no
        object has keypoints) and boxes (n x 4)."""
        segs = self._segments
        counts = [s[1] for s in segs]
        self.n = sum(counts)
        self.image = np.repeat(np.array([s[0] for s in segs], np.int64), counts)
        if self._join_split_table(segs, counts):
            return
        segs = [s if len(s) == 9 else _table_segment(*s) for s in segs]
        self.labels, self.lines, self.source_ids = (_joined([s[i] for s in segs], counts) for i in (2, 4, 5))
        self.fields = {key: _joined([s[8].get(key) if s[8] is not None else None for s in segs], counts)
                       for key in self.field_names}
        if any(s[6] is not None for s in segs):
            self.pseudo = np.concatenate([np.asarray(s[6], bool) if s[6] is not None else np.zeros(s[1], bool)
                                          for s in segs])
        else:
            self.pseudo = np.zeros(self.n, bool)
        self.keypoints = (list(chain.from_iterable(s[7] if s[7] is not None else repeat(None, s[1]) for s in segs))
                          if any(s[7] is not None for s in segs) else None)
        self.boxes = np.concatenate([s[3] for s in segs]) if segs else np.zeros((0, 4))

    def _join_split_table(self, segs: list[tuple], counts: list[int]) -> bool:
        """The columns as one gather from the split's table (or its columns as they are), when
        every segment is rows of that one table (TableRows); False otherwise."""
        if not segs or len(segs[0]) != 3 or type(segs[0][2]) is not TableRows:
            return False
        whole = segs[0][2].parent
        if any(len(s) != 3 or type(s[2]) is not TableRows or s[2].parent is not whole for s in segs):
            return False
        starts = np.array([s[2].start for s in segs], np.int64)
        offsets = np.cumsum(counts) - counts
        if self.n == len(whole) and np.array_equal(starts, offsets):  # all its rows, in order
            def take(column):
                return column
        else:
            rows = np.repeat(starts - offsets, counts) + np.arange(self.n)

            def take(column):
                return column[rows]
        self.labels, self.lines, self.source_ids = take(whole.labels), take(whole.lines), None
        if whole.label_codes is not None:
            self.label_codes, self.label_names = take(whole.label_codes), whole.label_names
        self.fields = {key: take(whole.fields[key]) if key in whole.fields else None for key in self.field_names}
        self.pseudo, self.keypoints = np.zeros(self.n, bool), None
        self.boxes = take(_float_boxes(whole.boxes))
        return True


def _float_boxes(boxes: np.ndarray) -> np.ndarray:
    """A table's boxes as (n, 4) float64: as they are when they are already (no copy)."""
    if type(boxes) is np.ndarray and boxes.dtype == np.float64 and boxes.ndim == 2:
        return boxes
    return np.asarray(boxes, np.float64).reshape(-1, 4)


def _table_segment(k: int, n: int, t: ObjectTable | TableRows) -> tuple:
    """A table's segment in the layout of an objects' one (see _Columns)."""
    return (k, n, t.labels, _float_boxes(t.boxes), t.lines, None, None, None, t.fields)


def _joined(parts: list, counts: list[int]) -> np.ndarray | None:
    """One column from its segments (lists, arrays or None for a segment without it): None when
    no segment has it, the arrays' own dtype when every segment is an array, else an object array
    of Python values (None for the missing)."""
    if all(p is None for p in parts):
        return None
    if all(type(p) is np.ndarray for p in parts):
        return np.concatenate(parts)
    values = chain.from_iterable(p.tolist() if type(p) is np.ndarray else repeat(None, c) if p is None else p
                                 for p, c in zip(parts, counts))
    return np.fromiter(values, object, sum(counts))


def _take(column: np.ndarray | None, rows: np.ndarray) -> list:
    """A column's Python values at `rows` (None for a column no object has)."""
    return [None] * len(rows) if column is None else column[rows].tolist()


def _equals(column: np.ndarray | None, value: Any) -> np.ndarray | bool:
    """Element-wise `v == value` with Python's meaning (None equals nothing). An integer column
    meets an int or bool in numpy, exactly; anything else goes element by element, in C."""
    if column is None:
        return False
    if column.dtype.kind in "iu" and type(value) in (int, bool):
        return column == value
    return column.astype(object, copy=False) == value


def _annotations(card: DatasetCard, images: list[SourceImage], sizes: list[tuple[int, int]],
                 ledger: Ledger, point_box_size: float | None) -> list[dict[str, Any]]:
    """Classify, clip and account for every object of the kept images, column by column; the
    records are made from columns gathered for the kept rows."""
    rules = card.data.get("ignore_when", [])
    cols = _Columns({"iscrowd", "occlusion", "truncation", *(r["field"] for r in rules)})
    for k, image in enumerate(images):
        cols.add_objects(k, image.objects, point_box_size)
        if image.table is not None:
            cols.add_table(k, image.table)
    cols.join()
    n = cols.n
    if n == 0:
        return []
    img = cols.image
    wh = np.asarray(sizes, np.float64)
    iw, ih = wh[img, 0], wh[img, 1]
    boxes = cols.boxes
    normalised = np.asarray([im.normalised for im in images], bool)
    if normalised.any():
        normalised = normalised[img]
        x, y, bw, bh = boxes.T
        x, bw = np.where(normalised, x * iw, x), np.where(normalised, bw * iw, bw)
        y, bh = np.where(normalised, y * ih, y), np.where(normalised, bh * ih, bh)
        boxes = np.stack([x, y, bw, bh], axis=1)
    x, y, bw, bh = boxes.T

    kind = {label: 1 for label in card.person_labels} | {label: 2 for label in card.ignore_labels}
    if cols.label_codes is not None:  # a category's kind once, not a look-up per object
        cls = np.array([kind.get(name, 0) for name in cols.label_names.tolist()], np.int8)[cols.label_codes]
    else:
        cls = np.fromiter(map(kind.get, cols.labels, repeat(0)), np.int8, n)
    box, clipped = clip_xywh(boxes, iw, ih)
    cw, ch = box[:, 2], box[:, 3]
    degenerate = (cls > 0) & ((cw < 1) | (ch < 1))

    # Don't-care reason, first match wins: the class, the source's iscrowd, then the card's rules.
    reason = np.full(n, None, object)
    for rule in rules:
        col = cols.fields[rule["field"]]
        if col is None or (col.dtype == object and all(v is None for v in col)):
            ledger.warnings.append(f"card {card.name!r}: ignore rule on field {rule['field']!r} never applies: "
                                   f"no object of this split has that field (check the field name in the card)")
    for rule in reversed(rules):
        reason[_equals(cols.fields[rule["field"]], rule["equals"])] = f"{rule['field']}={rule['equals']}"
    reason[_equals(cols.fields["iscrowd"], 1)] = "iscrowd"  # 1 or True
    ignore_class = np.flatnonzero(cls == 2)
    if len(ignore_class):
        reason[ignore_class] = [f"class:{label}" for label in cols.labels[ignore_class].tolist()]
    keep = (cls > 0) & ~degenerate

    where = np.fromiter((im.annotation_file or im.file_name for im in images), object, len(images))

    def entries(reason: str, rows: np.ndarray, details: list[str]) -> list[dict[str, Any]]:
        files = where[img[rows]].tolist()
        lines, ids = _take(cols.lines, rows), _take(cols.source_ids, rows)
        if None not in lines and ids.count(None) == len(ids):  # a line for each, no ids: the usual case
            return [{"file": f, "reason": reason, "detail": d, "line": ln}
                    for f, d, ln in zip(files, details, lines)]
        out = []
        for f, d, ln, sid in zip(files, details, lines, ids):
            e = {"file": f, "reason": reason, "detail": d}
            if ln is not None:
                e["line"] = ln
            if sid is not None:
                e["source_id"] = sid
            out.append(e)
        return out

    other = np.flatnonzero(cls == 0)
    ledger.drop_many("non_person_class", entries("non_person_class", other, cols.labels[other].tolist()))
    bad = np.flatnonzero(degenerate)
    ledger.drop_many("degenerate_box", entries("degenerate_box", bad, [
        f"box [{bx:g}, {by:g}, {bwi:g}, {bhi:g}] is under 1 px after clipping to {int(wi)}x{int(hi)}"
        for bx, by, bwi, bhi, wi, hi in zip(*(v[bad].tolist() for v in (x, y, bw, bh, iw, ih)))]))
    has_reason = reason != None  # noqa: E711 (element-wise)
    dont_care = keep & has_reason
    n_ignored = int(dont_care.sum())
    ledger.keep(int(keep.sum()) - n_ignored)
    ledger.ignore(n_ignored)

    rows = np.flatnonzero(keep)
    kps = _gather(cols.keypoints, rows.tolist()) if cols.keypoints is not None else []
    kp_rows = [j for j, kp in enumerate(kps) if kp is not None]
    kp_counts = dict(zip(kp_rows, num_keypoints([kps[j] for j in kp_rows]).tolist())) if kp_rows else {}
    labels, sids, lines = cols.labels[rows].tolist(), _take(cols.source_ids, rows), _take(cols.lines, rows)
    occ_col, trunc_col = cols.fields["occlusion"], cols.fields["truncation"]
    occlusion, truncation = _take(occ_col, rows), _take(trunc_col, rows)
    pseudo, clips, reasons = cols.pseudo[rows].tolist(), clipped[rows].tolist(), reason[rows].tolist()
    # attributes: the usual row of a line format (no pseudo box, no id; occlusion, truncation and a
    # line given; neither clipped nor don't-care) in one literal, every other row by _attributes;
    # the same keys in the same order either way
    usual = (~(cols.pseudo | clipped | has_reason | _given(cols.source_ids, n))
             & _given(occ_col, n) & _given(trunc_col, n) & _given(cols.lines, n))[rows].tolist()
    out = [{"id": j, "image_id": image_id, "category_id": 1, "bbox": bbox, "area": a, "iscrowd": crowd,
            "attributes": {"source_class": label, "occlusion": occ, "truncation": trunc, "source_line": line}
            if u else _attributes(label, ps, clip, r, occ, trunc, sid, line)}
           for j, image_id, bbox, a, crowd, u, label, ps, clip, r, occ, trunc, sid, line in zip(
               count(1), (img[rows] + 1).tolist(), box[rows].tolist(), (cw * ch)[rows].tolist(),
               dont_care[rows].astype(np.int64).tolist(), usual, labels, pseudo, clips, reasons, occlusion,
               truncation, sids, lines)]
    for j in kp_rows:
        out[j]["keypoints"] = kps[j]
        out[j]["num_keypoints"] = kp_counts[j]
    return out


def _given(column: np.ndarray | None, n: int) -> np.ndarray:
    """Where a column of n rows holds a value: nowhere for a column no object has, everywhere
    for a typed one, where it is not None for an object column."""
    if column is None:
        return np.zeros(n, bool)
    if column.dtype != object:
        return np.ones(n, bool)
    return column != None  # noqa: E711 (element-wise)


def _attributes(label: str, pseudo: bool, clip: bool, r: str | None, occlusion: Any, truncation: Any,
                sid: Any, line: int | None) -> dict[str, Any]:
    """An annotation's attributes: what the source said of the object and what conversion did."""
    attrs: dict[str, Any] = {"source_class": label}
    if pseudo:
        attrs["pseudo_box"] = True
    if clip:
        attrs["clipped"] = True
    if r is not None:
        attrs["ignore_reason"] = r
    if occlusion is not None:
        attrs["occlusion"] = occlusion
    if truncation is not None:
        attrs["truncation"] = truncation
    if sid is not None:
        attrs["source_id"] = sid
    if line is not None:
        attrs["source_line"] = line
    return attrs


def _gather(values: list, rows: list[int]) -> list:
    """values[i] for each row, in one C call."""
    if not rows:
        return []
    picked = itemgetter(*rows)(values)
    return list(picked) if len(rows) > 1 else [picked]


def report_path_for(out: str | Path, report: str | Path | None = None) -> Path:
    """Where a conversion's report goes: `report`, or OUT.report.json beside OUT."""
    out = Path(out)
    return Path(report) if report else out.with_name(out.name.removesuffix(".json") + ".report.json")


def write_result(result: ConversionResult, out: str | Path, report: str | Path | None = None) -> Path:
    """Write the COCO file and its report (default OUT.report.json), each atomically."""
    out = Path(out)
    write_json(out, result.coco)
    report_path = report_path_for(out, report)
    rep = result.report()
    rep["output"] = out.name
    write_json(report_path, rep, indent=True)
    return report_path
