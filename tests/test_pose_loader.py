"""The pose loader's crops are today's crops: the Compose on a stand-in of the frame's shape plus
the window warp (train.pose.PoseDataset.crop) against the Compose on the whole RGB frame, the
path it replaced (kept here as the reference), over flips, half-body boxes, scales, rotations,
shifts, downscales and persons at the frame's edges."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from flypose_data.augment.transforms import apply_to_annotations, shape_only
from flypose_data.train.pose import PoseDataset, _half_body_box


def _reference_crop(d: PoseDataset, index: int) -> tuple[np.ndarray, np.ndarray]:
    """PoseDataset.crop as it was: the whole frame to RGB, then the Compose on it."""
    return d.crop_whole_frame(index)


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    """Photograph-like JPEG frames (smooth shapes, quality 90) with persons anywhere, edges included."""
    from flypose_data.sources.synthetic import person_set, photo_like

    root = tmp_path_factory.mktemp("frames")
    gt = person_set(6, (10, 14), seed=3, width=640, height=360, keypoints=True, size_range=(12, 160),
                    crowd_fraction=0.0)
    rng = np.random.default_rng(0)
    for im in gt["images"]:
        cv2.imwrite(str(root / im["file_name"]), photo_like(rng, 640, 360, shapes=25, blur=3),
                    [cv2.IMWRITE_JPEG_QUALITY, 90])
    # persons across every edge: the crop then samples beyond the frame
    for a, side in zip(gt["annotations"][:4], ("left", "right", "top", "bottom")):
        w, h = a["bbox"][2:]
        x, y = {"left": (-w / 2, 100.0), "right": (640 - w / 2, 100.0), "top": (300.0, -h / 2),
                "bottom": (300.0, 360 - h / 2)}[side]  # half the box beyond the edge
        dx, dy = x - a["bbox"][0], y - a["bbox"][1]
        a["bbox"] = [x, y, a["bbox"][2], a["bbox"][3]]
        kp = np.reshape(a["keypoints"], (-1, 3))
        kp[:, 0] += np.where(kp[:, 2] > 0, dx, 0)
        kp[:, 1] += np.where(kp[:, 2] > 0, dy, 0)
        a["keypoints"] = kp.ravel().tolist()
    (root / "frames.json").write_text(json.dumps(gt))
    return root


@pytest.mark.parametrize("augment, downscale_mode", [(True, "resolution"), (True, "size"), (False, "resolution")])
def test_the_window_crops_are_todays_crops_pixel_for_pixel(frames, augment, downscale_mode):
    d = PoseDataset(frames / "frames.json", images_root=frames, augment=augment, downscale_mode=downscale_mode,
                    downscale_p=0.7, half_body_p=0.3)
    flips = downs = 0
    for epoch in (0, 1):
        d.set_epoch(epoch)
        for i in range(len(d)):
            got, kp = d.crop(i)
            ref, ref_kp = _reference_crop(d, i)
            assert got.dtype == ref.dtype and got.shape == ref.shape == (256, 192, 3)
            assert np.array_equal(got, ref), (epoch, i, int((got != ref).sum()))
            assert np.array_equal(kp, ref_kp), (epoch, i)
    # the cases the test is for did occur
    for epoch in (0, 1):
        d.set_epoch(epoch)
        for i in range(len(d)):
            k, r = d.samples[i]
            rng = np.random.default_rng(np.random.SeedSequence([d.seed, d.epoch, i]))
            if d.augment and rng.random() < d.half_body_p:
                _half_body_box(np.asarray(d.persons.annotation_records[r]["keypoints"], float).reshape(-1, 3), rng)
            t = d.transform()
            t.set_random_seed(int(rng.integers(2 ** 31)))
            out = apply_to_annotations(t, shape_only((360, 640, 3)), [d.persons.annotation_records[r]])
            names = [n for n, _ in out.applied]
            flips += "HorizontalFlipKeypoints" in names
            downs += "AerialDownscale" in names
    if augment:
        assert flips > 10 and downs > 10, (flips, downs)


def _normalised_by_arithmetic(crop_rgb: np.ndarray) -> np.ndarray:
    """The ImageNet normalisation as it was computed before the lookup table: three float32 passes."""
    from flypose_data.train.pose import MEAN, STD

    return ((crop_rgb.astype(np.float32) / 255.0 - MEAN) / STD).transpose(2, 0, 1)


def test_the_normalisation_lookup_gives_the_arithmetic_values():
    """Every uint8 value of every channel, a crop, its BGR twin and a batch: the same float32 bytes."""
    from flypose_data.train.pose import normalise, normalise_bgr

    every = np.repeat(np.arange(256, dtype=np.uint8), 3).reshape(16, 16, 3)
    rng = np.random.default_rng(0)
    crop = rng.integers(0, 256, (256, 192, 3), dtype=np.uint8)
    for rgb in (every, crop, np.ascontiguousarray(every[:, :, ::-1])):
        want = _normalised_by_arithmetic(rgb)
        assert np.array_equal(normalise(rgb), want)
        assert np.array_equal(normalise_bgr(np.ascontiguousarray(rgb[:, :, ::-1])), want)
    batch = rng.integers(0, 256, (5, 256, 192, 3), dtype=np.uint8)
    got = normalise_bgr(batch)
    assert got.shape == (5, 3, 256, 192) and got.flags["C_CONTIGUOUS"]
    for i in range(5):
        assert np.array_equal(got[i], _normalised_by_arithmetic(batch[i, :, :, ::-1]))


def test_the_dataset_item_is_unchanged(frames):
    """The whole item (normalised pixels, heatmap targets, weights) from the new crops."""
    import torch

    from flypose_data.train.pose import HEATMAP_SIZE, encode_heatmaps, heatmap_scale

    d = PoseDataset(frames / "frames.json", images_root=frames, augment=True)
    for i in range(0, len(d), 7):
        item = d[i]
        crop, kps = _reference_crop(d, i)
        hm = kps.copy()
        hm[:, :2] *= heatmap_scale()
        targets, weights = encode_heatmaps(hm, HEATMAP_SIZE, d.sigma)
        assert torch.equal(item["pixel_values"], torch.from_numpy(_normalised_by_arithmetic(crop)))
        assert torch.equal(item["targets"], torch.from_numpy(targets)) and torch.equal(item["weights"], torch.from_numpy(weights))


def test_the_frame_cache_and_the_frame_grouped_order_change_no_item(frames):
    """FrameGroupedSampler: every person once an epoch, each frame's persons one after another,
    the order fixed by (seed, epoch); items read through the cache are the uncached ones."""
    from flypose_data.train.pose import FrameGroupedSampler

    d = PoseDataset(frames / "frames.json", images_root=frames, augment=True)
    cold = PoseDataset(frames / "frames.json", images_root=frames, augment=True, frame_cache=0)
    s = FrameGroupedSampler(d)
    order = list(s)
    assert sorted(order) == list(range(len(d))) and len(s) == len(d)
    frame_of = [d.samples[i][0] for i in order]
    runs = [f for j, f in enumerate(frame_of) if j == 0 or f != frame_of[j - 1]]
    assert len(runs) == len(set(frame_of))  # one run per frame
    assert list(FrameGroupedSampler(d)) == order
    s.set_epoch(1)
    assert list(s) != order and sorted(s) == sorted(order)
    for i in order[:30]:
        a, ka = d.crop(i)
        b, kb = cold.crop(i)
        assert np.array_equal(a, b) and np.array_equal(ka, kb)
    assert len(d._frames) <= d.frame_cache and not cold._frames


def _exif_orientation_segment(orientation: int) -> bytes:
    """An APP1 'Exif' segment whose IFD0 holds only the orientation tag (little-endian TIFF)."""
    import struct

    tiff = b"II*\x00" + struct.pack("<I", 8) + struct.pack("<H", 1) + struct.pack("<HHIHH", 0x0112, 3, 1, orientation, 0)
    tiff += struct.pack("<I", 0)
    body = b"Exif\x00\x00" + tiff
    return b"\xff\xe1" + struct.pack(">H", len(body) + 2) + body


def test_a_decoded_window_is_that_window_of_opencvs_frame(frames):
    """RegionDecoder.window against cv2.imread's whole frame, byte for byte, on windows anywhere
    (every edge and corner too, and 1 px ones); without its margin most windows differ at their
    edges (seen: 36 of 322 equal), where chroma upsampling reads across the region's edge."""
    from flypose_data.utils.jpeg_region import region_decoder

    decoder = region_decoder()
    assert decoder is not None, "no libturbojpeg 3: pip install flypose-data[fastjpeg] (the test extra has it)"
    rng = np.random.default_rng(1)
    for path in sorted(frames.glob("*.jpg")):
        data, full = path.read_bytes(), cv2.imread(str(path))
        h, w = full.shape[:2]
        windows = [(0, 0, w, h), (0, 0, 1, 1), (w - 1, h - 1, w, h), (0, h - 9, 37, h), (w - 21, 0, w, 50)]
        for _ in range(20):
            x0, y0 = int(rng.integers(0, w - 1)), int(rng.integers(0, h - 1))
            windows.append((x0, y0, int(rng.integers(x0 + 1, w + 1)), int(rng.integers(y0 + 1, h + 1))))
        assert decoder.size(data) == (w, h)
        for x0, y0, x1, y1 in windows:
            got = decoder.window(data, x0, y0, x1, y1)
            assert got is not None and np.array_equal(got, full[y0:y1, x0:x1]), (path.name, x0, y0, x1, y1)
    # a grey JPEG, and one with 4:4:4 chroma: OpenCV's three channels too
    for data in (cv2.imencode(".jpg", cv2.cvtColor(full, cv2.COLOR_BGR2GRAY))[1].tobytes(),
                 cv2.imencode(".jpg", full, [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444])[1].tobytes()):
        opencv = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        assert decoder.size(data) == (w, h)
        for x0, y0, x1, y1 in windows:
            assert np.array_equal(decoder.window(data, x0, y0, x1, y1), opencv[y0:y1, x0:x1]), (x0, y0, x1, y1)


