"""`flypose-data export onnx CHECKPOINT -o model.onnx`: a detector or pose checkpoint as ONNX with
the released FlyPose models' contract (see flypose_data.predict.models), checked against PyTorch
with onnxruntime on random inputs before it is written."""

from __future__ import annotations

import json
import tempfile
import warnings
from pathlib import Path

import numpy as np

from ..errors import FlyposeError
from ..io import atomic_write_bytes

POSE_INPUT = "input"     # mmdeploy's default names; the notes do not record the released file's own
POSE_OUTPUT = "output"
TOLERANCE = 1e-4


def _wrappers():
    import torch

    class DetectorGraph(torch.nn.Module):
        """images (BGR / 255, plain resize) + orig_target_sizes [[w, h]] -> labels, boxes (xyxy
        original pixels), scores: the official RT-DETRv2 export's contract."""

        def __init__(self, model):
            super().__init__()
            self.model = model

        def forward(self, images, orig_target_sizes):
            out = self.model(pixel_values=images.flip(1))  # trained on RGB; fed BGR as the released model
            scores = out.logits[..., 0].sigmoid()
            b = out.pred_boxes
            wh = orig_target_sizes.to(b.dtype)[:, None, :].repeat(1, 1, 2)
            boxes = torch.cat([b[..., :2] - b[..., 2:] / 2, b[..., :2] + b[..., 2:] / 2], -1) * wh
            return torch.zeros_like(scores, dtype=torch.int64), boxes, scores

    class PoseGraph(torch.nn.Module):
        def __init__(self, model):
            super().__init__()
            self.model = model

        def forward(self, input):  # noqa: A002 - the ONNX input's name
            return self.model(pixel_values=input).heatmaps

    return DetectorGraph, PoseGraph


def export_onnx(checkpoint: str | Path, out: str | Path, input_size: int = 1280, opset: int = 17) -> dict:
    """Export and verify; returns the check's figures (max absolute differences)."""
    import onnxruntime as ort
    import torch

    checkpoint, out = Path(checkpoint), Path(out)
    cfg = checkpoint / "config.json"
    if not cfg.is_file():
        raise FlyposeError(f"{checkpoint}: no config.json; give a checkpoint folder written by 'flypose-data train'")
    kind = json.loads(cfg.read_text()).get("model_type")
    detector_graph, pose_graph = _wrappers()
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        path = Path(tmp) / "model.onnx"
        if kind == "rt_detr_v2":
            from .models import build_detector

            graph = detector_graph(build_detector(checkpoint=checkpoint)).eval()
            x = torch.from_numpy(rng.random((1, 3, input_size, input_size), dtype=np.float32))
            sizes = torch.tensor([[1920, 1080]], dtype=torch.int64)
            torch.onnx.export(graph, (x, sizes), str(path), input_names=["images", "orig_target_sizes"],
                              output_names=["labels", "boxes", "scores"], opset_version=opset, dynamo=False)
            graph.eval()  # the exporter restores the training flag it found: make sure
            with torch.no_grad():
                ref = [t.numpy() for t in graph(x, sizes)]
            feeds = {"images": x.numpy(), "orig_target_sizes": sizes.numpy()}
            scale = 1920.0  # boxes are in pixels: the tolerance is relative to the frame
        elif kind == "vitpose":
            from .pose import build_pose_model

            graph = pose_graph(build_pose_model(checkpoint=checkpoint)).eval()
            x = torch.from_numpy(rng.standard_normal((2, 3, 256, 192), dtype=np.float32))
            torch.onnx.export(graph, (x,), str(path), input_names=[POSE_INPUT], output_names=[POSE_OUTPUT],
                              dynamic_axes={POSE_INPUT: {0: "batch"}, POSE_OUTPUT: {0: "batch"}},
                              opset_version=opset, dynamo=False)
            graph.eval()
            x = torch.from_numpy(rng.standard_normal((3, 3, 256, 192), dtype=np.float32))  # another batch size
            with torch.no_grad():
                ref = [graph(x).numpy()]
            feeds = {POSE_INPUT: x.numpy()}
            scale = 1.0
        else:
            raise FlyposeError(f"{checkpoint}: a {kind!r} checkpoint; export onnx takes rt_detr_v2 or vitpose ones")
        session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        got = session.run(None, feeds)
        diffs = [float(np.abs(a.astype(np.float64) - b.astype(np.float64)).max()) / (scale if i == 1 else 1.0)
                 if kind == "rt_detr_v2" else float(np.abs(a - b).max()) for i, (a, b) in enumerate(zip(got, ref))]
        if max(diffs) > TOLERANCE:
            raise FlyposeError(f"{checkpoint}: the ONNX graph differs from PyTorch by {max(diffs):.2e} (more than "
                               f"{TOLERANCE}); not written")
        atomic_write_bytes(out, path.read_bytes())
    return {"kind": kind, "max_abs_diff": diffs, "output": str(out)}
