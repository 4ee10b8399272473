"""Bad input: converted correctly or recorded with file and line; never a traceback."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from flypose_data.sources.cards import load_card
from flypose_data.cli import main
from flypose_data.convert.split import convert, write_result
from flypose_data.utils.errors import StrictModeError

from .conftest import A_SPLIT, write_image


def visdrone_root(tmp_path: Path, files: dict[str, bytes], size=(100, 80)) -> Path:
    root = tmp_path / "vd"
    (root / "annotations").mkdir(parents=True, exist_ok=True)
    for stem, data in files.items():
        (root / "annotations" / f"{stem}.txt").write_bytes(data)
        write_image(root / "images" / f"{stem}.jpg", *size)
    return root


def test_text_quirks_are_read_correctly(tmp_path):
    root = visdrone_root(tmp_path, {
        "crlf": b"1,2,10,20,1,1,0,0\r\n3,4,10,20,1,2,0,1\r\n",
        "bom": b"\xef\xbb\xbf1,2,10,20,1,1,0,0\n",
        "trailing": b"1,2,10,20,1,1,0,0,\n\n\n5,5,5,5,1,1,0,0,\n",
        "empty": b"",
        "café_图": b"1,2,10,20,1,1,0,0\n",
    })
    result = convert(load_card("visdrone"), root, split="val")
    led = result.ledger
    assert (led.read, led.kept, led.dropped) == (6, 6, 0)
    names = {im["file_name"] for im in result.coco["images"]}
    assert "café_图.jpg" in names and "empty.jpg" in names  # empty file: a background image
    empty_id = next(im["id"] for im in result.coco["images"] if im["file_name"] == "empty.jpg")
    assert not [a for a in result.coco["annotations"] if a["image_id"] == empty_id]


def test_malformed_lines_are_recorded_with_file_and_line(tmp_path):
    root = visdrone_root(tmp_path, {"bad": (
        b"1,2,10,20,1,1,0,0\n"      # 1 ok
        b"1,2,10,20,1,1,0\n"        # 2 wrong field count
        b"1,2,x,20,1,1,0,0\n"       # 3 non-numeric
        b"1,2,nan,20,1,1,0,0\n"     # 4 NaN
        b"1,2,-5,20,1,1,0,0\n"      # 5 negative size
        b"500,500,10,10,1,1,0,0\n"  # 6 entirely outside a 100x80 image
    )})
    result = convert(load_card("visdrone"), root, split="val")
    by_line = {d["line"]: d["reason"] for d in result.ledger.drops}
    assert by_line == {2: "malformed_line", 3: "malformed_line", 4: "malformed_line",
                       5: "negative_size", 6: "degenerate_box"}
    assert all(d["file"] == "bad.txt" for d in result.ledger.drops)
    assert result.ledger.kept == 1 and result.ledger.balanced()
    with pytest.raises(StrictModeError, match=r"bad.txt line 2: malformed_line"):
        convert(load_card("visdrone"), root, split="val", strict=True)


def test_label_without_image_drops_its_objects(tmp_path):
    root = visdrone_root(tmp_path, {"a": b"1,2,10,20,1,1,0,0\n"})
    (root / "annotations/orphan.txt").write_text("1,2,10,20,1,1,0,0\n4,4,4,4,1,2,0,0\n")
    result = convert(load_card("visdrone"), root, split="val")
    assert result.ledger.dropped_by_reason == {"image_not_found": 2}
    assert result.ledger.image_problems[0]["reason"] == "image_not_found"
    assert [im["file_name"] for im in result.coco["images"]] == ["a.jpg"]


def test_coco_json_defects(tmp_path):
    src = tmp_path / "ann.json"
    src.write_text(json.dumps({
        "images": [{"id": 1, "file_name": "a.jpg", "width": 100, "height": 100},
                   {"id": 1, "file_name": "dup.jpg", "width": 100, "height": 100},
                   {"id": 2, "file_name": "/etc/passwd", "width": 100, "height": 100},
                   {"id": 3, "file_name": "../../escape.jpg", "width": 100, "height": 100},
                   {"id": 4, "file_name": "sub\\win.jpg", "width": 100, "height": 100}],
        "annotations": [
            {"id": 1, "image_id": 1, "category_id": 1, "bbox": [1, 1, 10, 10]},
            {"id": 1, "image_id": 1, "category_id": 1, "bbox": [2, 2, 10, 10]},
            {"id": 2, "image_id": 99, "category_id": 1, "bbox": [1, 1, 10, 10]},
            {"id": 3, "image_id": 1, "category_id": 42, "bbox": [1, 1, 10, 10]},
            {"id": 4, "image_id": 1, "category_id": 1, "bbox": [1, 1, "x", 10]},
            {"id": 5, "image_id": 2, "category_id": 1, "bbox": [1, 1, 10, 10]},
            {"id": 6, "image_id": 3, "category_id": 1, "bbox": [1, 1, 10, 10]},
            {"id": 7, "image_id": 4, "category_id": 1, "bbox": [1, 1, 10, 10], "keypoints": [1, 2]},
            {"id": 8, "image_id": 4, "category_id": 1, "bbox": [1, 1, 10, 10]},
        ],
        "categories": [{"id": 1, "name": "person"}]}))
    result = convert(load_card("coco_person"), src, split="val2017")
    reasons = {d["source_id"]: d["reason"] for d in result.ledger.drops}
    assert reasons == {1: "duplicate_annotation_id", 2: "annotation_without_image",
                       3: "unknown_category", 4: "invalid_bbox", 5: "unsafe_file_name",
                       6: "unsafe_file_name", 7: "invalid_keypoints"}
    problems = [p["reason"] for p in result.ledger.image_problems]
    assert problems.count("unsafe_file_name") == 2 and "duplicate_image_id" in problems
    assert sorted(im["file_name"] for im in result.coco["images"]) == ["a.jpg", "sub/win.jpg"]
    assert result.ledger.kept == 2 and result.ledger.balanced()


def test_hit_uav_style_missing_fields_and_zero_ids(tmp_path):
    src = tmp_path / "val.json"
    src.write_text(json.dumps({
        "images": [{"id": 0, "filename": "1_60_50_0_00001.jpg", "width": 640, "height": 512}],
        "annotation": [{"id": 0, "image_id": 0, "category_id": 0, "bbox": [1, 1, 3, 4]}],
        "categories": [{"id": 0, "name": "Person"}, {"id": 4, "name": "DontCare"}]}))
    result = convert(load_card("hit_uav"), src)
    ann = result.coco["annotations"][0]
    assert (ann["iscrowd"], ann["area"], ann["bbox"]) == (0, 12.0, [1.0, 1.0, 3.0, 4.0])


def test_truncated_and_wrong_size_images_with_verify(tmp_path):
    root = visdrone_root(tmp_path, {"ok": b"1,1,5,5,1,1,0,0\n", "cut": b"1,1,5,5,1,1,0,0\n"})
    data = (root / "images/cut.jpg").read_bytes()
    (root / "images/cut.jpg").write_bytes(data[: len(data) // 2])
    (root / "images/junk.jpg").write_bytes(b"not an image")
    (root / "annotations/junk.txt").write_text("1,1,5,5,1,1,0,0\n")
    result = convert(load_card("visdrone"), root, split="val", verify_images=True)
    reasons = sorted(p["reason"] for p in result.ledger.image_problems)
    assert reasons == ["image_truncated", "image_unreadable"]
    assert set(result.ledger.dropped_by_reason) <= {"image_unreadable", "image_truncated"}
    assert result.ledger.dropped_by_reason["image_unreadable"] == 1

    src = tmp_path / "sz.json"
    src.write_text(json.dumps({"images": [{"id": 1, "file_name": "ok.jpg", "width": 50, "height": 50}],
                               "annotations": [], "categories": [{"id": 1, "name": "person"}]}))
    r = convert(load_card("coco_person"), src, split="val2017", images_root=root / "images", verify_images=True)
    assert r.ledger.image_problems[0]["reason"] == "image_size_mismatch"
    assert (r.coco["images"][0]["width"], r.coco["images"][0]["height"]) == (100, 80)


def test_symlink_out_of_root_is_refused(tmp_path):
    root = visdrone_root(tmp_path, {"a": b"1,1,5,5,1,1,0,0\n"})
    outside = write_image(tmp_path / "secret.jpg", 100, 80)
    (root / "images/a.jpg").unlink()
    (root / "images/a.jpg").symlink_to(outside)
    result = convert(load_card("visdrone"), root, split="val")
    assert result.ledger.image_problems[0]["reason"] == "outside_root"
    assert result.coco["images"] == []


def test_same_input_same_bytes(visdrone_split, tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    write_result(convert(load_card("visdrone"), visdrone_split, images_root_label="x"), a)
    write_result(convert(load_card("visdrone"), visdrone_split, images_root_label="x"), b)
    assert a.read_bytes() == b.read_bytes()
    assert (tmp_path / "a.report.json").read_bytes() != b""


line = st.one_of(
    st.tuples(st.integers(-20, 120), st.integers(-20, 120), st.integers(-3, 60), st.integers(-3, 60),
              st.integers(0, 1), st.integers(0, 12), st.integers(0, 1), st.integers(0, 2)
              ).map(lambda t: ",".join(map(str, t))),
    st.text(alphabet="0123456789,.-xn ", max_size=30),
)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(line, max_size=25), min_size=1, max_size=4))
def test_accounting_invariant_holds(tmp_path_factory, files):
    tmp = tmp_path_factory.mktemp("prop")
    root = visdrone_root(tmp, {f"f{i}": "\n".join(lines).encode() for i, lines in enumerate(files)})
    result = convert(load_card("visdrone"), root, split="val")
    led = result.ledger
    nonblank = sum(1 for lines in files for ln in "\n".join(lines).split("\n") if ln.strip())
    assert led.read == nonblank
    assert led.read == led.kept + led.ignored + led.dropped
    assert len(result.coco["annotations"]) == led.kept + led.ignored
    assert sum(led.dropped_by_reason.values()) == led.dropped == len(led.drops)
    for a in result.coco["annotations"]:
        x, y, w, h = a["bbox"]
        assert w >= 1 and h >= 1 and x >= 0 and y >= 0 and x + w <= 100 and y + h <= 80


def test_cli_convert_errors_are_one_line(tmp_path, visdrone_split):
    runner = CliRunner()
    res = runner.invoke(main, ["convert", "nosuch", str(tmp_path), "-o", str(tmp_path / "o.json")])
    assert res.exit_code == 2 and res.output.startswith("error: no dataset card named 'nosuch'")
    assert "Traceback" not in res.output
    res = runner.invoke(main, ["convert", "visdrone", str(tmp_path / "missing"), "-o", str(tmp_path / "o.json")])
    assert res.exit_code == 2 and "source not found" in res.output
    res = runner.invoke(main, ["convert", "visdrone", str(visdrone_split), "--split", "nope", "-o", "x.json"])
    assert res.exit_code == 2 and "no split 'nope'" in res.output
    root = visdrone_root(tmp_path, {"bad": b"1,2\n"})
    res = runner.invoke(main, ["convert", "visdrone", str(root), "--split", "val", "--strict", "-o", str(tmp_path / "o.json")])
    assert res.exit_code == 1 and "bad.txt line 1: malformed_line" in res.output
    assert not (tmp_path / "o.json").exists()


def test_cli_convert_list_help_and_run(tmp_path, visdrone_split):
    runner = CliRunner()
    res = runner.invoke(main, ["convert", "--list"])
    assert res.exit_code == 0 and "visdrone" in res.output and "presumed" in res.output
    res = runner.invoke(main, ["convert", "visdrone", "--help"])
    assert res.exit_code == 0 and "annotations/*.txt" in res.output
    out = tmp_path / "o.json"
    res = runner.invoke(main, ["convert", "visdrone", str(visdrone_split), "-o", str(out)])
    assert res.exit_code == 0, res.output
    rep = json.loads((tmp_path / "o.report.json").read_text())
    assert rep["read"] == rep["kept"] + rep["ignored"] + rep["dropped"] > 0
    res = runner.invoke(main, ["convert", "generic", "--format", "voc", "--person-class", "p",
                               str(tmp_path), "-o", str(out)])
    assert res.exit_code == 2 and "no annotation files" in res.output


def test_cli_os_errors_are_one_line(tmp_path, visdrone_split):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    res = CliRunner().invoke(main, ["convert", "visdrone", str(visdrone_split), "-o", str(blocker / "out.json")])
    assert res.exit_code == 2 and res.output.startswith("error: ") and "Traceback" not in res.output


@pytest.mark.parametrize("card_name", sorted(__import__("flypose_data.sources.cards", fromlist=["card_names"]).card_names()))
@pytest.mark.parametrize("garbage", [b"\x00\xff\xfe garbage \n,,,\n", b"", b"{\"images\": 3}", b"<annotation><object>"])
def test_garbage_never_tracebacks(tmp_path, card_name, garbage):
    """Whatever bytes sit where a card expects annotations: a report or one clear error."""
    from flypose_data.utils.errors import FlyposeError

    card = load_card(card_name)
    split = A_SPLIT[card_name]
    pattern = card.layout["annotations"][0].format(split=split)
    name = pattern.replace("*", "x")
    target = tmp_path / "src" / name
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_bytes(garbage)
    try:
        result = convert(card, tmp_path / "src", split=split, point_box_size=10)
    except FlyposeError as exc:
        assert str(exc)
        return
    assert result.ledger.balanced()


def test_huge_and_non_finite_visdrone_fields_are_dropped_without_numpy_noise(tmp_path):
    import warnings

    root = visdrone_root(tmp_path, {"big": (b"1,2,10,20,1,1,0,0\n" b"1,2,10,20,1,1e400,0,0\n"
                                            b"1,2,10,20,1,9e30,0,0\n" b"1,2,10,20,inf,1,0,0\n")})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = convert(load_card("visdrone"), root, split="val")
    assert [w for w in caught if issubclass(w.category, RuntimeWarning)] == []
    led = result.ledger
    assert led.read == led.kept + led.ignored + led.dropped and led.kept == 1 and led.dropped == 3


def test_help_and_hints_say_what_the_readme_says():
    """`--split` has no default (the README's rule), and a missing extra's hint installs it the
    way the README does, from the checkout."""
    from flypose_data.utils.errors import extra_hint

    repo = Path(__file__).resolve().parents[1]
    readme = "".join(p.read_text() for p in [repo / "README.md", *sorted((repo / "docs").glob("*.md"))])  # and docs/
    res = CliRunner().invoke(main, ["convert", "--help"])
    assert "default split" not in res.output and "--split" in res.output
    for extra in ("train", "predict"):
        assert f"pip install '.[{extra}]'" in readme and f"pip install '.[{extra}]'" in extra_hint(extra)


@pytest.mark.parametrize("where", ["image", "annotation"])
def test_ids_past_64_bits_are_refused_as_the_readme_says(tmp_path, where):
    big = "18446744073709551617"
    image_id = big if where == "image" else "7"
    ann_id = big if where == "annotation" else "1"
    write_image(tmp_path / "images/a.jpg", 20, 20)
    (tmp_path / "ann.json").write_text(
        f'{{"images": [{{"id": {image_id}, "file_name": "a.jpg", "width": 20, "height": 20}}], '
        f'"annotations": [{{"id": {ann_id}, "image_id": {image_id}, "category_id": 1, "bbox": [1, 1, 5, 5]}}], '
        '"categories": [{"id": 1, "name": "person"}]}')
    res = CliRunner().invoke(main, ["convert", "generic", "--format", "coco", "--person-class", "person",
                                    str(tmp_path / "ann.json"), "--images-root", str(tmp_path / "images"),
                                    "-o", str(tmp_path / "out.json")])
    assert res.exit_code == 2 and "ann.json" in res.output and "64 bits" in res.output
    assert not (tmp_path / "out.json").exists()


@pytest.mark.parametrize("image_id", [[1], {"a": 1}])
def test_a_list_or_object_as_image_id_is_a_drop_not_a_traceback(tmp_path, image_id):
    write_image(tmp_path / "images/a.jpg", 20, 20)
    doc = {"images": [{"id": 1, "file_name": "a.jpg", "width": 20, "height": 20}],
           "annotations": [{"id": 1, "image_id": image_id, "category_id": 1, "bbox": [1, 1, 5, 5]}],
           "categories": [{"id": 1, "name": "person"}]}
    (tmp_path / "a.json").write_text(json.dumps(doc))
    res = CliRunner().invoke(main, ["convert", "generic", "--format", "coco", "--person-class", "person",
                                    str(tmp_path / "a.json"), "--images-root", str(tmp_path / "images"),
                                    "-o", str(tmp_path / "o.json")])
    assert res.exit_code == 0 and res.exception is None and "annotation_without_image" in res.output
    gt = {**doc, "annotations": [{**doc["annotations"][0], "image_id": 1, "area": 25, "iscrowd": 0}]}
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "r.json").write_text(json.dumps([{"image_id": image_id, "category_id": 1, "bbox": [1, 1, 5, 5],
                                                  "score": 0.5}]))
    res = CliRunner().invoke(main, ["eval", str(tmp_path / "gt.json"), str(tmp_path / "r.json")])
    assert res.exit_code == 2 and "r.json" in res.output and "is not in the ground truth" in res.output


def test_a_nul_byte_in_a_file_name_is_refused_by_name(tmp_path):
    write_image(tmp_path / "images/a.jpg", 20, 20)
    doc = {"images": [{"id": 1, "file_name": "a\u0000.jpg", "width": 20, "height": 20}], "annotations": [],
           "categories": [{"id": 1, "name": "person"}]}
    (tmp_path / "n.json").write_text(json.dumps(doc))
    res = CliRunner().invoke(main, ["convert", "generic", "--format", "coco", "--person-class", "person",
                                    str(tmp_path / "n.json"), "--images-root", str(tmp_path / "images"),
                                    "--verify-images", "-o", str(tmp_path / "o.json")])
    assert res.exit_code == 0 and res.exception is None and "1 image problem(s)" in res.output
    problems = json.loads((tmp_path / "o.report.json").read_text())["image_problems"]
    assert "NUL byte" in json.dumps(problems)
    res = CliRunner().invoke(main, ["validate", str(tmp_path / "n.json"), "--images-root", str(tmp_path / "images")])
    assert res.exit_code == 1 and "NUL byte" in res.output


TOKENS = ["0", "1", "2", "7", "11", "12", "-3", "-0", "+4", "05", "1.5", "2.0", "1e3", "1e400", "9e30", "inf", "nan",
          "99999999999999999999", "999999999999999999", "x", "", "-", "+", "+-1", "1-2", "--1", "+05"]


@settings(max_examples=60, deadline=None)
@given(files=st.lists(st.lists(st.lists(st.sampled_from(TOKENS) | st.integers(0, 99).map(str), min_size=8, max_size=8)
                               | st.lists(st.integers(0, 99).map(str), min_size=7, max_size=9),
                               min_size=0, max_size=5), min_size=1, max_size=4),
       mostly_clean=st.booleans())
def test_visdrone_block_parse_equals_the_line_parser(tmp_path_factory, files, mostly_clean):
    """The one-call parse of all clean label files (integers first, floats where a token is not
    an integer) gives the conversion and the accounting of the line-by-line parser, byte for byte."""
    from flypose_data.sources.formats import visdrone_txt

    if mostly_clean:  # plain integer rows, one odd token at most: the block path's usual case
        files = [[[t if t.lstrip("-").isdigit() else "3" for t in row] for row in rows] for rows in files]
        if files[0]:
            files[0][0][5] = TOKENS[len(files) % len(TOKENS)]
    root = visdrone_root(tmp_path_factory.mktemp("vd"), {
        f"f{i}": "".join(",".join(row) + "\n" for row in rows).encode() for i, rows in enumerate(files)})
    fast = convert(load_card("visdrone"), root, split="val")
    parsers = visdrone_txt._integer_block, visdrone_txt._parse_block
    visdrone_txt._integer_block = visdrone_txt._parse_block = lambda *args: None  # every file through the line parser
    try:
        slow = convert(load_card("visdrone"), root, split="val")
    finally:
        visdrone_txt._integer_block, visdrone_txt._parse_block = parsers
    assert json.dumps(fast.coco, sort_keys=True) == json.dumps(slow.coco, sort_keys=True)
    def accounting(ledger):  # the block path records its drops before the files it leaves to the line parser
        out = ledger.to_dict()
        out["drops"] = sorted(out["drops"], key=lambda e: json.dumps(e, sort_keys=True))
        return out

    assert accounting(fast.ledger) == accounting(slow.ledger)



@pytest.mark.parametrize("case", ["all rows", "images missing", "a negative size"])
def test_visdrone_split_table_join_equals_joining_each_image(tmp_path, case):
    """The columns taken from the split's one table (all its rows, or the kept images' rows)
    give the conversion and the accounting that joining each image's table does."""
    from flypose_data.convert import split as convert_module

    rng = np.random.default_rng(3)
    files = {}
    for i in range(12):
        rows = [f"{rng.integers(0, 90)},{rng.integers(0, 70)},{rng.integers(0, 30)},{rng.integers(0, 30)},"
                f"{rng.integers(0, 2)},{rng.integers(0, 12)},{rng.integers(0, 3)},{rng.integers(0, 3)}"
                for _ in range(int(rng.integers(0, 6)))]
        files[f"f{i:02d}"] = "".join(r + "\n" for r in rows).encode()
    if case == "a negative size":
        files["f03"] = b"1,2,-3,4,1,1,0,0\n5,6,7,8,1,2,0,0\n"
    root = visdrone_root(tmp_path, files)
    if case == "images missing":
        for stem in ("f00", "f05", "f11"):
            (root / "images" / f"{stem}.jpg").unlink()
    fast = convert(load_card("visdrone"), root, split="val")
    joined = convert_module._Columns._join_split_table
    convert_module._Columns._join_split_table = lambda self, segs, counts: False
    try:
        slow = convert(load_card("visdrone"), root, split="val")
    finally:
        convert_module._Columns._join_split_table = joined
    assert fast.coco["annotations"] and fast.coco == slow.coco
    assert fast.ledger.to_dict() == slow.ledger.to_dict()
    if case == "images missing":
        assert fast.ledger.dropped_by_reason["image_not_found"] > 0


