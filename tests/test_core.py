"""The core model: geometry (exact clipping, IoU against pycocotools), PersonSet and BuiltSet."""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path

import numpy as np
import orjson
import pytest
import yaml
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from pycocotools import mask as mask_utils

from flypose_data.build.merge import build
from flypose_data.sources.cards import load_card
from flypose_data.cli import main
from flypose_data.convert.split import convert
from flypose_data.core import BuiltSet, ImageFolder, PersonSet, locate_images
from flypose_data.core import geometry as g
from flypose_data.utils.errors import FlyposeError
from flypose_data.utils.io import dumps_json
from flypose_data.release.build import build_release
from flypose_data.sources.synthetic import person_set
from flypose_data.quality.validate import Report, validate, validate_file

from .conftest import A_SPLIT, DATA

REPO = Path(__file__).resolve().parents[1]
SAMPLE_RECIPE = REPO / "recipes" / "sample.yaml"


@pytest.fixture(scope="module")
def sample_link_build(tmp_path_factory):
    out = tmp_path_factory.mktemp("core_build") / "sample"
    build(SAMPLE_RECIPE, out, link=True)
    return out


# ---------------------------------------------------------------- geometry

finite = st.floats(min_value=-500, max_value=2500, allow_nan=False, allow_infinity=False, width=64)
side = st.floats(min_value=0.0, max_value=2000, allow_nan=False, allow_infinity=False, width=64)
image_side = st.integers(min_value=1, max_value=2000)


@settings(max_examples=400, deadline=None)
@given(x=finite, y=finite, w=side, h=side, iw=image_side, ih=image_side)
def test_clip_property(x, y, w, h, iw, ih):
    out, changed = g.clip_xywh([x, y, w, h], iw, ih)
    e = g.EDGE_ROUNDING  # an edge within float rounding of the border is on it (kept, not marked)
    inside = x >= -e and y >= -e and x + w <= iw + e and y + h <= ih + e
    if inside:
        # bit-identical, never marked
        assert out[0].tolist() == [x, y, w, h] and not changed[0]
    else:
        cx, cy, cw, ch = out[0].tolist()
        assert changed[0]
        assert cx >= -e and cy >= -e  # a side on the border within rounding is kept as it is
        if cw > 0 and ch > 0:
            assert cx + cw <= iw * (1 + 1e-12) + e and cy + ch <= ih * (1 + 1e-12) + e


def _clip_every_box(boxes, width, height):
    """clip_xywh as it was, every box recomputed and selected with np.where: the reference for the
    version that recomputes only the boxes that cross an edge."""
    b = np.asarray(boxes, np.float64).reshape(-1, 4)
    x, y, w, h = b.T
    iw = np.broadcast_to(np.asarray(width, np.float64), x.shape)
    ih = np.broadcast_to(np.asarray(height, np.float64), x.shape)
    x1, y1 = x + w, y + h
    cross_x = (x < -g.EDGE_ROUNDING) | (x1 > iw + g.EDGE_ROUNDING)
    cross_y = (y < -g.EDGE_ROUNDING) | (y1 > ih + g.EDGE_ROUNDING)
    x0c, y0c = np.clip(x, 0.0, iw), np.clip(y, 0.0, ih)
    nx, ny = np.where(cross_x, x0c, x), np.where(cross_y, y0c, y)
    nw = np.where(cross_x, np.clip(x1, 0.0, iw) - x0c, w)
    nh = np.where(cross_y, np.clip(y1, 0.0, ih) - y0c, h)
    return np.stack([nx, ny, nw, nh], axis=1), (nx != x) | (ny != y) | (nw != w) | (nh != h)


@settings(max_examples=200, deadline=None)
@given(boxes=st.lists(st.tuples(finite | st.just(float("nan")), finite, side, side), min_size=0, max_size=30),
       sizes=st.lists(st.tuples(image_side, image_side), min_size=1, max_size=30), per_box=st.booleans())
