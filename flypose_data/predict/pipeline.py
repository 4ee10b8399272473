"""Frames in, COCO results out: detector, then every person's crop in one batch through the pose
model, on an image, a folder, a COCO file or built set, a video file or a stream URL.

Sources and ids: a COCO file or built set keeps its image ids; an image or a folder (sorted by
name) is numbered 1..N; a video or stream numbers its frames 1..N, and a sidecar
(`RESULTS.frames.json`) lists each frame's id, timestamp and file name (or frame index) so
`eval` and `render` can read the results. Results are in frame order, boxes by descending score.
"""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from ..utils.errors import FlyposeError
from ..utils.images import decode_image

IMAGE_EXTS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_EXTS = (".mp4", ".avi", ".mov", ".mkv", ".mpg", ".mpeg", ".m4v", ".webm")
STREAM_PREFIXES = ("rtsp://", "rtsps://", "http://", "https://", "udp://", "tcp://", "rtmp://")


@dataclass
class Frame:
    id: int
    image: np.ndarray            # BGR, as OpenCV reads it
    name: str
    timestamp_ms: float | None = None
    boxes: list[list[float]] | None = None   # ground-truth person boxes (xywh) of a COCO source
    error: str | None = None                 # why `image` could not be read (a frame of a folder or set)


@dataclass
class Prediction:
    results: list[dict]
    frames: list[dict]
    dropped_frames: int = 0
    seconds: float = 0.0
    kind: str = "bbox"
    meta: dict[str, Any] = field(default_factory=dict)   # a COCO source's set identity (core.identity)
    # the detector's outputs under --det-threshold: how many, and the highest score among them
    below_threshold: dict[str, Any] = field(default_factory=lambda: {"detections": 0, "highest_score": None})

    def nothing_kept_line(self, det_threshold: float) -> str | None:
        """One line when the detector ran and no detection reached the threshold, else None."""
        below = self.below_threshold
        if self.results or not below["detections"]:
            return None
        frames = sum(1 for f in self.frames if "error" not in f)
        return (f"no detection scored {det_threshold:g} or more (--det-threshold): {below['detections']} fell below it "
                f"in {frames} frame(s), the highest scoring {below['highest_score']:.4f}; lower --det-threshold to "
                "keep them")


def is_stream(source: str) -> bool:
    return source.lower().startswith(STREAM_PREFIXES)


def frames_of(source: str | Path, *, images_root: str | Path | None = None, max_frames: int | None = None,
              with_boxes: bool = False, dropped: list[int] | None = None,
              about: dict[str, Any] | None = None) -> Iterator[Frame]:
    """The frames of `source` (see the module notes for what each kind gives). For a COCO source,
    `about` gets the set's identity (core.identity), from the load the frames come from."""
    text = str(source)
    if is_stream(text) or Path(text).suffix.lower() in VIDEO_EXTS:
        yield from _video(text, max_frames, dropped)
        return
    path = Path(text)
    if not path.exists():
        raise FlyposeError(f"{path}: no such file or folder (an image, a folder of images, a COCO file, a video, or "
                           "an rtsp:// or http:// stream)")
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_EXTS)
        if not files:
            raise FlyposeError(f"{path}: no images ({', '.join(IMAGE_EXTS)}) in this folder")
        for i, f in enumerate(files[:max_frames] if max_frames else files, start=1):
            try:
                yield Frame(i, decode_image(f), f.name)
            except FlyposeError as exc:  # one bad file among many: listed, the others predicted
                yield Frame(i, None, f.name, error=str(exc))
        return
    if path.suffix.lower() in IMAGE_EXTS:
        yield Frame(1, decode_image(path), path.name)
        return
    if path.suffix.lower() == ".json":
        from ..core.built_set import load_with_images, read_image

        persons, images = load_with_images(path, images_root)
        if about is not None:
            from ..core.identity import KEY, identity

            about[KEY] = identity(persons.image_records, source)
        rows = persons.by_image()
        for n, im in enumerate(persons.image_records):
            if max_frames and n >= max_frames:
                return
            boxes = None
            if with_boxes:
                boxes = [persons.annotation_records[r]["bbox"] for r in rows[im["id"]].tolist()
                         if not persons.annotation_records[r].get("iscrowd")]
            try:
                yield Frame(im["id"], read_image(images, im["file_name"]), im["file_name"], boxes=boxes)
            except FlyposeError as exc:
                yield Frame(im["id"], None, im["file_name"], boxes=boxes, error=str(exc))
        return
    raise FlyposeError(f"{path}: not an image ({', '.join(IMAGE_EXTS)}), a video ({', '.join(VIDEO_EXTS)}), a COCO "
                       ".json or a folder")


