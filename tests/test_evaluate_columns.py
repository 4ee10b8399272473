"""eval's column-at-a-time input checks agree with the record-by-record rules they stand in for.

check_results first tries `_results_pass` (whole columns in C) and falls back to `_check_each`
(one result at a time, which names the first bad one); prepare_gt looks at whole columns and
touches only the records that lack a field. Generated inputs with every kind of bad value show
that the fast path never accepts what the loop refuses and, where it accepts, gives the same
results; prepare_gt is compared with the record loop it replaced (kept below as the reference).
"""

from __future__ import annotations

import copy

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flypose_data.utils.errors import FlyposeError
from flypose_data.quality.evaluate import _check_each, _results_pass, check_results, gt_warnings, prepare_gt

K = 17
IMAGE_IDS = {1, 2, 3}
CAT_IDS = {1, 2}


class Sub(dict):
    """A dict subclass: the loop takes it (isinstance), the column check leaves it to the loop."""


BAD_NUMBERS = [float("nan"), float("inf"), -float("inf"), "1", None, True, False, [1], 1e308, 10**400, -1.0]


@st.composite
def result(draw, iou_type: str) -> object:
    r: dict = {"image_id": draw(st.sampled_from([1, 2, 3, 1.0, "1", 9, None, True, [1]])),
               "score": draw(st.sampled_from([0.5, 0, 1, 0.25] + BAD_NUMBERS))}
    cat = draw(st.sampled_from(["absent", 1, 2, 7, "1"]))
    if cat != "absent":
        r["category_id"] = cat
    box = draw(st.sampled_from(["absent", "good", "neg", "short", "bad", "none", "tuple"]))
    if box != "absent":
        r["bbox"] = {"good": [1.0, 2, 3.5, 4], "neg": [1, 2, -3, 4], "short": [1, 2, 3], "none": None,
                     "tuple": (1, 2, 3, 4), "bad": [1, 2, draw(st.sampled_from(BAD_NUMBERS)), 4]}[box]
    if iou_type == "keypoints":
        kp = draw(st.sampled_from(["good", "short", "bad", "absent", "none"]))
        if kp != "absent":
            good = [float(i) for i in range(3 * K)]
            r["keypoints"] = {"good": good, "short": good[:-3], "none": None,
                              "bad": good[:5] + [draw(st.sampled_from(BAD_NUMBERS))] + good[6:]}[kp]
    kind = draw(st.sampled_from(["dict"] * 8 + ["sub", "list"]))
    return Sub(r) if kind == "sub" else (list(r.items()) if kind == "list" else r)


def loop_outcome(results, iou_type, keep):
    try:
        return _check_each(results, IMAGE_IDS, CAT_IDS, iou_type, K, "results", keep)
    except FlyposeError as exc:
        return exc
    except (TypeError, OverflowError) as exc:  # an unhashable category id, a 400-digit score: the loop
        return type(exc)                      # raises these as it always did


GOOD = {"image_id": 1, "category_id": 1, "score": 0.5, "bbox": [1, 2, 3, 4], "keypoints": [1.0] * 3 * K}
FIELD_VALUES = {"image_id": [9, "1", None, True, 1.0, [1]], "category_id": [7, "1", 2, None, [1]],
                "score": BAD_NUMBERS, "bbox": [[1, 2, -3, 4], [1, 2, 3], None, (1, 2, 3, 4)]
                + [[1, 2, v, 4] for v in BAD_NUMBERS],
                "keypoints": [[1.0] * (3 * K - 3), None, "x"] + [[1.0] * 5 + [v] + [1.0] * (3 * K - 6) for v in BAD_NUMBERS]}


@st.composite
def one_bad_value(draw) -> list:
    """Good results and one with a single field changed (or dropped), somewhere among them."""
    bad = dict(GOOD)
    field = draw(st.sampled_from(sorted(FIELD_VALUES)))
    if draw(st.integers(0, 5)) == 0:
        del bad[field]
    else:
        bad[field] = draw(st.sampled_from(FIELD_VALUES[field]))
    results = [dict(GOOD) for _ in range(4)]
    results.insert(draw(st.integers(0, 4)), bad)
    return results


def agree(results, iou_type, keep):
    fast = _results_pass(results, IMAGE_IDS, CAT_IDS, iou_type, K, keep)
    slow = loop_outcome(results, iou_type, keep)
    if fast is not None:
        assert isinstance(slow, tuple), (results, slow)
        kept, left_out = fast
        assert left_out == slow[1]
        assert [id(r) for r in kept] == [id(r) for r in slow[0]]
    if isinstance(slow, Exception):
        with pytest.raises(FlyposeError) as caught:
            check_results(results, IMAGE_IDS, CAT_IDS, iou_type, K, keep=keep)
        assert str(caught.value) == str(slow)  # the loop's own message, naming the first bad result


