"""Synthetic scene generation speed: frames per second, rendering plus writing.

Side by side in one run (the machine is shared and noisy, so compare the ratios):

- ``render``: ray casting only, frames in memory;
- ``render_write_serial``: render, then write colour, depth and pose, one after the other;
- ``synthesize_scene``: the library entry point as ``geoloc synth`` runs it (scene build,
  path planning, rendering with PNG writing on a second thread, split files, scene.json,
  the atomic rename): its rate is the headline ``frames_per_s``.

The renderer is numpy on the CPU; there is no GPU path, so this runs on the CPU only.
Usage: ``python benchmarks/synth_speed.py [--size 160x120] [--frames 300] [--seqs 2]``;
``--smoke`` runs the same path at tiny sizes in seconds (a check that the script works, its
figures mean nothing). The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.openmp import bound_spin_waiting

bound_spin_waiting()  # before torch loads: OpenMP threads spin only briefly (geoloc.openmp)

from geoloc.data.synth import (
    Renderer,
    SynthConfig,
    build_scene,
    camera_path,
    intrinsics_matrix,
    synthesize_scene,
)
from geoloc.data.synth.writer import write_frame
from geoloc.geometry import pose_to_matrix

SMOKE = {"size": (32, 24), "frames": 8, "seqs": 1, "repeats": 1}
"""``--smoke``'s defaults: one short sequence of small frames, one run."""


def _size(text: str) -> tuple[int, int]:
    w, h = text.lower().split("x")
    return int(w), int(h)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=_size, default=(160, 120))
    parser.add_argument("--frames", type=int, default=300, help="frames per sequence")
    parser.add_argument("--seqs", type=int, default=2, help="sequences (train)")
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs")
    parser.add_argument("--smoke", action="store_true", help="tiny sizes, seconds: a check")
    args = parser.parse_args()
    if args.smoke:  # the same run with SMOKE's defaults; options given still win
        parser.set_defaults(**SMOKE)
        args = parser.parse_args()
    config = SynthConfig(
        size=args.size, train_seqs=args.seqs, test_seqs=0, val_seqs=0, frames=args.frames
    )
    n = args.seqs * args.frames

    t0 = time.perf_counter()
    renderer = Renderer(build_scene(config), config.size, intrinsics_matrix(config.size))
    build_s = time.perf_counter() - t0
    matrices = [pose_to_matrix(camera_path(config, s + 1)).numpy() for s in range(args.seqs)]

    results: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="synth-speed-") as tmp:
        for rep in range(args.repeats):
            t0 = time.perf_counter()
            frames = [[renderer.render(T[:3, :3], T[:3, 3]) for T in seq] for seq in matrices]
            results["render"] = max(results.get("render", 0.0), n / (time.perf_counter() - t0))

            t0 = time.perf_counter()
            for s, seq in enumerate(matrices):
                folder = Path(tmp) / f"serial-{rep}-{s}"
                folder.mkdir()
                for i, T in enumerate(seq):
                    write_frame(folder, i, renderer.render(T[:3, :3], T[:3, 3]), T, config)
            rate = n / (time.perf_counter() - t0)
            results["render_write_serial"] = max(results.get("render_write_serial", 0.0), rate)

            t0 = time.perf_counter()
            synthesize_scene(tmp, config, name=f"scene-{rep}")
            rate = n / (time.perf_counter() - t0)
            results["synthesize_scene"] = max(results.get("synthesize_scene", 0.0), rate)
        del frames

    report = {
        "benchmark": "synth_speed",
        "smoke": args.smoke,
        "size": list(config.size),
        "frames": n,
        "repeats": args.repeats,
        "device": "cpu (numpy renderer)",
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
        "scene_build_s": round(build_s, 3),
        "render_frames_per_s": round(results["render"], 1),
        "render_write_serial_frames_per_s": round(results["render_write_serial"], 1),
        "frames_per_s": round(results["synthesize_scene"], 1),
        "write_overhead_ratio": round(results["render"] / results["synthesize_scene"], 2),
    }
    print(json.dumps(report))


if __name__ == "__main__":
    main()
