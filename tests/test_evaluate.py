"""Evaluation parity with pycocotools, and the aerial extras."""

from __future__ import annotations

import contextlib
import io
import json
import math

import numpy as np
import pytest
from click.testing import CliRunner
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from flypose_data.cli import main
from flypose_data.utils.errors import FlyposeError
from flypose_data.quality.evaluate import TINY_AREA_RANGES, evaluate, plot_pr
from flypose_data.core.keypoints import OKS_SIGMAS
from flypose_data.sources.synthetic import detections, person_set


def reference(gt: dict, dets: list[dict], iou_type: str, max_dets=None, area_ranges=None, img_ids=None):
    """pycocotools itself, on the same input."""
    with contextlib.redirect_stdout(io.StringIO()):
        coco = COCO()
        coco.dataset = json.loads(json.dumps(gt))
        coco.createIndex()
        res = coco.loadRes(json.loads(json.dumps(dets)))
        ev = COCOeval(coco, res, iou_type)
        if max_dets:
            ev.params.maxDets = list(max_dets)
        if area_ranges:
            ev.params.areaRng = [list(v) for v in area_ranges.values()]
            ev.params.areaRngLbl = list(area_ranges)
        if img_ids is not None:
            ev.params.imgIds = sorted(img_ids)
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return ev


def assert_same(ours, ref):
    assert len(ours) == len(ref)
    assert np.max(np.abs(np.asarray(ours) - np.asarray(ref))) <= 1e-12, (ours, list(ref))


