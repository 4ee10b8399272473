"""Aerial augmentations as albumentations 2.x transforms that keep boxes, keypoints and visibility right.

Use them inside any ``A.Compose`` whose keypoint params keep every point
(``keypoint_params()`` below: ``format="xy"``, ``remove_invisible=False``, a visibility label
field), with each person's 17 COCO keypoints passed in COCO order, person after person. Or call
``apply_to_annotations(transform, image, annotations)``, which does that packing for COCO
annotations, zeroes points pushed out of the frame (visibility 0, coordinates 0, counted) and
recomputes ``num_keypoints`` and ``area``.

``AerialDownscale`` defaults to ``mode="resolution"``: the image loses 5-20 % of its resolution and
comes back to its size, so every label stays valid in any pipeline, which is what the FlyPose
finetuning needs from a top-down crop (a person seen from farther away covers fewer pixels).
``mode="size"`` is the other reading: the content shrinks about the centre on the same canvas and
boxes and keypoints shrink with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import albumentations as A
import cv2
import numpy as np
from albumentations.augmentations.geometric import functional as fgeometric
from albumentations.core.transforms_interface import DualTransform, ImageOnlyTransform

from ..core.geometry import keypoints_to_box, num_keypoints
from ..core.keypoints import NUM_KEYPOINTS, flip_permutation
from ..utils.errors import FlyposeError

VISIBILITY_FIELD = "keypoint_visibility"
BBOX_ID_FIELD = "bbox_ids"


def keypoint_params() -> A.KeypointParams:
    """Keep every point (albumentations drops out-of-frame points by default)."""
    return A.KeypointParams(format="xy", label_fields=[VISIBILITY_FIELD], remove_invisible=False,
                            check_each_transform=False)


def bbox_params() -> A.BboxParams:
    """COCO boxes, clipped to the frame; boxes that leave it are removed (and counted)."""
    return A.BboxParams(format="coco", label_fields=[BBOX_ID_FIELD], min_visibility=0.0, clip=True)


def _affine_points(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Apply a 2x3 affine matrix to the x, y columns of an albumentations keypoint array."""
    out = points.copy()
    xy = points[:, :2]
    out[:, :2] = xy @ matrix[:, :2].T + matrix[:, 2]
    return out


def _affine_boxes(bboxes: np.ndarray, matrix: np.ndarray, in_shape: Sequence[int],
                  out_shape: Sequence[int]) -> np.ndarray:
    """Normalised xyxy boxes through an affine map: the box of the four transformed corners."""
    if not len(bboxes):
        return bboxes
    h, w = in_shape[:2]
    oh, ow = out_shape[:2]
    x0, y0, x1, y1 = (bboxes[:, i] * s for i, s in zip(range(4), (w, h, w, h)))
    corners = np.stack([np.stack([x0, y0], 1), np.stack([x1, y0], 1), np.stack([x0, y1], 1), np.stack([x1, y1], 1)], 1)
    moved = corners @ matrix[:, :2].T + matrix[:, 2]
    out = bboxes.copy()
    out[:, 0] = moved[..., 0].min(1) / ow
    out[:, 1] = moved[..., 1].min(1) / oh
    out[:, 2] = moved[..., 0].max(1) / ow
    out[:, 3] = moved[..., 1].max(1) / oh
    return out


