"""FiftyOne datasets from built sets, on the real database (scripts/fiftyone-db.sh sets it up)."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import urllib.request
from collections import Counter
from pathlib import Path

import pytest
from click.testing import CliRunner

from flypose_data.build.merge import build
from flypose_data.cli import main
from flypose_data.core import BuiltSet, PersonSet
from flypose_data.core.keypoints import KEYPOINT_NAMES, SKELETON
from flypose_data.quality.evaluate import match
from flypose_data.views.inspection import import_fiftyone, to_fiftyone
from flypose_data.sources.synthetic import detections
from flypose_data.quality.validate import validate_file

from .reference_matching import pycocotools_matching

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def fo():
    return import_fiftyone()


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    out = tmp_path_factory.mktemp("inspect") / "sample"
    build(REPO / "recipes/sample.yaml", out)
    return out


@pytest.fixture
def dataset_name(fo, request):
    name = f"test-{request.node.name}"
    yield name
    if fo.dataset_exists(name):
        fo.delete_dataset(name)


def test_pose_set_keeps_visibility_skeleton_and_fields(fo, sample, dataset_name, tmp_path):
    coco = json.loads((sample / "test-pose.json").read_text())
    ds = to_fiftyone(sample / "test-pose.json", name=dataset_name)
    assert ds.persistent and ds.name in fo.list_datasets()
    assert len(ds) == len(coco["images"])
    assert ds.count("ground_truth.detections") == len(coco["annotations"])
    assert ds.count("ground_truth_keypoints.keypoints") == len(coco["annotations"])
    assert ds.distinct("ground_truth.detections.label") == ["person"]  # no dummy class "0"
    by_id = {a["id"]: a for a in coco["annotations"]}
    for sample_ in ds:
        assert sample_["source"] == "coco_keypoints" and sample_["split"] == "val2017" and sample_["repeat"] == 1
        assert Path(sample_.filepath).is_file()
        for kp in sample_["ground_truth_keypoints"].keypoints:
            flags = by_id[kp["annotation_id"]]["keypoints"][2::3]
            assert kp["visible"] == flags and len(kp.points) == 17  # one flag per point
            for (x, y), v in zip(kp.points, flags):
                assert math.isnan(x) == (v == 0) and math.isnan(y) == (v == 0)
    skel = ds.skeletons["ground_truth_keypoints"]
    assert skel.labels == list(KEYPOINT_NAMES)
    assert sorted(map(tuple, skel.edges)) == sorted((i - 1, j - 1) for i, j in SKELETON)
    schema = ds.get_field_schema()
    for key in ("source", "split", "modality", "altitude_m", "gimbal_pitch_deg", "time_of_day", "repeat"):
        assert key in schema
    # FiftyOne's own COCO exporter writes the flags back: v=1 and v=2 survive a round trip
    export = tmp_path / "export"
    ds.export(export_dir=str(export), dataset_type=fo.types.COCODetectionDataset,
              label_field="ground_truth_keypoints", export_media=False)
    exported = json.loads((export / "labels.json").read_text())
    flags_back = sorted(a["keypoints"][2::3] for a in exported["annotations"])
    assert flags_back == sorted(a["keypoints"][2::3] for a in coco["annotations"])
    assert any(1 in f for f in flags_back) and any(2 in f for f in flags_back)


def test_repeated_images_are_one_sample_and_dont_care_is_tagged(fo, sample, dataset_name):
    train = PersonSet.from_coco(sample / "train.json")
    unique = train.unique_images()
    ds = to_fiftyone(BuiltSet(sample, "train"), name=dataset_name)
    assert len(ds) == len(unique) < len(train)
    assert len(set(ds.values("filepath"))) == len(ds)
    repeats = Counter(train.file_names)
    for fn, rep in zip(ds.values("file_name"), ds.values("repeat")):
        assert rep == repeats[fn]
    assert set(ds.values("repeat")) == {1, 2}  # visdrone is repeated twice in the sample recipe
    assert ds.count("ground_truth.detections") == len(unique.annotation_records)
    crowd = int((unique.iscrowd == 1).sum())
    assert crowd > 0 and ds.count_label_tags("ground_truth").get("dont_care") == crowd
    thermal = ds.match({"modality": "thermal", "altitude_m": {"$gt": 30}})
    assert len(thermal) == sum(1 for im in unique.images if im.modality == "thermal" and (im.altitude_m or 0) > 30) > 0


def test_findings_become_sample_and_label_tags(fo, sample, dataset_name):
    report, _ = validate_file(sample / "test-pose.json")
    findings = report.to_dict()
    ds = to_fiftyone(sample / "test-pose.json", name=dataset_name, findings=findings)
    codes = Counter(f["code"] for f in findings["findings"])
    assert codes
    for code in codes:
        images = {f["image_id"] for f in findings["findings"] if f["code"] == code}
        assert len(ds.match_tags(code)) == len(images)
        anns = {f["annotation_id"] for f in findings["findings"] if f["code"] == code and f["annotation_id"]}
        assert ds.count_label_tags("ground_truth").get(code, 0) == len(anns)


@pytest.mark.parametrize("iou_type", ["bbox", "keypoints"])
def test_predictions_are_matched_as_the_evaluator_matches(fo, sample, dataset_name, iou_type):
    set_name = "test-aerial" if iou_type == "bbox" else "test-pose"
    gt = json.loads((sample / f"{set_name}.json").read_text())
    results = detections(gt, seed=3, keypoints=iou_type == "keypoints")
    ds = to_fiftyone(sample / f"{set_name}.json", name=dataset_name, results=results)
    field = "predictions.detections" if iou_type == "bbox" else "predictions_keypoints.keypoints"
    gt_field = "ground_truth.detections" if iou_type == "bbox" else "ground_truth_keypoints.keypoints"
    assert ds.count(field) == len(results)
    m = match(gt, results, iou_type)
    ref = pycocotools_matching(gt, results, iou_type, m.max_dets)
    pred = Counter(ds.values(f"{field}.eval", unwind=True))
    truth = Counter(ds.values(f"{gt_field}.eval", unwind=True))
    assert (pred["tp"], pred["fp"], truth["fn"]) == (ref["tp"], ref["fp"], ref["fn"])
    assert truth["tp"] == pred["tp"] and sum(ds.values("eval_fn")) == ref["fn"]
    # the matched ids point at each other
    for s in ds:
        gts = {lab["annotation_id"]: lab for lab in s[gt_field.split(".")[0]][gt_field.split(".")[1]]}
        for p in s[field.split(".")[0]][field.split(".")[1]]:
            if p["eval"] == "tp":
                assert gts[p["eval_id"]]["eval_id"] == p["result_index"]


def test_inspect_cli_and_app_on_loopback(fo, sample, tmp_path):
    name = "test-inspect-cli"
    try:
        res = CliRunner().invoke(main, ["inspect", str(sample), "--set", "test-aerial", "--name", name])
        assert res.exit_code == 0, res.output
        assert f"FiftyOne dataset '{name}': 12 samples" in res.output
        assert fo.load_dataset(name).count("ground_truth.detections") == len(
            json.loads((sample / "test-aerial.json").read_text())["annotations"])
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        # faulthandler: a run that does not stop on Ctrl-C is aborted below and says where it hung
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONFAULTHANDLER": "1"}
        # The command as a terminal starts it, with Ctrl-C's default handler: a test run started
        # in the background (`cmd &` in a script) ignores SIGINT, every child inherits that, and
        # Python keeps an inherited SIG_IGN, so the SIGINT below would never arrive
        as_in_a_terminal = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
                            "sys.argv[0] = 'flypose-data'; runpy.run_module('flypose_data.cli', run_name='__main__')")
        proc = subprocess.Popen([sys.executable, "-c", as_in_a_terminal, "inspect", str(sample / "test-pose.json"),
                                 "--name", name, "--launch", "--port", str(port)], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        said = []
        try:
            for line in proc.stdout:  # the URL is said when the App serves, not before
                said.append(line)
                if line.startswith("App at "):
                    break
            assert said and said[-1].startswith(f"App at http://127.0.0.1:{port}/"), "".join(said)
            page = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5).read()  # at once
            assert b"<html" in page.lower()
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                out, _ = proc.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGABRT)  # faulthandler prints every thread's stack
                hung, _ = proc.communicate(timeout=30)
                pytest.fail("inspect --launch did not stop within 60 s of Ctrl-C; its threads:\n" + hung[-8000:])
        out = "".join(said) + out
        assert proc.returncode == 0, out
        # FiftyOne's own advice and retries stay off the terminal without --debug
        assert "Could not connect session" not in out and "ssh" not in out and "did not respond" not in out, out
    finally:
        if fo.dataset_exists(name):
            fo.delete_dataset(name)


def test_from_fiftyone_gives_the_set_back_byte_for_byte_where_fiftyones_exporter_loses(fo, sample, dataset_name,
                                                                                         tmp_path):
    from flypose_data.views.inspection import from_fiftyone

    src = PersonSet.from_coco(sample / "train.json").unique_images()
    ds = to_fiftyone(sample / "train.json", name=dataset_name)
    back = from_fiftyone(ds)
    assert back.image_records == src.image_records and back.annotation_records == src.annotation_records
    assert {k: v for k, v in back.header.items()} == src.header
    # a view: its samples and labels only; a box moved in FiftyOne comes back moved, the rest as it was
    part = from_fiftyone(ds.limit(3))
    assert len(part) == 3 and part.image_records == src.image_records[:3]
    first = ds.first()
    det = first.ground_truth.detections[0]
    x, y, w, h = det.bounding_box
    det.bounding_box = [x + 0.01, y, w, h]
    first.save()
    moved = from_fiftyone(ds)
    a = next(r for r in moved.annotation_records if r["id"] == det["annotation_id"])
    b = next(r for r in src.annotation_records if r["id"] == det["annotation_id"])
    assert a["bbox"][0] == pytest.approx(b["bbox"][0] + 0.01 * first.metadata.width, abs=1e-3)
    assert {k: v for k, v in a.items() if k not in ("bbox", "area")} == {k: v for k, v in b.items()
                                                                          if k not in ("bbox", "area")}
    # FiftyOne's own COCO exporter on the pose set: what the README says it loses
    pose = to_fiftyone(sample / "test-pose.json", name=dataset_name + "-pose")
    try:
        pose.export(export_dir=str(tmp_path / "fo"), dataset_type=fo.types.COCODetectionDataset,
                    label_field="ground_truth_keypoints", export_media=False)
        exported = json.loads((tmp_path / "fo/labels.json").read_text())
    finally:
        fo.delete_dataset(pose.name)
    gt = json.loads((sample / "test-pose.json").read_text())
    kps = [v for a in exported["annotations"] for i, v in enumerate(a.get("keypoints", [])) if i % 3 != 2]
    assert kps and all(float(v).is_integer() for v in kps)  # whole pixels
    assert any(not float(v).is_integer() for a in gt["annotations"] for i, v in enumerate(a["keypoints"])
               if i % 3 != 2)  # the source has sub-pixel points, so the truncation loses something
    assert all("attributes" not in im for im in exported["images"])
    assert {im["file_name"] for im in exported["images"]} != {im["file_name"] for im in gt["images"]}


def test_a_plain_import_fiftyone_opens_the_inspect_dataset_in_a_fresh_process(sample, tmp_path):
    """After the README's set-up a user's own notebook (nothing imported from flypose-data, no
    LD_LIBRARY_PATH) opens the dataset `inspect` made: scripts/fiftyone-db.sh wraps mongod."""
    db = tmp_path / "db"
    env = {k: v for k, v in os.environ.items() if k != "LD_LIBRARY_PATH"}
    env.update(FIFTYONE_DATABASE_DIR=str(db), FIFTYONE_DO_NOT_TRACK="true")
    made = subprocess.run([sys.executable, "-m", "flypose_data.cli", "inspect", str(sample / "test-pose.json"),
                           "--name", "plain-import"], env=env, capture_output=True, text=True, timeout=300)
    assert made.returncode == 0, made.stderr[-2000:]
    code = "import fiftyone as fo, sys; ds = fo.load_dataset('plain-import'); print(len(ds)); fo.delete_dataset(ds.name)"
    got = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert got.returncode == 0, got.stderr[-2000:]
    assert got.stdout.strip().splitlines()[-1] == str(len(json.loads((sample / "test-pose.json").read_text())["images"]))


def test_inspect_refuses_findings_of_another_set_before_touching_an_existing_dataset(fo, sample, dataset_name, tmp_path):
    to_fiftyone(sample / "test-pose.json", name=dataset_name)
    CliRunner().invoke(main, ["validate", str(sample / "train.json"), "--json", str(tmp_path / "f.json")])
    res = CliRunner().invoke(main, ["inspect", str(sample / "test-pose.json"), "--findings", str(tmp_path / "f.json"),
                                    "--name", dataset_name])
    assert res.exit_code == 2 and "made from 'train.json'" in res.output, res.output
    assert fo.dataset_exists(dataset_name) and len(fo.load_dataset(dataset_name)) > 0  # untouched


def test_python_and_the_cli_name_a_built_sets_dataset_alike(fo, sample):
    """README: `to_fiftyone("build/sample/train.json")` and `inspect build/sample --set train` open
    the same dataset."""
    from flypose_data.views.inspection import _default_name

    assert _default_name(sample / "test-pose.json") == _default_name(BuiltSet(sample, "test-pose")) \
        == f"flypose-{sample.name}-test-pose"
