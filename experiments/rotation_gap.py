"""Where the demo's rotation errors come from: the log-quaternion's half-turn seam.

A network regresses ``log q`` on the hemisphere ``w >= 0``; a camera turned by nearly 180
degrees from the world frame (in the demo's room: one that faces the near wall) sits where
``log q`` jumps from ``+pi/2 a`` to ``-pi/2 a``, so nearly equal rotations have targets about
``pi`` apart. This script measures, on one or more ``geoloc demo`` folders:

- ``targets``: the share of training and test frames within 30 degrees of that seam (true
  rotation angle above 150 degrees), and the share of the consecutive pairs of training clips
  (the demo's spacing) whose ``log q`` differ by more than 1 (L1) although their rotations
  differ by less than 20 degrees: pairs on which ``D`` on ``log q``, as the paper's L_joint
  computes it between two absolute poses, sees a spurious distance near ``pi``;
- ``methods``: per method, the median rotation error over all test frames, over the frames
  near the seam and over the rest, the share of errors above 90 degrees, and the share of
  those that are near the seam.

    .venv/bin/python experiments/rotation_gap.py DEMO_DIR [DEMO_DIR ...]

The last line printed is one JSON object ``{"folders": [...], "targets": [...], "methods":
{name: {...: [per folder]}}}``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from geoloc.data import open_scene
from geoloc.geometry import pose_to_logq, rotation_angle_deg
from geoloc.io import read_tum
from geoloc.paper.demo import DemoBudget

SEAM_DEG = 150.0
IDENTITY = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64)


def _angles(poses) -> np.ndarray:
    q = poses.tensor()[..., 3:].to(torch.float64)
    return rotation_angle_deg(q, IDENTITY.expand_as(q)).numpy()


def _targets(root: Path, skip: int) -> dict[str, float]:
    scene = open_scene("7scenes", root, "synth")
    out: dict[str, float] = {}
    for split in ("train", "test"):
        angles = np.concatenate([_angles(s.poses) for s in scene.sequences(split)])
        out[f"{split}_near_seam"] = float((angles > SEAM_DEG).mean())
    jumps, pairs = 0, 0
    for s in scene.sequences("train"):
        x = s.poses.tensor().to(torch.float64)
        a, b = x[:-skip], x[skip:]
        dw = (pose_to_logq(s.poses[skip:])[:, 3:] - pose_to_logq(s.poses[:-skip])[:, 3:]).abs()
        close = rotation_angle_deg(a[:, 3:], b[:, 3:]) < 20.0
        jumps += int(((dw.sum(-1) > 1.0) & close).sum())
        pairs += len(a)
    out["train_pairs_across_seam"] = jumps / pairs
    return out


def _method(demo: Path, method: str) -> dict[str, float]:
    scene = open_scene("7scenes", demo / "scene", "synth")
    errors, near = [], []
    for seq in scene.sequences("test"):
        _, pred = read_tum(
            demo / "eval" / method / "predictions" / f"{seq.name}.txt", stamp_unit="frame"
        )
        qp, qt = pred.tensor()[:, 3:], seq.poses.tensor()[:, 3:].to(torch.float64)
        errors.append(rotation_angle_deg(qp, qt).numpy())
        near.append(_angles(seq.poses) > SEAM_DEG)
    e, n = np.concatenate(errors), np.concatenate(near)
    big = e > 90.0
    return {
        "median_rotation_deg": float(np.median(e)),
        "median_near_seam_deg": float(np.median(e[n])) if n.any() else float("nan"),
        "median_elsewhere_deg": float(np.median(e[~n])),
        "above_90deg": float(big.mean()),
        "above_90deg_near_seam": float(n[big].mean()) if big.any() else float("nan"),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", type=Path, nargs="+", help="geoloc demo output folders")
    args = parser.parse_args()
    skip = DemoBudget().clip_skip
    targets, methods = [], {}
    for demo in args.folders:
        targets.append(_targets(demo / "scene", skip))
        for method in sorted(p.name for p in (demo / "eval").iterdir()):
            for key, value in _method(demo, method).items():
                methods.setdefault(method, {}).setdefault(key, []).append(value)
        print(f"[rotation_gap] {demo}: {targets[-1]}", file=sys.stderr)
    print(
        json.dumps(
            {"folders": [str(f) for f in args.folders], "targets": targets, "methods": methods}
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
