"""release diff: what changed between two releases, image by image and person by person."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..core.geometry import greedy_iou_pairs
from ..core.records import annotation_changes
from ..core.person_set import PersonSet
from ..utils.errors import FlyposeError
from .verify import read_sums, opened_release


def _release_attributes(image: dict) -> dict:
    return {k: v for k, v in image.get("attributes", {}).items() if k != "original_id"}


def diff_releases(old: str | Path, new: str | Path) -> dict[str, Any]:
    """Images added/removed/changed (by name and checksum); annotations matched per image by IoU >= 0.5.
    Either side may be a release folder, its zip or its Hub dataset folder."""
    def load(folder: Path) -> tuple[dict, dict[str, str]]:
        from .hub import is_hub_folder, read_hub_folder

        if is_hub_folder(folder):  # the Hub form: rows read back into the release's COCO file
            return read_hub_folder(folder)
        problems: list[str] = []
        sums = read_sums(folder, problems)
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
                                                   **_input_ids(o, n), "changes": what})
        out["annotations_removed"] += [{"image": name, "old_id": olds[i]["id"], **_input_ids(olds[i], None),
                                        "bbox": olds[i]["bbox"]} for i in range(len(olds)) if i not in used_o]
        out["annotations_added"] += [{"image": name, "new_id": news[j]["id"], **_input_ids(None, news[j]),
                                      "bbox": news[j]["bbox"]} for j in range(len(news)) if j not in used_n]
    return out


def _input_ids(old: dict | None, new: dict | None) -> dict[str, Any]:
    """Each side's id in the annotations file its release was built from (the release numbers
    its annotations afresh and keeps that id as attributes.original_id): the id `annotate pull`'s
    change log and the corrected set use, so one box can be followed from pull to release."""
    out = {}
    for key, ann in (("old_input_id", old), ("new_input_id", new)):
        value = (ann or {}).get("attributes", {}).get("original_id")
        if value is not None:
            out[key] = value
    return out


def _named(release_id: Any, input_id: Any) -> str:
    return f"{release_id}" + (f" (input {input_id})" if input_id is not None else "")


def format_diff(d: dict[str, Any], limit: int = 20) -> str:
    """`diff_releases`'s answer as a person reads it: the counts, then each change on one line."""
    lines = [f"images: {len(d['images_added'])} added, {len(d['images_removed'])} removed, "
             f"{len(d['images_changed'])} changed (pixels or attributes)",
             f"annotations: {len(d['annotations_added'])} added, {len(d['annotations_removed'])} removed, "
             f"{len(d['annotations_changed'])} changed (matched per image by IoU >= 0.5)"]
    rows = ([f"  image added: {n}" for n in d["images_added"]] + [f"  image removed: {n}" for n in d["images_removed"]]
            + [f"  image changed: {n}" for n in d["images_changed"]]
            + [f"  {c['image']}: annotation {_named(c['old_id'], c.get('old_input_id'))}"
               + (f", now {_named(c['new_id'], c.get('new_input_id'))}"
                  if (c["new_id"], c.get("new_input_id")) != (c["old_id"], c.get("old_input_id")) else "") + ": "
               + "; ".join(x["detail"] for x in c["changes"]) for c in d["annotations_changed"]]
            + [f"  {a['image']}: annotation {_named(a['old_id'], a.get('old_input_id'))} removed (box {a['bbox']})"
               for a in d["annotations_removed"]]
            + [f"  {a['image']}: annotation {_named(a['new_id'], a.get('new_input_id'))} added (box {a['bbox']})"
               for a in d["annotations_added"]])
    lines += rows[:limit]
    if len(rows) > limit:
        lines.append(f"  ... {len(rows) - limit} more (--json writes every one)")
    return "\n".join(lines)
