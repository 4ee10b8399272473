"""Detector training figures: the loader at 1280 with the aerial preset, and model step times.

    python benchmarks/train_detector.py                 # CPU: loader images/s, tiny-model step time
    python benchmarks/train_detector.py --gpu           # GPU: RT-DETRv2-S at 1280, step time, images/s, peak memory

The loader reads photograph-like 1920x1080 JPEGs (smooth shapes, quality 90, 30 persons each, a
few don't-care regions) through DetectionDataset with the aerial_detection preset and a plain
resize to 1280x1280, against bare cv2 + albumentations doing the same decode, channel swap,
augmentation (the same Compose, called directly), resize and float tensor, at 1 and 2 workers,
each figure in a process of its own, the two in turn, `--rounds` times (default 3: medians, ranges
and the ratio round by round); then the GPU arithmetic: how many loader cores feed RT-DETRv2-S training at 1280 at a stated rate
(`--gpu-rate`, images/s; the default and its source are printed). Prints figures only; the
machine is named in the output.
"""

from __future__ import annotations

import tempfile
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from statistics import median  # noqa: E402

from _util import (measured_in_rounds, ratio_spread, second_epoch_rate, spread, time_steps,  # noqa: E402
                   training_arguments)


def _frames(root: Path, n: int) -> Path:
    """n photograph-like 1920x1080 JPEG frames with 30 persons each, as a COCO file beside them."""
    import json

    import cv2
    import numpy as np

    from flypose_data.sources.synthetic import person_set, photo_like

    gt = person_set(n, (25, 35), seed=1, width=1920, height=1080, size_range=(8, 60), crowd_fraction=0.05)
    rng = np.random.default_rng(0)
    for im in gt["images"]:
        cv2.imwrite(str(root / im["file_name"]), photo_like(rng, 1920, 1080), [cv2.IMWRITE_JPEG_QUALITY, 90])
    path = root / "frames.json"
    path.write_text(json.dumps(gt))
    return path


class BareLoader:
    """The same decode, channel swap, augmentation, resize and float tensor with cv2 and the preset's
    Compose called directly: no don't-care fill, no COCO packing, no checks."""

    def __init__(self, dataset, size: int):
        from flypose_data.augment.transforms import load_preset

        self.d, self.size = dataset, size
        self.t = load_preset("aerial_detection")

    def __len__(self) -> int:
        return len(self.d)

    def __getitem__(self, index: int):
        import cv2
        import numpy as np
        import torch

        im, anns = self.d.items[index]
        img = cv2.cvtColor(cv2.imread(str(self.d.images.path(im["file_name"])), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        boxes = [a["bbox"] for a in anns if not a.get("iscrowd")]
        kps = np.zeros((17 * len(boxes), 2))
        self.t.set_random_seed(index)
        out = self.t(image=img, bboxes=boxes, bbox_ids=list(range(len(boxes))), keypoints=kps,
                     keypoint_visibility=[0] * len(kps))
        img = cv2.resize(out["image"], (self.size, self.size), interpolation=cv2.INTER_LINEAR)
        return {"pixel_values": torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1))).float().div_(255.0),
                "labels": {"boxes": torch.tensor(np.asarray(out["bboxes"], np.float32).reshape(-1, 4))}}


def images_per_second(dataset, workers: int) -> float:
    """The second of two epochs through a DataLoader (the workers started, warm)."""
    import torch

    from flypose_data.train.detection_data import collate

    def bare_collate(batch):
        return {"pixel_values": torch.stack([b["pixel_values"] for b in batch]), "labels": [b["labels"] for b in batch]}

    loader = torch.utils.data.DataLoader(dataset, batch_size=4, num_workers=workers, persistent_workers=workers > 0,
                                         collate_fn=collate if hasattr(dataset, "sample") else bare_collate)
    return second_epoch_rate(loader, lambda b: len(b["labels"]))


