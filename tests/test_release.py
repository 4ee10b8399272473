"""FlyPose-104 releases on a generated fixture with the published counts."""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from flypose_data.cli import main
from flypose_data.utils.errors import FlyposeError
from flypose_data.release.build import build_release
from flypose_data.release.diff import diff_releases
from flypose_data.release.meta import load_release
from flypose_data.release.verify import verify_release

from .release_fixture import REPO, make_fixture


@pytest.fixture
def fixture(tmp_path):
    return make_fixture(tmp_path / "src")


def test_build_verify_and_reproducible_zip(fixture, tmp_path):
    built = build_release(fixture["release"], fixture["annotations"], fixture["images"], tmp_path / "dist")
    folder = built.folder
    assert folder.name == "FlyPose-104-v1.0.0"
    assert {p.name for p in folder.iterdir()} == {"annotations.json", "images", "LICENSE", "DATASHEET.md",
                                                  "croissant.json", "SHA256SUMS", "images.csv", "persons.csv"}
    coco = json.loads((folder / "annotations.json").read_text())
    assert len(coco["images"]) == 104 and len(coco["annotations"]) == 193
    assert [im["id"] for im in coco["images"]] == list(range(1, 105))
    assert all({"collection", "background", "viewpoint", "altitude_m"} <= set(im["attributes"]) for im in coco["images"])
    sheet = (folder / "DATASHEET.md").read_text()
    assert "| images | 104 |" in sheet and "| persons (boxes with keypoints) | 193 |" in sheet
    assert "min 5, median" in sheet and "max 50" in sheet and "| snow |" in sheet and "| left_eye |" in sheet
    assert "$" not in sheet.replace("$name", "")  # every placeholder filled
    v = verify_release(folder)
    assert v.ok, v.problems
    assert verify_release(built.zip_path).ok
    again = build_release(fixture["release"], fixture["annotations"], fixture["images"], tmp_path / "dist2")
    assert again.zip_path.read_bytes() == built.zip_path.read_bytes()
    with zipfile.ZipFile(built.zip_path) as zf:
        assert all(n.startswith("FlyPose-104-v1.0.0/") for n in zf.namelist())


def test_croissant_loads_offline_with_mlcroissant(fixture, tmp_path):
    import mlcroissant as mlc  # a test dependency: a missing one fails, never skips
    built = build_release(fixture["release"], fixture["annotations"], fixture["images"], tmp_path / "dist")
    ds = mlc.Dataset(jsonld=str(built.folder / "croissant.json"))
    images = list(ds.records("images"))
    persons = list(ds.records("persons"))
    assert len(images) == 104 and len(persons) == 193
    alts = sorted(r["images/altitude_m"] for r in images)
    assert alts[0] == 5.0 and alts[-1] == 50.0


def test_tampering_is_caught(fixture, tmp_path):
    built = build_release(fixture["release"], fixture["annotations"], fixture["images"], tmp_path / "dist")
    img = next((built.folder / "images").iterdir())
    img.write_bytes(img.read_bytes() + b"x")
    (built.folder / "extra.txt").write_text("hi")
    v = verify_release(built.folder)
    assert not v.ok
    assert any("checksum differs" in p for p in v.problems) and any("extra.txt: not in SHA256SUMS" in p for p in v.problems)
    res = CliRunner().invoke(main, ["release", "verify", str(built.folder)])
    assert res.exit_code == 1 and "FAILED" in res.output


def test_validation_errors_block_the_release(fixture, tmp_path):
    coco = json.loads(fixture["annotations"].read_text())
    coco["annotations"][0]["num_keypoints"] += 1
    fixture["annotations"].write_text(json.dumps(coco))
    with pytest.raises(FlyposeError, match="validation found 1 error"):
        build_release(fixture["release"], fixture["annotations"], fixture["images"], tmp_path / "dist")
    assert not (tmp_path / "dist" / "FlyPose-104-v1.0.0").exists()


def test_existing_version_is_refused(fixture, tmp_path):
    build_release(fixture["release"], fixture["annotations"], fixture["images"], tmp_path / "dist")
    res = CliRunner().invoke(main, ["release", "build", str(fixture["release"]), "--annotations",
                                    str(fixture["annotations"]), "--images", str(fixture["images"]),
                                    "-o", str(tmp_path / "dist")])
    assert res.exit_code == 2 and "already exists" in res.output


