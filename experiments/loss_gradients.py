"""What each loss term of a trained SeqRelocNet asks of the shared trunk, rotation apart.

For a run of ``geoloc train --model lsg`` (a ``geoloc demo`` folder's ``runs/lsg-full``), it
draws training clips (a fixed seed), and for each batch takes the gradient, with respect to
the trunk's weights (the ResNet shared by the VO and global branches), of four parts of the
loss, each as training weighs it (the learnt ``e^-beta``, ``e^-gamma``): the global term's
translation part and rotation part, ``L_vo`` and ``L_joint``. It reports their norms and the
cosine between the global rotation gradient and each other one (negative: that term pulls
the trunk against the rotation of the global poses), averaged over the batches, plus the
learnt weights and how much of ``L_joint``'s rotation part comes from frame pairs across the
log-quaternion's half-turn seam (see ``experiments/rotation_gap.py``).

    .venv/bin/python experiments/loss_gradients.py DEMO_DIR [--batches 8]

The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pypose as pp
import torch
from torch.utils.data import DataLoader

from geoloc.geometry import compose, consecutive_relative_poses, pose_to_logq
from geoloc.runtime import TrainedModel
from geoloc.runtime.checkpoint import load_state
from geoloc.runtime.inputs import open_run_scene
from geoloc.training.datasets import build_datasets
from geoloc.training.losses import build_loss, loss_weights


def _parts(loss, out, target: pp.LieTensor) -> dict[str, torch.Tensor]:
    """The loss's terms, the global one split into translation and rotation."""
    g, vo, joint = loss.global_distance, loss.vo_distance, loss.joint_distance
    v_hat, v = out.global_logq, pose_to_logq(target)
    parts = {
        "global_translation": ((v_hat[..., :3] - v[..., :3]).abs().sum(-1) * torch.exp(-g.beta))
        .sum(-1)
        .mean(),
        "global_rotation": ((v_hat[..., 3:] - v[..., 3:]).abs().sum(-1) * torch.exp(-g.gamma))
        .sum(-1)
        .mean(),
        "vo": vo.logq_distance(out.relative_logq, pose_to_logq(consecutive_relative_poses(target)))
        .sum(-1)
        .mean(),
    }
    if joint is not None:
        chained = compose(out.global_poses[:, :-1], out.relative_poses)
        dw = (
            (pose_to_logq(out.global_poses[:, 1:])[..., 3:] - pose_to_logq(chained)[..., 3:])
            .abs()
            .sum(-1)
        )
        parts["joint"] = joint(out.global_poses[:, 1:], chained).sum(-1).mean()
        parts["_joint_rotation_seam_share"] = (dw * (dw > 1.0)).sum() / dw.sum().clamp_min(1e-12)
    return parts


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("demo", type=Path, help="a geoloc demo output folder")
    parser.add_argument("--method", default="lsg-full")
    parser.add_argument("--batches", type=int, default=8)
    args = parser.parse_args()
    run = args.demo / "runs" / args.method
    trained = TrainedModel.load(run / "last.pt")
    cfg, model = trained.config, trained.network
    loss = build_loss(
        cfg.model.name,
        cfg.loss,
        joint=cfg.model.switches.joint_loss,
        uncertainty=cfg.model.uncertainty,
    )
    load_state(loss, trained.state["loss"], "loss weights", trained.checkpoint)
    scene = open_run_scene("7scenes", args.demo / "scene", "synth", cfg)
    data = build_datasets(scene, cfg, trained.image_stats)
    torch.manual_seed(0)
    loader = DataLoader(data.train, batch_size=cfg.train.batch_size, shuffle=True)
    trunk = [p for p in model.trunk.parameters() if p.requires_grad]
    model.train()
    norms: dict[str, list[float]] = {}
    cosines: dict[str, list[float]] = {}
    seam: list[float] = []
    for b, batch in enumerate(loader):
        if b == args.batches:
            break
        out = model(batch["images"])
        parts = _parts(loss, out, pp.SE3(batch["poses"].to(torch.float64)).to(torch.float32))
        if "_joint_rotation_seam_share" in parts:
            seam.append(float(parts.pop("_joint_rotation_seam_share").detach()))
        grads = {}
        for name, value in parts.items():
            g = torch.autograd.grad(value, trunk, retain_graph=True, allow_unused=True)
            grads[name] = torch.cat(
                [
                    (x if x is not None else torch.zeros_like(p)).flatten()
                    for x, p in zip(g, trunk, strict=True)
                ]
            )
            norms.setdefault(name, []).append(float(grads[name].norm()))
        ref = grads["global_rotation"]
        for name, g in grads.items():
            if name != "global_rotation":
                c = float(torch.nn.functional.cosine_similarity(ref, g, dim=0))
                cosines.setdefault(f"global_rotation_vs_{name}", []).append(c)
    line = {
        "run": str(run),
        "batches": args.batches,
        "trunk_gradient_norm": {k: float(np.mean(v)) for k, v in norms.items()},
        "cosine": {k: float(np.mean(v)) for k, v in cosines.items()},
        "cosine_per_batch": cosines,
        "loss_weights": loss_weights(loss),
        "joint_rotation_from_seam_pairs": float(np.mean(seam)) if seam else None,
    }
    print(json.dumps(line))
    return 0


if __name__ == "__main__":
    sys.exit(main())
