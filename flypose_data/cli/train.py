"""train detector|pose and export yolo|rtdetr-config|mmpose-config|onnx."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import click

from .options import images_root_option


@click.group("train")
def train_group() -> None:
    """Train the paper's models on built sets (needs the [train] extra: torch, transformers)."""


def _train(kind: str, config: Path, resume: bool, eval_only: bool) -> None:
    from ..train import require_train_extra

    require_train_extra()
    if kind == "detector":
        from ..train.detector import train_detector as run
    else:
        from ..train.pose import train_pose as run
    res = run(config, resume=resume, progress=sys.stderr.isatty(), eval_only=eval_only)
    if os.environ.get("RANK", "0") != "0":
        return  # under torchrun / accelerate launch the main process says what was done
    if eval_only:
        click.echo(f"scored the starting model; log {res.log}")
    elif res.steps_this_run != res.steps:
        click.echo(f"trained {res.steps_this_run} steps (the run is at step {res.steps}, {res.epochs} epoch(s) "
                   f"complete); log {res.log}")
    else:
        click.echo(f"trained {res.steps} steps, {res.epochs} epoch(s) complete; log {res.log}")
    if res.tables:
        click.echo(f"tables of {len(res.tables)} evaluation(s): {res.output}/epoch-NNN/table.md")
    table, title = _final_table(res, eval_only)
    if table is not None:
        click.echo(f"\n{title}: {table}\n{table.read_text(encoding='utf-8').rstrip()}")
    if res.best_score is not None and not eval_only:
        click.echo(f"best weighted AP {res.best_score:.4f}: {res.output / 'checkpoints' / 'best'}")


def _final_table(res, eval_only: bool) -> tuple[Path | None, str]:
    """The one table a run ends with: the best epoch's (the checkpoint a user exports), or the
    starting model's with --eval-only."""
    if eval_only or res.best_score is None:
        return (res.tables[-1], "the table") if res.tables else (None, "")
    from ..utils.io import read_json

    best = res.output / "checkpoints" / "best" / "best.json"
    epoch = read_json(best).get("epoch") if best.is_file() else None
    table = res.output / f"epoch-{epoch:03d}" / "table.md" if isinstance(epoch, int) else None
    if table is None or not table.is_file():
        return (res.tables[-1], "the last evaluation's table") if res.tables else (None, "")
    return table, f"the best epoch's table (epoch {epoch}, checkpoints/best)"


_RESUME = click.option("--resume", is_flag=True, help="Continue the run in the config's output folder from checkpoints/last.")


_EVAL_ONLY = click.option("--eval-only", is_flag=True,
                          help="Evaluate the starting model (model.checkpoint) on the eval sets; no training.")


@train_group.command("detector")
@click.argument("config", type=click.Path(path_type=Path))
@_RESUME
@_EVAL_ONLY
def train_detector_cmd(config, resume, eval_only):
    """RT-DETRv2 (GIoU or NWD loss) on a build's train set, evaluated per epoch on its test sets."""
    _train("detector", config, resume, eval_only)


@train_group.command("pose")
@click.argument("config", type=click.Path(path_type=Path))
@_RESUME
@_EVAL_ONLY
def train_pose_cmd(config, resume, eval_only):
    """ViTPose top-down on a build's pose set, evaluated per epoch on GT (and detected) boxes."""
    _train("pose", config, resume, eval_only)


@click.group("export")
def export_group() -> None:
    """A built set in the formats other trainers read."""


@export_group.command("yolo")
@click.argument("dataset", type=click.Path(path_type=Path))
@images_root_option("Not needed for a built set's file.")
@click.option("--dont-care", type=click.Choice(["fill", "list"]), default="fill", show_default=True,
              help="fill: don't-care regions filled in copies of their images; list: listed in dont_care.json.")
@click.option("--copy", is_flag=True, help="Copy the images instead of linking them.")
@click.option("--val", "val_set", type=click.Path(path_type=Path), help="A set to validate on: val.txt, data.yaml's val.")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True)
def export_yolo_cmd(dataset, images_root, dont_care, copy, val_set, output):
    """images/ (links), labels/ (class 0, normalised cx cy w h), images.txt, val.txt, data.yaml."""
    from ..export.trainers import export_yolo
    from ..utils.io import check_outputs

    check_outputs({"-o": output}, {"DATASET": dataset, "--val": val_set})
    click.echo(export_yolo(dataset, output, images_root=images_root, dont_care=dont_care, copy=copy, val=val_set,
                           val_images_root=images_root).summary())


def _config_export(name: str, what: str, help_text: str):
    """`export rtdetr-config` and `export mmpose-config`: TRAIN_SET [--val SET] -o DIR."""
    def command(train_set, val_set, output):
        from ..export import trainers as export

        click.echo(f"wrote {getattr(export, name)(train_set, output, val=val_set)}")

    command.__doc__ = help_text
    command = click.option("-o", "--output", type=click.Path(path_type=Path), required=True)(command)
    command = click.option("--val", "val_set", type=click.Path(path_type=Path), help=f"A built {what} to validate on.")(command)
    command = click.argument("train_set", type=click.Path(path_type=Path))(command)
    return command


export_group.command("rtdetr-config")(_config_export(
    "export_rtdetr_config", "set", "The official RT-DETRv2 repository's dataset yaml over built sets (num_classes 1)."))


export_group.command("mmpose-config")(_config_export(
    "export_mmpose_config", "pose set", "An mmpose 1.x top-down dataset config (Python) over built pose sets."))


@export_group.command("onnx")
@click.argument("checkpoint", type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True)
@click.option("--input-size", type=int, help="Detector input side, a multiple of 32 (default 1280, the released "
                                             "model's); not for a pose checkpoint (256x192).")
def export_onnx_cmd(checkpoint, output, input_size):
    """A detector or pose checkpoint as ONNX with the released FlyPose models' contract, checked with onnxruntime."""
    from ..train import require_train_extra

    require_train_extra()
    from ..train.onnx_export import export_onnx

    res = export_onnx(checkpoint, output, input_size=input_size)
    click.echo(f"wrote {res['output']} ({res['kind']}; onnxruntime vs PyTorch, largest difference: "
               + ", ".join(f"{name} {d:.1e}" for name, d in zip(res["checked"], res["max_abs_diff"])) + ")")