# RT-DETRv2-S training at 1280 on one GPU, images/s. No measured figure is at hand here (no GPU:
# --gpu measures it where there is one). The stated figure: RT-DETRv2-S runs 217 FPS at 640 on a T4
# with TensorRT FP16 (github.com/lyuwenyu/RT-DETR, rtdetrv2_pytorch README); 1280x1280 is 4x the
# pixels, and a training step costs about three forward passes: 217 / 4 / 3 = 18 images/s.
GPU_RATE = 18.0
GPU_RATE_SOURCE = ("RT-DETRv2-S 217 FPS at 640 on a T4, TensorRT FP16 (RT-DETR README) / 4 for 1280 / 3 for a "
                   "training step: an estimate, not a measurement")


def _measure(kind: str, coco: str, root: str, workers: int, size: int) -> float:
    from flypose_data.train.detection_data import DetectionDataset

    data = DetectionDataset(coco, (size, size), images_root=root, augment="aerial_detection")
    return images_per_second(data if kind == "ours" else BareLoader(data, size), workers)


def loader_figures(n: int, size: int, rate: float, source: str, rounds: int) -> None:
    import math
    import os

    from flypose_data.train.detection_data import DetectionDataset

    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as tmp:
        coco = _frames(Path(tmp), n)
        data = DetectionDataset(coco, (size, size), images_root=tmp, augment="aerial_detection")
        per_core = 0.0
        for workers in sorted({1, 2, cores}):
            f = measured_in_rounds(__file__, ("ours", "bare"), rounds, coco, tmp, workers, size)
            per_core = per_core or median(f["ours"]) / workers
            print(f"loader  {len(data)} photograph-like 1920x1080 frames -> {size}x{size}, aerial_detection, {workers} "
                  f"worker(s), images/s, median (range) of {rounds} round(s): DetectionDataset {spread(f['ours'], 1)} "
                  f"({median(f['ours']) / workers:.1f} per core), bare cv2 + albumentations {spread(f['bare'], 1)}: "
                  f"{ratio_spread(f['bare'], f['ours'])} its time round by round (target within 1.3x)")
        need = math.ceil(rate / per_core) if per_core else 0
        print(f"gpu     RT-DETRv2-S training at {size} at {rate:.0f} images/s ({source}) needs {need} loader cores at "
              f"{per_core:.1f} images/s per core; this machine's {cores} deliver {per_core * cores:.1f}")


def step_figures(size_name: str, input_size: int, batch: int, steps: int, device: str) -> None:
    import torch

    from flypose_data.train.models import build_detector, parameter_count
    from flypose_data.train.nwd import nwd_loss_function

    torch.manual_seed(0)
    model = build_detector(size_name).to(device).train()
    model.loss_function = nwd_loss_function((input_size, input_size))
    x = torch.rand(batch, 3, input_size, input_size, device=device)
    labels = [{"class_labels": torch.zeros(20, dtype=torch.int64, device=device),
               "boxes": torch.rand(20, 4, device=device) * 0.1 + torch.tensor([0.45, 0.45, 0.01, 0.01], device=device)}
              for _ in range(batch)]
    med, mem = time_steps(model, lambda m: m(pixel_values=x, labels=labels).loss, 0.1, steps, device)
    print(f"step    {size_name} ({parameter_count(model) / 1e6:.2f} M params) {input_size}x{input_size} batch {batch} "
          f"on {device}: median {med:.3f} s/step over {steps}, {batch / med:.1f} images/s{mem}")


def main() -> None:
    args = training_arguments(frames=48, steps=10)
    rate, source = (args.gpu_rate, "given with --gpu-rate") if args.gpu_rate else (GPU_RATE, GPU_RATE_SOURCE)
    if args.gpu:
        step_figures("s", 1280, 8, args.steps, "cuda")
        step_figures("s", 1280, 16, args.steps, "cuda")
        return
    loader_figures(args.frames, 1280, rate, source, args.rounds)
    step_figures("tiny", 320, 2, args.steps, "cpu")
    step_figures("tiny", 1280, 1, max(3, args.steps // 3), "cpu")


if __name__ == "__main__":
    if sys.argv[1:2] == ["--measure"]:  # a child of measured_in_child: one figure on its last line
        print(_measure(sys.argv[2], sys.argv[3], sys.argv[4], int(sys.argv[5]), int(sys.argv[6])))
    else:
        main()