class AerialDownscale(DualTransform):
    """Shrink by a random 5-20 %: lower resolution (default) or a smaller person on the same canvas."""

    def __init__(self, scale_range: tuple[float, float] = (0.05, 0.20), mode: str = "resolution",
                 border_value: int = 0, p: float = 0.5):
        super().__init__(p=p)
        if mode not in ("resolution", "size"):
            raise ValueError(f"AerialDownscale mode must be 'resolution' or 'size', not {mode!r}")
        lo, hi = scale_range
        if not 0 <= lo <= hi < 1:
            raise ValueError(f"AerialDownscale scale_range {scale_range} must satisfy 0 <= lo <= hi < 1")
        self.scale_range = (float(lo), float(hi))
        self.mode = mode
        self.border_value = border_value

    def get_params(self) -> dict[str, Any]:
        return {"shrink": self.py_random.uniform(*self.scale_range)}

    def _matrix(self, shape, shrink: float) -> np.ndarray:
        s = 1.0 - shrink
        h, w = shape[:2]
        return np.array([[s, 0, (1 - s) * w / 2], [0, s, (1 - s) * h / 2]], np.float64)

    def apply(self, img: np.ndarray, shrink: float, **params: Any) -> np.ndarray:
        if is_shape_only(img):
            return img
        h, w = img.shape[:2]
        if self.mode == "resolution":
            small = cv2.resize(img, (max(1, round(w * (1 - shrink))), max(1, round(h * (1 - shrink)))),
                               interpolation=cv2.INTER_AREA)
            out = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
        else:
            out = cv2.warpAffine(img, self._matrix(img.shape, shrink), (w, h), flags=cv2.INTER_AREA,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=self.border_value)
        return out.reshape(img.shape)

    def apply_to_bboxes(self, bboxes: np.ndarray, shrink: float, **params: Any) -> np.ndarray:
        if self.mode == "resolution":
            return bboxes
        shape = params["shape"]
        return _affine_boxes(bboxes, self._matrix(shape, shrink), shape, shape)

    def apply_to_keypoints(self, keypoints: np.ndarray, shrink: float, **params: Any) -> np.ndarray:
        if self.mode == "resolution":
            return keypoints
        return _affine_points(keypoints, self._matrix(params["shape"], shrink))

    def get_transform_init_args_names(self) -> tuple[str, ...]:
        return ("scale_range", "mode", "border_value")


_STAND_INS: dict[tuple[int, ...], np.ndarray] = {}


def shape_only(shape: Sequence[int]) -> np.ndarray:
    """A stand-in image of `shape` whose pixels are never touched. A Compose run on it draws the
    same params and moves the annotations exactly as on the real image: this module's transforms
    skip their pixel work on it, and the caller applies the image ops where they are cheap
    (train.pose warps only the window of the frame a crop samples). One read-only zero array per
    shape, made once (np.zeros: pages the kernel maps only when read) and C-contiguous, so
    albumentations' own contiguity checks pass it through without a copy."""
    key = tuple(int(v) for v in shape)
    if key not in _STAND_INS:
        arr = np.zeros(key, np.uint8)
        arr.flags.writeable = False
        _STAND_INS[key] = arr
    return _STAND_INS[key]


def is_shape_only(img: np.ndarray) -> bool:
    return _STAND_INS.get(tuple(img.shape)) is img


def _check_blocks(keypoints: np.ndarray) -> None:
    if len(keypoints) % NUM_KEYPOINTS:
        raise FlyposeError(f"{len(keypoints)} keypoints given: pass each person's {NUM_KEYPOINTS} COCO "
                           "keypoints in COCO order, person after person, so left and right can be swapped")


class HorizontalFlipKeypoints(DualTransform):
    """A horizontal flip that also swaps COCO left/right identities (plain flips leave left as left)."""

    def __init__(self, p: float = 0.5):
        super().__init__(p=p)
        self._perm = np.asarray(flip_permutation())

    def apply(self, img: np.ndarray, **params: Any) -> np.ndarray:
        if is_shape_only(img):
            return img
        if img.dtype == np.uint8 and (img.ndim == 2 or img.shape[2] <= 4):
            return cv2.flip(img, 1).reshape(img.shape)  # the bytes of img[:, ::-1] (OpenCV drops a 1-channel axis)
        return np.ascontiguousarray(img[:, ::-1])

    def apply_to_bboxes(self, bboxes: np.ndarray, **params: Any) -> np.ndarray:
        return fgeometric.bboxes_hflip(bboxes)

    def apply_to_keypoints(self, keypoints: np.ndarray, **params: Any) -> np.ndarray:
        _check_blocks(keypoints)
        flipped = fgeometric.keypoints_hflip(keypoints, params["shape"][1])
        n = len(flipped) // NUM_KEYPOINTS
        order = (np.arange(n)[:, None] * NUM_KEYPOINTS + self._perm[None, :]).ravel()
        return flipped[order]  # whole rows move: a point keeps its visibility, takes its mirror's name

    def get_transform_init_args_names(self) -> tuple[str, ...]:
        return ()


