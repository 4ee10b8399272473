"""Build recipes: which sources, which splits, which filters, which output sets."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..sources.cards import DatasetCard, load_card
from ..sources.layout import split_in_name
from ..utils.errors import FlyposeError
from ..utils.io import yaml_line
from ..utils.resources import sample_dir
from ..utils.schema import read_checked_yaml

SAMPLE_PREFIX = "@sample/"


@dataclass
class SplitSpec:
    split: str
    root: str                   # as written in the recipe (kept for the manifest)
    path: Path                  # resolved
    images_root: Path | None = None
    annotations: str | None = None


@dataclass
class SourceSpec:
    name: str
    card: DatasetCard
    splits: dict[str, SplitSpec]
    repeat: int = 1
    filters: dict[str, Any] = field(default_factory=dict)
    point_box_size: float | None = None


@dataclass
class OutputSpec:
    name: str
    role: str
    include: list[tuple[str, str]]


@dataclass
class Recipe:
    name: str
    path: Path
    sources: dict[str, SourceSpec]
    outputs: dict[str, OutputSpec]
    data: dict[str, Any]


def resolve_root(value: str, base: Path) -> Path:
    """A recipe path: '@sample/...' is the bundled sample, others are relative to the recipe."""
    if value.startswith(SAMPLE_PREFIX):
        return sample_dir() / value[len(SAMPLE_PREFIX):]
    p = Path(value).expanduser()
    return p if p.is_absolute() else base / p


def _role(name: str) -> str:
    low = name.lower()
    if low.startswith("train"):
        return "train"
    if low.startswith("val"):
        return "val"
    return "test"


def load_recipe(path: str | Path, check_roots: bool = True) -> Recipe:
    """Validate and resolve a recipe. `check_roots=False` checks everything but the data on disk."""
    path = Path(path)
    data = read_checked_yaml(path, "recipe")
    locate = lambda keys: yaml_line(path, keys)  # noqa: E731
    base = path.resolve().parent

    def fail(keys: list, msg: str) -> FlyposeError:
        line = locate(keys)
        return FlyposeError(f"{path}{f' line {line}' if line else ''}: {msg}")

    sources: dict[str, SourceSpec] = {}
    missing: list[str] = []  # every missing root is listed at once, not one per run
    for i, src in enumerate(data["sources"]):
        card_ref = src["card"]
        card_path = base / card_ref
        try:
            card = load_card(card_path if card_ref.endswith((".yaml", ".yml")) else card_ref)
        except FlyposeError as exc:
            raise fail(["sources", i, "card"], str(exc)) from None
        name = src.get("name", card.name)
        if name in sources:
            raise fail(["sources", i, "name"], f"two sources are named {name!r}; give one a 'name'")
        raw_splits = src["splits"]
        if isinstance(raw_splits, list):
            raw_splits = {s: {} for s in raw_splits}
        splits = {}
        for split, spec in raw_splits.items():
            if split not in card.splits:
                raise fail(["sources", i, "splits"],
                           f"card {card.name!r} has no split {split!r}; its splits: {', '.join(card.splits)}")
            root = spec.get("root", src.get("root"))
            if root is None:
                raise fail(["sources", i], f"source {name!r} split {split!r} has no root")
            resolved = resolve_root(root, base)
            # the split an image is labelled with is the one its files are: the root's name, and
            # the name of what a link points to, may not say another
            named = split_in_name(card, resolved)
            if named is None:
                named = split_in_name(card, resolved.resolve())
            if named is not None and named != split:
                raise fail(["sources", i, "splits" if "root" in spec else "root"],
                           f"the root of {name}:{split} is {root!r}, whose name says split {named!r}; list it "
                           f"as {named!r}, or fix the root. To train on part of a split and test on the rest, "
                           f"list the split twice under two source names, each with its own 'annotations:' glob "
                           f"(docs/build.md, 'One source split between sets')")
            if check_roots and not resolved.exists():
                line = locate(["sources", i, "splits" if "root" in spec else "root"])
                missing.append(f"{f'line {line}: ' if line else ''}source root {root!r} of {name}:{split} "
                               f"not found ({resolved})")
            splits[split] = SplitSpec(
                split=split, root=root, path=resolved,
                images_root=resolve_root(spec["images_root"], base) if "images_root" in spec else None,
                annotations=spec.get("annotations"))
        sources[name] = SourceSpec(name=name, card=card, splits=splits, repeat=src.get("repeat", 1),
                                   filters=src.get("filters", {}),
                                   point_box_size=src.get("point_box_size"))

    if len(missing) == 1:
        raise FlyposeError(f"{path} {missing[0]}" if missing[0].startswith("line") else f"{path}: {missing[0]}")
    if missing:
        raise FlyposeError(f"{path}: {len(missing)} source roots not found:\n  " + "\n  ".join(missing))
    outputs: dict[str, OutputSpec] = {}
    for out_name, spec in data["outputs"].items():
        include = []
        for j, ref in enumerate(spec["include"]):
            src_name, split = ref.split(":", 1)
            if src_name not in sources:
                raise fail(["outputs", out_name, "include", j],
                           f"output {out_name!r} includes unknown source {src_name!r}; sources: {', '.join(sources)}")
            if split not in sources[src_name].splits:
                raise fail(["outputs", out_name, "include", j],
                           f"output {out_name!r} includes {ref!r} but source {src_name!r} lists no split {split!r}")
            include.append((src_name, split))
        outputs[out_name] = OutputSpec(name=out_name, role=spec.get("role", _role(out_name)), include=include)
    return Recipe(name=data["name"], path=path, sources=sources, outputs=outputs, data=data)
