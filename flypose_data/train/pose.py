"""`flypose-data train pose CONFIG.yaml`: ViTPose top-down on a build's pose sets, through the
shared loop (`train.loop`), evaluated per epoch with this project's keypoint evaluator.

HF transformers' VitPoseForPoseEstimation has no training path, no target encoder and no
augmentation; this module supplies them.

The crop convention (one for training, evaluation and prediction): `augment.top_down_matrix` with
`udp=True`: the box, widened to the 192:256 aspect and times `padding` (1.25, the official
recipe; the released FlyPose model runs with 1.1), spans the crop's w - 1 pixel steps and its
centre lands on the crop's middle pixel centre; pixels are RGB on 0-1 with ImageNet mean/std.
Heatmaps are 48x64 (stride 4) with heatmap = crop * (48 - 1) / (192 - 1) per axis (UDP), so a
mirrored crop gives exactly mirrored heatmaps (the flip test averages them). Targets are
Gaussians of sigma 2 at each keypoint; a keypoint's target weight is 1 where v > 0 and it lies in
the heatmap, else 0. Decoding: the peak, refined to sub-pixel by a 3-point fit of the log-heatmap
per axis (exact for a Gaussian), through the inverse warp back to the image.

The loss is 0.5 x the mean of weight x (prediction - target)^2 (mmpose's KeypointMSELoss with
target weights). A person's score is its box score times the mean of its keypoint scores (peak
values) above `keypoint_threshold` (0.2), as mmpose; OKS-NMS (`nms_oks`, 0.9) per image before
scoring.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.built_set import BuiltSet, image_path, load_with_images, read_image
from ..core.keypoints import NUM_KEYPOINTS, OKS_SIGMAS, flip_permutation
from ..utils.errors import FlyposeError
from ..utils.io import read_json, write_json
from ..utils.schema import read_checked_yaml
from .loop import TrainConfig, TrainResult, run_training
from .scoring import EvalSpec, eval_spec

INPUT_SIZE = (192, 256)       # crop (w, h)
HEATMAP_SIZE = (48, 64)       # (w, h)
MEAN = np.array([0.485, 0.456, 0.406], np.float32)
STD = np.array([0.229, 0.224, 0.225], np.float32)
UPPER_BODY = tuple(range(0, 11))  # nose, eyes, ears, shoulders, elbows, wrists (mmpose's half-body split)
POSE_SIZES = {"tiny": (64, 2, 2), "s": (384, 12, 12), "b": (768, 12, 12), "l": (1024, 24, 16), "h": (1280, 32, 16)}


# ---------------------------------------------------------------- targets and decoding


def heatmap_scale(input_size: tuple[int, int] = INPUT_SIZE, heatmap_size: tuple[int, int] = HEATMAP_SIZE) -> np.ndarray:
    """(sx, sy): crop coordinates to heatmap coordinates (UDP)."""
    return np.array([(heatmap_size[0] - 1) / (input_size[0] - 1), (heatmap_size[1] - 1) / (input_size[1] - 1)])


def encode_heatmaps(keypoints: np.ndarray, heatmap_size: tuple[int, int] = HEATMAP_SIZE,
                    sigma: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian targets [K, H, W] and weights [K] for keypoints [K, 3] in heatmap coordinates."""
    w, h = heatmap_size
    xs, ys = np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32)
    k = len(keypoints)
    targets = np.zeros((k, h, w), np.float32)
    weights = np.zeros(k, np.float32)
    for j, (x, y, v) in enumerate(keypoints):
        if v <= 0 or not (0 <= x <= w - 1 and 0 <= y <= h - 1):
            continue
        gx = np.exp(-((xs - x) ** 2) / (2 * sigma ** 2))
        gy = np.exp(-((ys - y) ** 2) / (2 * sigma ** 2))
        targets[j] = gy[:, None] * gx[None, :]
        weights[j] = 1.0
    return targets, weights