def _video(source: str, max_frames: int | None, dropped: list[int] | None = None) -> Iterator[Frame]:
    """A file's every frame; a stream's latest frame each time one is asked for (a reader thread
    keeps up with the stream, and the frames it replaced unprocessed are counted in `dropped`)."""
    import cv2

    cap = cv2.VideoCapture(source)
    if not cap.isOpened():
        raise FlyposeError(f"{source}: could not open it as a video or stream (check the path or URL, and that "
                           "the camera or server is up)")
    try:
        frames = _latest_frames(cap, dropped) if is_stream(source) else _all_frames(cap)
        for n, (img, ms) in enumerate(frames, start=1):
            if max_frames is not None and n > max_frames:
                break
            yield Frame(n, img, f"frame {n}", timestamp_ms=ms)
    finally:
        cap.release()


def _all_frames(cap) -> Iterator[tuple[np.ndarray, float]]:
    import cv2

    while True:
        ok, img = cap.read()
        if not ok:
            return
        yield img, float(cap.get(cv2.CAP_PROP_POS_MSEC))


def _latest_frames(cap, dropped: list[int] | None) -> Iterator[tuple[np.ndarray, float]]:
    import threading

    import cv2

    slot: dict[str, Any] = {"frame": None, "done": False}
    ready = threading.Condition()

    def read() -> None:
        while True:
            ok, img = cap.read()
            with ready:
                if not ok:
                    slot["done"] = True
                    ready.notify()
                    return
                if slot["frame"] is not None and dropped is not None:
                    dropped[0] += 1  # the pipeline is behind: this frame is replaced unprocessed
                slot["frame"] = (img, float(cap.get(cv2.CAP_PROP_POS_MSEC)))
                ready.notify()

    threading.Thread(target=read, daemon=True).start()
    while True:
        with ready:
            ready.wait_for(lambda: slot["frame"] is not None or slot["done"])
            if slot["frame"] is None:
                return
            frame, slot["frame"] = slot["frame"], None
        yield frame


def read_ahead(frames: Iterator[Frame], depth: int = 2) -> Iterator[Frame]:
    """`frames`, read and decoded up to `depth` frames ahead in a thread (OpenCV's decode lets go
    of the GIL, so it overlaps the models' runs). An error in the reader is raised here, in order;
    leaving early stops the reader and closes `frames`."""
    import queue
    import threading

    q: queue.Queue = queue.Queue(depth)
    stop = threading.Event()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for frame in frames:
                if not put(("frame", frame)):
                    return
            put(("end", None))
        except BaseException as exc:  # handed to the consumer, raised there
            put(("error", exc))
        finally:
            frames.close()

    reader = threading.Thread(target=work, name="flypose-read-ahead", daemon=True)
    reader.start()
    try:
        while True:
            kind, item = q.get()
            if kind == "end":
                return
            if kind == "error":
                raise item
            yield item
    finally:
        stop.set()
        reader.join()