@pytest.mark.parametrize("defect,message", [
    ("absolute", "is absolute, climbs out"),
    ("dotdot", "is absolute, climbs out"),
    ("twice", "is listed twice"),
    ("symlink", "points out of"),
])
def test_unsafe_inputs_are_refused(fixture, tmp_path, defect, message):
    coco = json.loads(fixture["annotations"].read_text())
    if defect == "absolute":
        coco["images"][0]["file_name"] = "/etc/passwd"
    elif defect == "dotdot":
        coco["images"][0]["file_name"] = "../annotations.json"
    elif defect == "twice":
        coco["images"].append({**coco["images"][0], "id": 99999})
    else:
        outside = tmp_path / "outside.jpg"
        shutil.copy(fixture["images"] / coco["images"][0]["file_name"], outside)
        target = fixture["images"] / coco["images"][0]["file_name"]
        target.unlink()
        target.symlink_to(outside)
    fixture["annotations"].write_text(json.dumps(coco))
    with pytest.raises(FlyposeError, match=message):
        build_release(fixture["release"], fixture["annotations"], fixture["images"], tmp_path / "dist")


def test_zip_with_escaping_entry_is_refused(tmp_path):
    bad = tmp_path / "bad.zip"
    with zipfile.ZipFile(bad, "w") as zf:
        zf.writestr("FlyPose-104-v1.0.0/../../evil.txt", "x")
    with pytest.raises(FlyposeError, match="climbs out"):
        verify_release(bad)
    assert not (tmp_path.parent / "evil.txt").exists()


def test_diff_two_versions(fixture, tmp_path):
    old = build_release(fixture["release"], fixture["annotations"], fixture["images"], tmp_path / "dist").folder
    coco = json.loads(fixture["annotations"].read_text())
    removed_image = coco["images"].pop()
    coco["annotations"] = [a for a in coco["annotations"] if a["image_id"] != removed_image["id"]]
    coco["annotations"][0]["bbox"][0] += 0.5
    coco["annotations"][0]["keypoints"][0] += 0.5 if coco["annotations"][0]["keypoints"][2] else 0
    fixture["annotations"].write_text(json.dumps(coco))
    meta = yaml.safe_load(fixture["release"].read_text())
    meta["version"] = "1.1.0"
    meta["expected"] = {"images": 103, "persons": len(coco["annotations"])}
    fixture["release"].write_text(yaml.safe_dump(meta))
    new = build_release(fixture["release"], fixture["annotations"], fixture["images"], tmp_path / "dist")
    d = diff_releases(old, new.zip_path)
    assert d["images_removed"] == [removed_image["file_name"]] and d["images_added"] == []
    assert len(d["annotations_removed"]) == sum(1 for a in json.loads((old / "annotations.json").read_text())["annotations"]
                                                if a["image_id"] == 104)
    assert len(d["annotations_changed"]) == 1 and d["annotations_added"] == []
    res = CliRunner().invoke(main, ["release", "diff", str(old), str(new.folder)])
    assert res.exit_code == 0 and "images: 0 added, 1 removed" in res.output, res.output
    changed = d["annotations_changed"][0]
    assert {c["kind"] for c in changed["changes"]} >= {"box_moved"}
    line = next(x for x in res.output.splitlines() if f"annotation {changed['old_id']}" in x)
    assert "box x" in line and "{" not in line  # what changed, as a person reads it: no raw dicts


def test_repo_release_metadata_is_valid():
    meta = load_release(REPO / "FlyPose-104/release.yaml")
    assert meta.name == "FlyPose-104" and meta.data["expected"] == {"images": 104, "persons": 193, "altitude_m": [5, 50]}
    assert (REPO / "FlyPose-104/CHANGELOG.md").is_file() and (REPO / "FlyPose-104/DATASHEET.template.md").is_file()