def decode_heatmaps(heatmaps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints [K, 2] in heatmap coordinates and scores [K] (peak values) from [K, H, W]."""
    k, h, w = heatmaps.shape
    flat = heatmaps.reshape(k, -1)
    idx = flat.argmax(1)
    scores = flat[np.arange(k), idx]
    ys, xs = np.divmod(idx, w)
    out = np.stack([xs, ys], 1).astype(np.float64)
    for j in range(k):
        x, y = int(xs[j]), int(ys[j])
        row, col = heatmaps[j, y], heatmaps[j, :, x]
        out[j, 0] += _refine(row, x)
        out[j, 1] += _refine(col, y)
    return out, scores.astype(np.float64)


def decode_heatmap_batch(heatmaps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """decode_heatmaps of every crop of a batch ([N, K, H, W] -> [N, K, 2] points, [N, K] scores),
    the same numbers: the peaks and the three pixels of each refinement gathered for the whole
    batch, each logarithm taken by math.log as _refine takes it (numpy's log may differ in the
    last bit), the arithmetic in _refine's order."""
    n, k, h, w = heatmaps.shape
    flat = heatmaps.reshape(n, k, -1)
    idx = flat.argmax(-1)
    scores = np.take_along_axis(flat, idx[..., None], -1)[..., 0]
    ys, xs = np.divmod(idx, w)
    rows = np.arange(n)[:, None], np.arange(k)[None, :]
    # along x: the peak's row; along y: its column (`line[j]` of _refine, for j = a, a + 1, a + 2)
    dx = _refine_batch(lambda j: heatmaps[rows[0], rows[1], ys, j], xs, w)
    dy = _refine_batch(lambda j: heatmaps[rows[0], rows[1], j, xs], ys, h)
    out = np.stack([xs + dx, ys + dy], -1).astype(np.float64)
    return out, scores.astype(np.float64)


def _refine_batch(line_at, i: np.ndarray, length: int) -> np.ndarray:
    """_refine at every peak: `line_at(j)` gives the line's values at indices j (one per peak)."""
    if length < 3:
        return np.zeros(i.shape)
    a = np.clip(i - 1, 0, length - 3)
    y0, y1, y2 = line_at(a), line_at(a + 1), line_at(a + 2)
    out = np.zeros(i.shape)
    positive = (y0 > 0) & (y1 > 0) & (y2 > 0)
    inner = (i > 0) & (i < length - 1)
    near = np.clip(i, 1, length - 2)  # in range for the edge peaks too; used only where inner
    quarter = 0.25 * np.sign(line_at(near + 1) - line_at(near - 1)).astype(np.float64)
    out[inner] = quarter[inner]
    where = np.nonzero(positive)
    offsets = []
    for v0, v1, v2, first, peak in zip(y0[where].tolist(), y1[where].tolist(), y2[where].tolist(),
                                       a[where].tolist(), i[where].tolist()):
        l0, l1, l2 = math.log(v0), math.log(v1), math.log(v2)
        denom = l0 - 2 * l1 + l2
        offsets.append(min(max(first + 1 + 0.5 * (l0 - l2) / denom - peak, -0.5), 0.5) if denom < 0 else None)
    parabola = np.array([o is not None for o in offsets], bool)
    if parabola.any():
        out[tuple(w[parabola] for w in where)] = [o for o in offsets if o is not None]
    return out


def _refine(line: np.ndarray, i: int) -> float:
    """Sub-pixel offset of a peak at `i`: the vertex of the parabola through the log values of
    three neighbouring pixels (i-1, i, i+1; at an edge the three nearest), which is exact for a
    Gaussian; where the values are not positive, a quarter pixel towards the higher neighbour
    (the classic rule). Clipped to half a pixel."""
    n = len(line)
    if n < 3:
        return 0.0
    a = min(max(i - 1, 0), n - 3)  # first of the three pixels
    y0, y1, y2 = line[a], line[a + 1], line[a + 2]
    if y0 > 0 and y1 > 0 and y2 > 0:
        l0, l1, l2 = math.log(y0), math.log(y1), math.log(y2)
        denom = l0 - 2 * l1 + l2
        if denom < 0:
            vertex = a + 1 + 0.5 * (l0 - l2) / denom
            return float(np.clip(vertex - i, -0.5, 0.5))
    if 0 < i < n - 1:
        return 0.25 * float(np.sign(line[i + 1] - line[i - 1]))
    return 0.0


def flip_back(heatmaps: np.ndarray) -> np.ndarray:
    """Heatmaps of a mirrored crop, mirrored back with left and right swapped ([..., K, H, W])."""
    return heatmaps[..., flip_permutation(), :, ::-1]


def crop_matrix(bbox, padding: float, input_size: tuple[int, int] = INPUT_SIZE) -> np.ndarray:
    from ..augment.transforms import top_down_matrix

    return top_down_matrix(bbox, input_size, padding, udp=True)


def to_image(points_hm: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Heatmap coordinates back to the image through the crop's inverse warp."""
    from ..augment.transforms import invert_points

    return invert_points(points_hm / heatmap_scale(), matrix)


# (v / 255 - mean) / std in float32 for every uint8 value v, per RGB channel ([3, 256]): a crop is
# normalised by one lookup per value instead of three float passes (the same float32 values as
# that arithmetic: tests/test_pose_loader.py)
NORMALISED = ((np.arange(256, dtype=np.float32)[:, None] / 255.0 - MEAN) / STD).T.copy()


def normalise(crop_rgb: np.ndarray) -> np.ndarray:
    """[..., H, W, 3] uint8 RGB -> [..., 3, H, W] float32 (C-contiguous), ImageNet mean/std."""
    return _normalised(crop_rgb, (0, 1, 2))


def normalise_bgr(crop_bgr: np.ndarray) -> np.ndarray:
    """normalise() of a BGR crop turned to RGB, read from its channels without that copy."""
    return _normalised(crop_bgr, (2, 1, 0))


def _normalised(pixels: np.ndarray, channels: tuple[int, int, int]) -> np.ndarray:
    out = np.empty(pixels.shape[:-3] + (3,) + pixels.shape[-3:-1], np.float32)
    for c, src in enumerate(channels):
        # mode="clip": uint8 indices are always in range, and numpy then writes `out` unbuffered
        np.take(NORMALISED[c], pixels[..., src], out=out[..., c, :, :], mode="clip")
    return out


# ---------------------------------------------------------------- data


def _persons(persons) -> list[tuple[int, int]]:
    """(image row, annotation row) of each non-crowd person with a labelled keypoint."""
    out = []
    for r, a in enumerate(persons.annotation_records):
        if a.get("iscrowd") or not persons.has_keypoints[r] or persons.image_index[r] < 0:
            continue
        if any(v > 0 for v in a["keypoints"][2::3]):
            out.append((int(persons.image_index[r]), r))
    return out


class PoseDataset:
    """`dataset[i]` -> {"pixel_values" [3, 256, 192], "targets" [17, 64, 48], "weights" [17]} for
    the i-th person; augmentation seeded per (seed, epoch, index). `frame_cache` decoded frames are
    kept (per loader worker): persons of one frame visited one after another decode it once
    (FrameGroupedSampler orders an epoch so)."""

    def __init__(self, data, *, images_root=None, padding: float = 1.25, augment: bool = True,
                 downscale: tuple[float, float] | None = (0.05, 0.20), downscale_mode: str = "resolution",
                 downscale_p: float = 0.5, scale_range: tuple[float, float] = (0.5, 1.5), rotate_limit: float = 40.0,
                 shift_limit: float = 0.16, half_body_p: float = 0.3, sigma: float = 2.0, seed: int = 0,
                 frame_cache: int = 2, region_decode: bool | None = None):
        self.persons, self.images = load_with_images(data, images_root)
        self.samples = _persons(self.persons)
        self.frame_cache = max(0, int(frame_cache))
        self._frames: dict[str, np.ndarray] = {}  # file name -> BGR frame, the last used last
        # None: decode only a person's window of a JPEG where libturbojpeg 3 is found
        # (utils.jpeg_region), the whole frame otherwise; True: it must be found; False: never
        self.region_decode = region_decode
        self._last_file: str | None = None
        self.padding, self.sigma, self.seed, self.epoch = padding, sigma, seed, 0
        self.augment, self.half_body_p = augment, half_body_p
        self._transform_args = dict(downscale=downscale, downscale_mode=downscale_mode, downscale_p=downscale_p,
                                    scale_range=scale_range, rotate_limit=rotate_limit, shift_limit=shift_limit)
        self._transform = None

    def __len__(self) -> int:
        return len(self.samples)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def transform(self):
        import albumentations as A

        from ..augment.transforms import AerialDownscale, HorizontalFlipKeypoints, TopDownAffine, bbox_params, keypoint_params

        if self._transform is None:
            a = self._transform_args
            steps = []
            if self.augment:
                steps.append(HorizontalFlipKeypoints(p=0.5))
            steps.append(TopDownAffine(input_size=INPUT_SIZE, padding=self.padding,
                                       scale_range=a["scale_range"] if self.augment else (1.0, 1.0),
                                       rotate_limit=a["rotate_limit"] if self.augment else 0.0,
                                       shift_limit=a["shift_limit"] if self.augment else 0.0, udp=True, p=1.0))
            if self.augment and a["downscale"]:
                steps.append(AerialDownscale(scale_range=tuple(a["downscale"]), mode=a["downscale_mode"],
                                             p=a["downscale_p"]))
            self._transform = A.Compose(steps, bbox_params=bbox_params(), keypoint_params=keypoint_params(),
                                        save_applied_params=True)
        return self._transform

    def crop(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """The augmented crop (RGB uint8 [256, 192, 3]) and its keypoints [17, 3] in crop coordinates.

        The Compose runs on a stand-in of the frame's shape (augment.shape_only): it draws the
        params and moves the keypoints as it would on the frame, and the pixels are made here
        from the window of the BGR frame the crop samples (flipped, warped, downscaled, then
        turned to RGB): the same bytes as the Compose on the whole RGB frame, without reversing
        the channels of, or mirroring, a whole 1920x1080 frame for one person."""
        crop_bgr, keypoints = self.crop_bgr(index)
        return np.ascontiguousarray(crop_bgr[:, :, ::-1]), keypoints  # to RGB: every step works per channel

    def crop_bgr(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """`crop` before its channels are turned to RGB (the item normalises it straight from BGR).

        A person whose frame is neither cached nor the one just read (an epoch's shuffled order)
        is cropped from a decode of its window only, where the region decoder reads the file as
        OpenCV would; otherwise the whole frame is decoded (and kept: the frame-grouped order
        decodes each frame once)."""
        from ..augment.transforms import shape_only

        file_name, ann = self._sample(index)
        region = self._region_source(file_name)
        if region is not None:
            decoder, data, (w, h) = region
            out = self._apply(shape_only((h, w, 3)), ann)
            pixels = self._pixels((h, w, 3), lambda x0, y0, x1, y1: decoder.window(data, x0, y0, x1, y1), out.applied)
            if pixels is not None:
                return pixels, _keypoints_of(out)
            # the decoder stopped inside the file: the whole frame, with the Compose seeded afresh
            # (its draw above advanced the seed), so the crop is the one a whole-frame run makes
            file_name, ann = self._sample(index)
        frame = self._frame(file_name)  # BGR, never written to
        out = self._apply(shape_only(frame.shape), ann)
        return self._pixels(frame.shape, lambda x0, y0, x1, y1: frame[y0:y1, x0:x1], out.applied), _keypoints_of(out)

    def _region_source(self, file_name: str):
        """(decoder, the file's bytes, (w, h)) when this person's window is to be decoded alone, else None."""
        from ..utils.images import is_truncated
        from ..utils.jpeg_region import region_decoder

        last, self._last_file = self._last_file, file_name
        if self.region_decode is False or file_name in self._frames or file_name == last:
            return None
        decoder = region_decoder()
        if decoder is None:
            if self.region_decode:
                raise FlyposeError("region_decode=True: no libturbojpeg 3 found (set FLYPOSE_TURBOJPEG to one, or "
                                   "pip install flypose-data[fastjpeg]); region_decode=None decodes whole frames then")
            return None
        try:
            data = image_path(self.images, file_name).read_bytes()
        except (OSError, FlyposeError):
            return None  # the whole-frame path reads it again and says what is wrong
        size = None if is_truncated(data) else decoder.size(data)
        return None if size is None else (decoder, data, size)

    def crop_whole_frame(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """`crop` the usual albumentations way: the whole frame turned to RGB, the Compose run on it.
        The same results; the reference `crop` is tested against, and the benchmark's baseline."""
        file_name, ann = self._sample(index)
        out = self._apply(np.ascontiguousarray(read_image(self.images, file_name)[:, :, ::-1]), ann)
        return out.image, _keypoints_of(out)

    def _frame(self, file_name: str) -> np.ndarray:
        frame = self._frames.pop(file_name, None)
        if frame is None:
            frame = read_image(self.images, file_name)
        if self.frame_cache:
            self._frames[file_name] = frame
            while len(self._frames) > self.frame_cache:
                self._frames.pop(next(iter(self._frames)))
        return frame

    def _sample(self, index: int) -> tuple[str, dict]:
        """The frame and the person of `index`, its box the half-body box where the draw says so;
        the Compose seeded for (seed, epoch, index)."""
        k, r = self.samples[index]
        ann = dict(self.persons.annotation_records[r])
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, self.epoch, index]))
        if self.augment and rng.random() < self.half_body_p:
            ann["bbox"] = _half_body_box(np.asarray(ann["keypoints"], float).reshape(-1, 3), rng) or ann["bbox"]
        self.transform().set_random_seed(int(rng.integers(2 ** 31)))
        return self.persons.image_records[k]["file_name"], ann

    def _apply(self, image: np.ndarray, ann: dict):
        from ..augment.transforms import apply_to_annotations

        return apply_to_annotations(self.transform(), image, [ann])

    def _pixels(self, shape: tuple[int, ...], part_of, applied: list) -> np.ndarray | None:
        """The crop's BGR pixels from the params the Compose applied (in its order: flip, affine,
        downscale), reading the frame of `shape` through `part_of(x0, y0, x1, y1)` (its pixels
        [y0:y1, x0:x1], or None: then so is the crop): a new array, never a view of the frame."""
        steps = {type(t).__name__: t for t in self.transform().transforms}
        done = dict(applied)
        affine, matrix = steps["TopDownAffine"], done["TopDownAffine"]["matrix"]
        box = affine.window(shape, matrix)
        if box is None:
            crop = affine.beyond_frame(shape, np.uint8)
        else:
            x0, y0, x1, y1 = box  # of the frame as the crop sees it: mirrored when flipped
            flipped = "HorizontalFlipKeypoints" in done
            w = shape[1]
            part = part_of(w - x1, y0, w - x0, y1) if flipped else part_of(x0, y0, x1, y1)
            if part is None:
                return None
            crop = affine.apply_part(part[:, ::-1] if flipped else part, matrix, x0, y0)
        if "AerialDownscale" in done:
            crop = steps["AerialDownscale"].apply(crop, **done["AerialDownscale"])
        return crop

    def __getitem__(self, index: int) -> dict[str, Any]:
        import torch

        crop, kps = self.crop_bgr(index)
        hm = kps.copy()
        hm[:, :2] *= heatmap_scale()
        targets, weights = encode_heatmaps(hm, HEATMAP_SIZE, self.sigma)
        return {"pixel_values": torch.from_numpy(normalise_bgr(crop)), "targets": torch.from_numpy(targets),
                "weights": torch.from_numpy(weights)}


class FrameGroupedSampler:
    """An epoch's order for a DataLoader (`sampler=`): the frames shuffled, and each frame's persons
    shuffled and visited one after another, so a loader worker decodes each frame once for all
    its persons (PoseDataset's frame cache) instead of once per person. Every person once per
    epoch, as with shuffle=True; a batch then holds the persons of a few frames, not of 32.
    Seeded by (seed, epoch): `set_epoch` as the dataset's."""

    def __init__(self, dataset: PoseDataset, seed: int = 0):
        self.seed, self.epoch = seed, 0
        by_frame: dict[int, list[int]] = {}
        for i, (k, _) in enumerate(dataset.samples):
            by_frame.setdefault(k, []).append(i)
        self.groups = list(by_frame.values())
        self.n = len(dataset.samples)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, self.epoch, 7]))
        for g in rng.permutation(len(self.groups)).tolist():
            yield from (self.groups[g][j] for j in rng.permutation(len(self.groups[g])).tolist())