def nms(boxes_xyxy: np.ndarray, scores: np.ndarray, iou: float) -> np.ndarray:
    """Indices kept by greedy NMS at `iou` (the reference post-processing's 0.3), by score."""
    from ..core.geometry import iou_matrix

    order = np.argsort(-scores, kind="stable")
    if not len(order):
        return order
    xywh = np.column_stack([boxes_xyxy[:, :2], boxes_xyxy[:, 2:] - boxes_xyxy[:, :2]])
    ious = iou_matrix(xywh[order].tolist(), xywh[order].tolist())
    alive = np.ones(len(order), bool)
    keep = []
    for i in range(len(order)):
        if alive[i]:
            keep.append(order[i])
            alive &= ious[i] <= iou
    return np.asarray(keep, np.int64)


def predict(source: str | Path, detector=None, pose=None, *, images_root: str | Path | None = None,
            det_threshold: float = 0.7, nms_iou: float | None = 0.3, kpt_threshold: float = 0.2,
            max_frames: int | None = None, render: str | Path | None = None, convention: str = "udp",
            prefetch: bool = True) -> Prediction:
    """Run the pipeline. `detector` alone gives box results; `pose` alone needs a COCO source
    (its ground-truth boxes, score 1); both give keypoint results with person scores (the box
    score times the mean keypoint score above `kpt_threshold`). `prefetch=False` reads each
    frame only when the one before is done (the results are the same)."""
    if detector is None and pose is None:
        raise FlyposeError("give --detector, --pose, or both")
    if detector is None and not str(source).lower().endswith(".json"):
        raise FlyposeError(f"{source}: --pose alone needs a COCO file or built set (it uses the ground-truth boxes); "
                           "give --detector too")
    results: list[dict] = []
    frames: list[dict] = []
    writer = _Renderer(render, str(source)) if render else None
    stop = {"now": False}
    previous = signal.signal(signal.SIGINT, lambda *_: stop.update(now=True)) if is_stream(str(source)) else None
    dropped = [0]
    below: dict[str, Any] = {"detections": 0, "highest_score": None}
    about: dict[str, Any] = {}
    t0 = time.perf_counter()
    try:
        frames_in = frames_of(source, images_root=images_root, max_frames=max_frames, with_boxes=detector is None,
                              dropped=dropped, about=about)
        # a stream already reads in a thread of its own (the latest frame); anything else is read
        # and decoded one frame ahead, while the models run on the one before
        for frame in (frames_in if is_stream(str(source)) or not prefetch else read_ahead(frames_in)):
            if frame.error is not None:
                frames.append({"id": frame.id, "file_name": frame.name, "error": frame.error})
                continue
            h, w = frame.image.shape[:2]
            if detector is not None:
                boxes, scores = _detections(detector, frame.image, det_threshold, nms_iou, convention, below)
            else:
                boxes = np.asarray(frame.boxes or [], np.float64).reshape(-1, 4)
                scores = np.ones(len(boxes))
            kps = pose(frame.image, boxes) if pose is not None else None
            frame_results = _frame_results(frame.id, boxes, scores, kps, kpt_threshold)
            results += frame_results
            frames.append({"id": frame.id, "file_name": frame.name, "width": w, "height": h,
                           **({"timestamp_ms": frame.timestamp_ms} if frame.timestamp_ms is not None else {})})
            if writer is not None:
                writer.add(frame, frame_results)
            if stop["now"]:
                break
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
        if writer is not None:
            writer.close()
    bad = [f for f in frames if "error" in f]
    if frames and len(bad) == len(frames):
        raise FlyposeError(f"{source}: no frame could be read ({len(bad)} bad: "
                           + "; ".join(f["error"] for f in bad[:5]) + ("; ..." if len(bad) > 5 else "") + ")")
    return Prediction(results, frames, dropped_frames=dropped[0], seconds=time.perf_counter() - t0,
                      kind="keypoints" if pose else "bbox", meta=about, below_threshold=below)


