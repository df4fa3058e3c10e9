"""Test-time PGO variants on one trained ``lsg`` run: how much each improves on no PGO.

Runs the network once over the test split (and once over the bridge clips that sequence scope
needs), then solves eq. (4) for each variant with the same functions as ``geoloc eval``
(:func:`geoloc.runtime.sequence_pgo.refine_scoped`): ``clip`` (the config's default: eq. (4)
per clip), ``clip-huber``, ``clip-cauchy``, ``sequence`` (one chain per sequence, bridge clips
for the cross-clip VO edges), ``sequence-huber`` and ``sequence-cauchy``. Each variant's
ratios are errors with PGO over errors without (``pgo_over_nopgo``): median and mean
translation, median and mean rotation.

For a run with ``model.uncertainty`` every variant weighs each prior and edge by its own
predicted scales (``pgo.per_frame_weights``, at either scope), and ``clip-one-pair`` and
``sequence-one-pair`` solve with one pair of weights instead (the mean of the predicted
scales), which isolates what the per-frame weighting does.

Why PGO can or cannot help is measured beside it on the predictions without PGO:
``shared_error_fraction`` is the share of the squared translation error that is common to all
frames of a clip (the clip-mean error vector; VO edges fix relative poses only, so no
weighting of eq. (4) can remove that part); ``relative_error_m`` is the median error of the
motion between consecutive frames (of each interleaved subsequence), without PGO, with each
variant, and of the VO edges themselves (``vo``).

    .venv/bin/python experiments/pgo_variants.py --run RUN --root ROOT --scene NAME
        [--dataset 7scenes] [--robust-scale K] [--sequence-iterations N] [--alpha A]
        [--cache FILE]

The last line printed is one JSON object: ``{"run": ..., "variants": {name: {ratios...,
"converged_windows", "windows"}, "without_pgo": {...}}, "shared_error_fraction": f,
"relative_error_m": {...}}``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

import pypose as pp
import torch

from geoloc.data import eval_windows
from geoloc.evaluation.metrics import frame_errors, summarize
from geoloc.runtime import TrainedModel
from geoloc.runtime.inputs import eval_dataset, open_run_scene
from geoloc.runtime.predict import (
    ClipPredictions,
    SequencePrediction,
    assemble,
    per_frame_weights,
    predict_clips,
    resolve_weights,
)
from geoloc.runtime.sequence_pgo import predict_bridges, refine_scoped

KEYS = {
    "median_translation": "median_translation_m",
    "mean_translation": "mean_translation_m",
    "median_rotation": "median_rotation_deg",
    "mean_rotation": "mean_rotation_deg",
}


def _variants(scale: float, iterations: int) -> dict[str, dict[str, Any]]:
    seq = {"scope": "sequence", "max_iterations": iterations}
    return {
        "clip": {},
        "clip-huber": {"robust": "huber", "robust_scale": scale},
        "clip-cauchy": {"robust": "cauchy", "robust_scale": scale},
        "sequence": seq,
        "sequence-huber": seq | {"robust": "huber", "robust_scale": scale},
        "sequence-cauchy": seq | {"robust": "cauchy", "robust_scale": scale},
    }


Predictions = dict[str, SequencePrediction]


def _shared_fraction(preds: Predictions, steps: int, skip: int) -> float:
    """Share of the squared error that the clip-mean error vector holds (clips as eval tiles)."""
    shared = total = 0.0
    for p in preds.values():
        err = p.poses.tensor()[:, :3] - p.ground_truth.tensor()[:, :3]
        windows, _ = eval_windows(len(err), steps, skip)
        for w in windows:
            e = err[w]
            shared += float(len(w) * e.mean(0).square().sum())
            total += float(e.square().sum())
    return shared / total


def _relative_error(preds: Predictions, skip: int) -> float:
    """Median |(t_{i+k} - t_i) - (gt_{i+k} - gt_i)| over all consecutive pairs."""
    out = []
    for p in preds.values():
        t, g = p.poses.tensor()[:, :3], p.ground_truth.tensor()[:, :3]
        out.append(((t[skip:] - t[:-skip]) - (g[skip:] - g[:-skip])).norm(dim=1))
    return float(torch.cat(out).median())


def _errors(scene: Any, dataset: Any, clip_poses: pp.LieTensor) -> tuple[Predictions, dict]:
    preds = assemble(dataset, clip_poses)
    for p in preds.values():
        p.poses, p.ground_truth = scene.denormalize(p.poses), scene.denormalize(p.ground_truth)
    return preds, summarize({n: frame_errors(p.poses, p.ground_truth) for n, p in preds.items()})


def _record(weights: tuple[float, float] | torch.Tensor) -> list[float] | dict[str, Any]:
    """A pair as it is; per-pose weights as their median and spread (per axis)."""
    if not isinstance(weights, torch.Tensor):
        return list(weights)
    w = weights.reshape(-1, 2)
    return {
        "per_frame": True,
        "median": w.median(0).values.tolist(),
        "p10": w.quantile(0.1, dim=0).tolist(),
        "p90": w.quantile(0.9, dim=0).tolist(),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--root", type=Path, required=True)
    parser.add_argument("--scene", required=True)
    parser.add_argument("--dataset", default="7scenes")
    parser.add_argument("--robust-scale", type=float, default=6.0)
    parser.add_argument("--sequence-iterations", type=int, default=500)
    parser.add_argument("--alpha", type=float, help="alpha of eq. (4) (default: the run's)")
    parser.add_argument(
        "--cache", type=Path, help="keep the network's outputs in this file (reused if there)"
    )
    args = parser.parse_args()

    started = time.perf_counter()
    trained = TrainedModel.load(args.run)
    cfg, model = trained.config, trained.network
    scene = open_run_scene(args.dataset, args.root, args.scene, cfg)
    ds = eval_dataset(scene.sequences("test"), cfg, trained.image_stats, scene)
    bs = cfg.eval.batch_size
    if args.cache is not None and args.cache.is_file():
        saved = torch.load(args.cache)  # plain tensors: pickled LieTensors lose their type
        clips, bridges = (
            ClipPredictions(
                pp.SE3(saved[f"{k}.global"]),
                pp.SE3(saved[f"{k}.relative"]),
                saved.get(f"{k}.global_log_scale"),
                saved.get(f"{k}.relative_log_scale"),
            )
            for k in ("clips", "bridges")
        )
    else:
        print("[pgo_variants] network", file=sys.stderr, flush=True)
        clips = predict_clips(model, ds, batch_size=bs)
        bridges = predict_bridges(model, ds, batch_size=bs)
        if args.cache is not None:
            saving = {}
            for k, p in (("clips", clips), ("bridges", bridges)):
                if p.relative_poses is None:
                    raise SystemExit(f"--run {args.run}: the model predicts no VO: no PGO")
                saving[f"{k}.global"] = p.global_poses.tensor()
                saving[f"{k}.relative"] = p.relative_poses.tensor()
                for part in ("global_log_scale", "relative_log_scale"):
                    if getattr(p, part) is not None:
                        saving[f"{k}.{part}"] = getattr(p, part)
            torch.save(saving, args.cache)
    network_s = time.perf_counter() - started
    learnt = trained.pgo_weights
    if learnt is None:
        raise SystemExit(f"--run {args.run}: not an lsg run, so no test-time PGO")
    per_frame = per_frame_weights(cfg)
    prior_w, edge_w = resolve_weights(clips, *learnt, per_frame)
    steps, skip = cfg.data.steps, cfg.data.skip

    raw_preds, raw = _errors(scene, ds, clips.global_poses)
    relative = {"without_pgo": _relative_error(raw_preds, skip)}
    variants: dict[str, Any] = {"without_pgo": {key: raw[key] for key in KEYS.values()}}
    variant_options = _variants(args.robust_scale, args.sequence_iterations)
    if per_frame:
        variant_options["clip-one-pair"] = {"per_frame_weights": False}
        variant_options["sequence-one-pair"] = variant_options["sequence"] | {
            "per_frame_weights": False
        }
    for name, options in variant_options.items():
        print(f"[pgo_variants] {name}", file=sys.stderr, flush=True)
        pgo = dataclasses.replace(cfg.pgo, **options)
        if args.alpha is not None:
            pgo = dataclasses.replace(pgo, alpha=args.alpha)
        weights = (prior_w, edge_w)
        if per_frame and pgo.per_frame_weights is False:
            weights = resolve_weights(clips, *learnt, per_frame=False)
        refined, result = refine_scoped(
            pgo,
            ds,
            clips,
            bridges,
            prior_weights=weights[0],
            edge_weights=weights[1],
        )
        preds, m = _errors(scene, ds, refined)
        variants[name] = {k: m[key] / raw[key] for k, key in KEYS.items()} | {
            "converged_windows": int(result.converged.sum()),
            "windows": int(result.converged.numel()),
            "mean_iterations": float(result.iterations.double().mean()),
        }
        relative[name] = _relative_error(preds, skip)
    print(
        json.dumps(
            {
                "run": str(args.run),
                "robust_scale": args.robust_scale,
                "alpha": cfg.pgo.alpha if args.alpha is None else args.alpha,
                "prior_weights": _record(prior_w),
                "edge_weights": _record(edge_w),
                "variants": variants,
                "shared_error_fraction": _shared_fraction(raw_preds, steps, skip),
                "relative_error_m": relative,
                "network_s": network_s,
                "wall_s": time.perf_counter() - started,
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
