"""`flypose-data train detector CONFIG.yaml`: RT-DETRv2 on a build's sets, evaluated per epoch.

A thin loop over HF transformers' RTDetrV2ForObjectDetection and accelerate (one CPU process by
default; `accelerate launch` or `torchrun` gives DDP over GPUs with the same code, AMP on GPU):
AdamW with the backbone at `backbone_lr_factor` x the learning rate and no weight decay on norms
and biases, gradient clipping, linear warm-up then a constant rate, EMA of the weights (used for
evaluation and the saved checkpoints, as the official recipe does), `loss: giou | nwd`.

Every epoch (and at the end) each evaluation set is predicted and scored with this project's own
evaluator (pycocotools-exact), and the eval-table layout is written from those saved outputs
(the paper's Table 2, with its image-weighted average); the checkpoint with the best weighted AP
is kept as `checkpoints/best`, the latest as `checkpoints/last` (resume from it with --resume).
"""

from __future__ import annotations

import copy
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.built_set import BuiltSet
from ..errors import FlyposeError
from ..io import atomic_write_bytes, write_json
from ..schema import read_checked_yaml

LOSSES = ("giou", "nwd")


@dataclass
class EvalSpec:
    """One evaluation set: a set of the config's build (or of another `build`), or a COCO `file`
    with its `images` folder (FlyPose-104's annotations.json, say)."""

    key: str                       # names its files under epoch-NNN/
    name: str
    average: bool = True
    set: str | None = None
    build: Path | None = None
    file: Path | None = None
    images: Path | None = None

    def open(self, default_build: Path) -> tuple[Any, Path, Path | None]:
        """(data for DetectionDataset, its ground-truth file, images root or None)."""
        if self.file is not None:
            if not self.file.is_file():
                raise FlyposeError(f"evaluation set {self.name!r}: {self.file} not found")
            return self.file, self.file, self.images
        built = BuiltSet(self.build or default_build, self.set)
        return built, built.file, None


@dataclass
class DetectorConfig:
    """What a training config holds (schemas/train-detector.schema.json); paths are resolved
    against the config file's folder."""

    path: Path
    build: Path
    train: str
    eval: list[EvalSpec]
    output: Path
    model_size: str | None = "s"
    checkpoint: Path | None = None
    input_size: tuple[int, int] = (1280, 1280)
    resize: str = "plain"
    augment: str | None = "aerial_detection"
    dont_care: str = "fill_mean"
    epochs: int = 1
    max_steps: int | None = None
    batch_size: int = 4
    lr: float = 1e-4
    backbone_lr_factor: float = 0.1
    weight_decay: float = 1e-4
    clip_grad_norm: float = 0.1
    warmup_steps: int = 2000
    ema_decay: float | None = 0.9999
    ema_warmup_steps: int = 2000
    loss: str = "giou"
    nwd_constant: float = 12.8
    nwd_in_matcher: bool = False
    max_dets: Any = field(default_factory=lambda: [1, 10, 100])
    score_threshold: float = 0.0
    num_workers: int = 0
    seed: int = 0
    mixed_precision: str = "auto"
    device: str = "auto"
    log_every: int = 1
    name: str = "detector"

    @classmethod
    def load(cls, path: str | Path) -> "DetectorConfig":
        path = Path(path)
        data = read_checked_yaml(path, "train-detector")
        base = path.resolve().parent
        model = data.get("model", {})
        size = data.get("input_size", 1280)
        input_size = (size, size) if isinstance(size, int) else (int(size[0]), int(size[1]))
        evals = [_eval_spec(e, base) for e in data.get("eval", [])]
        ema = data.get("ema", {"decay": 0.9999, "warmup_steps": 2000})
        known = {k: data[k] for k in ("resize", "dont_care", "epochs", "max_steps", "batch_size", "lr",
                                      "backbone_lr_factor", "weight_decay", "clip_grad_norm", "warmup_steps",
                                      "loss", "nwd_constant", "nwd_in_matcher", "max_dets", "score_threshold",
                                      "num_workers", "seed", "mixed_precision", "device", "log_every", "name")
                 if k in data}
        cfg = cls(path=path, build=(base / data["build"]).resolve(), train=data["train"], eval=evals,
                  output=(base / data["output"]).resolve(), model_size=model.get("size", "s"),
                  checkpoint=(base / model["checkpoint"]).resolve() if model.get("checkpoint") else None,
                  input_size=input_size, augment=None if data.get("augment", "aerial_detection") in (None, "none")
                  else _preset(base, data.get("augment", "aerial_detection")),
                  ema_decay=ema.get("decay") if ema else None,
                  ema_warmup_steps=ema.get("warmup_steps", 2000) if ema else 0, **known)
        if cfg.loss not in LOSSES:
            raise FlyposeError(f"{path}: loss {cfg.loss!r}: choose one of {', '.join(LOSSES)}")
        return cfg


