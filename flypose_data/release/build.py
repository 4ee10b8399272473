"""release build: validate, normalise, write the datasheet, Croissant and checksums, and a reproducible zip.

Nothing outside the named roots is read or written: image names are checked, symlinks that leave
the image root are refused.
"""

from __future__ import annotations

import io
import re
import shutil
import stat
import tempfile
import zipfile
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


from ..core.built_set import ImageLocator, require_images
from ..core.person_set import PersonSet
from ..utils.errors import FlyposeError
from ..utils.images import safe_relative
from ..utils.io import (
    atomic_write_bytes,
    dumps_json,
    fault_point,
    read_json,
    read_text,
    sha256_file,
)
from ..quality.validate import Report, format_report, validate
from .croissant import croissant, record_tables
from .datasheet import datasheet, release_stats
from .meta import ReleaseMeta, licence_known, load_release, normalise, release_warnings


ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # fixed: the same inputs give the same zip bytes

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
    hub_folder: Path | None = None          # with --hub: the Hugging Face Hub dataset folder


def build_release(release_yaml: str | Path, annotations: str | Path, images_dir: str | Path | None,
                  dist: str | Path, hub: bool = False) -> BuiltRelease:
    """A release folder and zip from hand annotations and their images (`images_dir`, or, for a
    built set's file, the images its build manifest names); with `hub`, also the Hugging Face Hub
    dataset folder (hub.py) beside them."""
    meta = load_release(release_yaml)
    warnings = release_warnings(meta)  # a final release with an open point stops here
    dist = Path(dist)
    folder = dist / meta.folder
    zip_path = dist / f"{meta.folder}.zip"
    _finish_interrupted_release(dist, meta.folder)
    hub_folder = dist / f"{meta.folder}-hub"
    if folder.exists() or zip_path.exists() or (hub and hub_folder.exists()):
        raise FlyposeError(f"{folder} already exists: version {meta.version} was built before; bump 'version' "
                           f"in {meta.path} (releases are never overwritten)")
    if hub:  # said before any work, not after the release is written
        from .hub import require_datasets

        require_datasets()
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
    warnings += _unrecorded(stats)
    expected = meta.data.get("expected", {})
    for key in ("images", "persons"):
        if key in expected and stats[key] != expected[key]:
            raise FlyposeError(f"{meta.path}: expected {expected[key]} {key}, the annotations have {stats[key]}; "
                               "fix the annotations or update 'expected'")
    if "altitude_m" in expected:
        lo, hi = expected["altitude_m"]
        if stats["not_recorded"]["altitude_m"]:
            raise FlyposeError(f"{meta.path}: expected altitudes {lo:g}-{hi:g} m, but {stats['not_recorded']['altitude_m']} "
                               f"image(s) have no altitude_m; add them, or drop 'expected.altitude_m'")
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
        sheet = datasheet(meta, stats, template)
        for name, text in (("LICENSE", _licence_text(meta)), ("DATASHEET.md", sheet)):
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
    built = BuiltRelease(folder=folder, zip_path=zip_path, stats=stats, report=report, warnings=warnings,
                         released=released, fixed=fixed)
    if hub:
        from .hub import write_hub_folder

        # from the published folder's own files: the Hub rows are the release's bytes
        built.hub_folder = write_hub_folder(hub_folder, meta, normal,
                                            {rel: folder / "images" / rel for rel in sources}, stats, sheet)
    return built


def _unrecorded(stats: dict[str, Any]) -> list[str]:
    """One line per per-image attribute that some images lack (absent in the release and its
    datasheet, never filled in)."""
    return [f"{n} of {stats['images']} image(s) have no {key}: absent in the release, 'not recorded' in the datasheet"
            for key, n in stats["not_recorded"].items() if n]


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
