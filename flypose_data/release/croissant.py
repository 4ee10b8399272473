"""Croissant metadata: the release's record tables, its JSON-LD, and the checks `release verify` makes of it."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

from ..utils.errors import FlyposeError
from ..utils.images import safe_relative
from ..utils.io import (
    read_json,
    sha256_bytes,
    sha256_file,
)
from .meta import ATTRIBUTE_FIELDS, ReleaseMeta, licence_known


CROISSANT_CONTEXT = {
    "@language": "en", "@vocab": "https://schema.org/", "citeAs": "cr:citeAs", "column": "cr:column",
    "conformsTo": "dct:conformsTo", "cr": "http://mlcommons.org/croissant/", "rai": "http://mlcommons.org/croissant/RAI/",
    "data": {"@id": "cr:data", "@type": "@json"}, "dataType": {"@id": "cr:dataType", "@type": "@vocab"},
    "dct": "http://purl.org/dc/terms/", "equivalentProperty": "cr:equivalentProperty",
    "examples": {"@id": "cr:examples", "@type": "@json"}, "extract": "cr:extract", "field": "cr:field",
    "fileProperty": "cr:fileProperty", "fileObject": "cr:fileObject", "fileSet": "cr:fileSet", "format": "cr:format",
    "includes": "cr:includes", "isLiveDataset": "cr:isLiveDataset", "jsonPath": "cr:jsonPath", "key": "cr:key",
    "md5": "cr:md5", "parentField": "cr:parentField", "path": "cr:path", "recordSet": "cr:recordSet",
    "references": "cr:references", "regex": "cr:regex", "repeated": "cr:repeated", "replace": "cr:replace",
    "samplingRate": "cr:samplingRate", "sc": "https://schema.org/", "separator": "cr:separator", "source": "cr:source",
    "subField": "cr:subField", "transform": "cr:transform",
}


IMAGE_COLUMNS = ("id", "file_name", "width", "height", "collection", "background", "viewpoint", "altitude_m")
PERSON_COLUMNS = ("id", "image_id", "x", "y", "w", "h", "area", "iscrowd", "num_keypoints")


def record_tables(coco: dict) -> dict[str, bytes]:
    """Flat CSV views of the release for Croissant record sets (one row per image, one per annotation).

    Croissant reads every field of a record set from one file; COCO json holds two tables of
    different lengths, which mlcroissant cannot extract side by side, so the release ships both as CSV.
    """
    def to_csv(columns, rows) -> bytes:
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(columns)
        writer.writerows(rows)
        return buf.getvalue().encode()

    images = [(im["id"], im["file_name"], im["width"], im["height"],
               *(im["attributes"].get(k) for k in ATTRIBUTE_FIELDS)) for im in coco["images"]]  # empty: absent
    persons = [(a["id"], a["image_id"], *a["bbox"], a["area"], a["iscrowd"], a.get("num_keypoints", 0))
               for a in coco["annotations"]]
    return {"images.csv": to_csv(IMAGE_COLUMNS, images), "persons.csv": to_csv(PERSON_COLUMNS, persons)}


def croissant(meta: ReleaseMeta, files: dict[str, bytes], image_ext: set[str]) -> dict[str, Any]:
    """MLCommons Croissant 1.0 metadata: the files, the image file set, and two record sets."""
    types = {"id": "sc:Integer", "width": "sc:Integer", "height": "sc:Integer", "image_id": "sc:Integer",
             "iscrowd": "sc:Integer", "num_keypoints": "sc:Integer", "altitude_m": "sc:Float", "x": "sc:Float",
             "y": "sc:Float", "w": "sc:Float", "h": "sc:Float", "area": "sc:Float"}

    def record_set(name: str, table: str, columns: tuple[str, ...], description: str) -> dict:
        return {"@type": "cr:RecordSet", "@id": name, "name": name, "description": description,
                "field": [{"@type": "cr:Field", "@id": f"{name}/{c}", "name": c, "dataType": types.get(c, "sc:Text"),
                           "source": {"fileObject": {"@id": table}, "extract": {"column": c}}} for c in columns]}

    formats = {".json": "application/json", ".csv": "text/csv"}
    distribution = [{"@type": "cr:FileObject", "@id": name, "name": name, "contentUrl": name,
                     "encodingFormat": formats[Path(name).suffix], "sha256": sha256_bytes(data)}
                    for name, data in sorted(files.items())]
    distribution += [{"@type": "cr:FileSet", "@id": f"images{ext}", "name": f"images{ext}",
                      "encodingFormat": {".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".png": "image/png"}.get(ext, "application/octet-stream"),
                      "includes": f"images/**/*{ext}"} for ext in sorted(image_ext)]
    doc = {
        "@context": CROISSANT_CONTEXT,
        "@type": "sc:Dataset",
        "name": meta.name,
        "description": meta.data["description"].strip(),
        "conformsTo": "http://mlcommons.org/croissant/1.0",
        "url": meta.data.get("homepage", ""),
        "version": meta.version,
        "license": meta.data["licence"]["url"] if licence_known(meta) else meta.data["licence"]["name"],
        "citeAs": meta.data["citation"].strip(),
        "creator": [{"@type": "sc:Person", "name": c["name"]} for c in meta.data["creators"]],
        "distribution": distribution,
        "recordSet": [
            record_set("images", "images.csv", IMAGE_COLUMNS, "One record per image, with its release attributes."),
            record_set("persons", "persons.csv", PERSON_COLUMNS,
                       "One record per annotation (person or don't-care region); keypoints are in annotations.json."),
        ],
    }
    if meta.data.get("date_published"):
        doc["datePublished"] = meta.data["date_published"]
    return doc


def croissant_checksums(folder: Path) -> list[str]:
    """Every sha256 croissant.json records must be that of its file: a file edited and
    SHA256SUMS regenerated still differs from the Croissant metadata."""
    path = folder / "croissant.json"
    if not path.is_file():
        return []
    try:
        doc = read_json(path)
    except FlyposeError as exc:
        return [f"croissant.json: {exc}"]
    entries = doc.get("distribution") if isinstance(doc, dict) else None
    if not isinstance(entries, list):
        return ["croissant.json: no 'distribution' list"]
    problems = []
    for entry in entries:
        if not isinstance(entry, dict) or "sha256" not in entry:
            continue
        name = entry.get("contentUrl")
        if not isinstance(name, str) or safe_relative(name) != name:
            problems.append(f"croissant.json: file object {entry.get('@id')!r} has an unsafe contentUrl {name!r}")
        elif not (folder / name).is_file():
            problems.append(f"croissant.json: lists {name}, which is missing")
        elif sha256_file(folder / name) != entry["sha256"]:
            problems.append(f"{name}: checksum differs from the one croissant.json records")
    return problems


def croissant_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("mlcroissant") is not None


def check_croissant(folder: Path, coco: dict) -> list[str]:
    """Croissant metadata loads with mlcroissant (when installed) and yields one record per image."""
    if not (folder / "croissant.json").is_file():
        return ["croissant.json is missing"]
    import logging

    import mlcroissant as mlc

    logging.getLogger("absl").setLevel(logging.ERROR)
    try:
        ds = mlc.Dataset(jsonld=str(folder / "croissant.json"))
        n = sum(1 for _ in ds.records("images"))
    except Exception as exc:  # mlcroissant raises its own ValidationError and others
        return [f"croissant.json: mlcroissant could not load it: {str(exc).splitlines()[0]}"]
    if n != len(coco["images"]):
        return [f"croissant.json: {n} image records, annotations.json has {len(coco['images'])} images"]
    return []
