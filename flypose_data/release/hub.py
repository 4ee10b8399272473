"""A release as a Hugging Face Hub dataset folder: Parquet rows that `datasets` and the Hub's viewer read.

`release build --hub` writes `dist/<name>-v<version>-hub/`:
- `data/test-00000-of-00001.parquet`: one row per image, the image embedded (its bytes, as the
  release holds them: the viewer and `load_dataset` need nothing beside the folder, and the
  release is small: FlyPose-104 is 104 images), its attributes (collection, background,
  viewpoint, altitude_m: null where the release has none), its persons (id, bbox, 17 keypoints as
  [x, y] pairs, visibility 0/1/2, area, num_keypoints, the annotation's other attributes as JSON)
  and its don't-care regions. Typed with `datasets` features (stored in the Parquet schema), so
  keypoints load as arrays (`.with_format("numpy")`) and visibility as integers. Values are
  float64: nothing of annotations.json is rounded.
- `README.md`: the dataset card. Its YAML names the config and split, the licence as release.yaml
  says it (`unknown` stays `unknown`; a known one is `other` with its name and link, never a
  guessed Hub id), the features and counts; its text the citation, the creators and the
  datasheet's statistics.
- `SHA256SUMS` of both.

FlyPose-104 is a test set: the split is `test`. Reading back (`read_hub_folder`) needs pyarrow only.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path
from typing import Any

from ..core.keypoints import NUM_KEYPOINTS
from ..utils.errors import FlyposeError, extra_hint
from .meta import ATTRIBUTE_FIELDS, ReleaseMeta, licence_known

SPLIT = "test"
SHARD = f"data/{SPLIT}-00000-of-00001.parquet"
CARD = "README.md"


def features():
    """The rows' `datasets` features."""
    from datasets import Features, Image, List, Value

    person = {"id": Value("int64"), "bbox": List(Value("float64"), length=4),
              "keypoints": List(List(Value("float64"), length=2), length=NUM_KEYPOINTS),
              "visibility": List(Value("int8"), length=NUM_KEYPOINTS), "area": Value("float64"),
              "num_keypoints": Value("int32"), "attributes": Value("string")}
    return Features({
        "image": Image(), "image_id": Value("int64"), "file_name": Value("string"),
        "width": Value("int32"), "height": Value("int32"),
        "collection": Value("string"), "background": Value("string"), "viewpoint": Value("string"),
        "altitude_m": Value("float64"), "image_attributes": Value("string"),
        "persons": List(person),
        "dont_care": List({"id": Value("int64"), "bbox": List(Value("float64"), length=4), "area": Value("float64"),
                           "attributes": Value("string")}),
    })


def _json(value: dict) -> str:
    return json.dumps(value, sort_keys=True, ensure_ascii=False)


def rows(coco: dict, image_bytes: dict[str, bytes]) -> list[dict[str, Any]]:
    """One row per image of the release's COCO file (image bytes by file name)."""
    by_image: dict[int, list[dict]] = {}
    for a in coco["annotations"]:
        by_image.setdefault(a["image_id"], []).append(a)
    out = []
    for im in coco["images"]:
        attrs = dict(im.get("attributes", {}))
        row: dict[str, Any] = {"image": {"bytes": image_bytes[im["file_name"]], "path": im["file_name"]},
                               "image_id": im["id"], "file_name": im["file_name"], "width": im["width"],
                               "height": im["height"], "persons": [], "dont_care": []}
        for k in ATTRIBUTE_FIELDS:
            v = attrs.pop(k, None)
            row[k] = None if v in (None, "") else (float(v) if k == "altitude_m" else str(v))
        row["image_attributes"] = _json(attrs)
        for a in by_image.get(im["id"], []):
            extra = _json(a.get("attributes", {}))
            if a.get("iscrowd"):
                row["dont_care"].append({"id": a["id"], "bbox": a["bbox"], "area": a["area"], "attributes": extra})
                continue
            kp = a.get("keypoints") or [0] * (3 * NUM_KEYPOINTS)
            row["persons"].append({"id": a["id"], "bbox": a["bbox"], "area": a["area"],
                                   "keypoints": [[kp[3 * j], kp[3 * j + 1]] for j in range(NUM_KEYPOINTS)],
                                   "visibility": [int(kp[3 * j + 2]) for j in range(NUM_KEYPOINTS)],
                                   "num_keypoints": int(a.get("num_keypoints", 0)), "attributes": extra})
        out.append(row)
    return out


