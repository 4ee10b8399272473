"""The detector training wrapper (issue 13): NWD, the loss swap, the dataset, checkpoints, resume
and the per-epoch table, on tiny random-init models on CPU (real torch, real transformers)."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch  # a test dependency (the [train] extra): a missing one fails, never skips
import yaml
from click.testing import CliRunner

from flypose_data.cli import main
from flypose_data.core import BuiltSet
from flypose_data.train import nwd
from flypose_data.train.detection_data import DetectionDataset, Resize, collate, fill_dont_care
from flypose_data.train.detector import DetectorConfig, parameter_groups
from flypose_data.train.models import build_detector
from flypose_data.train.nwd import nwd_loss_function

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def sample(built_sample) -> Path:
    return built_sample


def test_nwd_against_a_hand_computation():
    a = torch.tensor([[10.0, 10.0, 4.0, 6.0], [50.0, 40.0, 8.0, 8.0]])
    b = torch.tensor([[12.0, 9.0, 6.0, 4.0], [50.0, 40.0, 8.0, 8.0]])
    # W2^2 = 2^2 + 1^2 + (2^2 + 2^2) / 4 = 7
    expected = [math.exp(-math.sqrt(7 + 1e-7) / 12.8), math.exp(-math.sqrt(1e-7) / 12.8)]
    assert nwd(a, b).tolist() == pytest.approx(expected, rel=1e-6)
    assert nwd(a, b, constant=1.0)[0].item() == pytest.approx(math.exp(-math.sqrt(7 + 1e-7)), rel=1e-6)


def _batch(sample: Path, n: int = 2, size: int = 160):
    data = DetectionDataset(BuiltSet(sample, "train"), (size, size), augment=None)
    return collate([data[i] for i in range(n)])


@pytest.mark.parametrize("in_matcher", [False, True])
def test_nwd_replaces_every_giou_term_and_gradients_flow(sample, in_matcher):
    torch.manual_seed(0)
    model = build_detector("tiny")
    batch = _batch(sample)
    plain = model(pixel_values=batch["pixel_values"], labels=batch["labels"])
    assert any(k.startswith("loss_giou") for k in plain.loss_dict)
    model.loss_function = nwd_loss_function((160, 160), 12.8, in_matcher=in_matcher)
    out = model(pixel_values=batch["pixel_values"], labels=batch["labels"])
    keys = set(out.loss_dict)
    assert not any(k.startswith("loss_giou") for k in keys)
    nwd_keys = {k for k in keys if k.startswith("loss_nwd")}
    assert nwd_keys == {k.replace("loss_giou", "loss_nwd") for k in plain.loss_dict if k.startswith("loss_giou")}
    assert "loss_nwd" in keys and any("_dn_" in k for k in nwd_keys) and any("_aux_" in k for k in nwd_keys)
    assert torch.isclose(out.loss, sum(out.loss_dict.values()))
    out.loss.backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads) and any(g.abs().sum() > 0 for g in grads)


def test_resize_and_labels_agree_with_a_hand_transform(sample):
    data = DetectionDataset(BuiltSet(sample, "test-visdrone"), (200, 300), augment=None)
    item = data[0]
    im, anns = data.items[0]
    box = next(a["bbox"] for a in anns if not a.get("iscrowd"))
    sx, sy = 300 / im["width"], 200 / im["height"]
    hand = [(box[0] + box[2] / 2) * sx / 300, (box[1] + box[3] / 2) * sy / 200, box[2] * sx / 300, box[3] * sy / 200]
    assert item["pixel_values"].shape == (3, 200, 300)
    assert item["labels"]["boxes"][0].tolist() == pytest.approx(hand, abs=1e-6)
    assert set(item["labels"]["class_labels"].tolist()) == {0}
    assert len(item["labels"]["boxes"]) == sum(1 for a in anns if not a.get("iscrowd"))
    letter = Resize.fit(400, 100, (200, 200), "letterbox")  # scale 0.5, 75 px bands above and below
    assert (letter.scale_x, letter.scale_y, letter.pad_x, letter.pad_y) == (0.5, 0.5, 0.0, 75.0)
    assert letter.apply_boxes(np.array([[40.0, 20.0, 10.0, 8.0]])).tolist() == [[20.0, 85.0, 5.0, 4.0]]
    assert letter.invert_boxes(letter.apply_boxes(np.array([[40.0, 20.0, 10.0, 8.0]]))).tolist() == [[40, 20, 10, 8]]


def test_dont_care_regions_are_filled_or_their_images_dropped(sample):
    img = np.zeros((10, 10, 3), np.uint8)
    img[:, 5:] = 200
    filled = fill_dont_care(img, [[0, 0, 2, 2]])
    assert filled[:2, :2].tolist() == [[[100, 100, 100]] * 2] * 2 and filled[5, 5].tolist() == [200] * 3
    assert img[0, 0].tolist() == [0, 0, 0]  # the input is not changed
    crowd_set = BuiltSet(sample, "train")
    keep = DetectionDataset(crowd_set, (160, 160), augment=None)
    drop = DetectionDataset(crowd_set, (160, 160), augment=None, dont_care="drop_images")
    with_crowd = sum(1 for _, anns in keep.items if any(a.get("iscrowd") for a in anns))
    assert with_crowd > 0 and drop.dropped_images == with_crowd and len(drop) == len(keep) - with_crowd


def test_augmentation_is_deterministic_per_seed_and_epoch(sample):
    data = DetectionDataset(BuiltSet(sample, "train"), (160, 160), augment="aerial_detection", seed=3)
    a, b = data[1], data[1]
    assert torch.equal(a["pixel_values"], b["pixel_values"])
    data.set_epoch(1)
    changed = [not torch.equal(data[i]["pixel_values"], DetectionDataset(
        BuiltSet(sample, "train"), (160, 160), augment="aerial_detection", seed=3)[i]["pixel_values"])
        for i in range(4)]
    assert any(changed)


def test_backbone_learning_rate_and_no_decay_groups():
    model = build_detector("tiny")
    groups = {g["name"]: g for g in parameter_groups(model, 1e-4, 0.1, 1e-4)}
    assert groups["backbone"]["lr"] == pytest.approx(1e-5) and groups["rest"]["lr"] == 1e-4
    assert groups["rest/no_decay"]["weight_decay"] == 0.0 and groups["rest"]["weight_decay"] == 1e-4
    counted = sum(len(g["params"]) for g in groups.values())
    assert counted == sum(1 for p in model.parameters() if p.requires_grad)
    # the official rule spares norm/bn parameters only: biases of convolutions and linears are decayed
    names = {id(p): n for n, p in model.named_parameters()}
    spared = {names[id(p)] for g in groups.values() if g["weight_decay"] == 0.0 for p in g["params"]}
    assert spared and all("norm" in n or "bn" in n for n in spared)
    decayed = {names[id(p)] for g in groups.values() if g["weight_decay"] > 0 for p in g["params"]}
    assert any(n.endswith(".bias") for n in decayed)
    wider = {g["name"]: g for g in parameter_groups(model, 1e-4, 0.1, 1e-4, "norm_and_bias")}
    assert len(wider["rest/no_decay"]["params"]) > len(groups["rest/no_decay"]["params"])


def test_loss_falls_when_overfitting_four_images(sample):
    torch.manual_seed(0)
    model = build_detector("tiny")
    model.loss_function = nwd_loss_function((160, 160), 3.2)
    batch = _batch(sample, n=4)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(40):
        out = model(pixel_values=batch["pixel_values"], labels=batch["labels"])
        out.loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        opt.zero_grad()
        losses.append(float(out.loss.detach()))
    assert np.mean(losses[-5:]) < 0.85 * np.mean(losses[:5]), losses  # 14.8 -> 11.1 when written


def _config(tmp_path: Path, sample: Path, **extra) -> Path:
    data = {"name": "t", "build": str(sample), "train": "train",
            "eval": [{"set": "test-visdrone", "name": "VisDrone"}, {"set": "test-pose", "name": "COCO", "average": False},
                     "test-aerial"],
            "output": str(tmp_path / "run"), "model": {"size": "tiny"}, "input_size": 160, "epochs": 1,
            "max_steps": 3, "batch_size": 2, "warmup_steps": 2, "ema": {"decay": 0.9, "warmup_steps": 2},
            "loss": "nwd", "nwd_constant": 1.6, "backbone_lr_factor": 0.1, **extra}
    path = tmp_path / "train.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_train_resume_checkpoint_and_the_per_epoch_table(sample, tmp_path):
    config = _config(tmp_path, sample)
    res = CliRunner().invoke(main, ["train", "detector", str(config)])
    assert res.exit_code == 0, res.output
    run = tmp_path / "run"
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    steps = [e for e in log if "loss" in e]
    assert [e["step"] for e in steps] == [1, 2, 3]
    assert any(k.startswith("loss_nwd") for k in steps[0]) and not any(k.startswith("loss_giou") for k in steps[0])
    rates = steps[-1]["lrs"]
    assert rates["backbone"] == pytest.approx(0.1 * rates["rest"]) and steps[-1]["lr"] == rates["rest"]
    # the table's numbers are those of 'flypose-data eval' on the saved predictions
    table = json.loads((run / "epoch-001/table.json").read_text())
    assert [s["name"] for s in table["sets"]] == ["VisDrone", "COCO", "test-aerial"]
    for s, set_name in zip(table["sets"], ["test-visdrone", "test-pose", "test-aerial"]):
        out = tmp_path / f"{set_name}.json"
        r = CliRunner().invoke(main, ["eval", str(sample / f"{set_name}.json"),
                                      str(run / f"epoch-001/predictions-{set_name}.json"), "--json", str(out)])
        assert r.exit_code == 0, r.output
        stats = json.loads(out.read_text())["stats"]
        assert s["values"]["AP"] == stats[0] and s["values"]["AR"] == stats[8] and s["images"] == json.loads(
            out.read_text())["images"]
    averaged = [s for s in table["sets"] if s["averaged"]]
    assert [s["name"] for s in averaged] == ["VisDrone", "test-aerial"]
    hand = sum(s["images"] * s["values"]["AP"] for s in averaged) / sum(s["images"] for s in averaged)
    assert table["average"]["AP"] == pytest.approx(hand, abs=1e-12)
    # a checkpoint reloads and gives identical outputs
    best = build_detector(checkpoint=run / "checkpoints/last").eval()
    x = _batch(sample)["pixel_values"]
    again = build_detector(checkpoint=run / "checkpoints/last").eval()
    with torch.no_grad():
        assert torch.equal(best(pixel_values=x).logits, again(pixel_values=x).logits)
    # an earlier run is not overwritten; --resume continues its step count
    res = CliRunner().invoke(main, ["train", "detector", str(config)])
    assert res.exit_code == 2 and "--resume" in res.output
    more = _config(tmp_path, sample, epochs=2, max_steps=5)
    res = CliRunner().invoke(main, ["train", "detector", str(more), "--resume"])
    assert res.exit_code == 0, res.output
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    # the first run stopped inside epoch 1 (max_steps 3): the resume goes on in epoch 1, in its order
    assert [(e["step"], e["epoch"]) for e in log if "loss" in e] == [(1, 1), (2, 1), (3, 1), (4, 1), (5, 1)]
    assert (run / "epoch-001/table.md").is_file() and "trained 2 steps (the run is at step 5" in res.output


def test_config_errors_are_one_line(sample, tmp_path):
    bad = _config(tmp_path, sample, loss="iou")
    res = CliRunner().invoke(main, ["train", "detector", str(bad)])
    assert res.exit_code == 2 and "train.yaml" in res.output and "loss" in res.output
    bad = _config(tmp_path, sample, train="nosuch")
    res = CliRunner().invoke(main, ["train", "detector", str(bad)])
    assert res.exit_code == 2 and "no output set 'nosuch'" in res.output
    with pytest.raises(Exception, match="size"):
        DetectorConfig.load(_config(tmp_path, sample, model={"size": "xl"}))
    shutil.rmtree(tmp_path / "run", ignore_errors=True)


# ---------------------------------------------------------------- exports for other trainers


@pytest.mark.parametrize("dont_care", ["fill", "list"])
def test_export_yolo_round_trips_through_the_yolo_reader(sample, tmp_path, dont_care):
    from flypose_data.core import PersonSet
    from flypose_data.export.trainers import flat_name

    out = tmp_path / "yolo"
    res = CliRunner().invoke(main, ["export", "yolo", str(sample / "train.json"), "-o", str(out), "--copy",
                                    "--dont-care", dont_care])
    assert res.exit_code == 0, res.output
    src = PersonSet.from_coco(sample / "train.json")
    first_copies = np.asarray([im.repeat_index == 0 for im in src.images])  # repeats are the same file
    regions = int((src.iscrowd.astype(bool) & first_copies[src.image_index]).sum())
    assert f"{regions} don't-care region(s)" in res.output and regions > 0
    data = yaml.safe_load((out / "data.yaml").read_text())
    assert data["nc"] == 1 and data["names"] == {0: "person"}
    listing = (out / "images.txt").read_text().split()
    assert len(listing) == len(src) and all((out / p).is_file() for p in listing)  # repeats listed again
    back = tmp_path / "back.json"
    res = CliRunner().invoke(main, ["convert", "generic", str(out), "--format", "yolo", "--person-class", "0",
                                    "--images-root", str(out / "images"), "--annotations", "labels/*.txt",
                                    "--split", "all", "-o", str(back)])
    assert res.exit_code == 0, res.output
    got = PersonSet.from_coco(back)
    boxes_back = {im["file_name"]: sorted(got.annotation_records[r]["bbox"] for r in got.by_image()[im["id"]].tolist())
                  for im in got.image_records}
    rows = src.by_image()
    exported = json.loads((out / "export.json").read_text())["images"]
    for im in src.image_records:
        want = sorted(a["bbox"] for a in (src.annotation_records[r] for r in rows[im["id"]].tolist())
                      if not a.get("iscrowd"))
        flat = flat_name(im["file_name"])
        have = boxes_back[exported[flat].get("written", flat)]
        assert len(have) == len(want)
        for h, w in zip(have, want):
            assert h == pytest.approx(w, abs=1e-6 * max(im["width"], im["height"]) + 1e-3)  # 6 decimals
    if dont_care == "list":
        listed = json.loads((out / "dont_care.json").read_text())
        assert sum(len(v) for v in listed.values()) == regions
    else:  # filled copies are PNG: every pixel outside the regions is the source's, exactly
        import cv2

        filled = [(flat, e) for flat, e in exported.items() if "written" in e]
        assert filled and all(e["written"].endswith(".png") for _, e in filled)
        bs = BuiltSet.open(sample / "train.json")
        for flat, e in filled:
            original = cv2.imread(str(bs.image_paths(src.subset([list(src.file_names).index(e["file_name"])]))[0]))
            copy = cv2.imread(str(out / "images" / e["written"]))
            inside = np.zeros(original.shape[:2], bool)
            for r in rows[e["image_id"]].tolist():
                a = src.annotation_records[r]
                if a.get("iscrowd"):
                    x, y, w, h = a["bbox"]
                    inside[int(np.floor(y)):int(np.ceil(y + h)), int(np.floor(x)):int(np.ceil(x + w))] = True
            assert inside.any() and np.array_equal(copy[~inside], original[~inside])


def test_export_rtdetr_config_writes_paths_that_exist(sample, tmp_path):
    res = CliRunner().invoke(main, ["export", "rtdetr-config", str(sample / "train.json"), "--val",
                                    str(sample / "test-visdrone.json"), "-o", str(tmp_path / "rt")])
    assert res.exit_code == 0, res.output
    doc = yaml.safe_load((tmp_path / "rt/flypose_dataset.yml").read_text())
    assert doc["num_classes"] == 1 and doc["remap_mscoco_category"] is True
    for key in ("train_dataloader", "val_dataloader"):
        ds = doc[key]["dataset"]
        ann = json.loads(Path(ds["ann_file"]).read_text())
        assert all((Path(ds["img_folder"]) / im["file_name"]).is_file() for im in ann["images"])


def test_eval_only_scores_a_checkpoint_on_build_sets_and_a_coco_file(sample, tmp_path):
    """The paper's baseline row: a starting model evaluated, no training; FlyPose-104 enters as
    a COCO file and its images folder."""
    from .release_fixture import make_fixture

    fx = make_fixture(tmp_path / "fp104", n_images=6, n_persons=8)
    config = _config(tmp_path, sample, eval=[{"set": "test-visdrone", "name": "VisDrone"},
                                             {"file": str(fx["annotations"]), "images": str(fx["images"]),
                                              "name": "FlyPose-104"}])
    res = CliRunner().invoke(main, ["train", "detector", str(config), "--eval-only"])
    assert res.exit_code == 0, res.output
    table = json.loads((tmp_path / "run/epoch-000/table.json").read_text())
    assert [(s["name"], s["images"]) for s in table["sets"]] == [("VisDrone", 4), ("FlyPose-104", 6)]
    preds = json.loads((tmp_path / "run/epoch-000/predictions-FlyPose-104.json").read_text())
    assert {p["image_id"] for p in preds} <= {1000 + i for i in range(6)} and preds
    assert all(0 <= p["bbox"][0] and p["bbox"][0] + p["bbox"][2] <= 96 + 1e-6 for p in preds)  # clipped to 96x72
    assert not (tmp_path / "run/log.jsonl").exists()


def test_the_paper_stages_are_configs_that_chain():
    stages = sorted((REPO / "recipes/train").glob("flypose-det-*.yaml"))
    assert [p.stem for p in stages] == ["flypose-det-1-baseline", "flypose-det-2-visdrone", "flypose-det-3-multi",
                                        "flypose-det-4-coco", "flypose-det-5-nwd"]
    cfgs = [DetectorConfig.load(p) for p in stages]
    for before, after in zip(cfgs[1:], cfgs[2:]):
        assert after.checkpoint == before.output / "checkpoints" / "best"
    assert cfgs[1].epochs == 60 and cfgs[1].build.name == "flypose-det-visdrone"
    assert [c.loss for c in cfgs[1:]] == ["giou", "giou", "giou", "nwd"] and cfgs[4].nwd_constant == 12.8
    for c in cfgs:
        assert c.input_size == (1280, 1280) and c.model_size is not None
        assert [(e.name, e.average) for e in c.eval] == [
            ("COCO-Person val", False), ("VisDrone-Person test-dev", True), ("Manipal-UAV test", True),
            ("HIT-UAV-Person test (infrared)", True), ("FlyPose-104", True)]
    sample = DetectorConfig.load(REPO / "recipes/train/sample-detector.yaml")
    assert sample.model_size == "tiny" and sample.build == (REPO / "build/sample").resolve()


# configs/dataset/coco_detection.yml of lyuwenyu/RT-DETR (rtdetrv2_pytorch), as read there: its keys
# in order, each loader's and dataset's; leaves are the value types it has.
RTDETR_LOADER_KEYS = ["type", "dataset", "shuffle", "num_workers", "drop_last", "collate_fn"]
RTDETR_DATASET_KEYS = ["type", "img_folder", "ann_file", "return_masks", "transforms"]
RTDETR_TOP_KEYS = ["task", "evaluator", "num_classes", "remap_mscoco_category", "train_dataloader", "val_dataloader"]


def _rtdetr_merge(dct: dict, other: dict) -> dict:
    """The repository's yaml_utils.merge_dict: a dict merges into a dict, anything else replaces."""
    for k in other:
        if k in dct and isinstance(dct[k], dict) and isinstance(other[k], dict):
            _rtdetr_merge(dct[k], other[k])
        else:
            dct[k] = other[k]
    return dct


