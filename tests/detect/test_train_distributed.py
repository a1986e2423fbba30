"""DDP smoke test: ``torchrun`` with 2 CPU processes (gloo) trains and checkpoints once."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from payload_app.detect.checkpoint import load_checkpoint
from tests.detect.test_data_toy import make_toy_dataset

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_torchrun_two_gloo_processes(tmp_path: Path, free_tcp_port: Callable[[], int]) -> None:
    data = make_toy_dataset(tmp_path / "ds", n_frames=8)
    out = tmp_path / "run"
    cmd = [
        sys.executable, "-m", "torch.distributed.run",
        "--nnodes", "1", "--nproc-per-node", "2",
        "--master-addr", "127.0.0.1", "--master-port", str(free_tcp_port()),
        "-m", "payload_app", "train", "--data", str(data), "--out", str(out),
        "--preset", "test_tiny", "--device", "cpu", "--workers", "0", "--optimizer", "adamw",
        "--epochs", "2", "--batch-size", "1", "--split-mode", "random", "--split-fractions", "0.75,0.25,0",
        "--log-every", "1", "--no-progress", "--no-tensorboard",
    ]  # fmt: skip
    env = {**os.environ, "GLOO_SOCKET_IFNAME": "lo", "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "rank 1/2" in proc.stderr and "backend gloo" in proc.stderr
    assert proc.stdout.count("trained 6 steps") == 1  # only rank 0 reports
    with (out / "steps.csv").open() as f:
        steps = list(csv.DictReader(f))
    # 6 training frames, 1 per process per step, 2 processes: 3 steps per epoch.
    assert [(int(r["step"]), int(r["epoch"])) for r in steps] == [(1, 1), (2, 1), (3, 1), (4, 2), (5, 2), (6, 2)]
    last = load_checkpoint(out / "last.pt")
    assert last.extra["train_state"]["step"] == 6
    assert (out / "best.pt").exists() and (out / "curves.png").exists()