def test_release_metadata_states_only_public_facts(fixture, tmp_path):
    meta = yaml.safe_load((REPO / "FlyPose-104/release.yaml").read_text())
    text = (REPO / "FlyPose-104/release.yaml").read_text().lower()
    assert "placeholder" not in text and "cc-by" not in text
    assert [c["name"] for c in meta["creators"]] == ["Hassaan Farooq", "Marvin Brenner", "Peter Stütz"]
    assert "Farooq_2026_WACV" in meta["citation"] and meta["licence"]["id"] == "unknown"
    built = build_release(fixture["release"], fixture["annotations"], fixture["images"], tmp_path / "dist")
    assert any("licence is not published" in w for w in built.warnings)
    assert "no licence has been published" in (built.folder / "LICENSE").read_text()
    assert "Not published" in (built.folder / "DATASHEET.md").read_text()
    croissant = json.loads((built.folder / "croissant.json").read_text())
    assert croissant["license"].startswith("Not published") and "datePublished" not in croissant


def test_final_release_with_open_points_is_refused_and_date_comes_from_the_yaml(fixture, tmp_path):
    data = yaml.safe_load(fixture["release"].read_text())
    data["status"] = "final"
    fixture["release"].write_text(yaml.safe_dump(data))
    with pytest.raises(FlyposeError, match="status is final but the licence is not published"):
        build_release(fixture["release"], fixture["annotations"], fixture["images"], tmp_path / "dist")
    data["licence"] = {"id": "CC-BY-4.0", "name": "Creative Commons Attribution 4.0", "url": "https://example.org/l"}
    data["date_published"] = "2026-03-01"
    fixture["release"].write_text(yaml.safe_dump(data))
    built = build_release(fixture["release"], fixture["annotations"], fixture["images"], tmp_path / "dist")
    assert built.warnings == []
    assert json.loads((built.folder / "croissant.json").read_text())["datePublished"] == "2026-03-01"
    data["citation"] = "placeholder: the BibTeX"
    fixture["release"].write_text(yaml.safe_dump({**data, "version": "1.0.1"}))
    with pytest.raises(FlyposeError, match="citation is a placeholder"):
        build_release(fixture["release"], fixture["annotations"], fixture["images"], tmp_path / "dist")


def test_the_readme_release_example_runs_end_to_end(tmp_path):
    import subprocess
    import sys

    ex = tmp_path / "example"
    subprocess.run([sys.executable, str(REPO / "scripts/make_release_example.py"), str(ex)], check=True,
                   capture_output=True)
    runner = CliRunner()
    for meta, ann in (("meta", "annotations.json"), ("meta-1.0.1", "annotations-1.0.1.json")):
        res = runner.invoke(main, ["release", "build", str(ex / meta / "release.yaml"), "--annotations", str(ex / ann),
                                   "--images", str(ex / "images"), "-o", str(tmp_path / "dist")])
        assert res.exit_code == 0, res.output
    res = runner.invoke(main, ["release", "verify", str(tmp_path / "dist/FlyPose-104-example-v1.0.0.zip")])
    assert res.exit_code == 0 and "OK" in res.output
    res = runner.invoke(main, ["release", "diff", str(tmp_path / "dist/FlyPose-104-example-v1.0.0"),
                               str(tmp_path / "dist/FlyPose-104-example-v1.0.1"), "--json", str(tmp_path / "d.json")])
    assert res.exit_code == 0, res.output
    d = json.loads((tmp_path / "d.json").read_text())
    assert len(d["annotations_changed"]) == 1 and not d["annotations_added"] and not d["images_changed"]


# ---------------------------------------------------------------- damaged and hostile zips (issue 16)


@pytest.fixture
def small_release(tmp_path):
    fx = make_fixture(tmp_path / "src", n_images=5, n_persons=6)
    meta = yaml.safe_load(fx["release"].read_text())
    meta.pop("expected", None)  # a small stand-in, not the published counts
    fx["release"].write_text(yaml.safe_dump(meta, sort_keys=False))
    return build_release(fx["release"], fx["annotations"], fx["images"], tmp_path / "dist")


def _rezip(src: zipfile.ZipFile, out, extra=()) -> None:
    import warnings

    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zf, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns about the duplicate name we add on purpose
        for info in src.infolist():
            zf.writestr(info, src.read(info))
        for name, data in extra:
            zf.writestr(name, data)


def _verify_cli(path):
    return CliRunner().invoke(main, ["release", "verify", str(path)])