def test_rtdetr_config_has_the_official_dataset_yaml_layout_and_survives_its_include_merge(sample, tmp_path):
    res = CliRunner().invoke(main, ["export", "rtdetr-config", str(sample / "train.json"), "-o", str(tmp_path / "rt")])
    assert res.exit_code == 0, res.output
    text = (tmp_path / "rt/flypose_dataset.yml").read_text()
    assert "No --val was given" in text and "__include__" in text
    doc = yaml.safe_load(text)
    assert list(doc) == RTDETR_TOP_KEYS
    assert doc["evaluator"] == {"type": "CocoEvaluator", "iou_types": ["bbox"]} and doc["task"] == "detection"
    for role, shuffle in (("train_dataloader", True), ("val_dataloader", False)):
        loader = doc[role]
        assert list(loader) == RTDETR_LOADER_KEYS and list(loader["dataset"]) == RTDETR_DATASET_KEYS
        assert loader["type"] == "DataLoader" and loader["dataset"]["type"] == "CocoDetection"
        assert loader["dataset"]["transforms"] == {"type": "Compose", "ops": None}
        assert loader["shuffle"] is shuffle and loader["drop_last"] is shuffle
        assert loader["collate_fn"] == {"type": "BatchImageCollateFunction"}
    # rtdetrv2_r18vd_120e_coco.yml includes the dataset yaml, runtime, then include/dataloader.yml, which
    # adds transform ops and collate settings as nested dicts: the types this file gives must survive
    cfg: dict = {}
    _rtdetr_merge(cfg, doc)
    _rtdetr_merge(cfg, {"train_dataloader": {"dataset": {"transforms": {"ops": [{"type": "RandomHorizontalFlip"}],
                                                                          "policy": {"name": "stop_epoch"}}},
                                             "collate_fn": {"type": "BatchImageCollateFunction", "scales": [640]},
                                             "shuffle": True, "total_batch_size": 16},
                        "val_dataloader": {"dataset": {"transforms": {"ops": [{"type": "Resize"}]}},
                                           "total_batch_size": 32}})
    for role in ("train_dataloader", "val_dataloader"):
        assert cfg[role]["type"] == "DataLoader"          # create() reads the loader's class from it
        assert cfg[role]["dataset"]["transforms"]["type"] == "Compose" and cfg[role]["dataset"]["transforms"]["ops"]
        assert Path(cfg[role]["dataset"]["ann_file"]).is_file()


