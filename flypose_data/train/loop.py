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
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Protocol

import numpy as np

from ..utils.errors import FlyposeError, first_line
from ..utils.io import write_json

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


# augment.PRESETS' names, here so that reading a config does not import albumentations (and torch):
# a refusal of the run folder comes before anything heavy (tests/test_recipes_official.py checks)
PRESET_NAMES = ("aerial_detection", "aerial_pose")


def preset_path(base: Path, name: str) -> str:
    return name if name in PRESET_NAMES else str((base / name).resolve())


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

    def eval_images(self) -> list[tuple[str, Any, Any]]: ...  # (set name, PersonSet, locator), after check_eval_sets

    model_type: str                              # the checkpoint kind it takes ('rt_detr_v2', 'vitpose')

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


LINE_EVERY_S = 60.0  # a progress line inside an epoch, without a terminal, at most this often


@dataclass
class TrainResult:
    output: Path
    steps: int
    epochs: int
    best_score: float | None
    tables: list[Path]
    log: Path
    steps_this_run: int = 0   # steps trained by this call (a resume continues the run's count)


def schedule(warmup_steps: int, steps_per_epoch: int, milestones: list[int], gamma: float):
    """The learning-rate factor of a step: linear warm-up, then x gamma after each milestone epoch."""
    warmup = max(1, warmup_steps)

    def factor(step: int) -> float:
        epoch = step // max(1, steps_per_epoch)
        return min(1.0, (step + 1) / warmup) * gamma ** sum(1 for m in milestones if epoch >= m)

    return factor


def cpu_threads(num_workers: int, cores: int | None = None) -> int | None:
    """Torch's intra-op threads for CPU training: the cores less those the data loading needs (the
    main process's own loading, or the workers), at least 1; None where the user set
    OMP_NUM_THREADS (theirs is kept). Torch's default, every core, oversubscribes them: on this
    project's 2-core machine the sample detector config took 30 s with it and 19 s with one thread
    while another process was busy (18.6 s and 15.5 s on a quiet machine)."""
    if os.environ.get("OMP_NUM_THREADS"):
        return None
    cores = cores or os.cpu_count() or 1
    return max(1, cores - max(num_workers, 1))


def _notify(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr, flush=True)