def _size_category(n: int) -> str:
    for limit, name in ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K"), (1_000_000, "100K<n<1M")):
        if n < limit:
            return name
    return "n>1M"


def card(meta: ReleaseMeta, stats: dict[str, Any], datasheet_text: str, features_yaml: list,
         num_bytes: int = 0, download_size: int = 0) -> str:
    """The dataset card: YAML front matter the Hub reads, then what a person reads."""
    import yaml

    lic = meta.data["licence"]
    front: dict[str, Any] = {"pretty_name": meta.name}
    if licence_known(meta):
        # the Hub's `license` takes its own ids; release.yaml's id is given as it is, by name and link
        front.update(license="other", license_name=f"{lic['name']} ({lic['id']})", license_link=lic.get("url"))
    else:
        front["license"] = "unknown"
    front.update({
        "task_categories": ["keypoint-detection", "object-detection"],
        "tags": ["aerial", "uav", "drone", "human-pose", "person-detection", "coco-keypoints"],
        "size_categories": [_size_category(stats["images"])],
        "configs": [{"config_name": "default", "data_files": [{"split": SPLIT, "path": f"data/{SPLIT}-*.parquet"}]}],
        "dataset_info": {"features": features_yaml,
                         "splits": [{"name": SPLIT, "num_bytes": num_bytes, "num_examples": stats["images"]}],
                         "download_size": download_size, "dataset_size": num_bytes},
        # the Hub's card metadata has no fields for these: kept here as release.yaml has them
        "flypose_release": {"name": meta.name, "version": meta.version, "images": stats["images"],
                            "persons": stats["persons"], "licence_id": lic.get("id"), "licence_name": lic.get("name"),
                            "creators": meta.data.get("creators", []), "citation": meta.data.get("citation")},
    })
    creators = "\n".join(f"- {c['name']}" + (f" ({c['affiliation']})" if c.get("affiliation") else "")
                         for c in meta.data.get("creators", [])) or "- not stated in release.yaml"
    citation = meta.data.get("citation")
    text = [f"# {meta.name} v{meta.version}", "", meta.data.get("description", "").strip(), "",
            "```python", "from datasets import load_dataset", "",
            f'ds = load_dataset("OWNER/{meta.name}", split="{SPLIT}").with_format("numpy")  # OWNER: the Hub account',
            "```", "",
            f"{stats['images']} images, {stats['persons']} persons. One row per image: the image, its attributes "
            "(null where not recorded), `persons` (id, bbox [x, y, w, h] in px, 17 COCO keypoints as [x, y], "
            "visibility 0 not labelled / 1 occluded / 2 visible, area, num_keypoints) and `dont_care` regions "
            "(COCO iscrowd boxes).", "",
            f"**Licence:** {lic['name']}" + (f" ({lic['id']}, {lic.get('url')})" if licence_known(meta) else
                                               " (no licence has been published: the licence is unknown)"), "",
            "## Creators", "", creators, ""]
    if citation:
        text += ["## Citation", "", "```bibtex", citation.strip(), "```", ""]
    text += ["## Datasheet", "", datasheet_text.strip(), ""]
    return "---\n" + yaml.safe_dump(front, sort_keys=False, allow_unicode=True) + "---\n\n" + "\n".join(text)


def require_datasets():
    """The `datasets` library, or the one line that says how to install it."""
    try:
        import datasets
    except ImportError:
        raise FlyposeError(f"release build --hub needs the datasets library: {extra_hint('hub')}") from None
    return datasets


def write_hub_folder(folder: Path, meta: ReleaseMeta, coco: dict, images: dict[str, Path], stats: dict[str, Any],
                     datasheet_text: str) -> Path:
    """The Hub folder at `folder`, written in a temp folder beside it and moved in place."""
    Dataset = require_datasets().Dataset
    from .build import _checksums

    feats = features()
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    try:
        stage = tmp / folder.name
        (stage / "data").mkdir(parents=True)
        data = rows(coco, {name: path.read_bytes() for name, path in images.items()})
        ds = Dataset.from_list(data, features=feats)
        ds.to_parquet(str(stage / SHARD))
        (stage / CARD).write_text(card(meta, stats, datasheet_text, feats._to_yaml_list(), ds.data.nbytes,
                                       (stage / SHARD).stat().st_size), encoding="utf-8")
        (stage / "SHA256SUMS").write_bytes(_checksums(stage))
        stage.rename(folder)
    except OSError as exc:
        raise FlyposeError(f"{folder}: could not write the Hub folder ({exc.strerror or exc}); nothing was "
                           "published") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return folder


