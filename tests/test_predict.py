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


def test_a_trained_detector_exports_though_top_k_meets_tied_scores(sample, tmp_path):
    """After training, encoder positions whose anchors leave the image (their features zeroed)
    score exactly alike at the top-k boundary; PyTorch and onnxruntime pick different ones among
    them. The check pairs the other queries one to one and allows only the tied ones to differ."""
    import yaml

    from flypose_data.train.detector import train_detector
    from flypose_data.train.onnx_export import _tied_queries

    cfg = tmp_path / "t.yaml"
    cfg.write_text(yaml.safe_dump({"build": str(sample), "train": "train", "output": str(tmp_path / "run"),
                                   "model": {"size": "tiny"}, "input_size": 320, "epochs": 1, "batch_size": 2,
                                   "lr": 0.0005, "warmup_steps": 4, "ema": {"decay": 0.99, "warmup_steps": 4},
                                   "loss": "nwd", "nwd_constant": 3.2}))
    train_detector(cfg)
    best = tmp_path / "run/checkpoints/last"
    res = CliRunner().invoke(main, ["export", "onnx", str(best), "-o", str(tmp_path / "d.onnx"), "--input-size", "320"])
    assert res.exit_code == 0, res.output
    model = build_detector(checkpoint=best).eval()
    with torch.no_grad():
        tied = _tied_queries(model, torch.rand(1, 3, 320, 320))
    assert tied > 0  # the case this test is for: tied queries at the boundary, and still an export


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
