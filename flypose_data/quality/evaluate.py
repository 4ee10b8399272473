"""COCO box and keypoint evaluation, number for number what pycocotools gives, on a fast engine.

The engine is hotcoco (Rust evaluate/accumulate, pycocotools-exact; the parity suite in
tests/test_evaluate.py checks every default stat against pycocotools to 1e-12). It was chosen over
faster-coco-eval, which is exact too, because on the dense benchmark scene it took a quarter of
the time and under half the memory (benchmarks/eval.py). On top of the
engine's precision/recall arrays this module adds what aerial sets need: a max-dets cap taken
from the ground truth, TinyPerson area ranges, custom OKS sigmas, per-size, per-keypoint and
per-source breakdowns, and PR curves.

Quirks of the reference reproduced on purpose (each is tested):

1. ``ignore`` comes only from ``iscrowd`` (a GT ``ignore`` key is overwritten, cocoapi#466);
   for keypoints a GT with ``num_keypoints == 0`` is ignored too.
2. Crowd GT is matched by intersection over the *detection* area and may absorb many detections;
   detections matched to ignored GT count as neither TP nor FP.
3. Detections are sorted per image by score with a stable sort, so ties keep input order; only
   the top ``maxDets[-1]`` per image and category are evaluated. The cap is applied here, before
   the engine sees the results (``_capped``): the same detections are scored, and a dense aerial
   scene (150 results per image, cap 20 for keypoints) costs the engine a seventh of the work.
4. The area of a detection is ``w*h`` of its box; a keypoint result without ``bbox`` gets the box
   of its keypoints' extent. The *first* result decides: if it has ``bbox``, every result is
   treated as a box result (pycocotools' loadRes does the same).
5. Precision is interpolated at 101 recall points; an empty cell is -1 and means skip -1.
6. pycocotools' ``summarize`` reads AP at ``maxDets=100`` (boxes) and everything at
   ``maxDets=20`` (keypoints) whatever ``params.maxDets`` holds, so it prints -1 for other caps.
   Here the summary reads the *last* cap instead: identical for the default caps, real values
   for others; ``reference_stats`` then holds what pycocotools would print.
7. Area-range stats are looked up by the labels ``small``, ``medium``, ``large``; extra ranges
   (TinyPerson's) are evaluated alongside and reported in ``per_size``.
8. pycocotools raises on an empty results list; here the stats are zeros (GT present) and a
   warning says so.
"""

from __future__ import annotations

import contextlib
import io
import itertools
from itertools import repeat
from operator import itemgetter
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..core.geometry import COCO_SIZE_RANGES, TINY_RANGE, TINY_SIZE_RANGES, area_ranges
from ..core.keypoints import BODY_KEYPOINTS, FACE_KEYPOINTS, KEYPOINT_NAMES, OKS_SIGMAS
from ..core.person_set import PersonSet
from ..core.records import all_finite_numbers, finite_numbers
from ..utils.errors import FlyposeError, shown
from ..utils.io import gc_paused, read_json, read_mapping_file

# pycocotools' area ranges, and TinyPerson's absolute sizes as areas, from core.geometry's table.
COCO_AREA_RANGES: dict[str, tuple[float, float]] = {"all": (0.0, 1e10), **area_ranges(COCO_SIZE_RANGES)}
TINY_AREA_RANGES: dict[str, tuple[float, float]] = {
    **area_ranges([("tiny", *TINY_RANGE)]),
    **area_ranges([r for r in TINY_SIZE_RANGES if r[0] != "small"]),
    **area_ranges([r for r in TINY_SIZE_RANGES if r[0] == "small"], prefix="tiny_"),
}

BBOX_NAMES = ("AP", "AP50", "AP75", "AP_small", "AP_medium", "AP_large",
              "AR_{0}", "AR_{1}", "AR_{2}", "AR_small", "AR_medium", "AR_large")
KPT_NAMES = ("AP", "AP50", "AP75", "AP_medium", "AP_large", "AR", "AR50", "AR75", "AR_medium", "AR_large")

@dataclass
class EvalResult:
    iou_type: str
    stats: list[float]                      # pycocotools order: 12 (bbox) or 10 (keypoints)
    named: dict[str, float]
    max_dets: list[int]
    area_ranges: dict[str, tuple[float, float]]
    images: int
    per_size: dict[str, dict[str, float]] = field(default_factory=dict)
    per_keypoint: dict[str, Any] | None = None
    by_source: dict[str, dict[str, Any]] = field(default_factory=dict)
    reference_stats: list[float] | None = None  # what pycocotools' summarize prints, when it differs
    warnings: list[str] = field(default_factory=list)
    precision: np.ndarray | None = None     # [T, R, A, M] for the person category
    iou_thresholds: np.ndarray | None = None
    recall_thresholds: np.ndarray | None = None
    category: str | None = None             # the evaluated category's name, or 'all'
    images_with_persons: int | None = None  # images with a non-crowd object of the category
    about: dict[str, Any] | None = None     # the ground truth's identity (core.identity), as `set`

    def to_dict(self) -> dict[str, Any]:
        out = {
            "iou_type": self.iou_type, "stats": self.stats, "named": self.named,
            "max_dets": self.max_dets, "images": self.images, "category": self.category,
            "images_with_persons": self.images_with_persons,
            "area_ranges": {k: list(v) for k, v in self.area_ranges.items()},
            "per_size": self.per_size, "warnings": self.warnings,
        }
        if self.reference_stats is not None:
            out["reference_stats"] = self.reference_stats
        if self.per_keypoint is not None:
            out["per_keypoint"] = self.per_keypoint
        if self.by_source:
            out["by_source"] = self.by_source
        if self.about is not None:
            out["set"] = self.about
        return out


# ---------------------------------------------------------------- input checks


def _load(obj: Any, what: str) -> Any:
    """Ground truth through the PersonSet loader (the first bad record is an error naming its JSON
    path; any categories, duplicate ids as pycocotools takes them); results as plain JSON."""
    if isinstance(obj, (str, Path)):
        return PersonSet.from_coco(obj, strict=False).to_coco() if what == "gt" else read_json(obj)
    return obj