@settings(max_examples=300, deadline=None)
@given(results=one_bad_value(), iou_type=st.sampled_from(["bbox", "keypoints"]), keep=st.sampled_from([None, {1}, {2}]))
def test_column_check_finds_every_bad_value_the_loop_finds(results, iou_type, keep):
    agree(results, iou_type, keep)


@settings(max_examples=300, deadline=None)
@given(data=st.data(), iou_type=st.sampled_from(["bbox", "keypoints"]), keep=st.sampled_from([None, {1}, {2}]))
def test_column_check_never_passes_what_the_loop_refuses(data, iou_type, keep):
    n = data.draw(st.integers(0, 6))
    agree(data.draw(st.lists(result(iou_type), min_size=n, max_size=n)), iou_type, keep)


def test_column_check_passes_a_clean_results_list():
    """The fast path is taken at all (else the check would be only as fast as the loop)."""
    results = [{"image_id": i % 3 + 1, "category_id": 1 + i % 2, "score": 0.1 * i, "keypoints": [2.0] * 3 * K}
               for i in range(10)]
    kept, left_out = _results_pass(results, IMAGE_IDS, CAT_IDS, "keypoints", K, {1})
    assert left_out == 5 and kept == [r for r in results if r["category_id"] == 1]
    warnings: list[str] = []
    out = check_results(results, IMAGE_IDS, CAT_IDS, "keypoints", K, keep={1}, warnings=warnings)
    assert out == kept and out[0] is not results[0]  # copies unless owned
    assert warnings == ["results: 5 result(s) of other categories left out"]


# ---------------------------------------------------------------- prepare_gt against its record loop


def prepare_gt_reference(gt, source="ground truth", owned=False, category=None, iou_type="bbox"):
    """prepare_gt as a loop over every record (the implementation before the column version; the
    messages are made by the same gt_warnings)."""
    anns = []
    missing_area = missing_crowd = missing_nkpt = left_out = 0
    seen: dict = {}
    for i, a in enumerate(gt.get("annotations", [])):
        if category is not None and a.get("category_id", category["id"]) != category["id"]:
            left_out += 1
            continue
        if a.get("id") in seen:
            raise FlyposeError(f"{source}: annotations[{i}].id {a['id']} is also the id of annotations[{seen[a['id']]}]; "
                               "pycocotools would score one of them twice. Give every annotation its own id")
        seen[a.get("id")] = i
        if not owned:
            a = dict(a)
        if a.get("area") is None:
            a["area"] = float(a["bbox"][2] * a["bbox"][3])
            missing_area += 1
        if "iscrowd" not in a:
            a["iscrowd"] = 0
            missing_crowd += 1
        if iou_type == "keypoints" and "num_keypoints" not in a and isinstance(a.get("keypoints"), list):
            a["num_keypoints"] = sum(1 for v in a["keypoints"][2::3] if v > 0)
            missing_nkpt += 1
        anns.append(a)
    warnings = gt_warnings(source, missing_area, missing_crowd, missing_nkpt, left_out, category, seen.get(0))
    cats = gt.get("categories") or [{"id": 1, "name": "person"}]
    if category is not None:
        cats = [category]
    return {**gt, "annotations": anns, "categories": cats}, warnings


@st.composite
def ground_truth(draw) -> dict:
    anns = []
    for _ in range(draw(st.integers(0, 7))):
        a = {"id": draw(st.integers(0, 5)), "image_id": 1, "bbox": [1, 2, draw(st.integers(0, 9)), 4]}
        area = draw(st.sampled_from(["absent", None, 12.5]))
        if area != "absent":
            a["area"] = area
        if draw(st.booleans()):
            a["iscrowd"] = draw(st.sampled_from([0, 1]))
        cat = draw(st.sampled_from(["absent", 1, 2]))
        if cat != "absent":
            a["category_id"] = cat
        if draw(st.booleans()):
            a["keypoints"] = [1, 1, draw(st.sampled_from([0, 1, 2]))] * K
            if draw(st.booleans()):
                a["num_keypoints"] = 3
        anns.append(a)
    return {"images": [{"id": 1}], "annotations": anns,
            "categories": [{"id": 1, "name": "person"}, {"id": 2, "name": "car"}]}


def outcome(fn, gt, **kw):
    try:
        return fn(gt, **kw)
    except FlyposeError as exc:
        return str(exc)


@settings(max_examples=300, deadline=None)
@given(gt=ground_truth(), category=st.sampled_from([None, {"id": 1, "name": "person"}, {"id": 2, "name": "car"}]),
       iou_type=st.sampled_from(["bbox", "keypoints"]), owned=st.booleans())
def test_prepare_gt_is_its_record_loop(gt, category, iou_type, owned):
    kw = dict(source="gt.json", owned=owned, category=category, iou_type=iou_type)
    before = copy.deepcopy(gt)
    ours = outcome(prepare_gt, copy.deepcopy(gt) if owned else gt, **kw)
    if not owned:
        assert gt == before  # the caller's records are not touched
    assert ours == outcome(prepare_gt_reference, copy.deepcopy(gt), **kw)
