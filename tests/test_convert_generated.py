"""Converters on generated fixtures, for the sources with no public excerpt."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from flypose_data.sources.cards import load_card
from flypose_data.convert.split import convert
from flypose_data.utils.errors import FlyposeError
from flypose_data.sources.generic import generic_card

from .conftest import A_SPLIT, write_image
from .test_convert_real import load_in_pycocotools


def coco_file(path: Path, images, annotations, categories, key="annotations", name_key="file_name"):
    data = {"images": [{"id": i, name_key: f, "width": w, "height": h} for i, f, w, h in images],
            key: annotations, "categories": [{"id": c, "name": n} for c, n in categories]}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))
    return path


def test_tinyperson_flags_become_crowd(tmp_path):
    root = tmp_path / "tiny_set"
    anns = [
        {"id": 1, "image_id": 1, "category_id": 1, "bbox": [10.25, 20.5, 3.75, 6.5], "iscrowd": 0,
         "ignore": False, "uncertain": False, "logo": False, "in_dense_image": False},
        {"id": 2, "image_id": 1, "category_id": 2, "bbox": [40, 40, 10, 10], "iscrowd": 0, "ignore": True},
        {"id": 3, "image_id": 1, "category_id": 2, "bbox": [60, 60, 4, 9], "iscrowd": 0, "uncertain": True},
        {"id": 4, "image_id": 1, "category_id": 1, "bbox": [70, 5, 4, 9], "iscrowd": 0, "logo": True},
        {"id": 5, "image_id": 2, "category_id": 1, "bbox": [1, 1, 5, 5], "iscrowd": 0, "in_dense_image": True},
    ]
    coco_file(root / "annotations/tiny_set_test.json",
              [(1, "labeled_images/a.jpg", 1280, 720), (2, "labeled_images/b.jpg", 1280, 720)],
              anns, [(1, "sea_person"), (2, "earth_person")])
    result = convert(load_card("tinyperson"), root, split="test")
    out = {a["attributes"]["source_id"]: a for a in result.coco["annotations"]}
    assert out[1]["iscrowd"] == 0 and out[1]["bbox"] == [10.25, 20.5, 3.75, 6.5]
    assert [out[i]["iscrowd"] for i in (2, 3, 4, 5)] == [1, 1, 1, 1]
    assert out[3]["attributes"]["ignore_reason"] == "uncertain=True"
    assert (result.ledger.kept, result.ledger.ignored) == (1, 4)
    assert {im["file_name"] for im in result.coco["images"]} == {"labeled_images/a.jpg", "labeled_images/b.jpg"}
    assert len(load_in_pycocotools(result.coco, tmp_path).getAnnIds(iscrowd=False)) == 1


def voc_xml(objects, size=(4000, 3000), filename="x.JPG"):
    objs = "".join(
        f"<object><name>{n}</name><pose>Unspecified</pose><truncated>0</truncated><difficult>0</difficult>"
        f"<bndbox><xmin>{a}</xmin><ymin>{b}</ymin><xmax>{c}</xmax><ymax>{d}</ymax></bndbox></object>"
        for n, (a, b, c, d) in objects)
    return (f"<annotation><filename>{filename}</filename><size><width>{size[0]}</width>"
            f"<height>{size[1]}</height><depth>3</depth></size>{objs}</annotation>")


def test_heridal_voc_with_upper_case_jpg(tmp_path):
    split = tmp_path / "testImages"
    (split / "labels").mkdir(parents=True)
    (split / "labels/test_MED_0004.xml").write_text(
        voc_xml([("human", (100, 200, 130, 260)), ("person", (3990, 10, 4010, 40))]))
    (split / "labels/test_KRS_0005.xml").write_text(voc_xml([("tree", (1, 1, 5, 5))]))
    write_image(split / "test_MED_0004.JPG", 64, 48)  # header size differs: the xml size is used
    write_image(split / "test_KRS_0005.JPG", 64, 48)
    result = convert(load_card("heridal"), split, split="test")
    imgs = {im["file_name"]: im for im in result.coco["images"]}
    assert set(imgs) == {"test_MED_0004.JPG", "test_KRS_0005.JPG"}
    assert imgs["test_MED_0004.JPG"]["attributes"]["region"] == "MED"
    boxes = sorted(a["bbox"] for a in result.coco["annotations"])
    assert boxes == [[100.0, 200.0, 30.0, 60.0], [3990.0, 10.0, 10.0, 30.0]]  # second one clipped
    clipped = [a for a in result.coco["annotations"] if a["attributes"].get("clipped")]
    assert len(clipped) == 1
    assert result.ledger.dropped_by_reason == {"non_person_class": 1}
    load_in_pycocotools(result.coco, tmp_path)


def test_okutama_scales_groups_and_drops_lost(tmp_path):
    root = tmp_path / "TrainSetFrames"
    labels = root / "Labels/MultiActionLabels/3840x2160"
    labels.mkdir(parents=True)
    (labels / "1.1.1.txt").write_text(
        '0 300 600 450 900 0 0 0 0 "Person" "Walking"\n'
        '1 30 60 60 120 0 0 1 1 "Person" "Hand Shaking" "Standing"\n'
        '0 303 603 453 903 1 1 0 0 "Person" "Walking"\n'
        '2 10 10 20 20 1 0 0 0 "Person"\n'
        'garbage line\n')
    write_image(root / "frames/1.1.1/0.jpg", 1280, 720)
    write_image(root / "frames/1.1.1/1.jpg", 1280, 720)
    result = convert(load_card("okutama_action"), root, split="train")
    led = result.ledger
    assert (led.read, led.kept, led.dropped) == (5, 3, 2)
    assert led.dropped_by_reason == {"lost_track": 1, "malformed_line": 1}
    imgs = {im["file_name"]: im["id"] for im in result.coco["images"]}
    assert set(imgs) == {"1.1.1/0.jpg", "1.1.1/1.jpg"}
    first = [a for a in result.coco["annotations"] if a["image_id"] == imgs["1.1.1/0.jpg"]]
    assert first[0]["bbox"] == pytest.approx([100, 200, 50, 100])
    assert first[1]["attributes"]["occlusion"] == 1
    load_in_pycocotools(result.coco, tmp_path)


def test_dronergbt_refuses_without_box_size(tmp_path):
    split = tmp_path / "Test"
    (split / "GT_").mkdir(parents=True)
    (split / "GT_/1R.xml").write_text(
        "<annotation><size><width>640</width><height>512</height></size>"
        "<object><name>person</name><point><x>100</x><y>50</y></point></object>"
        "<object><point><x>2</x><y>3</y></point></object></annotation>")
    write_image(split / "RGB/1.jpg", 640, 512)
    with pytest.raises(FlyposeError, match="--point-box-size"):
        convert(load_card("dronergbt"), split)
    result = convert(load_card("dronergbt"), split, point_box_size=10)
    anns = result.coco["annotations"]
    assert result.coco["images"][0]["file_name"] == "1.jpg"
    assert anns[0]["bbox"] == [95.0, 45.0, 10.0, 10.0] and anns[0]["attributes"]["pseudo_box"]
    assert anns[1]["bbox"] == [0.0, 0.0, 7.0, 8.0]  # clipped at the border
    load_in_pycocotools(result.coco, tmp_path)


@pytest.mark.parametrize("card_name,ann_rel,img_dir", [
    ("vtuav_det", "val_ir.json", "test/thermal"),
    ("vtsar", "annotations/test.json", "test/visible"),
    ("uav_human", "annotations/person_keypoints_test.json", "test"),
    ("coco_person", "annotations/instances_val2017.json", "val2017"),
])
def test_coco_family_cards(tmp_path, card_name, ann_rel, img_dir):
    root = tmp_path / card_name
    kpts = [float(v) for v in [10, 10, 2] * 17]
    anns = [{"id": 7, "image_id": 3, "category_id": 1, "bbox": [5, 5, 20, 40], "area": 800, "iscrowd": 0},
            {"id": 8, "image_id": 3, "category_id": 1, "bbox": [50, 5, 20, 40], "iscrowd": 1},
            {"id": 9, "image_id": 3, "category_id": 2, "bbox": [5, 50, 20, 20]}]
    if load_card(card_name).data.get("pose"):
        for a in anns:
            a["keypoints"] = kpts
    coco_file(root / ann_rel, [(3, "f.jpg", 100, 100)], anns, [(1, "person"), (2, "car")])
    write_image(root / img_dir / "f.jpg", 100, 100)
    result = convert(load_card(card_name), root, split=A_SPLIT[card_name])
    assert [a["iscrowd"] for a in result.coco["annotations"]] == [0, 1]
    assert result.ledger.dropped_by_reason == {"non_person_class": 1}
    assert result.layout.images_root == root / img_dir
    if load_card(card_name).data.get("pose"):
        assert result.coco["annotations"][0]["num_keypoints"] == 17
    load_in_pycocotools(result.coco, tmp_path)


def test_generic_coco_voc_yolo(tmp_path):
    coco = coco_file(tmp_path / "c/ann.json", [(1, "a.jpg", 50, 50)],
                     [{"id": 1, "image_id": 1, "category_id": 5, "bbox": [1, 1, 10, 10]},
                      {"id": 2, "image_id": 1, "category_id": 6, "bbox": [1, 1, 10, 10]}],
                     [(5, "pedestrian"), (6, "crowd")])
    r = convert(generic_card("coco", ["pedestrian"], ["crowd"]), coco, split="all")
    assert [a["iscrowd"] for a in r.coco["annotations"]] == [0, 1]

    (tmp_path / "v/Annotations").mkdir(parents=True)
    (tmp_path / "v/Annotations/a.xml").write_text(voc_xml([("walker", (0, 0, 10, 20))], size=(50, 50)))
    r = convert(generic_card("voc", ["walker"]), tmp_path / "v", split="all")
    assert r.coco["annotations"][0]["bbox"] == [0.0, 0.0, 10.0, 20.0]

    (tmp_path / "y/labels").mkdir(parents=True)
    (tmp_path / "y/labels/a.txt").write_text("3 0.5 0.5 0.2 0.4\n1 0.5 0.5 0.1 0.1\n")
    write_image(tmp_path / "y/images/a.jpg", 200, 100)
    r = convert(generic_card("yolo", ["3"]), tmp_path / "y", split="all")
    assert [a["bbox"] for a in r.coco["annotations"]] == [pytest.approx([80, 30, 40, 40])]
    assert r.ledger.dropped_by_reason == {"non_person_class": 1}


@pytest.mark.parametrize("pattern", ["labels/*.txt", "labels/.*", "labels/[ab]*.txt", "labels/*", "*.txt",
                                     "labels/**", "missing/*.txt", "file.txt/*.txt"])
def test_annotation_files_found_as_glob_finds_them(tmp_path, pattern):
    """The one-folder scan that replaces glob (and a stat per file) finds what glob and isfile do,
    in the same order: hidden names only for a dotted pattern, folders and broken links left out,
    links to files kept."""
    import glob
    import os

    from flypose_data.sources.layout import _first_existing

    labels = tmp_path / "labels"
    labels.mkdir()
    for name in ["b.txt", "a.txt", ".hidden.txt", "c.TXT", "10.txt", "2.txt", "x.json"]:
        (labels / name).write_text("1")
    (labels / "dir.txt").mkdir()
    (labels / "link.txt").symlink_to(labels / "a.txt")
    (labels / "broken.txt").symlink_to(labels / "nowhere.txt")
    (tmp_path / "file.txt").write_text("1")
    (tmp_path / "top.txt").write_text("1")
    expected = sorted((p for p in glob.glob(os.path.join(str(tmp_path), pattern)) if os.path.isfile(p)),
                      key=lambda p: p.split(os.sep))
    _, found = _first_existing([pattern], tmp_path, "train", want_files=True)
    assert [str(p) for p in found] == expected
    assert expected or pattern in ("missing/*.txt", "file.txt/*.txt")