CASES = {
    "sparse": dict(n_images=40, persons_per_image=4.0, empty_fraction=0.2),
    "crowd_regions": dict(n_images=30, persons_per_image=8.0, crowd_fraction=0.2),
    "dense_over_100": dict(n_images=6, persons_per_image=(120, 180), size_range=(4.0, 30.0)),
    "tiny": dict(n_images=30, persons_per_image=10.0, size_range=(2.0, 20.0)),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("iou_type", ["bbox", "keypoints"])
def test_parity_with_pycocotools(case, iou_type):
    kp = iou_type == "keypoints"
    gt = person_set(seed=hash(case) % 1000, keypoints=kp, **CASES[case])
    dets = detections(gt, seed=3, keypoints=kp)
    ours = evaluate(gt, dets, iou_type)
    assert_same(ours.stats, reference(gt, dets, iou_type).stats)
    assert ours.reference_stats is None


def test_score_ties_keep_input_order():
    gt = person_set(10, 6.0, seed=5)
    dets = detections(gt, seed=9, score_decimals=1)  # many exact ties
    assert len({d["score"] for d in dets}) < len(dets) / 3
    assert_same(evaluate(gt, dets, "bbox").stats, reference(gt, dets, "bbox").stats)
    shuffled = list(reversed(dets))
    assert_same(evaluate(gt, shuffled, "bbox").stats, reference(gt, shuffled, "bbox").stats)


def test_gt_ignore_key_is_overwritten_by_iscrowd():
    gt = person_set(8, 5.0, seed=1, crowd_fraction=0.0)
    for a in gt["annotations"][::3]:
        a["ignore"] = 1  # pycocotools reads only iscrowd (cocoapi#466)
    dets = detections(gt, seed=2)
    assert_same(evaluate(gt, dets, "bbox").stats, reference(gt, dets, "bbox").stats)


def test_auto_max_dets_reports_real_values_where_pycocotools_prints_minus_one():
    gt = person_set(5, (150, 200), seed=7, size_range=(4, 24))
    dets = detections(gt, seed=1, false_per_image=20)
    ours = evaluate(gt, dets, "bbox", max_dets="auto")
    # the cap covers the most persons (not don't-care regions) in one image
    most = max(np.bincount([a["image_id"] for a in gt["annotations"] if not a["iscrowd"]]))
    assert ours.max_dets == [1, 10, int(most)]
    ref = reference(gt, dets, "bbox", max_dets=ours.max_dets)
    assert ref.stats[0] == -1  # the reference's quirk: AP is read at maxDets=100
    assert ours.stats[0] > 0
    assert_same(ours.reference_stats, ref.stats)
    # everything pycocotools reads at the last cap agrees
    assert_same(ours.stats[1:], ref.stats[1:])
    default = evaluate(gt, dets, "bbox")
    assert ours.stats[0] > default.stats[0]  # a cap of 100 understates dense scenes


def test_keypoint_caps_and_sigmas():
    gt = person_set(12, (20, 30), seed=4, keypoints=True)
    dets = detections(gt, seed=4, keypoints=True)
    ours = evaluate(gt, dets, "keypoints", max_dets="auto")
    ref = reference(gt, dets, "keypoints", max_dets=ours.max_dets)
    assert ref.stats[0] == -1 and ours.stats[0] > 0  # pycocotools reads keypoints at maxDets=20
    wide = [s * 2 for s in OKS_SIGMAS]
    with pytest.raises(FlyposeError, match="17 OKS sigmas needed"):
        evaluate(gt, dets, "keypoints", sigmas=wide[:16])
    assert evaluate(gt, dets, "keypoints", sigmas=wide).stats[0] > evaluate(gt, dets, "keypoints").stats[0]


def test_tiny_area_ranges_match_pycocotools_per_range():
    gt = person_set(20, 12.0, seed=11, size_range=(2, 40))
    dets = detections(gt, seed=5)
    ours = evaluate(gt, dets, "bbox", area_ranges="tiny")
    assert_same(ours.stats, reference(gt, dets, "bbox").stats)  # extra ranges change nothing else
    ranges = {"all": (0.0, 1e10), **TINY_AREA_RANGES}
    ref = reference(gt, dets, "bbox", area_ranges=ranges)
    for i, label in enumerate(ranges):
        p = ref.eval["precision"][:, :, :, i, 2]
        expect = float(np.mean(p[p > -1])) if (p > -1).any() else -1.0
        assert math.isclose(ours.per_size[label]["AP"], expect, abs_tol=1e-12), label


def test_per_source_breakdown_matches_subset_evaluation():
    gt = person_set(30, 6.0, seed=2)
    dets = detections(gt, seed=2)
    ours = evaluate(gt, dets, "bbox", by="source")
    assert set(ours.by_source) == {"src0", "src1", "src2"}
    ids = [im["id"] for im in gt["images"] if im["attributes"]["source"] == "src1"]
    assert_same(ours.by_source["src1"]["stats"], reference(gt, dets, "bbox", img_ids=ids).stats)


def test_per_keypoint_oks_on_known_offsets():
    gt = person_set(1, (1, 1), seed=0, keypoints=True, crowd_fraction=0.0)
    a = gt["annotations"][0]
    kp = np.asarray(a["keypoints"], float).reshape(17, 3)
    kp[:, 2] = 2
    kp[:, :2] = [a["bbox"][0] + 5, a["bbox"][1] + 5]
    a["keypoints"] = [float(v) for v in kp.ravel()]
    a["num_keypoints"] = 17
    det = kp.copy()
    det[:5, 0] += 3.0  # the face is 3 px off, the body exact
    res = evaluate(gt, [{"image_id": 1, "category_id": 1, "score": 0.9,
                         "keypoints": [float(v) for v in det.ravel()]}], "keypoints")
    pk = res.per_keypoint
    assert pk["matched_pairs"] == 1
    var = (2 * np.asarray(OKS_SIGMAS)) ** 2
    expect_nose = math.exp(-(9.0 / var[0]) / (a["area"] + np.spacing(1)) / 2)
    assert pk["keypoints"]["nose"]["mean_oks"] == pytest.approx(expect_nose, abs=1e-12)
    assert pk["keypoints"]["left_hip"]["mean_oks"] == 1.0
    assert pk["body"]["mean_oks"] == 1.0 and pk["face"]["mean_oks"] < 1.0


@pytest.mark.parametrize("bad,message", [
    ([{"image_id": 999, "bbox": [1, 1, 2, 2], "score": 0.5}], "image_id 999 is not in the ground truth"),
    ([{"image_id": 1, "bbox": [1, 1, 2, 2], "score": float("nan")}], "score must be a finite number"),
    ([{"image_id": 1, "bbox": [1, 1, 2, 2], "score": -0.1}], "score must be a finite number >= 0"),
    ([{"image_id": 1, "bbox": [1, 1, -2, 2], "score": 0.5}], "negative width or height"),
    ([{"image_id": 1, "bbox": [1, 1], "score": 0.5}], "bbox must be 4 finite numbers"),
])
def test_bad_results(bad, message):
    gt = person_set(3, 2.0, seed=0)
    with pytest.raises(FlyposeError, match=message):
        evaluate(gt, bad, "bbox")


def test_bad_keypoint_results_and_empty_results():
    gt = person_set(3, 2.0, seed=0, keypoints=True)
    with pytest.raises(FlyposeError, match=r"results\[0\]: keypoints must be 51 numbers"):
        evaluate(gt, [{"image_id": 1, "score": 0.5, "keypoints": [1, 2, 3]}], "keypoints")
    bad_gt = json.loads(json.dumps(gt))
    bad_gt["annotations"][0]["keypoints"] = [1, 2, 2]
    with pytest.raises(FlyposeError, match="ground truth annotation .*: keypoints must be 51 numbers"):
        evaluate(bad_gt, detections(gt, seed=0, keypoints=True), "keypoints")
    empty = evaluate(gt, [], "bbox")
    assert empty.stats[0] == 0.0 and "empty" in empty.warnings[0]


def test_gt_without_area_or_iscrowd():
    gt = person_set(10, 4.0, seed=3, crowd_fraction=0.0)
    dets = detections(gt, seed=3)
    full = evaluate(gt, dets, "bbox").stats
    for a in gt["annotations"]:
        del a["area"], a["iscrowd"]
    res = evaluate(gt, dets, "bbox")
    assert len(res.warnings) == 2 and "no 'area'" in res.warnings[0]
    # areas were w*h to 4 decimals in the generator, so sizes agree up to rounding
    assert abs(res.stats[0] - full[0]) < 1e-9


def test_a_null_area_is_filled_as_a_missing_one_and_said(tmp_path):
    """"area": null was left to the engine and to the per-keypoint OKS, which read it as NaN (every
    keypoint's mean OKS NaN, no warning); now it is w*h of the box, said, as for a missing area."""
    gt = person_set(6, 3.0, seed=5, keypoints=True, crowd_fraction=0.0)
    dets = detections(gt, seed=5, keypoints=True)
    given = json.loads(json.dumps(gt))
    for a in given["annotations"][::2]:
        a["area"] = float(a["bbox"][2] * a["bbox"][3])  # what the fill gives, written out
    nulled = json.loads(json.dumps(given))
    for a in nulled["annotations"][::2]:
        a["area"] = None
    (tmp_path / "gt.json").write_text(json.dumps(nulled))
    want = evaluate(given, dets, "keypoints")
    for got in (evaluate(nulled, dets, "keypoints"), evaluate(tmp_path / "gt.json", dets, "keypoints")):
        assert got.stats == want.stats
        assert got.per_keypoint == want.per_keypoint
        assert all(np.isfinite(v["mean_oks"]) for v in got.per_keypoint["keypoints"].values())
        said = [w for w in got.warnings if "'area'" in w]
        assert len(said) == 1 and f"{len(nulled['annotations'][::2])} annotation(s) had no 'area' (or a null one)" in said[0]


def test_cli_eval_json_and_plot(tmp_path):
    gt = person_set(10, 5.0, seed=8)
    dets = detections(gt, seed=8)
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "res.json").write_text(json.dumps(dets))
    res = CliRunner().invoke(main, ["eval", str(tmp_path / "gt.json"), str(tmp_path / "res.json"),
                                    "--type", "bbox", "--max-dets", "auto", "--area-ranges", "tiny",
                                    "--by", "source", "--json", str(tmp_path / "o.json"),
                                    "--plot", str(tmp_path / "pr.png")])
    assert res.exit_code == 0, res.output
    out = json.loads((tmp_path / "o.json").read_text())
    assert len(out["stats"]) == 12 and out["named"]["AP"] == out["stats"][0]
    assert set(out["by_source"]) == {"src0", "src1", "src2"} and "tiny1" in out["per_size"]
    assert (tmp_path / "pr.png").read_bytes()[:4] == b"\x89PNG"
    bad = CliRunner().invoke(main, ["eval", str(tmp_path / "gt.json"), str(tmp_path / "gt.json")])
    assert bad.exit_code == 2 and "is a COCO dataset, not a results list" in bad.output


