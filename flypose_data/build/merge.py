"""Build merged training and test sets from a recipe: convert (cached), filter, merge, check, write."""

from __future__ import annotations

import hashlib
import os
import secrets
import shutil
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from .. import __version__
from ..convert.split import convert, write_result
from ..sources.layout import resolve_layout
from ..sources.ledger import missing_images_line
from ..core.built_set import BUILD_JOURNAL, BuiltSet, merged_image_path
from ..core.person_set import PersonSet, coco_document
from ..utils.errors import FlyposeError, shown
from ..utils.io import (
    atomic_write_bytes,
    dumps_json,
    fault_point,
    gc_paused,
    read_json,
    remove_stray_temp_files,
    sha256_bytes,
    sha256_file,
    thread_map,
    write_json,
)
from .recipe import Recipe, SourceSpec, SplitSpec, load_recipe
from ..sources.objects import SourceLayout
from ..quality.stats import compute_stats


@dataclass
class BuildResult:
    out_dir: Path
    recipe: Recipe
    set_files: dict[str, Path]
    counts: dict[str, dict[str, int]]           # output name -> images, annotations
    manifest_path: Path
    stats_path: Path
    stats: dict[str, list[dict]]                 # output name -> stats rows by source
    summaries: dict[str, dict] = field(default_factory=dict)  # 'source:split' -> accounting summary
    ledgers: dict[str, dict] = field(default_factory=dict)    # 'source:split' and output name -> filter ledger
    reused: list[str] = field(default_factory=list)
    converted: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)            # what the build repaired on its way (cache index)
    #                                                           and each source's images not found

    def load_set(self, name: str) -> dict:
        """The merged COCO dict of one output set, read back from its file."""
        return read_json(self.set_files[name])

    def open_set(self, name: str) -> BuiltSet:
        """One output set, with the real path of each of its images (`.load()` gives its PersonSet)."""
        return BuiltSet(self.out_dir, name)

    def report(self, ref: str) -> dict:
        """The full conversion report of 'source:split' (every drop with file and line)."""
        source, split = ref.split(":", 1)
        return read_json(self.out_dir / "converted" / source / f"{split}.report.json")


def _summary(report: dict) -> dict:
    keys = ("read", "kept", "ignored", "dropped", "dropped_by_reason", "images_not_found", "images_root")
    return {**{k: report[k] for k in keys}, "image_problems": len(report["image_problems"])}


# ---------------------------------------------------------------- conversion, with a cache