def test_clip_equals_clipping_every_box(boxes, sizes, per_box):
    if per_box:
        iw = np.array([sizes[i % len(sizes)][0] for i in range(len(boxes))], np.float64)
        ih = np.array([sizes[i % len(sizes)][1] for i in range(len(boxes))], np.float64)
    else:
        iw, ih = sizes[0]
    out, changed = g.clip_xywh(np.asarray(boxes, np.float64).reshape(-1, 4), iw, ih)
    want_out, want_changed = _clip_every_box(boxes, iw, ih)
    assert np.array_equal(out, want_out, equal_nan=True) and np.array_equal(changed, want_changed)


def test_clip_table():
    # box, image, expected box, marked
    table = [
        ([38.08, 110.95, 174.71, 174.71], (640, 425), [38.08, 110.95, 174.71, 174.71], False),  # real COCO box
        ([-5, 10, 20, 30], (100, 100), [0, 10, 15, 30], True),
        ([90, 10, 20, 30], (100, 100), [90, 10, 10, 30], True),
        ([-5, -5, 200, 200], (100, 100), [0, 0, 100, 100], True),
        ([0, 0, 100, 100], (100, 100), [0, 0, 100, 100], False),  # touching every edge is inside
        ([150, 10, 20, 30], (100, 100), [100, 10, 0, 30], True),  # wholly outside: zero width, caller drops it
    ]
    for box, (iw, ih), want, marked in table:
        out, changed = g.clip_xywh(box, iw, ih)
        assert out[0].tolist() == want and bool(changed[0]) == marked, box


def test_box_conventions_round_trip():
    b = np.array([[1.5, 2.25, 10.0, 20.0], [0, 0, 3, 4]])
    assert np.array_equal(g.xyxy_to_xywh(g.xywh_to_xyxy(b)), b)
    assert np.allclose(g.cxcywh_to_xywh(g.xywh_to_cxcywh(b)), b)
    assert g.xywh_to_xyxy([1, 2, 3, 4]).tolist() == [[1, 2, 4, 6]]
    assert g.xywh_to_cxcywh([0, 0, 4, 2]).tolist() == [[2, 1, 4, 2]]
    assert g.area(b).tolist() == [200.0, 12.0]


def test_iou_equals_pycocotools():
    rng = np.random.default_rng(3)
    a = np.c_[rng.uniform(0, 100, (40, 2)), rng.uniform(0, 50, (40, 2))]
    b = np.c_[rng.uniform(0, 100, (30, 2)), rng.uniform(0, 50, (30, 2))]
    b[0] = a[0]
    ref = mask_utils.iou(a.tolist(), b.tolist(), [0] * len(b))
    ours = g.iou_matrix(a, b)
    assert np.allclose(ours, ref, rtol=0, atol=1e-12)
    assert ours[0, 0] == pytest.approx(1.0, abs=1e-12)
    assert np.allclose(g.iou_pairs(a[:30], b), np.diag(ref[:30]), atol=1e-12)
    assert g.iou_matrix([[0, 0, 0, 0]], [[0, 0, 0, 0]]).tolist() == [[0.0]]  # no area: IoU 0, not NaN


def test_keypoint_helpers():
    kp = [0.0] * 51
    kp[0:3] = [10, 20, 2]
    kp[15:18] = [30, 60, 1]
    kp[18:21] = [5, 5, 0]  # v=0: not counted, not in the box
    assert g.num_keypoints(kp) == 2
    assert g.num_keypoints([kp, [0.0] * 51]).tolist() == [2, 0]
    assert g.keypoints_to_box([kp])[0].tolist() == [10, 20, 20, 40]
    assert g.keypoints_to_box([kp], margin=0.5, width=35, height=70)[0].tolist() == [0.0, 0.0, 35.0, 70.0]
    assert np.isnan(g.keypoints_to_box([[0.0] * 51])).all()