def test_plot_pr_writes_png(tmp_path):
    gt = person_set(5, 4.0, seed=1)
    res = evaluate(gt, detections(gt, seed=1), "bbox")
    assert plot_pr(res, tmp_path / "pr.png").stat().st_size > 1000


def test_keypoint_results_with_boxes_follow_the_first_result_rule():
    gt = person_set(10, 5.0, seed=6, keypoints=True)
    dets = detections(gt, seed=6, keypoints=True)
    for d in dets:
        xs, ys = d["keypoints"][0::3], d["keypoints"][1::3]
        d["bbox"] = [min(xs) - 5, min(ys) - 5, max(xs) - min(xs) + 10, max(ys) - min(ys) + 10]
    assert_same(evaluate(gt, dets, "keypoints").stats, reference(gt, dets, "keypoints").stats)


def test_eval_table_weights_by_images(tmp_path):
    import yaml

    sets = []
    for name, n in (("a", 4), ("b", 12)):
        gt = person_set(n, 5.0, seed=n)
        dets = detections(gt, seed=n, recall=0.5 if name == "a" else 0.95)
        (tmp_path / f"{name}.json").write_text(json.dumps(gt))
        (tmp_path / f"{name}-res.json").write_text(json.dumps(dets))
        sets.append({"name": name, "gt": f"{name}.json", "results": f"{name}-res.json"})
    suite = tmp_path / "suite.yaml"
    suite.write_text(yaml.safe_dump({"name": "demo", "type": "bbox", "sets": sets}))
    from flypose_data.quality.eval_table import run_suite

    table = run_suite(suite)
    a, b = (evaluate(tmp_path / f"{n}.json", tmp_path / f"{n}-res.json").stats[0] for n in ("a", "b"))
    assert table.average["AP"] == pytest.approx((4 * a + 12 * b) / 16, abs=1e-12)
    res = CliRunner().invoke(main, ["eval-table", str(suite)])
    assert res.exit_code == 0 and "| **weighted average** | 16 | 1.000 |" in res.output
    assert "| a | 4 | 0.250 |" in res.output
    res = CliRunner().invoke(main, ["eval-table", str(suite), "--format", "csv"])
    assert res.output.splitlines()[0] == "set,images,weight,AP,AP50,AP75,AP_small,AR"
    sets[1]["results"] = "missing.json"
    suite.write_text(yaml.safe_dump({"name": "demo", "sets": sets}))
    res = CliRunner().invoke(main, ["eval-table", str(suite)])
    assert res.exit_code == 2 and "results file 'missing.json' of set 'b' not found" in res.output