def _keypoints_of(out) -> np.ndarray:
    """The person's 17 keypoints from apply_to_annotations' result (zeros where it left the crop)."""
    if not out.annotations:
        return np.zeros((NUM_KEYPOINTS, 3))
    return np.asarray(out.annotations[0]["keypoints"], np.float64).reshape(-1, 3)


def _half_body_box(kps: np.ndarray, rng: np.random.Generator) -> list[float] | None:
    """mmpose's half-body box: with 8 or more labelled points, the upper or the lower body's
    labelled points, their box widened 1.5x; None when there are too few."""
    labelled = kps[:, 2] > 0
    if labelled.sum() < 8:
        return None
    upper = np.zeros(len(kps), bool)
    upper[list(UPPER_BODY)] = True
    part = labelled & (upper if rng.random() < 0.5 else ~upper)
    if part.sum() < 2:
        part = labelled & ~part if (labelled & ~part).sum() >= 2 else labelled
    pts = kps[part, :2]
    x0, y0 = pts.min(0)
    x1, y1 = pts.max(0)
    w, h = max(x1 - x0, 1.0) * 1.5, max(y1 - y0, 1.0) * 1.5
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return [float(cx - w / 2), float(cy - h / 2), float(w), float(h)]


def collate(batch: list[dict]) -> dict[str, Any]:
    import torch

    return {k: torch.stack([b[k] for b in batch]) for k in ("pixel_values", "targets", "weights")}


