"""DDP for real (issue 21): `torchrun --nproc_per_node 2` on the CPU (gloo) over the sample. The two
processes train on different halves of each epoch, the main process alone logs, scores and saves,
and the checkpoint loads."""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys

import yaml


def test_two_processes_on_the_cpu_share_each_epoch_and_the_main_one_saves(tmp_path, built_sample):
    from flypose_data.train.models import build_detector

    config = tmp_path / "ddp.yaml"
    config.write_text(yaml.safe_dump({
        "name": "ddp", "build": str(built_sample), "train": "train", "eval": [{"set": "test-visdrone", "name": "V"}],
        "output": str(tmp_path / "run"), "model": {"size": "tiny"}, "input_size": 64, "epochs": 2, "batch_size": 2,
        "warmup_steps": 1, "ema": False, "loss": "giou", "seed": 0}))
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    with socket.socket() as s:  # a free port for the rendezvous (torchrun's --master_port 0 hangs)
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr",
                           "127.0.0.1", "--master_port", str(port), "-m", "flypose_data.cli", "train", "detector",
                           str(config)], capture_output=True, text=True, env=env, timeout=300)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-4000:]
    log = [json.loads(line) for line in (tmp_path / "run/log.jsonl").read_text().splitlines()]
    epochs = [e for e in log if "samples_per_process" in e]
    assert len(epochs) == 2
    n = epochs[0]["samples"]
    for e in epochs:
        assert e["processes"] == 2 and len(e["samples_per_process"]) == 2
        # each process its own share; together every sample of the epoch (the last batch padded)
        assert all(k >= n // 2 for k in e["samples_per_process"]) and e["distinct_samples"] == n
        assert sum(e["samples_per_process"]) - n < 2 * 2
    steps = [e["step"] for e in log if "loss" in e]
    per_epoch = math.ceil(n / (2 * 2))
    assert steps == list(range(1, 2 * per_epoch + 1))  # one log line per step: the main process's
    assert [e["epoch"] for e in log if "eval" in e] == [1, 2]
    assert out.count("trained ") == 1  # the summary comes from the main process only
    model = build_detector(checkpoint=tmp_path / "run/checkpoints/last")
    assert sum(p.numel() for p in model.parameters()) > 0
