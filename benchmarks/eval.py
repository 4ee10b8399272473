"""flypose-data eval against pycocotools on a dense aerial scene and a COCO-val-like set.

    python benchmarks/eval.py [--scale 1.0] [--cases dense,cocoval] [--types bbox,keypoints]

Cases: dense = 1,000 images x 150 persons; cocoval = 5,000 images, ~36k persons. Each engine runs
in its own child process so its peak memory is its own; a child's time counts its imports, with
bytecode cached as an installed package has it (benchmarks/_util.py). With --repeat N the two
engines run in turn N times and the medians are printed. Prints time, peak RSS and the ratio.
Targets: at least 20x faster than pycocotools on the dense scene (1,000 and 250 images), no more memory,
and within 1.5x of a process that only parses the two files with orjson (printed beside it, with
a process that parses them the same way and hands them to hotcoco with no check and no extra: what
any evaluation on an orjson parse and this engine costs at least; and hotcoco reading the two files
with its own parser, with nothing else).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import installed_python_env, ratio_spread  # noqa: E402

CASES = {"dense": dict(n_images=1000, persons_per_image=(140, 160), size_range=(4.0, 40.0)),
         "cocoval": dict(n_images=5000, persons_per_image=7.2, size_range=(8.0, 400.0), empty_fraction=0.45)}


def child(engine: str, gt_path: str, dt_path: str, iou_type: str) -> None:
    t = time.perf_counter()
    if engine == "ours":
        from flypose_data.quality.evaluate import evaluate

        stats = evaluate(gt_path, dt_path, iou_type).stats
    elif engine == "parse":  # the floor: a process that only parses its two inputs
        import orjson

        for path in (gt_path, dt_path):
            with open(path, "rb") as fh:
                orjson.loads(fh.read())
        stats = []
    elif engine == "engine":  # the same parse, then hotcoco on it: no check, no extra, no column
        import gc

        import orjson
        from hotcoco import COCO

        gc.disable()  # as evaluate() runs
        with open(gt_path, "rb") as fh:
            data = orjson.loads(fh.read())
        data["images"] = [{"id": im["id"]} for im in data["images"]]  # as ours: the engine needs the ids only
        gt = COCO(data)
        del data
        with open(dt_path, "rb") as fh:
            results = orjson.loads(fh.read())
        # as ours: only each image's top maxDets (20, the keypoint default) reach the engine, the
        # rest change no number (pycocotools' stable sort)
        per_image: dict = {}
        for r in results:
            per_image.setdefault(r["image_id"], []).append(r)
        results = [r for rs in per_image.values() for r in sorted(rs, key=lambda r: -r["score"])[:20]]
        dt = gt.loadRes(results)
        stats = hotcoco_stats(gt, dt, iou_type)
    elif engine == "engine_files":  # hotcoco reading both files itself (its Rust parser), nothing else
        from hotcoco import COCO

        gt = COCO(gt_path)
        dt = gt.loadRes(dt_path).cap_detections_per_image(20)  # each image's top 20, as ours
        stats = hotcoco_stats(gt, dt, iou_type)
    else:
        from pycocotools.coco import COCO
        from pycocotools.cocoeval import COCOeval

        with contextlib.redirect_stdout(io.StringIO()):
            gt = COCO(gt_path)
            ev = COCOeval(gt, gt.loadRes(dt_path), iou_type)
            ev.evaluate()
            ev.accumulate()
            ev.summarize()
        stats = [float(v) for v in ev.stats]
    print(json.dumps({"seconds": time.perf_counter() - t, "stats": stats, "rss_mb": peak_mb()}))


def hotcoco_stats(gt, dt, iou_type: str) -> list[float]:
    """hotcoco's evaluate, accumulate and summarize at its defaults: the 12 stats."""
    from hotcoco import COCOeval

    with contextlib.redirect_stdout(io.StringIO()):
        ev = COCOeval(gt, dt, iou_type)
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return [float(v) for v in ev.stats]