def heatmap_loss(pred, targets, weights):
    """0.5 * mean(weight * (pred - target)^2), weights per keypoint (mmpose's KeypointMSELoss)."""
    return 0.5 * (((pred - targets) ** 2) * weights[:, :, None, None]).mean()


# ---------------------------------------------------------------- model


def pose_config(size: str):
    from transformers import VitPoseBackboneConfig, VitPoseConfig

    if size not in POSE_SIZES:
        raise FlyposeError(f"model size {size!r}: choose one of {', '.join(POSE_SIZES)}, or give 'checkpoint: DIR'")
    hidden, layers, heads = POSE_SIZES[size]
    # explicit: a bare VitPoseConfig takes layer 4 of 12 and 2 labels (shared/notes/training.md)
    backbone = VitPoseBackboneConfig(image_size=[INPUT_SIZE[1], INPUT_SIZE[0]], patch_size=[16, 16], hidden_size=hidden,
                                     num_hidden_layers=layers, num_attention_heads=heads, out_indices=[layers])
    return VitPoseConfig(backbone_config=backbone, num_labels=NUM_KEYPOINTS, use_simple_decoder=False)


def build_pose_model(size: str | None = "s", checkpoint: str | Path | None = None):
    from transformers import VitPoseForPoseEstimation

    if checkpoint is not None:
        from .models import from_local

        return from_local(VitPoseForPoseEstimation, checkpoint)
    return VitPoseForPoseEstimation(pose_config(size or "s"))