def reference_per_keypoint(gt: dict, dets: list[dict], max_dets: list[int]) -> tuple[int, np.ndarray, np.ndarray]:
    """The per-keypoint OKS table from pycocotools' own matches at OKS 0.5 (area all, last cap):
    matched pairs, per-keypoint sums and counts. A match to annotation id 0 is pycocotools' 'no
    match' (see evaluate's id-0 note)."""
    ref = reference(gt, dets, "keypoints", max_dets=max_dets)
    anns = {a["id"]: a for a in gt["annotations"]}
    res = ref.cocoDt.anns
    var = (2 * np.asarray(OKS_SIGMAS)) ** 2
    sums, counts, pairs = np.zeros(17), np.zeros(17), 0
    for e in ref.evalImgs:
        if e is None or e["aRng"] != ref.params.areaRng[0] or e["maxDet"] != ref.params.maxDets[-1]:
            continue
        for dt_id, gt_id in zip(e["dtIds"], e["dtMatches"][0]):
            g = anns.get(int(gt_id)) if gt_id > 0 else None
            if g is None or g["iscrowd"] or g["num_keypoints"] == 0:
                continue
            pairs += 1
            gk = np.asarray(g["keypoints"], float).reshape(17, 3)
            dk = np.asarray(res[dt_id]["keypoints"], float).reshape(17, 3)
            v = gk[:, 2] > 0
            e_k = ((dk[:, 0] - gk[:, 0]) ** 2 + (dk[:, 1] - gk[:, 1]) ** 2) / var / (g["area"] + np.spacing(1)) / 2
            sums[v] += np.exp(-e_k[v])
            counts[v] += 1
    return pairs, sums, counts


def assert_per_keypoint_is_pycocotools(result, gt: dict, dets: list[dict]) -> None:
    pairs, sums, counts = reference_per_keypoint(gt, dets, result.max_dets)
    ours = result.per_keypoint
    assert ours["matched_pairs"] == pairs > 0
    for i, name in enumerate(ours["keypoints"]):
        assert ours["keypoints"][name]["count"] == counts[i]
        assert ours["keypoints"][name]["mean_oks"] == pytest.approx(sums[i] / counts[i], abs=1e-12)


@pytest.mark.parametrize("caps", [None, "auto"])
def test_per_keypoint_pairs_are_pycocotools_matches(caps):
    """The table's keypoints are read back from the engine for the matched pairs only: a pair
    whose keypoints came from another annotation or result would move these means."""
    gt = person_set(25, (10, 40), seed=12, keypoints=True)
    dets = detections(gt, seed=12, keypoints=True)
    assert_per_keypoint_is_pycocotools(evaluate(gt, dets, "keypoints", max_dets=caps), gt, dets)


