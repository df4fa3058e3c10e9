"""Accuracy of the stream's two modes against offline, on a trained run's test sequences.

For every test sequence of a scene: the offline poses (``geoloc eval``'s, with and without
test-time PGO), the stream's ``carried`` and ``window`` modes, each without and with fixed-lag
PGO, all scored against the ground truth (median and mean translation and rotation errors,
over all frames and per quarter of each sequence, to see whether carrying the ConvLSTM state
over a long stream drifts away from what training's zero-state clips saw), plus the largest
difference between the two stream modes and the time per frame of each.

    .venv/bin/python experiments/stream_modes.py --run RUN_DIR --dataset 7scenes --root ROOT \\
        --scene NAME

The last line of the output is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import pypose as pp
import torch

from geoloc import Relocalizer
from geoloc.data import open_scene
from geoloc.evaluation.metrics import frame_errors, summarize
from geoloc.geometry import pose_errors


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, help="run folder or checkpoint")
    p.add_argument("--dataset", default="7scenes")
    p.add_argument("--root", required=True)
    p.add_argument("--scene", required=True)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--max-sequences", type=int, default=None)
    return p.parse_args()


def brief(t: torch.Tensor, r: torch.Tensor) -> dict[str, float]:
    s = summarize({"x": (t, r)})
    keys = (
        "median_translation_m",
        "median_rotation_deg",
        "mean_translation_m",
        "mean_rotation_deg",
    )
    return {k: round(float(s[k]), 4) for k in keys}


def quarters(t: torch.Tensor) -> list[float]:
    return [round(float(q.median()), 4) for q in torch.tensor_split(t, 4)]


def main() -> None:
    args = parse_args()
    torch.set_num_threads(args.threads)
    reloc = Relocalizer.from_checkpoint(args.run, pgo=True)
    scene = open_scene(args.dataset, args.root, args.scene, **reloc.config.data.scene_options)
    methods = ["offline_pgo", "offline", "carried", "window", "carried_pgo", "window_pgo"]
    errors: dict[str, list[tuple[torch.Tensor, torch.Tensor]]] = {m: [] for m in methods}
    seconds = {m: 0.0 for m in methods}
    per_sequence: dict[str, dict[str, object]] = {}
    mode_gap = {"carried_vs_window_max_m": 0.0, "carried_vs_window_median_m": []}
    frames_total = 0
    for seq in scene.raw_sequences("test")[: args.max_sequences]:
        images = seq.image_paths
        truth = seq.poses
        frames_total += len(images)
        out = {}
        t0 = time.perf_counter()
        traj = reloc.localize(images, seq.stamps)
        seconds["offline_pgo"] += time.perf_counter() - t0
        out["offline_pgo"] = traj.poses
        out["offline"] = torch.stack([f.raw_pose.tensor() for f in traj.frames])
        for mode in ("carried", "window"):
            for pgo in (False, True):
                name = f"{mode}_pgo" if pgo else mode
                session = reloc.stream(mode=mode, pgo=pgo)
                t0 = time.perf_counter()
                out[name] = torch.stack([session.push(p).pose.tensor() for p in images])
                seconds[name] += time.perf_counter() - t0
        seconds["offline"] = seconds["offline_pgo"]  # one pass gives both
        row: dict[str, object] = {"frames": len(images)}
        for name in methods:
            t, r = frame_errors(pp.SE3(out[name]), truth)
            errors[name].append((t, r))
            row[name] = {**brief(t, r), "median_translation_m_by_quarter": quarters(t)}
        gap, _ = pose_errors(pp.SE3(out["carried"]), pp.SE3(out["window"]))
        mode_gap["carried_vs_window_max_m"] = max(
            mode_gap["carried_vs_window_max_m"], float(gap.max())
        )
        mode_gap["carried_vs_window_median_m"].append(float(gap.median()))
        per_sequence[seq.name] = row
        print(seq.name, {k: row[k]["median_translation_m"] for k in methods}, flush=True)
    result: dict[str, object] = {
        "benchmark": "stream_modes",
        "run": reloc.source,
        "frames": frames_total,
    }
    for name in methods:
        t = torch.cat([e[0] for e in errors[name]])
        r = torch.cat([e[1] for e in errors[name]])
        result[name] = {
            **brief(t, r),
            "ms_per_frame": round(1000 * seconds[name] / frames_total, 1),
        }
    result["carried_vs_window_max_m"] = round(mode_gap["carried_vs_window_max_m"], 4)
    result["carried_vs_window_median_m"] = round(
        float(np.median(mode_gap["carried_vs_window_median_m"])), 4
    )
    result["sequences"] = per_sequence
    result["config"] = {
        "steps": reloc.steps,
        "skip": reloc.skip,
        "threads": torch.get_num_threads(),
        "model": reloc.config.model.name,
        "variant": reloc.config.model.variant,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
