"""Drawing: boxes, don't-care regions and skeletons on images, and image grids, as PNG."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .io import atomic_write_bytes
from .keypoints import NUM_KEYPOINTS, SKELETON

PERSON = (60, 220, 60)      # BGR
DONT_CARE = (40, 160, 255)
LEFT, RIGHT, MIDDLE = (255, 160, 40), (60, 60, 255), (230, 230, 230)


def _side(k: int) -> tuple[int, int, int]:
    return MIDDLE if k == 0 else (LEFT if k % 2 == 1 else RIGHT)  # COCO: odd = left, even = right


def draw_annotations(image: np.ndarray, annotations: list[dict], thickness: int = 1) -> np.ndarray:
    """A copy of `image` (BGR or grey) with boxes, crowd regions (orange) and skeletons drawn.

    Keypoints: filled dot = visible (v=2), ring = labelled but occluded (v=1); left side blue,
    right side red, so swapped sides are easy to see.
    """
    img = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 or image.shape[2] == 1 else image.copy()
    for a in annotations:
        x, y, w, h = a["bbox"]
        color = DONT_CARE if a.get("iscrowd") else PERSON
        cv2.rectangle(img, (int(round(x)), int(round(y))), (int(round(x + w)), int(round(y + h))), color, thickness)
        kps = a.get("keypoints")
        if not kps:
            continue
        kp = np.asarray(kps, float).reshape(NUM_KEYPOINTS, 3)
        for i, j in SKELETON:
            p, q = kp[i - 1], kp[j - 1]
            if p[2] > 0 and q[2] > 0:
                cv2.line(img, (int(round(p[0])), int(round(p[1]))), (int(round(q[0])), int(round(q[1]))),
                         _side(i - 1) if (i - 1) % 2 == (j - 1) % 2 and i > 1 else MIDDLE, thickness, cv2.LINE_AA)
        for k, (px, py, v) in enumerate(kp):
            if v > 0:
                cv2.circle(img, (int(round(px)), int(round(py))), 2, _side(k), -1 if v == 2 else 1, cv2.LINE_AA)
    return img


def fit_tile(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Letterbox `image` into a (w, h) tile, aspect kept."""
    tw, th = size
    h, w = image.shape[:2]
    s = min(tw / w, th / h)
    resized = cv2.resize(image, (max(1, int(round(w * s))), max(1, int(round(h * s)))), interpolation=cv2.INTER_AREA)
    if resized.ndim == 2:
        resized = cv2.cvtColor(resized, cv2.COLOR_GRAY2BGR)
    tile = np.full((th, tw, 3), 32, np.uint8)
    y0, x0 = (th - resized.shape[0]) // 2, (tw - resized.shape[1]) // 2
    tile[y0:y0 + resized.shape[0], x0:x0 + resized.shape[1]] = resized
    return tile


def grid(tiles: list[np.ndarray], columns: int, gap: int = 4) -> np.ndarray:
    """Tiles of one size in rows of `columns`."""
    if not tiles:
        raise ValueError("no tiles to lay out")
    th, tw = tiles[0].shape[:2]
    columns = min(columns, len(tiles))
    rows = (len(tiles) + columns - 1) // columns
    out = np.full((rows * th + (rows + 1) * gap, columns * tw + (columns + 1) * gap, 3), 16, np.uint8)
    for n, t in enumerate(tiles):
        r, c = divmod(n, columns)
        y, x = gap + r * (th + gap), gap + c * (tw + gap)
        out[y:y + th, x:x + tw] = t
    return out


def label(tile: np.ndarray, text: str) -> np.ndarray:
    out = tile.copy()
    cv2.putText(out, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def write_png(path: str | Path, image: np.ndarray) -> Path:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise ValueError(f"could not encode {path} as PNG")
    return atomic_write_bytes(path, buf.tobytes())


def new_figure(figsize: tuple[float, float]):
    """A matplotlib figure and axes on the Agg backend (no screen here or in CI)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=figsize, dpi=100)


def write_figure(fig, path: str | Path) -> Path:
    """PNG bytes without a software stamp (same data, same bytes), written atomically; closes `fig`."""
    import io

    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
