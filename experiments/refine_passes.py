"""Does the sequence fusion make better priors for a second refinement pass?

On a finished ``geoloc demo`` folder: SeqRelocNet full's test poses refined against a map of
the training frames (pass 1, as ``geoloc eval --map``), fused with its VO over each test
sequence (as ``--map-fusion``); then the frames pass 1 left unrefined are refined again with
their *fused* pose as the prior (pass 2: VO carried them from refined neighbours, so the
prior is closer than the network's own) and the sequence is fused again; and so on for
``--passes``. Per pass: refined fraction, failures by reason, median and mean errors, recall
at 5 cm / 5 deg and 10 cm / 10 deg over all test frames and over the look-alike frames,
milliseconds per frame.

    .venv/bin/python experiments/refine_passes.py --demo-out DEMO [--passes 3] [--every 2]

The last line printed is one JSON object with a record per pass.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pypose as pp
import torch

from geoloc.data import open_scene
from geoloc.data.images import read_image
from geoloc.data.synth import read_lookalike_frames
from geoloc.geometry import pose_errors
from geoloc.io import read_tum
from geoloc.localize import Relocalizer
from geoloc.mapping import Refiner, SceneMap, fuse_sequence, refinement_summary
from geoloc.openmp import bound_spin_waiting
from geoloc.paper.demo.analysis import lookalike_frames


def _summary(t: torch.Tensor, r: torch.Tensor) -> dict[str, Any]:
    return {
        "median_translation_m": float(t.median()),
        "median_rotation_deg": float(r.median()),
        "mean_translation_m": float(t.mean()),
        "recall_5cm_5deg": float(((t <= 0.05) & (r <= 5)).double().mean()),
        "recall_10cm_10deg": float(((t <= 0.10) & (r <= 10)).double().mean()),
    }


def _errors(poses: dict[str, pp.LieTensor], gts: dict, looks: dict) -> dict[str, Any]:
    t, r = zip(*(pose_errors(poses[s], gts[s]) for s in poses), strict=True)
    t, r = torch.cat([x.flatten() for x in t]), torch.cat([x.flatten() for x in r])
    mask = torch.from_numpy(np.concatenate([looks[s] for s in poses]))
    return {**_summary(t, r), "lookalike": _summary(t[mask], r[mask])}


def _unless_rejected(results: list, fused: Any, scale: float = 3.0) -> list[torch.Tensor]:
    """Each frame's refined pose, unless the fusion moved it further than ``scale`` of its
    prior's sigmas (its robust kernel rejected it): then, as for unrefined frames, the fused."""
    t, r = pose_errors(_stack(results), fused.poses)
    sigma = fused.weights.rsqrt()  # (M, 2): metres, radians
    ok = (t.flatten() <= scale * sigma[:, 0]) & (torch.deg2rad(r.flatten()) <= scale * sigma[:, 1])
    return [
        x.pose.tensor() if x.refined and bool(ok[i]) else fused.poses[i].tensor()
        for i, x in enumerate(results)
    ]


