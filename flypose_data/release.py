"""FlyPose-104 releases: build (validate, normalise, datasheet, Croissant, checksums, reproducible
zip), verify a release folder or zip, and diff two releases.

Nothing outside the named roots is read or written: image names are checked, symlinks that leave
the image root are refused, zip entries are checked before extraction.
"""

from __future__ import annotations

import csv
import io
import math
import re
import shutil
import stat
import tempfile
import zipfile
import zlib
from collections import Counter
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from string import Template
from typing import Any, Iterator

import numpy as np

from . import __version__
from .core.built_set import ImageFolder, ImageLocator, require_images
from .core.geometry import greedy_iou_pairs, num_keypoints
from .core.records import annotation_changes
from .core.keypoints import KEYPOINT_NAMES
from .core.person_set import PersonSet, bin_label, coco_document
from .errors import CorruptRelease, FlyposeError, extra_hint
from .images import safe_relative
from .io import (
    atomic_write_bytes,
    dumps_json,
    fault_point,
    read_json,
    read_text,
    sha256_bytes,
    sha256_file,
)
from .schema import read_checked_yaml, schema_errors
from .stats import size_buckets
from .validate import Report, format_report, validate

ATTRIBUTE_FIELDS = ("collection", "background", "viewpoint", "altitude_m")
ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # fixed: the same inputs give the same zip bytes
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


@dataclass
class ReleaseMeta:
    data: dict[str, Any]
    path: Path
    attributes: dict[str, dict[str, Any]]   # file name -> collection, background, viewpoint, altitude_m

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
    attributes: dict[str, dict[str, Any]] = dict(data.get("images", {}))
    if data.get("images_file"):
        csv_path = path.parent / data["images_file"]
        if not csv_path.is_file():
            raise FlyposeError(f"{path}: images_file {data['images_file']!r} not found ({csv_path})")
        with io.StringIO(read_text(csv_path, lenient=False), newline="") as fh:
            reader = csv.DictReader(fh)
            missing = [c for c in ("file_name", *ATTRIBUTE_FIELDS) if c not in (reader.fieldnames or [])]
            if missing:
                raise FlyposeError(f"{csv_path}: missing column(s) {', '.join(missing)}")
            for line, row in enumerate(reader, start=2):
                missing_cells = [k for k in ("file_name", *ATTRIBUTE_FIELDS) if row.get(k) is None]
                if missing_cells:  # a short row: csv gives None for the cells it lacks
                    raise FlyposeError(f"{csv_path} line {line}: no {', '.join(missing_cells)} cell; every row needs "
                                       "file_name, " + ", ".join(ATTRIBUTE_FIELDS))
                name = row["file_name"]
                if name in attributes:
                    raise FlyposeError(f"{csv_path} line {line}: {name!r} is listed twice")
                if row["viewpoint"] not in ("top-down", "oblique"):
                    raise FlyposeError(f"{csv_path} line {line}: viewpoint must be top-down or oblique, not {row['viewpoint']!r}")
                try:
                    alt = float(row["altitude_m"])
                except ValueError:
                    alt = math.nan
                if not math.isfinite(alt):
                    raise FlyposeError(f"{csv_path} line {line}: altitude_m {row['altitude_m']!r} is not a finite "
                                       "number of metres")
                attributes[name] = {"collection": row["collection"], "background": row["background"],
                                    "viewpoint": row["viewpoint"], "altitude_m": alt}
    return ReleaseMeta(data=data, path=path, attributes=attributes)


def licence_known(meta: ReleaseMeta) -> bool:
    return str(meta.data["licence"].get("id", "")).lower() not in ("", "unknown")


