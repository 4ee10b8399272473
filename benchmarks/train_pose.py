"""Pose training figures: the top-down dataset with the full augmentation, and model step times.

    python benchmarks/train_pose.py            # CPU: crops/s vs bare OpenCV warps, tiny-model step time
    python benchmarks/train_pose.py --gpu      # GPU: ViTPose-S at 256x192, batch 64: step time, images/s, memory

The dataset reads 1920x1080 JPEG frames (generated, 20 persons each) and makes 192x256 crops with
flip, half-body, scale, rotation, shift and the 5-20 % downscale, plus the heatmap targets. The
baseline does the same decode, one cv2.warpAffine per person and the same targets, without
albumentations. Both run in `--workers` loader processes. Prints figures only.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path


def _frames(root: Path, n: int) -> Path:
    import json

    import cv2
    import numpy as np

    from flypose_data.synthetic import person_set

    gt = person_set(n, (18, 22), seed=1, width=1920, height=1080, keypoints=True, size_range=(40, 200),
                    crowd_fraction=0.0)
    rng = np.random.default_rng(0)
    for im in gt["images"]:
        cv2.imwrite(str(root / im["file_name"]), (rng.random((1080, 1920, 3)) * 60 + 80).astype(np.uint8),
                    [cv2.IMWRITE_JPEG_QUALITY, 90])
    path = root / "frames.json"
    path.write_text(json.dumps(gt))
    return path


class BareCrops:
    """The same crops with one cv2.warpAffine each (no albumentations): the overhead baseline."""

    def __init__(self, dataset):
        self.d = dataset

    def __len__(self) -> int:
        return len(self.d)

    def __getitem__(self, index: int):
        import numpy as np
        import torch

        from flypose_data.core.built_set import read_image
        from flypose_data.train.pose import (
            HEATMAP_SIZE,
            _warp,
            crop_matrix,
            encode_heatmaps,
            heatmap_scale,
            normalise,
        )

        k, r = self.d.samples[index]
        ann = self.d.persons.annotation_records[r]
        img = read_image(self.d.images, self.d.persons.image_records[k]["file_name"])[:, :, ::-1]
        m = crop_matrix(ann["bbox"], 1.25)
        crop = _warp(img, m)
        kps = np.asarray(ann["keypoints"], np.float64).reshape(-1, 3)
        kps[:, :2] = (kps[:, :2] @ m[:, :2].T + m[:, 2]) * heatmap_scale()
        targets, weights = encode_heatmaps(kps, HEATMAP_SIZE)
        return {"pixel_values": torch.from_numpy(normalise(crop)), "targets": torch.from_numpy(targets),
                "weights": torch.from_numpy(weights)}


def crops_per_second(dataset, workers: int) -> float:
    import torch

    from flypose_data.train.pose import collate

    loader = torch.utils.data.DataLoader(dataset, batch_size=32, num_workers=workers, collate_fn=collate)
    t = time.perf_counter()
    n = sum(len(b["targets"]) for b in loader)
    return n / (time.perf_counter() - t)


def step_figures(size: str, batch: int, steps: int, device: str) -> None:
    import torch

    from flypose_data.train.pose import build_pose_model, heatmap_loss

    torch.manual_seed(0)
    model = build_pose_model(size).to(device).train()
    opt = torch.optim.AdamW(model.parameters(), lr=5e-4)
    x = torch.rand(batch, 3, 256, 192, device=device)
    t_hm = torch.rand(batch, 17, 64, 48, device=device)
    w = torch.ones(batch, 17, device=device)
    times = []
    if device == "cuda":
        torch.cuda.reset_peak_memory_stats()
    for i in range(steps + 2):
        t = time.perf_counter()
        with torch.autocast(device_type=device, dtype=torch.bfloat16, enabled=device == "cuda"):
            loss = heatmap_loss(model(pixel_values=x).heatmaps.float(), t_hm, w)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        opt.zero_grad()
        if device == "cuda":
            torch.cuda.synchronize()
        if i >= 2:
            times.append(time.perf_counter() - t)
    med = sorted(times)[len(times) // 2]
    params = sum(p.numel() for p in model.parameters()) / 1e6
    mem = f", peak {torch.cuda.max_memory_allocated() / 2**30:.2f} GiB" if device == "cuda" else ""
    print(f"step    ViTPose-{size} ({params:.2f} M params) 256x192 batch {batch} on {device}: median {med:.3f} s/step, "
          f"{batch / med:.1f} images/s{mem}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--gpu", action="store_true")
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--steps", type=int, default=6)
    args = ap.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import torch

    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, GPU {gpu}, torch {torch.__version__}")
    if args.gpu:
        if not torch.cuda.is_available():
            raise SystemExit("--gpu: no CUDA device here")
        step_figures("s", 64, args.steps, "cuda")
        return
    from flypose_data.train.pose import PoseDataset

    with tempfile.TemporaryDirectory() as tmp:
        coco = _frames(Path(tmp), args.frames)
        data = PoseDataset(coco, images_root=tmp, augment=True)
        full = crops_per_second(data, args.workers)
        bare = crops_per_second(BareCrops(PoseDataset(coco, images_root=tmp, augment=False)), args.workers)
        print(f"crops   {len(data)} persons from {args.frames} 1920x1080 frames, {args.workers} workers: full augmentation "
              f"{full:.0f} crops/s, bare cv2 warps {bare:.0f} crops/s: {bare / full:.2f}x (target within 1.3x)")
    step_figures("tiny", 8, args.steps, "cpu")


if __name__ == "__main__":
    main()
