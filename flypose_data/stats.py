"""Dataset statistics: counts, persons per image, box sizes (COCO and TinyPerson buckets), modality, altitude."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

import numpy as np

# COCO area buckets (px^2) and TinyPerson's absolute-size buckets (sqrt(w*h), px).
COCO_BUCKETS = (("small", 0, 32 ** 2), ("medium", 32 ** 2, 96 ** 2), ("large", 96 ** 2, math.inf))
TINY_BUCKETS = (("under2", 0, 2), ("tiny1_2-8", 2, 8), ("tiny2_8-12", 8, 12), ("tiny3_12-20", 12, 20),
                ("small_20-32", 20, 32), ("over32", 32, math.inf))


def _columns(coco: dict) -> dict[str, np.ndarray]:
    anns = coco["annotations"]
    n = len(anns)
    boxes = np.array([a["bbox"] for a in anns], np.float64).reshape(n, 4)
    return {
        "image_id": np.fromiter((a["image_id"] for a in anns), np.int64, n),
        "iscrowd": np.fromiter((a.get("iscrowd", 0) for a in anns), np.int8, n),
        "w": boxes[:, 2], "h": boxes[:, 3],
    }


def compute_stats(coco: dict, by: str | None = None, include_total: bool = False) -> list[dict[str, Any]]:
    """One row for the whole file, or one per value of image attribute `by` (e.g. 'source').

    With `include_total`, a last row ('all') covers the whole file.
    """
    cols = _columns(coco)
    images = coco["images"]
    key_name = by or "set"
    groups: dict[str, list[dict]] = {}
    if by is not None:
        for im in images:
            groups.setdefault(str(im.get("attributes", {}).get(by, "?")), []).append(im)
    rows = []
    if groups:
        group_of = {}
        for g, key in enumerate(sorted(groups)):
            for im in groups[key]:
                group_of[im["id"]] = g
        ann_group = np.fromiter((group_of.get(i, -1) for i in cols["image_id"].tolist()), np.int64,
                                len(cols["image_id"]))
        for g, key in enumerate(sorted(groups)):
            mask = ann_group == g
            rows.append({key_name: key, **_stats_for(groups[key], {k: v[mask] for k, v in cols.items()})})
    if by is None or include_total:
        rows.append({key_name: "all", **_stats_for(images, cols)})
    return rows


def size_buckets(w: np.ndarray, h: np.ndarray, side_prefix: str = "size_") -> dict[str, int]:
    """Boxes per COCO area bucket (coco_*) and per TinyPerson side bucket (sqrt(w*h), px)."""
    area = w * h
    side = np.sqrt(area)
    out = {f"coco_{name}": int(((area >= lo) & (area < hi)).sum()) for name, lo, hi in COCO_BUCKETS}
    out.update({f"{side_prefix}{name}": int(((side >= lo) & (side < hi)).sum()) for name, lo, hi in TINY_BUCKETS})
    return out


def _stats_for(images: list[dict], c: dict[str, np.ndarray]) -> dict[str, Any]:
    person = c["iscrowd"] == 0
    _, per_image = np.unique(c["image_id"][person], return_counts=True)
    n_images = len(images)
    side = np.sqrt(c["w"][person] * c["h"][person])
    row: dict[str, Any] = {
        "images": n_images,
        "persons": int(person.sum()),
        "dont_care": int((~person).sum()),
        "images_without_persons": n_images - len(per_image),
        "persons_per_image": round(float(person.sum()) / n_images, 3) if n_images else 0.0,
        "max_persons_per_image": int(per_image.max()) if len(per_image) else 0,
    }
    row.update(size_buckets(c["w"][person], c["h"][person]))
    row["median_box_side"] = round(float(np.median(side)), 2) if len(side) else None
    modalities: dict[str, int] = {}
    alts = []
    for im in images:
        attrs = im.get("attributes", {})
        m = attrs.get("modality", "?")
        modalities[m] = modalities.get(m, 0) + 1
        if isinstance(attrs.get("altitude_m"), (int, float)):
            alts.append(float(attrs["altitude_m"]))
    row["modality"] = ", ".join(f"{k}:{v}" for k, v in sorted(modalities.items()))
    row["altitude_known"] = len(alts)
    row["altitude_min_m"] = round(min(alts), 2) if alts else None
    row["altitude_median_m"] = round(float(np.median(alts)), 2) if alts else None
    row["altitude_max_m"] = round(max(alts), 2) if alts else None
    return row


TABLE_COLUMNS = ("images", "persons", "dont_care", "persons_per_image", "max_persons_per_image",
                 "coco_small", "coco_medium", "coco_large", "size_tiny1_2-8", "size_tiny2_8-12",
                 "size_tiny3_12-20", "size_small_20-32", "modality", "altitude_median_m")
SHORT = {"persons_per_image": "per_img", "max_persons_per_image": "max", "dont_care": "dont_care",
         "coco_small": "small", "coco_medium": "medium", "coco_large": "large",
         "size_tiny1_2-8": "2-8px", "size_tiny2_8-12": "8-12px", "size_tiny3_12-20": "12-20px",
         "size_small_20-32": "20-32px", "altitude_median_m": "alt_med_m"}


def format_table(rows: list[dict[str, Any]], columns: tuple[str, ...] = TABLE_COLUMNS) -> str:
    key = next(iter(rows[0])) if rows else "set"
    header = [key] + [SHORT.get(c, c) for c in columns]
    body = [[str(r[key])] + ["-" if r.get(c) is None else str(r.get(c)) for c in columns] for r in rows]
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(header)]
    lines = ["  ".join(h.rjust(w) if i else h.ljust(w) for i, (h, w) in enumerate(zip(header, widths)))]
    lines.append("  ".join("-" * w for w in widths))
    for b in body:
        lines.append("  ".join(v.rjust(w) if i else v.ljust(w) for i, (v, w) in enumerate(zip(b, widths))))
    return "\n".join(lines)


def to_csv(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    if rows:
        writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    return buf.getvalue()


def plot_box_sizes(coco: dict, path: str | Path, by: str = "source") -> Path:
    """Histogram of person box side sqrt(w*h) per value of image attribute `by`, log-x, as PNG."""
    from .render import new_figure, write_figure

    group_of = {im["id"]: str(im.get("attributes", {}).get(by, "?")) for im in coco["images"]}
    sides: dict[str, list[float]] = {}
    for a in coco["annotations"]:
        if a.get("iscrowd", 0) == 0:
            sides.setdefault(group_of.get(a["image_id"], "?"), []).append(math.sqrt(a["bbox"][2] * a["bbox"][3]))
    fig, ax = new_figure((7, 4))
    bins = np.geomspace(1, 1024, 41)
    for name in sorted(sides):
        ax.hist(sides[name], bins=bins, histtype="step", linewidth=1.5, label=f"{name} ({len(sides[name])})")
    for edge in (8, 12, 20, 32, 96):
        ax.axvline(edge, color="grey", linewidth=0.6, linestyle=":")
    ax.set_xscale("log")
    ax.set_xlabel("person box side sqrt(w*h), px (dotted: 8, 12, 20, 32, 96)")
    ax.set_ylabel("persons")
    ax.set_title(f"Box-size distribution by {by}")
    if sides:
        ax.legend(fontsize=8)
    fig.tight_layout()
    return write_figure(fig, path)
