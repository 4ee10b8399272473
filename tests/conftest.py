"""Shared fixtures: blank images of a given size, and native source layouts built from tests/data."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest

os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")
os.environ.setdefault("MPLBACKEND", "Agg")
# FiftyOne reads these at import: a database of the test run's own (each new one takes ~300 MB),
# removed at exit: registered before fiftyone starts its database, so it runs after the database
# has been stopped (atexit runs last-registered first).
_FO_DB = tempfile.mkdtemp(prefix="flypose-test-fiftyone-")
atexit.register(shutil.rmtree, _FO_DB, True)
os.environ["FIFTYONE_DATABASE_DIR"] = _FO_DB
os.environ.setdefault("FIFTYONE_DO_NOT_TRACK", "true")

DATA = Path(__file__).parent / "data"

# A split of each card that the generated layouts use (cards name no default split: a default
# would label a source's images with a split in silence)
A_SPLIT = {"coco_keypoints": "val2017", "coco_person": "val2017", "dronergbt": "Test", "heridal": "test",
           "hit_uav": "val", "hit_uav_xml": "val", "manipal_uav": "test", "okutama_action": "train",
           "seadronessee": "val", "tinyperson": "test", "uav_human": "test", "visdrone": "val", "vtsar": "test",
           "vtuav_det": "val"}


def write_image(path: Path, width: int, height: int, channels: int = 3) -> Path:
    """A small-entropy image with a real header of the given size."""
    path.parent.mkdir(parents=True, exist_ok=True)
    shape = (height, width) if channels == 1 else (height, width, channels)
    img = np.full(shape, 90, np.uint8)
    assert cv2.imwrite(str(path), img), path
    return path


def lay_out(labels: list[Path], label_dir: Path, image_dir: Path, ext: str, size: tuple[int, int],
            channels: int = 3) -> list[str]:
    """Copy real label files into `label_dir` and write a blank image of `size` for each; the stems."""
    label_dir.mkdir(parents=True, exist_ok=True)
    for f in labels:
        shutil.copy(f, label_dir / f.name)
        write_image(image_dir / f"{f.stem}{ext}", *size, channels=channels)
    return [f.stem for f in labels]


@pytest.fixture
def visdrone_split(tmp_path: Path) -> Path:
    """The three real VisDrone label files in their native split layout, with 1920x1080 JPEGs."""
    root = tmp_path / "VisDrone2019-DET-val"
    lay_out(sorted((DATA / "visdrone").glob("*.txt")), root / "annotations", root / "images", ".jpg", (1920, 1080))
    return root


@pytest.fixture
def hit_uav_json(tmp_path: Path) -> Path:
    root = tmp_path / "normal_json"
    (root / "annotations").mkdir(parents=True)
    shutil.copy(DATA / "hit_uav/normal_json/val.json", root / "annotations/val.json")
    for xml in (DATA / "hit_uav/normal_xml").glob("*.xml"):
        write_image(root / "val" / f"{xml.stem}.jpg", 640, 512, channels=1)
    return root


@pytest.fixture
def hit_uav_xml(tmp_path: Path) -> Path:
    root = tmp_path / "normal_xml"
    stems = lay_out(sorted((DATA / "hit_uav/normal_xml").glob("*.xml")), root / "Annotations", root / "JPEGImages",
                    ".jpg", (640, 512), channels=1)
    (root / "ImageSets/Main").mkdir(parents=True)
    (root / "ImageSets/Main/val.txt").write_text("\n".join(stems) + "\n")
    return root


@pytest.fixture
def manipal_split(tmp_path: Path) -> Path:
    root = tmp_path / "manipal_test"
    lay_out(sorted((DATA / "manipal_uav").glob("*.txt")), root / "Test Labels", root / "Test Samples", ".png", (1280, 720))
    return root


@pytest.fixture(scope="session")
def built_sample(tmp_path_factory) -> Path:
    """recipes/sample.yaml built once per test session (the training and predict tests read it)."""
    from flypose_data.build.merge import build

    out = tmp_path_factory.mktemp("built") / "sample"
    build(Path(__file__).resolve().parents[1] / "recipes/sample.yaml", out)
    return out


@pytest.fixture(scope="session")
def tiny_models(tmp_path_factory) -> dict[str, Path]:
    """Random-init tiny RT-DETRv2 and ViTPose checkpoints and their ONNX exports (predict, annotate)."""
    import torch
    from click.testing import CliRunner

    from flypose_data.cli import main
    from flypose_data.train.models import build_detector
    from flypose_data.train.pose import build_pose_model

    root = tmp_path_factory.mktemp("models")
    torch.manual_seed(0)
    build_detector("tiny").save_pretrained(root / "det")
    build_pose_model("tiny").save_pretrained(root / "pose")
    runner = CliRunner()
    for kind, extra in (("det", ["--input-size", "320"]), ("pose", [])):
        res = runner.invoke(main, ["export", "onnx", str(root / kind), "-o", str(root / f"{kind}.onnx"), *extra])
        assert res.exit_code == 0, res.output
    return {"det": root / "det", "pose": root / "pose", "det_onnx": root / "det.onnx", "pose_onnx": root / "pose.onnx"}


def headless_chromium(tmp_path: Path, width: int, height: int, logs: bool = False):
    """Debian's chromium through Debian's chromium-driver (nothing downloaded), headless, offline."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = "/usr/bin/chromium"
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                f"--user-data-dir={tmp_path / 'profile'}", f"--window-size={width},{height}"):
        opts.add_argument(arg)
    if logs:
        opts.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    return webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=opts)
