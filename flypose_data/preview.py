"""augment-preview: before/after grids of an augmentation preset on a COCO person file."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .augment import TopDownAffine, apply_to_annotations, load_preset
from .coco import load_coco
from .errors import FlyposeError
from .images import safe_relative
from .render import draw_annotations, fit_tile, grid, label, write_png

POSE_TILE = (192, 256)
DETECTION_TILE = (320, 240)


def _read(root: Path, file_name: str) -> np.ndarray:
    # The name must stay under the root; symlinks in the root are followed (a `build --link` tree
    # is made of them), as a training job pointed at that folder would.
    rel = safe_relative(file_name)
    if rel is None:
        raise FlyposeError(f"image {file_name!r} is absolute or climbs out of the images root {root}; refused")
    path = root / rel
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise FlyposeError(f"{path}: image not found or unreadable (check --images-root)")
    return img


def preview(dataset: str | Path, images_root: str | Path, preset: str = "aerial_pose", n: int = 16,
            seed: int = 0) -> np.ndarray:
    """A grid: for each of the first `n` samples, the input with its labels and the augmented result.

    Pose presets (those holding a TopDownAffine) work per person, detection presets per image.
    """
    coco = load_coco(dataset)
    root = Path(images_root)
    transform = load_preset(preset, seed=seed)
    crops = [t for t in transform.transforms if isinstance(t, TopDownAffine)]
    per_person = bool(crops)
    plain_crop = _plain_crop(crops[0].input_size) if crops else None
    by_image: dict[int, list[dict]] = {}
    for a in coco["annotations"]:
        by_image.setdefault(a["image_id"], []).append(a)
    tiles: list[np.ndarray] = []
    for im in sorted(coco["images"], key=lambda i: i["id"]):
        anns = by_image.get(im["id"], [])
        if not anns:
            continue
        img = _read(root, im["file_name"])
        if per_person:
            for a in anns:
                if a.get("iscrowd") or len(tiles) >= 2 * n:
                    continue
                plain = apply_to_annotations(plain_crop, img, [a])
                after = apply_to_annotations(transform, img, [a])
                tiles.append(label(fit_tile(draw_annotations(plain.image, plain.annotations), POSE_TILE), "before"))
                tiles.append(label(fit_tile(draw_annotations(after.image, after.annotations), POSE_TILE), "after"))
        else:
            after = apply_to_annotations(transform, img, anns)
            # lines thick enough to survive the shrink into a tile
            t = max(1, round(max(img.shape[1] / DETECTION_TILE[0], img.shape[0] / DETECTION_TILE[1])))
            tiles.append(label(fit_tile(draw_annotations(img, anns, t), DETECTION_TILE), "before"))
            tiles.append(label(fit_tile(draw_annotations(after.image, after.annotations, t), DETECTION_TILE), "after"))
        if len(tiles) >= 2 * n:
            break
    if not tiles:
        raise FlyposeError(f"{dataset}: no annotated images to preview")
    return grid(tiles[: 2 * n], columns=8 if per_person else 4)


def _plain_crop(size: tuple[int, int]):
    """The same crop with no randomness, for the 'before' tile."""
    import albumentations as A

    from .augment import bbox_params, keypoint_params

    return A.Compose([TopDownAffine(input_size=size)], bbox_params=bbox_params(), keypoint_params=keypoint_params())


def write_preview(dataset: str | Path, images_root: str | Path, out: str | Path, preset: str = "aerial_pose",
                  n: int = 16, seed: int = 0) -> Path:
    return write_png(out, preview(dataset, images_root, preset, n, seed))
