"""Pose training figures: the top-down dataset with the full augmentation, and model step times.

    python benchmarks/train_pose.py            # CPU: crops/s per core against bare OpenCV, the GPU arithmetic
    python benchmarks/train_pose.py --gpu      # GPU: ViTPose-S at 256x192, batch 64: step time, images/s, memory

The frames look like photographs (smooth shading and shapes, JPEG quality 90, 1920x1080), with 8
persons of 30-200 px each, visited in a shuffled order as an epoch does. Measured, each in
`--workers` loader processes:
- the dataset (`PoseDataset`: flip, half-body, scale, rotation, shift, the 5-20 % downscale and
  the heatmap targets), as it crops now (the window of the frame a crop samples, decoded alone
  where a libturbojpeg 3 is found), and decoding whole frames (`region_decode=False`);
- the same dataset the usual albumentations way (`crop_whole_frame`: the Compose on the whole
  RGB frame): the same results, the path it replaced;
- the bare minimum done the usual way: `cv2.imread` of the whole frame and one `cv2.warpAffine`
  to 192x256 per person, nothing else.
and the same bare minimum with glibc keeping freed buffers (no page faults for each frame).
Each figure is measured in a process of its own, the kinds in turn, `--rounds` times (default 3):
medians, ranges and the ratios round by round. Then the GPU arithmetic: how many loader cores feed ViTPose-S training at a stated rate
(`--gpu-rate`, crops/s; the default and its source are printed). Prints figures only.
"""

from __future__ import annotations

import tempfile
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from statistics import median  # noqa: E402

from _util import (keep_freed_buffers, measured_in_rounds, ratio_spread, second_epoch_rate,  # noqa: E402
                   spread, time_steps, training_arguments)


def _frames(root: Path, n: int) -> Path:
    """n photograph-like 1920x1080 JPEG frames (quality 90) with 8 persons of 30-200 px each."""
    import json

    import cv2
    import numpy as np

    from flypose_data.sources.synthetic import person_set, photo_like

    gt = person_set(n, (8, 8), seed=1, width=1920, height=1080, keypoints=True, size_range=(30, 200),
                    crowd_fraction=0.0)
    rng = np.random.default_rng(0)
    for im in gt["images"]:
        cv2.imwrite(str(root / im["file_name"]), photo_like(rng, 1920, 1080), [cv2.IMWRITE_JPEG_QUALITY, 90])
    path = root / "frames.json"
    path.write_text(json.dumps(gt))
    return path


def whole_frame_dataset(*args, **kwargs):
    """The dataset cropping the usual albumentations way (the Compose on the whole RGB frame)."""
    from flypose_data.train.pose import PoseDataset

    class WholeFrame(PoseDataset):
        def crop_bgr(self, index):  # what __getitem__ normalises: a BGR view of the whole-frame crop
            crop, keypoints = self.crop_whole_frame(index)
            return crop[:, :, ::-1], keypoints

    return WholeFrame(*args, **kwargs)


class BareMinimum:
    """cv2.imread of the whole frame and one cv2.warpAffine to 192x256: nothing else."""

    def __init__(self, dataset):
        self.d = dataset

    def __len__(self) -> int:
        return len(self.d)

    def __getitem__(self, index: int):
        import cv2
        import torch

        from flypose_data.train.pose import INPUT_SIZE, crop_matrix

        k, r = self.d.samples[index]
        img = cv2.imread(str(self.d.images.path(self.d.persons.image_records[k]["file_name"])), cv2.IMREAD_COLOR)
        crop = cv2.warpAffine(img, crop_matrix(self.d.persons.annotation_records[r]["bbox"], 1.25), INPUT_SIZE,
                              flags=cv2.INTER_LINEAR)
        return {"pixel_values": torch.from_numpy(crop), "targets": torch.zeros(1), "weights": torch.zeros(1)}


# bare_kept: the bare minimum with glibc keeping freed buffers (_util.keep_freed_buffers), the
# fastest the usual way gets here; it is printed to show how far the bare figure itself moves
# shuffled_frames: the dataset decoding whole frames (region_decode=False), as where no libturbojpeg 3 is found
KINDS = ("shuffled", "shuffled_frames", "grouped", "whole", "bare", "bare_kept")


def _measure(kind: str, coco: str, root: str, workers: int) -> float:
    from flypose_data.train.pose import PoseDataset

    if kind in ("shuffled", "grouped"):
        return crops_per_second(PoseDataset(coco, images_root=root, augment=True), workers, grouped=kind == "grouped")
    if kind == "shuffled_frames":
        return crops_per_second(PoseDataset(coco, images_root=root, augment=True, region_decode=False), workers)
    if kind == "whole":
        return crops_per_second(whole_frame_dataset(coco, images_root=root, augment=True), workers)
    return crops_per_second(BareMinimum(PoseDataset(coco, images_root=root, augment=False)), workers,
                            keep_buffers=kind == "bare_kept")


def crops_per_second(dataset, workers: int, grouped: bool = False, keep_buffers: bool = False) -> float:
    """Crops per second through a DataLoader of `workers` processes, persons shuffled (seeded), or
    in FrameGroupedSampler's order; the second of two epochs (the workers started, warm)."""
    import torch

    from flypose_data.train.pose import FrameGroupedSampler, collate

    g = torch.Generator().manual_seed(0)
    order = dict(sampler=FrameGroupedSampler(dataset)) if grouped else dict(shuffle=True, generator=g)
    loader = torch.utils.data.DataLoader(dataset, batch_size=32, num_workers=workers, collate_fn=collate,
                                         persistent_workers=workers > 0,
                                         worker_init_fn=keep_freed_buffers if keep_buffers else None, **order)
    return second_epoch_rate(loader, lambda b: len(b["pixel_values"]))


