"""Load a merged set of 1.5M annotations into PersonSet, against orjson.loads of the same file.

    python benchmarks/core.py [--images 100000] [--annotations 1500000] [--workdir DIR]

The file has the shape `flypose-data build` writes (image and annotation attributes included).
Each measurement runs in its own process, so the peak memory (VmHWM) is that step's alone.
Prints: the parse (GC on, and paused as the loader does), the PersonSet load (parse + checked
columns), to_pandas() of annotations and images (pandas imported first: its import alone takes
about 1.5 s). Target: the load within 2x of the parse.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import orjson

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import peak_rss_mb, size_arguments  # noqa: E402


def generate(path: Path, n_images: int, n_anns: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    sources = [f"src{s}" for s in range(10)]
    images = [{"id": i + 1, "file_name": f"{sources[i % 10]}/train/{i:08d}.jpg", "width": 1920, "height": 1080,
               "attributes": {"source": sources[i % 10], "split": "train", "modality": "rgb",
                              "original_file": f"{i:08d}.jpg", "source_image_id": i + 1,
                              **({"altitude_m": float(rng.integers(5, 120))} if i % 3 == 0 else {})}}
              for i in range(n_images)]
    owner = np.sort(rng.integers(1, n_images + 1, n_anns))
    xy = rng.uniform(0, 1000, (n_anns, 2)).round(2)
    wh = rng.uniform(2, 120, (n_anns, 2)).round(2)
    crowd = rng.random(n_anns) < 0.02
    anns = [{"id": j + 1, "image_id": int(owner[j]), "category_id": 1,
             "bbox": [float(xy[j, 0]), float(xy[j, 1]), float(wh[j, 0]), float(wh[j, 1])],
             "area": float(wh[j, 0] * wh[j, 1]), "iscrowd": int(crowd[j]),
             "attributes": {"source_class": "person", "source_id": j + 1,
                            **({"ignore_reason": "iscrowd"} if crowd[j] else {})}}
            for j in range(n_anns)]
    path.write_bytes(orjson.dumps({"info": {}, "licenses": [], "categories": [{"id": 1, "name": "person"}],
                                   "images": images, "annotations": anns}))


STEPS = {
    "parse": "import orjson; from pathlib import Path; d = orjson.loads(Path(PATH).read_bytes())",
    "parse_gc_paused": ("import gc, orjson; from pathlib import Path; gc.disable(); "
                        "d = orjson.loads(Path(PATH).read_bytes())"),
    "load": "from flypose_data.core import PersonSet; ps = PersonSet.from_coco(PATH)",
    "pandas": ("from flypose_data.core import PersonSet; ps = PersonSet.from_coco(PATH); import time, pandas; "
               "t = time.perf_counter(); a = ps.to_pandas(); i = ps.to_pandas('images'); "
               "print('TO_PANDAS', time.perf_counter() - t, len(a), len(i))"),
}


def run_step(name: str, path: Path) -> tuple[float, float, str]:
    code = (f"import sys, time; sys.path.insert(0, {str(Path(__file__).resolve().parent)!r}); "
            f"from _util import peak_rss_mb; PATH = {str(path)!r}; t0 = time.perf_counter(); "
            f"{STEPS[name]}; print('TIME', time.perf_counter() - t0); print('PEAK', peak_rss_mb())")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    vals = {line.split()[0]: line.split()[1:] for line in out.splitlines()}
    return float(vals["TIME"][0]), float(vals["PEAK"][0]), " ".join(vals.get("TO_PANDAS", []))


def main() -> None:
    args = size_arguments(100_000, annotations=1_500_000)
    with tempfile.TemporaryDirectory(dir=args.workdir) as tmp:
        path = Path(tmp) / "merged.json"
        t = time.perf_counter()
        generate(path, args.images, args.annotations)
        print(f"generated {path.stat().st_size / 2**20:.0f} MiB ({args.images} images, {args.annotations} "
              f"annotations) in {time.perf_counter() - t:.1f} s; generator peak {peak_rss_mb():.0f} MiB")
        parse_t, parse_m, _ = run_step("parse", path)
        paused_t, paused_m, _ = run_step("parse_gc_paused", path)
        load_t, load_m, _ = run_step("load", path)
        _, pandas_m, pandas = run_step("pandas", path)
        print(f"orjson.loads           {parse_t:6.2f} s  peak {parse_m:6.0f} MiB")
        print(f"orjson.loads, GC off   {paused_t:6.2f} s  peak {paused_m:6.0f} MiB")
        print(f"PersonSet.from_coco    {load_t:6.2f} s  peak {load_m:6.0f} MiB  ({load_t / parse_t:.2f}x the parse, "
              f"{load_t / paused_t:.2f}x the parse with the GC off)")
        secs, n_ann, n_img = pandas.split()
        print(f"to_pandas (both)       {float(secs):6.2f} s  peak {pandas_m:6.0f} MiB  ({n_ann} + {n_img} rows)")


if __name__ == "__main__":
    main()