def test_window_decoded_crops_are_the_whole_frame_crops_pixel_for_pixel(frames, monkeypatch):
    """Every crop made from a decode of its window only (libjpeg-turbo 3's cropping region) holds
    the bytes of the Compose on OpenCV's whole RGB frame: flips, downscales, persons across every
    edge. The test extra installs a libturbojpeg 3 (the turbojpeg wheel's)."""
    from flypose_data.utils import jpeg_region

    decoder = jpeg_region.region_decoder()
    assert decoder is not None, "no libturbojpeg 3: pip install flypose-data[fastjpeg] (the test extra has it)"
    calls = []
    real = jpeg_region.RegionDecoder.window
    monkeypatch.setattr(jpeg_region.RegionDecoder, "window", lambda self, *a: calls.append(a) or real(self, *a))
    d = PoseDataset(frames / "frames.json", images_root=frames, augment=True, downscale_p=0.7, region_decode=True,
                    frame_cache=0)
    for epoch in (0, 1):
        d.set_epoch(epoch)
        for i in np.random.default_rng(epoch).permutation(len(d)).tolist():
            d._last_file = None  # as in a shuffled epoch: the previous person was of another frame
            got, kp = d.crop(i)
            ref, ref_kp = _reference_crop(d, i)
            assert np.array_equal(got, ref), (epoch, i, int((got != ref).sum()))
            assert np.array_equal(kp, ref_kp), (epoch, i)
    assert len(calls) > 1.5 * len(d)  # (a crop wholly beyond its frame needs no pixels)


