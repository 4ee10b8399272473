"""predict and export onnx (issue 15): the released models' ONNX contract, parity with PyTorch,
the pipeline on a built set, a video and a bad stream, with tiny models."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch  # test dependencies (the [train] extra): missing ones fail, never skip
from click.testing import CliRunner

from flypose_data.cli import main
from flypose_data.predict.pipeline import nms
from flypose_data.train.models import build_detector
from flypose_data.train.pose import build_pose_model, crop_matrix, decode_heatmaps, encode_heatmaps, heatmap_scale, to_image

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def models(tiny_models) -> dict[str, Path]:
    return tiny_models


@pytest.fixture
def sample(built_sample) -> Path:
    return built_sample


def test_onnx_files_have_the_released_contract_and_match_pytorch(models):
    det = ort.InferenceSession(str(models["det_onnx"]), providers=["CPUExecutionProvider"])
    ins = [(i.name, len(i.shape), i.type) for i in det.get_inputs()]
    outs = [(o.name, len(o.shape), o.type) for o in det.get_outputs()]
    assert ins == [("images", 4, "tensor(float)"), ("orig_target_sizes", 2, "tensor(int64)")]
    assert outs == [("labels", 2, "tensor(int64)"), ("boxes", 3, "tensor(float)"), ("scores", 2, "tensor(float)")]
    model = build_detector(checkpoint=models["det"]).eval()
    x = np.random.default_rng(3).random((1, 3, 320, 320), dtype=np.float32)
    labels, boxes, scores = det.run(None, {"images": x, "orig_target_sizes": np.array([[640, 480]], np.int64)})
    with torch.no_grad():
        out = model(pixel_values=torch.from_numpy(x[:, ::-1].copy()))  # the graph takes BGR: RGB is its flip
    assert np.abs(scores - out.logits[..., 0].sigmoid().numpy()).max() < 1e-4 and (labels == 0).all()
    b = out.pred_boxes.numpy()
    ref = np.concatenate([b[..., :2] - b[..., 2:] / 2, b[..., :2] + b[..., 2:] / 2], -1) * np.array([640, 480, 640, 480])
    assert np.abs(boxes - ref).max() / 640 < 1e-4
    pose = ort.InferenceSession(str(models["pose_onnx"]), providers=["CPUExecutionProvider"])
    assert [(i.name, i.shape[1:], i.type) for i in pose.get_inputs()] == [("input", [3, 256, 192], "tensor(float)")]
    assert isinstance(pose.get_inputs()[0].shape[0], str)  # a dynamic batch axis
    pm = build_pose_model(checkpoint=models["pose"]).eval()
    for n in (1, 5):
        xp = np.random.default_rng(n).standard_normal((n, 3, 256, 192)).astype(np.float32)
        got = pose.run(None, {"input": xp})[0]
        with torch.no_grad():
            want = pm(pixel_values=torch.from_numpy(xp)).heatmaps.numpy()
        assert got.shape == (n, 17, 64, 48) and np.abs(got - want).max() < 1e-4


def test_a_known_heatmap_peak_maps_to_its_image_point():
    bbox = [100.0, 50.0, 40.0, 100.0]
    m = crop_matrix(bbox, 1.1)
    point = np.array([[118.3, 77.9]])
    crop = point @ m[:, :2].T + m[:, 2]
    hm, _ = encode_heatmaps(np.array([[*(crop[0] * heatmap_scale()), 2.0]]))
    pts, scores = decode_heatmaps(hm)
    assert np.abs(to_image(pts, m) - point).max() < 0.05 and scores[0] > 0.9  # the value at the peak pixel


def test_predict_checkpoints_and_their_onnx_give_the_same_results_and_eval_scores_them(models, sample, tmp_path):
    runner = CliRunner()
    out = {}
    for kind, det, pose, extra in (("torch", models["det"], models["pose"], ["--det-size", "320"]),
                                   ("onnx", models["det_onnx"], models["pose_onnx"], [])):
        path = tmp_path / f"{kind}.json"
        res = runner.invoke(main, ["predict", str(sample / "test-pose.json"), "--detector", str(det), "--pose", str(pose),
                                   "--det-threshold", "0", "-o", str(path), *extra,
                                   *(["--render", str(tmp_path / "render")] if kind == "torch" else [])])
        assert res.exit_code == 0, res.output
        out[kind] = json.loads(path.read_text())
    a, b = out["torch"], out["onnx"]
    gt = json.loads((sample / "test-pose.json").read_text())
    assert len(a) == len(b) > 0 and {r["image_id"] for r in a} <= {im["id"] for im in gt["images"]}
    for ra, rb in zip(a, b):
        assert ra["image_id"] == rb["image_id"] and np.allclose(ra["bbox"], rb["bbox"], atol=0.05)
        assert np.allclose(ra["keypoints"], rb["keypoints"], atol=0.05) and abs(ra["score"] - rb["score"]) < 1e-4
    assert len(list((tmp_path / "render").glob("*.png"))) == len(gt["images"])
    res = runner.invoke(main, ["eval", str(sample / "test-pose.json"), str(tmp_path / "torch.json"), "--type", "keypoints"])
    assert res.exit_code == 0, res.output
    from pycocotools.coco import COCO

    coco = COCO(str(sample / "test-pose.json"))
    assert len(coco.loadRes(str(tmp_path / "onnx.json")).getAnnIds()) == len(b)


def test_pose_alone_uses_the_ground_truth_boxes(models, sample, tmp_path):
    res = CliRunner().invoke(main, ["predict", str(sample / "test-pose.json"), "--pose", str(models["pose_onnx"]),
                                    "-o", str(tmp_path / "r.json")])
    assert res.exit_code == 0, res.output
    gt = json.loads((sample / "test-pose.json").read_text())
    persons = [a for a in gt["annotations"] if not a["iscrowd"]]
    got = json.loads((tmp_path / "r.json").read_text())
    assert len(got) == len(persons) and sorted(tuple(r["bbox"]) for r in got) == sorted(
        tuple(round(v, 2) for v in a["bbox"]) for a in persons)
    res = CliRunner().invoke(main, ["predict", str(sample), "--pose", str(models["pose_onnx"]), "-o", str(tmp_path / "x.json")])
    assert res.exit_code == 2 and "--pose alone needs a COCO file" in res.output


def test_a_video_gives_one_result_set_per_frame_and_a_bad_stream_is_one_line(models, tmp_path):
    import cv2

    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (160, 120))
    rng = np.random.default_rng(0)
    for i in range(24):
        frame = (rng.random((120, 160, 3)) * 80 + 60).astype(np.uint8)
        cv2.rectangle(frame, (20 + i, 30), (40 + i, 90), (200, 200, 200), -1)
        writer.write(frame)
    writer.release()
    out = tmp_path / "video.json"
    res = CliRunner().invoke(main, ["predict", str(video), "--detector", str(models["det_onnx"]), "--pose",
                                    str(models["pose_onnx"]), "--det-threshold", "0", "-o", str(out),
                                    "--render", str(tmp_path / "annotated.mp4")])
    assert res.exit_code == 0, res.output
    frames = json.loads((tmp_path / "video.frames.json").read_text())["frames"]
    assert [f["id"] for f in frames] == list(range(1, 25)) and all("timestamp_ms" in f for f in frames)
    results = json.loads(out.read_text())
    assert {r["image_id"] for r in results} == set(range(1, 25))
    cap = cv2.VideoCapture(str(tmp_path / "annotated.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 24
    cap.release()
    res = CliRunner().invoke(main, ["predict", "http://127.0.0.1:9/none.mp4", "--detector", str(models["det_onnx"]),
                                    "-o", str(tmp_path / "s.json")])
    assert res.exit_code == 2 and len(res.output.strip().splitlines()) == 1 and "could not open it" in res.output


def test_nms_keeps_the_best_of_overlapping_boxes():
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [50, 50, 60, 60]], float)
    assert nms(boxes, np.array([0.5, 0.9, 0.7]), 0.3).tolist() == [1, 2]


def test_a_stream_runs_on_the_latest_frames_and_counts_the_dropped_ones(models, tmp_path):
    """An http:// URL is read as a live stream: a reader thread keeps the newest frame, and the
    frames the pipeline was too slow for are counted, not silently lost."""
    import functools
    import http.server
    import socketserver
    import threading

    import cv2

    served = tmp_path / "srv"
    served.mkdir()
    writer = cv2.VideoWriter(str(served / "live.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (160, 120))
    for i in range(200):
        writer.write(np.full((120, 160, 3), i % 250, np.uint8))
    writer.release()

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

    server = socketserver.TCPServer(("127.0.0.1", 0), functools.partial(Quiet, directory=str(served)))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}/live.avi"
        out = tmp_path / "live.json"
        res = CliRunner().invoke(main, ["predict", url, "--detector", str(models["det_onnx"]), "--pose",
                                        str(models["pose_onnx"]), "--det-threshold", "0", "-o", str(out)])
    finally:
        server.shutdown()
    assert res.exit_code == 0, res.output
    side = json.loads((tmp_path / "live.frames.json").read_text())
    processed = [f["id"] for f in side["frames"]]
    assert processed == list(range(1, len(processed) + 1)) and side["source"] == url
    # every frame of the stream was either processed or counted as dropped (200 arrive far faster
    # than the pipeline runs, so most are dropped)
    assert len(processed) + side["dropped_frames"] == 200 and side["dropped_frames"] > 0
    assert "dropped while behind" in res.output
    assert {r["image_id"] for r in json.loads(out.read_text())} == set(processed)


TRAINED = REPO / "tests/data/detector-640-steps"  # checkpoints/last of a 640-step run (its README)


def test_a_detector_trained_640_steps_exports_and_matches_pytorch_on_the_same_queries(tmp_path):
    """A trained detector scores the background positions within float rounding of one another:
    PyTorch's and onnxruntime's top-k pick different decoder queries, so every box may differ
    though both graphs are right (the export was refused with 2.99e-01 here). The check runs
    PyTorch on onnxruntime's pick and checks the pick against PyTorch's own scores."""
    from flypose_data.train.onnx_export import _query_selection

    out = tmp_path / "d.onnx"
    res = CliRunner().invoke(main, ["export", "onnx", str(TRAINED), "-o", str(out), "--input-size", "640"])
    assert res.exit_code == 0, res.output
    assert "encoder scores" in res.output and "query selection" in res.output
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert [o.name for o in session.get_outputs()] == ["labels", "boxes", "scores"]  # the contract, nothing more
    model = build_detector(checkpoint=TRAINED).eval()
    x = np.random.default_rng(5).random((1, 3, 640, 640), dtype=np.float32)  # not the input the check used
    labels, boxes, scores = session.run(None, {"images": x, "orig_target_sizes": np.array([[640, 640]], np.int64)})
    with torch.no_grad(), _query_selection(model.config.num_queries) as seen:
        plain = model(pixel_values=torch.from_numpy(x[:, ::-1].copy()))
    enc = seen[0][0][0].numpy()
    k = model.config.num_queries
    top = np.sort(enc)[::-1]
    assert top[k - 1] - top[k] < 1e-4 and top[0] - top[k - 1] < 1e-3  # the case: near-ties at the boundary
    b = plain.pred_boxes[0].numpy()
    ref = np.concatenate([b[:, :2] - b[:, 2:] / 2, b[:, :2] + b[:, 2:] / 2], -1) * 640
    # the outputs as sets: each onnxruntime query has a PyTorch twin, except those picked differently
    twin = np.abs(boxes[0][:, None] - ref[None]).max(-1).min(1)
    assert (twin < 0.1).sum() >= k - 4, twin
    assert (labels == 0).all() and np.abs(np.sort(scores[0]) - np.sort(plain.logits[0, :, 0].sigmoid().numpy())).max() < 1e-3


def test_a_detector_with_exactly_tied_scores_exports(sample, tmp_path):
    """After a first epoch, positions whose anchors leave the image (features zeroed) score exactly
    alike, and top-k meets them at its boundary: the export is checked and written."""
    import yaml

    from flypose_data.train.detector import train_detector

    cfg = tmp_path / "t.yaml"
    cfg.write_text(yaml.safe_dump({"build": str(sample), "train": "train", "output": str(tmp_path / "run"),
                                   "model": {"size": "tiny"}, "input_size": 320, "epochs": 1, "batch_size": 2,
                                   "lr": 0.0005, "warmup_steps": 4, "ema": {"decay": 0.99, "warmup_steps": 4},
                                   "loss": "nwd", "nwd_constant": 3.2}))
    train_detector(cfg)
    last = tmp_path / "run/checkpoints/last"
    res = CliRunner().invoke(main, ["export", "onnx", str(last), "-o", str(tmp_path / "d.onnx"), "--input-size", "320"])
    assert res.exit_code == 0, res.output
    model = build_detector(checkpoint=last).eval()
    with torch.no_grad():
        enc = model(pixel_values=torch.rand(1, 3, 320, 320)).enc_outputs_class[0].max(-1).values
    top = torch.topk(enc, model.config.num_queries).values
    assert int((enc == top[-1]).sum()) > int((top == top[-1]).sum())  # the case: a tie across the boundary


def test_an_export_that_computes_other_boxes_is_refused_naming_the_output(models, tmp_path, monkeypatch):
    """A graph that traces to other values (here: boxes moved 2 px in the traced graph only) is not
    written, and the refusal says which output differs, by how much, where."""
    from flypose_data.train import onnx_export

    wrappers = onnx_export._wrappers

    def moved():
        detector, pose = wrappers()

        class Moved(detector):
            def forward(self, images, orig_target_sizes):
                labels, boxes, scores = super().forward(images, orig_target_sizes)
                return labels, boxes + 2.0 * float(torch.jit.is_tracing()), scores
        return Moved, pose

    monkeypatch.setattr(onnx_export, "_wrappers", moved)
    out = tmp_path / "d.onnx"
    res = CliRunner().invoke(main, ["export", "onnx", str(models["det"]), "-o", str(out), "--input-size", "320"])
    assert res.exit_code == 2 and not out.exists(), res.output
    assert "differs from PyTorch: boxes by 1.04e-03 at query " in res.output and "not written" in res.output
    assert "labels" not in res.output and "scores by" not in res.output, res.output


def test_pose_batches_give_the_same_keypoints(models, sample, tmp_path):
    outs = []
    for batch in ("1", "64"):
        path = tmp_path / f"b{batch}.json"
        res = CliRunner().invoke(main, ["predict", str(sample / "test-pose.json"), "--pose", str(models["pose_onnx"]),
                                        "--batch", batch, "-o", str(path)])
        assert res.exit_code == 0, res.output
        outs.append(json.loads(path.read_text()))
    assert len(outs[0]) == len(outs[1]) > 1
    for a, b in zip(*outs):
        assert np.allclose(a["keypoints"], b["keypoints"], atol=1e-2)


def _authors_pipeline(det_path: Path, pose_path: Path, frame: np.ndarray, conf: float, iou_thr: float,
                      padding: float = 1.1) -> list[tuple[np.ndarray, np.ndarray]]:
    """The FlyPose authors' inference, re-written here from its behaviour (not from flypose_data):
    sessions per call, float32 boxes clipped to the last pixel, NMS over argsort()[::-1], boxes
    outside kept; one crop per call, warp mapping the box centre to (96, 128) at one scale
    min(192 / w, 256 / h) of the padded box, 0-255 mean/std on RGB, argmax + 0.25 px towards the
    higher neighbour, x 4, inverse warp, score at the rounded peak. Returns (xyxy, (17, 3)) per person."""
    import cv2

    det = ort.InferenceSession(str(det_path), providers=["CPUExecutionProvider"])
    pose = ort.InferenceSession(str(pose_path), providers=["CPUExecutionProvider"])
    h, w = frame.shape[:2]
    size = det.get_inputs()[0].shape[2:]
    x = (cv2.resize(frame, (size[1], size[0]), interpolation=cv2.INTER_LINEAR).astype(np.float32) / 255.0)
    labels, boxes, scores = det.run(None, {"images": x.transpose(2, 0, 1)[None],
                                           "orig_target_sizes": np.array([[w, h]], np.int64)})
    sel = (labels[0] == 0) & (scores[0] >= conf)
    boxes, scores = boxes[0][sel].astype(np.float32), scores[0][sel].astype(np.float32)
    boxes[:, 0::2] = np.clip(boxes[:, 0::2], 0, w - 1)
    boxes[:, 1::2] = np.clip(boxes[:, 1::2], 0, h - 1)
    order, kept = list(np.argsort(scores)[::-1]), []
    area = lambda b: max(0.0, b[2] - b[0]) * max(0.0, b[3] - b[1])  # noqa: E731
    while order:
        i = order.pop(0)
        kept.append(i)
        survivors = []
        for j in order:
            a, b = boxes[i], boxes[j]
            inter = max(0.0, min(a[2], b[2]) - max(a[0], b[0])) * max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
            if inter / (area(a) + area(b) - inter + 1e-6) <= iou_thr:
                survivors.append(j)
        order = survivors
    mean, std = np.float32([123.675, 116.28, 103.53]), np.float32([58.395, 57.12, 57.375])
    out = []
    for box in boxes[kept]:
        c = np.float32([(box[0] + box[2]) * 0.5, (box[1] + box[3]) * 0.5])
        bw = max(np.float32((box[2] - box[0]) * padding), np.float32(1))
        bh = max(np.float32((box[3] - box[1]) * padding), np.float32(1))
        s = min(192 / bw, 256 / bh)
        src = np.float32([c, c + [1, 0], c + [0, 1]])
        dst = np.float32([[96, 128], [96 + s, 128], [96, 128 + s]])
        m = cv2.getAffineTransform(src, dst)
        crop = cv2.warpAffine(frame, m, (192, 256), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                              borderValue=(0, 0, 0)).astype(np.float32)[:, :, ::-1]
        hm = pose.run(None, {pose.get_inputs()[0].name: ((crop - mean) / std).transpose(2, 0, 1)[None]})[0][0]
        k, hh, hw = hm.shape
        py, px = np.unravel_index(hm.reshape(k, -1).argmax(1), (hh, hw))
        px, py = px.astype(np.float64), py.astype(np.float64)
        inside = (px >= 1) & (px < hw - 1) & (py >= 1) & (py < hh - 1)
        j, yi, xi = np.arange(k), py.astype(int), px.astype(int)
        dx = np.sign(hm[j, yi, np.minimum(xi + 1, hw - 1)] - hm[j, yi, np.maximum(xi - 1, 0)])
        dy = np.sign(hm[j, np.minimum(yi + 1, hh - 1), xi] - hm[j, np.maximum(yi - 1, 0), xi])
        px, py = px + 0.25 * dx * inside, py + 0.25 * dy * inside
        score = hm[j, np.clip(np.round(py), 0, hh - 1).astype(int), np.clip(np.round(px), 0, hw - 1).astype(int)]
        inv = cv2.invertAffineTransform(m)
        pts = np.column_stack([px * 4, py * 4, np.ones(k)]) @ inv.T
        out.append((box.astype(np.float64), np.column_stack([pts, score])))
    return out


def test_flypose_reference_convention_reproduces_the_authors_pipeline(models, tmp_path):
    """The same ONNX files through `predict --convention flypose-reference` and through the authors'
    pipeline: the same persons, boxes within 0.01 px, keypoints within 0.01 px."""
    import cv2

    rng = np.random.default_rng(3)
    frame = (rng.random((1080, 1920, 3)) * 255).astype(np.uint8)
    frame = cv2.GaussianBlur(frame, (0, 0), 5)
    cv2.imwrite(str(tmp_path / "f.png"), frame)
    ref = _authors_pipeline(models["det_onnx"], models["pose_onnx"], frame, conf=0.0, iou_thr=0.3)
    res = CliRunner().invoke(main, ["predict", str(tmp_path / "f.png"), "--detector", str(models["det_onnx"]), "--pose",
                                    str(models["pose_onnx"]), "--det-threshold", "0", "--convention", "flypose-reference",
                                    "-o", str(tmp_path / "r.json")])
    assert res.exit_code == 0, res.output
    got = json.loads((tmp_path / "r.json").read_text())
    assert len(got) == len(ref) > 5
    for r, (box, kp) in zip(got, ref):
        x, y, w, h = r["bbox"]
        assert np.abs(np.array([x, y, x + w, y + h]) - box).max() < 0.01
        k = np.reshape(r["keypoints"], (17, 3))
        assert np.abs(k[:, :2] - kp[:, :2]).max() < 0.01
        assert np.abs(k[:, 2] - kp[:, 2]).max() < 2e-3
    # the default convention differs on the same files (UDP crop and decode, boxes clipped to w/h)
    res = CliRunner().invoke(main, ["predict", str(tmp_path / "f.png"), "--detector", str(models["det_onnx"]), "--pose",
                                    str(models["pose_onnx"]), "--det-threshold", "0", "-o", str(tmp_path / "u.json")])
    assert res.exit_code == 0, res.output
    udp = json.loads((tmp_path / "u.json").read_text())
    assert not np.allclose(np.array([u["keypoints"] for u in udp[:5]]), np.array([g["keypoints"] for g in got[:5]]))


def test_reference_nms_visits_ties_in_reversed_order_and_keeps_boxes_outside():
    from flypose_data.predict.reference import postprocess_boxes

    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [2000, 50, 2100, 90]], np.float64)
    scores = np.array([0.5, 0.5, 0.4])
    kept, s = postprocess_boxes(boxes, scores, 1920, 1080, 0.3)
    assert kept[0].tolist() == [1, 0, 11, 10]               # argsort()[::-1]: the later of two equal scores
    assert len(kept) == 2 and kept[1].tolist() == [1919, 50, 1919, 90]  # outside: a zero-width box on the edge
    assert kept.dtype == np.float32


def test_frames_file_records_the_set_the_results_are_about(models, sample, tmp_path):
    res = CliRunner().invoke(main, ["predict", str(sample / "test-pose.json"), "--pose", str(models["pose_onnx"]),
                                    "-o", str(tmp_path / "r.json")])
    assert res.exit_code == 0, res.output
    frames = json.loads((tmp_path / "r.frames.json").read_text())
    from flypose_data.core import PersonSet
    from flypose_data.core.identity import images_fingerprint

    gt = PersonSet.from_coco(sample / "test-pose.json")
    assert frames["set"] == {"file": "test-pose.json", "images": len(gt),
                             "images_sha256": images_fingerprint(gt.image_records)}
    res = CliRunner().invoke(main, ["render", str(sample / "test-aerial.json"), "--results", str(tmp_path / "r.json"),
                                    "-o", str(tmp_path / "o")])
    assert res.exit_code == 2 and "test-pose.json" in res.output


# ---------------------------------------------------------------- the fast path against the plain one (issue 24)


def _heatmap_cases() -> list[np.ndarray]:
    """Heatmaps with every kind of peak: noise, negative values, flat zeros, Gaussians anywhere
    including on and past the edges (the refinement's every branch)."""
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:64, 0:48]
    gauss = np.zeros((6, 17, 64, 48), np.float32)
    for n in range(6):
        for k in range(17):
            cx, cy = rng.uniform(-2, 50), rng.uniform(-2, 66)
            gauss[n, k] = np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * rng.uniform(0.5, 3) ** 2))
    return [rng.random((5, 17, 64, 48)).astype(np.float32), (rng.random((5, 17, 64, 48)) - 0.5).astype(np.float32),
            np.zeros((2, 17, 64, 48), np.float32), gauss]