def test_per_keypoint_means_do_not_depend_on_the_order_the_engine_gives_its_pairs():
    """hotcoco hands the matches over as a hash map, whose order changed from run to run: the means
    then differed in their last digit between two runs of one evaluation (seen: 0.9458805767575713
    and ...712). The pairs are summed in result order."""
    from flypose_data.quality.evaluate import _inputs, _per_keypoint, _run_engine, parse_area_ranges

    gt = person_set(25, (10, 40), seed=12, keypoints=True)
    inp = _inputs(gt, detections(gt, seed=12, keypoints=True), "keypoints", None, None, None)
    matches = _run_engine(inp.loaded, "keypoints", inp.caps, parse_area_ranges(None, "keypoints"), inp.sigmas).matches
    items = list(matches.items())
    orders = [items, items[::-1], sorted(items, key=lambda kv: kv[1]), items[1::2] + items[::2]]
    tables = [_per_keypoint(dict(order), inp.loaded, inp.sigmas) for order in orders]
    assert len(items) > 100 and all(t == tables[0] for t in tables[1:])


@pytest.mark.parametrize("iou_type", ["bbox", "keypoints"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_match_counts_equal_pycocotools(iou_type, seed):
    from flypose_data.quality.evaluate import match

    from .reference_matching import pycocotools_matching

    gt = person_set(25, (1, 30), seed=seed, crowd_fraction=0.1, keypoints=True, empty_fraction=0.1)
    dets = detections(gt, seed=seed + 10, keypoints=iou_type == "keypoints")
    m = match(gt, dets, iou_type)
    assert m.counts() == pycocotools_matching(gt, dets, iou_type, m.max_dets)
    assert len(m.result_status) == len(dets)
    # every TP names a GT that names it back
    for i, (st, g) in enumerate(zip(m.result_status, m.result_match)):
        if st == "tp":
            assert m.gt_status[g] == "tp" and m.gt_match[g] == i
    crowd = {a["id"] for a in gt["annotations"] if a["iscrowd"]}
    assert all(m.gt_status[a] == "ignored" for a in crowd)


@pytest.mark.parametrize("iou_type,caps", [("bbox", [1, 5, 10]), ("keypoints", [10])])
def test_per_image_cap_applied_before_the_engine_keeps_pycocotools_numbers(iou_type, caps):
    """Only each image's top maxDets[-1] results (stable by score) reach the engine; with many
    tied scores and twice as many results as the cap, every stat is still pycocotools'."""
    kp = iou_type == "keypoints"
    gt = person_set(8, (30, 45), seed=21, keypoints=kp, crowd_fraction=0.1)
    dets = detections(gt, seed=22, keypoints=kp, score_decimals=1)
    ours = evaluate(gt, dets, iou_type, max_dets=caps)
    printed = ours.reference_stats or ours.stats  # what pycocotools' summarize prints (quirk 6)
    assert_same(printed, reference(gt, dets, iou_type, max_dets=caps).stats)
    assert any(f"past the per-image cap of {caps[-1]}" in w for w in ours.warnings)
    ref = reference(gt, dets[::-1], iou_type, max_dets=caps)
    shuffled = evaluate(gt, dets[::-1], iou_type, max_dets=caps)
    assert_same(shuffled.reference_stats or shuffled.stats, ref.stats)
    assert np.array_equal(shuffled.precision, ref.eval["precision"][:, :, 0, :, :])


def test_per_image_cap_is_per_category_for_all_categories():
    """pycocotools caps each (image, category) on its own: a second class must not use up the
    person class's share of the cap."""
    gt = person_set(6, (20, 30), seed=31)
    dets = detections(gt, seed=32, score_decimals=2)
    gt["categories"].append({"id": 2, "name": "car"})
    top = max(a["id"] for a in gt["annotations"])
    gt["annotations"] += [{**a, "id": top + i + 1, "category_id": 2} for i, a in enumerate(gt["annotations"])]
    dets += [{**d, "category_id": 2, "score": round(1 - d["score"], 2)} for d in dets]
    caps = [1, 5, 12]
    ours = evaluate(gt, dets, "bbox", max_dets=caps, category="all")
    assert_same(ours.reference_stats or ours.stats, reference(gt, dets, "bbox", max_dets=caps).stats)


def test_match_marks_results_past_the_cap_ignored():
    from flypose_data.quality.evaluate import match

    from .reference_matching import pycocotools_matching

    gt = person_set(10, (8, 14), seed=41)
    dets = detections(gt, seed=42, score_decimals=1)
    m = match(gt, dets, "bbox", max_dets=[1, 2, 4])
    assert m.counts() == pycocotools_matching(gt, dets, "bbox", m.max_dets)
    scored: dict[int, int] = {}
    for d, st in zip(dets, m.result_status):
        if st != "ignored":
            scored[d["image_id"]] = scored.get(d["image_id"], 0) + 1
    assert max(scored.values()) == 4
    for i, (st, g) in enumerate(zip(m.result_status, m.result_match)):
        if st == "tp":
            assert m.gt_match[g] == i