def top_down_matrix(bbox: Sequence[float], input_size: tuple[int, int] = (192, 256), padding: float = 1.25,
                    scale: float = 1.0, rotation: float = 0.0, shift: tuple[float, float] = (0.0, 0.0),
                    udp: bool = False) -> np.ndarray:
    """The ViTPose/mmpose crop: box centre, aspect ratio of `input_size` (w, h), `padding` x box.

    Returns the 2x3 matrix from image to crop coordinates. `shift` is a fraction of the crop size.
    `udp` (unbiased data processing, as mmpose's UDP): the box centre lands on the crop's middle
    pixel centre ((w - 1) / 2) and the box spans w - 1 pixel steps, so a mirrored crop is the
    same crop mirrored, exactly (the pose model's flip test relies on it).
    """
    x, y, w, h = (float(v) for v in bbox)
    out_w, out_h = input_size
    aspect = out_w / out_h
    if w > aspect * h:
        h = w / aspect
    else:
        w = h * aspect
    w, h = w * padding * scale, h * padding * scale
    cx = x + bbox[2] / 2 + shift[0] * w
    cy = y + bbox[3] / 2 + shift[1] * h
    theta = math.radians(rotation)
    c, s = math.cos(theta), math.sin(theta)
    k = (out_w - 1) / w if udp else out_w / w  # uniform: w / h == out_w / out_h
    mid_x, mid_y = ((out_w - 1) / 2, (out_h - 1) / 2) if udp else (out_w / 2, out_h / 2)
    # crop = k * R(rotation) * (p - centre) + crop centre
    return np.array([[k * c, k * s, mid_x - k * (c * cx + s * cy)],
                     [-k * s, k * c, mid_y - k * (-s * cx + c * cy)]], np.float64)


