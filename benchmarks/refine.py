"""Geometric refinement against a scene map on the demo scene: speed, map size and accuracy.

Side by side in one run, on the synthetic scene ``geoloc demo`` renders (seed 0 by default):
PoseNet and SeqRelocNet full (test-time PGO) trained at the demo's budget and evaluated,
then each one's test poses refined against a map built from the training frames
(``posenet+map``, ``lsg-full+map``), and the fused variant ``lsg-full+map+fusion``: one pose
graph per test sequence with the refined poses as priors weighted by their inliers,
lsg-full's own poses for the frames left unrefined and its VO edges, the unrefined frames
refined again from their fused poses, in passes (:func:`geoloc.mapping.refine_and_fuse`,
default :class:`~geoloc.mapping.FusionOptions`).
Reported: milliseconds per frame for features, retrieval, matching and PnP (and for the
fused variant the network's VO pass and the solve), map bytes per map frame, and each
method's median and mean errors and recall at 5 cm / 5 deg and 10 cm / 10 deg, over all
test frames and over the look-alike frames (``lookalike_frames``, as the demo's report).

``--demo-out DIR`` reuses a finished ``geoloc demo`` folder (or one this script wrote):
``DIR/scene/synth``, ``DIR/eval/{posenet,lsg-full}/predictions`` and ``DIR/runs/lsg-full``
(for the VO edges of the fused variant); without it the two methods are trained into
``--out`` (about 2 x 1.5 min on two idle cores). ``--noisy-priors M DEG`` trains nothing:
each test frame's prior is its ground truth moved ``M`` metres and turned ``DEG`` degrees
about random directions (method ``noisy``: refinement alone, its speed and the map's size on
the demo scene in minutes; ``--scene DIR`` reuses a rendered scene). ``--smoke`` renders a
tiny scene and trains a few steps (seconds; the figures mean nothing). The knobs of
:class:`geoloc.mapping.RefineOptions` are flags, so the same script compares settings.

    .venv/bin/python benchmarks/refine.py [--demo-out DIR | --out DIR] [--every K] ...
    .venv/bin/python benchmarks/refine.py --noisy-priors 0.3 10 [--scene DIR/scene/synth]
    .venv/bin/python benchmarks/refine.py --smoke

The last line printed is one JSON object: ``lsg_full_map_median_m``,
``lsg_full_map_recall_5cm_5deg``, ``refine_ms_per_frame``, ``lsg_full_fused_median_m`` (the
``lsg_full_*`` are ``None`` with ``--noisy-priors``, the fused one with ``--stride`` above 1:
the fused variant needs every frame), ``map_bytes_per_frame``,
``ms_per_frame`` (per stage), ``methods`` (each method's errors and, for ``+map``, its
``refinement`` summary) and the settings.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pypose as pp
import torch

from geoloc.data import open_scene
from geoloc.data.images import read_image
from geoloc.data.synth import read_lookalike_frames, synthesize_scene
from geoloc.evaluation import evaluate
from geoloc.geometry import compose, error_summary, logq_to_pose, pose_errors
from geoloc.io import read_tum, write_tum
from geoloc.localize import Relocalizer
from geoloc.mapping import (
    FeatureOptions,
    MatchOptions,
    PnPOptions,
    RefineOptions,
    Refiner,
    RetrievalOptions,
    SceneMap,
    refine_and_fuse,
    refinement_summary,
)
from geoloc.paper.demo.analysis import lookalike_frames
from geoloc.paper.demo.pipeline import (
    DEMO_METHODS,
    DemoBudget,
    demo_config,
    isotropic_translation_stats,
)
from geoloc.training import train

METHODS = ("posenet", "lsg-full")
# --smoke: the demo's code path at the sizes of tests/paper/test_demo.py's tiny budget, on a
# scene just large enough for SIFT (160x120); seconds, and the figures mean nothing
SMOKE_SCENE = {
    "size": (160, 120),
    "frames": 24,
    "train_seqs": 1,
    "val_seqs": 1,
    "test_seqs": 1,
    "train_walks": 0,
    "val_walks": 0,
    "test_walks": 0,
}
SMOKE_BUDGET = {
    "steps": 2,
    "clip_frames": 3,
    "clip_skip": 1,
    "clips_per_step": 2,
    "width": 0.0625,
    "shorter_side": 32,
    "fc_hidden": 16,
}


def _predictions(args: argparse.Namespace, work: Path) -> tuple[Path, str, dict[str, Path], Path]:
    """(scene root, scene name, method -> its predictions folder, lsg-full's run folder),
    trained unless reused."""
    if args.demo_out is not None:
        d = Path(args.demo_out)
        preds = {m: d / "eval" / m / "predictions" for m in METHODS}
        run = d / "runs" / "lsg-full"
        missing = [str(p) for p in [d / "scene" / "synth", *preds.values(), run] if not p.is_dir()]
        if missing:
            sys.exit(f"--demo-out {d}: missing {', '.join(missing)} (a geoloc demo folder?)")
        return d / "scene", "synth", preds, run
    budget = DemoBudget()
    synth = dict(budget.synth)
    if args.smoke:
        budget = dataclasses.replace(budget, **SMOKE_BUDGET)
        synth = dict(SMOKE_SCENE)
    scene_dir = synthesize_scene(work / "scene", name="synth", seed=args.seed, **synth)
    root, scene = scene_dir.parent, scene_dir.name
    stats = isotropic_translation_stats(root, scene)
    by_name = {m.name: m for m in DEMO_METHODS}
    preds = {}
    for name in METHODS:
        method = by_name[name]
        train(
            demo_config(method, budget, args.seed, stats),
            dataset="7scenes",
            root=root,
            scene=scene,
            out=work / "runs" / name,
            progress=False,
        )
        evaluate(
            dataset="7scenes",
            root=root,
            scene=scene,
            out=work / "eval" / name,
            run=work / "runs" / name,
            pgo=method.pgo,
            plots=False,
        )
        preds[name] = work / "eval" / name / "predictions"
    return root, scene, preds, work / "runs" / "lsg-full"


def _noisy_predictions(
    args: argparse.Namespace, work: Path
) -> tuple[Path, str, dict[str, Path], None]:
    """``--noisy-priors M DEG``: no training; every test frame's prior is its ground truth
    moved ``M`` metres and turned ``DEG`` degrees, each about a random direction (seeded)."""
    if args.scene is not None:
        scene_dir = Path(args.scene)
        if not (scene_dir / "TestSplit.txt").is_file():
            sys.exit(f"--scene {scene_dir}: not a rendered scene (no TestSplit.txt)")
    else:
        synth = dict(SMOKE_SCENE) if args.smoke else dict(DemoBudget().synth)
        scene_dir = synthesize_scene(work / "scene", name="synth", seed=args.seed, **synth)
    metres, degrees = args.noisy_priors
    g = torch.Generator().manual_seed(args.seed)
    out = work / "eval" / "noisy" / "predictions"
    out.mkdir(parents=True, exist_ok=True)
    for seq in open_scene("7scenes", scene_dir.parent, scene_dir.name).raw_sequences("test"):
        n = len(seq)
        t = torch.nn.functional.normalize(torch.randn(n, 3, generator=g, dtype=torch.float64))
        axis = torch.nn.functional.normalize(torch.randn(n, 3, generator=g, dtype=torch.float64))
        half = math.radians(degrees) / 2  # a log quaternion is half the rotation vector
        offset = logq_to_pose(torch.cat([metres * t, half * axis], 1))
        write_tum(
            out / f"{seq.name}.txt",
            seq.stamps,
            compose(seq.poses.double(), offset),
            stamp_unit="frame",
        )
    return scene_dir.parent, scene_dir.name, {"noisy": out}, None


KEYS = (
    "frames",
    "median_translation_m",
    "median_rotation_deg",
    "mean_translation_m",
    "mean_rotation_deg",
    "recall",
)


def _summary(t: torch.Tensor, r: torch.Tensor) -> dict[str, Any]:
    s = error_summary(t, r, thresholds=((0.05, 5.0), (0.10, 10.0)))
    return {k: s[k] for k in KEYS}


class _Errors:
    """Each estimate's errors over the test sequences, with its look-alike frames apart."""

    def __init__(self) -> None:
        self.errors: dict[str, list[tuple[torch.Tensor, torch.Tensor, np.ndarray]]] = {}

    def add(self, key: str, est: pp.LieTensor, gt: pp.LieTensor, looks: np.ndarray) -> None:
        t, r = pose_errors(est, gt)
        self.errors.setdefault(key, []).append((t.flatten(), r.flatten(), looks))

    def summaries(self) -> dict[str, dict[str, Any]]:
        out = {}
        for key, parts in self.errors.items():
            t = torch.cat([p[0] for p in parts])
            r = torch.cat([p[1] for p in parts])
            looks = torch.from_numpy(np.concatenate([p[2] for p in parts]))
            out[key] = _summary(t, r)
            out[key]["lookalike_frames"] = _summary(t[looks], r[looks]) if looks.any() else None
        return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--demo-out", type=Path, help="reuse this geoloc demo folder's predictions")
    p.add_argument("--out", type=Path, help="where to train when not reusing (default: a temp dir)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--smoke", action="store_true")
    p.add_argument("--every", type=int, default=16)
    p.add_argument("--features", choices=("sift", "orb"), default="sift")
    p.add_argument("--shorter-side", type=int, default=FeatureOptions.shorter_side)
    p.add_argument("--max-features", type=int, default=FeatureOptions.max_features)
    p.add_argument("--contrast", type=float, default=FeatureOptions.sift_contrast_threshold)
    p.add_argument("--retrieve", type=int, default=RetrievalOptions.frames)
    p.add_argument("--radius-m", type=float, default=RetrievalOptions.radius_m)
    p.add_argument("--angle-deg", type=float, default=RetrievalOptions.angle_deg)
    p.add_argument("--ratio", type=float, default=MatchOptions.ratio)
    p.add_argument("--no-mutual", action="store_true")
    p.add_argument("--pnp", choices=("magsac", "ransac"), default=PnPOptions.method)
    p.add_argument("--threshold-px", type=float, default=PnPOptions.threshold_px)
    p.add_argument("--iterations", type=int, default=PnPOptions.iterations)
    p.add_argument("--min-inliers", type=int, default=RefineOptions.min_inliers)
    p.add_argument("--min-inlier-ratio", type=float, default=RefineOptions.min_inlier_ratio)
    p.add_argument(
        "--gate",
        type=float,
        nargs=2,
        default=(RefineOptions.gate_m, RefineOptions.gate_deg),
        metavar=("M", "DEG"),
    )
    p.add_argument("--stride", type=int, default=1, help="refine every N-th test frame only")
    p.add_argument(
        "--noisy-priors",
        type=float,
        nargs=2,
        metavar=("M", "DEG"),
        help="no training: the priors are the test frames' ground truth moved M metres and "
        "turned DEG degrees about random directions (refinement alone; method 'noisy')",
    )
    p.add_argument(
        "--scene", type=Path, help="with --noisy-priors: this rendered scene folder, not a new one"
    )
    args = p.parse_args()
    if args.scene is not None and args.noisy_priors is None:
        sys.exit("--scene: only with --noisy-priors")
    names = ("noisy",) if args.noisy_priors else METHODS

    with tempfile.TemporaryDirectory() as tmp:
        work = args.out or Path(tmp)
        root, scene, preds, lsg_run = (
            _noisy_predictions(args, work) if args.noisy_priors else _predictions(args, work)
        )
        t0 = time.perf_counter()
        features = FeatureOptions(
            kind=args.features,
            shorter_side=args.shorter_side,
            max_features=args.max_features,
            sift_contrast_threshold=args.contrast,
        )
        scene_map = SceneMap.build("7scenes", root, scene, every=args.every, features=features)
        build_s = time.perf_counter() - t0
        saved = scene_map.save(Path(tmp) / "map")
        disk = sum(f.stat().st_size for f in saved.iterdir())
        options = RefineOptions(
            retrieval=RetrievalOptions(
                frames=args.retrieve, radius_m=args.radius_m, angle_deg=args.angle_deg
            ),
            matching=MatchOptions(ratio=args.ratio, mutual=not args.no_mutual),
            pnp=PnPOptions(
                method=args.pnp, threshold_px=args.threshold_px, iterations=args.iterations
            ),
            min_inliers=args.min_inliers,
            min_inlier_ratio=args.min_inlier_ratio,
            gate_m=args.gate[0],
            gate_deg=args.gate[1],
        )
        refiner = Refiner(SceneMap.load(saved, scene=scene), options)
        test = open_scene("7scenes", root, scene).raw_sequences("test")
        images = {s.name: [read_image(q) for q in s.image_paths[:: args.stride]] for s in test}
        lookalike = read_lookalike_frames(root / scene)
        methods: dict[str, Any] = {}
        results_all = []
        refined_by: dict[str, dict[str, list]] = {}
        for name in names:
            errs = _Errors()
            results = []
            refined_by[name] = {}
            for seq in test:
                _, prior = read_tum(preds[name] / f"{seq.name}.txt", stamp_unit="frame")
                if len(prior) != len(seq):
                    sys.exit(
                        f"{preds[name]}/{seq.name}.txt: {len(prior)} poses for {len(seq)} frames"
                    )
                prior, gt = prior[:: args.stride], seq.poses.double()[:: args.stride]
                stamps = seq.stamps[:: args.stride].numpy()
                looks = np.isin(stamps, lookalike_frames(lookalike, seq.name))
                refined = [refiner.refine(im, prior[k]) for k, im in enumerate(images[seq.name])]
                refined_by[name][seq.name] = [prior, refined]
                results += refined
                poses = pp.SE3(torch.stack([r.pose.tensor() for r in refined]))
                errs.add(name, prior, gt, looks)
                errs.add(f"{name}+map", poses, gt, looks)
            methods.update(errs.summaries())
            methods[f"{name}+map"]["refinement"] = refinement_summary(results)
            results_all += results
        if args.stride == 1 and lsg_run is not None:
            # the fused variant: lsg-full's refined poses, its own poses where a frame was not
            # refined, and its VO edges over each whole test sequence, the unrefined frames
            # refined again from their fused poses (geoloc.mapping.refine_and_fuse)
            reloc = Relocalizer.from_checkpoint(lsg_run, pgo=False)
            errs = _Errors()
            t0 = time.perf_counter()
            network_s = 0.0
            fused_results = []
            for seq in test:
                prior, refined = refined_by["lsg-full"][seq.name]
                t1 = time.perf_counter()
                net = reloc.network_sequence(seq.image_paths)
                network_s += time.perf_counter() - t1
                ims = images[seq.name]
                done = refine_and_fuse(
                    lambda i, p, ims=ims: refiner.refine(ims[i], p), refined, prior, net.chains
                )
                fused_results += done.refinements
                looks = np.isin(seq.stamps.numpy(), lookalike_frames(lookalike, seq.name))
                errs.add("lsg-full+map+fusion", done.poses, seq.poses.double(), looks)
            methods.update(errs.summaries())
            methods["lsg-full+map+fusion"]["refinement"] = refinement_summary(fused_results)
            frames = sum(len(seq) for seq in test)
            methods["lsg-full+map+fusion"]["ms_per_frame"] = {
                "network_vo": 1e3 * network_s / frames,
                "fusion": 1e3 * (time.perf_counter() - t0 - network_s) / frames,
            }
    total = refinement_summary(results_all)
    out = {
        "benchmark": "refine",
        "smoke": args.smoke,
        "lsg_full_map_median_m": methods.get("lsg-full+map", {}).get("median_translation_m"),
        "lsg_full_map_median_deg": methods.get("lsg-full+map", {}).get("median_rotation_deg"),
        "lsg_full_map_recall_5cm_5deg": methods.get("lsg-full+map", {})
        .get("recall", {})
        .get("5cm_5deg"),
        "posenet_map_median_m": methods.get("posenet+map", {}).get("median_translation_m"),
        "lsg_full_fused_median_m": methods.get("lsg-full+map+fusion", {}).get(
            "median_translation_m"
        ),
        "refine_ms_per_frame": total["ms_per_frame"]["total"],
        "ms_per_frame": total["ms_per_frame"],
        "map_bytes_per_frame": scene_map.bytes_per_frame(),
        "map_disk_bytes_per_frame": disk / len(scene_map),
        "map_frames": len(scene_map),
        "map_build_s": build_s,
        "methods": methods,
        "settings": {
            "smoke": args.smoke,
            "seed": args.seed,
            "every": args.every,
            "stride": args.stride,
            "noisy_priors": args.noisy_priors,
            "features": features.record(),
            "refine": dataclasses.asdict(options),
        },
    }
    for key, m in methods.items():
        print(
            f"{key:14s} median {m['median_translation_m']:.3f} m {m['median_rotation_deg']:.2f} deg"
            f"  mean {m['mean_translation_m']:.3f} m  5cm5deg {m['recall']['5cm_5deg']:.3f}"
            f"  10cm10deg {m['recall']['10cm_10deg']:.3f}"
        )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