def select_category(gt: dict, category: str | int | None, source: str = "ground truth") -> dict | None:
    """The category to evaluate: 'person' by name (any id) by default, a name or an id, or None for
    'all'. A ground truth with one category and none named person evaluates that one."""
    cats = [c for c in gt.get("categories") or [] if isinstance(c, dict)]
    if category in ("all", "ALL"):
        return None
    if category is None:
        person = [c for c in cats if c.get("name") == "person"]
        if person:
            return person[0]
        if len(cats) <= 1:
            return cats[0] if cats else {"id": 1, "name": "person"}
        raise FlyposeError(f"{source}: no category named 'person' among {', '.join(repr(c.get('name')) for c in cats)}; "
                           "pass --category NAME|ID|all")
    key = str(category)
    found = [c for c in cats if str(c.get("id")) == key] or [c for c in cats if c.get("name") == key]
    if not found:
        raise FlyposeError(f"{source}: no category {category!r}; the categories are "
                           + ", ".join(f"{c.get('id')}:{c.get('name')}" for c in cats))
    return found[0]


def prepare_gt(gt: dict, source: str = "ground truth", owned: bool = False,
               category: dict | None = None, iou_type: str = "bbox") -> tuple[dict, list[str]]:
    """`gt` as COCOeval accepts it: only `category`'s annotations (all with None); `area`,
    `iscrowd` and (for keypoints) `num_keypoints` filled in where missing, each with a warning.

    A duplicated annotation id is refused: pycocotools looks ids up in a dict (the last record
    wins) but lists both per image, so it scores two copies of one record. The caller's dicts are
    copied unless `owned` (loaded here from a file: no one else holds them).
    """
    anns = gt.get("annotations", [])
    get = dict.get
    left_out = 0
    rows: Sequence[int] = range(len(anns))  # each kept record's index in the file, for messages
    if category is not None:
        wanted = [c == category["id"] for c in map(get, anns, repeat("category_id"), repeat(category["id"]))]
        left_out = len(anns) - sum(wanted)
        if left_out:
            anns = list(itertools.compress(anns, wanted))
            rows = list(itertools.compress(rows, wanted))
    ids = list(map(get, anns, repeat("id")))
    seen: dict[int, int] = {}
    if len(set(ids)) != len(ids):
        for i, a_id in enumerate(ids):
            if a_id in seen:
                raise FlyposeError(f"{source}: annotations[{rows[i]}].id {a_id} is also the id of "
                                   f"annotations[{rows[seen[a_id]]}]; pycocotools would score one of them twice. "
                                   "Give every annotation its own id")
            seen[a_id] = i
    if not owned:
        anns = [dict(a) for a in anns]
    # the few records that lack a field are filled one by one; the rest are only looked at in C
    # a null area is no area (PersonSet reads it so); left as None the engine and the OKS of the
    # per-keypoint table would each read it their own way (the latter as NaN)
    missing_area = [a for a in anns if a.get("area") is None]
    for a in missing_area:
        a["area"] = float(a["bbox"][2] * a["bbox"][3])
    missing_crowd = [a for a in anns if "iscrowd" not in a]
    for a in missing_crowd:
        a["iscrowd"] = 0
    missing_nkpt = []
    if iou_type == "keypoints":
        missing_nkpt = [a for a in anns if "num_keypoints" not in a and isinstance(a.get("keypoints"), list)]
        for a in missing_nkpt:
            a["num_keypoints"] = sum(1 for v in a["keypoints"][2::3] if v > 0)
    warnings = gt_warnings(source, len(missing_area), len(missing_crowd), len(missing_nkpt), left_out, category,
                           rows[ids.index(0)] if 0 in ids else None)
    cats = gt.get("categories") or [{"id": 1, "name": "person"}]
    if category is not None:
        cats = [category]
    return {**gt, "annotations": anns, "categories": cats}, warnings


def gt_warnings(source: str, missing_area: int, missing_crowd: int, missing_nkpt: int, left_out: int,
                category: dict | None, id_zero_at: int | None) -> list[str]:
    """What prepare_gt says of the ground truth: the fields it filled in, the objects of other
    categories it left out, and an annotation with id 0 (at that index of the file)."""
    warnings = []
    if missing_area:
        warnings.append(f"{source}: {missing_area} annotation(s) had no 'area' (or a null one); used w*h of the box")
    if missing_crowd:
        warnings.append(f"{source}: {missing_crowd} annotation(s) had no 'iscrowd'; used 0")
    if missing_nkpt:
        warnings.append(f"{source}: {missing_nkpt} annotation(s) had no 'num_keypoints'; counted the points with v > 0 "
                        "(pycocotools raises without it)")
    if left_out:
        warnings.append(f"{source}: {left_out} ground-truth object(s) of other categories left out "
                        f"(evaluating {category['name']!r}; --category all evaluates every category)")
    if id_zero_at is not None:
        warnings.append(f"{source}: annotations[{id_zero_at}] has id 0, which pycocotools reads as 'no match': a "
                        "detection matched to it counts as a false positive. Scored with pycocotools itself so the "
                        "number is the reference's; renumber the ids from 1 for a score without that quirk")
    return warnings


def check_results(results: Any, image_ids: set, cat_ids: set, iou_type: str, n_keypoints: int,
                  source: str = "results", owned: bool = False, keep: set | None = None,
                  warnings: list[str] | None = None) -> list[dict]:
    """Validate a COCO results list; errors name the result index and what is wrong.

    With `keep`, results of the ground truth's other categories are left out (and counted in
    `warnings`). The engine numbers results in place, so the caller's dicts are copied unless `owned`.
    """
    if isinstance(results, dict) and "images" in results:
        raise FlyposeError(f"{source}: this is a COCO dataset, not a results list; results are a json "
                           "array of {image_id, category_id, bbox|keypoints, score}")
    if not isinstance(results, list):
        raise FlyposeError(f"{source}: expected a COCO results list (a json array of detections)")
    # column by column first (a dense results file has millions of values); record by record when
    # that does not pass, which names the first bad result (or accepts what only it accepts)
    kept, left_out = (_results_pass(results, image_ids, cat_ids, iou_type, n_keypoints, keep)
                      or _check_each(results, image_ids, cat_ids, iou_type, n_keypoints, source, keep))
    if owned:
        for r in kept:
            r.setdefault("category_id", 1)
    else:
        kept = [{**r, "category_id": r.get("category_id", 1)} for r in kept]
    if left_out and warnings is not None:
        warnings.append(f"{source}: {left_out} result(s) of other categories left out")
    return kept


