"""Label Studio's ML backend protocol over `predict`'s pipeline (`annotate serve`).

Label Studio asks a backend for pre-labels as an annotator opens a task, or for many tasks from
the data manager's "Retrieve predictions" action. The protocol (label_studio/ml/api_connector.py):
- `GET /health` (and `GET /`): any 2xx JSON; here `{"status": "UP", "model_class", "model_version"}`;
- `POST /setup` `{project, schema, hostname, access_token, extra_params}` -> `{"model_version"}`;
- `POST /predict` `{tasks, project, label_config, params}` -> `{"results": [{"result", "score",
  "model_version"}, ...]}`, one per task in the order given;
- `POST /webhook`: annotation events Label Studio sends to every backend it knows: acknowledged.
Images are read from disk (`/data/local-files/?d=REL` is DOCUMENT_ROOT/REL), not through the
server: the token Label Studio hands a backend at setup is a legacy one, off by default. The
backend binds 127.0.0.1 only.
"""

from __future__ import annotations

import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, Mapping
from urllib.parse import parse_qs, urlparse

from ..utils.errors import FlyposeError, shown
from ..utils.images import RootGuard, decode_image
from .labelstudio import prediction

HOST = "127.0.0.1"
MAX_BODY = 64 << 20  # bytes of one request body: Label Studio sends task data, never images


class Backend:
    """Pre-labels for Label Studio tasks from a detector and a pose model (checkpoints or ONNX)."""

    def __init__(self, detector: Any, pose: Any, document_root: str | Path, *, model_version: str = "flypose-data",
                 det_threshold: float = 0.3, nms_iou: float | None = 0.3, kpt_threshold: float = 0.2):
        if detector is None:
            raise FlyposeError("annotate serve needs --detector (the pose model alone has no boxes to pose)")
        self.detector, self.pose = detector, pose
        self.root = Path(document_root).resolve()
        self.guard = RootGuard(self.root)
        self.model_version = model_version
        self.det_threshold, self.nms_iou, self.kpt_threshold = det_threshold, nms_iou, kpt_threshold
        self.lock = threading.Lock()  # one model run at a time: the sessions are not shared between threads

    def image_path(self, task: Any) -> Path:
        if not isinstance(task, dict) or not isinstance(task.get("data"), dict):
            raise FlyposeError(f"task {shown(task.get('id') if isinstance(task, dict) else task)}: not a task "
                               "with 'data' (expected {'id': ..., 'data': {'image': ...}})")
        url = str(task["data"].get("image", ""))
        d = parse_qs(urlparse(url).query).get("d")  # parse_qs decodes the path once, as Label Studio does
        if not url.startswith("/data/local-files/") or not d:
            raise FlyposeError(f"task {shown(task.get('id'))}: image {shown(url)} is not a Label Studio local file")
        path = self.root / d[0]
        if not path.is_file() or not self.guard.allows(path):
            raise FlyposeError(f"task {task.get('id')}: {path} is not a file under the document root {self.root}")
        return path

    def predict_task(self, task: Mapping[str, Any]) -> dict[str, Any]:
        from ..predict.pipeline import predict

        path = self.image_path(task)
        box = task["data"].get("flypose_person_box")
        if box is not None and self.pose is not None:
            return self.predict_person(task, path, box)
        with self.lock:
            res = predict(str(path), self.detector, self.pose, det_threshold=self.det_threshold,
                          nms_iou=self.nms_iou, kpt_threshold=self.kpt_threshold)
        frame = res.frames[0]
        return prediction(res.results, frame["width"], frame["height"], self.model_version, self.kpt_threshold)


    def predict_person(self, task: Mapping[str, Any], path: Path, box: Any) -> dict[str, Any]:
        """A per-person task: the pose of its person (the box the task names, in the crop's px), in
        the crop's coordinates, as the task's region `a<id>` (or `p0` for a person not in the set)."""
        import numpy as np

        if not (isinstance(box, list) and len(box) == 4 and all(isinstance(v, (int, float)) for v in box)):
            raise FlyposeError(f"task {shown(task.get('id'))}: flypose_person_box {shown(box)} is not [x, y, w, h]")
        try:  # the project's one decode: a truncated or unreadable crop is said as such
            frame = decode_image(path)
        except FlyposeError as exc:
            raise FlyposeError(f"task {shown(task.get('id'))}: {exc}") from None
        with self.lock:
            kp = self.pose(frame, np.asarray([box], np.float64))[0]
        result = {"image_id": 0, "bbox": [float(v) for v in box], "score": 1.0, "keypoints": kp.ravel().tolist()}
        h, w = frame.shape[:2]
        pred = prediction([result], w, h, self.model_version, self.kpt_threshold)
        person = task["data"].get("flypose_person_id")
        if person is not None:  # the task's own person: the region id a Submit reads back onto it
            for r in pred["result"]:
                r["id"] = f"a{person}" + r["id"][2:]
                if "parentID" in r:
                    r["parentID"] = f"a{person}"
        return pred


