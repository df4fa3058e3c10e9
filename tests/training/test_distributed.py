"""Two gloo processes (torchrun) train the same weights as one process on the same global batch.

BatchNorm is frozen (``model.freeze_bn``: running statistics, as SyncBatchNorm is GPU-only):
with batch statistics each process would normalize with its own half-batch and the runs would
differ by design. What remains different is the order of floating-point sums (the gradient
all-reduce averages two half-batch means instead of one full mean), so the weights agree to a
tolerance relative to how far training moved them, not bit for bit.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import torch

from geoloc.runtime import checkpoint as ck
from geoloc.runtime.config import load_config
from geoloc.training.distributed import Dist
from geoloc.training.loop import _build, _seed_all, train
from tests.workflow import REPO, SCENE, train_argv, write_config


def test_two_processes_match_one(scene_root: Path, tmp_path: Path) -> None:
    cfg = write_config(
        tmp_path / "c.yaml",
        model={"freeze_bn": True},
        train={"max_steps": 4, "batch_size": 4, "checkpoint_every": 4, "validate_every": None},
    )
    single = train(
        cfg, dataset="7scenes", root=scene_root, scene=SCENE, out=tmp_path / "one", progress=False
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc-per-node",
            "2",
            "-m",
            "geoloc",
            *train_argv(scene_root, cfg, tmp_path / "two"),
        ],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    two = ck.load_checkpoint(tmp_path / "two" / "last.pt")
    one = ck.load_checkpoint(single.last_checkpoint)
    assert two["step"] == one["step"] == 4 and two["world_size"] == 2 and len(two["rng"]) == 2
    # The weights before training, built as train() builds them.
    _seed_all(0)
    net, _ = _build(load_config(cfg), Dist(0, 1, 0, torch.device("cpu")))
    start = net.state_dict()
    moved = diff = 0.0
    for k, w1 in one["model"].items():
        if not w1.is_floating_point():
            assert torch.equal(w1, two["model"][k]), k
            continue
        moved += float((w1 - start[k]).square().sum())
        diff += float((two["model"][k] - w1).square().sum())
    # Adam moved the weights by ~lr per step; the two runs agree to 0.1% of that movement.
    assert moved > 0 and (diff / moved) ** 0.5 < 1e-3, (diff**0.5, moved**0.5)
    for k, v in one["loss"].items():
        torch.testing.assert_close(two["loss"][k], v, rtol=0, atol=1e-6)