def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def run_training(task: Task, resume: bool = False, progress: bool = False, eval_only: bool = False,
                 notify: Callable[[str], None] = _notify, say: Callable[[str], None] | None = _say) -> TrainResult:
    """Train (or with `eval_only` score) `task`. Every input is checked before the first step: the
    run folder, the starting checkpoint's kind, the eval sets and their images, the train set (it
    must hold a person) and its images on disk. An image found damaged while training (truncated,
    undecodable) is skipped, passed to `notify` and counted in the log, whatever the worker count."""
    cfg = task.cfg
    out = cfg.output
    last_dir, best_dir = out / "checkpoints" / "last", out / "checkpoints" / "best"
    log_path = out / "log.jsonl"
    has_checkpoint = (last_dir / "trainer_state.pt").is_file()
    start_over = False
    # the run folder first, before torch is even imported: a refusal here takes no time
    if not eval_only:
        if resume and not has_checkpoint and not log_path.exists():
            raise FlyposeError(f"--resume: no checkpoint in {last_dir}; train without --resume first")
        if not has_checkpoint and log_path.exists():
            start_over = True  # killed before its first checkpoint: nothing to continue, nothing to lose
        elif not resume and log_path.exists():
            raise FlyposeError(f"{out} holds an earlier run (log.jsonl); pass --resume to continue it, or choose "
                               "another 'output'")
    import torch
    from accelerate import Accelerator
    from accelerate.utils import gather_object
    from tqdm import tqdm
    from .models import checkpoint_kind, quiet_hub_bars

    quiet_hub_bars()
    if cfg.checkpoint is not None:
        kind = checkpoint_kind(cfg.checkpoint, "model.checkpoint")
        if kind != task.model_type:
            raise FlyposeError(f"{cfg.path}: model.checkpoint {cfg.checkpoint} is a {kind} checkpoint; this training "
                               f"takes a {task.model_type} one")
    task.check_eval_sets()  # a wrong set name is an error before any step
    for name, persons, images in task.eval_images():
        _check_images_exist(persons, images, f"eval set {name!r}")
    if eval_only:
        score, entry = task.evaluate(task.build_model(cfg.checkpoint), out / "epoch-000")
        return TrainResult(out, 0, 0, score, [p for p in [entry.get("table")] if p], out / "epoch-000")
    train_set = task.train_dataset()
    if not len(train_set) or not (train_set.persons.iscrowd == 0).any():
        raise FlyposeError(f"{cfg.path}: the train set {cfg.train!r} has no person to train on (only don't-care "
                           "regions, or no annotation); check the recipe's filters")
    _check_images_exist(train_set.persons, train_set.images, f"train set {cfg.train!r}")
    resume = resume and not start_over
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    mixed = cfg.mixed_precision if cfg.mixed_precision != "auto" else ("bf16" if torch.cuda.is_available() else "no")
    # a machine without a GPU is a CPU run, DDP over gloo under torchrun included
    accelerator = Accelerator(mixed_precision=mixed,
                              cpu=cfg.device == "cpu" or (cfg.device == "auto" and not torch.cuda.is_available()))
    if start_over and accelerator.is_main_process:
        notify(f"{out}: an earlier run left log.jsonl but no checkpoint (killed before its first epoch ended?): "
               "starting over")
        log_path.unlink(missing_ok=True)
    if accelerator.device.type == "cpu":
        threads = cpu_threads(cfg.num_workers)
        if threads is not None:
            torch.set_num_threads(threads)
            if say is not None:
                say(f"CPU training: {threads} torch thread(s) on {os.cpu_count()} core(s) beside "
                    f"{cfg.num_workers} loader worker(s) (OMP_NUM_THREADS overrides)")
    # built as the run began (from model.checkpoint or at model.size), then given the checkpoint's raw
    # weights: a model built from the checkpoint folder itself steps differently in the last bits
    model = task.build_model(cfg.checkpoint)
    state = _load_state(last_dir / "trainer_state.pt", model) if resume else None
    optimizer = torch.optim.AdamW(task.parameter_groups(model), lr=cfg.lr)
    generator = torch.Generator().manual_seed(cfg.seed)
    loader = torch.utils.data.DataLoader(_SkipDamaged(train_set), batch_size=cfg.batch_size, shuffle=True,
                                         collate_fn=_CollateGood(task.collate), num_workers=cfg.num_workers,
                                         generator=generator, drop_last=False)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, schedule(cfg.warmup_steps, len(loader), cfg.lr_milestones, cfg.lr_gamma))
    model, optimizer, loader, scheduler = accelerator.prepare(model, optimizer, loader, scheduler)
    ema = EMA(accelerator.unwrap_model(model), cfg.ema_decay, cfg.ema_warmup_steps) if cfg.ema_decay else None
    step, start_epoch, skip_batches, best = 0, 0, 0, None
    if state is not None:
        try:
            optimizer.load_state_dict(state["optimizer"])
            scheduler.load_state_dict(state["scheduler"])
            generator.set_state(state["generator"])
            if ema is not None and state.get("ema") is not None:
                ema.module.load_state_dict(state["ema"])
                ema.updates = state["ema_updates"]
            _set_rng_state(state.get("rng"))
        except Exception as exc:  # torch's own ValueError/RuntimeError/KeyError on a state of another run
            raise FlyposeError(f"{last_dir / 'trainer_state.pt'}: does not fit this run ({first_line(exc)}); "
                               "continue with the config it was trained with, or start over in another "
                               "'output'") from None
        step, start_epoch, best = state["step"], state["epoch"], state.get("best")
        skip_batches = int(state.get("batches_done", 0))
        damaged = _damaged_weights(last_dir)
        if damaged and accelerator.is_main_process:
            notify(f"{damaged}; resuming from {last_dir / 'trainer_state.pt'} (whole: the raw weights, EMA, optimizer "
                   "and data order), which is all a resume reads; the next checkpoint writes the folder anew")
        if accelerator.is_main_process:
            _truncate_log(log_path, step)
    accelerator.wait_for_everyone()  # the log as the main process left it, before anyone appends
    out.mkdir(parents=True, exist_ok=True)
    tables: list[Path] = []
    first_step = step
    epochs_done = start_epoch
    done = cfg.max_steps is not None and step >= cfg.max_steps
    per_epoch = len(loader)
    # without a terminal to draw a bar on: one line per epoch, and one a minute inside a long one
    with open(log_path, "a", encoding="utf-8") as log:
        for epoch in range(start_epoch, cfg.epochs):
            if done:
                break
            # The epoch's sample order comes from `generator` as it is now; a checkpoint taken inside
            # the epoch keeps this state, so a resume draws the same order and skips what was done.
            epoch_generator = generator.get_state()
            train_set.set_epoch(epoch)
            model.train()
            batches = accelerator.skip_first_batches(loader, skip_batches) if skip_batches else loader
            batches_done = skip_batches
            skip_batches = 0
            bar = tqdm(batches, desc=f"epoch {epoch + 1}/{cfg.epochs}", disable=not progress, leave=False,
                       initial=batches_done, total=per_epoch)
            t0 = epoch_start = said_at = time.perf_counter()
            loss_sum, steps_in_epoch = 0.0, 0  # a tensor once summed: no device sync per step
            skipped: list[str] = []
            seen: list[int] = []
            for batch, damaged, indices in bar:
                batches_done += 1
                seen += indices
                for message in damaged:
                    if message not in skipped:
                        skipped.append(message)
                        notify(f"skipped a damaged image while training: {message}")
                if batch is None:  # every image of this batch was damaged
                    continue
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
                loss_sum, steps_in_epoch = loss_sum + loss.detach(), steps_in_epoch + 1
                now = time.perf_counter()
                if (not progress and say is not None and accelerator.is_main_process and now - said_at >= LINE_EVERY_S
                        and batches_done < per_epoch):
                    say(f"epoch {epoch + 1}/{cfg.epochs}, batch {batches_done}/{per_epoch}, step {step}: "
                        f"loss {float(loss.detach()):.4f} ({now - t0:.2f} s/step)")
                    said_at = now
                t0 = now
                if cfg.max_steps is not None and step >= cfg.max_steps:
                    done = True
                    break
            inside = batches_done < per_epoch  # stopped by max_steps before the epoch's end
            epochs_done = epoch if inside else epoch + 1
            # which samples each process trained on (DDP shards the loader: they should not overlap)
            per_process = gather_object([seen]) if accelerator.num_processes > 1 else [seen]
            if accelerator.is_main_process:
                everything = [i for part in per_process for i in part]
                log.write(json.dumps({"epoch": epoch + 1, "step": step, "processes": accelerator.num_processes,
                                      "samples_per_process": [len(p) for p in per_process],
                                      "distinct_samples": len(set(everything)), "samples": len(train_set),
                                      **({"skipped_images": skipped} if skipped else {})}) + "\n")
                log.flush()
            raw = accelerator.unwrap_model(model)
            scored = ema.module if ema is not None else raw
            if accelerator.is_main_process:
                score = None
                folder = out / f"epoch-{epoch + 1:03d}"
                rng = _rng_state()  # evaluation draws from the global generators: training's are put back
                if task.has_eval:
                    score, entry = task.evaluate(scored, folder)
                    _set_rng_state(rng)
                    if entry.get("table"):
                        tables.append(entry["table"])
                    log.write(json.dumps({"epoch": epoch + 1, "step": step, "eval": entry["eval"],
                                          **({"partial_epoch": True} if inside else {})}) + "\n")
                    log.flush()
                if say is not None and not progress:
                    pace = (f", mean loss {float(loss_sum) / steps_in_epoch:.4f}, "
                            f"{(time.perf_counter() - epoch_start) / steps_in_epoch:.2f} s/step" if steps_in_epoch else "")
                    say(f"epoch {epoch + 1}/{cfg.epochs} {'stopped at max_steps' if inside else 'done'}: step {step}"
                        + pace + (f", weighted AP {score:.4f}" if score is not None else ""))
                # where a resume starts: the next epoch, or this one's next batch in the same order
                saved = dict(optimizer=optimizer, scheduler=scheduler, generator=epoch_generator if inside else
                             generator.get_state(), ema=ema, raw=raw, step=step,
                             epoch=epoch if inside else epoch + 1, batches_done=batches_done if inside else 0,
                             rng=rng, contract=task.inference_contract())
                if score is not None and (best is None or score > best):
                    best = score
                    _save(scored, best_dir, best=best, **saved)
                    write_json(best_dir / "best.json", {"epoch": epoch + 1, "step": step, "score": score})
                _save(scored, last_dir, best=best, **saved)
            accelerator.wait_for_everyone()  # DDP: the others wait while the main process scores and saves
    return TrainResult(output=out, steps=step, epochs=epochs_done, best_score=best, tables=tables, log=log_path,
                       steps_this_run=step - first_step)


