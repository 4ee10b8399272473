"""predict's frames/s against the FlyPose authors' reference loop, on the same tiny ONNX models.

    python benchmarks/predict.py            # CPU, 1 / 10 / 50 persons per frame
    python benchmarks/predict.py --gpu      # GPU: batch-1 latency of RT-DETRv2-S at 1280 and ViTPose-S at 256x192

The reference loop is reimplemented from shared/notes/flypose-public.md: both ONNX sessions built
on every call of the pipeline function, then one pose call per person crop. Ours builds the
sessions once and sends a frame's crops through the pose model in one batch. The persons per
frame are fixed by keeping the detector's top N boxes, in both. Prints figures only.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np


def _export_tiny(root: Path) -> tuple[Path, Path]:
    import torch

    from flypose_data.train.models import build_detector
    from flypose_data.train.onnx_export import export_onnx
    from flypose_data.train.pose import build_pose_model

    torch.manual_seed(0)
    build_detector("tiny").save_pretrained(root / "det")
    build_pose_model("tiny").save_pretrained(root / "pose")
    export_onnx(root / "det", root / "det.onnx", input_size=640)
    export_onnx(root / "pose", root / "pose.onnx")
    return root / "det.onnx", root / "pose.onnx"


def ours(frames, det_path: Path, pose_path: Path, n: int) -> float:
    from flypose_data.predict.models import OnnxDetector, onnx_pose

    detector, pose = OnnxDetector(det_path), onnx_pose(pose_path)
    t = time.perf_counter()
    for frame in frames:
        xyxy, scores = detector(frame)
        top = np.argsort(-scores)[:n]
        boxes = np.column_stack([xyxy[top, :2], np.maximum(xyxy[top, 2:] - xyxy[top, :2], 2.0)])
        pose(frame, boxes)
    return len(frames) / (time.perf_counter() - t)


def reference(frames, det_path: Path, pose_path: Path, n: int) -> float:
    """Sessions per call, one crop per pose call (the authors' inference.py behaviour)."""
    import cv2
    import onnxruntime as ort

    from flypose_data.train.pose import _warp, crop_matrix, decode_heatmaps, normalise, to_image

    t = time.perf_counter()
    for frame in frames:
        det = ort.InferenceSession(str(det_path), providers=["CPUExecutionProvider"])
        pose = ort.InferenceSession(str(pose_path), providers=["CPUExecutionProvider"])
        h, w = frame.shape[:2]
        x = (cv2.resize(frame, (640, 640)).astype(np.float32) / 255.0).transpose(2, 0, 1)[None]
        _, boxes, scores = det.run(None, {"images": x, "orig_target_sizes": np.array([[w, h]], np.int64)})
        for i in np.argsort(-scores[0])[:n]:
            x0, y0, x1, y1 = boxes[0][i]
            m = crop_matrix([x0, y0, max(x1 - x0, 2.0), max(y1 - y0, 2.0)], 1.1)
            crop = normalise(_warp(np.ascontiguousarray(frame[:, :, ::-1]), m))[None].astype(np.float32)
            hm = pose.run(None, {"input": crop})[0][0]
            pts, _ = decode_heatmaps(hm)
            to_image(pts, m)
    return len(frames) / (time.perf_counter() - t)


def gpu_latency() -> None:
    import torch

    from flypose_data.train.models import build_detector
    from flypose_data.train.pose import build_pose_model

    for name, model, x in (("RT-DETRv2-S 1280x1280", build_detector("s"), torch.rand(1, 3, 1280, 1280)),
                           ("ViTPose-S 256x192", build_pose_model("s"), torch.rand(1, 3, 256, 192))):
        model = model.cuda().eval()
        x = x.cuda()
        with torch.no_grad():
            for _ in range(10):
                model(pixel_values=x)
            torch.cuda.synchronize()
            times = []
            for _ in range(50):
                t = time.perf_counter()
                model(pixel_values=x)
                torch.cuda.synchronize()
                times.append(time.perf_counter() - t)
        print(f"gpu     {name} batch 1, PyTorch fp32 eager: median {1000 * sorted(times)[25]:.2f} ms "
              "(the paper: 13 ms / 6.54 ms on a Jetson Orin with TensorRT FP32, not comparable)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--gpu", action="store_true")
    ap.add_argument("--frames", type=int, default=8)
    args = ap.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import onnxruntime as ort

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, onnxruntime {ort.__version__}")
    if args.gpu:
        gpu_latency()
        return
    rng = np.random.default_rng(0)
    frames = [(rng.random((1080, 1920, 3)) * 255).astype(np.uint8) for _ in range(args.frames)]
    with tempfile.TemporaryDirectory() as tmp:
        det, pose = _export_tiny(Path(tmp))
        for n in (1, 10, 50):
            a, b = ours(frames, det, pose, n), reference(frames, det, pose, n)
            print(f"predict {n:>2} persons/frame, 1920x1080 frames, tiny ONNX models: {a:.2f} frames/s, reference "
                  f"loop {b:.2f} frames/s: {a / b:.1f}x")


if __name__ == "__main__":
    main()