def _check_each(results: list, image_ids: set, cat_ids: set, iou_type: str, n_keypoints: int, source: str,
                keep: set | None) -> tuple[list[dict], int]:
    """check_results' rules one result at a time: the results kept and how many were left out."""
    out = []
    left_out = 0
    for i, r in enumerate(results):
        where = f"{source}[{i}]"
        if not isinstance(r, dict):
            raise FlyposeError(f"{where}: a detection must be an object")
        if keep is not None and r.get("category_id", 1) not in keep and r.get("category_id", 1) in cat_ids:
            left_out += 1
            continue
        if not isinstance(r.get("image_id"), (int, float, str)) or r.get("image_id") not in image_ids:
            raise FlyposeError(f"{where}: image_id {shown(r.get('image_id'))} is not in the ground truth; "
                               "results must use the ground truth's image ids")
        if r.get("category_id", 1) not in cat_ids:
            raise FlyposeError(f"{where}: category_id {shown(r.get('category_id'))} is not in the ground truth")
        score = r.get("score")
        if not isinstance(score, (int, float)) or isinstance(score, bool) or not math.isfinite(score) or score < 0:
            raise FlyposeError(f"{where}: score must be a finite number >= 0, got {shown(score)}")
        if "bbox" in r:
            b = r["bbox"]
            if not isinstance(b, list) or len(b) != 4 or not finite_numbers(b):
                raise FlyposeError(f"{where}: bbox must be 4 finite numbers [x, y, w, h], got {shown(b)}")
            if b[2] < 0 or b[3] < 0:
                raise FlyposeError(f"{where}: bbox {shown(b)} has a negative width or height")
        elif iou_type == "bbox":
            raise FlyposeError(f"{where}: a box result needs 'bbox'")
        if iou_type == "keypoints":
            k = r.get("keypoints")
            if not isinstance(k, list) or len(k) != 3 * n_keypoints:
                got = len(k) if isinstance(k, list) else k
                raise FlyposeError(f"{where}: keypoints must be {3 * n_keypoints} numbers "
                                   f"({n_keypoints} x [x, y, score]), got {got}")
            if not finite_numbers(k):
                raise FlyposeError(f"{where}: keypoints hold a non-finite or non-numeric value")
        out.append(r)
    return out, left_out


def _results_pass(results: list, image_ids: set, cat_ids: set, iou_type: str, n_keypoints: int,
                  keep: set | None) -> tuple[list[dict], int] | None:
    """check_results' rules a column at a time: the results kept (other categories left out first,
    as in _check_each) and how many were left out, when every kept result passes; else None.
    Never looser than _check_each, which gets whatever this does not pass."""
    try:
        if not set(map(type, results)) <= {dict}:
            return None
        get = dict.get
        left_out = 0
        if keep is not None:
            other = [c not in keep and c in cat_ids for c in map(get, results, repeat("category_id"), repeat(1))]
            left_out = sum(other)
            if left_out:
                results = list(itertools.compress(results, [not o for o in other]))
        image = list(map(get, results, repeat("image_id")))
        if not (set(map(type, image)) <= {int, float, str} and set(image) <= image_ids):
            return None
        if not set(map(get, results, repeat("category_id"), repeat(1))) <= cat_ids:
            return None
        scores = list(map(get, results, repeat("score")))
        if not set(map(type, scores)) <= {int, float}:
            return None
        s = np.array(scores, np.float64)
        if not (np.isfinite(s).all() and (s >= 0).all()):
            return None
        boxes = [b for b in map(get, results, repeat("bbox"), repeat(_NO_BOX)) if b is not _NO_BOX]
        if iou_type == "bbox" and len(boxes) != len(results):
            return None
        if boxes:
            if not (set(map(type, boxes)) <= {list} and set(map(len, boxes)) == {4}
                    and set(map(type, itertools.chain.from_iterable(boxes))) <= {int, float}):
                return None
            b = np.array(boxes, np.float64)
            if not (np.isfinite(b).all() and (b[:, 2:] >= 0).all()):
                return None
        if iou_type == "keypoints":
            kps = list(map(get, results, repeat("keypoints")))
            if not (set(map(type, kps)) <= {list} and set(map(len, kps)) <= {3 * n_keypoints}):
                return None
            if not all_finite_numbers(kps):
                return None
    except (TypeError, OverflowError, ValueError):  # an unhashable id, a number numpy cannot hold
        return None
    return results, left_out


_NO_BOX = object()
MAX_CAP = 1_000_000


def parse_max_dets(value: str | Sequence[int] | None, gt: dict, iou_type: str, label: str = "--max-dets") -> list[int]:
    """'1,10,100' or 'auto' (the cap covers the most persons in one image) or None (defaults).
    Errors name the value as `label` (the CLI option, or an eval suite's `max_dets` key)."""
    default = [1, 10, 100] if iou_type == "bbox" else [20]
    if value is None:
        return default
    if isinstance(value, str) and value.strip() == "auto":
        per_image: dict[int, int] = {}
        for a in gt["annotations"]:  # the evaluated category only (prepare_gt), persons not don't-care
            if not a.get("iscrowd"):
                per_image[a["image_id"]] = per_image.get(a["image_id"], 0) + 1
        most = max(per_image.values(), default=0)
        return [*default[:-1], max(default[-1], most)]
    if isinstance(value, str):
        try:
            caps = [int(v) for v in value.split(",") if v.strip()]
        except ValueError:
            raise FlyposeError(f"{label} {value!r}: expected comma-separated integers or 'auto'") from None
    elif isinstance(value, (list, tuple)) and all(type(v) is int for v in value):
        caps = list(value)
    else:
        raise FlyposeError(f"{label} {value!r}: expected comma-separated integers, a list of them, or 'auto'")
    if not caps or any(c < 1 for c in caps):
        raise FlyposeError(f"{label} {value!r}: caps must be positive integers")
    if any(c > MAX_CAP for c in caps):  # the engine's counters are 32-bit; no image holds that many
        raise FlyposeError(f"{label} {value!r}: a cap must be at most {MAX_CAP:,}")
    if iou_type == "bbox" and len(caps) != 3:
        raise FlyposeError(f"{label} {value!r}: box evaluation takes three caps (AR is reported at each)")
    return sorted(caps)


def parse_area_ranges(value: str | dict | None, iou_type: str = "bbox") -> dict[str, tuple[float, float]]:
    """'coco' (default), 'tiny' (COCO plus TinyPerson's), or a YAML/JSON file {label: [min, max]} in px^2.

    For keypoints the COCO ranges are pycocotools' keypoint ones (no 'small': persons that small
    carry no keypoint stats, and each extra range costs a full pass of the engine).
    """
    ranges = dict(COCO_AREA_RANGES)
    if iou_type == "keypoints":
        del ranges["small"]
    if value in (None, "coco"):
        return ranges
    if value == "tiny":
        return {**ranges, **TINY_AREA_RANGES}
    data = value if isinstance(value, dict) else read_mapping_file(value)
    if not isinstance(data, dict):
        raise FlyposeError(f"{value}: area ranges must be a mapping label: [min_area, max_area] (px^2)")
    for label, rng in data.items():
        if (not isinstance(rng, list) or len(rng) != 2
                or not all(isinstance(v, (int, float)) or v in ("inf", None) for v in rng)):
            raise FlyposeError(f"{value}: range {label!r} must be [min_area, max_area] in px^2")
        lo, hi = (1e10 if v in ("inf", None) else float(v) for v in rng)
        if lo < 0 or hi <= lo:
            raise FlyposeError(f"{value}: range {label!r} must have 0 <= min < max")
        ranges[str(label)] = (lo, hi)
    return ranges