def _eval_spec(entry: Any, base: Path) -> EvalSpec:
    if isinstance(entry, str):
        return EvalSpec(key=entry, name=entry, set=entry)
    if "file" in entry:
        file = (base / entry["file"]).resolve()
        key = entry.get("name", file.stem)
        return EvalSpec(key=_safe_key(key), name=entry.get("name", key), average=entry.get("average", True),
                        file=file, images=(base / entry["images"]).resolve() if entry.get("images") else None)
    return EvalSpec(key=entry["set"], name=entry.get("name", entry["set"]), average=entry.get("average", True),
                    set=entry["set"], build=(base / entry["build"]).resolve() if entry.get("build") else None)


def _safe_key(name: str) -> str:
    import re

    return re.sub(r"[^A-Za-z0-9_.-]+", "-", name).strip("-") or "set"


def _preset(base: Path, name: str) -> str:
    from ..augment import PRESETS

    return name if name in PRESETS else str((base / name).resolve())


class EMA:
    """Exponential moving average of the weights, with the official warm-up of its decay:
    decay * (1 - exp(-updates / warmup_steps))."""

    def __init__(self, model, decay: float, warmup_steps: int):
        import torch

        self.module = copy.deepcopy(model).eval()
        for p in self.module.parameters():
            p.requires_grad_(False)
        self.decay, self.warmup_steps, self.updates = decay, max(1, warmup_steps), 0
        self._torch = torch

    def update(self, model) -> None:
        self.updates += 1
        d = self.decay * (1 - math.exp(-self.updates / self.warmup_steps))
        with self._torch.no_grad():
            for ema_v, v in zip(self.module.state_dict().values(), model.state_dict().values()):
                if ema_v.dtype.is_floating_point:
                    ema_v.mul_(d).add_(v.detach(), alpha=1 - d)
                else:
                    ema_v.copy_(v)


def parameter_groups(model, lr: float, backbone_factor: float, weight_decay: float) -> list[dict]:
    """Backbone at backbone_factor x lr; no weight decay on norms and biases (official recipe)."""
    groups: dict[tuple[bool, bool], list] = {}
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        backbone = ".backbone." in f".{name}"
        no_decay = p.ndim <= 1 or "norm" in name or name.endswith(".bias")
        groups.setdefault((backbone, no_decay), []).append(p)
    return [{"params": ps, "lr": lr * (backbone_factor if bb else 1.0), "weight_decay": 0.0 if nd else weight_decay,
             "name": f"{'backbone' if bb else 'rest'}{'/no_decay' if nd else ''}"}
            for (bb, nd), ps in sorted(groups.items())]


@dataclass
class TrainResult:
    output: Path
    steps: int
    epochs: int
    best_ap: float | None
    tables: list[Path]
    log: Path


