"""release verify: a release folder or zip checked (zip entries checked before extraction, checksums, Croissant)."""

from __future__ import annotations

import stat
import tempfile
import zipfile
import zlib
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from ..core.built_set import ImageFolder
from ..core.person_set import PersonSet
from ..utils.errors import CorruptRelease, FlyposeError, extra_hint
from ..utils.images import safe_relative
from ..utils.io import (
    read_text,
    sha256_file,
)
from ..utils.schema import schema_errors
from ..quality.validate import Report, validate
from .croissant import check_croissant, croissant_available, croissant_checksums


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
    checks: list[str] = field(default_factory=list)       # the checks that ran
    not_run: list[str] = field(default_factory=list)      # those that could not, each with why

    @property
    def ok(self) -> bool:
        """No problem found and every check ran: a check that did not run is not passed."""
        return not self.problems and not self.not_run


def read_sums(folder: Path, problems: list[str]) -> dict[str, str]:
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


def check_sums(folder: Path, problems: list[str]) -> int:
    """Every file against SHA256SUMS (missing, changed, unlisted go to `problems`); how many files."""
    listed = read_sums(folder, problems)
    present = {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()} - {"SHA256SUMS"}
    for name in sorted(present - set(listed)):
        problems.append(f"{name}: not in SHA256SUMS")
    for name, digest in sorted(listed.items()):
        if name not in present:
            problems.append(f"{name}: listed in SHA256SUMS but missing")
        elif sha256_file(folder / name) != digest:
            problems.append(f"{name}: checksum differs from SHA256SUMS")
    return len(present)


def verify_release(path: str | Path) -> Verification:
    """A release folder, its zip, or its Hub dataset folder (release/hub.py) checked."""
    from .hub import is_hub_folder, verify_hub_folder

    problems: list[str] = []
    notes: list[str] = []
    checks: list[str] = []
    not_run: list[str] = []
    report = None
    if is_hub_folder(Path(path)):
        files = verify_hub_folder(Path(path), problems, notes, checks)
        return Verification(problems=problems, files=files, report=None, notes=notes, checks=checks)
    with opened_release(path) as folder:
        files = check_sums(folder, problems)
        checks.append(f"SHA256SUMS ({files} files)")
        problems += croissant_checksums(folder)
        checks.append("croissant.json's checksums")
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
                checks.append("annotations.json's schema")
                report = validate(coco, Report("annotations.json"), images=ImageFolder(folder / "images"))
                checks.append("validate (boxes, keypoints, images)")
                if report.errors:
                    problems.append(f"annotations.json: validate found {report.errors} error(s)")
                if croissant_available():
                    problems += check_croissant(folder, coco)
                    checks.append("croissant.json loaded by mlcroissant")
                else:
                    not_run.append(f"croissant.json loaded by mlcroissant: not installed ({extra_hint('release')})")
        else:
            problems.append("annotations.json is missing")
    return Verification(problems=problems, files=files, report=report, notes=notes, checks=checks, not_run=not_run)