def _fingerprint(spec: SourceSpec, split: SplitSpec, layout: SourceLayout) -> str:
    """Changes when anything the conversion reads changes: card, options, annotation and image files."""
    h = hashlib.sha256()
    h.update(orjson.dumps([__version__, spec.card.sha256, str(split.path), str(layout.images_root),
                           split.annotations, spec.point_box_size]))
    for f in layout.annotation_files:
        st = f.stat()
        h.update(f"{f}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    if layout.images_root.is_dir():
        for dirpath, dirnames, filenames in os.walk(layout.images_root):
            dirnames.sort()
            for name in sorted(filenames):
                st = os.stat(os.path.join(dirpath, name))
                h.update(f"{dirpath}/{name}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def _read_index(index_path: Path, notes: list[str]) -> dict:
    """The conversion cache index; an unreadable one, or an entry of the wrong shape, is rebuilt
    (those sources convert again), and `notes` says so."""
    if not index_path.exists():
        return {}
    try:
        index = read_json(index_path)
    except FlyposeError as exc:
        notes.append(f"{index_path}: unreadable ({exc}); every source converts again")
        return {}
    if not isinstance(index, dict):
        notes.append(f"{index_path}: not an object of entries (found {type(index).__name__}); every source "
                     "converts again")
        return {}
    for key in list(index):
        entry = index[key]
        well_formed = isinstance(entry, dict) and (entry.get("pending") is True or (
            isinstance(entry.get("sha256"), str) and isinstance(entry.get("fingerprint"), str)
            and isinstance(entry.get("summary", {}), dict)))
        if not well_formed:
            notes.append(f"{index_path}: entry {key!r} is not a cache entry ({shown(entry)}); {key} converts again")
            del index[key]
    return index


def _converted(spec: SourceSpec, split: SplitSpec, out_dir: Path, index: dict, index_path: Path,
               strict: bool) -> tuple[PersonSet, dict, bool, Path]:
    """The converted set, its accounting summary, whether it was reused (its inputs had not
    changed) and its resolved images root.

    The index is a journal: an entry is marked pending (and written) before its files are, and
    completed after them, so a build killed in between converts that source again next time
    instead of taking the half-updated files for a user's edit."""
    key = f"{spec.name}:{split.split}"
    path = out_dir / "converted" / spec.name / f"{split.split}.json"
    report_path = path.with_name(f"{split.split}.report.json")
    layout = resolve_layout(spec.card, split.path, split.split, split.images_root, split.annotations)
    images_root = layout.images_root.resolve()
    fp = _fingerprint(spec, split, layout)
    entry = index.get(key)
    if isinstance(entry, dict) and entry.get("pending"):
        entry = None
    if path.exists() and entry is not None:
        if sha256_file(path) != entry["sha256"]:
            raise FlyposeError(
                f"{path} was changed since the last build (its sha256 differs from the build index); "
                "delete it to convert again, or restore it")
        # a summary without images_not_found was written before it was counted: convert again
        if entry["fingerprint"] == fp and report_path.exists() and "images_not_found" in entry.get("summary", {}):
            return PersonSet.from_coco(path), entry["summary"], True, images_root
    result = convert(spec.card, split.path, split=split.split, images_root=split.images_root,
                     annotations=split.annotations, strict=strict,
                     point_box_size=spec.point_box_size)
    index[key] = {"pending": True}
    write_json(index_path, index, indent=True)
    write_result(result, path, report_path)
    summary = _summary(result.report())
    index[key] = {"fingerprint": fp, "sha256": sha256_file(path), "summary": summary}
    write_json(index_path, index, indent=True)
    return PersonSet.from_coco(result.coco), summary, False, images_root


# ---------------------------------------------------------------- filters


def _keep_fraction(name: str, fraction: float) -> bool:
    """Deterministic: the same image is kept for the same fraction on every run and machine."""
    digest = hashlib.sha256(name.encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2 ** 64 < fraction


@dataclass
class FilterLedger:
    """The accounting of a build's filters, in the shape of a conversion report: every object the
    conversion handed over (`read`: its persons and don't-care regions) ends kept, ignored
    (don't-care: from the source, or made so by a filter) or dropped (with its image), keyed by
    the filter. `read == kept + ignored + dropped` always; images are counted the same way."""

    read: int = 0
    kept: int = 0
    ignored: int = 0
    dropped: int = 0
    ignored_by_reason: Counter = field(default_factory=Counter)
    dropped_by_reason: Counter = field(default_factory=Counter)
    images_read: int = 0
    images_kept: int = 0
    images_dropped_by_reason: Counter = field(default_factory=Counter)

    def add(self, other: "FilterLedger") -> None:
        for name in ("read", "kept", "ignored", "dropped", "images_read", "images_kept"):
            setattr(self, name, getattr(self, name) + getattr(other, name))
        for name in ("ignored_by_reason", "dropped_by_reason", "images_dropped_by_reason"):
            getattr(self, name).update(getattr(other, name))

    def to_dict(self) -> dict[str, Any]:
        return {"read": self.read, "kept": self.kept, "ignored": self.ignored, "dropped": self.dropped,
                "ignored_by_reason": dict(sorted(self.ignored_by_reason.items())),
                "dropped_by_reason": dict(sorted(self.dropped_by_reason.items())),
                "images_read": self.images_read, "images_kept": self.images_kept,
                "images_dropped_by_reason": dict(sorted(self.images_dropped_by_reason.items()))}


def apply_filters(coco: PersonSet | dict, filters: dict[str, Any],
                  ledger: FilterLedger | None = None) -> tuple[PersonSet | dict, dict[str, int]]:
    """Source filters: modality, min_box_side (persons below become don't-care), background images.

    Takes and returns a PersonSet (or a COCO dict, returned as one); the input is not changed.
    `ledger`, when given, gets the accounting of every object and image (FilterLedger).
    """
    persons = PersonSet.from_coco(coco)
    led = ledger if ledger is not None else FilterLedger()
    led.read += len(persons.annotation_records)
    led.images_read += len(persons)
    led.ignored_by_reason["dont_care_in_source"] += int((~persons.persons).sum())
    counts = {"images_removed_modality": 0, "persons_made_dont_care": 0, "background_images_removed": 0}
    keep = np.ones(len(persons), bool)

    def drop_images(mask: np.ndarray, reason: str) -> None:
        """Images of `mask` (not yet dropped) and their objects leave, counted under `reason`."""
        gone = mask & keep
        led.images_dropped_by_reason[reason] += int(gone.sum())
        objects = gone[np.maximum(persons.image_index, 0)] & (persons.image_index >= 0)
        led.dropped_by_reason[reason] += int(objects.sum())
        # a dropped don't-care region is no longer counted as ignored
        led.ignored_by_reason["dont_care_in_source"] -= int((objects & ~persons.persons & ~demoted).sum())
        led.ignored_by_reason["min_box_side"] -= int((objects & demoted).sum())

    demoted = np.zeros(len(persons.annotation_records), bool)
    modalities = filters.get("modality")
    if modalities:
        wrong = ~np.isin(np.asarray(persons.image_attribute("modality"), object), list(modalities))
        counts["images_removed_modality"] = int(wrong.sum())
        drop_images(wrong, "modality")
        keep &= ~wrong
    min_side = filters.get("min_box_side")
    if min_side:
        small = persons.persons & ((persons.boxes[:, 2] < min_side) | (persons.boxes[:, 3] < min_side))
        small &= keep[persons.image_index]
        counts["persons_made_dont_care"] = int(small.sum())
        led.ignored_by_reason["min_box_side"] += int(small.sum())
        demoted = small
        persons = persons.with_dont_care(small, f"min_box_side<{min_side:g}")
    background = filters.get("background", "keep")
    if background != "keep":
        fraction = 0.0 if background == "drop" else float(background)
        has_person = np.bincount(persons.image_index[persons.persons], minlength=len(persons)) > 0
        lucky = np.fromiter((_keep_fraction(n, fraction) for n in persons.file_names), bool, len(persons))
        counts["background_images_removed"] = int((keep & ~has_person & ~lucky).sum())
        drop_images(~has_person & ~lucky, "background")
        keep &= has_person | lucky
    n_before = len(persons.annotation_records)
    if not keep.all():
        persons = persons.subset(keep)
    # the totals are counted on the output, the reasons above on the way: the property test
    # checks that both agree and that read == kept + ignored + dropped
    led.kept += int(persons.persons.sum())
    led.ignored += int((~persons.persons).sum())
    led.dropped += n_before - len(persons.annotation_records)
    led.images_kept += len(persons)
    led.ignored_by_reason = +led.ignored_by_reason  # drop zero entries
    led.dropped_by_reason = +led.dropped_by_reason
    led.images_dropped_by_reason = +led.images_dropped_by_reason
    return (persons if isinstance(coco, PersonSet) else persons.to_coco()), counts


# ---------------------------------------------------------------- merge


def _hash_images(paths: list[Path], progress: bool = False) -> list[str]:
    return thread_map(sha256_file, paths, progress, "hash images")  # hashlib releases the GIL


def merge(parts: list[tuple[str, str, PersonSet, Path]], role: str, repeats: dict[str, int],
          set_name: str) -> tuple[dict, list[list], dict[str, Path]]:
    """Merge converted parts (source, split, persons, images_root) with new stable ids.

    Returns the COCO dict, the id map [new_id, 'source:split', converted_id, original_id] and the
    prefix -> images root table. An image file reached by two parts of one set is an error.
    Images keep their order within a part, and annotations follow their image.
    """
    images, anns, id_map, roots = [], [], [], {}
    seen: dict[str, str] = {}
    for source, split, persons, root in parts:
        ref, prefix = f"{source}:{split}", f"{source}/{split}"
        roots[prefix] = root
        root_s = str(root)
        copies = repeats.get(source, 1) if role == "train" else 1
        # image id -> list of new ids (one per copy)
        new_ids: dict[int, list[int]] = {}
        for im in persons.image_records:
            real = os.path.join(root_s, im["file_name"])
            other = seen.setdefault(real, ref)
            if other != ref:
                raise FlyposeError(
                    f"output {set_name!r}: image {real} comes from both {other} and {ref}; "
                    "remove one of them from the set")
            ids = new_ids[im["id"]] = []
            for rep in range(copies):
                new_id = len(images) + 1
                ids.append(new_id)
                attrs = {**im["attributes"], "source_image_id": im["id"]}
                if copies > 1:
                    attrs["repeat_index"] = rep
                images.append({**im, "id": new_id, "file_name": f"{prefix}/{im['file_name']}",
                               "attributes": attrs})
                id_map.append([new_id, ref, im["id"], im["attributes"].get("original_id")])
        if copies == 1:
            start = len(anns) + 1
            anns.extend({**a, "id": start + k, "image_id": new_ids[a["image_id"]][0]}
                        for k, a in enumerate(persons.annotation_records))
        else:
            by_image: dict[int, list[dict]] = {}
            for a in persons.annotation_records:
                by_image.setdefault(a["image_id"], []).append(a)
            for im in persons.image_records:
                for new_id in new_ids[im["id"]]:
                    for a in by_image.get(im["id"], ()):
                        anns.append({**a, "id": len(anns) + 1, "image_id": new_id})
    coco = coco_document(images, anns, info={
        "description": f"flypose-data merged set {set_name!r}",
        "flypose": {"tool_version": __version__, "set": set_name, "role": role}})
    return coco, id_map, roots


def _check_leakage(set_images: dict[str, list[dict]], roles: dict[str, str], roots: dict[str, dict[str, Path]],
                   hashes: dict[str, str] | None) -> None:
    """A hard error when one image (same file, or same bytes with --hash-images) is in train and test."""
    def keys(name: str) -> dict[str, str]:
        out = {}
        for im in set_images[name]:
            real = merged_image_path(roots[name], im["file_name"])
            out[hashes[real] if hashes else real] = im["file_name"]
        return out

    train = [n for n, r in roles.items() if r == "train"]
    held_out = [n for n, r in roles.items() if r != "train"]
    for t in train:
        tk = keys(t)
        for h in held_out:
            for key, name in keys(h).items():
                if key in tk:
                    how = "the same bytes as" if hashes else "the same file as"
                    raise FlyposeError(
                        f"image {name!r} of held-out set {h!r} is {how} {tk[key]!r} of training set "
                        f"{t!r}; remove it from one of them (train/test leakage)")


# ---------------------------------------------------------------- the build


def build(recipe_path: str | Path, out_dir: str | Path, *, link: bool = False, copy: bool = False,
          hash_images: bool = False, strict: bool = False, progress: bool = False) -> BuildResult:
    """Run a recipe. Everything is checked before any output set is written.

    `progress` shows a bar per stage on stderr (the CLI turns it on for a terminal).
    """
    if link and copy:
        raise FlyposeError("choose one of --link and --copy")
    return _build(Path(recipe_path), Path(out_dir), link, copy, hash_images, strict, progress)


def _bar(items, progress: bool, desc: str):
    from tqdm import tqdm

    return tqdm(items, desc=desc, disable=not progress, leave=False, unit="")


def _build(recipe_path: Path, out_dir: Path, link: bool, copy: bool, hash_images: bool,
           strict: bool, progress: bool) -> BuildResult:
    recipe = load_recipe(recipe_path)
    finish_interrupted_build(out_dir)
    index_path = out_dir / "converted" / "index.json"
    notes: list[str] = []
    index = _read_index(index_path, notes)

    uses = Counter(ref for o in recipe.outputs.values() for ref in o.include)
    converted: dict[tuple[str, str], PersonSet] = {}
    roots: dict[tuple[str, str], Path] = {}
    summaries: dict[str, dict] = {}
    filter_counts: dict[str, dict] = {}
    ledgers: dict[tuple[str, str], FilterLedger] = {}
    reused, fresh = [], []
    bar = _bar(sorted(uses), progress, "convert")
    with gc_paused():  # bulk load: millions of small dicts, no cycles
        for source, split in bar:
            bar.set_postfix_str(f"{source}:{split}")
            spec = recipe.sources[source]
            persons, summary, was_reused, roots[(source, split)] = _converted(spec, spec.splits[split], out_dir,
                                                                              index, index_path, strict)
            (reused if was_reused else fresh).append(f"{source}:{split}")
            ledgers[(source, split)] = FilterLedger()
            converted[(source, split)], counts = apply_filters(persons, spec.filters, ledgers[(source, split)])
            summaries[f"{source}:{split}"] = summary
            missing = missing_images_line(summary["images_not_found"], summary["images_root"])
            if missing:
                notes.append(f"{source}:{split}: {missing}")
            filter_counts[f"{source}:{split}"] = counts

    # Merge one set at a time, keep its bytes and images, and free what no later set needs.
    payloads, set_images, id_maps, set_roots, stats, counts_out = {}, {}, {}, {}, {}, {}
    repeats = {n: s.repeat for n, s in recipe.sources.items()}
    for name, out in recipe.outputs.items():
        parts = [(src, split, converted[(src, split)], roots[(src, split)]) for src, split in out.include]
        with gc_paused():  # the merge makes a new dict per image and annotation
            coco, id_maps[name], set_roots[name] = merge(parts, out.role, repeats, name)
            stats[name] = compute_stats(PersonSet.from_coco(coco), by="source", include_total=True)
        payloads[name] = dumps_json(coco)
        set_images[name] = coco["images"]
        counts_out[name] = {"images": len(coco["images"]), "annotations": len(coco["annotations"])}
        del coco, parts
        for ref in out.include:
            uses[ref] -= 1
            if uses[ref] == 0:
                del converted[ref]

    hashes = None
    duplicates: dict[str, list[list[str]]] = {}
    if hash_images:
        paths = sorted({merged_image_path(set_roots[n], im["file_name"]) for n in set_images for im in set_images[n]})
        hashes = dict(zip(paths, _hash_images([Path(p) for p in paths], progress)))
        for n, images in set_images.items():
            by_hash: dict[str, list[str]] = {}
            for im in images:
                if im["attributes"].get("repeat_index", 0):
                    continue
                by_hash.setdefault(hashes[merged_image_path(set_roots[n], im["file_name"])], []).append(im["file_name"])
            dups = [names for names in by_hash.values() if len(names) > 1]
            if dups:
                duplicates[n] = sorted(dups)
    _check_leakage(set_images, {n: o.role for n, o in recipe.outputs.items()}, set_roots, hashes)

    # All checks passed: write the sets, the manifest and the stats into the staging folder, then
    # move them into place (_commit): a kill at any point leaves the old build or a finishable move.
    staging = out_dir / STAGING
    for name, data in payloads.items():
        atomic_write_bytes(staging / f"{name}.json", data)
    set_files = {name: out_dir / f"{name}.json" for name in payloads}
    if link or copy:
        materialise_images(out_dir / "images", set_images, set_roots, link=link)
    output_ledgers = {}
    for name in payloads:
        total = FilterLedger()
        for ref in recipe.outputs[name].include:
            total.add(ledgers[ref])
        written = counts_out[name]["annotations"]
        # a training set's repeats copy kept objects; copies are no new reads
        output_ledgers[name] = {**total.to_dict(), "written": written,
                                "repeat_copies": written - total.kept - total.ignored,
                                "repeated_images": len({im["file_name"] for im in set_images[name]
                                                        if im["attributes"].get("repeat_index", 0)})}
    manifest = {
        "recipe": recipe.name,
        "recipe_file": str(recipe.path),
        "recipe_sha256": sha256_file(recipe.path),
        "tool_version": __version__,
        "images_dir": "images" if (link or copy) else None,
        "sources": {
            src: {"card": spec.card.name, "card_sha256": spec.card.sha256, "repeat": spec.repeat,
                  "filters": spec.filters,
                  "splits": {split: {"root": s.root,
                                     "converted": f"converted/{src}/{split}.json",
                                     "converted_sha256": index.get(f"{src}:{split}", {}).get("sha256"),
                                     "accounting": summaries.get(f"{src}:{split}"),
                                     "filtered": filter_counts.get(f"{src}:{split}"),
                                     "ledger": ledgers[(src, split)].to_dict() if (src, split) in ledgers else None}
                             for split, s in spec.splits.items()}}
            for src, spec in recipe.sources.items()},
        "outputs": {
            name: {"file": f"{name}.json", "role": recipe.outputs[name].role,
                   "include": [f"{s}:{p}" for s, p in recipe.outputs[name].include],
                   **counts_out[name],
                   "sha256": sha256_bytes(payloads[name]),
                   "image_roots": {k: str(v) for k, v in sorted(set_roots[name].items())},
                   "duplicates": duplicates.get(name, []),
                   "ledger": output_ledgers[name],
                   "id_map": {"columns": ["image_id", "source:split", "converted_image_id", "original_id"],
                              "rows": id_maps[name]}}
            for name in payloads},
    }
    write_json(staging / "stats.json", {n: {"by_source": rows[:-1], "total": rows[-1]}
                                        for n, rows in stats.items()}, indent=True)
    write_json(staging / "manifest.json", manifest, indent=True)
    _commit(out_dir, [f"{name}.json" for name in payloads] + ["stats.json", "manifest.json"])
    manifest_path, stats_path = out_dir / "manifest.json", out_dir / "stats.json"
    return BuildResult(out_dir=out_dir, recipe=recipe, set_files=set_files, counts=counts_out,
                       manifest_path=manifest_path, stats_path=stats_path,
                       stats={n: rows[:-1] for n, rows in stats.items()}, summaries=summaries,
                       ledgers={**{f"{s}:{p}": led.to_dict() for (s, p), led in sorted(ledgers.items())},
                                **output_ledgers},
                       reused=reused, converted=fresh, notes=notes)


def materialise_images(images_dir: Path, set_images: dict[str, list[dict]], roots: dict[str, dict[str, Path]],
                 link: bool) -> None:
    """A folder a training job can point at: images/<source>/<split>/<file> as symlinks or copies."""
    done: set[str] = set()
    for name, images in set_images.items():
        for im in images:
            fn = im["file_name"]
            if fn in done:
                continue
            done.add(fn)
            src = Path(merged_image_path(roots[name], fn))
            dst = images_dir / fn
            if not src.is_file():
                continue  # the converter already reported it; nothing to link
            dst.parent.mkdir(parents=True, exist_ok=True)
            tmp = dst.with_name(f".{dst.name}.{secrets.token_hex(6)}.tmp")  # io.TEMP_NAME: swept if killed
            if link:
                os.symlink(src, tmp)
            else:
                shutil.copy2(src, tmp)
            os.replace(tmp, dst)
            fault_point()


STAGING = ".staging"


def _commit(out_dir: Path, names: list[str]) -> None:
    """Move the staged files into `out_dir`, the manifest last, under a journal: once the journal
    is written the staging folder is complete, and finish_interrupted_build completes the move."""
    write_json(out_dir / BUILD_JOURNAL, {"files": names})
    _move_staged(out_dir, names)


def _move_staged(out_dir: Path, names: list[str]) -> None:
    staging = out_dir / STAGING
    for name in names:
        if (staging / name).exists():
            os.replace(staging / name, out_dir / name)
            fault_point()
    os.unlink(out_dir / BUILD_JOURNAL)
    fault_point()
    shutil.rmtree(staging, ignore_errors=True)


def finish_interrupted_build(out_dir: str | Path) -> None:
    """Make a folder that a killed build left behind one whole build again: finish a move the
    journal records (the new build), or drop a staging folder that never got a journal (the old
    build stays), and remove stray temp files of killed writes."""
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        return
    journal = out_dir / BUILD_JOURNAL
    if journal.exists():
        names = read_json(journal).get("files", [])
        _move_staged(out_dir, [n for n in names if isinstance(n, str) and "/" not in n and not n.startswith(".")])
    shutil.rmtree(out_dir / STAGING, ignore_errors=True)
    remove_stray_temp_files(out_dir)


def resolve_image(manifest: dict, set_name: str, file_name: str) -> Path:
    """Where the image `file_name` of a merged set lies on disk, from the build manifest."""
    roots = {k: Path(v) for k, v in manifest["outputs"][set_name]["image_roots"].items()}
    return Path(merged_image_path(roots, file_name))
