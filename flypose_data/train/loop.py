"""The one training loop of `train detector` and `train pose`: a task supplies the model, data,
loss, parameter groups and per-epoch evaluation; the loop does the rest the same way for both.

accelerate runs it (one CPU process by default; `accelerate launch` or `torchrun` gives DDP
over GPUs with the same code, AMP on GPU): AdamW over the task's parameter groups, gradient
clipping, linear warm-up then a step schedule (`lr_milestones` in epochs, `lr_gamma`), EMA of
the weights (evaluated and saved, as the official recipes do), a JSON-lines log with every loss
term by name and the learning rates, checkpoints `last` and `best` (by the task's score) as
`save_pretrained` folders plus the optimizer, scheduler, EMA, raw weights and data-order state,
and `--resume` from `last`.
"""

from __future__ import annotations

import copy
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ..errors import FlyposeError
from ..io import write_json

COMMON_KEYS = ("epochs", "max_steps", "batch_size", "lr", "weight_decay", "clip_grad_norm", "warmup_steps",
               "lr_milestones", "lr_gamma", "num_workers", "seed", "mixed_precision", "device", "log_every", "name")


@dataclass
class TrainConfig:
    """What both training configs hold; paths resolved against the config file's folder."""

    path: Path
    build: Path
    train: str
    output: Path
    model_size: str | None = None
    checkpoint: Path | None = None
    augment: str | None = None
    epochs: int = 1
    max_steps: int | None = None
    batch_size: int = 4
    lr: float = 1e-4
    weight_decay: float = 1e-4
    clip_grad_norm: float = 0.1
    warmup_steps: int = 2000
    lr_milestones: list[int] = field(default_factory=list)   # epochs after which the rate is multiplied by lr_gamma
    lr_gamma: float = 0.1
    ema_decay: float | None = 0.9999
    ema_warmup_steps: int = 2000
    num_workers: int = 0
    seed: int = 0
    mixed_precision: str = "auto"
    device: str = "auto"
    log_every: int = 1
    name: str = "run"

    @staticmethod
    def common(data: dict, path: Path, default_augment: str | None, default_ema: dict | bool) -> dict[str, Any]:
        base = path.resolve().parent
        model = data.get("model", {})
        ema = data.get("ema", default_ema)
        augment = data.get("augment", default_augment)
        return {"path": path, "build": (base / data["build"]).resolve(), "train": data["train"],
                "output": (base / data["output"]).resolve(), "model_size": model.get("size"),
                "checkpoint": (base / model["checkpoint"]).resolve() if model.get("checkpoint") else None,
                "augment": None if augment in (None, "none") else preset_path(base, augment),
                "ema_decay": ema.get("decay") if ema else None,
                "ema_warmup_steps": ema.get("warmup_steps", 2000) if ema else 0,
                **{k: data[k] for k in COMMON_KEYS if k in data}}


def preset_path(base: Path, name: str) -> str:
    from ..augment import PRESETS

    return name if name in PRESETS else str((base / name).resolve())


class Task(Protocol):
    """What a model family brings to the loop."""

    cfg: TrainConfig

    def build_model(self, checkpoint: Path | None) -> Any: ...

    def train_dataset(self) -> Any: ...          # a map-style dataset with set_epoch(epoch)

    def collate(self, batch: list) -> Any: ...

    def loss(self, model: Any, batch: Any) -> tuple[Any, dict[str, Any]]: ...   # total, terms by name

    def parameter_groups(self, model: Any) -> list[dict]: ...   # each with a "name"

    def evaluate(self, model: Any, folder: Path) -> tuple[float | None, dict[str, Any]]: ...  # score, log entry

    def check_eval_sets(self) -> None: ...

    @property
    def has_eval(self) -> bool: ...              # False: no per-epoch evaluation (no 'eval' sets)

    def inference_contract(self) -> dict[str, Any]: ...  # saved with every checkpoint (train.contract)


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


@dataclass
class TrainResult:
    output: Path
    steps: int
    epochs: int
    best_score: float | None
    tables: list[Path]
    log: Path


def schedule(warmup_steps: int, steps_per_epoch: int, milestones: list[int], gamma: float):
    """The learning-rate factor of a step: linear warm-up, then x gamma after each milestone epoch."""
    warmup = max(1, warmup_steps)

    def factor(step: int) -> float:
        epoch = step // max(1, steps_per_epoch)
        return min(1.0, (step + 1) / warmup) * gamma ** sum(1 for m in milestones if epoch >= m)

    return factor


