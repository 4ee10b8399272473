"""pycocotools' own TP/FP/FN at one threshold (area 'all', the last cap): the reference that
`evaluate.match` and the FiftyOne eval tags are checked against."""

from __future__ import annotations

import contextlib
import copy
import io

import numpy as np
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval


def pycocotools_matching(gt: dict, results: list[dict], iou_type: str, max_dets: list[int],
                         threshold: float = 0.5) -> dict[str, int]:
    with contextlib.redirect_stdout(io.StringIO()):
        coco = COCO()
        coco.dataset = copy.deepcopy(gt)
        coco.createIndex()
        dt = coco.loadRes(copy.deepcopy(results))
        ev = COCOeval(coco, dt, iou_type)
        ev.params.maxDets = list(max_dets)
        ev.params.areaRng = [[0, 1e10]]
        ev.params.areaRngLbl = ["all"]
        ev.evaluate()
    t = int(np.argmin(np.abs(ev.params.iouThrs - threshold)))
    tp = fp = fn = 0
    for e in ev.evalImgs:
        if e is None:
            continue
        dm, di = np.asarray(e["dtMatches"])[t], np.asarray(e["dtIgnore"])[t].astype(bool)
        gm, gi = np.asarray(e["gtMatches"])[t], np.asarray(e["gtIgnore"]).astype(bool)
        tp += int(((dm > 0) & ~di).sum())
        fp += int(((dm == 0) & ~di).sum())
        fn += int(((gm == 0) & ~gi).sum())
    return {"tp": tp, "fp": fp, "fn": fn}