def _licence_line(meta: ReleaseMeta) -> str:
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
    names = [im["file_name"] for im in images]
    missing = [n for n in names if n not in meta.attributes]
    if missing:
        raise FlyposeError(f"{meta.path}: no attributes (collection, background, viewpoint, altitude_m) for "
                           f"{len(missing)} image(s), e.g. {missing[0]!r}; add them to {meta.data.get('images_file') or 'images'}")
    new_id = {im["id"]: i + 1 for i, im in enumerate(images)}
    out_images = [{"id": new_id[im["id"]], "file_name": im["file_name"], "width": im["width"], "height": im["height"],
                   "attributes": {**im.get("attributes", {}), **meta.attributes[im["file_name"]],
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


ALTITUDE_BINS = (0, 10, 20, 30, 40, 50)  # m; the last bin is '>= 50 m'


def release_stats(coco: dict | PersonSet) -> dict[str, Any]:
    ps = PersonSet.from_coco(coco)
    persons = ps.subset(annotations=ps.persons)
    alts = [float(a) for a in ps.image_attribute("altitude_m")]
    v = persons.keypoints[:, :, 2].astype(np.int64)  # persons without keypoints count as v=0 throughout
    vis = np.stack([(v == k).sum(0) for k in range(3)], axis=1)
    altitude = ps.group_by("altitude_m", bins=ALTITUDE_BINS, unit="m")
    edges = list(ALTITUDE_BINS) + [float("inf")]
    return {
        "images": len(ps), "persons": len(persons.annotation_records),
        "dont_care": len(ps.annotation_records) - len(persons.annotation_records),
        "labelled_keypoints": int(vis[:, 1:].sum()),
        "altitude_m": {"min": min(alts), "median": float(np.median(alts)), "max": max(alts),
                       "bins": {label: len(altitude[label]) if label in altitude else 0
                                for label in (bin_label(lo, hi, "m") for lo, hi in zip(edges, edges[1:]))}},
        "background": _counts(ps.image_attribute("background")),
        "viewpoint": _counts(ps.image_attribute("viewpoint")),
        "collection": _counts(ps.image_attribute("collection")),
        "keypoint_visibility": {KEYPOINT_NAMES[k]: {"v0": int(vis[k, 0]), "v1": int(vis[k, 1]), "v2": int(vis[k, 2])}
                                for k in range(len(KEYPOINT_NAMES))},
        "box_sizes": size_buckets(persons.boxes[:, 2], persons.boxes[:, 3], side_prefix="side_"),
    }


def _counts(values: list) -> dict[str, int]:
    return dict(sorted(Counter(values).items()))


def _table(rows: dict[str, Any], header: tuple[str, str]) -> str:
    lines = [f"| {header[0]} | {header[1]} |", "| --- | ---: |"]
    lines += [f"| {k} | {v} |" for k, v in rows.items()]
    return "\n".join(lines)


def datasheet(meta: ReleaseMeta, stats: dict[str, Any], template: str) -> str:
    vis = stats["keypoint_visibility"]
    vis_table = "\n".join(["| keypoint | v=0 | v=1 | v=2 |", "| --- | ---: | ---: | ---: |"]
                          + [f"| {k} | {c['v0']} | {c['v1']} | {c['v2']} |" for k, c in vis.items()])
    return Template(template).substitute(
        name=meta.name, version=meta.version, description=meta.data["description"].strip(),
        homepage=meta.data.get("homepage", "-"), status=meta.data.get("status", "draft"),
        licence=_licence_line(meta),
        creators=", ".join(c["name"] + (f" ({c['affiliation']})" if c.get("affiliation") else "")
                           for c in meta.data["creators"]),
        images=stats["images"], persons=stats["persons"], dont_care=stats["dont_care"],
        labelled_keypoints=stats["labelled_keypoints"],
        altitude_min=f"{stats['altitude_m']['min']:g}", altitude_median=f"{stats['altitude_m']['median']:g}",
        altitude_max=f"{stats['altitude_m']['max']:g}",
        altitude_table=_table(stats["altitude_m"]["bins"], ("altitude", "images")),
        background_table=_table(stats["background"], ("background", "images")),
        viewpoint_table=_table(stats["viewpoint"], ("viewpoint", "images")),
        collection_table=_table(stats["collection"], ("collection", "images")),
        visibility_table=vis_table,
        box_table=_table(stats["box_sizes"], ("bucket", "persons")),
        citation=meta.data["citation"].strip(),
    )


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
               *(im["attributes"][k] for k in ATTRIBUTE_FIELDS)) for im in coco["images"]]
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


def _collect_images(images: list, locator: ImageLocator) -> dict[str, Path]:
    """file_name -> image path, each checked: a clean relative name, present, inside the roots."""
    out = {}
    if not all(isinstance(im, dict) and isinstance(im.get("file_name"), str) for im in images):
        raise FlyposeError("every image record needs a file_name string; run 'flypose-data validate' on the annotations")
    names = Counter(im["file_name"] for im in images)
    twice = [n for n, c in names.items() if c > 1]
    if twice:
        raise FlyposeError(f"image {twice[0]!r} is listed twice in the annotations; each image once")
    for im in images:
        rel = safe_relative(im["file_name"])
        src = locator.path(im["file_name"]) if rel == im["file_name"] else None
        if src is None:
            raise FlyposeError(f"image file_name {im['file_name']!r} is absolute, climbs out with '..' or is not "
                               "a clean relative POSIX path; refused")
        if not src.is_file():
            raise FlyposeError(f"image {rel!r} not found under {locator.describe()}")
        if not locator.allows(src):
            raise FlyposeError(f"image {rel!r} is a symlink that points out of {locator.describe()}; refused")
        out[rel] = src
    return out


def _checksums(folder: Path) -> bytes:
    lines = []
    for p in sorted(folder.rglob("*")):
        if p.is_file() and p.name != "SHA256SUMS":
            lines.append(f"{sha256_file(p)}  {p.relative_to(folder).as_posix()}\n")
    return "".join(lines).encode()


def _zip_folder(folder: Path, out: Path) -> Path:
    """Sorted entries, fixed dates and modes: byte-identical for the same files."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=9) as zf:
        for p in sorted(folder.rglob("*")):
            if not p.is_file():
                continue
            info = zipfile.ZipInfo(f"{folder.name}/{p.relative_to(folder).as_posix()}", date_time=ZIP_DATE)
            info.external_attr = (stat.S_IFREG | 0o644) << 16
            info.create_system = 3
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, p.read_bytes(), compress_type=zipfile.ZIP_DEFLATED, compresslevel=9)
    return atomic_write_bytes(out, buf.getvalue())


@dataclass
class BuiltRelease:
    folder: Path
    zip_path: Path
    stats: dict[str, Any]
    report: Report
    warnings: list[str] = field(default_factory=list)
    released: Report | None = None          # validate's report on the released annotations.json
    fixed: dict[str, int] = field(default_factory=dict)  # finding code -> how many the build repaired


def build_release(release_yaml: str | Path, annotations: str | Path, images_dir: str | Path | None,
                  dist: str | Path) -> BuiltRelease:
    """A release folder and zip from hand annotations and their images (`images_dir`, or, for a
    built set's file, the images its build manifest names)."""
    meta = load_release(release_yaml)
    warnings = release_warnings(meta)  # a final release with an open point stops here
    dist = Path(dist)
    folder = dist / meta.folder
    zip_path = dist / f"{meta.folder}.zip"
    _finish_interrupted_release(dist, meta.folder)
    if folder.exists() or zip_path.exists():
        raise FlyposeError(f"{folder} already exists: version {meta.version} was built before; bump 'version' "
                           f"in {meta.path} (releases are never overwritten)")
    coco = read_json(annotations)
    if not isinstance(coco, dict) or not isinstance(coco.get("images"), list):
        raise FlyposeError(f"{annotations}: not a COCO file (expected an object with an 'images' list)")
    locator = require_images(annotations, images_dir, option="--images")
    if images_dir is not None and not Path(images_dir).is_dir():
        raise FlyposeError(f"--images {images_dir}: not a folder")
    sources = _collect_images(coco["images"], locator)  # path safety first: nothing outside is read
    report = validate(coco, Report(str(annotations)), images=locator)
    if report.errors or report.unusable:
        raise FlyposeError(f"{annotations}: validation found {report.errors} error(s); the release is blocked.\n"
                           + format_report(report))
    normal = normalise(PersonSet.from_coco(coco), meta)
    # the released file is validated too: normalising repairs some findings (area = w*h, ...), and a
    # person reads which ones, not two counts that disagree
    released = validate(normal, Report("annotations.json"), images=locator)
    fixed = {code: n - released.counts.get(code, 0) for code, n in report.counts.items()
             if n > released.counts.get(code, 0)}
    stats = release_stats(normal)
    expected = meta.data.get("expected", {})
    for key in ("images", "persons"):
        if key in expected and stats[key] != expected[key]:
            raise FlyposeError(f"{meta.path}: expected {expected[key]} {key}, the annotations have {stats[key]}; "
                               "fix the annotations or update 'expected'")
    if "altitude_m" in expected:
        lo, hi = expected["altitude_m"]
        if stats["altitude_m"]["min"] < lo or stats["altitude_m"]["max"] > hi:
            raise FlyposeError(f"{meta.path}: altitudes {stats['altitude_m']['min']:g}-{stats['altitude_m']['max']:g} m "
                               f"fall outside the expected {lo:g}-{hi:g} m")

    template_path = meta.path.parent / "DATASHEET.template.md"
    template = read_text(template_path, lenient=False) if template_path.is_file() else "# $name v$version\n"
    dist.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{meta.folder}.", dir=dist))
    stage = tmp / meta.folder
    current = stage  # the file being written, named if the write fails (a full disk, a size limit)
    try:
        (stage / "images").mkdir(parents=True)
        files = {"annotations.json": dumps_json(normal, indent=True), **record_tables(normal)}
        for name, data in files.items():
            current = stage / name
            current.write_bytes(data)
        for rel, src in sorted(sources.items()):
            current = stage / "images" / rel
            current.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, current)
        for name, text in (("LICENSE", _licence_text(meta)), ("DATASHEET.md", datasheet(meta, stats, template))):
            current = stage / name
            current.write_text(text, encoding="utf-8")
        exts = {Path(n).suffix.lower() for n in sources}
        current = stage / "croissant.json"
        current.write_bytes(dumps_json(croissant(meta, files, exts), indent=True))
        current = stage / "SHA256SUMS"
        current.write_bytes(_checksums(stage))
        fault_point()
        current = tmp / f"{meta.folder}.zip"
        _zip_folder(stage, current)
        # the two moves that publish: a kill between them is finished by _finish_interrupted_release
        stage.rename(folder)
        fault_point()
        (tmp / f"{meta.folder}.zip").rename(zip_path)
        fault_point()
    except OSError as exc:
        name = current.name if current.parent in (stage, tmp) else f"images/{current.relative_to(stage / 'images')}"
        raise FlyposeError(f"{folder.parent}: could not write {name} of the release ({exc.strerror or exc}); nothing "
                           "was published (free some space, or raise the file size limit, and run again)") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return BuiltRelease(folder=folder, zip_path=zip_path, stats=stats, report=report, warnings=warnings,
                        released=released, fixed=fixed)


def _finish_interrupted_release(dist: Path, name: str) -> None:
    """A release build killed between its two moves left the folder published and the finished zip
    in its temp folder: move the zip too. Any other temp folder of a killed build is dropped (nothing
    of it was published)."""
    if not dist.is_dir():
        return
    folder, zip_path = dist / name, dist / f"{name}.zip"
    own = re.compile(re.escape(f".{name}.") + r"[a-z0-9_]{8}")  # tempfile.mkdtemp's names for this version
    for tmp in sorted(dist.glob(f".{name}.*")):
        if not tmp.is_dir() or not own.fullmatch(tmp.name):
            continue
        staged_zip = tmp / f"{name}.zip"
        if folder.is_dir() and not zip_path.exists() and staged_zip.is_file() and not (tmp / name).exists():
            staged_zip.rename(zip_path)
        shutil.rmtree(tmp, ignore_errors=True)


def _licence_text(meta: ReleaseMeta) -> str:
    lic = meta.data["licence"]
    if not licence_known(meta):
        return (f"{meta.name} v{meta.version}: no licence has been published.\n{lic['name']}.\n"
                f"See {lic.get('url') or meta.data.get('homepage', 'the dataset homepage')}.\n")
    if lic.get("text_file"):
        path = meta.path.parent / lic["text_file"]
        if not path.is_file():
            raise FlyposeError(f"{meta.path}: licence text_file {lic['text_file']!r} not found")
        return read_text(path, lenient=False)
    return f"{meta.name} v{meta.version} is released under {lic['name']} ({lic['id']}).\nFull text: {lic['url']}\n"


# ---------------------------------------------------------------- verify and diff


@contextmanager
def opened_release(path: str | Path) -> Iterator[Path]:
    """A release folder as is, or a zip extracted (with entry checks) into a temporary folder."""
    path = Path(path)
    if path.is_dir():
        yield path
        return
    if not zipfile.is_zipfile(path):
        raise FlyposeError(f"{path}: neither a release folder nor a zip")
    with tempfile.TemporaryDirectory() as tmp:
        try:
            with zipfile.ZipFile(path) as zf:
                top = _extract_checked(zf, path, Path(tmp).resolve())
        except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError) as exc:
            raise CorruptRelease(f"{path}: the zip is damaged ({exc}); nothing was extracted. "
                                 "Download or build the release again") from None
        yield top