def run_training(task: Task, resume: bool = False, progress: bool = False, eval_only: bool = False) -> TrainResult:
    import torch
    from accelerate import Accelerator
    from tqdm import tqdm
    from .models import quiet_hub_bars

    quiet_hub_bars()
    cfg = task.cfg
    out = cfg.output
    last_dir, best_dir = out / "checkpoints" / "last", out / "checkpoints" / "best"
    if resume and not (last_dir / "trainer_state.pt").is_file():
        raise FlyposeError(f"--resume: no checkpoint in {last_dir}; train without --resume first")
    if not resume and not eval_only and (out / "log.jsonl").exists():
        raise FlyposeError(f"{out} holds an earlier run (log.jsonl); pass --resume to continue it, or choose "
                           "another 'output'")
    task.check_eval_sets()  # a wrong set name is an error before any step
    if eval_only:
        score, entry = task.evaluate(task.build_model(cfg.checkpoint), out / "epoch-000")
        return TrainResult(out, 0, 0, score, [p for p in [entry.get("table")] if p], out / "epoch-000")
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    mixed = cfg.mixed_precision if cfg.mixed_precision != "auto" else ("bf16" if torch.cuda.is_available() else "no")
    accelerator = Accelerator(mixed_precision=mixed, cpu=cfg.device == "cpu")
    train_set = task.train_dataset()
    if not len(train_set):
        raise FlyposeError(f"{cfg.path}: the train set {cfg.train!r} has nothing to train on")
    model = task.build_model(last_dir if resume else cfg.checkpoint)  # its architecture; raw weights below
    state = torch.load(last_dir / "trainer_state.pt", weights_only=False) if resume else None
    if state is not None:
        model.load_state_dict(state["model"])  # the raw weights (the folder holds the EMA's)
    optimizer = torch.optim.AdamW(task.parameter_groups(model), lr=cfg.lr)
    generator = torch.Generator().manual_seed(cfg.seed)
    loader = torch.utils.data.DataLoader(train_set, batch_size=cfg.batch_size, shuffle=True, collate_fn=task.collate,
                                         num_workers=cfg.num_workers, generator=generator, drop_last=False)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, schedule(cfg.warmup_steps, len(loader), cfg.lr_milestones, cfg.lr_gamma))
    model, optimizer, loader, scheduler = accelerator.prepare(model, optimizer, loader, scheduler)
    ema = EMA(accelerator.unwrap_model(model), cfg.ema_decay, cfg.ema_warmup_steps) if cfg.ema_decay else None
    step, start_epoch, best = 0, 0, None
    if state is not None:
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        step, start_epoch, best = state["step"], state["epoch"], state.get("best")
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
                loss, terms = task.loss(model, batch)
                accelerator.backward(loss)
                if cfg.clip_grad_norm:
                    accelerator.clip_grad_norm_(model.parameters(), cfg.clip_grad_norm)
                optimizer.step()
                scheduler.step()
                optimizer.zero_grad()
                if ema is not None:
                    ema.update(accelerator.unwrap_model(model))
                step += 1
                if step % cfg.log_every == 0 and accelerator.is_main_process:
                    rates = {g["name"]: g["lr"] for g in optimizer.param_groups}
                    entry = {"step": step, "epoch": epoch + 1, "loss": float(loss.detach()),
                             "lr": max(rates.values()), "lrs": rates, "seconds": round(time.perf_counter() - t0, 3),
                             **{k: float(v.detach()) for k, v in sorted(terms.items())}}
                    log.write(json.dumps(entry) + "\n")
                    log.flush()
                    bar.set_postfix(loss=f"{entry['loss']:.3f}")
                t0 = time.perf_counter()
                if cfg.max_steps is not None and step >= cfg.max_steps:
                    done = True
                    break
            epochs_done = epoch + 1
            raw = accelerator.unwrap_model(model)
            scored = ema.module if ema is not None else raw
            if accelerator.is_main_process:
                score = None
                folder = out / f"epoch-{epoch + 1:03d}"
                if task.has_eval:
                    score, entry = task.evaluate(scored, folder)
                    if entry.get("table"):
                        tables.append(entry["table"])
                    log.write(json.dumps({"epoch": epoch + 1, "step": step, "eval": entry["eval"]}) + "\n")
                    log.flush()
                saved = dict(optimizer=optimizer, scheduler=scheduler, generator=generator, ema=ema, raw=raw,
                             step=step, epoch=epoch + 1, contract=task.inference_contract())
                if score is not None and (best is None or score > best):
                    best = score
                    _save(scored, best_dir, best=best, **saved)
                    write_json(best_dir / "best.json", {"epoch": epoch + 1, "step": step, "score": score})
                _save(scored, last_dir, best=best, **saved)
    return TrainResult(output=out, steps=step, epochs=epochs_done, best_score=best, tables=tables, log=log_path)


def _save(model, folder: Path, *, optimizer, scheduler, generator, ema, raw, step: int, epoch: int, best,
          contract: dict[str, Any]) -> None:
    """A save_pretrained folder (the evaluated weights: the EMA's when on) with its image processor
    and inference contract (train.contract), plus the state to resume, written beside and moved in
    last, so a kill leaves the previous checkpoint whole."""
    import shutil

    import torch

    from .contract import save_contract

    tmp = folder.with_name(f".{folder.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    model.save_pretrained(tmp)
    save_contract(tmp, contract)
    torch.save({"model": raw.state_dict(), "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
                "step": step, "epoch": epoch, "best": best, "generator": generator.get_state(),
                "ema": ema.module.state_dict() if ema is not None else None,
                "ema_updates": ema.updates if ema is not None else 0}, tmp / "trainer_state.pt")
    old = folder.with_name(f".{folder.name}.old")
    shutil.rmtree(old, ignore_errors=True)
    if folder.exists():
        folder.rename(old)
    tmp.rename(folder)
    shutil.rmtree(old, ignore_errors=True)
