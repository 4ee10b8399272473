"""The datasheet: a release's statistics as a Markdown page from its template."""

from __future__ import annotations

from collections import Counter
from string import Template
from typing import Any

import numpy as np

from ..core.keypoints import KEYPOINT_NAMES
from ..core.person_set import PersonSet, bin_label
from ..quality.stats import size_buckets
from .meta import ATTRIBUTE_FIELDS, ReleaseMeta, licence_line


ALTITUDE_BINS = (0, 10, 20, 30, 40, 50)  # m; the last bin is '>= 50 m'


def release_stats(coco: dict | PersonSet) -> dict[str, Any]:
    ps = PersonSet.from_coco(coco)
    persons = ps.subset(annotations=ps.persons)
    values = {key: ps.image_attribute(key) for key in ATTRIBUTE_FIELDS}
    # each attribute over the images that have it; the others are counted as not recorded
    not_recorded = {key: sum(1 for v in vs if not _recorded(v)) for key, vs in values.items()}
    alts = [float(a) for a in values["altitude_m"] if _recorded(a)]
    v = persons.keypoints[:, :, 2].astype(np.int64)  # persons without keypoints count as v=0 throughout
    vis = np.stack([(v == k).sum(0) for k in range(3)], axis=1)
    altitude = ps.group_by("altitude_m", bins=ALTITUDE_BINS, unit="m")
    edges = list(ALTITUDE_BINS) + [float("inf")]
    return {
        "images": len(ps), "persons": len(persons.annotation_records),
        "dont_care": len(ps.annotation_records) - len(persons.annotation_records),
        "labelled_keypoints": int(vis[:, 1:].sum()),
        "altitude_m": {"min": min(alts, default=None), "median": float(np.median(alts)) if alts else None,
                       "max": max(alts, default=None),
                       "bins": {**{label: len(altitude[label]) if label in altitude else 0
                                   for label in (bin_label(lo, hi, "m") for lo, hi in zip(edges, edges[1:]))},
                                **_not_recorded_row(not_recorded["altitude_m"])}},
        "background": _counts(values["background"]),
        "viewpoint": _counts(values["viewpoint"]),
        "collection": _counts(values["collection"]),
        "not_recorded": not_recorded,
        "keypoint_visibility": {KEYPOINT_NAMES[k]: {"v0": int(vis[k, 0]), "v1": int(vis[k, 1]), "v2": int(vis[k, 2])}
                                for k in range(len(KEYPOINT_NAMES))},
        "box_sizes": size_buckets(persons.boxes[:, 2], persons.boxes[:, 3], side_prefix="side_"),
    }


NOT_RECORDED = "not recorded"


def _recorded(value: Any) -> bool:
    return value not in (None, "")


def _not_recorded_row(n: int) -> dict[str, int]:
    """A table's last row, the images without the attribute; none when every image has it."""
    return {NOT_RECORDED: n} if n else {}


def _counts(values: list) -> dict[str, int]:
    """Images per value, and those without one under 'not recorded' (last)."""
    counts = Counter(v for v in values if _recorded(v))
    return {**dict(sorted(counts.items())), **_not_recorded_row(len(values) - sum(counts.values()))}


def _altitude_line(alt: dict[str, Any]) -> tuple[str, str, str]:
    """min, median and max as the datasheet prints them: '-' where no image has an altitude."""
    return tuple("-" if alt[k] is None else f"{alt[k]:g}" for k in ("min", "median", "max"))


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
        licence=licence_line(meta),
        creators=", ".join(c["name"] + (f" ({c['affiliation']})" if c.get("affiliation") else "")
                           for c in meta.data["creators"]),
        images=stats["images"], persons=stats["persons"], dont_care=stats["dont_care"],
        labelled_keypoints=stats["labelled_keypoints"],
        **dict(zip(("altitude_min", "altitude_median", "altitude_max"), _altitude_line(stats["altitude_m"]))),
        altitude_table=_table(stats["altitude_m"]["bins"], ("altitude", "images")),
        background_table=_table(stats["background"], ("background", "images")),
        viewpoint_table=_table(stats["viewpoint"], ("viewpoint", "images")),
        collection_table=_table(stats["collection"], ("collection", "images")),
        visibility_table=vis_table,
        box_table=_table(stats["box_sizes"], ("bucket", "persons")),
        citation=meta.data["citation"].strip(),
    )
