"""`predict --convention flypose-reference`: the post-processing, crop and decode of the authors'
own inference code (farooqhassaan/FlyPose, model/src/flypose/inference.py, read at its public
state), so the released ONNX files give here what they give there.

Where it differs from the default (`udp`, the convention pose training here and mmpose's ViTPose
training use):
- boxes are float32, clipped to [0, w - 1] x [0, h - 1] (here: [0, w] x [0, h]); a box wholly
  outside the image becomes a zero-area box on the border and is kept and posed (here: dropped);
- NMS visits boxes in `argsort()[::-1]` order (ties: the later index first; here a stable sort),
  keeps a box when IoU <= the threshold, areas with max(0, .) and 1e-6 in the denominator;
- the crop: centre of the box, its size times the padding (at least 1 px a side), one scale
  min(192 / w, 256 / h), the centre mapped to (96, 128) (here: UDP's (w - 1) / 2 pixel grid);
- the decode: the heatmap argmax, moved 0.25 heatmap px towards the higher neighbour where both
  neighbours exist, times 4 (input / heatmap size, here UDP's (input - 1) / (heatmap - 1)), back
  through the inverse warp; the score is the heatmap at the rounded refined peak.
All in float32, as there.
"""

from __future__ import annotations

import numpy as np

CONVENTIONS = ("udp", "flypose-reference")


def postprocess_boxes(xyxy: np.ndarray, scores: np.ndarray, width: int, height: int,
                      iou: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Clip to the last pixel and NMS as the reference does; boxes (xyxy, float32) and scores kept."""
    boxes = np.asarray(xyxy, np.float32).reshape(-1, 4).copy()
    scores = np.asarray(scores, np.float32).reshape(-1)
    if not len(boxes):
        return boxes, scores
    boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], 0, width - 1)
    boxes[:, [1, 3]] = np.clip(boxes[:, [1, 3]], 0, height - 1)
    if iou is None:
        order = scores.argsort()[::-1]
        return boxes[order], scores[order]
    keep = nms(boxes, scores, iou)
    return boxes[keep], scores[keep]


def nms(boxes: np.ndarray, scores: np.ndarray, iou_thr: float) -> np.ndarray:
    """Greedy NMS in the reference's visiting order and overlap rule (see the module notes)."""
    x1, y1, x2, y2 = boxes.T
    areas = np.maximum(0.0, x2 - x1) * np.maximum(0.0, y2 - y1)
    order = scores.argsort()[::-1]
    keep: list[int] = []
    while order.size:
        top, rest = int(order[0]), order[1:]
        keep.append(top)
        w = np.maximum(0.0, np.minimum(x2[top], x2[rest]) - np.maximum(x1[top], x1[rest]))
        h = np.maximum(0.0, np.minimum(y2[top], y2[rest]) - np.maximum(y1[top], y1[rest]))
        inter = w * h
        order = rest[inter / (areas[top] + areas[rest] - inter + 1e-6) <= iou_thr]
    return np.asarray(keep, np.int64)


def crop_matrix(box_xyxy: np.ndarray, padding: float, input_size: tuple[int, int] = (192, 256)) -> np.ndarray:
    """The reference's 2x3 warp (float32) from the frame to the (w, h) = input_size crop."""
    x1, y1, x2, y2 = np.asarray(box_xyxy, np.float32)
    cx, cy = np.float32((x1 + x2) * 0.5), np.float32((y1 + y2) * 0.5)
    w = max(np.float32((x2 - x1) * padding), np.float32(1.0))
    h = max(np.float32((y2 - y1) * padding), np.float32(1.0))
    in_w, in_h = input_size
    s = min(in_w / w, in_h / h)
    return np.array([[s, 0.0, in_w * 0.5 - s * cx], [0.0, s, in_h * 0.5 - s * cy]], np.float32)


def decode(heatmaps: np.ndarray, inverse: np.ndarray, input_size: tuple[int, int] = (192, 256)) -> np.ndarray:
    """(17, hm_h, hm_w) heatmaps of one crop -> (17, 3) x, y (frame px) and score, float32."""
    k, hm_h, hm_w = heatmaps.shape
    sx, sy = input_size[0] / hm_w, input_size[1] / hm_h
    out = np.empty((k, 3), np.float32)
    for j in range(k):
        hm = heatmaps[j]
        flat = int(hm.argmax())
        y, x = float(flat // hm_w), float(flat % hm_w)
        ix, iy = int(x), int(y)
        if 1 <= ix < hm_w - 1 and 1 <= iy < hm_h - 1:
            x += 0.25 * np.sign(hm[iy, ix + 1] - hm[iy, ix - 1])
            y += 0.25 * np.sign(hm[iy + 1, ix] - hm[iy - 1, ix])
        px, py = x * sx, y * sy
        out[j, 0] = inverse[0, 0] * px + inverse[0, 1] * py + inverse[0, 2]
        out[j, 1] = inverse[1, 0] * px + inverse[1, 1] * py + inverse[1, 2]
        out[j, 2] = hm[int(np.clip(round(y), 0, hm_h - 1)), int(np.clip(round(x), 0, hm_w - 1))]
    return out
