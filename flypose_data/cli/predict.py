"""predict: the top-down pipeline on images, videos and streams."""

from __future__ import annotations

from pathlib import Path

import click

from .options import images_root_option
from .output import warn


@click.command("predict")
@click.argument("source")
@click.option("--detector", "detector_path", type=click.Path(path_type=Path), help="A detector checkpoint folder or .onnx.")
@click.option("--pose", "pose_path", type=click.Path(path_type=Path), help="A pose checkpoint folder or .onnx.")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="COCO results .json.")
@click.option("--render", "render_out", type=click.Path(path_type=Path), help="Overlays: a folder of PNGs, or a video file for a video source.")
@images_root_option("For a COCO file that is not a built set.")
@click.option("--det-threshold", type=click.FloatRange(0, 1), default=0.7, show_default=True)
@click.option("--nms", "nms_iou", type=click.FloatRange(0, 1), default=0.3, show_default=True,
              help="IoU of the NMS after the detector.")
@click.option("--kpt-threshold", type=click.FloatRange(0, 1), default=0.2, show_default=True)
@click.option("--det-size", type=click.IntRange(min=32), help="Input side of a detector checkpoint (default: the "
                                                            "size it was trained at).")
@click.option("--padding", type=click.FloatRange(min=0, min_open=True),
              help="Pose crop padding (default: the model's own, saved with it; else 1.1, the released model's).")
@click.option("--convention", type=click.Choice(["udp", "flypose-reference"]),
              help="Crop, decode and box post-processing: 'udp' (models trained here, the default) or "
                   "'flypose-reference' (the authors' inference code, for their released ONNX files).")
@click.option("--flip-test", is_flag=True, help="Average each crop with its mirror (slower).")
@click.option("--batch", type=click.IntRange(min=1), default=64, show_default=True, help="Most person crops per pose call.")
@click.option("--max-frames", type=click.IntRange(min=1), help="Stop after N frames (streams run until Ctrl-C otherwise).")
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu", show_default=True)
def predict_cmd(source, detector_path, pose_path, output, render_out, images_root, det_threshold, nms_iou,
                kpt_threshold, det_size, padding, convention, flip_test, batch, max_frames, device):
    """Detector then pose on SOURCE: an image, a folder, a COCO file or built set, a video, or a stream URL."""
    import hashlib

    from ..utils.io import atomic_write_bytes, check_outputs, check_outside, dumps_json, write_json
    from ..predict.models import load_detector, load_pose
    from ..core.identity import frames_file
    from ..predict.pipeline import is_stream, predict

    frames_path = frames_file(output)
    check_outputs({"-o": output, "its frames file": frames_path},
                  {"--detector": detector_path, "--pose": pose_path, **({} if is_stream(source) else {"SOURCE": source})})
    check_outside({"-o": output}, {"--detector": detector_path, "--pose": pose_path})
    if pose_path:
        from ..predict.models import resolve_setting

        convention, said = resolve_setting(pose_path, "convention", convention, "udp", "--convention")
        warn([w for w in (resolve_setting(pose_path, "padding", padding, None, "--padding")[1], said) if w])
    convention = convention or "udp"
    detector = load_detector(detector_path, det_size, device) if detector_path else None
    pose = load_pose(pose_path, device, padding=padding, flip_test=flip_test, batch=batch,
                     convention=convention) if pose_path else None
    res = predict(source, detector, pose, images_root=images_root, det_threshold=det_threshold, nms_iou=nms_iou,
                  kpt_threshold=kpt_threshold, max_frames=max_frames, render=render_out, convention=convention)
    warn([f"frame {f['id']} not predicted: {f['error']}" for f in res.frames if "error" in f])
    warn([line for line in [res.nothing_kept_line(det_threshold)] if line])
    # The two files belong together: the previous run's frames file goes first, so a kill between
    # the writes never leaves it beside these results, and the new one records the results' hash.
    frames_path.unlink(missing_ok=True)
    results_bytes = dumps_json(res.results)
    atomic_write_bytes(output, results_bytes)
    # res.meta: a COCO source's set identity (core.identity), so consumers can tell which set these are about
    write_json(frames_path, {"source": source, "frames": res.frames, "dropped_frames": res.dropped_frames,
                             "results_sha256": hashlib.sha256(results_bytes).hexdigest(),
                             **({"det_threshold": det_threshold, "below_threshold": res.below_threshold}
                                if detector is not None else {}), **res.meta}, indent=True)
    done = sum(1 for f in res.frames if "error" not in f)
    fps = done / res.seconds if res.seconds else 0.0
    behind = f", {res.dropped_frames} stream frame(s) dropped while behind" if res.dropped_frames else ""
    unread = f" ({len(res.frames) - done} not readable, listed in the frames file)" if done < len(res.frames) else ""
    click.echo(f"{done} frame(s){unread}, {len(res.results)} {res.kind} result(s) in {res.seconds:.1f} s "
               f"({fps:.1f} frames/s{behind}); wrote {output} and {frames_path}")