def peak_mb() -> float:
    """VmHWM: this process's own peak since exec (ru_maxrss would count the forking parent's pages)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scale", type=float, default=1.0, help="fraction of each case's images")
    ap.add_argument("--cases", default="dense,cocoval")
    ap.add_argument("--types", default="bbox,keypoints")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each engine, in turn; medians are printed")
    ap.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(*args.child)
        return
    from flypose_data.sources.synthetic import detections, person_set

    with tempfile.TemporaryDirectory() as tmp:
        env = installed_python_env(str(Path(tmp) / "pycache"))
        subprocess.run([sys.executable, "-c", "import flypose_data.quality.evaluate, hotcoco, pycocotools.cocoeval"],
                       check=True, env=env)  # fills the bytecode cache
        for case in args.cases.split(","):
            for iou_type in args.types.split(","):
                spec = dict(CASES[case])
                spec["n_images"] = max(1, int(spec["n_images"] * args.scale))
                kp = iou_type == "keypoints"
                gt = person_set(seed=1, keypoints=kp, **spec)
                dets = detections(gt, seed=1, keypoints=kp)
                gt_path, dt_path = Path(tmp) / "gt.json", Path(tmp) / "dt.json"
                gt_path.write_text(json.dumps(gt))
                dt_path.write_text(json.dumps(dets))
                runs: dict[str, list[dict]] = {"ours": [], "parse": [], "engine": [], "engine_files": [], "pycocotools": []}
                for _ in range(args.repeat):
                    for engine in runs:
                        out = subprocess.run([sys.executable, __file__, "--child", engine, str(gt_path), str(dt_path),
                                              iou_type], check=True, capture_output=True, text=True, env=env).stdout
                        runs[engine].append(json.loads(out.strip().splitlines()[-1]))
                o, r, p, e, f = (median_run(runs[e]) for e in ("ours", "pycocotools", "parse", "engine", "engine_files"))
                diff, engine_diff, files_diff = (stat_diff(x, r) for x in (o, e, f))
                each = ""
                if args.repeat > 1:
                    ours_s = ", ".join(f"{x['seconds']:.2f}" for x in runs["ours"])
                    ref_s = ", ".join(f"{x['seconds']:.1f}" for x in runs["pycocotools"])
                    seconds = {k: [x["seconds"] for x in v] for k, v in runs.items()}
                    each = (f" | runs: ours {ours_s} s; pycocotools {ref_s} s | against the parse round by round: ours "
                            f"{ratio_spread(seconds['ours'], seconds['parse'])}, hotcoco alone "
                            f"{ratio_spread(seconds['engine'], seconds['parse'])}")
                print(f"{case:<8} {iou_type:<9} {len(gt['images']):>5} images {len(gt['annotations']):>7} persons "
                      f"{len(dets):>7} dets | flypose-data {o['seconds']:7.2f} s {o['rss_mb']:6.0f} MiB | "
                      f"pycocotools {r['seconds']:7.2f} s {r['rss_mb']:6.0f} MiB | "
                      f"{r['seconds'] / o['seconds']:5.1f}x faster | max |stat diff| {diff:.1e} | orjson parse of both "
                      f"files {p['seconds']:.2f} s: ours {o['seconds'] / p['seconds']:.2f}x it; that parse then "
                      f"hotcoco alone (no check, no extra; max |stat diff| {engine_diff:.1e}) {e['seconds']:.2f} s, "
                      f"{e['seconds'] / p['seconds']:.2f}x it; hotcoco reading the files itself {f['seconds']:.2f} s, "
                      f"{f['seconds'] / p['seconds']:.2f}x it (max |stat diff| "
                      f"{files_diff:.1e}){each}", flush=True)


def stat_diff(run: dict, reference: dict) -> float:
    """The largest difference between a run's stats and the reference's."""
    return max(abs(a - b) for a, b in zip(run["stats"], reference["stats"]))


def median_run(runs: list[dict]) -> dict:
    """The run of median time (its memory and stats with it)."""
    return sorted(runs, key=lambda x: x["seconds"])[len(runs) // 2]


if __name__ == "__main__":
    main()