def test_a_window_decode_that_stops_gives_the_whole_frame_crop(frames, monkeypatch):
    """Where the decoder stops inside a file (a decoder warning, a region it refuses), the crop is
    the one a whole-frame run makes: the same params, not a second draw of the Compose."""
    from flypose_data.utils import jpeg_region

    assert jpeg_region.region_decoder() is not None, "no libturbojpeg 3: pip install flypose-data[fastjpeg]"
    monkeypatch.setattr(jpeg_region.RegionDecoder, "window", lambda self, *a: None)
    d = PoseDataset(frames / "frames.json", images_root=frames, augment=True, downscale_p=0.7, region_decode=True,
                    frame_cache=0)
    plain = PoseDataset(frames / "frames.json", images_root=frames, augment=True, downscale_p=0.7, region_decode=False,
                        frame_cache=0)
    for i in range(len(d)):
        d._last_file = None  # the window path is tried for every person
        got, kp = d.crop(i)
        want, want_kp = plain.crop(i)
        assert np.array_equal(got, want) and np.array_equal(kp, want_kp), i


def test_the_window_decoder_leaves_to_opencv_what_it_would_read_otherwise(frames, tmp_path):
    """An EXIF orientation (OpenCV turns the frame), a progressive JPEG, a PNG, a truncated file:
    whole-frame decodes, with the usual error for the truncated one."""
    import shutil

    from flypose_data.utils.errors import FlyposeError
    from flypose_data.utils.jpeg_region import exif_orientation, region_decoder

    decoder = region_decoder()
    assert decoder is not None, "no libturbojpeg 3: pip install flypose-data[fastjpeg] (the test extra has it)"
    plain = next(frames.glob("*.jpg")).read_bytes()
    turned = plain[:2] + _exif_orientation_segment(6) + plain[2:]
    assert exif_orientation(plain) is None and exif_orientation(turned) == 6
    assert decoder.size(plain) == (640, 360) and decoder.size(turned) is None
    assert decoder.size(plain[:2] + _exif_orientation_segment(1) + plain[2:]) == (640, 360)
    assert decoder.size(cv2.imencode(".png", np.zeros((4, 4, 3), np.uint8))[1].tobytes()) is None
    frame = cv2.imread(str(next(frames.glob("*.jpg"))))
    progressive = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1].tobytes()
    assert decoder.size(progressive) is None and decoder.size(cv2.imencode(".jpg", frame)[1].tobytes()) == (640, 360)
    for f in frames.iterdir():
        shutil.copy(f, tmp_path / f.name)
    d = PoseDataset(tmp_path / "frames.json", images_root=tmp_path, augment=False, region_decode=True)
    k, _ = d.samples[0]
    name = d.persons.image_records[k]["file_name"]
    (tmp_path / name).write_bytes(plain[: len(plain) // 2])
    with pytest.raises(FlyposeError, match="truncated"):
        d.crop(0)
