"""Build: the bundled sample end to end, caching, filters, merge checks, bad recipes."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner
from pycocotools.coco import COCO

from flypose_data.build.merge import apply_filters, build, resolve_image
from flypose_data.cli import main
from flypose_data.utils.errors import FlyposeError
from flypose_data.build.recipe import load_recipe
from flypose_data.utils.resources import sample_dir

REPO = Path(__file__).resolve().parents[1]
SAMPLE_RECIPE = REPO / "recipes" / "sample.yaml"


@pytest.fixture(scope="module")
def sample_build(tmp_path_factory):
    out = tmp_path_factory.mktemp("sample_build")
    return build(SAMPLE_RECIPE, out)


def test_sample_build_outputs(sample_build):
    res = sample_build
    assert set(res.set_files) == {"train", "test-visdrone", "test-aerial", "test-pose"}
    for name, path in res.set_files.items():
        gt = COCO(str(path))
        coco = json.loads(path.read_text())
        assert coco == res.load_set(name)
        assert res.counts[name] == {"images": len(coco["images"]), "annotations": len(coco["annotations"])}
        assert len(gt.getImgIds()) == len(coco["images"]) > 0
        assert [im["id"] for im in coco["images"]] == list(range(1, len(coco["images"]) + 1))
        assert [a["id"] for a in coco["annotations"]] == list(range(1, len(coco["annotations"]) + 1))
        assert all(im["file_name"].split("/")[0] == im["attributes"]["source"] for im in coco["images"])
    manifest = json.loads(res.manifest_path.read_text())
    assert set(manifest["outputs"]) == set(res.set_files)
    assert manifest["sources"]["visdrone"]["card_sha256"]


def test_sample_build_counts_follow_the_reports(sample_build):
    res = sample_build
    train = res.load_set("train")
    per_source = {}
    for im in train["images"]:
        per_source.setdefault(im["attributes"]["source"], set()).add(im["id"])
    # visdrone: repeat 2, min_box_side 4 turns small persons into don't-care regions
    vd_report = res.summaries["visdrone:train"]
    vd_anns = [a for a in train["annotations"] if a["image_id"] in per_source["visdrone"]]
    assert len(vd_anns) == 2 * (vd_report["kept"] + vd_report["ignored"])
    made = [a for a in vd_anns if a["attributes"].get("ignore_reason", "").startswith("min_box_side")]
    assert made and all(min(a["bbox"][2:]) < 4 for a in made)
    assert {im["attributes"].get("repeat_index") for im in train["images"]
            if im["attributes"]["source"] == "visdrone"} == {0, 1}
    # manipal: background images dropped; every kept image has a person
    manipal_ids = per_source["manipal_uav"]
    with_person = {a["image_id"] for a in train["annotations"] if a["iscrowd"] == 0}
    assert manipal_ids <= with_person
    # planted defects are in the reports, with file and line
    drops = res.report("visdrone:train")["drops"]
    lines = (sample_dir() / "visdrone/train/annotations/s0001.txt").read_text().splitlines()
    zero_h = lines.index("200,100,5,0,1,1,0,0") + 1
    assert {"file": "s0001.txt", "line": zero_h, "reason": "degenerate_box"}.items() <= next(
        d for d in drops if d["reason"] == "degenerate_box").items()
    assert any(d["reason"] == "malformed_line" and d["file"] == "s0002.txt" for d in drops)
    sds = res.summaries["seadronessee:train"]["dropped_by_reason"]
    assert sds["annotation_without_image"] == 1 and sds["negative_size"] == 1


def test_id_map_points_back_to_source_ids(sample_build):
    res = sample_build
    manifest = json.loads(res.manifest_path.read_text())
    rows = manifest["outputs"]["test-aerial"]["id_map"]["rows"]
    sds = json.loads((sample_dir() / "seadronessee/annotations/instances_val.json").read_text())
    by_new = {r[0]: r for r in rows}
    for im in res.load_set("test-aerial")["images"]:
        new_id, ref, conv_id, orig = by_new[im["id"]]
        assert ref == f"{im['attributes']['source']}:{im['attributes']['split']}"
        if ref == "seadronessee:val":
            src = next(s for s in sds["images"] if s["id"] == orig)
            assert im["file_name"].endswith("/" + src["file_name"])
        assert resolve_image(manifest, "test-aerial", im["file_name"]).is_file()


def test_rebuild_reuses_and_is_byte_identical(tmp_path):
    a = build(SAMPLE_RECIPE, tmp_path / "a")
    b = build(SAMPLE_RECIPE, tmp_path / "a")
    assert not b.converted and len(b.reused) == len(a.converted)
    c = build(SAMPLE_RECIPE, tmp_path / "c")
    for name in a.set_files:
        assert a.set_files[name].read_bytes() == c.set_files[name].read_bytes()


def copy_sample(tmp_path: Path) -> Path:
    """A copy of the sample and of sample.yaml pointing at it, for tests that change files."""
    data = tmp_path / "sample"
    shutil.copytree(sample_dir(), data)
    text = SAMPLE_RECIPE.read_text().replace("@sample/", "sample/")
    recipe = tmp_path / "recipe.yaml"
    recipe.write_text(text)
    return recipe


def test_changed_input_reconverts_only_that_split(tmp_path):
    recipe = copy_sample(tmp_path)
    build(recipe, tmp_path / "out")
    label = tmp_path / "sample/visdrone/val/annotations/s0102.txt"
    label.write_text(label.read_text() + "1,1,10,20,1,1,0,0\n")
    res = build(recipe, tmp_path / "out")
    assert res.converted == ["visdrone:val"]


def test_hand_edited_converted_file_is_an_error(tmp_path):
    recipe = copy_sample(tmp_path)
    out = tmp_path / "out"
    build(recipe, out)
    before = (out / "train.json").read_bytes()
    conv = out / "converted/heridal/train.json"
    conv.write_bytes(conv.read_bytes().replace(b'"iscrowd":0', b'"iscrowd":1', 1))
    res = CliRunner().invoke(main, ["build", str(recipe), "-o", str(out)])
    assert res.exit_code == 2
    assert "converted/heridal/train.json was changed since the last build" in res.output
    assert (out / "train.json").read_bytes() == before


def write_recipe(tmp_path: Path, data: dict) -> Path:
    p = tmp_path / "r.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def base_recipe(tmp_path: Path) -> dict:
    shutil.copytree(sample_dir() / "visdrone", tmp_path / "vd")
    return {"name": "t", "sources": [{"card": "visdrone", "splits": {
        "train": {"root": "vd/train"}, "val": {"root": "vd/val"}}}],
        "outputs": {"train": {"include": ["visdrone:train"]}, "test": {"include": ["visdrone:val"]}}}


@pytest.mark.parametrize("mutate,message", [
    (lambda r: r["sources"][0].update(card="nosuch"), "r.yaml line 3: no dataset card named 'nosuch'"),
    (lambda r: r["sources"][0]["splits"]["train"].update(root="missing"), "source root 'missing' of visdrone:train not found"),
    (lambda r: r["sources"][0]["splits"].update(bogus={"root": "vd/val"}), "card 'visdrone' has no split 'bogus'"),
    (lambda r: r["outputs"]["test"].update(include=["visdrone:nope"]), "lists no split 'nope'"),
    (lambda r: r["outputs"]["test"].update(include=["other:val"]), "unknown source 'other'"),
    (lambda r: r["sources"][0].update(repeat=0), "repeat: 0 is less than the minimum of 1"),
])
def test_bad_recipes(tmp_path, mutate, message):
    r = base_recipe(tmp_path)
    mutate(r)
    res = CliRunner().invoke(main, ["build", str(write_recipe(tmp_path, r)), "-o", str(tmp_path / "out")])
    assert res.exit_code == 2, res.output
    assert message in res.output and "Traceback" not in res.output
    assert not (tmp_path / "out" / "train.json").exists()


def test_train_test_leakage_is_an_error(tmp_path):
    r = base_recipe(tmp_path)
    r["outputs"]["test"]["include"] = ["visdrone:train"]
    with pytest.raises(FlyposeError, match="train/test leakage"):
        build(write_recipe(tmp_path, r), tmp_path / "out")
    assert not (tmp_path / "out" / "train.json").exists()


def test_two_sources_same_image_in_one_set(tmp_path):
    r = base_recipe(tmp_path)
    r["sources"].append({"name": "again", "card": "visdrone", "splits": {"train": {"root": "vd/train"}}})
    r["outputs"]["train"]["include"].append("again:train")
    with pytest.raises(FlyposeError, match="comes from both visdrone:train and again:train"):
        build(write_recipe(tmp_path, r), tmp_path / "out")


def test_hash_images_finds_duplicates_and_leaks_by_content(tmp_path):
    r = base_recipe(tmp_path)
    vd = tmp_path / "vd"
    shutil.copy(vd / "train/images/s0003.jpg", vd / "train/images/s0003copy.jpg")
    # with its labels: a VisDrone image without an annotation file is not part of the split
    shutil.copy(vd / "train/annotations/s0003.txt", vd / "train/annotations/s0003copy.txt")
    out = build(write_recipe(tmp_path, r), tmp_path / "out", hash_images=True)
    manifest = json.loads(out.manifest_path.read_text())
    assert manifest["outputs"]["train"]["duplicates"] == [["visdrone/train/s0003.jpg", "visdrone/train/s0003copy.jpg"]]
    shutil.copy(vd / "train/images/s0004.jpg", vd / "val/images/s0199.jpg")
    shutil.copy(vd / "train/annotations/s0004.txt", vd / "val/annotations/s0199.txt")
    build(write_recipe(tmp_path, r), tmp_path / "out2")  # different files: fine without hashing
    with pytest.raises(FlyposeError, match="the same bytes as 'visdrone/train/s0004.jpg'"):
        build(write_recipe(tmp_path, r), tmp_path / "out3", hash_images=True)


@pytest.mark.parametrize("flag", ["--link", "--copy"])
def test_link_and_copy_trees(tmp_path, flag):
    r = base_recipe(tmp_path)
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["build", str(write_recipe(tmp_path, r)), "-o", str(out), flag])
    assert res.exit_code == 0, res.output
    coco = json.loads((out / "train.json").read_text())
    for im in coco["images"]:
        p = out / "images" / im["file_name"]
        assert p.is_file() and p.is_symlink() == (flag == "--link")
        assert p.read_bytes() == (tmp_path / "vd/train/images" / Path(im["file_name"]).name).read_bytes()


def test_filters_unit():
    coco = {"images": [{"id": 1, "file_name": "a.jpg", "attributes": {"modality": "rgb"}},
                       {"id": 2, "file_name": "b.jpg", "attributes": {"modality": "thermal"}},
                       {"id": 3, "file_name": "c.jpg", "attributes": {"modality": "rgb"}}],
            "annotations": [{"id": 1, "image_id": 1, "bbox": [0, 0, 3, 10], "iscrowd": 0, "attributes": {}},
                            {"id": 2, "image_id": 1, "bbox": [0, 0, 30, 10], "iscrowd": 0, "attributes": {}},
                            {"id": 3, "image_id": 2, "bbox": [0, 0, 30, 10], "iscrowd": 0, "attributes": {}}]}
    out, counts = apply_filters(coco, {"modality": ["rgb"], "min_box_side": 5, "background": "drop"})
    assert [im["id"] for im in out["images"]] == [1]
    assert [a["iscrowd"] for a in out["annotations"]] == [1, 0]
    assert counts == {"images_removed_modality": 1, "persons_made_dont_care": 1, "background_images_removed": 1}
    assert coco["annotations"][0]["iscrowd"] == 0  # input untouched
    out, counts = apply_filters(coco, {"background": 0.0})
    assert counts["background_images_removed"] == 1


def test_paper_recipes_validate():
    for name in ("flypose-det", "flypose-det-visdrone", "flypose-pose"):
        recipe = load_recipe(REPO / "recipes" / f"{name}.yaml", check_roots=False)
        assert "train" in recipe.outputs
    det = load_recipe(REPO / "recipes/flypose-det.yaml", check_roots=False)
    assert len(det.outputs["train"].include) == 10  # nine aerial sources + COCO-Person


def test_stats_cli(sample_build, tmp_path):
    runner = CliRunner()
    f = sample_build.set_files["train"]
    res = runner.invoke(main, ["stats", str(f), "--by", "source", "--csv", str(tmp_path / "s.csv"),
                               "--json", str(tmp_path / "s.json"), "--plot", str(tmp_path / "p.png")])
    assert res.exit_code == 0, res.output
    assert "visdrone" in res.output and "2-8px" in res.output
    rows = json.loads((tmp_path / "s.json").read_text())
    coco = json.loads(f.read_text())
    assert sum(r["images"] for r in rows) == len(coco["images"])
    assert sum(r["persons"] + r["dont_care"] for r in rows) == len(coco["annotations"])
    for r in rows:
        assert sum(r[k] for k in r if k.startswith("coco_")) == r["persons"]
        assert sum(r[k] for k in r if k.startswith("size_")) == r["persons"]
    assert (tmp_path / "s.csv").read_text().splitlines()[0].startswith("source,images,persons")
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("index", [{"visdrone:train": 7}, [], "x"])
def test_a_damaged_cache_index_is_rebuilt_and_said(tmp_path, index):
    out = tmp_path / "b"
    build(REPO / "recipes/sample.yaml", out)
    first = (out / "train.json").read_bytes()
    (out / "converted/index.json").write_text(json.dumps(index))
    res = CliRunner().invoke(main, ["build", str(REPO / "recipes/sample.yaml"), "-o", str(out), "--quiet"])
    assert res.exit_code == 0 and res.exception is None, res.output
    assert "warning:" in res.output and "converts again" in res.output
    assert (out / "train.json").read_bytes() == first


def _split_recipe(tmp_path: Path, train_glob: str, test_glob: str, train_root: str | None = None,
                  train_split: str = "test") -> Path:
    manipal = str(sample_dir() / "manipal_uav/test")
    recipe = tmp_path / "split.yaml"
    recipe.write_text(yaml.safe_dump({"name": "split", "sources": [
        {"card": "manipal_uav", "name": "manipal_fit",
         "splits": {train_split: {"root": train_root or manipal, "annotations": train_glob}}},
        {"card": "manipal_uav", "splits": {"test": {"root": manipal, "annotations": test_glob}}}],
        "outputs": {"train": {"include": [f"manipal_fit:{train_split}"]}, "test": {"include": ["manipal_uav:test"]}}}))
    return recipe


def test_one_source_split_between_train_and_test_by_its_files(tmp_path):
    """Issue 36: Manipal-UAV ships one split (test); part of it trains and the rest tests, chosen
    by annotation globs under two source names. The images keep their own split label; a file
    both globs take is leakage, found by the files used (a link named otherwise included)."""
    res = build(_split_recipe(tmp_path, "labels/[0-9]*.txt", "labels/lowlight_*.txt"), tmp_path / "b")
    train, test = res.load_set("train"), res.load_set("test")
    assert sorted(im["attributes"]["original_file"] for im in train["images"]) == [
        "10_IC_P1_frame_000000.png", "30_IC_P1_frame_000002.png"]
    assert [im["attributes"]["original_file"] for im in test["images"]] == ["lowlight_20_P2_frame_000001.png"]
    assert {im["attributes"]["split"] for im in train["images"] + test["images"]} == {"test"}
    assert len(train["annotations"]) > 0 and len(test["annotations"]) > 0

    with pytest.raises(FlyposeError, match=r"held-out set 'test' is the same file as .* \(train/test leakage\)"):
        build(_split_recipe(tmp_path, "labels/*.txt", "labels/lowlight_*.txt"), tmp_path / "b2")
    link = tmp_path / "manipal-part"
    link.symlink_to(sample_dir() / "manipal_uav/test")
    with pytest.raises(FlyposeError, match=r"the same file as .* \(train/test leakage\)"):
        build(_split_recipe(tmp_path, "labels/*.txt", "labels/lowlight_*.txt", train_root=str(link)), tmp_path / "b3")
    # listed under a split it is not, by its name or through a link: refused, saying how to split
    for root in (None, str(link)):
        with pytest.raises(FlyposeError, match=r"whose name says split 'test'; list it as 'test'.*two source names"):
            load_recipe(_split_recipe(tmp_path, "labels/[0-9]*.txt", "labels/lowlight_*.txt", train_root=root,
                                      train_split="train"))
