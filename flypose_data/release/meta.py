"""The release's description (release.yaml): metadata, the licence, open points, and the normalised COCO file."""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .. import __version__
from ..core.geometry import num_keypoints
from ..core.person_set import PersonSet, coco_document
from ..utils.errors import FlyposeError
from ..utils.io import (
    read_text,
)
from ..utils.schema import read_checked_yaml


ATTRIBUTE_FIELDS = ("collection", "background", "viewpoint", "altitude_m")  # per image, each optional

@dataclass
class ReleaseMeta:
    data: dict[str, Any]
    path: Path
    attributes: dict[str, dict[str, Any]]   # file name -> those of collection, background, viewpoint, altitude_m known

    @property
    def name(self) -> str:
        return self.data["name"]

    @property
    def version(self) -> str:
        return self.data["version"]

    @property
    def folder(self) -> str:
        return f"{self.name}-v{self.version}"


def load_release(path: str | Path) -> ReleaseMeta:
    path = Path(path)
    data = read_checked_yaml(path, "release")
    attributes: dict[str, dict[str, Any]] = {}
    if data.get("images_file"):
        csv_path = path.parent / data["images_file"]
        if not csv_path.is_file():
            raise FlyposeError(f"{path}: images_file {data['images_file']!r} not found ({csv_path})")
        with io.StringIO(read_text(csv_path, lenient=False), newline="") as fh:
            reader = csv.DictReader(fh)
            columns = reader.fieldnames or []
            if "file_name" not in columns:
                raise FlyposeError(f"{csv_path}: no file_name column (the others, {', '.join(ATTRIBUTE_FIELDS)}, "
                                   "are each optional)")
            unknown = [c for c in columns if c not in ("file_name", *ATTRIBUTE_FIELDS)]
            if unknown:
                raise FlyposeError(f"{csv_path}: unknown column(s) {', '.join(unknown)}; the columns are file_name, "
                                   + ", ".join(ATTRIBUTE_FIELDS))
            for line, row in enumerate(reader, start=2):
                short = [k for k in columns if row.get(k) is None]
                if short:  # a short row: csv gives None for the cells it lacks
                    raise FlyposeError(f"{csv_path} line {line}: no {', '.join(short)} cell; every row has a cell for "
                                       "each column (leave it empty where the value is not known)")
                name = row["file_name"]
                if name in attributes:
                    raise FlyposeError(f"{csv_path} line {line}: {name!r} is listed twice")
                attributes[name] = _row_attributes({k: row[k] for k in ATTRIBUTE_FIELDS if k in row},
                                                   f"{csv_path} line {line}")
    for name, values in list(data.get("images", {}).items()):
        attributes[name] = _row_attributes(dict(values), f"{path}: images.{name}")
    return ReleaseMeta(data=data, path=path, attributes=attributes)


def _row_attributes(values: dict[str, Any], where: str) -> dict[str, Any]:
    """One image's release attributes, each optional: an empty cell is absent, never a value made
    up for it; a viewpoint is top-down or oblique, an altitude a finite number of metres."""
    out: dict[str, Any] = {}
    for key, value in values.items():
        if value is None or (isinstance(value, str) and not value.strip()):
            continue
        if key == "viewpoint" and value not in ("top-down", "oblique"):
            raise FlyposeError(f"{where}: viewpoint must be top-down or oblique, not {value!r} (or leave it empty)")
        if key == "altitude_m":
            try:
                value = float(value)
            except (TypeError, ValueError):
                value = math.nan
            if not math.isfinite(value):
                raise FlyposeError(f"{where}: altitude_m {values[key]!r} is not a finite number of metres "
                                   "(or leave it empty)")
        out[key] = value
    return out


def licence_known(meta: ReleaseMeta) -> bool:
    return str(meta.data["licence"].get("id", "")).lower() not in ("", "unknown")


def licence_line(meta: ReleaseMeta) -> str:
    lic = meta.data["licence"]
    if not licence_known(meta):
        return lic["name"]
    return f"{lic['name']} ({lic['id']}, {lic['url']})"


def open_points(meta: ReleaseMeta) -> list[str]:
    """What keeps a release from being final: an unstated licence, no publication date, and any
    value of release.yaml still marked as a placeholder."""
    points = []
    if not licence_known(meta):
        points.append("the licence is not published (licence.id: unknown)")
    if not meta.data.get("date_published"):
        points.append("no date_published")

    def walk(value: Any, where: str) -> None:
        if isinstance(value, dict):
            for k, v in value.items():
                walk(v, f"{where}.{k}" if where else str(k))
        elif isinstance(value, list):
            for i, v in enumerate(value):
                walk(v, f"{where}[{i}]")
        elif isinstance(value, str) and ("placeholder" in value.lower() or "todo" in value.lower().split()):
            points.append(f"{where} is a placeholder")

    walk({k: v for k, v in meta.data.items() if k not in ("images",)}, "")
    return points


def release_warnings(meta: ReleaseMeta) -> list[str]:
    """Warnings for a draft; a final release with an open point is an error."""
    points = open_points(meta)
    if meta.data.get("status", "draft") == "final":
        if points:
            raise FlyposeError(f"{meta.path}: status is final but {'; '.join(points)}; "
                               "fill them in, or keep status: draft")
        return []
    return [f"{meta.path}: draft release: {p}" for p in points] or [f"{meta.path}: draft release"]


# ---------------------------------------------------------------- build


def normalise(persons: PersonSet, meta: ReleaseMeta) -> dict:
    """The release's COCO person file: one category, ids by file name, area = w*h, attributes attached."""
    images = sorted(persons.image_records, key=lambda im: im["file_name"])  # names are unique (_collect_images)
    new_id = {im["id"]: i + 1 for i, im in enumerate(images)}
    out_images = [{"id": new_id[im["id"]], "file_name": im["file_name"], "width": im["width"], "height": im["height"],
                   "attributes": {**im.get("attributes", {}), **meta.attributes.get(im["file_name"], {}),
                                  "original_id": im["id"]}} for im in images]
    anns = sorted(persons.annotation_records, key=lambda a: (new_id[a["image_id"]], a["id"]))
    out_anns = []
    for a in anns:
        x, y, w, h = (float(v) for v in a["bbox"])
        ann = {"id": len(out_anns) + 1, "image_id": new_id[a["image_id"]], "category_id": 1,
               "bbox": [x, y, w, h], "area": w * h, "iscrowd": int(a.get("iscrowd", 0)),
               "attributes": {**a.get("attributes", {}), "original_id": a["id"]}}
        if a.get("keypoints") is not None:
            ann["keypoints"] = [float(v) if i % 3 != 2 else int(v) for i, v in enumerate(a["keypoints"])]
            ann["num_keypoints"] = int(a.get("num_keypoints", num_keypoints(a["keypoints"])))
        out_anns.append(ann)
    return coco_document(
        out_images, out_anns,
        info={"description": meta.data["description"], "version": meta.version, "name": meta.name,
              "flypose": {"tool_version": __version__, "area_rule": "area = w * h of the box"}},
        licenses=[{"id": 1, "name": meta.data["licence"]["name"], "url": meta.data["licence"]["url"]}])