def test_zip_with_a_flipped_byte_is_corrupt_exit_1(small_release, tmp_path):
    data = bytearray(small_release.zip_path.read_bytes())
    with zipfile.ZipFile(small_release.zip_path) as zf:
        info = zf.getinfo(f"{small_release.folder.name}/annotations.json")
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    data[start + info.compress_size // 2] ^= 0xFF  # inside the deflated data
    bad = tmp_path / "flipped.zip"
    bad.write_bytes(bytes(data))
    res = _verify_cli(bad)
    assert res.exit_code == 1 and "the zip is damaged" in res.output and "nothing was extracted" in res.output
    assert "Traceback" not in res.output and len(res.output.strip().splitlines()) == 1


def test_zip_with_an_encrypted_entry_is_refused(small_release, tmp_path):
    data = bytearray(small_release.zip_path.read_bytes())
    pos = data.find(b"PK\x01\x02")  # the first central directory record: set 'encrypted'
    data[pos + 8] |= 0x01
    bad = tmp_path / "encrypted.zip"
    bad.write_bytes(bytes(data))
    res = _verify_cli(bad)
    assert res.exit_code == 1 and "is encrypted" in res.output, res.output


def test_zip_bomb_entry_is_refused_before_extraction(small_release, tmp_path):
    bad = tmp_path / "bomb.zip"
    with zipfile.ZipFile(small_release.zip_path) as src:
        _rezip(src, bad, [(f"{small_release.folder.name}/images/zeros.jpg", b"\0" * (5 << 20))])
    assert bad.stat().st_size < small_release.zip_path.stat().st_size + (64 << 10)
    res = _verify_cli(bad)
    assert res.exit_code == 1 and "a decompression bomb" in res.output, res.output


def test_zip_with_a_name_twice_does_not_verify(small_release, tmp_path):
    """A reader would check one copy while another, tampered one hides behind the same name."""
    name = f"{small_release.folder.name}/annotations.json"
    bad = tmp_path / "twice.zip"
    with zipfile.ZipFile(small_release.zip_path) as src:
        _rezip(src, bad, [(name, b'{"images": [], "annotations": []}')])
    res = _verify_cli(bad)
    assert res.exit_code == 1 and f"entry '{name}' appears twice" in res.output, res.output


def test_croissant_checksums_are_verified_too(small_release, tmp_path):
    """Editing annotations.json and regenerating SHA256SUMS must not pass while croissant.json
    still records the old hash."""
    import hashlib

    folder = tmp_path / "edited"
    shutil.copytree(small_release.folder, folder)
    ann = folder / "annotations.json"
    coco = json.loads(ann.read_text())
    coco["annotations"][0]["bbox"][0] += 1
    ann.write_text(json.dumps(coco))
    sums = [f"{hashlib.sha256(p.read_bytes()).hexdigest()}  {p.relative_to(folder).as_posix()}\n"
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != "SHA256SUMS"]
    (folder / "SHA256SUMS").write_text("".join(sums))
    v = verify_release(folder)
    assert not v.ok and "annotations.json: checksum differs from the one croissant.json records" in v.problems
    assert not any("SHA256SUMS" in p for p in v.problems)


@pytest.mark.parametrize("altitude", ["nan", "inf", "-inf", "high"])
def test_non_finite_altitude_is_refused(fixture, altitude):
    csv_path = fixture["release"].parent / "images.csv"
    lines = csv_path.read_text().splitlines()
    first = lines[1].rsplit(",", 1)[0]
    lines[1] = f"{first},{altitude}"
    csv_path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FlyposeError, match=rf"images\.csv line 2: altitude_m '{altitude}' is not a finite number"):
        load_release(fixture["release"])


def test_build_says_which_findings_it_repaired_and_counts_what_validate_counts(fixture, tmp_path):
    coco = json.loads(fixture["annotations"].read_text())
    coco["annotations"][0]["area"] = coco["annotations"][0]["area"] * 3  # the build writes area = w*h
    fixture["annotations"].write_text(json.dumps(coco))
    res = CliRunner().invoke(main, ["release", "build", str(fixture["release"]), "--annotations",
                                    str(fixture["annotations"]), "--images", str(fixture["images"]),
                                    "-o", str(tmp_path / "dist")])
    assert res.exit_code == 0, res.output
    assert "the build repaired box.area_mismatch x1" in res.output
    folder = next(p for p in (tmp_path / "dist").iterdir() if p.is_dir())
    check = CliRunner().invoke(main, ["validate", str(folder / "annotations.json")])
    left = int(check.output.split(" error(s), ")[1].split(" warning")[0])
    assert f"({left} validation warning(s) in the released file" in res.output