MAX_RELEASE_BYTES = 16 << 30   # all entries, extracted: far above any FlyPose-104 version
MAX_ENTRY_RATIO = 200          # uncompressed / compressed, for entries over 1 MiB (JSON deflates ~10x)


def _extract_checked(zf: zipfile.ZipFile, path: Path, root: Path) -> Path:
    """Extract a release zip after checking every entry: a safe relative name, no link, no
    encryption, no name twice (a reader would see one copy and verify it while another hides),
    and sizes a release can have (a small zip that inflates to gigabytes is refused unread)."""
    infos = zf.infolist()
    seen: set[str] = set()
    for info in infos:
        name = info.filename.rstrip("/")
        if name in seen:
            raise CorruptRelease(f"{path}: entry {name!r} appears twice; a zip reader shows one copy and hides the "
                                 "other. Refused")
        seen.add(name)
        if info.flag_bits & 0x1:
            raise CorruptRelease(f"{path}: entry {name!r} is encrypted; a release is never encrypted. Refused")
        if info.file_size > (1 << 20) and info.file_size > MAX_ENTRY_RATIO * max(info.compress_size, 1):
            raise CorruptRelease(f"{path}: entry {name!r} inflates {info.compress_size:,} bytes to {info.file_size:,} "
                                 "(a decompression bomb?); refused, nothing extracted")
    total = sum(info.file_size for info in infos)
    if total > MAX_RELEASE_BYTES:
        raise CorruptRelease(f"{path}: its entries would extract to {total:,} bytes, more than any release; refused")
    tops = set()
    for info in infos:
        name = info.filename
        if safe_relative(name) != name.rstrip("/") or "\\" in name:
            raise FlyposeError(f"{path}: entry {name!r} is absolute, climbs out with '..' or holds a NUL byte; refused")
        if stat.S_ISLNK(info.external_attr >> 16):
            raise FlyposeError(f"{path}: entry {name!r} is a symlink; refused")
        if not (root / name).resolve().is_relative_to(root):
            raise FlyposeError(f"{path}: entry {name!r} would land outside the extraction folder; refused")
        tops.add(name.split("/", 1)[0])
    if len(tops) != 1:
        raise FlyposeError(f"{path}: a release zip holds one top folder, found {sorted(tops)}")
    for info in infos:  # the declared sizes were checked; zipfile stops each entry at its size
        zf.extract(info, root)
    return root / tops.pop()


