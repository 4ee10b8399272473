"""`flypose-data export onnx CHECKPOINT -o model.onnx`: a detector or pose checkpoint as ONNX with
the released FlyPose models' contract (see flypose_data.predict.models), checked against PyTorch
with onnxruntime on random inputs before it is written."""

from __future__ import annotations

import tempfile
import warnings
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..utils.errors import FlyposeError
from ..utils.io import atomic_write_bytes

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


def export_onnx(checkpoint: str | Path, out: str | Path, input_size: int | None = None, opset: int = 17) -> dict:
    """Export and verify; returns the check's figures (max absolute differences). `input_size` is
    the detector's square input (1280, the released model's, by default; a multiple of 32); a
    pose model's is fixed at 256x192."""
    import torch

    from ..utils.io import check_outside
    from .models import checkpoint_kind

    checkpoint, out = Path(checkpoint), Path(out)
    check_outside({"-o": out}, {"CHECKPOINT": checkpoint})
    kind = checkpoint_kind(checkpoint, "export onnx")
    if kind == "vitpose" and input_size is not None:
        raise FlyposeError(f"--input-size is the detector's; {checkpoint} is a pose (vitpose) checkpoint, whose "
                           "input is fixed at 256x192: leave --input-size out")
    if input_size is None:
        input_size = 1280
    if input_size < 32 or input_size % 32:
        raise FlyposeError(f"--input-size {input_size}: the detector takes a multiple of 32 (its backbone's stride), "
                           "e.g. 640 or 1280")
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
            diffs = _export_detector(graph, x, sizes, path, opset)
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
                want = graph(x).numpy()
            got = _session(path).run(None, {POSE_INPUT: x.numpy()})[0]
            diffs = {"heatmaps": _largest_difference(got, want)}
        else:
            raise FlyposeError(f"{checkpoint}: a {kind!r} checkpoint; export onnx takes rt_detr_v2 or vitpose ones")
        failed = [f"{name} by {d:.2e}{where}" for name, (d, where) in diffs.items() if d > TOLERANCE]
        if failed:
            raise FlyposeError(f"{checkpoint}: the ONNX graph differs from PyTorch: {'; '.join(failed)} (more than "
                               f"{TOLERANCE}{', boxes as a fraction of the frame' if kind == 'rt_detr_v2' else ''});"
                               " not written")
        atomic_write_bytes(out, _with_contract(path, checkpoint, kind, input_size))
    return {"kind": kind, "max_abs_diff": [d for d, _ in diffs.values()], "checked": list(diffs), "output": str(out)}


def _session(path: Path):
    import onnxruntime as ort

    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def _largest_difference(got: np.ndarray, want: np.ndarray, scale: float = 1.0, unit: str = "query") -> tuple:
    """(max |got - want| / scale, ' at UNIT i', or '' when equal)."""
    d = np.abs(np.asarray(got, np.float64) - np.asarray(want, np.float64)) / scale
    if d.size == 0 or d.max() == 0:
        return 0.0, ""
    index = np.unravel_index(int(d.argmax()), d.shape)
    return float(d.max()), f" at {unit} {index[1] if unit == 'query' else index}"


QUERY_OUTPUTS = ["query_index", "encoder_scores"]  # verification only: removed before the file is written


@contextmanager
def _query_selection(num_queries: int, forced=None):
    """RT-DETR picks its decoder queries with one torch.topk of the encoder's scores. This records
    that call's scores and indices (a list of one (scores, indices)), or, given `forced`, makes it
    return those indices. A trained detector scores the background positions within a few 1e-6 of
    one another, so which of them top-k takes, and in which order, is float rounding: PyTorch
    and onnxruntime pick differently, and every box differs though both graphs are right. The
    check therefore runs PyTorch on onnxruntime's pick, and checks that pick against PyTorch's
    own scores."""
    import torch

    original = torch.topk
    seen: list = []

    def topk(input, k, *args, **kwargs):  # noqa: A002 - torch.topk's own name
        if k != num_queries or seen:
            return original(input, k, *args, **kwargs)
        if forced is None:
            values, indices = original(input, k, *args, **kwargs)
        else:
            indices = forced.to(input.device)
            values = input.gather(1, indices)
        seen.append((input, indices))
        return values, indices

    torch.topk = topk
    try:
        yield seen
    finally:
        torch.topk = original