def test_batch_heatmap_decode_is_the_per_crop_decode():
    from flypose_data.train.pose import decode_heatmap_batch

    for hm in _heatmap_cases():
        points, scores = decode_heatmap_batch(hm)
        for i in range(len(hm)):
            p, s = decode_heatmaps(hm[i])
            assert np.array_equal(points[i], p) and np.array_equal(scores[i], s)


def test_fast_crops_and_detector_input_are_the_plain_ones(models):
    """The batched crops (one buffer, one normalisation) and the detector input written into
    buffers made once hold the very values of the per-crop, per-frame code they replaced."""
    import cv2

    from flypose_data.predict.models import OnnxDetector, onnx_pose
    from flypose_data.train.pose import _warp, normalise

    rng = np.random.default_rng(3)
    pose, det = onnx_pose(models["pose_onnx"]), OnnxDetector(models["det_onnx"])
    for frame in [(rng.random((1080, 1920, 3)) * 255).astype(np.uint8), (rng.random((480, 640, 3)) * 255).astype(np.uint8)]:
        boxes = np.array([[10, 20, 40, 90], [-30, -10, 80, 120], [600, 400, 200, 300], [0, 0, 1, 1]], np.float64)
        for n in (4, 2, 3):  # the buffers grow and are reused
            x, matrices = pose.crops(frame, boxes[:n])
            plain = np.stack([normalise(_warp(frame, m)[:, :, ::-1]) for m in matrices]).astype(np.float32)
            assert x.flags.c_contiguous and np.array_equal(x, plain)
        ih, iw = det.input_size
        plain_input = (cv2.resize(frame, (iw, ih), interpolation=cv2.INTER_LINEAR).astype(np.float32) / 255.0
                       ).transpose(2, 0, 1)[None]
        assert np.array_equal(det.preprocess(frame), plain_input)