def train_detector(config: DetectorConfig | str | Path, resume: bool = False, progress: bool = False,
                   eval_only: bool = False) -> TrainResult:
    import torch
    from accelerate import Accelerator
    from tqdm import tqdm

    from .detection_data import DetectionDataset, collate
    from .models import build_detector
    from .nwd import nwd_loss_function

    from transformers.utils import logging as hf_logging

    hf_logging.disable_progress_bar()  # its 'Writing model shards' bar on every checkpoint
    cfg = config if isinstance(config, DetectorConfig) else DetectorConfig.load(config)
    out = cfg.output
    last_dir, best_dir = out / "checkpoints" / "last", out / "checkpoints" / "best"
    if resume and not (last_dir / "trainer_state.pt").is_file():
        raise FlyposeError(f"--resume: no checkpoint in {last_dir}; train without --resume first")
    if not resume and not eval_only and (out / "log.jsonl").exists():
        raise FlyposeError(f"{out} holds an earlier run (log.jsonl); pass --resume to continue it, or choose "
                           "another 'output'")
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    mixed = cfg.mixed_precision if cfg.mixed_precision != "auto" else ("bf16" if torch.cuda.is_available() else "no")
    accelerator = Accelerator(mixed_precision=mixed, cpu=cfg.device == "cpu")

    train_set = DetectionDataset(BuiltSet(cfg.build, cfg.train), cfg.input_size, resize=cfg.resize,
                                 augment=cfg.augment, dont_care=cfg.dont_care, seed=cfg.seed)
    if not len(train_set):
        raise FlyposeError(f"{cfg.path}: the train set {cfg.train!r} has no images to train on")
    eval_sets = {e.key: e.open(cfg.build) for e in cfg.eval}  # names checked before any step
    if eval_only:
        if not cfg.eval:
            raise FlyposeError(f"{cfg.path}: --eval-only needs 'eval' sets")
        model = build_detector(cfg.model_size, cfg.checkpoint)
        table = evaluate_epoch(model, cfg, eval_sets, cfg.output / "epoch-000")
        return TrainResult(output=cfg.output, steps=0, epochs=0, best_ap=table.average.get("AP"),
                           tables=[cfg.output / "epoch-000" / "table.md"], log=cfg.output / "epoch-000" / "table.json")
    model = build_detector(cfg.model_size, last_dir if resume else cfg.checkpoint)
    loss_fn = None
    if cfg.loss == "nwd":
        loss_fn = nwd_loss_function(cfg.input_size, cfg.nwd_constant, cfg.nwd_in_matcher)
        model.loss_function = loss_fn
    optimizer = torch.optim.AdamW(parameter_groups(model, cfg.lr, cfg.backbone_lr_factor, cfg.weight_decay),
                                  lr=cfg.lr)
    warmup = max(1, cfg.warmup_steps)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: min(1.0, (step + 1) / warmup))
    generator = torch.Generator().manual_seed(cfg.seed)
    loader = torch.utils.data.DataLoader(train_set, batch_size=cfg.batch_size, shuffle=True, collate_fn=collate,
                                         num_workers=cfg.num_workers, generator=generator, drop_last=False)
    model, optimizer, loader, scheduler = accelerator.prepare(model, optimizer, loader, scheduler)
    ema = EMA(accelerator.unwrap_model(model), cfg.ema_decay, cfg.ema_warmup_steps) if cfg.ema_decay else None
    step, start_epoch, best_ap = 0, 0, None
    if resume:
        state = torch.load(last_dir / "trainer_state.pt", weights_only=False)
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        step, start_epoch, best_ap = state["step"], state["epoch"], state.get("best_ap")
        generator.set_state(state["generator"])
        if ema is not None and state.get("ema") is not None:
            ema.module.load_state_dict(state["ema"])
            ema.updates = state["ema_updates"]
    log_path = out / "log.jsonl"
    out.mkdir(parents=True, exist_ok=True)
    tables: list[Path] = []
    epochs_done = start_epoch
    done = cfg.max_steps is not None and step >= cfg.max_steps
    with open(log_path, "a", encoding="utf-8") as log:
        for epoch in range(start_epoch, cfg.epochs):
            if done:
                break
            train_set.set_epoch(epoch)
            model.train()
            bar = tqdm(loader, desc=f"epoch {epoch + 1}/{cfg.epochs}", disable=not progress, leave=False)
            t0 = time.perf_counter()
            for batch in bar:
                outputs = model(pixel_values=batch["pixel_values"], labels=batch["labels"])
                accelerator.backward(outputs.loss)
                if cfg.clip_grad_norm:
                    accelerator.clip_grad_norm_(model.parameters(), cfg.clip_grad_norm)
                optimizer.step()
                scheduler.step()
                optimizer.zero_grad()
                if ema is not None:
                    ema.update(accelerator.unwrap_model(model))
                step += 1
                if step % cfg.log_every == 0 and accelerator.is_main_process:
                    terms = {k: float(v.detach()) for k, v in sorted(outputs.loss_dict.items())}
                    rates = {g["name"].split("/")[0]: g["lr"] for g in optimizer.param_groups}
                    entry = {"step": step, "epoch": epoch + 1, "loss": float(outputs.loss.detach()),
                             "lr": rates.get("rest"), "lr_backbone": rates.get("backbone"),
                             "seconds": round(time.perf_counter() - t0, 3), **terms}
                    log.write(json.dumps(entry) + "\n")
                    log.flush()
                    bar.set_postfix(loss=f"{entry['loss']:.3f}")
                t0 = time.perf_counter()
                if cfg.max_steps is not None and step >= cfg.max_steps:
                    done = True
                    break
            epochs_done = epoch + 1
            scored = ema.module if ema is not None else accelerator.unwrap_model(model)
            if accelerator.is_main_process:
                table = evaluate_epoch(scored, cfg, eval_sets, out / f"epoch-{epoch + 1:03d}") if cfg.eval else None
                ap = table.average.get("AP") if table is not None else None
                if table is not None:
                    tables.append(out / f"epoch-{epoch + 1:03d}" / "table.md")
                    log.write(json.dumps({"epoch": epoch + 1, "step": step, "eval": table.to_dict()}) + "\n")
                    log.flush()
                if ap is not None and (best_ap is None or ap > best_ap):
                    best_ap = ap
                    _save(scored, optimizer, scheduler, generator, ema, step, epoch + 1, best_ap, best_dir)
                    write_json(best_dir / "best.json", {"epoch": epoch + 1, "step": step, "weighted_AP": ap})
                _save(scored, optimizer, scheduler, generator, ema, step, epoch + 1, best_ap, last_dir)
    return TrainResult(output=out, steps=step, epochs=epochs_done, best_ap=best_ap, tables=tables, log=log_path)