def _export_detector(graph, x, sizes, path: Path, opset: int) -> dict[str, tuple]:
    """Export the detector with its query selection as two extra outputs, run it in onnxruntime,
    compare it with PyTorch run on the same selection, and write the graph without those outputs.
    Returns the largest difference (and where) of each checked output."""
    import onnx
    import torch

    k = graph.model.config.num_queries

    class WithSelection(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.graph = graph

        def forward(self, images, orig_target_sizes):
            with _query_selection(k) as seen:
                labels, boxes, scores = self.graph(images, orig_target_sizes)
            scores_all, indices = seen[0]
            return labels, boxes, scores, indices, scores_all

    verify = path.with_name("verify.onnx")
    torch.onnx.export(WithSelection().eval(), (x, sizes), str(verify), input_names=["images", "orig_target_sizes"],
                      output_names=["labels", "boxes", "scores", *QUERY_OUTPUTS], opset_version=opset, dynamo=False)
    graph.eval()  # the exporter restores the training flag it found: make sure
    feeds = {"images": x.numpy(), "orig_target_sizes": sizes.numpy()}
    labels, boxes, scores, picked, enc = _session(verify).run(None, feeds)
    with torch.no_grad(), _query_selection(k, forced=torch.from_numpy(picked)) as seen:
        want = [t.numpy() for t in graph(x, sizes)]
    own = seen[0][0].numpy()
    best = -np.sort(-own, axis=1)[:, :k]
    frame = float(sizes.max())  # boxes are in pixels: their tolerance is relative to the frame
    diffs = {
        "encoder scores": _largest_difference(enc, own, unit="position"),
        # the k positions onnxruntime took are a top-k of PyTorch's scores, up to those scores' rounding
        "query selection": _largest_difference(-np.sort(-np.take_along_axis(own, picked, 1), axis=1), best),
        "labels": _largest_difference(labels, want[0]),
        "boxes": _largest_difference(boxes, want[1], frame),
        "scores": _largest_difference(scores, want[2]),
    }
    model = onnx.load(str(verify))
    for output in [o for o in model.graph.output if o.name in QUERY_OUTPUTS]:
        model.graph.output.remove(output)
    onnx.save(model, str(path))
    final = _session(path).run(None, feeds)
    if not all(np.array_equal(a, b) for a, b in zip(final, (labels, boxes, scores))):
        raise FlyposeError(f"{path.name}: the graph without the verification outputs computes other values; not "
                           "written (a bug in flypose-data: please report it with the checkpoint's config.json)")
    return diffs


def _with_contract(path: Path, checkpoint: Path, kind: str, input_size: int) -> bytes:
    """The ONNX bytes with the model's inference contract (train.contract) as `flypose` metadata, so
    `predict` runs the file as its checkpoint was trained. The detector graph takes BGR at the
    exported size, as the released model (its channel flip is inside the graph)."""
    import json

    import onnx

    from .contract import detector_contract, read_contract

    own = read_contract(checkpoint)
    if kind == "rt_detr_v2":
        contract = {**detector_contract((input_size, input_size), "plain"), "channels": "BGR"}
        if own and own.get("resize") not in (None, "plain"):
            contract["trained_resize"] = own["resize"]  # said, not hidden: the graph is fed a plain resize
    elif own is not None:
        contract = own
    else:  # a checkpoint saved without one (not by `train`): nothing known to write
        return path.read_bytes()
    model = onnx.load(str(path))
    entry = model.metadata_props.add()
    entry.key, entry.value = "flypose", json.dumps(contract, sort_keys=True)
    return model.SerializeToString()