def _handler(backend: Backend, log: list[str]):
    class Handler(BaseHTTPRequestHandler):
        def _send(self, code: int, body: Any) -> None:
            data = json.dumps(body).encode()
            self.send_response(code)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def log_message(self, fmt: str, *args: Any) -> None:  # one line per request, kept for the caller
            log.append(fmt % args)

        def do_GET(self) -> None:
            if self.path.split("?")[0] in ("/", "/health"):
                self._send(200, {"status": "UP", "model_class": "flypose-data", "model_version": backend.model_version})
            else:
                self._send(404, {"error": f"no such endpoint {self.path}"})

        def _refuse(self, code: int, message: str) -> None:
            log.append(f"error: {self.command} {self.path}: {message}")
            self.close_connection = True  # the rest of a refused body is not read
            self._send(code, {"error": message})

        def do_POST(self) -> None:
            try:
                n = int(self.headers.get("Content-Length") or 0)
            except ValueError:
                self._refuse(400, f"Content-Length {shown(self.headers.get('Content-Length'))} is not a number")
                return
            if not 0 <= n <= MAX_BODY:
                self._refuse(413, f"a body of {n} bytes; at most {MAX_BODY} are read")
                return
            try:
                body = json.loads(self.rfile.read(n) or b"{}")
            except (ValueError, UnicodeDecodeError, RecursionError):
                self._refuse(400, "the body is not JSON")
                return
            route = self.path.split("?")[0].rstrip("/")
            if route == "/setup":
                self._send(200, {"model_version": backend.model_version})
            elif route == "/webhook":
                self._send(200, {"status": "ok"})
            elif route == "/predict":
                tasks = body.get("tasks") if isinstance(body, dict) else None
                if not isinstance(tasks, list):
                    self._refuse(400, "expected {'tasks': [...]}")
                    return
                try:
                    results = [backend.predict_task(t) for t in tasks]
                except FlyposeError as exc:
                    self._refuse(400, str(exc))
                    return
                except Exception as exc:  # a model that fails on one image: said, and the server goes on
                    self._refuse(500, f"the models failed ({type(exc).__name__}: {shown(str(exc), 200)})")
                    return
                self._send(200, {"results": results})
            else:
                self._send(404, {"error": f"no such endpoint {self.path}"})

    return Handler


def make_server(backend: Backend, port: int) -> tuple[ThreadingHTTPServer, list[str]]:
    """The HTTP server on 127.0.0.1:`port` (not started) and the list its request lines go to."""
    log: list[str] = []
    try:
        server = ThreadingHTTPServer((HOST, port), _handler(backend, log))
    except OSError as exc:
        raise FlyposeError(f"127.0.0.1:{port}: cannot listen ({exc.strerror}); choose another --port") from None
    server.daemon_threads = True
    return server, log