def test_size_ranges_are_one_table():
    from flypose_data.quality.evaluate import COCO_AREA_RANGES, TINY_AREA_RANGES
    from flypose_data.quality.stats import SIDE_BUCKETS

    assert COCO_AREA_RANGES["medium"] == (32.0 ** 2, 96.0 ** 2) and COCO_AREA_RANGES["large"][1] == 1e10
    assert TINY_AREA_RANGES["tiny"] == (4.0, 400.0) and TINY_AREA_RANGES["tiny_small"] == (400.0, 1024.0)
    assert [b[0] for b in SIDE_BUCKETS] == ["under2", "tiny1_2-8", "tiny2_8-12", "tiny3_12-20", "small_20-32", "over32"]


# ---------------------------------------------------------------- clipping on real-shaped data


def test_real_boxes_inside_the_image_are_not_clipped(manipal_split, hit_uav_xml):
    """COCO float boxes, YOLO normalised boxes and VOC integers that lie inside their image come out
    unmarked, the COCO ones bit-identical to the file."""
    src = DATA / "coco_keypoints/test_coco.json"
    raw = {a["id"]: a["bbox"] for a in json.loads(src.read_text())["annotations"]}
    coco = convert(load_card("coco_keypoints"), src, split="val2017").coco
    assert coco["annotations"]
    for a in coco["annotations"]:
        assert "clipped" not in a["attributes"]
        assert a["bbox"] == raw[a["attributes"]["source_id"]]
    for card, root in (("manipal_uav", manipal_split), ("hit_uav_xml", hit_uav_xml)):
        res = convert(load_card(card), root, split=A_SPLIT[card]).coco
        sizes = {im["id"]: (im["width"], im["height"]) for im in res["images"]}
        for a in res["annotations"]:
            x, y, w, h = a["bbox"]
            iw, ih = sizes[a["image_id"]]
            assert ("clipped" in a["attributes"]) == (x == 0 or y == 0 or x + w == iw or y + h == ih), (card, a)
        assert sum("clipped" in a["attributes"] for a in res["annotations"]) < len(res["annotations"]) / 4


# ---------------------------------------------------------------- PersonSet


def coco_fixtures(sample_build: Path) -> list[Path]:
    return sorted([DATA / "coco_keypoints/test_coco.json", DATA / "seadronessee/instances_val.json",
                   *sample_build.glob("*.json"), *sample_build.glob("converted/*/*.json")])


def test_round_trip_is_byte_identical(sample_link_build, tmp_path):
    files = [p for p in coco_fixtures(sample_link_build)
             if "images" in orjson.loads(p.read_bytes()) and not p.name.endswith(".report.json")]
    assert len(files) >= 15
    for p in files:
        today = dumps_json(orjson.loads(p.read_bytes()))  # the writer every command uses
        PersonSet.from_coco(p).save(tmp_path / "out.json")
        assert (tmp_path / "out.json").read_bytes() == today, p


def test_columns_and_pandas_counts(sample_link_build):
    for name in ("train", "test-visdrone", "test-aerial", "test-pose"):
        path = sample_link_build / f"{name}.json"
        coco = json.loads(path.read_text())
        ps = PersonSet.from_coco(path)
        anns = ps.to_pandas()
        imgs = ps.to_pandas("images")
        assert len(anns) == len(coco["annotations"]) and len(imgs) == len(coco["images"])
        assert anns["iscrowd"].sum() == sum(a["iscrowd"] for a in coco["annotations"])
        assert imgs["persons"].sum() + imgs["dont_care"].sum() == len(coco["annotations"])
        assert list(anns["x"]) == [a["bbox"][0] for a in coco["annotations"]]
        assert set(anns["source"]) == {im["attributes"]["source"] for im in coco["images"]}
        assert {"source_class", "source_line"} & set(anns.columns)
        if name == "test-pose":
            v = np.array([a["keypoints"][2::3] for a in coco["annotations"]])
            assert anns["num_keypoints"].tolist() == [a["num_keypoints"] for a in coco["annotations"]]
            assert anns["v2"].tolist() == (v == 2).sum(1).tolist()
            assert ps.keypoints.shape == (len(coco["annotations"]), 17, 3)