def parse_sigmas(value: str | Sequence[float] | None, n_keypoints: int) -> list[float]:
    """OKS sigmas: the COCO-17 values, a list, or a file holding a list or {keypoint name: sigma}."""
    if value is None:
        sigmas: Any = list(OKS_SIGMAS)
    elif isinstance(value, (str, Path)):
        sigmas = read_mapping_file(value)
        if isinstance(sigmas, dict):
            missing = [n for n in KEYPOINT_NAMES if n not in sigmas]
            if missing:
                raise FlyposeError(f"{value}: no sigma for {', '.join(missing)}")
            sigmas = [sigmas[n] for n in KEYPOINT_NAMES]
    else:
        sigmas = list(value)
    if not isinstance(sigmas, list) or len(sigmas) != n_keypoints:
        got = len(sigmas) if isinstance(sigmas, list) else type(sigmas).__name__
        raise FlyposeError(f"{value}: {n_keypoints} OKS sigmas needed (one per keypoint), got {got}")
    if not all(isinstance(s, (int, float)) and s > 0 for s in sigmas):
        raise FlyposeError(f"{value}: every sigma must be a positive number")
    return [float(s) for s in sigmas]


# ---------------------------------------------------------------- the engine


@dataclass
class EngineRun:
    """What the engine hands back: pycocotools' accumulate() arrays and the matches at IoU/OKS 0.5."""

    precision: np.ndarray        # [T, R, K, A, M]
    recall: np.ndarray           # [T, K, A, M]
    iou_thresholds: np.ndarray
    recall_thresholds: np.ndarray
    matches: dict[int, int]      # engine row (an index into _Loaded.dt_kept) -> GT annotation id