def test_a_short_images_csv_row_and_a_non_utf8_sha256sums_are_said_as_such(fixture, tmp_path):
    meta = yaml.safe_load(fixture["release"].read_text())
    csv_path = fixture["release"].parent / meta["images_file"]
    rows = csv_path.read_text().splitlines()
    rows[1] = ",".join(rows[1].split(",")[:-1])  # the altitude_m cell left out
    csv_path.write_text("\n".join(rows) + "\n")
    res = CliRunner().invoke(main, ["release", "build", str(fixture["release"]), "--annotations",
                                    str(fixture["annotations"]), "--images", str(fixture["images"]), "-o", str(tmp_path / "d")])
    assert res.exit_code == 2 and "line 2: no altitude_m cell" in res.output, res.output
    assert isinstance(res.exception, SystemExit)  # one line, not a TypeError


def test_release_verify_of_a_non_utf8_sha256sums_is_a_damaged_release(fixture, tmp_path):
    built = build_release(fixture["release"], fixture["annotations"], fixture["images"], tmp_path / "dist")
    sums = built.folder / "SHA256SUMS"
    sums.write_bytes(sums.read_bytes() + b"\xff\xfe  junk\n")
    res = CliRunner().invoke(main, ["release", "verify", str(built.folder)])
    assert res.exit_code == 1 and "SHA256SUMS is damaged" in res.output, res.output


def _any_set_release(tmp_path, version: str = "1.0.0", **changes) -> Path:
    """A release.yaml for a set that is not FlyPose-104: no images_file, no expected counts."""
    meta = yaml.safe_load((REPO / "FlyPose-104/release.yaml").read_text())
    for key in ("images_file", "expected", "images"):
        meta.pop(key, None)
    meta.update(name="aerial-sample", version=version, description="The bundled sample's aerial test set.", **changes)
    path = tmp_path / "meta" / "release.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(REPO / "FlyPose-104/DATASHEET.template.md", path.parent)
    path.write_text(yaml.safe_dump(meta, sort_keys=False))
    return path