def test_fast_pose_keypoints_are_the_plain_pipelines(models):
    """PoseModel on a frame gives, bit for bit, the keypoints of the plain pipeline: crop per box,
    one model run per crop, decode_heatmaps and to_image per crop."""
    from flypose_data.predict.models import onnx_pose
    from flypose_data.train.pose import _warp, normalise

    session = ort.InferenceSession(str(models["pose_onnx"]), providers=["CPUExecutionProvider"])
    frame = (np.random.default_rng(4).random((720, 1280, 3)) * 255).astype(np.uint8)
    boxes = np.array([[100, 50, 60, 150], [400, 300, 30, 80], [1200, 650, 100, 100]], np.float64)
    fast = onnx_pose(models["pose_onnx"])(frame, boxes)
    for i, b in enumerate(boxes):
        m = crop_matrix(b, 1.1)
        hm = session.run(None, {session.get_inputs()[0].name: normalise(_warp(frame, m)[:, :, ::-1])[None]})[0][0]
        pts, scores = decode_heatmaps(hm)
        assert np.allclose(fast[i, :, :2], to_image(pts, m), atol=1e-4)  # one run per crop vs one batch
        assert np.allclose(fast[i, :, 2], scores, atol=1e-5)


def test_predict_reading_ahead_gives_the_results_of_reading_in_turn(models, tmp_path):
    import cv2

    from flypose_data.predict.models import OnnxDetector, onnx_pose
    from flypose_data.predict.pipeline import predict

    rng = np.random.default_rng(5)
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(5):
        cv2.imwrite(str(folder / f"{i:03d}.jpg"), (rng.random((360, 640, 3)) * 255).astype(np.uint8))
    (folder / "003.jpg").write_bytes(b"not a jpeg")  # a bad frame among good ones, in its place
    det, pose = OnnxDetector(models["det_onnx"]), onnx_pose(models["pose_onnx"])
    ahead = predict(folder, det, pose, det_threshold=0.0)
    in_turn = predict(folder, det, pose, det_threshold=0.0, prefetch=False)
    assert ahead.results == in_turn.results and len(ahead.results) > 0
    assert ahead.frames == in_turn.frames and "error" in ahead.frames[3]