def invert_points(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Map crop coordinates (N x 2) back to the image, with the inverse of a crop `matrix`."""
    inv = cv2.invertAffineTransform(np.asarray(matrix, np.float64))
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    return pts @ inv[:, :2].T + inv[:, 2]


class TopDownAffine(DualTransform):
    """The person crop of top-down pose models, from the first box of the sample (one person per call).

    `input_size` is (w, h). Random scale, rotation (degrees) and shift (fraction of the crop) are
    optional. The matrix used is in the applied params (``save_applied_params=True``) and
    `invert_points` maps crop coordinates back to the image.
    """

    def __init__(self, input_size: tuple[int, int] = (192, 256), padding: float = 1.25,
                 scale_range: tuple[float, float] = (1.0, 1.0), rotate_limit: float = 0.0,
                 shift_limit: float = 0.0, border_value: int = 0, udp: bool = False, p: float = 1.0):
        super().__init__(p=p)
        self.udp = bool(udp)
        self.input_size = (int(input_size[0]), int(input_size[1]))
        self.padding = float(padding)
        self.scale_range = (float(scale_range[0]), float(scale_range[1]))
        self.rotate_limit = float(rotate_limit)
        self.shift_limit = float(shift_limit)
        self.border_value = border_value

    @property
    def targets_as_params(self) -> list[str]:
        return ["bboxes"]

    def get_params_dependent_on_data(self, params: dict[str, Any], data: dict[str, Any]) -> dict[str, Any]:
        boxes = data.get("bboxes")
        if boxes is None or not len(boxes):
            raise FlyposeError("TopDownAffine needs the person's box as the first of 'bboxes'")
        h, w = params["shape"][:2]
        x0, y0, x1, y1 = (float(v) for v in boxes[0][:4])
        bbox = (x0 * w, y0 * h, (x1 - x0) * w, (y1 - y0) * h)
        scale = self.py_random.uniform(*self.scale_range)
        rotation = self.py_random.uniform(-self.rotate_limit, self.rotate_limit) if self.rotate_limit else 0.0
        shift = (self.py_random.uniform(-self.shift_limit, self.shift_limit),
                 self.py_random.uniform(-self.shift_limit, self.shift_limit)) if self.shift_limit else (0.0, 0.0)
        return {"matrix": top_down_matrix(bbox, self.input_size, self.padding, scale, rotation, shift, self.udp)}

    def apply(self, img: np.ndarray, matrix: np.ndarray, **params: Any) -> np.ndarray:
        if is_shape_only(img):
            return shape_only((self.input_size[1], self.input_size[0]) + img.shape[2:])
        out = cv2.warpAffine(img, matrix, self.input_size, flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=self.border_value)
        return out if out.ndim == img.ndim else out[..., None]

    def window(self, shape: Sequence[int], matrix: np.ndarray) -> tuple[int, int, int, int] | None:
        """(x0, y0, x1, y1) of the frame of `shape` that the crop samples: its corners mapped back,
        2 px more on each side, clipped to the frame, so every bilinear footprint lies in the window
        or beyond the frame's edge, as in the whole frame. None when the crop lies wholly beyond it."""
        h, w = shape[:2]
        out_w, out_h = self.input_size
        inv = cv2.invertAffineTransform(np.asarray(matrix, np.float64))
        corners = np.array([[0, 0], [out_w - 1, 0], [0, out_h - 1], [out_w - 1, out_h - 1]], np.float64)
        src = corners @ inv[:, :2].T + inv[:, 2]
        x0 = int(min(max(math.floor(src[:, 0].min()) - 2, 0), w))
        x1 = int(max(min(math.ceil(src[:, 0].max()) + 3, w), x0))
        y0 = int(min(max(math.floor(src[:, 1].min()) - 2, 0), h))
        y1 = int(max(min(math.ceil(src[:, 1].max()) + 3, h), y0))
        if x1 - x0 < 1 or y1 - y0 < 1:
            return None
        return x0, y0, x1, y1

    def beyond_frame(self, shape: Sequence[int], dtype) -> np.ndarray:
        """The crop of a window wholly beyond the frame: all border."""
        return np.full((self.input_size[1], self.input_size[0]) + tuple(shape[2:]), self.border_value, dtype)

    def apply_part(self, part: np.ndarray, matrix: np.ndarray, x0: int, y0: int) -> np.ndarray:
        """`apply` on the frame's [y0:y1, x0:x1] (`part`, of the frame as the crop sees it, mirrored
        when flipped), the offset moved into the matrix (a translation)."""
        shifted = np.array(matrix, np.float64)
        shifted[:, 2] += shifted[:, :2] @ np.array([x0, y0], np.float64)
        return self.apply(np.ascontiguousarray(part), shifted)

    def apply_to_bboxes(self, bboxes: np.ndarray, matrix: np.ndarray, **params: Any) -> np.ndarray:
        return _affine_boxes(bboxes, matrix, params["shape"], (self.input_size[1], self.input_size[0]))

    def apply_to_keypoints(self, keypoints: np.ndarray, matrix: np.ndarray, **params: Any) -> np.ndarray:
        return _affine_points(keypoints, matrix)

    def get_transform_init_args_names(self) -> tuple[str, ...]:
        return ("input_size", "padding", "scale_range", "rotate_limit", "shift_limit", "border_value", "udp")


class AerialRotate(DualTransform):
    """Rotate by any angle (aerial views have no fixed up); boxes from the rotated corners."""

    def __init__(self, limit: float = 180.0, border_value: int = 0, p: float = 0.5):
        super().__init__(p=p)
        self.limit = float(limit)
        self.border_value = border_value

    def get_params(self) -> dict[str, Any]:
        return {"angle": self.py_random.uniform(-self.limit, self.limit)}

    @staticmethod
    def _matrix(shape, angle: float) -> np.ndarray:
        h, w = shape[:2]
        return cv2.getRotationMatrix2D((w / 2, h / 2), angle, 1.0)

    def apply(self, img: np.ndarray, angle: float, **params: Any) -> np.ndarray:
        h, w = img.shape[:2]
        out = cv2.warpAffine(img, self._matrix(img.shape, angle), (w, h), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=self.border_value)
        return out.reshape(img.shape)

    def apply_to_bboxes(self, bboxes: np.ndarray, angle: float, **params: Any) -> np.ndarray:
        shape = params["shape"]
        return _affine_boxes(bboxes, self._matrix(shape, angle), shape, shape)

    def apply_to_keypoints(self, keypoints: np.ndarray, angle: float, **params: Any) -> np.ndarray:
        return _affine_points(keypoints, self._matrix(params["shape"], angle))

    def get_transform_init_args_names(self) -> tuple[str, ...]:
        return ("limit", "border_value")


class ThermalLook(ImageOnlyTransform):
    """Make an RGB frame look like an IR one: grey, optionally inverted (white-hot / black-hot), sensor noise."""

    def __init__(self, invert_probability: float = 0.5, noise_std_range: tuple[float, float] = (0.0, 6.0),
                 blur_probability: float = 0.3, p: float = 0.1):
        super().__init__(p=p)
        self.invert_probability = float(invert_probability)
        self.noise_std_range = (float(noise_std_range[0]), float(noise_std_range[1]))
        self.blur_probability = float(blur_probability)

    def get_params(self) -> dict[str, Any]:
        return {"invert": self.py_random.random() < self.invert_probability,
                "noise_std": self.py_random.uniform(*self.noise_std_range),
                "blur": self.py_random.random() < self.blur_probability,
                "noise_seed": self.py_random.randrange(2 ** 31)}

    def apply(self, img: np.ndarray, invert: bool, noise_std: float, blur: bool, noise_seed: int,
              **params: Any) -> np.ndarray:
        grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 and img.shape[2] == 3 else img.reshape(img.shape[:2])
        g = grey.astype(np.float32)
        if invert:
            g = 255.0 - g
        if noise_std > 0:
            g += np.random.default_rng(noise_seed).normal(0.0, noise_std, g.shape).astype(np.float32)
        if blur:
            g = cv2.GaussianBlur(g, (3, 3), 0)
        out = np.clip(g, 0, 255).astype(img.dtype)
        if img.ndim == 3:
            out = np.repeat(out[..., None], img.shape[2], axis=2)
        return out

    def get_transform_init_args_names(self) -> tuple[str, ...]:
        return ("invert_probability", "noise_std_range", "blur_probability")


# ---------------------------------------------------------------- presets


def aerial_detection(seed: int | None = None) -> A.Compose:
    """Full-frame detector augmentation: flip, any-angle rotation, blur, IR look, downscale.

    No resize: the training job sizes its inputs (RT-DETR resizes to its own input size).
    """
    return A.Compose([
        HorizontalFlipKeypoints(p=0.5),
        AerialRotate(limit=180, p=0.3),
        A.MotionBlur(blur_limit=(3, 7), p=0.2),
        A.RandomBrightnessContrast(p=0.3),
        ThermalLook(p=0.1),
        AerialDownscale(mode="resolution", p=0.3),
    ], bbox_params=bbox_params(), keypoint_params=keypoint_params(), seed=seed, save_applied_params=True)


def aerial_pose(seed: int | None = None, input_size: tuple[int, int] = (192, 256)) -> A.Compose:
    """Top-down pose augmentation (one person per call): flip with identity swap, crop, downscale."""
    return A.Compose([
        HorizontalFlipKeypoints(p=0.5),
        TopDownAffine(input_size=input_size, padding=1.25, scale_range=(0.75, 1.25), rotate_limit=40,
                      shift_limit=0.05, p=1.0),
        AerialDownscale(scale_range=(0.05, 0.20), mode="resolution", p=0.5),
        ThermalLook(p=0.1),
        A.MotionBlur(blur_limit=(3, 5), p=0.1),
    ], bbox_params=bbox_params(), keypoint_params=keypoint_params(), seed=seed, save_applied_params=True)


PRESETS = {"aerial_detection": aerial_detection, "aerial_pose": aerial_pose}
OURS = {c.__name__: c for c in (AerialDownscale, HorizontalFlipKeypoints, TopDownAffine, AerialRotate, ThermalLook)}


def load_preset(name_or_file: str | Path, seed: int | None = None) -> A.Compose:
    """A preset by name, or a YAML file: ``transforms: [{Name: {params}}, ...]``.

    Names are this module's transforms or any albumentations transform (``MotionBlur``).
    """
    if str(name_or_file) in PRESETS:
        return PRESETS[str(name_or_file)](seed=seed)
    from ..utils.io import read_yaml

    data = read_yaml(name_or_file)
    items = data.get("transforms") if isinstance(data, dict) else None
    if not isinstance(items, list) or not items:
        raise FlyposeError(f"{name_or_file}: expected 'transforms: [{{Name: {{params}}}}, ...]' or a preset name "
                           f"({', '.join(PRESETS)})")
    transforms = []
    for i, item in enumerate(items):
        if not isinstance(item, dict) or len(item) != 1:
            raise FlyposeError(f"{name_or_file}: transforms[{i}] must be {{Name: {{params}}}}")
        (name, kwargs), = item.items()
        cls = OURS.get(name) or getattr(A, name, None)
        if cls is None:
            raise FlyposeError(f"{name_or_file}: transforms[{i}]: no transform named {name!r}")
        try:
            transforms.append(cls(**(kwargs or {})))
        except (TypeError, ValueError) as exc:
            raise FlyposeError(f"{name_or_file}: transforms[{i}] {name}: {error_line(exc)}") from None
    return A.Compose(transforms, bbox_params=bbox_params(), keypoint_params=keypoint_params(), seed=seed,
                     save_applied_params=True)


def error_line(exc: Exception) -> str:
    """An albumentations error on one line: its parameter checks raise pydantic errors that span
    many lines with links; each becomes 'field: message'."""
    cause = exc.__cause__ if getattr(exc.__cause__, "errors", None) else exc  # albumentations wraps pydantic's
    errors = getattr(cause, "errors", None)
    if callable(errors):
        try:
            return "; ".join(f"{'.'.join(map(str, e.get('loc', ())))}: {e.get('msg')}" for e in errors())
        except Exception:  # not a pydantic error after all
            pass
    return " ".join(str(exc).split())


# ---------------------------------------------------------------- COCO annotations in and out


@dataclass
class AugmentedSample:
    image: np.ndarray
    annotations: list[dict]
    keypoints_outside: int = 0      # labelled points pushed out of the frame (now v=0)
    boxes_removed: int = 0          # boxes albumentations removed (left the frame entirely)
    applied: list | None = None     # applied params, when the Compose saves them


def apply_to_annotations(transform: A.Compose, image: np.ndarray, annotations: list[dict],
                         box_from_keypoints: bool = False, margin: float = 0.1) -> AugmentedSample:
    """Run `transform` on an image and its COCO annotations; visibility is never raised.

    Each annotation's 17 keypoints (zeros when it has none) are packed person by person. Points
    with v=0 are carried through and come back as (0, 0, 0); labelled points that leave the frame
    become (0, 0, 0) and are counted. With `box_from_keypoints`, a box is rebuilt from the extent
    of the visible keypoints (plus `margin`) wherever two or more remain, else from its corners.
    """
    boxes = [list(map(float, a["bbox"])) for a in annotations]
    kps = np.zeros((len(annotations) * NUM_KEYPOINTS, 3), np.float64)
    for i, a in enumerate(annotations):
        if a.get("keypoints"):
            kps[i * NUM_KEYPOINTS:(i + 1) * NUM_KEYPOINTS] = np.asarray(a["keypoints"], float).reshape(-1, 3)
    out = transform(image=image, bboxes=boxes, **{BBOX_ID_FIELD: list(range(len(boxes)))},
                    keypoints=kps[:, :2], **{VISIBILITY_FIELD: kps[:, 2].tolist()})
    img = out["image"]
    h, w = img.shape[:2]
    pts = np.asarray(out["keypoints"], np.float64).reshape(-1, 2)
    vis = np.asarray(out[VISIBILITY_FIELD], np.float64)
    labelled = vis > 0
    inside = (pts[:, 0] >= 0) & (pts[:, 0] < w) & (pts[:, 1] >= 0) & (pts[:, 1] < h)
    outside = labelled & ~inside
    vis = np.where(outside, 0, vis)
    pts[vis == 0] = 0.0
    new_boxes = {int(i): b for i, b in zip(out[BBOX_ID_FIELD], out["bboxes"])}
    anns = []
    for i, a in enumerate(annotations):
        if i not in new_boxes:
            continue
        box = [float(v) for v in new_boxes[i]]
        ann = {**a, "bbox": box}
        if a.get("keypoints"):
            block = slice(i * NUM_KEYPOINTS, (i + 1) * NUM_KEYPOINTS)
            kp = np.concatenate([pts[block], vis[block, None]], axis=1)
            ann["keypoints"] = [float(v) for v in kp.ravel()]
            ann["num_keypoints"] = int(num_keypoints(kp[None])[0])
            if box_from_keypoints and ann["num_keypoints"] >= 2:
                ann["bbox"] = keypoints_to_box(kp[None], margin, w, h)[0].tolist()
        ann["area"] = ann["bbox"][2] * ann["bbox"][3]
        anns.append(ann)
    return AugmentedSample(image=img, annotations=anns, keypoints_outside=int(outside.sum()),
                           boxes_removed=len(annotations) - len(anns), applied=out.get("applied_transforms"))