def test_detector_checkpoint_carries_an_rtdetr_image_processor_at_its_training_size(sample, tmp_path):
    from transformers import AutoImageProcessor, RTDetrImageProcessor

    data = {"name": "d", "build": str(sample), "train": "train", "output": str(tmp_path / "det"),
            "model": {"size": "tiny"}, "input_size": 320, "epochs": 1, "max_steps": 1, "batch_size": 2,
            "warmup_steps": 1, "ema": False, "augment": "none"}
    (tmp_path / "d.yaml").write_text(yaml.safe_dump(data))
    res = CliRunner().invoke(main, ["train", "detector", str(tmp_path / "d.yaml")])
    assert res.exit_code == 0, res.output
    last = tmp_path / "det/checkpoints/last"
    proc = AutoImageProcessor.from_pretrained(last)
    assert isinstance(proc, RTDetrImageProcessor) and proc.size == {"height": 320, "width": 320}
    assert proc.do_normalize is False and proc.do_rescale is True and abs(proc.rescale_factor - 1 / 255) < 1e-12
    x = proc(images=np.full((240, 320, 3), 255, np.uint8), return_tensors="np")["pixel_values"]
    assert x.shape == (1, 3, 320, 320) and np.allclose(x, 1.0)  # / 255, no mean/std, as trained here
    assert json.loads((last / "flypose.json").read_text())["input_size"] == [320, 320]
    from PIL import Image
    from transformers import pipeline

    found = pipeline("object-detection", model=str(last), threshold=0.0)(Image.fromarray(np.full((240, 320, 3), 90, np.uint8)))
    assert found and {f["label"] for f in found} == {"person"} and all(f["box"]["xmax"] <= 330 for f in found)


