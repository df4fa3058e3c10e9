"""The loss curves of the same short training on two devices (CPU and GPU), side by side.

Renders a small synthetic scene (160x120, ``geoloc synth``'s size), then trains
configs/tiny.yaml for ``--steps`` steps with the same seed on each device in ``--devices``
(fp32; on CUDA, TF32 off, so both compute in full float32), from the same initial weights and
the same batches, and compares the per-step training losses of ``train_log.csv``. Differences
come from the order of floating-point sums in each device's kernels; they grow as training
amplifies them, so the early steps say most about agreement.

    python benchmarks/device_agreement.py [--devices cpu cuda] [--steps 50] [--smoke]

Without CUDA the default devices are ``cpu cpu``: two runs on the CPU, which must agree
exactly. ``--smoke`` runs the same comparison for 2 steps on a smaller scene in seconds (a
check that the script works). The last line printed is one JSON object (``max_rel_diff``,
``rel_diff_at_step``, the curves).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import tempfile
from pathlib import Path

from _smoke import parse_with_smoke

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.openmp import bound_spin_waiting

bound_spin_waiting()  # before torch loads: OpenMP threads spin only briefly (geoloc.openmp)

import torch

from geoloc.data.synth import SynthConfig, synthesize_scene
from geoloc.runtime.config import load_config
from geoloc.training import train

REPO = Path(__file__).resolve().parents[1]
SMOKE = {"steps": 2, "frames": 8}
"""``--smoke``'s defaults: 2 training steps on sequences of 8 frames."""


def _curve(run: Path) -> list[float]:
    with (run / "train_log.csv").open() as f:
        return [float(row["loss"]) for row in csv.DictReader(f)]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    other = "cuda" if torch.cuda.is_available() else "cpu"
    p.add_argument("--devices", nargs=2, default=["cpu", other], help=f"default: cpu {other}")
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--frames", type=int, default=40, help="frames per synthetic sequence")
    args = parse_with_smoke(p, SMOKE)
    torch.backends.cuda.matmul.allow_tf32 = False
    torch.backends.cudnn.allow_tf32 = False
    curves = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "scenes"
        synthesize_scene(
            root,
            SynthConfig(name="check", train_seqs=2, val_seqs=0, test_seqs=1, frames=args.frames),
        )
        for k, device in enumerate(args.devices):
            cfg = load_config(
                REPO / "configs" / "tiny.yaml",
                {
                    "data": {"frame_cache": "off"},
                    "train": {
                        "device": device,
                        "max_steps": args.steps,
                        "checkpoint_every": args.steps,
                        "validate_every": None,
                        "log_every": 1,
                    },
                },
            )
            run = Path(tmp) / f"run-{k}-{device}"
            train(cfg, dataset="7scenes", root=root, scene="check", out=run, progress=False)
            curves[f"{k}:{device}"] = _curve(run)
    a, b = curves.values()
    rel = [abs(x - y) / max(abs(x), 1e-12) for x, y in zip(a, b, strict=True)]
    marks = sorted({1, 5, 10, 25, args.steps} & set(range(1, args.steps + 1)))
    result = {
        "benchmark": "device_agreement",
        "smoke": args.smoke,
        "devices": args.devices,
        "steps": args.steps,
        "max_rel_diff": float(f"{max(rel):.3g}"),
        "rel_diff_at_step": {str(s): float(f"{rel[s - 1]:.3g}") for s in marks},
        "loss_first": [round(a[0], 4), round(b[0], 4)],
        "loss_last": [round(a[-1], 4), round(b[-1], 4)],
        "curves": {k: [round(v, 4) for v in c] for k, c in curves.items()},
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
