"""The dataset model: COCO person files, loaded and saved deterministically."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .errors import FlyposeError
from .io import read_json, write_json


def load_coco(path: str | Path) -> dict[str, Any]:
    """A COCO json as a dict, with a clear error if it is not one."""
    data = read_json(path)
    if not isinstance(data, dict) or not isinstance(data.get("images"), list):
        raise FlyposeError(f"{path}: not a COCO file (expected an object with an 'images' list)")
    data.setdefault("annotations", [])
    if not isinstance(data["annotations"], list):
        raise FlyposeError(f"{path}: 'annotations' must be a list")
    return data


def save_coco(coco: dict[str, Any], path: str | Path) -> Path:
    """Atomic, sorted keys: the same dataset always gives the same bytes."""
    return write_json(path, coco)