def _detections(detector, image: np.ndarray, det_threshold: float, nms_iou: float | None,
                convention: str, below: dict[str, Any] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The detector's person boxes (xywh) and scores after the threshold, clipping and NMS, best
    first; `below` counts those under the threshold and keeps the highest of their scores."""
    h, w = image.shape[:2]
    xyxy, scores = detector(image)
    keep = scores >= det_threshold
    if below is not None and not keep.all():
        below["detections"] += int((~keep).sum())
        best = float(scores[~keep].max())
        below["highest_score"] = best if below["highest_score"] is None else max(below["highest_score"], best)
    xyxy, scores = xyxy[keep], scores[keep]
    if convention == "flypose-reference":  # the authors' clipping, NMS order, and boxes outside kept
        from .reference import postprocess_boxes

        ref_xyxy, ref_scores = postprocess_boxes(xyxy, scores, w, h, nms_iou)
        xyxy, scores = ref_xyxy.astype(np.float64), ref_scores.astype(np.float64)
    else:
        xyxy = np.column_stack([np.clip(xyxy[:, [0, 2]], 0, w), np.clip(xyxy[:, [1, 3]], 0, h)])[:, [0, 2, 1, 3]] \
            if len(xyxy) else xyxy.reshape(0, 4)
        valid = (xyxy[:, 2] > xyxy[:, 0]) & (xyxy[:, 3] > xyxy[:, 1]) if len(xyxy) else np.zeros(0, bool)
        xyxy, scores = xyxy[valid], scores[valid]
        order = nms(xyxy, scores, nms_iou) if nms_iou is not None else np.argsort(-scores, kind="stable")
        xyxy, scores = xyxy[order], scores[order]
    boxes = np.column_stack([xyxy[:, :2], xyxy[:, 2:] - xyxy[:, :2]]) if len(xyxy) else np.zeros((0, 4))
    return boxes, scores


def _frame_results(image_id: int, boxes: np.ndarray, scores: np.ndarray, kps: np.ndarray | None,
                   kpt_threshold: float) -> list[dict]:
    out = []
    for i in range(len(boxes)):
        r: dict[str, Any] = {"image_id": int(image_id), "category_id": 1,
                             "bbox": [round(float(v), 2) for v in boxes[i]], "score": round(float(scores[i]), 6)}
        if kps is not None:
            k = kps[i]
            confident = k[:, 2][k[:, 2] > kpt_threshold]
            r["keypoints"] = [round(float(v), 3) for v in k.ravel()]
            r["score"] = round(float(scores[i]) * (float(confident.mean()) if len(confident) else 0.0), 6)
        out.append(r)
    return out


class _Renderer:
    """Overlays: one PNG per frame in a folder, or an annotated video when the source is one."""

    def __init__(self, out: str | Path, source: str):
        self.out = Path(out)
        self.video = is_stream(source) or Path(source).suffix.lower() in VIDEO_EXTS
        self.writer = None
        if not self.video:
            self.out.mkdir(parents=True, exist_ok=True)

    def add(self, frame: Frame, results: list[dict]) -> None:
        import cv2

        from ..drawing.render import draw_annotations

        anns = [{"bbox": r["bbox"], "iscrowd": 0, **({"keypoints": [v if (j % 3) != 2 else (2 if v > 0.2 else 0)
                                                                    for j, v in enumerate(r["keypoints"])]}
                                                    if "keypoints" in r else {})} for r in results]
        img = draw_annotations(frame.image, anns)
        if self.video:
            if self.writer is None:
                self.out.parent.mkdir(parents=True, exist_ok=True)
                h, w = img.shape[:2]
                self.writer = cv2.VideoWriter(str(self.out), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (w, h))
            self.writer.write(img)
        else:
            from ..utils.io import atomic_write_bytes

            ok, buf = cv2.imencode(".png", img)
            atomic_write_bytes(self.out / f"{frame.id:06d}.png", buf.tobytes())

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()