def test_a_release_of_any_set_from_a_pulled_copy_of_a_built_set(built_sample, tmp_path):
    """Issue 36: a set whose images lie in several roots, in a file outside its build (as `annotate
    pull` writes one), released with --images BUILD_DIR (no --link tree); images without the
    FlyPose-104 attributes keep them absent, in annotations.json, the datasheet, Croissant and the
    Hub rows, and the build says which are missing; verify names the checks that ran; the diff of
    two versions names each box by its release id and its input id (the pulled set's)."""
    import mlcroissant as mlc

    pulled = tmp_path / "corrected.json"
    coco = json.loads((built_sample / "test-aerial.json").read_text())
    pulled.write_text(json.dumps(coco))
    roots = {p.split("/")[0] for p in (im["file_name"] for im in coco["images"])}
    assert len(roots) > 1  # several sources, so several image roots
    release = _any_set_release(tmp_path)
    res = CliRunner().invoke(main, ["release", "build", str(release), "--annotations", str(pulled), "-o",
                                    str(tmp_path / "dist")])
    assert res.exit_code == 2 and "pass --images DIR: their folder, or the build folder" in res.output, res.output
    res = CliRunner().invoke(main, ["release", "build", str(release), "--annotations", str(pulled), "--images",
                                    str(built_sample), "-o", str(tmp_path / "dist"), "--hub"])
    assert res.exit_code == 0, res.output
    n = len(coco["images"])
    for key in ("collection", "background", "viewpoint"):
        assert f"warning: {n} of {n} image(s) have no {key}: absent in the release" in res.output
    folder = tmp_path / "dist/aerial-sample-v1.0.0"
    out = json.loads((folder / "annotations.json").read_text())
    assert not any({"collection", "background", "viewpoint"} & set(im["attributes"]) for im in out["images"])
    had_alt = [im["attributes"].get("altitude_m") for im in sorted(coco["images"], key=lambda im: im["file_name"])]
    assert [im["attributes"].get("altitude_m") for im in out["images"]] == had_alt  # absent stays absent
    sheet = (folder / "DATASHEET.md").read_text()
    assert f"| not recorded | {n} |" in sheet and f"| not recorded | {had_alt.count(None)} |" in sheet
    images = list(mlc.Dataset(jsonld=str(folder / "croissant.json")).records("images"))
    assert len(images) == n
    from datasets import load_dataset

    rows = load_dataset(str(tmp_path / "dist/aerial-sample-v1.0.0-hub"), split="test")
    assert rows["viewpoint"] == [None] * n and rows["altitude_m"] == had_alt

    res = CliRunner().invoke(main, ["release", "verify", str(folder)])
    assert res.exit_code == 0 and f"{folder}: OK (5 check(s) ran)" in res.output, res.output
    assert "checked: SHA256SUMS" in res.output and "croissant.json loaded by mlcroissant" in res.output

    edited = json.loads(pulled.read_text())
    a = edited["annotations"][3]
    old_id, a["id"] = a["id"], max(x["id"] for x in edited["annotations"]) + 1  # as pull names a redrawn box
    a["bbox"] = [a["bbox"][0] + 1.0, *a["bbox"][1:]]
    pulled.write_text(json.dumps(edited))
    res = CliRunner().invoke(main, ["release", "build", str(_any_set_release(tmp_path, "1.0.1")), "--annotations",
                                    str(pulled), "--images", str(built_sample), "-o", str(tmp_path / "dist")])
    assert res.exit_code == 0, res.output
    d = diff_releases(folder, tmp_path / "dist/aerial-sample-v1.0.1")
    [change] = d["annotations_changed"]
    assert (change["old_input_id"], change["new_input_id"]) == (old_id, a["id"])
    res = CliRunner().invoke(main, ["release", "diff", str(folder), str(tmp_path / "dist/aerial-sample-v1.0.1")])
    assert f"(input {old_id}), now {change['new_id']} (input {a['id']}): box x" in res.output, res.output


def test_release_verify_without_mlcroissant_is_not_ok(small_release, monkeypatch):
    """Issue 36: a check that did not run is not passed: verify names it and exits 1."""
    from flypose_data.release import verify

    monkeypatch.setattr(verify, "croissant_available", lambda: False)
    res = _verify_cli(small_release.folder)
    assert res.exit_code == 1, res.output
    assert "not checked: croissant.json loaded by mlcroissant: not installed" in res.output
    assert "NOT FULLY CHECKED (4 check(s) ran, 1 did not)" in res.output and "problem" not in res.output


def test_images_csv_cells_may_be_empty_and_columns_left_out(fixture, tmp_path):
    """An empty cell is an attribute not known (absent), a column left out the same for every
    image; a value that is there is still checked."""
    csv_path = fixture["release"].parent / "images.csv"
    rows = [r.split(",") for r in csv_path.read_text().splitlines()]
    rows[1][4] = ""                     # altitude_m of the first image: not known
    csv_path.write_text("\n".join(",".join(r[:4] + [r[4]]) for r in rows) + "\n")
    meta = load_release(fixture["release"])
    first = rows[1][0]
    assert "altitude_m" not in meta.attributes[first] and meta.attributes[first]["viewpoint"] == rows[1][3]
    csv_path.write_text("\n".join(",".join([r[0], r[2]]) for r in rows) + "\n")  # file_name, background
    assert set(load_release(fixture["release"]).attributes[first]) == {"background"}
    rows[2][3] = "sideways"
    csv_path.write_text("\n".join(",".join(r) for r in rows) + "\n")
    with pytest.raises(FlyposeError, match="line 3: viewpoint must be top-down or oblique, not 'sideways'"):
        load_release(fixture["release"])
    data = yaml.safe_load(fixture["release"].read_text())  # the expected altitude range needs every altitude
    rows[2][3] = "oblique"
    csv_path.write_text("\n".join(",".join(r) for r in rows) + "\n")
    assert "altitude_m" in data["expected"]
    with pytest.raises(FlyposeError, match="1 image\\(s\\) have no altitude_m; add them, or drop 'expected.altitude_m'"):
        build_release(fixture["release"], fixture["annotations"], fixture["images"], tmp_path / "dist")