def _check_images_exist(persons: Any, images: Any, what: str) -> None:
    """Every image of a set on disk before the first step (a stat each: cheap, where a full decode
    of every image would cost minutes on a large set; a damaged one is met, and skipped, later)."""
    from ..core.built_set import missing_images

    missing_images(persons, images, what, "restore them or rebuild the set (nothing was trained)")


def _load_state(path: Path, model: Any) -> dict[str, Any]:
    """trainer_state.pt of checkpoints/last, whole, with the raw weights loaded into `model`."""
    import torch

    try:
        state = torch.load(path, weights_only=False)
    except Exception as exc:  # a truncated or foreign file: pickle's, zipfile's and torch's own errors
        raise FlyposeError(f"{path}: could not be read ({first_line(exc)}): the checkpoint is damaged; start over in "
                           "another 'output', or from checkpoints/best with model.checkpoint") from None
    missing = [k for k in ("model", "optimizer", "scheduler", "step", "epoch", "generator")
               if not isinstance(state, dict) or k not in state]
    if missing:
        raise FlyposeError(f"{path}: holds no {', '.join(missing)}: not a whole trainer state; start over in another "
                           "'output', or from checkpoints/best with model.checkpoint")
    try:
        model.load_state_dict(state["model"])  # the raw weights (the folder holds the EMA's)
    except Exception as exc:
        raise FlyposeError(f"{path}: its weights do not fit the model ({first_line(exc)})") from None
    return state