@dataclass
class Verification:
    problems: list[str]
    files: int
    report: Report | None
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def _read_sums(folder: Path, problems: list[str]) -> dict[str, str]:
    """SHA256SUMS as {relative path: digest}; a missing file or an unsafe path goes to `problems`."""
    sums = folder / "SHA256SUMS"
    listed: dict[str, str] = {}
    if not sums.is_file():
        problems.append("SHA256SUMS is missing")
        return listed
    try:
        text = read_text(sums, lenient=False)
    except FlyposeError as exc:  # bytes that are not UTF-8: a damaged release (exit 1), not unusable input
        problems.append(f"SHA256SUMS is damaged: {str(exc).split(': ', 1)[1]}")
        return listed
    for n, line in enumerate(text.splitlines(), start=1):
        digest, _, name = line.partition("  ")
        if safe_relative(name) != name:
            problems.append(f"SHA256SUMS line {n}: unsafe path {name!r}")
            continue
        listed[name] = digest
    return listed


def verify_release(path: str | Path) -> Verification:
    problems: list[str] = []
    notes: list[str] = []
    report = None
    with opened_release(path) as folder:
        listed = _read_sums(folder, problems)
        present = {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()} - {"SHA256SUMS"}
        for name in sorted(present - set(listed)):
            problems.append(f"{name}: not in SHA256SUMS")
        for name, digest in sorted(listed.items()):
            if name not in present:
                problems.append(f"{name}: listed in SHA256SUMS but missing")
            elif sha256_file(folder / name) != digest:
                problems.append(f"{name}: checksum differs from SHA256SUMS")
        problems += _croissant_checksums(folder)
        ann = folder / "annotations.json"
        if ann.is_file():
            try:  # the checked loader: a record of the wrong type is one problem naming its JSON path
                coco = PersonSet.from_coco(ann, strict=False).to_coco()
            except FlyposeError as exc:
                problems.append(f"annotations.json: {str(exc).removeprefix(str(ann) + ': ')}")
                coco = None
            if coco is not None:
                for msg in schema_errors("coco-person", coco)[:10]:
                    problems.append(f"annotations.json schema: {msg}")
                report = validate(coco, Report("annotations.json"), images=ImageFolder(folder / "images"))
                if report.errors:
                    problems.append(f"annotations.json: validate found {report.errors} error(s)")
                if _croissant_available():
                    problems += _check_croissant(folder, coco)
                else:
                    notes.append(f"croissant.json not loaded: install mlcroissant ({extra_hint('release')})")
        else:
            problems.append("annotations.json is missing")
    return Verification(problems=problems, files=len(present), report=report, notes=notes)