def test_group_subset_unique_and_category_map(sample_link_build):
    train = PersonSet.from_coco(sample_link_build / "train.json")
    groups = train.group_by("source")
    assert sum(len(gr) for gr in groups.values()) == len(train)
    assert sum(len(gr.annotation_records) for gr in groups.values()) == len(train.annotation_records)
    assert all(set(gr.image_attribute("source")) == {key} for key, gr in groups.items())
    unique = train.unique_images()
    # visdrone is repeated twice in the sample recipe: its copies count once
    vd = groups["visdrone"]
    assert len(unique.group_by("source")["visdrone"]) == len(vd) // 2
    assert len(unique) == len(train) - len(vd) // 2
    alt = train.group_by("altitude_m", bins=[0, 20, 50], unit="m")
    assert set(alt) <= {"0-20 m", "20-50 m", ">= 50 m", "?"} and "?" in alt
    persons_only = train.subset(annotations=train.persons)
    assert (persons_only.iscrowd == 0).all() and len(persons_only) == len(train)
    assert train.category_map() == {1: 0} and train.category_map(zero_based=False) == {1: 1}
    rows = train.by_image()
    assert sum(len(r) for r in rows.values()) == len(train.annotation_records)
    first = train.image_ids[0]
    assert (train.image_ids_of_annotations[rows[int(first)]] == first).all()


def test_with_dont_care_leaves_the_input_alone():
    ps = PersonSet.from_coco(person_set(3, (2, 2), seed=1, crowd_fraction=0.0))
    mask = np.zeros(len(ps.annotation_records), bool)
    mask[0] = True
    out = ps.with_dont_care(mask, "because")
    assert out.iscrowd.tolist() == [1, 0, 0, 0, 0, 0]
    assert out.annotation_records[0]["iscrowd"] == 1
    assert out.annotation_records[0]["attributes"]["ignore_reason"] == "because"
    assert ps.iscrowd[0] == 0 and ps.annotation_records[0]["iscrowd"] == 0
    assert "attributes" not in ps.annotation_records[0]
    assert out.annotation_records[1] is ps.annotation_records[1]  # unchanged records are shared


@pytest.mark.parametrize("mutate, where", [
    (lambda d: d["annotations"][3].__setitem__("bbox", ["1", 2, 3, 4]), "annotations[3]: bbox"),
    (lambda d: d["annotations"][1].__setitem__("image_id", "2"), "annotations[1]: image_id"),
    (lambda d: d["images"][2].__setitem__("id", [1]), "images[2]: id"),
    (lambda d: d["annotations"][0].__setitem__("keypoints", [1.0] * 50), "annotations[0]: keypoints"),
    (lambda d: d["annotations"][2].__setitem__("iscrowd", 2), "annotations[2]: iscrowd"),
    (lambda d: d["annotations"][4].__setitem__("image_id", 999), "annotations[4].image_id 999"),
    (lambda d: d["images"][1].__setitem__("id", d["images"][0]["id"]), "images[1].id"),
])
def test_bad_record_is_named_by_its_json_path(tmp_path, mutate, where):
    data = person_set(4, (2, 3), seed=2, keypoints=True)
    mutate(data)
    path = tmp_path / "bad.json"
    path.write_bytes(orjson.dumps(data))
    with pytest.raises(FlyposeError) as err:
        PersonSet.from_coco(path)
    assert str(path) in str(err.value) and where in str(err.value)


