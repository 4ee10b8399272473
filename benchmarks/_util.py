"""Shared helpers for the benchmark scripts: peak memory and tiny real image headers."""

from __future__ import annotations

import argparse
import resource
import struct
import sys


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, in MiB."""
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kb / 1024 if sys.platform != "darwin" else kb / 1024 / 1024


def installed_python_env(cache_dir: str) -> dict[str, str]:
    """The environment for a timed child process, with bytecode cached in `cache_dir` as an
    installed package has it (pip compiles at install). This machine sets PYTHONDONTWRITEBYTECODE,
    which made every child compile flypose-data's modules again (about 60 ms of each run)."""
    import os

    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = cache_dir
    return env


def jpeg_header(width: int, height: int) -> bytes:
    """A minimal baseline JPEG: SOI, JFIF APP0, SOF0 with the size, EOI. Header readers accept it."""
    app0 = b"\xff\xe0" + struct.pack(">H", 16) + b"JFIF\x00\x01\x01\x00\x00\x01\x00\x01\x00\x00"
    sof0 = b"\xff\xc0" + struct.pack(">HBHHB", 17, 8, height, width, 3) + b"\x01\x11\x00\x02\x11\x01\x03\x11\x01"
    return b"\xff\xd8" + app0 + sof0 + b"\xff\xd9"


def size_arguments(images: int, **counts: int) -> argparse.Namespace:
    """--images N, one --NAME N per count (e.g. annotations=1_500_000), and --workdir DIR."""
    from pathlib import Path

    ap = argparse.ArgumentParser()
    ap.add_argument("--images", type=int, default=images)
    for name, default in counts.items():
        ap.add_argument(f"--{name}", type=int, default=default)
    ap.add_argument("--workdir", type=Path, help="where the generated data goes (default: the temp folder)")
    return ap.parse_args()


def machine_line() -> str:
    """What the figures were measured on: CPU, cores, GPU, torch."""
    import os
    import platform

    import torch

    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    return f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, GPU {gpu}, torch {torch.__version__}"


def training_arguments(frames: int, steps: int):
    """--gpu, --frames, --workers, --steps for the training benchmarks; prints the machine line.
    Returns (args, gpu): gpu is True when --gpu was asked for and a CUDA device is there."""
    import os

    ap = argparse.ArgumentParser()
    ap.add_argument("--gpu", action="store_true", help="the S model on the GPU")
    ap.add_argument("--frames", type=int, default=frames)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--steps", type=int, default=steps)
    ap.add_argument("--rounds", type=int, default=3, help="rounds of loader figures, the kinds in turn within a "
                    "round; medians, ranges and the ratios round by round are printed")
    ap.add_argument("--gpu-rate", type=float, help="a measured training rate of one's own GPU (per second), for the "
                    "GPU arithmetic (default: the benchmark's stated estimate and its source)")
    args = ap.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import torch

    print(machine_line())
    if args.gpu and not torch.cuda.is_available():
        raise SystemExit("--gpu: no CUDA device here")
    return args


def measured_in_child(script: str, *args: object) -> float:
    """`python SCRIPT --measure ARGS...` in a process of its own, its last line a figure: one
    measurement's process state (decoder, allocator, forked loader workers) never reaches the
    next. Seen here: a bare cv2.imread loader ran at 131 crops/s alone and at 242 after the
    whole-frame one in the same process, with the same frames."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, script, "--measure", *map(str, args)], capture_output=True, text=True,
                         check=True)
    return float(out.stdout.strip().splitlines()[-1])


def measured_in_rounds(script: str, kinds: tuple[str, ...], rounds: int, *args: object) -> dict[str, list[float]]:
    """Each kind's figure (measured_in_child) `rounds` times, the kinds taken in turn within a
    round: a machine whose speed drifts (a shared VM here: one figure moved 2x between runs)
    moves every kind of a round alike, so the ratios of one round hold where the figures do not."""
    out: dict[str, list[float]] = {k: [] for k in kinds}
    for _ in range(rounds):
        for kind in kinds:
            out[kind].append(measured_in_child(script, kind, *args))
    return out


def spread(values: list[float], digits: int = 0) -> str:
    """'median (min-max over N rounds)', or the one figure."""
    from statistics import median

    if len(values) == 1:
        return f"{values[0]:.{digits}f}"
    return f"{median(values):.{digits}f} ({min(values):.{digits}f}-{max(values):.{digits}f})"


def ratio_spread(a: list[float], b: list[float]) -> str:
    """a / b round by round: 'median (min-max)' of the paired ratios."""
    return spread([x / y for x, y in zip(a, b)], 2) + "x"


def keep_freed_buffers(_worker_id: int = 0) -> None:
    """glibc keeps freed blocks of up to 64 MiB in the heap (no mmap, no trim), so the next frame's
    buffer is memory already mapped: a fresh 6 MB cv2.imread output otherwise costs ~1,500 page
    faults, whether it does depends on glibc's sliding mmap threshold, i.e. on what the process did
    before. A DataLoader worker_init_fn."""
    import ctypes

    libc = ctypes.CDLL("libc.so.6")
    libc.mallopt(-3, 64 << 20)   # M_MMAP_THRESHOLD
    libc.mallopt(-1, 256 << 20)  # M_TRIM_THRESHOLD


def second_epoch_rate(loader, count) -> float:
    """Items per second over a DataLoader's second epoch (the first starts its workers); `count(batch)`."""
    import time

    for _ in loader:
        pass
    t = time.perf_counter()
    n = sum(count(b) for b in loader)
    return n / (time.perf_counter() - t)


def time_steps(model, loss_of, clip: float, steps: int, device: str, lr: float = 1e-4) -> tuple[float, str]:
    """Median seconds of a full training step (forward under autocast on GPU, backward, clip,
    AdamW) after two warm-up steps, and the peak GPU memory as text ('' on CPU)."""
    import time

    import torch

    opt = torch.optim.AdamW(model.parameters(), lr=lr)
    if device == "cuda":
        torch.cuda.reset_peak_memory_stats()
    times = []
    for i in range(steps + 2):
        t = time.perf_counter()
        with torch.autocast(device_type=device, dtype=torch.bfloat16, enabled=device == "cuda"):
            loss = loss_of(model)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
        opt.step()
        opt.zero_grad()
        if device == "cuda":
            torch.cuda.synchronize()
        if i >= 2:
            times.append(time.perf_counter() - t)
    mem = f", peak {torch.cuda.max_memory_allocated() / 2**30:.2f} GiB" if device == "cuda" else ""
    return sorted(times)[len(times) // 2], mem
