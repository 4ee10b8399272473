"""annotate at scale: tasks for 10k images with predictions, push and pull of 1,000 tasks through a
live Label Studio (started here with scripts/label-studio.sh), and the import of a 10k-task export.

    python benchmarks/annotate.py [--images 10000] [--live 1000] [--persons 8]

Prints seconds and tasks/s per stage. The live stage needs scripts/label-studio.sh's venv and
label-studio-sdk in this environment (`pip install -e '.[annotate]'`); --live 0 skips it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks._util import peak_rss_mb  # noqa: E402
from flypose_data.annotate.labelstudio import make_tasks, read_export  # noqa: E402
from flypose_data.annotate.roundtrip import import_corrections  # noqa: E402
from flypose_data.core import PersonSet, coco_document  # noqa: E402


def synthetic(n_images: int, persons: int, seed: int = 0) -> tuple[PersonSet, list[dict]]:
    """A pose set of n_images 1920x1080 images with `persons` each, and results around it."""
    rng = np.random.default_rng(seed)
    images, anns, results = [], [], []
    for i in range(1, n_images + 1):
        images.append({"id": i, "file_name": f"bench/{i:06d}.jpg", "width": 1920, "height": 1080})
        for _ in range(persons):
            x, y, w, h = rng.uniform(0, 1800), rng.uniform(0, 950), rng.uniform(10, 100), rng.uniform(20, 120)
            kp = np.zeros((17, 3))
            kp[:, 0], kp[:, 1] = rng.uniform(x, x + w, 17), rng.uniform(y, y + h, 17)
            kp[:, 2] = rng.choice([1, 2], 17)
            anns.append({"id": len(anns) + 1, "image_id": i, "category_id": 1, "bbox": [x, y, w, h], "area": w * h,
                         "iscrowd": 0, "keypoints": kp.ravel().tolist(), "num_keypoints": 17})
            kp[:, 2] = rng.uniform(0, 1, 17)
            results.append({"image_id": i, "category_id": 1, "bbox": [x + 1, y, w, h], "score": float(rng.uniform(0.3, 1)),
                            "keypoints": kp.ravel().tolist()})
    return PersonSet.from_coco(coco_document(images, anns)), results


def exported(tasks: list[dict]) -> list[dict]:
    """Tasks as a JSON export holds them after a person saved each (the pre-filled result unchanged)."""
    return [{"id": k, "data": t["data"], "drafts": [], "predictions": [],
             "annotations": [{"id": k, "completed_by": 1, "result": t["annotations"][0]["result"], "was_cancelled": False,
                              "ground_truth": False, "lead_time": 3.0, "updated_by": 1,
                              "created_at": "2026-12-01T10:00:00Z", "updated_at": "2026-12-01T10:00:03Z"}]}
            for k, t in enumerate(tasks)]


def timed(label: str, n: int, fn):
    t0 = time.perf_counter()
    out = fn()
    dt = time.perf_counter() - t0
    print(f"{label:<44} {dt:8.2f} s  {n / dt:9.0f} tasks/s")
    return out


def live(n: int, persons: int, work: Path) -> None:
    from flypose_data.annotate.client import connect, export_tasks, push

    root = work / "root"
    (root / "bench").mkdir(parents=True)
    base, _ = synthetic(n, persons, seed=1)
    base.source = str(work / "base.json")
    base.save(base.source)
    urls = [f"/data/local-files/?d={im['file_name']}" for im in base.image_records]
    tasks = make_tasks(base, urls)
    out = subprocess.run(["bash", str(REPO / "scripts/label-studio.sh"), "start", "--root", str(root), "--data",
                          str(work / "ls"), "--port", "8093"], capture_output=True, text=True, timeout=900)
    if out.returncode:
        sys.exit(out.stderr[-2000:])
    info = dict(line.split(" ", 1) for line in out.stdout.strip().splitlines())
    try:
        server = connect(info["url"], Path(info["token_file"]).read_text())
        timed(f"push {n} tasks (pre-filled, {persons} persons)", n, lambda: push(server, tasks, "bench", root))
        exp, annotators = timed(f"pull: export {n} tasks", n, lambda: export_tasks(server, "bench"))
        timed("pull: read back (pre-filled, none saved)", n,
              lambda: import_corrections(exp, base, "live", annotators=annotators))
    finally:
        subprocess.run(["bash", str(REPO / "scripts/label-studio.sh"), "stop", "--data", str(work / "ls")], timeout=60)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--images", type=int, default=10_000)
    ap.add_argument("--live", type=int, default=1_000)
    ap.add_argument("--persons", type=int, default=8)
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores; {args.persons} persons x 17 keypoints per image")
    persons, results = synthetic(args.images, args.persons)
    urls = [f"/data/local-files/?d={im['file_name']}" for im in persons.image_records]
    timed(f"tasks with predictions, {args.images} images", args.images,
          lambda: make_tasks(persons, urls, results=results))
    tasks = make_tasks(persons, urls)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        path = work / "export.json"
        path.write_text(json.dumps(exported(tasks)))
        persons.source = str(work / "base.json")
        persons.save(persons.source)
        base = PersonSet.from_coco(persons.source)
        corrected, log = timed(f"import of a {args.images}-task export", args.images,
                               lambda: import_corrections(read_export(path), base, str(path)))
        assert log["summary"]["unchanged"] == len(base.annotation_records), log["summary"]
        if args.live:
            live(args.live, args.persons, work)
    print(f"peak memory {peak_rss_mb():.0f} MiB")


if __name__ == "__main__":
    main()