def _save(model, optimizer, scheduler, generator, ema, step: int, epoch: int, best_ap, folder: Path) -> None:
    """A save_pretrained folder plus the optimizer state, written beside and moved in last."""
    import shutil

    import torch

    tmp = folder.with_name(f".{folder.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    model.save_pretrained(tmp)
    torch.save({"optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(), "step": step,
                "epoch": epoch, "best_ap": best_ap, "generator": generator.get_state(),
                "ema": ema.module.state_dict() if ema is not None else None,
                "ema_updates": ema.updates if ema is not None else 0}, tmp / "trainer_state.pt")
    old = folder.with_name(f".{folder.name}.old")
    shutil.rmtree(old, ignore_errors=True)
    if folder.exists():
        folder.rename(old)
    tmp.rename(folder)
    shutil.rmtree(old, ignore_errors=True)


# ---------------------------------------------------------------- prediction and per-epoch evaluation


def predict_set(model, data: Any, input_size: tuple[int, int], resize: str = "plain",
                batch_size: int = 4, score_threshold: float = 0.0, images_root: Path | None = None) -> list[dict]:
    """COCO results for every image of a built set: every query's box and score (the evaluator's
    per-image cap keeps the top ones), boxes mapped back to the image and clipped to it."""
    import torch

    from .detection_data import DetectionDataset, collate

    dataset = DetectionDataset(data, input_size, images_root=images_root, resize=resize, augment=None,
                               dont_care="background")
    cat_id = person_category_id(dataset.persons.header)
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False, collate_fn=collate)
    results: list[dict] = []
    device = next(model.parameters()).device
    model.eval()
    with torch.no_grad():
        for batch in loader:
            outputs = model(pixel_values=batch["pixel_values"].to(device))
            scores = outputs.logits[..., 0].sigmoid().float().cpu().numpy()
            boxes = outputs.pred_boxes.float().cpu().numpy()
            for label, resize_of, sc, bx in zip(batch["labels"], batch["resize"], scores, boxes):
                results += _results(int(label["image_id"]), label["orig_size"].tolist(), resize_of, sc, bx,
                                    input_size, cat_id, score_threshold)
    return results