@dataclass
class _Loaded:
    """Ground truth and results inside the engine, plus the few columns the extras need.

    The Python dicts are not kept: on a dense keypoint set they are most of the memory.
    """

    coco_gt: Any
    coco_dt: Any
    images: list[dict]
    # annotation ids, one row per annotation. numpy, not a dict: the ids' int objects would pin
    # every arena of the freed ground-truth dicts, and the results parse needs that memory
    gt_ids: np.ndarray
    gt_image: np.ndarray
    gt_area: np.ndarray
    gt_crowd: np.ndarray
    gt_nkpt: np.ndarray
    dt_image: np.ndarray              # every result's image id, in input order
    dt_kept: np.ndarray               # input index of each result the engine holds (its id - 1)
    # pycocotools itself scores a ground truth with annotation id 0 (it reads match id 0 as 'no
    # match', hotcoco does not): then the dicts are kept for it
    reference_engine: bool = False
    gt_dict: dict | None = None
    dt_list: list | None = None

    def gt_rows(self, ids: np.ndarray) -> np.ndarray:
        """Rows of annotation ids (ids are unique: prepare_gt refuses duplicates)."""
        order = np.argsort(self.gt_ids, kind="stable")
        return order[np.searchsorted(self.gt_ids, ids, sorter=order)]

    def keypoints(self, gt_ids: np.ndarray, dt_rows: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """[n, k, 3] keypoints of these ground-truth ids and held results (rows of dt_kept), read
        back from the engine, which holds them as the files gave them (float64). Only matched
        pairs need them: a matrix of every annotation would be most of the load's time."""
        if self.reference_engine:
            wanted = set(gt_ids.tolist())
            by_id = {a["id"]: a for a in self.gt_dict["annotations"] if a["id"] in wanted}
            gt = [by_id[i] for i in gt_ids.tolist()]
            dt = [self.dt_list[i] for i in dt_rows.tolist()]
        else:
            gt = self.coco_gt.load_anns(gt_ids.tolist())
            dt = self.coco_dt.load_anns((dt_rows + 1).tolist())  # loadRes numbers the held results 1..N
        none = [0] * 3 * k
        return (_keypoint_matrix([a.get("keypoints") or none for a in gt], k),
                _keypoint_matrix([a["keypoints"] for a in dt], k))


def _load_gt(gt: dict, iou_type: str, k: int, source: str = "ground truth") -> _Loaded:
    """The ground truth into the engine and into columns (results come next, see _add_results);
    errors name `source` (the file)."""
    from hotcoco import COCO

    anns = gt["annotations"]
    n = len(anns)
    kp_lists = list(map(dict.get, anns, repeat("keypoints"))) if iou_type == "keypoints" else []
    if kp_lists and not set(map(len, filter(None, kp_lists))) <= {3 * k}:
        bad = next(a for a, kp in zip(anns, kp_lists) if kp and len(kp) != 3 * k)
        raise FlyposeError(f"{source}: ground truth annotation {bad.get('id')}: keypoints must be {3 * k} numbers; "
                           "run 'flypose-data validate' on the ground truth")
    # the engine needs only image ids (a size a plain COCO file leaves out, or gives as a float,
    # would stop its loader); a record it still refuses is named by the engine's own words
    engine_gt = {**gt, "images": [{"id": im["id"]} for im in gt["images"]]}
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            coco_gt = COCO(engine_gt)
    except (ValueError, TypeError) as exc:
        raise FlyposeError(f"{source}: the ground truth: {exc}; run 'flypose-data validate' on it") from None
    del engine_gt
    # columns through C-level map calls (a dense set has 150k annotations); prepare_gt filled in
    # area and iscrowd
    gt_ids = np.fromiter(map(itemgetter("id"), anns), np.int64, n)
    id_zero = bool((gt_ids == 0).any())
    return _Loaded(
        coco_gt=coco_gt, coco_dt=None, images=gt["images"], gt_ids=gt_ids,
        gt_image=np.fromiter(map(itemgetter("image_id"), anns), np.int64, n),
        gt_area=np.fromiter(map(itemgetter("area"), anns), np.float64, n),
        gt_crowd=np.fromiter(map(itemgetter("iscrowd"), anns), np.int8, n),
        gt_nkpt=np.fromiter(map(dict.get, anns, repeat("num_keypoints"), repeat(0)), np.int64, n),
        dt_image=np.zeros(0, np.int64), dt_kept=np.zeros(0, np.int64),
        reference_engine=id_zero, gt_dict=gt if id_zero else None)


def _capped(results: list[dict], image_ids: np.ndarray, cap: int) -> np.ndarray:
    """Input indices, in input order, of the results pycocotools evaluates: per image and category
    the `cap` highest scores, ties in input order (its stable sort, quirk 3). The rest never reach
    a match or a precision cell, so leaving them out of the engine changes no number."""
    n = len(results)
    categories = np.fromiter((r["category_id"] for r in results), np.int64, n)
    scores = np.fromiter((r["score"] for r in results), np.float64, n)
    order = np.lexsort((np.arange(n), -scores, categories, image_ids))
    img, cat = image_ids[order], categories[order]
    new_group = np.r_[True, (img[1:] != img[:-1]) | (cat[1:] != cat[:-1])] if n else np.zeros(0, bool)
    starts = np.flatnonzero(new_group)
    rank = np.arange(n) - np.repeat(starts, np.diff(np.r_[starts, n]))
    return np.sort(order[rank < cap])


def _add_results(loaded: _Loaded, results: list[dict], cap: int, warnings: list[str]) -> None:
    loaded.dt_image = np.fromiter((r["image_id"] for r in results), np.int64, len(results))
    loaded.dt_kept = _capped(results, loaded.dt_image, cap)
    if len(loaded.dt_kept) < len(results):
        warnings.append(f"{len(results) - len(loaded.dt_kept):,} result(s) past the per-image cap of {cap} were not "
                        "scored (pycocotools scores only each image's top maxDets[-1]); --max-dets auto sets the "
                        "cap to the most persons in one image")
        results = [results[i] for i in loaded.dt_kept.tolist()]
    if results:
        with contextlib.redirect_stdout(io.StringIO()):
            loaded.coco_dt = loaded.coco_gt.loadRes(results)
    if loaded.reference_engine:
        loaded.dt_list = results


def _engine_eval(loaded: _Loaded, iou_type: str, max_dets: list[int], area_ranges: dict[str, tuple[float, float]],
                 sigmas: list[float] | None, image_ids: list[int] | None):
    """An evaluated COCOeval with our parameters: hotcoco's (Rust, pycocotools-exact: see the parity
    suite), or pycocotools' own for a ground truth with annotation id 0 (see _Loaded)."""
    if loaded.reference_engine:
        import copy

        from pycocotools.coco import COCO
        from pycocotools.cocoeval import COCOeval

        with contextlib.redirect_stdout(io.StringIO()):
            coco_gt = COCO()
            coco_gt.dataset = copy.deepcopy(loaded.gt_dict)
            coco_gt.createIndex()
            coco_dt = coco_gt.loadRes(copy.deepcopy(loaded.dt_list))
            ev = COCOeval(coco_gt, coco_dt, iou_type)
    else:
        from hotcoco import COCOeval

        with contextlib.redirect_stdout(io.StringIO()):
            ev = COCOeval(loaded.coco_gt, loaded.coco_dt, iou_type)
    with contextlib.redirect_stdout(io.StringIO()):
        params = ev.params
        params.maxDets = list(max_dets)
        params.areaRng = [list(v) for v in area_ranges.values()]
        params.areaRngLbl = list(area_ranges)
        if sigmas is not None:
            params.kpt_oks_sigmas = np.asarray(sigmas) if loaded.reference_engine else list(sigmas)
        if image_ids is not None:
            params.imgIds = sorted(image_ids)
        ev.params = params
        ev.evaluate()
    return ev


def _diagnostics(ev, loaded: _Loaded, threshold: float) -> dict[str, Any]:
    """hotcoco's image_diagnostics keys (dt_status, dt_match, gt_status, gt_match, iou_thr) for
    area 'all' (the first range) and the last cap; from evalImgs when pycocotools ran."""
    if not loaded.reference_engine:
        return ev.image_diagnostics(iou_thr=threshold)
    t = int(np.argmin(np.abs(np.asarray(ev.params.iouThrs) - threshold)))
    out: dict[str, Any] = {"dt_status": {}, "dt_match": {}, "gt_status": {}, "gt_match": {},
                           "iou_thr": float(ev.params.iouThrs[t])}
    first_area, last_cap = list(ev.params.areaRng[0]), ev.params.maxDets[-1]
    for e in ev.evalImgs:
        if e is None or list(e["aRng"]) != first_area or e["maxDet"] != last_cap:
            continue
        for d, m, ig in zip(e["dtIds"], e["dtMatches"][t], e["dtIgnore"][t]):
            if ig:
                continue
            out["dt_status"][d] = "tp" if m > 0 else "fp"
            if m > 0:
                out["dt_match"][d] = int(m)
        for g, m, ig in zip(e["gtIds"], e["gtMatches"][t], e["gtIgnore"]):
            if ig:
                continue
            out["gt_status"][g] = "matched" if m > 0 else "fn"
            if m > 0:
                out["gt_match"][g] = int(m)
    return out


def _run_engine(loaded: _Loaded, iou_type: str, max_dets: list[int],
                area_ranges: dict[str, tuple[float, float]], sigmas: list[float] | None,
                image_ids: list[int] | None = None) -> EngineRun:
    """accumulate() over the engine's evaluate(), and for keypoints the matches at OKS 0.5."""
    ev = _engine_eval(loaded, iou_type, max_dets, area_ranges, sigmas, image_ids)
    with contextlib.redirect_stdout(io.StringIO()):
        ev.accumulate()
    matches: dict[int, int] = {}
    if iou_type == "keypoints":
        # pairs at threshold 0.5 (area 'all', last cap): the same as pycocotools' dtMatches[0]
        # (tests/test_evaluate.py checks), and far cheaper than converting eval_imgs
        for dt_id, gt_id in _diagnostics(ev, loaded, 0.5)["dt_match"].items():
            matches[int(dt_id) - 1] = int(gt_id)  # loadRes numbers the held results 1..N
    return EngineRun(np.asarray(ev.eval["precision"]), np.asarray(ev.eval["recall"]),
                     np.asarray(ev.params.iouThrs), np.asarray(ev.params.recThrs), matches)


def _mean_valid(s: np.ndarray) -> float:
    valid = s[s > -1]
    return float(np.mean(valid)) if valid.size else -1.0


def _summary(precision: np.ndarray, recall: np.ndarray, iou_thrs: np.ndarray, labels: list[str],
             max_dets: list[int], ap: bool, iou: float | None, area: str, cap: int) -> float:
    """pycocotools' _summarize on arrays [T,R,K,A,M] / [T,K,A,M]: -1 when the cap or label is absent."""
    if area not in labels or cap not in max_dets:
        return -1.0
    a, m = labels.index(area), max_dets.index(cap)
    s = precision if ap else recall
    if iou is not None:
        s = s[np.where(np.isclose(iou_thrs, iou))[0]]
    s = s[:, :, :, a, m] if ap else s[:, :, a, m]
    return _mean_valid(s)


def summarize(precision: np.ndarray, recall: np.ndarray, iou_thrs: np.ndarray, labels: list[str],
              max_dets: list[int], iou_type: str, reference: bool = False) -> list[float]:
    """The 12 box / 10 keypoint stats. `reference=True` reproduces pycocotools' fixed caps (quirk 6)."""
    def s(ap, iou=None, area="all", cap=None):
        return _summary(precision, recall, iou_thrs, labels, max_dets, ap, iou, area, cap)

    if iou_type == "bbox":
        last = max_dets[-1]
        first_ap_cap = 100 if reference else last
        mid = max_dets[2] if len(max_dets) > 2 else last
        return [s(1, cap=first_ap_cap), s(1, .5, cap=mid), s(1, .75, cap=mid), s(1, area="small", cap=mid),
                s(1, area="medium", cap=mid), s(1, area="large", cap=mid), s(0, cap=max_dets[0]),
                s(0, cap=max_dets[1] if len(max_dets) > 1 else last), s(0, cap=mid),
                s(0, area="small", cap=mid), s(0, area="medium", cap=mid), s(0, area="large", cap=mid)]
    cap = 20 if reference else max_dets[-1]
    return [s(1, cap=cap), s(1, .5, cap=cap), s(1, .75, cap=cap), s(1, area="medium", cap=cap),
            s(1, area="large", cap=cap), s(0, cap=cap), s(0, .5, cap=cap), s(0, .75, cap=cap),
            s(0, area="medium", cap=cap), s(0, area="large", cap=cap)]


def stat_names(iou_type: str, max_dets: list[int]) -> list[str]:
    if iou_type == "bbox":
        return [n.format(*max_dets) for n in BBOX_NAMES]
    return list(KPT_NAMES)


def _keypoint_matrix(lists: list[list], k: int) -> np.ndarray:
    """[n, k, 3] float64 from n flat keypoint lists of 3k numbers each."""
    return np.fromiter(itertools.chain.from_iterable(lists), np.float64, len(lists) * 3 * k).reshape(len(lists), k, 3)


def _per_keypoint(matches: dict[int, int], loaded: _Loaded, sigmas: list[float]) -> dict:
    """Mean OKS term per keypoint over pairs matched at OKS 0.5 (area all, last cap), GT v > 0."""
    k = len(sigmas)
    var = (2 * np.asarray(sigmas)) ** 2
    # the pairs in result order: the engine hands them over in a hash map's order, which changes
    # from run to run, and a float sum in another order differs in its last digit
    dt_idx = np.fromiter(matches.keys(), np.int64, len(matches))
    order = np.argsort(dt_idx)
    dt_idx = dt_idx[order]
    gt_idx = loaded.gt_rows(np.fromiter(matches.values(), np.int64, len(matches))[order])
    # matched to an ignored GT (quirk 1) is not a real pair
    real = (loaded.gt_crowd[gt_idx] == 0) & (loaded.gt_nkpt[gt_idx] > 0)
    dt_idx, gt_idx = dt_idx[real], gt_idx[real]
    gk, dk = loaded.keypoints(loaded.gt_ids[gt_idx], dt_idx, k)
    area = loaded.gt_area[gt_idx]
    vis = gk[:, :, 2] > 0
    e = ((dk[:, :, 0] - gk[:, :, 0]) ** 2 + (dk[:, :, 1] - gk[:, :, 1]) ** 2) / var / (area[:, None] + np.spacing(1)) / 2
    terms = np.where(vis, np.exp(-e), 0.0)
    sums, counts = terms.sum(0), vis.sum(0)
    names = list(KEYPOINT_NAMES) if k == len(KEYPOINT_NAMES) else [f"kp{i}" for i in range(k)]
    per = {names[i]: {"mean_oks": float(sums[i] / counts[i]) if counts[i] else None, "count": int(counts[i])}
           for i in range(k)}

    def group(idx):
        idx = [i for i in idx if i < k]
        n = int(counts[idx].sum())
        return {"mean_oks": float(sums[idx].sum() / n) if n else None, "count": n}

    return {"matched_pairs": int(real.sum()), "keypoints": per, "face": group(FACE_KEYPOINTS),
            "body": group(BODY_KEYPOINTS),
            "rule": "exp(-d^2 / (2 * area * (2*sigma)^2)) per labelled GT keypoint, pairs matched at OKS 0.5"}


@dataclass
class _Inputs:
    loaded: _Loaded
    caps: list[int]
    sigmas: list[float] | None
    warnings: list[str]
    category: dict | None
    about: dict[str, Any] | None = None


def _inputs(gt: Any, results: Any, iou_type: str, max_dets: Any, sigmas: Any, category: Any,
            max_dets_label: str = "--max-dets", results_name: str | None = None) -> _Inputs:
    """Ground truth and results checked, filtered to the category and loaded into the engine."""
    if iou_type not in ("bbox", "keypoints"):
        raise FlyposeError(f"--type {iou_type!r}: choose bbox or keypoints")
    gt_src = str(gt) if isinstance(gt, (str, Path)) else "ground truth"
    res_src = str(results) if isinstance(results, (str, Path)) else (results_name or "results")
    raw = _load(gt, "gt")
    from ..core.identity import identity

    about = identity(raw["images"], gt_src)  # every image of the file, before the category filter
    cat = select_category(raw, category, gt_src)
    all_cat_ids = {c["id"] for c in raw.get("categories") or [{"id": 1}]}
    gt_data, warnings = prepare_gt(raw, gt_src, owned=isinstance(gt, (str, Path)), category=cat, iou_type=iou_type)
    del raw
    if not gt_data["images"]:
        raise FlyposeError(f"{gt_src}: the ground truth has no images")
    n_kpts = len(gt_data["categories"][0].get("keypoints") or KEYPOINT_NAMES)
    caps = parse_max_dets(max_dets, gt_data, iou_type, max_dets_label)
    kpt_sigmas = parse_sigmas(sigmas, n_kpts) if iou_type == "keypoints" else None
    image_ids = {im["id"] for im in gt_data["images"]}
    # One side at a time in Python: the engine and a few columns keep what is needed afterwards,
    # so the ground truth's dicts are gone before the results' are read (most of the memory).
    loaded = _load_gt(gt_data, iou_type, n_kpts, gt_src)
    del gt_data
    dets = check_results(_load(results, "results"), image_ids, all_cat_ids, iou_type, n_kpts, res_src,
                         owned=isinstance(results, (str, Path)), keep=None if cat is None else {cat["id"]},
                         warnings=warnings)
    if not dets:
        warnings.append("the results list is empty: every stat is 0 (pycocotools would raise)"
                        + (_why_empty(Path(results)) if isinstance(results, (str, Path)) else ""))
    _add_results(loaded, dets, caps[-1], warnings)
    return _Inputs(loaded, caps, kpt_sigmas, warnings, cat, about)


def _why_empty(results: Path) -> str:
    """What `predict` recorded beside an empty results file (RESULTS.frames.json, when it is
    that file's own: its results_sha256) about the detections under its threshold, as the end
    of a warning; '' when it recorded nothing."""
    from ..core.identity import frames_file, frames_of

    try:
        record, own = frames_of(results)
    except (OSError, FlyposeError):
        return ""
    if own is not True:
        return ""
    below = record.get("below_threshold") or {}
    if not below.get("detections"):
        return ""
    return (f"; {frames_file(results).name}: predict kept none of {below['detections']} detection(s), all under its "
            f"--det-threshold, the highest scoring {below['highest_score']:.4f}")


@gc_paused()
def evaluate(gt: dict | str | Path, results: list | str | Path, iou_type: str = "bbox", *,
             max_dets: str | Sequence[int] | None = None, area_ranges: str | dict | None = None,
             sigmas: str | Sequence[float] | None = None, by: str | None = None,
             category: str | int | None = None, max_dets_label: str = "--max-dets") -> EvalResult:
    """Evaluate `results` against `gt` as pycocotools does (see the module notes for the extras).

    `category`: 'person' by name by default, a name or an id, or 'all' (pycocotools' mean over
    every category). `max_dets_label` names `max_dets` in errors (an eval suite's key)."""
    ranges = parse_area_ranges(area_ranges, iou_type)
    inp = _inputs(gt, results, iou_type, max_dets, sigmas, category, max_dets_label)
    loaded, caps, kpt_sigmas = inp.loaded, inp.caps, inp.sigmas
    result = _evaluate_once(loaded, iou_type, caps, ranges, kpt_sigmas, None, inp.warnings)
    result.category = "all" if inp.category is None else inp.category.get("name")
    result.about = inp.about
    if by:
        groups: dict[str, list[int]] = {}
        for im in loaded.images:
            groups.setdefault(str(im.get("attributes", {}).get(by, "?")), []).append(im["id"])
        for key in sorted(groups):
            sub = _evaluate_once(loaded, iou_type, caps, ranges, kpt_sigmas, groups[key], [])
            result.by_source[key] = {"images": len(groups[key]), "stats": sub.stats, "named": sub.named,
                                     "per_size": sub.per_size}
    return result


def _evaluate_once(loaded: _Loaded, iou_type: str, caps: list[int], ranges: dict[str, tuple[float, float]],
                   sigmas: list[float] | None, image_ids: list[int] | None, warnings: list[str]) -> EvalResult:
    labels = list(ranges)
    images = len(image_ids) if image_ids is not None else len(loaded.images)
    ids = np.asarray(sorted(image_ids), np.int64) if image_ids is not None else None
    has_dets = len(loaded.dt_image) > 0 if ids is None else bool(np.isin(loaded.dt_image, ids).any())
    counted = loaded.gt_image[loaded.gt_crowd == 0]
    with_persons = len(np.unique(counted if ids is None else counted[np.isin(counted, ids)]))
    if not has_dets:
        result = _empty_result(loaded, iou_type, caps, ranges, ids, images, warnings)
        result.images_with_persons = with_persons
        return result
    run = _run_engine(loaded, iou_type, caps, ranges, sigmas, image_ids)
    precision, recall, iou_thrs = run.precision, run.recall, run.iou_thresholds
    stats = summarize(precision, recall, iou_thrs, labels, caps, iou_type)
    reference = summarize(precision, recall, iou_thrs, labels, caps, iou_type, reference=True)
    last = caps[-1]
    per_size = {lbl: {"AP": _summary(precision, recall, iou_thrs, labels, caps, True, None, lbl, last),
                      "AP50": _summary(precision, recall, iou_thrs, labels, caps, True, .5, lbl, last),
                      "AR": _summary(precision, recall, iou_thrs, labels, caps, False, None, lbl, last)}
                for lbl in labels}
    result = EvalResult(iou_type=iou_type, stats=stats, named=dict(zip(stat_names(iou_type, caps), stats)),
                        max_dets=caps, area_ranges=ranges, images=images, per_size=per_size,
                        reference_stats=reference if reference != stats else None, warnings=warnings,
                        precision=precision[:, :, 0, :, :], iou_thresholds=iou_thrs,
                        recall_thresholds=run.recall_thresholds)
    if iou_type == "keypoints":
        result.per_keypoint = _per_keypoint(run.matches, loaded, sigmas)
    result.images_with_persons = with_persons
    return result


def _empty_result(loaded: _Loaded, iou_type: str, caps: list[int], ranges: dict[str, tuple[float, float]],
                  ids: np.ndarray | None, images: int, warnings: list[str]) -> EvalResult:
    """No detections: 0 where there is ground truth to find, -1 (pycocotools' 'no data') elsewhere."""
    real = loaded.gt_crowd == 0
    if ids is not None:
        real &= np.isin(loaded.gt_image, ids)
    if iou_type == "keypoints":
        real &= loaded.gt_nkpt > 0
    areas = loaded.gt_area[real]

    def value(label: str) -> float:
        lo, hi = ranges[label]
        return 0.0 if ((areas >= lo) & (areas <= hi)).any() else -1.0

    if iou_type == "bbox":
        labels = ["all"] * 3 + ["small", "medium", "large"] + ["all"] * 3 + ["small", "medium", "large"]
    else:
        labels = ["all"] * 3 + ["medium", "large"] + ["all"] * 3 + ["medium", "large"]
    stats = [value(lbl) for lbl in labels]
    per_size = {lbl: {"AP": value(lbl), "AP50": value(lbl), "AR": value(lbl)} for lbl in ranges}
    return EvalResult(iou_type=iou_type, stats=stats, named=dict(zip(stat_names(iou_type, caps), stats)),
                      max_dets=caps, area_ranges=ranges, images=images, warnings=warnings, per_size=per_size)


# ---------------------------------------------------------------- presentation


def results_type(results: list) -> str:
    """'keypoints' when the first result has keypoints, else 'bbox' (the first result decides, as
    in pycocotools' loadRes)."""
    first = results[0] if results else None
    return "keypoints" if isinstance(first, dict) and "keypoints" in first else "bbox"


@dataclass
class Matching:
    """Which result matched which ground truth at one IoU/OKS threshold, as pycocotools matches
    (area 'all', the last cap): hotcoco's image diagnostics over its pycocotools-exact evaluate().

    `result_status[i]` is 'tp', 'fp' or 'ignored' (matched a don't-care region, or past the cap of
    its image: pycocotools counts it neither way); `result_match[i]` the matched GT annotation id.
    `gt_status[ann_id]` is 'tp', 'fn' or 'ignored' (don't-care, or a pose GT without a labelled
    keypoint); `gt_match[ann_id]` the matched result's index. Indices follow the results' order.
    """

    iou_type: str
    threshold: float
    max_dets: list[int]
    result_status: list[str]
    result_match: list[int | None]
    gt_status: dict[int, str]
    gt_match: dict[int, int | None]

    def counts(self) -> dict[str, int]:
        tp = sum(1 for s in self.result_status if s == "tp")
        return {"tp": tp, "fp": sum(1 for s in self.result_status if s == "fp"),
                "fn": sum(1 for s in self.gt_status.values() if s == "fn")}


@gc_paused()
def match(gt: dict | str | Path, results: list | str | Path, iou_type: str = "bbox", *,
          threshold: float = 0.5, max_dets: str | Sequence[int] | None = "auto",
          sigmas: str | Sequence[float] | None = None, category: str | int | None = None,
          results_name: str | None = None) -> Matching:
    """Match `results` to `gt` at `threshold` (IoU for boxes, OKS for keypoints). `results_name`
    (the file a results list was read from) names it in errors."""
    inp = _inputs(gt, results, iou_type, max_dets, sigmas, category, results_name=results_name)
    loaded = inp.loaded
    gt_ids = loaded.gt_ids.tolist()
    n_dets = len(loaded.dt_image)
    status, matched = ["ignored"] * n_dets, [None] * n_dets
    gt_status: dict[int, str] = {i: "ignored" for i in gt_ids}
    gt_match: dict[int, int | None] = {i: None for i in gt_ids}
    if n_dets:
        ev = _engine_eval(loaded, iou_type, inp.caps, {"all": (0.0, 1e10)}, inp.sigmas, None)
        diag = _diagnostics(ev, loaded, threshold)
        threshold = diag["iou_thr"]
        index = loaded.dt_kept.tolist()  # the engine numbers the held results 1..N
        for dt_id, st in diag["dt_status"].items():
            status[index[int(dt_id) - 1]] = st
        for dt_id, gt_id in diag["dt_match"].items():
            matched[index[int(dt_id) - 1]] = int(gt_id)
        for gt_id, st in diag["gt_status"].items():
            gt_status[int(gt_id)] = "tp" if st == "matched" else st
        for gt_id, dt_id in diag["gt_match"].items():
            gt_match[int(gt_id)] = index[int(dt_id) - 1]
    else:  # nothing to match: every GT the engine would count is missed
        real = (loaded.gt_crowd == 0) & ((loaded.gt_nkpt > 0) if iou_type == "keypoints" else True)
        for gt_id, r in zip(gt_ids, real.tolist()):
            if r:
                gt_status[gt_id] = "fn"
    return Matching(iou_type=iou_type, threshold=float(threshold), max_dets=inp.caps,
                    result_status=status, result_match=matched, gt_status=gt_status, gt_match=gt_match)


def format_summary(result: EvalResult) -> str:
    of = f" of {result.category!r}" if result.category and result.category != "all" else (
        " of every category (mean)" if result.category == "all" else "")
    lines = [f"{result.iou_type} evaluation{of} on {result.images} images, maxDets {result.max_dets}"]
    for name, value in result.named.items():
        lines.append(f"  {name:<12} {value:7.4f}")
    if result.reference_stats is not None:
        lines.append("  (pycocotools' summarize would print: "
                     + ", ".join(f"{v:.4f}" for v in result.reference_stats) + ")")
    extra = [lbl for lbl in result.per_size if lbl not in ("all", "small", "medium", "large")]
    if extra:
        lines.append("  per size (AP / AP50 / AR):")
        for lbl in extra:
            p = result.per_size[lbl]
            lines.append(f"    {lbl:<12} {p['AP']:7.4f} {p['AP50']:7.4f} {p['AR']:7.4f}")
    if result.per_keypoint:
        pk = result.per_keypoint
        lines.append(f"  per keypoint mean OKS over {pk['matched_pairs']} matched pairs:")
        for name, v in pk["keypoints"].items():
            val = "   -   " if v["mean_oks"] is None else f"{v['mean_oks']:7.4f}"
            lines.append(f"    {name:<15} {val}  (n={v['count']})")
        for g in ("face", "body"):
            v = pk[g]
            lines.append(f"    {g.upper():<15} {'   -   ' if v['mean_oks'] is None else format(v['mean_oks'], '7.4f')}")
    for key, sub in result.by_source.items():
        lines.append(f"  [{key}] {sub['images']} images: AP {sub['stats'][0]:.4f}  AP50 {sub['stats'][1]:.4f}")
    for w in result.warnings:
        lines.append(f"  warning: {w}")
    return "\n".join(lines)


def plot_pr(result: EvalResult, path: str | Path, title: str | None = None) -> Path:
    """Precision-recall curves (area all, last cap) at IoU/OKS 0.5, 0.75 and the 0.5:0.95 mean, as PNG."""
    from ..drawing.render import new_figure, write_figure

    if result.precision is None:
        raise FlyposeError("no precision-recall data to plot (the results list was empty)")
    p = result.precision[:, :, 0, -1]  # [T, R]: area 'all' (first label), last cap
    r = result.recall_thresholds
    fig, ax = new_figure((5, 4))
    for t, label in ((0.5, "0.50"), (0.75, "0.75")):
        i = int(np.where(np.isclose(result.iou_thresholds, t))[0][0])
        ax.plot(r, np.where(p[i] > -1, p[i], np.nan), label=f"{'IoU' if result.iou_type == 'bbox' else 'OKS'} {label}")
    mean = np.where((p > -1).all(0), p.mean(0), np.nan)
    ax.plot(r, mean, label="mean 0.50:0.95", linestyle="--")
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_title(title or f"{result.iou_type} PR (AP {result.stats[0]:.3f})")
    ax.legend()
    fig.tight_layout()
    return write_figure(fig, path)
