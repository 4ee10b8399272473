"""Evaluate on inputs that once gave a silent wrong score, and the paper's table from saved runs."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from flypose_data.cli import main
from flypose_data.utils.errors import FlyposeError
from flypose_data.quality.eval_table import run_suite
from flypose_data.quality.evaluate import evaluate, match
from flypose_data.utils.schema import read_checked_yaml
from flypose_data.sources.synthetic import detections, person_set

from .conftest import DATA
from .reference_matching import pycocotools_matching
from .test_evaluate import assert_per_keypoint_is_pycocotools, assert_same, reference

REPO = Path(__file__).resolve().parents[1]


def coco_val_person() -> dict:
    """The real COCO val2017 person keypoint excerpt (mmpose's test file), with synthetic images
    added so that the scores are not trivial."""
    real = json.loads((DATA / "coco_keypoints/test_coco.json").read_text())
    extra = person_set(6, (2, 5), seed=21, keypoints=True, width=640, height=480)
    off = max(im["id"] for im in real["images"]) + 1
    for im in extra["images"]:
        im["id"] += off
    start = max(a["id"] for a in real["annotations"]) + 1
    for k, a in enumerate(extra["annotations"]):
        a["id"], a["image_id"] = start + k, a["image_id"] + off
    real["images"] += extra["images"]
    real["annotations"] += extra["annotations"]
    return real


@pytest.mark.parametrize("iou_type", ["bbox", "keypoints"])
def test_annotation_id_zero_scores_as_pycocotools(iou_type):
    gt = coco_val_person()
    gt["annotations"][0]["id"] = 0
    dets = detections(gt, seed=3, keypoints=iou_type == "keypoints", recall=1.0, jitter=0.02)
    ours = evaluate(gt, dets, iou_type)
    assert_same(ours.stats, reference(gt, dets, iou_type).stats)
    assert any("id 0" in w and "pycocotools" in w for w in ours.warnings)
    m = match(gt, dets, iou_type)
    assert m.counts() == pycocotools_matching(gt, dets, iou_type, m.max_dets)
    # and the per-keypoint table is pycocotools' matches' (its keypoints read from the kept dicts)
    if iou_type == "keypoints":
        assert_per_keypoint_is_pycocotools(ours, gt, dets)


def test_duplicate_annotation_ids_are_refused_by_name(tmp_path):
    gt = coco_val_person()
    gt["annotations"][3]["id"] = gt["annotations"][1]["id"]
    dets = detections(gt, seed=1)
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "r.json").write_text(json.dumps(dets))
    res = CliRunner().invoke(main, ["eval", str(tmp_path / "gt.json"), str(tmp_path / "r.json")])
    assert res.exit_code == 2
    assert f"annotations[3].id {gt['annotations'][1]['id']} is also the id of annotations[1]" in res.output
    assert len(res.output.strip().splitlines()) == 1


@pytest.mark.parametrize("where, key", [("images", "id"), ("annotations", "image_id"), ("annotations", "id")])
def test_string_ids_are_one_line_naming_the_file(tmp_path, where, key):
    gt = coco_val_person()
    gt[where][1][key] = str(gt[where][1][key])
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "r.json").write_text(json.dumps(detections(coco_val_person(), seed=1)))
    res = CliRunner().invoke(main, ["eval", str(tmp_path / "gt.json"), str(tmp_path / "r.json")])
    assert res.exit_code == 2, res.output
    assert str(tmp_path / "gt.json") in res.output and f"{where}[1]: {key}: expected an integer" in res.output
    assert "Traceback" not in res.output and len(res.output.strip().splitlines()) == 1


def multi_class():
    """5 persons and 120 cars over 3 images, with results for both."""
    persons = person_set(3, (1, 2), seed=5, crowd_fraction=0.0)
    cars = person_set(3, (40, 40), seed=6, crowd_fraction=0.0)
    n = len(persons["annotations"])
    for k, a in enumerate(cars["annotations"]):
        a["id"], a["category_id"] = n + k + 1, 3
    gt = {**persons, "annotations": persons["annotations"] + cars["annotations"],
          "categories": [{"id": 3, "name": "car"}, {"id": 7, "name": "person"}]}
    for a in persons["annotations"]:
        a["category_id"] = 7
    dets = [{**d, "category_id": 7} for d in detections(persons, seed=2)] + \
           [{**d, "category_id": 3} for d in detections(cars, seed=3)]
    return gt, dets


def test_person_is_evaluated_by_default_by_name(tmp_path):
    gt, dets = multi_class()
    ours = evaluate(gt, dets)
    person_only = {**gt, "annotations": [a for a in gt["annotations"] if a["category_id"] == 7],
                   "categories": [{"id": 7, "name": "person"}]}
    assert_same(ours.stats, reference(person_only, [d for d in dets if d["category_id"] == 7], "bbox").stats)
    assert ours.category == "person"
    assert any("120 ground-truth object(s) of other categories left out" in w for w in ours.warnings)
    n_car_results = sum(d["category_id"] == 3 for d in dets)
    assert any(f"{n_car_results} result(s) of other categories left out" in w for w in ours.warnings)
    assert_same(evaluate(gt, dets, category="all").stats, reference(gt, dets, "bbox").stats)
    by_name, by_id = evaluate(gt, dets, category="car"), evaluate(gt, dets, category=3)
    assert by_name.stats == by_id.stats and by_name.category == "car"
    # auto caps count the persons, not the 40 cars per image
    assert evaluate(gt, dets, max_dets="auto").max_dets == [1, 10, 100]
    with pytest.raises(FlyposeError, match="no category 'bike'"):
        evaluate(gt, dets, category="bike")
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "r.json").write_text(json.dumps(dets))
    res = CliRunner().invoke(main, ["eval", str(tmp_path / "gt.json"), str(tmp_path / "r.json"), "--category", "all",
                                    "--json", str(tmp_path / "s.json")])
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "s.json").read_text())["category"] == "all"


def test_nan_scores_name_the_position(tmp_path):
    gt = coco_val_person()
    dets = detections(gt, seed=1)
    text = json.dumps(dets[:3], indent=1).replace(str(dets[1]["score"]), "NaN", 1)
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "r.json").write_text(text)
    line = next(i for i, ln in enumerate(text.splitlines(), 1) if "NaN" in ln)
    res = CliRunner().invoke(main, ["eval", str(tmp_path / "gt.json"), str(tmp_path / "r.json")])
    assert res.exit_code == 2 and f"line {line} column" in res.output and "NaN is not a JSON number" in res.output


def test_json_area_ranges_are_read_as_json(tmp_path):
    gt = coco_val_person()
    dets = detections(gt, seed=1)
    (tmp_path / "ranges.json").write_text('{"huge": [0, 1e10], "mid": [100, 1e4]}')
    ours = evaluate(gt, dets, area_ranges=str(tmp_path / "ranges.json"))
    assert set(ours.per_size) >= {"huge", "mid"} and ours.area_ranges["huge"] == (0.0, 1e10)


def test_missing_num_keypoints_is_recounted():
    gt = coco_val_person()
    dets = detections(gt, seed=4, keypoints=True)
    full = evaluate(gt, dets, "keypoints")
    bare = copy.deepcopy(gt)
    for a in bare["annotations"]:
        a.pop("num_keypoints", None)
    ours = evaluate(bare, dets, "keypoints")
    assert ours.per_keypoint["matched_pairs"] == full.per_keypoint["matched_pairs"] > 0
    assert ours.stats == full.stats
    assert any("no 'num_keypoints'" in w for w in ours.warnings)


# ---------------------------------------------------------------- the paper's table


def test_table_from_saved_runs_with_a_set_outside_the_average(tmp_path):
    sizes = {"coco": 10, "visdrone": 4, "manipal": 12}
    saved = {}
    for name, n in sizes.items():
        gt = person_set(n, 5.0, seed=n, empty_fraction=0.25)
        dets = detections(gt, seed=n, recall=0.6 if name == "visdrone" else 0.9)
        (tmp_path / f"{name}.json").write_text(json.dumps(gt))
        (tmp_path / f"{name}-res.json").write_text(json.dumps(dets))
        res = CliRunner().invoke(main, ["eval", str(tmp_path / f"{name}.json"), str(tmp_path / f"{name}-res.json"),
                                        "--json", str(tmp_path / f"{name}-eval.json")])
        assert res.exit_code == 0, res.output
        saved[name] = json.loads((tmp_path / f"{name}-eval.json").read_text())
    suite = {"name": "Table 2", "type": "bbox", "sets": [
        {"name": "COCO-Person val", "from": "coco-eval.json", "average": False},
        {"name": "VisDrone", "from": "visdrone-eval.json"},
        {"name": "Manipal", "gt": "manipal.json", "results": "manipal-res.json"}]}
    (tmp_path / "suite.yaml").write_text(yaml.safe_dump(suite))
    table = run_suite(tmp_path / "suite.yaml")
    ap = {k: saved[k]["stats"][0] for k in saved}
    assert table.average["AP"] == pytest.approx((4 * ap["visdrone"] + 12 * ap["manipal"]) / 16, abs=1e-12)
    assert [r.averaged for r in table.rows] == [False, True, True]
    res = CliRunner().invoke(main, ["eval-table", str(tmp_path / "suite.yaml"), "--digits", "3"])
    assert res.exit_code == 0, res.output
    assert "| COCO-Person val | 10 | - |" in res.output and "| VisDrone | 4 | 0.250 |" in res.output
    assert f"| **weighted average** | 16 | 1.000 | {table.average['AP']:.3f} |" in res.output
    assert "not in the average: COCO-Person val" in res.output and "from visdrone-eval.json" in res.output
    res = CliRunner().invoke(main, ["eval-table", str(tmp_path / "suite.yaml"), "--format", "json"])
    doc = json.loads(res.output)
    assert doc["average"]["AP"] == table.average["AP"] and doc["sets"][0]["values"]["AP"] == ap["coco"]
    # weights: images with persons, and an explicit one
    suite["weights"] = "images_with_persons"
    suite["sets"][2]["weight"] = 2
    (tmp_path / "suite.yaml").write_text(yaml.safe_dump(suite))
    table = run_suite(tmp_path / "suite.yaml")
    w_vd = saved["visdrone"]["images_with_persons"]
    assert w_vd < 4
    assert table.average["AP"] == pytest.approx((w_vd * ap["visdrone"] + 2 * ap["manipal"]) / (w_vd + 2), abs=1e-12)


def test_the_shipped_table2_suite_is_valid():
    data = read_checked_yaml(REPO / "recipes/flypose-table2.yaml", "eval-suite")
    names = [s["name"] for s in data["sets"]]
    assert len(names) == 5 and names[0].startswith("COCO-Person") and data["sets"][0]["average"] is False
    assert all(s.get("average", True) for s in data["sets"][1:])


@pytest.mark.parametrize("caps", ["1,x", ["a"], [0, 1, 2]])
def test_a_suites_bad_max_dets_is_named_as_the_suite_names_it(tmp_path, caps):
    gt = person_set(4, 5.0, seed=1)
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "r.json").write_text(json.dumps(detections(gt, seed=1)))
    suite = {"name": "T", "type": "bbox", "max_dets": caps, "sets": [{"name": "A", "gt": "gt.json", "results": "r.json"}]}
    (tmp_path / "suite.yaml").write_text(yaml.safe_dump(suite))
    res = CliRunner().invoke(main, ["eval-table", str(tmp_path / "suite.yaml")])
    assert res.exit_code == 2 and "suite.yaml" in res.output and ": max_dets" in res.output, res.output
    assert "--max-dets" not in res.output and "Traceback" not in res.output


def test_a_suite_refuses_results_predicted_on_another_set(tmp_path):
    a, b = person_set(4, 5.0, seed=1), person_set(4, 5.0, seed=2)
    for im in b["images"]:
        im["file_name"] = "other/" + im["file_name"]
    (tmp_path / "a.json").write_text(json.dumps(a))
    (tmp_path / "r.json").write_text(json.dumps(detections(b, seed=1)))
    (tmp_path / "r.frames.json").write_text(json.dumps({"source": "b.json", "frames": [
        {"id": im["id"], "file_name": im["file_name"]} for im in b["images"]]}))
    suite = {"name": "T", "type": "bbox", "sets": [{"name": "A", "gt": "a.json", "results": "r.json"}]}
    (tmp_path / "suite.yaml").write_text(yaml.safe_dump(suite))
    res = CliRunner().invoke(main, ["eval-table", str(tmp_path / "suite.yaml")])
    assert res.exit_code == 2 and "r.json" in res.output and "a.json" in res.output, res.output