def layer_decay_groups(model, lr: float, weight_decay: float, layer_decay: float) -> list[dict]:
    """AdamW groups with layer-wise decay: layer i of L gets lr * decay^(L + 1 - i) (embeddings 0,
    the head L + 1); no weight decay on norms, biases and position embeddings."""
    layers = model.config.backbone_config.num_hidden_layers
    groups: dict[tuple[int, bool], list] = {}
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        if name.startswith("backbone.embeddings"):
            layer = 0
        elif name.startswith("backbone.encoder.layer."):
            layer = int(name.split(".")[3]) + 1
        else:
            layer = layers + 1
        no_decay = p.ndim <= 1 or "norm" in name or name.endswith(".bias") or "position_embeddings" in name
        groups.setdefault((layer, no_decay), []).append(p)
    return [{"params": ps, "lr": lr * layer_decay ** (layers + 1 - layer), "weight_decay": 0.0 if nd else weight_decay,
             "name": f"layer{layer}{'/no_decay' if nd else ''}"} for (layer, nd), ps in sorted(groups.items())]


# ---------------------------------------------------------------- prediction and evaluation


def predict_poses(model, data, boxes: list[dict] | None = None, *, images_root=None, padding: float = 1.25,
                  flip_test: bool = True, keypoint_threshold: float = 0.2, nms_oks: float | None = 0.9,
                  batch_size: int = 16, images=None) -> list[dict]:
    """COCO keypoint results: one per box (the ground truth's non-crowd persons when `boxes` is
    None, score 1; else COCO box results, their score), OKS-NMS per image. `data` with `images`
    (a PersonSet and its image locator, loaded once) skips loading it again."""
    import torch

    persons, images = (data, images) if images is not None else load_with_images(data, images_root)
    by_id = {im["id"]: im for im in persons.image_records}
    cat_id = next((c["id"] for c in persons.header.get("categories") or [] if c.get("name") == "person"), 1)
    if boxes is None:
        boxes = [{"image_id": a["image_id"], "bbox": a["bbox"], "score": 1.0} for a in persons.annotation_records
                 if not a.get("iscrowd") and a["image_id"] in by_id]
    device = next(model.parameters()).device
    model.eval()
    results: list[dict] = []
    order = sorted(range(len(boxes)), key=lambda i: boxes[i]["image_id"])
    cache: dict[int, np.ndarray] = {}
    for start in range(0, len(order), batch_size):
        chunk = [boxes[i] for i in order[start:start + batch_size]]
        crops, matrices = [], []
        for b in chunk:
            img = cache.get(b["image_id"])
            if img is None:
                cache.clear()
                img = cache[b["image_id"]] = read_image(images, by_id[b["image_id"]]["file_name"])[:, :, ::-1]
            m = crop_matrix(b["bbox"], padding)
            crops.append(_warp(img, m))
            matrices.append(m)
        x = torch.from_numpy(np.stack([normalise(c) for c in crops])).to(device)
        with torch.no_grad():
            hm = model(pixel_values=x).heatmaps.float().cpu().numpy()
            if flip_test:
                flipped = model(pixel_values=torch.flip(x, dims=[3])).heatmaps.float().cpu().numpy()
                hm = (hm + flip_back(flipped)) / 2
        for b, m, h in zip(chunk, matrices, hm):
            pts, scores = decode_heatmaps(h)
            xy = to_image(pts, m)
            confident = scores[scores > keypoint_threshold]
            score = float(b.get("score", 1.0)) * (float(confident.mean()) if len(confident) else 0.0)
            kps = np.concatenate([xy, scores[:, None]], 1).ravel()
            results.append({"image_id": b["image_id"], "category_id": cat_id,
                            "keypoints": [round(float(v), 3) for v in kps], "score": round(score, 6),
                            "bbox": [round(float(v), 2) for v in b["bbox"]]})
    return oks_nms(results, nms_oks) if nms_oks else results


