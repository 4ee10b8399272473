"""The paper's detection table: AP and AR per test set and their image-weighted average."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import FlyposeError
from .evaluate import evaluate
from .io import yaml_line
from .schema import read_checked_yaml

COLUMNS = {"bbox": (("AP", 0), ("AP50", 1), ("AP75", 2), ("AP_small", 3), ("AR", 8)),
           "keypoints": (("AP", 0), ("AP50", 1), ("AP75", 2), ("AR", 5))}


@dataclass
class TableRow:
    name: str
    images: int
    values: dict[str, float]


@dataclass
class EvalTable:
    name: str
    iou_type: str
    rows: list[TableRow]
    average: dict[str, float | None]   # image-weighted over the sets where the value is defined

    @property
    def total_images(self) -> int:
        return sum(r.images for r in self.rows)

    def to_records(self) -> list[dict[str, Any]]:
        cols = [c for c, _ in COLUMNS[self.iou_type]]
        out = []
        for r in self.rows:
            out.append({"set": r.name, "images": r.images, "weight": round(r.images / self.total_images, 4),
                        **{c: r.values[c] for c in cols}})
        out.append({"set": "weighted average", "images": self.total_images, "weight": 1.0,
                    **{c: self.average[c] for c in cols}})
        return out


def run_suite(path: str | Path) -> EvalTable:
    path = Path(path)
    data = read_checked_yaml(path, "eval-suite")
    base = path.resolve().parent
    iou_type = data.get("type", "bbox")
    rows = []
    for i, s in enumerate(data["sets"]):
        gt, res = base / s["gt"], base / s["results"]
        for what, p in (("gt", gt), ("results", res)):
            if not p.is_file():
                line = yaml_line(path, ["sets", i, what])
                raise FlyposeError(f"{path}{f' line {line}' if line else ''}: {what} file {s[what]!r} of set "
                                   f"{s['name']!r} not found ({p})")
        result = evaluate(gt, res, iou_type, max_dets=data.get("max_dets"), area_ranges=data.get("area_ranges"))
        rows.append(TableRow(s["name"], result.images, {c: result.stats[k] for c, k in COLUMNS[iou_type]}))
    average: dict[str, float | None] = {}
    for c, _ in COLUMNS[iou_type]:
        defined = [(r.images, r.values[c]) for r in rows if r.values[c] > -1]
        total = sum(w for w, _ in defined)
        average[c] = sum(w * v for w, v in defined) / total if total else None
    return EvalTable(name=data.get("name", path.stem), iou_type=iou_type, rows=rows, average=average)


def _fmt(v: float | None) -> str:
    return "-" if v is None or v < 0 else f"{100 * v:.1f}"


def format_markdown(table: EvalTable) -> str:
    records = table.to_records()
    cols = [c for c, _ in COLUMNS[table.iou_type]]
    lines = [f"**{table.name}** ({table.iou_type}; values x100; average weighted by image count)", "",
             "| test set | images | weight | " + " | ".join(cols) + " |",
             "| --- | ---: | ---: | " + " | ".join("---:" for _ in cols) + " |"]
    for r in records:
        name = f"**{r['set']}**" if r["set"] == "weighted average" else r["set"]
        lines.append(f"| {name} | {r['images']} | {r['weight']:.3f} | " + " | ".join(_fmt(r[c]) for c in cols) + " |")
    return "\n".join(lines)


def format_csv(table: EvalTable) -> str:
    buf = io.StringIO()
    records = table.to_records()
    writer = csv.DictWriter(buf, fieldnames=list(records[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(records)
    return buf.getvalue()