# ViTPose-S training at 256x192, batch 64, on one GPU, in crops/s. No measured figure of it is at hand
# here (no GPU: --gpu measures it where there is one). Source of the stated figure: the ViTPose authors
# measured ViTPose-B inference at "over 900 fps on a single A100 GPU" with batch 64 at 256x192, no flip
# test (github.com/ViTAE-Transformer/ViTPose/issues/4, where they say the paper, arXiv 2204.12484,
# was updated with it); a training step (forward, backward, update) costs about three forward passes, and
# ViTPose-S has about a quarter of ViTPose-B's compute (22 M against 86 M parameters on the same 192
# tokens): 900 / 3 x 4 = 1,200 crops/s, "on the order of a thousand" as issue 34 says.
GPU_RATE = 1200.0
GPU_RATE_SOURCE = ("ViTPose-B inference over 900 fps on one A100 (ViTPose issue #4, arXiv 2204.12484) / 3 for a "
                   "training step x 4 for the S model's compute: an estimate, not a measurement")


def gpu_arithmetic(per_core: float, cores: int, rate: float, source: str) -> str:
    import math

    need = math.ceil(rate / per_core) if per_core > 0 else 0
    return (f"gpu     ViTPose-S training at {rate:.0f} crops/s ({source}) needs {need} loader cores at "
            f"{per_core:.0f} crops/s per core; this machine's {cores} deliver {per_core * cores:.0f} crops/s, "
            f"{per_core * cores / rate:.0%} of it")


def step_figures(size: str, batch: int, steps: int, device: str) -> None:
    import torch

    from flypose_data.train.pose import build_pose_model, heatmap_loss

    torch.manual_seed(0)
    model = build_pose_model(size).to(device).train()
    x = torch.rand(batch, 3, 256, 192, device=device)
    t_hm = torch.rand(batch, 17, 64, 48, device=device)
    w = torch.ones(batch, 17, device=device)
    med, mem = time_steps(model, lambda m: heatmap_loss(m(pixel_values=x).heatmaps.float(), t_hm, w), 1.0, steps,
                          device, lr=5e-4)
    params = sum(p.numel() for p in model.parameters()) / 1e6
    print(f"step    ViTPose-{size} ({params:.2f} M params) 256x192 batch {batch} on {device}: median {med:.3f} s/step, "
          f"{batch / med:.1f} images/s{mem}")


def main() -> None:
    import os

    args = training_arguments(frames=40, steps=6)
    rate, source = (args.gpu_rate, "given with --gpu-rate") if args.gpu_rate else (GPU_RATE, GPU_RATE_SOURCE)
    if args.gpu:
        step_figures("s", 64, args.steps, "cuda")
        return
    from flypose_data.train.pose import PoseDataset

    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as tmp:
        coco = _frames(Path(tmp), args.frames)
        data = PoseDataset(coco, images_root=tmp, augment=True)
        from flypose_data.utils.jpeg_region import region_decoder

        found = region_decoder()
        decoding = f"windows decoded by {found.library}" if found else "no libturbojpeg 3: whole frames"
        per_core = {}
        for workers in sorted({1, 2, cores}):
            f = measured_in_rounds(__file__, KINDS, args.rounds, coco, tmp, workers)
            per_core[workers] = (median(f["shuffled"]) / workers, median(f["grouped"]) / workers)
            print(f"crops   {len(data)} persons of {args.frames} photograph-like 1920x1080 frames, {workers} worker(s), "
                  f"crops/s, median (range) of {args.rounds} round(s): PoseDataset shuffled {spread(f['shuffled'])} "
                  f"({decoding}), decoding whole frames {spread(f['shuffled_frames'])}, "
                  f"frame-grouped {spread(f['grouped'])}; the whole-frame Compose {spread(f['whole'])}; bare imread + "
                  f"warpAffine {spread(f['bare'])}, with freed buffers kept {spread(f['bare_kept'])}")
            print(f"ratio   {workers} worker(s), round by round: shuffled {ratio_spread(f['shuffled'], f['bare'])} and "
                  f"grouped {ratio_spread(f['grouped'], f['bare'])} the bare minimum (against it with freed buffers "
                  f"kept: {ratio_spread(f['shuffled'], f['bare_kept'])} and {ratio_spread(f['grouped'], f['bare_kept'])}); "
                  f"decoding whole frames, shuffled {ratio_spread(f['shuffled_frames'], f['bare'])} and "
                  f"{ratio_spread(f['shuffled_frames'], f['bare_kept'])}; "
                  f"shuffled {ratio_spread(f['shuffled'], f['whole'])} the whole-frame way; per core: shuffled "
                  f"{median(f['shuffled']) / workers:.0f}, grouped {median(f['grouped']) / workers:.0f}")
        print(gpu_arithmetic(per_core[1][0], cores, rate, source + "; shuffled"))
        print(gpu_arithmetic(per_core[1][1], cores, rate, "the same; frame-grouped"))
    step_figures("tiny", 8, args.steps, "cpu")


if __name__ == "__main__":
    if sys.argv[1:2] == ["--measure"]:  # a child of measured_in_child: one figure on its last line
        print(_measure(sys.argv[2], sys.argv[3], sys.argv[4], int(sys.argv[5])))
    else:
        main()