def test_stats_cli_on_person_set_matches_rows(sample_link_build):
    res = CliRunner().invoke(main, ["stats", str(sample_link_build / "train.json"), "--by", "source"])
    assert res.exit_code == 0, res.output
    assert "visdrone" in res.output and "seadronessee" in res.output


# ---------------------------------------------------------------- BuiltSet and the link tree


def test_built_set_paths_agree_with_the_link_tree(sample_link_build):
    for name in ("train", "test-pose"):
        bs = BuiltSet.open(sample_link_build / f"{name}.json")
        assert bs.name == name and bs.images_dir == sample_link_build / "images"
        ps = bs.load()
        for fn, real in zip(ps.file_names, bs.image_paths(ps)):
            link = sample_link_build / "images" / fn
            assert real.is_file() and os.path.realpath(link) == os.path.realpath(real)
            assert bs.allows(real)
    assert BuiltSet.find(sample_link_build / "manifest.json") is None
    with pytest.raises(FlyposeError, match="no output set 'nope'"):
        BuiltSet(sample_link_build, "nope")


def test_validate_finds_a_built_sets_images_without_images_root(sample_link_build, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(sample_link_build, out, symlinks=True)
    report, _ = validate_file(out / "test-pose.json")
    assert not [f for f in report.findings if f.code.startswith("image.") and f.code != "image.no_annotations"]
    # the images really are checked: a record whose size differs from its file is found
    coco = json.loads((out / "test-pose.json").read_text())
    coco["images"][0]["width"] += 1
    (out / "test-pose.json").write_text(json.dumps(coco))
    report, _ = validate_file(out / "test-pose.json")
    assert [f.code for f in report.findings if f.code.startswith("image.")] == ["image.size_mismatch"]


def test_link_tree_passes_path_checks_and_a_planted_link_is_refused(sample_link_build, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(sample_link_build, out, symlinks=True)
    res = CliRunner().invoke(main, ["validate", str(out / "train.json"), "--images-root", str(out / "images")])
    assert "resolves outside" not in res.output and "image.missing" not in res.output, res.output
    assert res.exit_code == 0, res.output
    # a link that leaves every root the manifest names is refused, as before
    outside = tmp_path / "elsewhere.jpg"
    shutil.copy(next((out / "images").rglob("*.jpg")).resolve(), outside)
    coco = json.loads((out / "train.json").read_text())
    victim = out / "images" / coco["images"][0]["file_name"]
    victim.unlink()
    victim.symlink_to(outside)
    report = validate(coco, Report("t"), images=ImageFolder(out / "images"))
    refused = [f for f in report.findings if f.code == "image.unreadable"]
    same_file = [im["id"] for im in coco["images"] if im["file_name"] == coco["images"][0]["file_name"]]
    assert refused and sorted(f.image_id for f in refused) == same_file  # each copy of a repeated image
    assert all("resolves outside" in f.message for f in refused)


def _release_meta(tmp_path: Path, names: list[str]) -> Path:
    data = yaml.safe_load((REPO / "FlyPose-104/release.yaml").read_text())
    data.pop("expected")
    data["images_file"] = "images.csv"
    meta = tmp_path / "meta"
    meta.mkdir()
    (meta / "release.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    shutil.copy(REPO / "FlyPose-104/DATASHEET.template.md", meta / "DATASHEET.template.md")
    rows = "".join(f"{n},flight0,grass,top-down,{10 + i}\n" for i, n in enumerate(names))
    (meta / "images.csv").write_text("file_name,collection,background,viewpoint,altitude_m\n" + rows)
    return meta / "release.yaml"


def test_release_build_accepts_the_link_tree_and_the_manifest(sample_link_build, tmp_path):
    ann = sample_link_build / "test-pose.json"
    names = [im["file_name"] for im in json.loads(ann.read_text())["images"]]
    meta = _release_meta(tmp_path, names)
    via_tree = build_release(meta, ann, sample_link_build / "images", tmp_path / "dist1")
    via_manifest = build_release(meta, ann, None, tmp_path / "dist2")
    assert via_tree.stats["images"] == len(names) == via_manifest.stats["images"]
    assert via_tree.zip_path.read_bytes() == via_manifest.zip_path.read_bytes()
    res = CliRunner().invoke(main, ["release", "build", str(meta), "--annotations", str(ann), "-o", str(tmp_path / "d3")])
    assert res.exit_code == 0, res.output
    # a planted link out of the roots is still refused
    out = tmp_path / "copy"
    shutil.copytree(sample_link_build, out, symlinks=True)
    outside = tmp_path / "elsewhere.jpg"
    victim = out / "images" / names[0]
    shutil.copy(victim.resolve(), outside)
    victim.unlink()
    victim.symlink_to(outside)
    with pytest.raises(FlyposeError, match="symlink that points out of"):
        build_release(meta, out / "test-pose.json", out / "images", tmp_path / "dist4")


def test_augment_preview_reads_a_built_set_without_images_root(sample_link_build, tmp_path):
    res = CliRunner().invoke(main, ["augment-preview", str(sample_link_build / "test-pose.json"), "-n", "2",
                                    "-o", str(tmp_path / "grid.png")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "grid.png").stat().st_size > 0
    assert locate_images(tmp_path / "loose.json", None) is None


def test_build_result_opens_its_sets(tmp_path):
    res = build(SAMPLE_RECIPE, tmp_path / "plain")
    bs = res.open_set("test-aerial")
    assert bs.images_dir is None
    ps = bs.load()
    assert all(p.is_file() for p in bs.image_paths(ps))
    assert math.isclose(ps.areas.sum(), sum(a["area"] for a in res.load_set("test-aerial")["annotations"]))


# ---------------------------------------------------------------- process-wide state


def test_gc_pause_is_scoped_and_restored_on_error():
    import gc

    from flypose_data.utils.io import gc_paused

    assert gc.isenabled()
    with pytest.raises(ValueError):
        with gc_paused():
            assert not gc.isenabled()
            raise ValueError("boom")
    assert gc.isenabled()
    gc.disable()
    try:
        with gc_paused():
            pass
        assert not gc.isenabled()  # it was off before: left off
    finally:
        gc.enable()


def test_gc_pause_leaves_what_it_made_in_the_oldest_generation_and_cycles_collectable():
    import gc
    import weakref

    from flypose_data.utils.io import gc_paused

    class Node:
        pass

    gc.collect()
    with gc_paused():
        made = [{"bbox": [i, i, 1, 1]} for i in range(50_000)]
        cycle = Node()
        cycle.me = cycle
        gone = weakref.ref(cycle)
        del cycle
    assert gc.get_count()[0] < 1000  # nothing young left for the next collection to scan
    oldest = {id(o) for o in gc.get_objects(generation=2)}
    assert id(made) in oldest and id(made[0]) in oldest and id(made[-1]["bbox"]) in oldest
    assert gone() is not None
    gc.collect()  # a full collection still finds the cycle made in the pause
    assert gone() is None


def test_umask_is_never_read_and_outputs_get_its_mode(tmp_path, monkeypatch):
    import importlib

    import flypose_data.utils.io as fio

    def no_umask(*_):
        raise AssertionError("os.umask called")

    monkeypatch.setattr(os, "umask", no_umask)
    importlib.reload(fio)  # importing reads no process-wide state
    monkeypatch.undo()
    old = os.umask(0o027)
    try:
        path = fio.atomic_write_bytes(tmp_path / "x.json", b"{}")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o640
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]  # no temp file left


# ---------------------------------------------------------------- io: reading a file

@pytest.mark.parametrize("size", [0, 1, 65535, 65536, 65537, 200_000, 3 << 20])
def test_read_bytes_reads_every_size_whole(tmp_path, size):
    """One read for a small file; a larger one read again from its start in one read of its
    fstat'd size: every size comes back whole (the sizes straddle the first read's 64 KiB and the
    1 MiB reads after it)."""
    from flypose_data.utils.io import _FIRST_READ, read_bytes

    assert _FIRST_READ == 65536
    data = np.random.default_rng(size).integers(0, 256, size, np.uint8).tobytes()
    (tmp_path / "f").write_bytes(data)
    assert read_bytes(tmp_path / "f") == data


# ---------------------------------------------------------------- io: a large array read in pieces

PIECE_CASES = {
    "plain objects": [{"image_id": i, "score": i / 7, "bbox": [i, 1, 2, 3]} for i in range(300)],
    "strings holding the cut pattern": [{"note": "a},{b} , {c" * (i % 3), "id": i} for i in range(300)],
    "nested objects": [{"id": i, "parts": [{"x": i}, {"y": [{}, {"z": "}, {"}]}]} for i in range(300)],
    "escaped quotes": [{"s": 'say \\"}, {\\" ok' * (i % 2), "id": i} for i in range(300)],
    "numbers and nulls": [{"v": None if i % 5 else 1e300, "k": [1.5, -0.0]} for i in range(300)],
}


@pytest.mark.parametrize("case", sorted(PIECE_CASES))
@pytest.mark.parametrize("indent", [False, True])
def test_large_json_arrays_parse_in_pieces_to_the_same_list(monkeypatch, case, indent):
    """Pieces are cut at '}, {' gaps; a cut in a string or a nested value must fall back to the
    whole parse, so the list is always what orjson gives for the whole text."""
    from flypose_data.utils import io as fio

    monkeypatch.setattr(fio, "ARRAY_PIECE_BYTES", 64)
    raw = (json.dumps(PIECE_CASES[case], indent=1) if indent else json.dumps(PIECE_CASES[case])).encode()
    assert len(raw) > 2 * 64
    assert fio.loads_json(b"  " + raw + b"\n", "x.json") == orjson.loads(raw)
    if case == "plain objects":  # the cuts held: the pieces path gave the list, not the fallback
        assert fio._array_in_pieces(raw) == orjson.loads(raw)


def test_large_json_array_errors_still_name_the_position(monkeypatch):
    from flypose_data.utils import io as fio

    monkeypatch.setattr(fio, "ARRAY_PIECE_BYTES", 64)
    text = json.dumps([{"score": 0.5, "id": i} for i in range(200)], indent=1)
    text = text.replace("0.5", "NaN", 150)
    with pytest.raises(FlyposeError, match=r"r.json line \d+ column \d+: NaN is not a JSON number"):
        fio.loads_json(text.encode(), "r.json")
    with pytest.raises(FlyposeError, match="not valid JSON"):
        fio.loads_json(text.replace("NaN", "0.5").encode()[:-40], "r.json")


def test_an_edge_within_float_rounding_of_the_border_is_not_a_crossing():
    """YOLO's normalised values put a box edge at 720 up to the last bit (2 of 695 real Manipal-UAV
    boxes): that box is on the border, kept bit for bit and not marked clipped."""
    from flypose_data.core.geometry import clip_xywh

    found = 0
    for cy in np.round(np.arange(0.5, 1.0, 0.0001), 4).tolist():  # cy and h as a YOLO file writes them
        h = round((1.0 - cy) * 2, 4)
        y, hh = (cy - h / 2) * 720, h * 720  # the converter's scaling
        if y + hh != 720 and abs(y + hh - 720) < 1e-9:
            out, changed = clip_xywh([[10.0, y, 5.0, hh]], 1280, 720)
            assert not changed[0] and out[0].tolist() == [10.0, y, 5.0, hh]
            found += 1
    assert found > 0  # the rounding case really occurs
    out, changed = clip_xywh([[10.0, 700.0, 5.0, 20.001]], 1280, 720)  # a real crossing still clips
    assert changed[0] and out[0, 3] == pytest.approx(20.0)