def _results(image_id: int, orig_size: list[int], resize, scores: np.ndarray, boxes: np.ndarray,
             input_size: tuple[int, int], cat_id: int, threshold: float) -> list[dict]:
    in_h, in_w = input_size
    xywh = np.stack([(boxes[:, 0] - boxes[:, 2] / 2) * in_w, (boxes[:, 1] - boxes[:, 3] / 2) * in_h,
                     boxes[:, 2] * in_w, boxes[:, 3] * in_h], 1)
    xywh = resize.invert_boxes(xywh)
    h, w = orig_size
    x0, y0 = np.clip(xywh[:, 0], 0, w), np.clip(xywh[:, 1], 0, h)
    x1, y1 = np.clip(xywh[:, 0] + xywh[:, 2], 0, w), np.clip(xywh[:, 1] + xywh[:, 3], 0, h)
    order = np.argsort(-scores, kind="stable")
    return [{"image_id": image_id, "category_id": cat_id, "score": round(float(scores[i]), 6),
             "bbox": [round(float(x0[i]), 2), round(float(y0[i]), 2), round(float(x1[i] - x0[i]), 2),
                      round(float(y1[i] - y0[i]), 2)]}
            for i in order.tolist() if scores[i] >= threshold and x1[i] > x0[i] and y1[i] > y0[i]]


def person_category_id(header: dict) -> int:
    cats = header.get("categories") or [{"id": 1, "name": "person"}]
    return next((c["id"] for c in cats if c.get("name") == "person"), cats[0]["id"])


def evaluate_epoch(model, cfg: DetectorConfig, eval_sets: dict[str, tuple[Any, Path, Path | None]], folder: Path):
    """Predictions and `eval --json` outputs per evaluation set, then the eval-table over them."""
    import yaml

    from ..eval_table import format_markdown, run_suite
    from ..evaluate import evaluate

    folder.mkdir(parents=True, exist_ok=True)
    sets = []
    for spec in cfg.eval:
        data, gt_file, images_root = eval_sets[spec.key]
        preds = predict_set(model, data, cfg.input_size, cfg.resize, cfg.batch_size, cfg.score_threshold,
                            images_root)
        pred_path = write_json(folder / f"predictions-{spec.key}.json", preds)
        result = evaluate(gt_file, pred_path, "bbox", max_dets=cfg.max_dets)
        write_json(folder / f"eval-{spec.key}.json", result.to_dict(), indent=True)
        sets.append({"name": spec.name, "from": f"eval-{spec.key}.json", "average": spec.average})
    suite = folder / "table.yaml"
    atomic_write_bytes(suite, yaml.safe_dump({"name": f"{cfg.name} ({folder.name})", "type": "bbox",
                                              "max_dets": cfg.max_dets, "sets": sets}, sort_keys=False).encode())
    table = run_suite(suite)
    atomic_write_bytes(folder / "table.md", (format_markdown(table) + "\n").encode())
    write_json(folder / "table.json", table.to_dict(), indent=True)
    return table
