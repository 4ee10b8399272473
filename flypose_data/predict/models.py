"""The detector and pose backends of `predict`: a checkpoint folder from `train` (torch) or an ONNX
file (onnxruntime only: a user with the released FlyPose ONNX files needs no torch).

Contracts (shared/notes/flypose-public.md; `export onnx` writes the same):
- detector ONNX: inputs `images` float32 [1, 3, H, W], the whole frame plain-resized to the model's
  input, in OpenCV's BGR order, values / 255, no mean/std, and `orig_target_sizes` int64
  [[orig_w, orig_h]]; outputs `labels` [1, Q] (person 0), `boxes` [1, Q, 4] xyxy in original
  pixels, `scores` [1, Q]. (A checkpoint trained here takes RGB: the exported graph flips the
  channels itself, so both kinds are fed BGR alike.)
- pose ONNX: one input float32 [N, 3, 256, 192], RGB with ImageNet mean/std (the released
  model's 0-255 mean/std are the same numbers x 255); one output, heatmaps [N, 17, 64, 48]. The
  crop and the decoding are `train.pose`'s (one convention for training, evaluation and here);
  the released model runs with padding 1.1, the default of `predict`.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np

from ..utils.errors import FlyposeError, extra_hint


def session_options():
    """Full graph optimisation and one intra-op thread per core (onnxruntime's default counts
    physical cores, half of them on a hyper-threaded machine); the detector and the pose model run
    one after the other, so each may use every core."""
    import os

    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.intra_op_num_threads = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return opts


def _session(path: Path):
    try:
        import onnxruntime as ort
    except ImportError:
        raise FlyposeError(f"ONNX models need onnxruntime: {extra_hint('predict')}") from None
    try:
        return ort.InferenceSession(str(path), sess_options=session_options(), providers=ort.get_available_providers())
    except Exception as exc:  # onnxruntime raises its own Fail/InvalidGraph
        raise FlyposeError(f"{path}: onnxruntime could not load it ({str(exc).splitlines()[0]})") from None


class OnnxDetector:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.session = _session(self.path)
        names = [i.name for i in self.session.get_inputs()]
        if names[:2] != ["images", "orig_target_sizes"] or len(self.session.get_outputs()) != 3:
            raise FlyposeError(f"--detector {self.path}: a detector ONNX takes 'images' and 'orig_target_sizes' and "
                               f"gives labels, boxes and scores (the released FlyPose contract); this one takes "
                               f"{_shapes(self.session.get_inputs())}" + (" (a pose model? give it as --pose)"
                                                                         if len(names) == 1 else ""))
        shape = self.session.get_inputs()[0].shape
        self.input_size = (int(shape[2]), int(shape[3])) if all(isinstance(v, int) for v in shape[2:]) else (1280, 1280)

        self._resized = np.empty((*self.input_size, 3), np.uint8)
        self._input = np.empty((1, 3, *self.input_size), np.float32)

    def __call__(self, frame_bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h, w = frame_bgr.shape[:2]
        return self.postprocess(self.run(self.preprocess(frame_bgr), w, h))

    def preprocess(self, frame_bgr: np.ndarray) -> np.ndarray:
        """The model input: the frame resized and / 255, written into buffers made once (the same
        values as `resize(...).astype(float32) / 255`, with no new arrays per frame)."""
        import cv2

        cv2.resize(frame_bgr, (self.input_size[1], self.input_size[0]), dst=self._resized,
                   interpolation=cv2.INTER_LINEAR)
        np.divide(self._resized.transpose(2, 0, 1), np.float32(255.0), out=self._input[0])
        return self._input

    def run(self, x: np.ndarray, width: int, height: int) -> list[np.ndarray]:
        return self.session.run(None, {"images": x, "orig_target_sizes": np.array([[width, height]], np.int64)})

    @staticmethod
    def postprocess(outputs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        labels, boxes, scores = outputs
        keep = labels[0] == 0
        return boxes[0][keep].astype(np.float64), scores[0][keep].astype(np.float64)


class TorchDetector:
    """A `train detector` checkpoint, run as its training saw frames: RGB, plain resize, / 255."""

    def __init__(self, checkpoint: str | Path, input_size: int = 1280, device: str = "cpu"):
        from ..train.models import build_detector

        self.model = build_detector(checkpoint=checkpoint).to(device).eval()
        self.input_size, self.device = (input_size, input_size), device

    def __call__(self, frame_bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import cv2
        import torch

        h, w = frame_bgr.shape[:2]
        x = cv2.resize(frame_bgr[:, :, ::-1], (self.input_size[1], self.input_size[0]), interpolation=cv2.INTER_LINEAR)
        x = torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1))).float().div_(255.0)[None].to(self.device)
        with torch.no_grad():
            out = self.model(pixel_values=x)
        scores = out.logits[0, :, 0].sigmoid().float().cpu().numpy().astype(np.float64)
        b = out.pred_boxes[0].float().cpu().numpy().astype(np.float64)
        xyxy = np.stack([(b[:, 0] - b[:, 2] / 2) * w, (b[:, 1] - b[:, 3] / 2) * h,
                         (b[:, 0] + b[:, 2] / 2) * w, (b[:, 1] + b[:, 3] / 2) * h], 1)
        return xyxy, scores


class PoseModel:
    """Crops of every box of a frame in one batch through the model; keypoints in image pixels."""

    def __init__(self, run, padding: float = 1.1, flip_test: bool = False, batch: int = 64, convention: str = "udp"):
        from .reference import CONVENTIONS

        if convention not in CONVENTIONS:
            raise FlyposeError(f"--convention {convention!r}: choose one of {', '.join(CONVENTIONS)}")
        self.run, self.padding, self.flip_test, self.batch = run, padding, flip_test, max(1, batch)
        self.convention = convention
        self._warped: np.ndarray | None = None   # the crop buffer, grown to the most boxes seen in a frame

    def __call__(self, frame_bgr: np.ndarray, boxes_xywh: np.ndarray) -> np.ndarray:
        if not len(boxes_xywh):
            return np.zeros((0, 17, 3))
        if self.convention == "flypose-reference":
            return self._reference(frame_bgr, np.asarray(boxes_xywh, np.float64))
        x, matrices = self.crops(frame_bgr, boxes_xywh)
        return self.decode(self.heatmaps(x), matrices)

    def crops(self, frame_bgr: np.ndarray, boxes_xywh: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """The model input of every box ([N, 3, 256, 192] float32) and the crop matrices. Each crop
        is warped from the BGR frame into one uint8 buffer, then the batch is turned to RGB and
        normalised at once (train.pose's normalise_bgr): normalise(_warp(...)[:, :, ::-1]) per crop.
        The input is a new array each call (the caller may keep it, as flip_spread does)."""
        import cv2

        from ..train.pose import INPUT_SIZE, crop_matrix, normalise_bgr

        matrices = [crop_matrix(b, self.padding) for b in boxes_xywh]
        n, (w, h) = len(matrices), INPUT_SIZE
        if self._warped is None or len(self._warped) < n:
            self._warped = np.empty((n, h, w, 3), np.uint8)
        frame = np.ascontiguousarray(frame_bgr)
        for i, m in enumerate(matrices):
            cv2.warpAffine(frame, m, INPUT_SIZE, dst=self._warped[i], flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return normalise_bgr(self._warped[:n]), matrices

    def heatmaps(self, x: np.ndarray) -> np.ndarray:
        """The model's heatmaps of a batch of crops, `batch` crops per run."""
        return np.concatenate([self._heatmaps(x[i:i + self.batch]) for i in range(0, len(x), self.batch)])

    @staticmethod
    def decode(hm: np.ndarray, matrices: list[np.ndarray]) -> np.ndarray:
        """[N, K, 3] keypoints in image pixels and peak scores: train.pose's decode_heatmaps and
        to_image for every crop, with the peaks and their refinement found for the whole batch."""
        from ..train.pose import decode_heatmap_batch, to_image

        pts, scores = decode_heatmap_batch(hm)
        out = np.zeros((len(hm), hm.shape[1], 3))
        for i, m in enumerate(matrices):
            out[i, :, :2] = to_image(pts[i], m)
        out[:, :, 2] = scores
        return out

    def _reference(self, frame_bgr: np.ndarray, boxes_xywh: np.ndarray) -> np.ndarray:
        """The authors' crop, normalisation (on 0-255 values) and decode (predict.reference)."""
        import cv2

        from ..train.pose import MEAN, STD
        from . import reference

        xyxy = np.column_stack([boxes_xywh[:, :2], boxes_xywh[:, :2] + boxes_xywh[:, 2:]]).astype(np.float32)
        matrices = [reference.crop_matrix(b, self.padding) for b in xyxy]
        mean, std = MEAN * 255, STD * 255
        x = np.stack([((cv2.warpAffine(frame_bgr, m, (192, 256), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                       borderValue=(0, 0, 0)).astype(np.float32)[:, :, ::-1] - mean) / std
                       ).transpose(2, 0, 1) for m in matrices]).astype(np.float32)
        hm = np.concatenate([self._heatmaps(x[i:i + self.batch]) for i in range(0, len(x), self.batch)])
        return np.stack([reference.decode(h.astype(np.float32), cv2.invertAffineTransform(m).astype(np.float32))
                         for h, m in zip(hm, matrices)]).astype(np.float64)

    def flip_spread(self, frame_bgr: np.ndarray, boxes_xywh: np.ndarray) -> np.ndarray:
        """How far the pose of each box moves when its crop is mirrored: the mean distance of the 17
        points decoded from the plain and from the flipped-back heatmaps, over the box diagonal
        (0: the model agrees with itself; the review queue's flip-test uncertainty)."""
        from ..train.pose import decode_heatmaps, flip_back, to_image

        boxes_xywh = np.asarray(boxes_xywh, np.float64).reshape(-1, 4)
        if not len(boxes_xywh):
            return np.zeros(0)
        x, matrices = self.crops(frame_bgr, boxes_xywh)
        out = np.zeros(len(x))
        for i in range(0, len(x), self.batch):
            chunk = x[i:i + self.batch]
            plain, mirrored = self.run(chunk), flip_back(self.run(np.ascontiguousarray(chunk[..., ::-1])))
            for k in range(len(chunk)):
                m = matrices[i + k]
                a, b = to_image(decode_heatmaps(plain[k])[0], m), to_image(decode_heatmaps(mirrored[k])[0], m)
                diag = float(np.hypot(*boxes_xywh[i + k, 2:])) or 1.0
                out[i + k] = float(np.hypot(*(a - b).T).mean()) / diag
        return out

    def _heatmaps(self, x: np.ndarray) -> np.ndarray:
        from ..train.pose import flip_back

        hm = self.run(x)
        if self.flip_test:
            hm = (hm + flip_back(self.run(np.ascontiguousarray(x[..., ::-1])))) / 2
        return hm


POSE_INPUT = (3, 256, 192)


def _shapes(values) -> str:
    return ", ".join(f"{v.name!r} {list(v.shape)}" for v in values)


def onnx_pose(path: str | Path, **kw: Any) -> PoseModel:
    session = _session(Path(path))
    inputs = session.get_inputs()
    if len(inputs) != 1 or tuple(inputs[0].shape[1:]) != POSE_INPUT or len(session.get_outputs()) != 1:
        hint = " (a detector? give it as --detector)" if len(inputs) == 2 else ""
        raise FlyposeError(f"--pose {path}: a pose ONNX takes one input [N, 3, 256, 192] and gives heatmaps (the "
                           f"released FlyPose contract); this one takes {_shapes(inputs)}{hint}")
    name = inputs[0].name
    return PoseModel(lambda x: session.run(None, {name: x})[0], **kw)


def torch_pose(checkpoint: str | Path, device: str = "cpu", **kw: Any) -> PoseModel:
    import torch

    from ..train.pose import build_pose_model

    model = build_pose_model(checkpoint=checkpoint).to(device).eval()

    def run(x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return model(pixel_values=torch.from_numpy(x).to(device)).heatmaps.float().cpu().numpy()

    return PoseModel(run, **kw)


def model_contract(path: str | Path) -> dict[str, Any] | None:
    """What the model says about its own input (train.contract): `flypose.json` of a checkpoint
    folder, or the `flypose` metadata of an ONNX file `export onnx` wrote; None for the released
    models, which carry none."""
    from ..train.contract import read_contract

    path = Path(path)
    if path.suffix.lower() == ".onnx" and path.is_file():
        st = path.stat()
        return _onnx_contract(str(path.resolve()), st.st_mtime_ns, st.st_size)
    return read_contract(path)


@functools.lru_cache(maxsize=8)
def _onnx_contract(path: str, mtime_ns: int, size: int) -> dict[str, Any] | None:
    """(Cached by file and version: reading the metadata means loading the graph.)"""
    import json

    meta = _session(Path(path)).get_modelmeta().custom_metadata_map
    return json.loads(meta["flypose"]) if "flypose" in meta else None


def resolve_setting(path: str | Path, key: str, given: Any, default: Any, option: str) -> tuple[Any, str | None]:
    """The value of `key` for the model at `path`: the flag where given (with a warning when it
    differs from what the model was trained with), else the model's own, else `default`."""
    contract = model_contract(path) or {}
    own = contract.get(key)
    if given is None:
        return (own if own is not None else default), None
    if own is not None and own != given:
        return given, (f"{option} {given} differs from the {own} {path} was trained with; "
                       f"its keypoints will be off (leave {option} out to use the model's own)")
    return given, None


def load_detector(path: str | Path, input_size: int | None = None, device: str = "cpu"):
    """An ONNX detector (its input size is the graph's), or a checkpoint run at `input_size`, by
    default the size it was trained at (1280 for a checkpoint that does not say)."""
    path = Path(path)
    if path.suffix.lower() == ".onnx":
        return OnnxDetector(path)
    _require_checkpoint(path, "rt_detr_v2", "--detector")
    if input_size is None:
        size = (model_contract(path) or {}).get("input_size") or [1280, 1280]
        input_size = int(size[0])
    return TorchDetector(path, input_size, device)


def load_pose(path: str | Path, device: str = "cpu", padding: float | None = None, **kw: Any) -> PoseModel:
    """An ONNX or checkpoint pose model, cropping with `padding`, by default the model's own
    (train.contract), else the released model's 1.1."""
    from ..train.contract import RELEASED_POSE_PADDING

    path = Path(path)
    padding = resolve_setting(path, "padding", padding, RELEASED_POSE_PADDING, "--padding")[0]
    if path.suffix.lower() == ".onnx":
        return onnx_pose(path, padding=padding, **kw)
    _require_checkpoint(path, "vitpose", "--pose")
    return torch_pose(path, device, padding=padding, **kw)


def _require_checkpoint(path: Path, kind: str, option: str) -> None:
    """A checkpoint folder of `kind`, and torch and transformers to run it (one line if missing)."""
    from ..train import require_train_extra
    from ..train.models import checkpoint_kind

    model_type = checkpoint_kind(path, option)
    if model_type != kind:
        raise FlyposeError(f"{option} {path}: a {model_type} checkpoint, {option} takes a {kind} one")
    require_train_extra()
