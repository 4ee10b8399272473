"""Dataset cards: one YAML per source dataset, validated against schemas/dataset-card.schema.json."""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import yaml

from ..utils.errors import FlyposeError
from ..utils.io import sha256_bytes
from ..utils.resources import data_dir
from ..utils.schema import check, read_checked_yaml


@dataclass(frozen=True)
class DatasetCard:
    """A validated card plus the hash of its bytes (recorded in every output)."""

    data: dict[str, Any]
    sha256: str
    path: Path | None = None

    @property
    def name(self) -> str:
        return self.data["name"]

    @property
    def format(self) -> str:
        return self.data["format"]

    @property
    def modality(self) -> str:
        return self.data["modality"]

    @property
    def splits(self) -> list[str]:
        return self.data["splits"]

    @property
    def layout(self) -> dict[str, Any]:
        return self.data["layout"]

    @property
    def reader_options(self) -> dict[str, Any]:
        return self.data.get("reader_options", {})

    @cached_property
    def person_labels(self) -> frozenset[str]:
        return frozenset(self.data["classes"]["person"])

    @cached_property
    def ignore_labels(self) -> frozenset[str]:
        return frozenset(self.data["classes"].get("ignore", []))

    @cached_property
    def filename_regex(self) -> re.Pattern | None:
        pat = self.data.get("metadata", {}).get("filename_pattern")
        return re.compile(pat) if pat else None

    def describe_layout(self) -> str:
        d, lay = self.data, self.layout
        lines = [f"{d['name']}: {d['title']}  (reader: {d['format']}, modality: {d['modality']})"]
        if d.get("status") == "presumed":
            lines.append("  NOTE: the on-disk format is not publicly documented; this card presumes it.")
        lines.append(f"  splits: {', '.join(self.splits)} (the one SOURCE's name names, e.g. ...-{self.splits[-1]}; "
                     "else pass --split)")
        if lay.get("description"):
            lines.append("  layout:")
            lines += [f"    {ln}" for ln in lay["description"].rstrip().splitlines()]
        lines.append(f"  annotations: {' | '.join(lay['annotations'])}  (relative to SOURCE)")
        lines.append(f"  images: {' | '.join(lay['images'])}  (relative to SOURCE, or --images-root)")
        if lay.get("split_list"):
            lines.append(f"  split list: {lay['split_list']}")
        lines.append(f"  person classes: {', '.join(sorted(self.person_labels))}")
        if self.ignore_labels:
            lines.append(f"  don't-care classes (iscrowd 1): {', '.join(sorted(self.ignore_labels))}")
        for rule in d.get("ignore_when", []):
            lines.append(f"  don't-care when {rule['field']} == {rule['equals']!r}")
        lines.append(f"  licence: {d['licence']}")
        lines.append(f"  homepage: {d['homepage']}")
        if d.get("notes"):
            lines.append("  notes:")
            lines += [f"    {ln}" for ln in d["notes"].rstrip().splitlines()]
        return "\n".join(lines)


def cards_dir() -> Path:
    return data_dir("converters")


def card_names() -> list[str]:
    return sorted(p.stem for p in cards_dir().glob("*.yaml"))


def card_from_dict(data: dict[str, Any], source: str = "<card>") -> DatasetCard:
    check("dataset-card", data, source)
    text = yaml.safe_dump(data, sort_keys=True).encode()
    card = DatasetCard(data=data, sha256=sha256_bytes(text))
    _check_pattern(card, source)
    return card


def load_card(name_or_path: str | Path) -> DatasetCard:
    """A shipped card by name (``visdrone``) or any card file by path."""
    path = Path(name_or_path)
    if path.suffix not in (".yaml", ".yml"):
        path = cards_dir() / f"{name_or_path}.yaml"
        if not path.is_file():
            raise FlyposeError(
                f"no dataset card named {name_or_path!r}; known: {', '.join(card_names())} "
                "(or pass a card file path, or use 'convert generic')")
    data = read_checked_yaml(path, "dataset-card")
    card = DatasetCard(data=data, sha256=sha256_bytes(path.read_bytes()), path=path)
    _check_pattern(card, path)
    return card


def _check_pattern(card: DatasetCard, source: Any) -> None:
    """A filename_pattern that is not a regular expression is one line naming the card."""
    try:
        card.filename_regex
    except re.error as exc:
        raise FlyposeError(f"{source}: metadata.filename_pattern "
                           f"{card.data['metadata']['filename_pattern']!r} is not a valid regular expression "
                           f"({exc})") from None