def test_export_yolo_val_is_its_own_list_and_its_absence_is_said(sample, tmp_path):
    out = tmp_path / "y"
    res = CliRunner().invoke(main, ["export", "yolo", str(sample / "train.json"), "--val", str(sample / "test-aerial.json"),
                                    "-o", str(out)])
    assert res.exit_code == 0, res.output
    data = yaml.safe_load((out / "data.yaml").read_text())
    assert data["train"] == "images.txt" and data["val"] == "val.txt"
    val = (out / "val.txt").read_text().split()
    aerial = json.loads((sample / "test-aerial.json").read_text())
    assert len(val) == len(aerial["images"]) and all((out / p).is_file() for p in val)
    assert set(val).isdisjoint((out / "images.txt").read_text().split())
    assert all((out / "labels" / f"{Path(p).stem}.txt").is_file() for p in val)
    res = CliRunner().invoke(main, ["export", "yolo", str(sample / "train.json"), "-o", str(tmp_path / "n")])
    assert res.exit_code == 0 and "no --val given: data.yaml's val is the training list" in res.output


def test_training_output_is_one_line_per_epoch_and_one_table(sample, tmp_path):
    """Issue 36: a job log (no terminal) gets one line per epoch with its mean loss and pace, no
    transformers line about torchvision, and the best epoch's table once at the end (not a path
    per epoch). Run as a user runs it: its own process, output captured as a pipe."""
    import subprocess
    import sys

    config = _config(tmp_path, sample, epochs=3, max_steps=None)
    proc = subprocess.run([sys.executable, "-m", "flypose_data.cli", "train", "detector", str(config)],
                          capture_output=True, text=True, stdin=subprocess.DEVNULL, timeout=600)
    assert proc.returncode == 0, proc.stderr
    out = (proc.stdout + proc.stderr).splitlines()
    assert not [ln for ln in out if "torchvision" in ln or ln.startswith("table ")], out
    epochs = [ln for ln in out if ln.startswith("epoch ")]
    assert [ln.split(" done")[0] for ln in epochs] == ["epoch 1/3", "epoch 2/3", "epoch 3/3"], out
    assert all(" mean loss " in ln and " s/step, weighted AP " in ln for ln in epochs)
    best = json.loads((tmp_path / "run/checkpoints/best/best.json").read_text())["epoch"]
    header = [i for i, ln in enumerate(out) if ln.startswith("the best epoch's table")]
    assert len(header) == 1 and f"(epoch {best}, checkpoints/best)" in out[header[0]]
    table = (tmp_path / f"run/epoch-{best:03d}/table.md").read_text().rstrip().splitlines()
    assert out[header[0] + 1: header[0] + 1 + len(table)] == table
    assert sum(ln.startswith("| **weighted average**") for ln in out) == 1


def test_a_long_epoch_also_says_where_it_is_once_a_minute(sample, tmp_path, monkeypatch):
    """Inside an epoch a line comes only when LINE_EVERY_S (60 s) has passed since the last one:
    with it at 0 every batch but the epoch's last says one."""
    from flypose_data.train import loop

    monkeypatch.setattr(loop, "LINE_EVERY_S", 0.0)
    config = _config(tmp_path, sample, epochs=1, max_steps=None)
    res = CliRunner().invoke(main, ["train", "detector", str(config)])
    assert res.exit_code == 0, res.output
    n = len(json.loads((sample / "train.json").read_text())["images"]) // 2 + 1
    inside = [ln for ln in res.output.splitlines() if ln.startswith("epoch 1/1, batch")]
    assert len(inside) == n - 1 and inside[0].startswith("epoch 1/1, batch 1/"), res.output