def _croissant_checksums(folder: Path) -> list[str]:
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


def _croissant_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("mlcroissant") is not None


def _check_croissant(folder: Path, coco: dict) -> list[str]:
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


def _release_attributes(image: dict) -> dict:
    return {k: v for k, v in image.get("attributes", {}).items() if k != "original_id"}


def diff_releases(old: str | Path, new: str | Path) -> dict[str, Any]:
    """Images added/removed/changed (by name and checksum); annotations matched per image by IoU >= 0.5."""
    def load(folder: Path) -> tuple[dict, dict[str, str]]:
        problems: list[str] = []
        sums = _read_sums(folder, problems)
        if problems:
            raise FlyposeError(f"{folder}: {problems[0]}; run 'flypose-data release verify' on it")
        return PersonSet.from_coco(folder / "annotations.json").to_coco(), sums  # checked: one line per bad record

    with opened_release(old) as a_dir, opened_release(new) as b_dir:
        (a, a_sums), (b, b_sums) = load(a_dir), load(b_dir)
    a_imgs = {im["file_name"]: im for im in a["images"]}
    b_imgs = {im["file_name"]: im for im in b["images"]}
    out: dict[str, Any] = {
        "images_added": sorted(set(b_imgs) - set(a_imgs)),
        "images_removed": sorted(set(a_imgs) - set(b_imgs)),
        "images_changed": sorted(n for n in set(a_imgs) & set(b_imgs)
                                 if a_sums.get(f"images/{n}") != b_sums.get(f"images/{n}")
                                 or _release_attributes(a_imgs[n]) != _release_attributes(b_imgs[n])
                                 or (a_imgs[n].get("width"), a_imgs[n].get("height"))
                                 != (b_imgs[n].get("width"), b_imgs[n].get("height"))),
        "annotations_added": [], "annotations_removed": [], "annotations_changed": [],
    }

    def by_name(coco: dict) -> dict[str, list[dict]]:
        names = {im["id"]: im["file_name"] for im in coco["images"]}
        groups: dict[str, list[dict]] = {}
        for ann in coco["annotations"]:
            groups.setdefault(names[ann["image_id"]], []).append(ann)
        return groups

    a_anns, b_anns = by_name(a), by_name(b)
    for name in sorted(set(a_anns) | set(b_anns)):
        olds, news = list(a_anns.get(name, [])), list(b_anns.get(name, []))
        pairs = greedy_iou_pairs([o["bbox"] for o in olds], [n["bbox"] for n in news], 0.5)
        used_o, used_n = {i for i, _ in pairs}, {j for _, j in pairs}
        for i, j in pairs:
            o, n = olds[i], news[j]
            if (o["bbox"], o.get("keypoints"), o["iscrowd"]) != (n["bbox"], n.get("keypoints"), n["iscrowd"]):
                what = annotation_changes(o, n) or [{"kind": "values_changed",
                                                     "detail": "values differ by less than 0.01 px"}]
                out["annotations_changed"].append({"image": name, "old_id": o["id"], "new_id": n["id"],
                                                   "changes": what})
        out["annotations_removed"] += [{"image": name, "old_id": olds[i]["id"], "bbox": olds[i]["bbox"]}
                                       for i in range(len(olds)) if i not in used_o]
        out["annotations_added"] += [{"image": name, "new_id": news[j]["id"], "bbox": news[j]["bbox"]}
                                     for j in range(len(news)) if j not in used_n]
    return out


