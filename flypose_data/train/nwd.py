"""The Normalized Wasserstein Distance (Wang et al., arXiv 2110.13389) and its RT-DETRv2 loss.

Each box (cx, cy, w, h) is the Gaussian N([cx, cy], diag(w^2/4, h^2/4)); the squared 2-Wasserstein
distance of two such boxes is the squared distance of [cx, cy, w/2, h/2], and
NWD = exp(-sqrt(W2^2 + eps) / C) with C in pixels (12.8 by default, the official code's; eps 1e-7
as there). The loss is 1 - NWD. HF boxes are normalised to the network input, so they are turned
into input pixels (per axis) first: with normalised boxes and C = 12.8, NWD would be ~1 everywhere.

`nwd_loss_function` replaces every GIoU term of HF's RT-DETR loss (main, auxiliary, denoising,
encoder proposals) with `loss_nwd*`, at the weight the GIoU term had, and optionally the matcher's
-GIoU cost with -NWD. It reuses upstream's bookkeeping by swapping the criterion class for the
length of one call (transformers is pinned; tests/test_train_detector.py checks the keys).
"""

from __future__ import annotations

import contextlib
from typing import Any, Callable

import torch

NWD_CONSTANT = 12.8  # pixels; the official implementation's default (AI-TOD's mean object size)
EPS = 1e-7


def _to_pixels(boxes: torch.Tensor, size: tuple[int, int] | None) -> torch.Tensor:
    if size is None:
        return boxes
    h, w = size
    return boxes * boxes.new_tensor([w, h, w, h])


def nwd(boxes1: torch.Tensor, boxes2: torch.Tensor, constant: float = NWD_CONSTANT) -> torch.Tensor:
    """Elementwise NWD of two [N, 4] cxcywh tensors in pixels."""
    d = boxes1 - boxes2
    w2 = d[..., 0] ** 2 + d[..., 1] ** 2 + (d[..., 2] ** 2 + d[..., 3] ** 2) / 4
    return torch.exp(-torch.sqrt(w2 + EPS) / constant)


def nwd_pairwise(boxes1: torch.Tensor, boxes2: torch.Tensor, constant: float = NWD_CONSTANT) -> torch.Tensor:
    """[N, M] NWD of every box of `boxes1` against every box of `boxes2` (cxcywh, pixels)."""
    return nwd(boxes1[:, None, :], boxes2[None, :, :], constant)


def nwd_loss_function(image_size: tuple[int, int] | None = None, constant: float = NWD_CONSTANT,
                      in_matcher: bool = False) -> Callable[..., Any]:
    """A `model.loss_function` for RTDetrV2ForObjectDetection with NWD in place of GIoU.

    `image_size` (h, w) of the network input; None takes it from each call's `pixel_values`
    (the wrapper sets it per batch via `set_input_size`)."""
    from transformers.loss import loss_rt_detr as upstream

    state = {"size": image_size}

    class NWDMatcher(upstream.RTDetrHungarianMatcher):
        """Upstream's matcher (5 L1 + 2 focal class + 2 x box term) with -NWD as the box term."""

        @torch.no_grad()
        def forward(self, outputs, targets):
            from scipy.optimize import linear_sum_assignment

            batch, queries = outputs["logits"].shape[:2]
            out_bbox = outputs["pred_boxes"].flatten(0, 1)
            target_ids = torch.cat([v["class_labels"] for v in targets])
            target_bbox = torch.cat([v["boxes"] for v in targets])
            prob = torch.sigmoid(outputs["logits"].flatten(0, 1))[:, target_ids]
            neg = (1 - self.alpha) * (prob ** self.gamma) * (-(1 - prob + 1e-8).log())
            pos = self.alpha * ((1 - prob) ** self.gamma) * (-(prob + 1e-8).log())
            cost = (self.bbox_cost * torch.cdist(out_bbox, target_bbox, p=1) + self.class_cost * (pos - neg)
                    - self.giou_cost * nwd_pairwise(_to_pixels(out_bbox, state["size"]),
                                                    _to_pixels(target_bbox, state["size"]), constant))
            top = torch.finfo(cost.dtype).max
            cost = torch.nan_to_num(cost, nan=top, posinf=top, neginf=top).view(batch, queries, -1).cpu()
            sizes = [len(v["boxes"]) for v in targets]
            found = [linear_sum_assignment(c[i]) for i, c in enumerate(cost.split(sizes, -1))]
            return [(torch.as_tensor(i, dtype=torch.int64), torch.as_tensor(j, dtype=torch.int64)) for i, j in found]

    class NWDLoss(upstream.RTDetrLoss):
        def __init__(self, config):
            super().__init__(config)
            self.weight_dict["loss_nwd"] = self.weight_dict.pop("loss_giou")  # unlisted keys are dropped
            if in_matcher:
                self.matcher = NWDMatcher(config)

        def loss_boxes(self, outputs, targets, indices, num_boxes):
            idx = self._get_source_permutation_idx(indices)
            src = outputs["pred_boxes"][idx]
            target = torch.cat([t["boxes"][i] for t, (_, i) in zip(targets, indices)], dim=0)
            l1 = torch.nn.functional.l1_loss(src, target, reduction="none")
            value = 1 - nwd(_to_pixels(src, state["size"]), _to_pixels(target, state["size"]), constant)
            return {"loss_bbox": l1.sum() / num_boxes, "loss_nwd": value.sum() / num_boxes}

    def loss_function(*args: Any, **kwargs: Any):
        with _criterion(upstream, NWDLoss):
            return upstream.RTDetrForObjectDetectionLoss(*args, **kwargs)

    def set_input_size(size: tuple[int, int]) -> None:
        state["size"] = tuple(size)

    loss_function.set_input_size = set_input_size  # type: ignore[attr-defined]
    return loss_function


@contextlib.contextmanager
def _criterion(module: Any, cls: type):
    original = module.RTDetrLoss
    module.RTDetrLoss = cls
    try:
        yield
    finally:
        module.RTDetrLoss = original
