"""What a model needs to be run as it was trained, saved with every checkpoint and ONNX file.

A checkpoint folder holds, beside `config.json` and the weights:
- `preprocessor_config.json`: the Hugging Face image processor that matches the training input,
  so `AutoImageProcessor.from_pretrained(folder)` (and `pipeline`) load it as any Hub model:
  RT-DETR: `RTDetrImageProcessor` at the training size, rescale 1/255, no normalisation, no pad;
  ViTPose: `VitPoseImageProcessor` at 256x192 with ImageNet mean/std.
- `flypose.json`: this toolkit's own record: kind, input size, resize mode, channel order, scale,
  mean/std, and for pose the crop padding and convention (`udp`). `predict` reads it (and the same
  keys from an ONNX file's metadata, which `export onnx` writes), so a model trained here runs
  with its own padding whatever the released model's default is.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ..utils.errors import FlyposeError

CONTRACT_FILE = "flypose.json"
IMAGENET_MEAN, IMAGENET_STD = [0.485, 0.456, 0.406], [0.229, 0.224, 0.225]
# the released FlyPose pose model's crop padding (its inference code); training here uses 1.25
RELEASED_POSE_PADDING = 1.1


def detector_contract(input_size: tuple[int, int], resize: str) -> dict[str, Any]:
    return {"kind": "detector", "input_size": [int(input_size[0]), int(input_size[1])], "resize": resize,
            "channels": "RGB", "scale": 1 / 255, "mean": None, "std": None}


def pose_contract(padding: float, input_size: tuple[int, int] = (256, 192)) -> dict[str, Any]:
    return {"kind": "pose", "input_size": [int(input_size[0]), int(input_size[1])], "padding": float(padding),
            "convention": "udp", "channels": "RGB", "scale": 1 / 255, "mean": IMAGENET_MEAN, "std": IMAGENET_STD}


def image_processor(contract: dict[str, Any]):
    """The Hugging Face image processor matching `contract`."""
    h, w = contract["input_size"]
    if contract["kind"] == "detector":
        RTDetrImageProcessor = _quiet_import("RTDetrImageProcessor")
        return RTDetrImageProcessor(size={"height": h, "width": w}, do_resize=True, do_rescale=True,
                                    rescale_factor=contract["scale"], do_normalize=False, do_pad=False)
    VitPoseImageProcessor = _quiet_import("VitPoseImageProcessor")
    return VitPoseImageProcessor(size={"height": h, "width": w}, do_rescale=True, rescale_factor=contract["scale"],
                                 do_normalize=True, image_mean=contract["mean"], image_std=contract["std"])


def save_contract(folder: Path, contract: dict[str, Any]) -> None:
    """`flypose.json` and `preprocessor_config.json` into a checkpoint folder."""
    image_processor(contract).save_pretrained(folder)
    (folder / CONTRACT_FILE).write_text(json.dumps(contract, indent=2, sort_keys=True) + "\n")


def read_contract(path: str | Path) -> dict[str, Any] | None:
    """The contract of a checkpoint folder or an ONNX file, or None where it has none (the released
    models, and checkpoints written before the contract was saved)."""
    path = Path(path)
    if path.is_dir():
        f = path / CONTRACT_FILE
        if not f.is_file():
            return None
        try:
            return json.loads(f.read_text())
        except (OSError, ValueError) as exc:
            raise FlyposeError(f"{f}: not readable JSON ({exc}); delete it or restore it from the run") from None
    if path.suffix.lower() == ".onnx" and path.is_file():
        import onnx

        try:
            model = onnx.load(str(path), load_external_data=False)
        except Exception as exc:  # onnx raises its own DecodeError for a damaged file
            raise FlyposeError(f"{path}: not a readable ONNX file ({exc})") from None
        meta = {p.key: p.value for p in model.metadata_props}
        return json.loads(meta["flypose"]) if "flypose" in meta else None
    return None


def _quiet_import(name: str):
    """transformers' image processor class `name`. Without torchvision (this project installs
    none: see the README) transformers falls back to the PIL one of the same behaviour and says so
    on the log; the saved config names the class either backend loads, so the line is noise."""
    import transformers
    from transformers.utils import logging as hf_logging

    level = hf_logging.get_verbosity()
    hf_logging.set_verbosity_error()
    try:
        return getattr(transformers, name)
    finally:
        hf_logging.set_verbosity(level)