def test_every_reader_reports_images_that_are_not_there_the_same_way(tmp_path):
    """Issue 36: a COCO file gives each image's size, a VisDrone label file does not. Without the
    images the first keeps its records and the second drops them, but both state the absence in
    the same report field and the same one line, in convert and per source in build."""
    import shutil

    import yaml

    sample = Path(__file__).resolve().parents[1] / "flypose_data/sample"
    shutil.copytree(sample / "hit_uav/annotations", tmp_path / "hit_uav/annotations")
    shutil.copytree(sample / "visdrone/val/annotations", tmp_path / "visdrone/val/annotations")
    (tmp_path / "visdrone/val/images").mkdir()
    hit = convert(load_card("hit_uav"), tmp_path / "hit_uav/annotations/train.json")
    vis = convert(load_card("visdrone"), tmp_path / "visdrone/val", split="val")
    n_hit = len(json.loads((sample / "hit_uav/annotations/train.json").read_text())["images"])
    n_vis = len(list((sample / "visdrone/val/annotations").glob("*.txt")))
    assert hit.report()["images_not_found"] == {"images": n_hit, "kept": n_hit, "dropped": 0}
    assert len(hit.coco["images"]) == n_hit and hit.ledger.kept > 0  # the sizes are the file's: kept
    assert vis.report()["images_not_found"] == {"images": n_vis, "kept": 0, "dropped": n_vis}
    assert vis.coco["images"] == [] and vis.ledger.kept == vis.ledger.ignored == 0 < vis.ledger.dropped
    for result in (hit, vis):
        assert {p["reason"] for p in result.ledger.image_problems} == {"image_not_found"}
    with pytest.raises(StrictModeError, match="image_not_found: .* does not exist; kept with the annotation's size"):
        convert(load_card("hit_uav"), tmp_path / "hit_uav/annotations/train.json", strict=True)

    res = CliRunner().invoke(main, ["convert", "hit_uav", str(tmp_path / "hit_uav/annotations/train.json"),
                                    "-o", str(tmp_path / "hit.json")])
    assert res.exit_code == 0, res.output
    assert (f"warning: {n_hit} image(s) not found under {hit.layout.images_root}: {n_hit} kept with the "
            "annotation's size") in res.output
    recipe = tmp_path / "r.yaml"
    recipe.write_text(yaml.safe_dump({"name": "missing", "sources": [
        {"card": "hit_uav", "root": str(tmp_path / "hit_uav/annotations/train.json"), "splits": ["train"]},
        {"card": "visdrone", "root": str(tmp_path / "visdrone/val"), "splits": ["val"]},
        {"card": "visdrone", "name": "present", "root": str(sample / "visdrone/train"), "splits": ["train"]}],
        "outputs": {"train": {"include": ["hit_uav:train", "present:train"]}, "test": {"include": ["visdrone:val"]}}}))
    res = CliRunner().invoke(main, ["build", str(recipe), "-o", str(tmp_path / "b"), "--quiet"])
    assert res.exit_code == 0, res.output
    lines = res.stderr.splitlines()
    assert [ln.split(":")[1].strip() for ln in lines] == ["hit_uav", "visdrone"], lines  # one per source, not 'present'
    assert lines[0].startswith(f"warning: hit_uav:train: {n_hit} image(s) not found under ")
    assert f"{n_vis} dropped with their objects" in lines[1]


def test_a_card_names_no_default_split(tmp_path):
    """Issue 36: `default_split` was in every card and meant nothing to convert. It is gone: a card
    that still says it is refused naming the key, and a SOURCE whose name names no split asks."""
    from flypose_data.sources.cards import card_names
    from flypose_data.utils.errors import FlyposeError

    assert all("default_split" not in load_card(name).data for name in card_names())
    card = tmp_path / "card.yaml"
    card.write_text((Path(load_card("manipal_uav").path)).read_text() + "default_split: test\n")
    with pytest.raises(FlyposeError, match="'default_split' was unexpected"):
        load_card(card)
    (tmp_path / "src/labels").mkdir(parents=True)
    (tmp_path / "src/labels/a.txt").write_text("0 0.5 0.5 0.1 0.1\n")
    with pytest.raises(FlyposeError, match="which split of manipal_uav is this.*pass --split"):
        convert(load_card("manipal_uav"), tmp_path / "src")