def test_read_ahead_keeps_order_raises_in_place_and_closes_its_source():
    from flypose_data.utils.errors import FlyposeError
    from flypose_data.predict.pipeline import read_ahead

    closed = []

    def source():
        try:
            yield from range(5)
            raise FlyposeError("frame 6 could not be read")
        finally:
            closed.append(True)

    got = []
    with pytest.raises(FlyposeError, match="frame 6"):
        for item in read_ahead(source()):
            got.append(item)
    assert got == [0, 1, 2, 3, 4] and closed == [True]
    closed.clear()
    early = read_ahead(source())
    assert next(early) == 0
    early.close()  # the consumer stops: the reader stops and the source is closed
    assert closed == [True]


def test_predict_that_keeps_nothing_says_how_many_fell_below_and_the_highest_score(sample, tmp_path):
    """Issue 36: at the default --det-threshold (0.7) a barely trained detector keeps nothing;
    predict says how many detections fell below and the highest score (the same as a threshold-0
    run's best), records both in the frames file, and eval's empty-results warning repeats them."""
    runner = CliRunner()
    gt = sample / "test-visdrone.json"
    out, everything = tmp_path / "r.json", tmp_path / "all.json"
    res = runner.invoke(main, ["predict", str(gt), "--detector", str(TRAINED), "--det-size", "320", "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert json.loads(out.read_text()) == []
    res0 = runner.invoke(main, ["predict", str(gt), "--detector", str(TRAINED), "--det-size", "320",
                                "--det-threshold", "0", "--nms", "1", "-o", str(everything)])
    assert res0.exit_code == 0 and "fell below" not in res0.output
    kept = json.loads(everything.read_text())
    frames = len(json.loads(gt.read_text())["images"])
    best = max(r["score"] for r in kept)
    below = json.loads((tmp_path / "r.frames.json").read_text())["below_threshold"]
    assert below["detections"] == len(kept) == 30 * frames and abs(below["highest_score"] - best) < 1e-6
    assert (f"warning: no detection scored 0.7 or more (--det-threshold): {30 * frames} fell below it in {frames} "
            f"frame(s), the highest scoring {best:.4f}") in res.stderr
    res = runner.invoke(main, ["eval", str(gt), str(out), "--type", "bbox"])
    assert res.exit_code == 0 and f"predict kept none of {30 * frames} detection(s)" in res.output, res.output
    out.write_text("[ ]")  # other bytes than predict wrote: its frames file is another run's, not said
    res = runner.invoke(main, ["eval", str(gt), str(out), "--type", "bbox"])
    assert res.exit_code == 0 and "results list is empty" in res.output and "predict kept none" not in res.output