def _damaged_weights(folder: Path) -> str | None:
    """What is wrong with the checkpoint folder's own weights (the EMA's, for from_pretrained), or None."""
    from safetensors import safe_open

    for path in sorted(folder.glob("*.safetensors")):
        try:
            with safe_open(str(path), "np") as f:
                for key in f.keys():
                    f.get_slice(key)  # the header's offsets checked against the file's length
        except Exception as exc:  # safetensors' own SafetensorError, OSError
            return f"{path}: damaged ({first_line(exc)})"
    return None


def _truncate_log(log_path: Path, step: int) -> None:
    """The log as of the checkpoint being resumed: the lines a killed run wrote after it go, so the
    log reads as one run (no step twice)."""
    if not log_path.is_file():
        return
    kept = []
    for line in log_path.read_text(encoding="utf-8").splitlines():
        try:
            entry = json.loads(line)
        except ValueError:
            continue  # a line cut by the kill
        if isinstance(entry, dict) and entry.get("step", 0) <= step:
            kept.append(line)
    from ..utils.io import atomic_write_bytes

    atomic_write_bytes(log_path, "".join(f"{line}\n" for line in kept).encode())


class _Damaged:
    """What a training sample is when its image could not be read: the reason, for the loop."""

    def __init__(self, message: str):
        self.message = message


class _SkipDamaged:
    """The train set, with a damaged image's sample turned into `_Damaged` (in the loader's worker,
    where the read happens), so that any worker count skips and names it the same way."""

    def __init__(self, dataset: Any):
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> Any:
        try:
            return index, self.dataset[index]
        except FlyposeError as exc:
            return index, _Damaged(str(exc))


class _CollateGood:
    """The task's collate over a batch's readable samples: (batch or None, the damaged ones'
    reasons, the sample indices: which samples each process saw, for the epoch's log line)."""

    def __init__(self, collate: Callable[[list], Any]):
        self.collate = collate

    def __call__(self, items: list) -> tuple[Any, list[str], list[int]]:
        samples = [s for _, s in items]
        good = [s for s in samples if not isinstance(s, _Damaged)]
        return ((self.collate(good) if good else None), [s.message for s in samples if isinstance(s, _Damaged)],
                [i for i, _ in items])


def _rng_state() -> dict[str, Any]:
    """The global generators training draws from (RT-DETR's denoising queries use torch's)."""
    import random

    import torch

    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict[str, Any] | None) -> None:
    import random

    import torch

    if not state:
        return
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _save(model, folder: Path, *, optimizer, scheduler, generator, ema, raw, step: int, epoch: int, best,
          contract: dict[str, Any], batches_done: int = 0, rng: dict[str, Any] | None = None) -> None:
    """A save_pretrained folder (the evaluated weights: the EMA's when on) with its image processor
    and inference contract (train.contract), plus the state to resume, written beside and moved in
    last, so a kill leaves the previous checkpoint whole."""
    import shutil

    import torch

    from .contract import save_contract

    tmp = folder.with_name(f".{folder.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        model.save_pretrained(tmp)
        save_contract(tmp, contract)
        # epoch: the epoch a resume starts in; batches_done: how many of its batches are done;
        # generator: the loader's generator as that epoch began (so the same order is drawn)
        torch.save({"model": raw.state_dict(), "optimizer": optimizer.state_dict(),
                    "scheduler": scheduler.state_dict(), "step": step, "epoch": epoch, "best": best,
                    "batches_done": batches_done, "generator": generator, "rng": rng,
                    "ema": ema.module.state_dict() if ema is not None else None,
                    "ema_updates": ema.updates if ema is not None else 0}, tmp / "trainer_state.pt")
    except Exception as exc:  # disk full, a file-size limit: OSError, or safetensors' own error
        shutil.rmtree(tmp, ignore_errors=True)
        kept = f"the previous {folder.name} checkpoint is whole" if folder.exists() else "no checkpoint was kept"
        raise FlyposeError(f"{folder}: the checkpoint of epoch {epoch} could not be written ({first_line(exc)}); "
                           f"{kept}; free space (or raise the limit) and --resume") from None
    old = folder.with_name(f".{folder.name}.old")
    shutil.rmtree(old, ignore_errors=True)
    if folder.exists():
        folder.rename(old)
    tmp.rename(folder)
    shutil.rmtree(old, ignore_errors=True)
