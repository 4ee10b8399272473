"""A set's identity, carried by every file that is about a set, and the one check of it.

Every built set numbers its images from 1, so an image id says nothing about which set a
findings, eval or results file was made from. `validate --json`, `eval --json`, `predict`'s
`.frames.json` and `annotate` tasks record `identity(set)`: the set's file name, its image count
and `images_sha256`, the sha256 of its sorted (image id, file name) pairs (annotations may change,
as corrections do; the images are what the file is about). Commands that read such a file beside
a set (`report`, `render`, `inspect`, `annotate tasks`) refuse one made from another set with one
line naming both, unless `--allow-other-set` (then a warning says it). A plain COCO results list
has no header: its image ids must be the set's, and where `predict` wrote a `.frames.json` beside
it, that file's identity (or its file names) must be the set's.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any, Iterable, Mapping

from ..utils.errors import FlyposeError, shown

KEY = "set"
FORCE_OPTION = "--allow-other-set"


def images_fingerprint(images: Iterable[Mapping[str, Any]]) -> str:
    """sha256 of the sorted "id<TAB>file_name" lines of image records (any values: a malformed
    record still has a fingerprint, so `validate` can record one)."""
    lines = sorted(f"{im.get('id')}\t{im.get('file_name')}\n" for im in images if isinstance(im, Mapping))
    h = hashlib.sha256()
    for line in lines:
        h.update(line.encode("utf-8", "surrogatepass"))
    return h.hexdigest()


def identity(images: list, source: str | Path) -> dict[str, Any]:
    """What a file about the set records of it."""
    return {"file": Path(str(source)).name, "images": len(images), "images_sha256": images_fingerprint(images)}


def _other_set(path: Any, what: str, theirs: Mapping[str, Any], persons, force: bool, warnings: list[str]) -> None:
    msg = (f"{path}: this {what} was made from {shown(theirs.get('file'))} ({theirs.get('images')} images, "
           f"images sha256 {str(theirs.get('images_sha256'))[:12]}), not from {persons.source} "
           f"({len(persons)} images, {images_fingerprint(persons.image_records)[:12]})")
    if not force:
        raise FlyposeError(f"{msg}: make it from {Path(str(persons.source)).name}, or pass {FORCE_OPTION}")
    warnings.append(f"{msg}; used anyway ({FORCE_OPTION})")


def check_document(data: Any, persons, path: Any, what: str, force: bool = False) -> list[str]:
    """A `validate --json` or `eval --json` output beside `persons`: its recorded set must be this
    one. One without a record (written before files carried one) is checked by its image ids where
    it has any (findings). Returns the warnings to print."""
    warnings: list[str] = []
    theirs = data.get(KEY) if isinstance(data, Mapping) else None
    if isinstance(theirs, Mapping):
        if theirs.get("images_sha256") != images_fingerprint(persons.image_records):
            _other_set(path, what, theirs, persons, force, warnings)
        return warnings
    ids = set(persons.image_ids.tolist())
    findings = data.get("findings") if isinstance(data, Mapping) else None
    stray = [f.get("image_id") for f in findings or [] if isinstance(f, Mapping)
             and type(f.get("image_id")) is int and f.get("image_id") not in ids]
    if stray:
        _other_set(path, what, {"file": "another set", "images": "?", "images_sha256": "?"}, persons, force, warnings)
    else:
        warnings.append(f"{path}: records no set (made before files carried one); checked by its image ids only")
    return warnings


def frames_file(results: str | Path) -> Path:
    """`predict`'s companion of a results file RESULTS.json: RESULTS.frames.json beside it."""
    return Path(results).with_name(Path(results).stem + ".frames.json")


def frames_of(results: str | Path) -> tuple[Any, bool | None]:
    """predict's companion of the results file `results` (RESULTS.frames.json, read), or None
    where there is none; and whether it is that file's own: True or False by its results_sha256
    (predict writes the results, then their frames file with their hash), None where it records
    no hash."""
    from ..utils.io import read_json, sha256_file

    path = frames_file(results)
    if not path.is_file():
        return None, None
    frames = read_json(path)
    theirs = frames.get("results_sha256") if isinstance(frames, Mapping) else None
    return frames, (theirs == sha256_file(results) if isinstance(theirs, str) else None)


def check_results(results: list, persons, path: Any, force: bool = False) -> list[str]:
    """A COCO results list beside `persons`: every image id the set's, and `predict`'s companion
    `.frames.json` (where there is one) about this set."""
    warnings: list[str] = []
    names = {int(im["id"]): im["file_name"] for im in persons.image_records}
    stray = [r.get("image_id") for r in results if isinstance(r, Mapping) and r.get("image_id") not in names]
    if stray:
        msg = (f"{path}: results for image {shown(stray[0])}, which is not an image of {persons.source} "
               f"({len(stray)} such result(s)): results of another set?")
        if not force:
            raise FlyposeError(f"{msg} Predict on {Path(str(persons.source)).name}, or pass {FORCE_OPTION}")
        warnings.append(f"{msg} Used anyway ({FORCE_OPTION})")
    if isinstance(path, (str, Path)):
        frames, own = frames_of(path)
        if frames is not None:
            frames_path = frames_file(path)
            theirs = frames.get(KEY) if isinstance(frames, Mapping) else None
            if own is False:
                # another run's frames file: an edited results file, or a run killed between the
                # two writes
                warnings.append(f"{frames_path}: belongs to another run of predict (its results_sha256 is not "
                                f"{Path(path).name}'s); not used, the results are checked by their image ids only")
                theirs, frames = None, {}
            if isinstance(theirs, Mapping):
                if theirs.get("images_sha256") != images_fingerprint(persons.image_records):
                    _other_set(path, "results file (its .frames.json)", theirs, persons, force, warnings)
            else:
                for f in (frames.get("frames", []) if isinstance(frames, Mapping) else []):
                    if isinstance(f, Mapping) and f.get("id") in names and f.get("file_name") != names[f["id"]]:
                        _other_set(path, f"results file ({frames_path.name} names image {f['id']} "
                                         f"{shown(f.get('file_name'))})",
                                   {"file": frames.get("source"), "images": len(frames.get("frames", [])),
                                    "images_sha256": "?"}, persons, force, warnings)
                        break
    return warnings