def _stack(results: list) -> pp.LieTensor:
    return pp.SE3(torch.stack([x.pose.tensor() for x in results]))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--demo-out", type=Path, required=True)
    p.add_argument("--method", default="lsg-full")
    p.add_argument("--passes", type=int, default=3)
    p.add_argument("--every", type=int, default=2)  # the map default when this ran
    args = p.parse_args()
    bound_spin_waiting()
    root, scene = args.demo_out / "scene", "synth"
    scene_map = SceneMap.build("7scenes", root, scene, every=args.every)
    refiner = Refiner(scene_map)
    reloc = Relocalizer.from_checkpoint(args.demo_out / "runs" / args.method, pgo=False)
    lookalike = read_lookalike_frames(root / scene)
    test = open_scene("7scenes", root, scene).raw_sequences("test")
    gts = {s.name: s.poses.double() for s in test}
    looks = {s.name: np.isin(s.stamps.numpy(), lookalike_frames(lookalike, s.name)) for s in test}
    images = {s.name: [read_image(q) for q in s.image_paths] for s in test}
    frames = sum(len(s) for s in test)
    network, chains, current, fused, fused_all = {}, {}, {}, {}, {}
    for s in test:
        _, prior = read_tum(
            args.demo_out / "eval" / args.method / "predictions" / f"{s.name}.txt",
            stamp_unit="frame",
        )
        network[s.name] = prior
        chains[s.name] = reloc.network_sequence(s.image_paths).chains
    records = [{"pass": 0, "what": "network", **_errors(network, gts, looks)}]
    priors = dict(network)
    for k in range(1, args.passes + 1):
        t0 = time.perf_counter()
        tried = 0
        for s in test:
            old = current.get(s.name)
            todo = range(len(s)) if old is None else [i for i, x in enumerate(old) if not x.refined]
            new = list(old) if old is not None else [None] * len(s)
            for i in todo:
                new[i] = refiner.refine(images[s.name][i], priors[s.name][i])
            tried += len(todo)
            current[s.name] = new
        refine_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        for s in test:
            fused_all[s.name] = fuse_sequence(network[s.name], chains[s.name], current[s.name])
            fused[s.name] = fused_all[s.name].poses
        fuse_s = time.perf_counter() - t0
        everything = [x for s in test for x in current[s.name]]
        kept = {s.name: _unless_rejected(current[s.name], fused_all[s.name]) for s in test}
        records.append(
            {
                "pass": k,
                "tried": tried,
                "refinement": refinement_summary(everything),
                "refined_only": _errors({s: _stack(current[s]) for s in current}, gts, looks),
                "fused": _errors(fused, gts, looks),
                "refined_unless_rejected": _errors(
                    {s: pp.SE3(torch.stack(kept[s])) for s in kept}, gts, looks
                ),
                "rejected": sum(
                    1
                    for s in test
                    for i, x in enumerate(current[s.name])
                    if x.refined and not torch.equal(kept[s.name][i], x.pose.tensor())
                ),
                "refined_else_fused": _errors(
                    {
                        s.name: pp.SE3(
                            torch.stack(
                                [
                                    x.pose.tensor() if x.refined else fused[s.name][i].tensor()
                                    for i, x in enumerate(current[s.name])
                                ]
                            )
                        )
                        for s in test
                    },
                    gts,
                    looks,
                ),
                "refine_ms_per_frame": 1000 * refine_s / frames,
                "fuse_ms_per_frame": 1000 * fuse_s / frames,
            }
        )
        r = records[-1]
        print(
            f"pass {k}: tried {tried}, refined {r['refinement']['refined']} of {frames}; "
            f"refined-only median {r['refined_only']['median_translation_m']:.3f} m, 5cm5deg "
            f"{r['refined_only']['recall_5cm_5deg']:.3f}; fused median "
            f"{r['fused']['median_translation_m']:.3f} m {r['fused']['median_rotation_deg']:.2f}"
            f" deg, mean {r['fused']['mean_translation_m']:.3f} m, 5cm5deg "
            f"{r['fused']['recall_5cm_5deg']:.3f}; refined else fused median "
            f"{r['refined_else_fused']['median_translation_m']:.3f} m "
            f"{r['refined_else_fused']['median_rotation_deg']:.2f} deg, mean "
            f"{r['refined_else_fused']['mean_translation_m']:.3f} m, 5cm5deg "
            f"{r['refined_else_fused']['recall_5cm_5deg']:.3f}; unless rejected ({r['rejected']}) "
            f"median {r['refined_unless_rejected']['median_translation_m']:.3f} m "
            f"{r['refined_unless_rejected']['median_rotation_deg']:.2f} deg, mean "
            f"{r['refined_unless_rejected']['mean_translation_m']:.3f} m, 5cm5deg "
            f"{r['refined_unless_rejected']['recall_5cm_5deg']:.3f}, look-alike median "
            f"{r['refined_unless_rejected']['lookalike']['median_translation_m']:.3f} mean "
            f"{r['refined_unless_rejected']['lookalike']['mean_translation_m']:.3f} m",
            flush=True,
        )
        priors = fused
    print(json.dumps({"experiment": "refine_passes", "method": args.method, "passes": records}))


if __name__ == "__main__":
    main()