def is_hub_folder(path: Path) -> bool:
    return path.is_dir() and (path / CARD).is_file() and (path / "data").is_dir() and not (path / "annotations.json").exists()


def card_front_matter(folder: Path) -> dict[str, Any]:
    import yaml

    text = (folder / CARD).read_text(encoding="utf-8")
    if not text.startswith("---\n") or "\n---\n" not in text[4:]:
        raise FlyposeError(f"{folder / CARD}: no YAML front matter; not a dataset card written by release build --hub")
    try:
        front = yaml.safe_load(text[4:text.index("\n---\n", 4)])
    except yaml.YAMLError as exc:
        raise FlyposeError(f"{folder / CARD}: its YAML front matter does not parse ({exc})") from None
    if not isinstance(front, dict):
        raise FlyposeError(f"{folder / CARD}: its YAML front matter is not a mapping")
    return front


def read_hub_folder(folder: Path) -> tuple[dict, dict[str, str]]:
    """The release's COCO file and its image checksums (`images/<name>`: sha256), from the Parquet
    rows (pyarrow only): what `release diff` and `verify` compare."""
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise FlyposeError(f"reading a Hub folder needs pyarrow: {extra_hint('hub')}") from None
    import hashlib

    shards = sorted((folder / "data").glob("*.parquet"))
    if not shards:
        raise FlyposeError(f"{folder}: no data/*.parquet; not a Hub folder written by release build --hub")
    images, anns, sums = [], [], {}
    for shard in shards:
        try:
            table = pq.read_table(shard)
        except Exception as exc:  # pyarrow's own errors: a damaged or foreign file
            raise FlyposeError(f"{shard}: not a readable Parquet file ({exc})") from None
        for row in table.to_pylist():
            attrs = json.loads(row["image_attributes"] or "{}")
            for k in ATTRIBUTE_FIELDS:
                if row[k] is not None:
                    attrs[k] = row[k]
            images.append({"id": row["image_id"], "file_name": row["file_name"], "width": row["width"],
                           "height": row["height"], "attributes": attrs})
            sums[f"images/{row['file_name']}"] = hashlib.sha256(row["image"]["bytes"]).hexdigest()
            for p in row["persons"]:
                kp = [v for (x, y), vis in zip(p["keypoints"], p["visibility"]) for v in (x, y, int(vis))]
                anns.append({"id": p["id"], "image_id": row["image_id"], "category_id": 1, "bbox": p["bbox"],
                             "area": p["area"], "iscrowd": 0, "keypoints": kp, "num_keypoints": p["num_keypoints"],
                             "attributes": json.loads(p["attributes"] or "{}")})
            for d in row["dont_care"]:
                anns.append({"id": d["id"], "image_id": row["image_id"], "category_id": 1, "bbox": d["bbox"],
                             "area": d["area"], "iscrowd": 1, "attributes": json.loads(d["attributes"] or "{}")})
    anns.sort(key=lambda a: a["id"])
    return {"images": images, "annotations": anns, "categories": [{"id": 1, "name": "person", "supercategory": "person"}]}, sums


def verify_hub_folder(folder: Path, problems: list[str], notes: list[str], checks: list[str]) -> int:
    """Checksums, the rows readable and valid, the card's counts against them (each named in
    `checks` as it runs); how many files."""
    from ..quality.validate import Report, validate
    from .verify import check_sums

    files = check_sums(folder, problems)
    checks.append(f"SHA256SUMS ({files} files)")
    if problems:
        return files
    front = card_front_matter(folder)
    coco, _ = read_hub_folder(folder)
    persons = sum(1 for a in coco["annotations"] if not a["iscrowd"])
    rel = front.get("flypose_release") or {}
    split = [s for s in (front.get("dataset_info") or {}).get("splits", []) if s.get("name") == SPLIT]
    if rel.get("images") != len(coco["images"]) or not split or split[0].get("num_examples") != len(coco["images"]):
        problems.append(f"{CARD}: the card says {rel.get('images')} images, the rows hold {len(coco['images'])}")
    if rel.get("persons") != persons:
        problems.append(f"{CARD}: the card says {rel.get('persons')} persons, the rows hold {persons}")
    checks.append(f"{CARD}'s counts")
    report = validate(coco, Report(SHARD))
    checks.append("validate (the rows' boxes and keypoints)")
    if report.errors:
        problems.append(f"{SHARD}: validate found {report.errors} error(s) in the rows")
    notes.append(f"Hub folder: {len(coco['images'])} images, {persons} persons in {SHARD}")
    return files
