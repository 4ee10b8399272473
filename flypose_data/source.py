"""What a format reader hands the converter: images and objects as the source describes them."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass(slots=True)
class SourceObject:
    """One object as read: box in pixels (xywh, 0-based, unclipped) and the source's own label."""

    label: str
    bbox: tuple[float, float, float, float] | None
    line: int | None = None          # 1-based line in a text source
    source_id: Any = None            # the source's own annotation id
    fields: dict[str, Any] = field(default_factory=dict)  # score, truncation, ignore flags, ...
    keypoints: list[float] | None = None
    point: tuple[float, float] | None = None  # point-annotated sources (counting datasets)


@dataclass(slots=True)
class SourceImage:
    """One image: its path relative to the image root and what the annotation says of it."""

    file_name: str                   # relative POSIX path under the images root, as the source names it
    annotation_file: str             # file the objects came from (for the report)
    objects: list[SourceObject] = field(default_factory=list)
    width: int | None = None
    height: int | None = None
    source_id: Any = None
    fields: dict[str, Any] = field(default_factory=dict)  # per-image metadata from the source
    normalised: bool = False         # boxes are fractions of the image size (YOLO)


@dataclass
class SourceLayout:
    """Where one split of a source lies on disk, resolved from the card and the command line."""

    annotation_files: list[Path]
    images_root: Path
    image_exts: tuple[str, ...] = (".jpg", ".jpeg", ".png")
    split: str | None = None
    split_list: set[str] | None = None  # stems listed by an ImageSets-style split file