def _warp(img: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.warpAffine(np.ascontiguousarray(img), matrix, INPUT_SIZE, flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def oks_nms(results: list[dict], threshold: float) -> list[dict]:
    """Per image, greedy by score: drop a result whose OKS with a kept one exceeds `threshold`
    (mmpose's oks_nms; areas from the boxes, every keypoint counted)."""
    var = (2 * np.asarray(OKS_SIGMAS)) ** 2
    by_image: dict[int, list[dict]] = {}
    for r in results:
        by_image.setdefault(r["image_id"], []).append(r)
    kept: list[dict] = []
    for rs in by_image.values():
        rs = sorted(rs, key=lambda r: -r["score"])
        pts = np.asarray([r["keypoints"] for r in rs], np.float64).reshape(len(rs), -1, 3)[:, :, :2]
        areas = np.asarray([r["bbox"][2] * r["bbox"][3] for r in rs], np.float64)
        alive = np.ones(len(rs), bool)
        for i in range(len(rs)):
            if not alive[i]:
                continue
            kept.append(rs[i])
            d2 = ((pts[i + 1:] - pts[i]) ** 2).sum(-1)
            e = d2 / var / ((areas[i] + areas[i + 1:])[:, None] / 2 + np.spacing(1)) / 2
            oks = np.exp(-e).mean(1)
            alive[i + 1:] &= oks <= threshold
    return kept


@dataclass
class PoseEvalSpec(EvalSpec):
    """An evaluation set, scored on its ground-truth boxes and, with `detections` (COCO box
    results) or a `detector` checkpoint ({checkpoint, input_size, resize}), on detected boxes."""

    detections: Path | None = None
    detector: dict | None = None
    det_score_threshold: float = 0.0


# ViTPose-S 256x192 (ViTAE-Transformer/ViTPose ViTPose_small_coco_256x192.py; mmpose 1.x
# td-hm_ViTPose-small_8xb64-210e_coco-256x192.py): AdamW 5e-4, weight decay 0.1, grad clip 1.0,
# 500 linear warm-up steps, steps at epochs 170 and 200 (x 0.1).
POSE_RECIPE = {"lr": 5e-4, "weight_decay": 0.1, "clip_grad_norm": 1.0, "warmup_steps": 500,
               "lr_milestones": [170, 200], "lr_gamma": 0.1}


@dataclass
class PoseConfig(TrainConfig):
    """A pose training config (schemas/train-pose.schema.json)."""

    eval: list[PoseEvalSpec] = field(default_factory=list)
    model_size: str | None = "s"
    augment: str | None = "standard"
    padding: float = 1.25
    sigma: float = 2.0
    downscale: tuple[float, float] | None = (0.05, 0.20)
    downscale_mode: str = "resolution"
    downscale_p: float = 0.5
    scale_range: tuple[float, float] = (0.5, 1.5)
    rotate_limit: float = 40.0
    shift_limit: float = 0.16
    half_body_p: float = 0.3
    layer_decay: float = 0.8       # ViTPose-S in both ViTPose's repository and mmpose 1.x
    flip_test: bool = True
    keypoint_threshold: float = 0.2
    nms_oks: float | None = 0.9
    name: str = "pose"

    @classmethod
    def load(cls, path: str | Path) -> "PoseConfig":
        path = Path(path)
        data = read_checked_yaml(path, "train-pose")
        base = path.resolve().parent
        # the optimiser keys a config leaves out are the ViTPose-S 256x192 recipe's, not the detector's
        common = TrainConfig.common({**POSE_RECIPE, **data, "augment": None}, path, None, False)
        common["model_size"] = common["model_size"] or "s"
        own = {k: data[k] for k in ("padding", "sigma", "downscale_mode", "downscale_p", "rotate_limit",
                                    "shift_limit", "half_body_p", "layer_decay", "flip_test", "keypoint_threshold",
                                    "nms_oks") if k in data}
        for k in ("downscale", "scale_range"):
            if k in data:
                own[k] = tuple(data[k]) if data[k] else None
        evals = []
        for entry in data.get("eval", []):
            e = entry if isinstance(entry, dict) else {}
            evals.append(eval_spec(
                entry, base, PoseEvalSpec,
                detections=(base / e["detections"]).resolve() if e.get("detections") else None,
                detector={**e["detector"], "checkpoint": (base / e["detector"]["checkpoint"]).resolve()}
                if e.get("detector") else None, det_score_threshold=e.get("det_score_threshold", 0.0)))
        return cls(**{**common, "augment": data.get("augment", "standard")}, eval=evals, **own)



class PoseTask:
    def __init__(self, cfg: PoseConfig):
        self.cfg = cfg
        self.eval_sets: dict[str, tuple[Any, Path, Path | None]] = {}

    @property
    def has_eval(self) -> bool:
        return bool(self.cfg.eval)

    def inference_contract(self) -> dict:
        from .contract import pose_contract

        return pose_contract(self.cfg.padding)

    model_type = "vitpose"

    def eval_images(self) -> list[tuple[str, Any, Any]]:
        return [(key, persons, images) for key, (persons, images) in self.loaded.items()]

    def check_eval_sets(self) -> None:
        """Each evaluation set opened and read once (not every epoch), and its boxes found."""
        self.eval_sets = {e.key: e.open(self.cfg.build) for e in self.cfg.eval}
        self.loaded = {key: load_with_images(data, images_root) for key, (data, _, images_root) in self.eval_sets.items()}
        self.detections: dict[str, list[dict]] = {}
        for e in self.cfg.eval:
            if e.detections is not None:
                if not e.detections.is_file():
                    raise FlyposeError(f"{self.cfg.path}: detections {e.detections} of set {e.name!r} not found")
                from ..quality.evaluate import check_results

                # eval's own check of a results list (a COCO dataset given instead is named as such),
                # against this set's images, before the first step rather than at the first evaluation
                persons = self.loaded[e.key][0]
                self.detections[e.key] = check_results(
                    read_json(e.detections), set(persons.image_ids.tolist()),
                    {c["id"] for c in persons.header.get("categories") or [{"id": 1}]}, "bbox", NUM_KEYPOINTS,
                    source=f"{self.cfg.path}: detections {e.detections} of set {e.name!r}", owned=True)
            elif e.detector is not None:  # the boxes of a trained detector, predicted once
                from .detector import predict_set
                from .models import build_detector

                size = e.detector.get("input_size", 1280)
                data, _, images_root = self.eval_sets[e.key]
                self.detections[e.key] = predict_set(
                    build_detector(checkpoint=e.detector["checkpoint"]), data,
                    (size, size) if isinstance(size, int) else tuple(size), e.detector.get("resize", "plain"),
                    images_root=images_root)

    def build_model(self, checkpoint: Path | None):
        return build_pose_model(self.cfg.model_size, checkpoint)

    def train_dataset(self):
        c = self.cfg
        return PoseDataset(BuiltSet(c.build, c.train), padding=c.padding, augment=c.augment not in (None, "none"),
                           downscale=c.downscale, downscale_mode=c.downscale_mode, downscale_p=c.downscale_p,
                           scale_range=c.scale_range, rotate_limit=c.rotate_limit, shift_limit=c.shift_limit,
                           half_body_p=c.half_body_p, sigma=c.sigma, seed=c.seed)

    def collate(self, batch: list) -> Any:
        return collate(batch)

    def loss(self, model, batch):
        pred = model(pixel_values=batch["pixel_values"]).heatmaps
        loss = heatmap_loss(pred, batch["targets"], batch["weights"])
        return loss, {"loss_heatmap": loss}

    def parameter_groups(self, model) -> list[dict]:
        return layer_decay_groups(model, self.cfg.lr, self.cfg.weight_decay, self.cfg.layer_decay)

    def evaluate(self, model, folder: Path) -> tuple[float | None, dict[str, Any]]:
        from .scoring import score_runs

        if not self.cfg.eval:
            raise FlyposeError(f"{self.cfg.path}: no 'eval' sets to evaluate on")
        c = self.cfg
        runs = []
        for spec in c.eval:
            _, gt_file, _ = self.eval_sets[spec.key]
            persons, images = self.loaded[spec.key]
            kw = dict(images=images, padding=c.padding, flip_test=c.flip_test,
                      keypoint_threshold=c.keypoint_threshold, nms_oks=c.nms_oks, batch_size=c.batch_size)
            runs.append((f"{spec.key}-gt-boxes", f"{spec.name} (GT boxes)", spec.average, gt_file,
                         predict_poses(model, persons, None, **kw)))
            if spec.key in self.detections:
                dets = [d for d in self.detections[spec.key] if d.get("score", 0) >= spec.det_score_threshold]
                runs.append((f"{spec.key}-det-boxes", f"{spec.name} (detected boxes)", spec.average, gt_file,
                             predict_poses(model, persons, dets, **kw)))
        table, results = score_runs(folder, f"{c.name} ({folder.name})", "keypoints", runs, max_dets=None)
        per_keypoint = {key: r.per_keypoint for key, r in results.items()}
        write_json(folder / "per_keypoint.json", per_keypoint, indent=True)
        return table.average.get("AP"), {"eval": {**table.to_dict(), "per_keypoint": per_keypoint},
                                         "table": folder / "table.md"}


def train_pose(config: PoseConfig | str | Path, resume: bool = False, progress: bool = False,
               eval_only: bool = False) -> TrainResult:
    cfg = config if isinstance(config, PoseConfig) else PoseConfig.load(config)
    return run_training(PoseTask(cfg), resume=resume, progress=progress, eval_only=eval_only)