def format_diff(d: dict[str, Any], limit: int = 20) -> str:
    """`diff_releases`'s answer as a person reads it: the counts, then each change on one line."""
    lines = [f"images: {len(d['images_added'])} added, {len(d['images_removed'])} removed, "
             f"{len(d['images_changed'])} changed (pixels or attributes)",
             f"annotations: {len(d['annotations_added'])} added, {len(d['annotations_removed'])} removed, "
             f"{len(d['annotations_changed'])} changed (matched per image by IoU >= 0.5)"]
    rows = ([f"  image added: {n}" for n in d["images_added"]] + [f"  image removed: {n}" for n in d["images_removed"]]
            + [f"  image changed: {n}" for n in d["images_changed"]]
            + [f"  {c['image']}: annotation {c['old_id']}"
               + (f" (now {c['new_id']})" if c["new_id"] != c["old_id"] else "") + ": "
               + "; ".join(x["detail"] for x in c["changes"]) for c in d["annotations_changed"]]
            + [f"  {a['image']}: annotation {a['old_id']} removed (box {a['bbox']})" for a in d["annotations_removed"]]
            + [f"  {a['image']}: annotation {a['new_id']} added (box {a['bbox']})" for a in d["annotations_added"]])
    lines += rows[:limit]
    if len(rows) > limit:
        lines.append(f"  ... {len(rows) - limit} more (--json writes every one)")
    return "\n".join(lines)
