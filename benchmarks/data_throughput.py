"""Clips per second read, decoded and transformed (shorter side 256), 0 vs 2 DataLoader workers.

Writes its own 7-Scenes-format fixture (640x480 noisy PNGs, like the real colour frames)
to a temporary folder, then times training clips of 7 frames through ClipDataset with the
paper's pipeline (resize to 256, pixel-wise mean subtraction, random crop to 256x320) in
one run, side by side. Data loading runs on the CPU whatever accelerator is present.

    .venv/bin/python benchmarks/data_throughput.py [--clips 48] [--frames 40]

The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.data import ClipDataset, compute_statistics, make_transform, open_scene
from tests.data.fixtures import write_7scenes


def _time_loader(ds: ClipDataset, workers: int, clips: int, batch: int) -> float:
    """Clips per second over ``clips`` clips, after one warm-up batch (worker start-up)."""
    torch.manual_seed(0)
    loader = DataLoader(ds, batch_size=batch, shuffle=True, num_workers=workers)
    it = iter(loader)
    next(it)
    done = 0
    start = time.perf_counter()
    while done < clips:
        try:
            b = next(it)
        except StopIteration:
            it = iter(loader)
            continue
        done += b["images"].shape[0]
    return done / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=48, help="clips timed per setting")
    parser.add_argument("--frames", type=int, default=40, help="frames per fixture sequence")
    parser.add_argument("--batch", type=int, default=4)
    args = parser.parse_args()
    torch.set_num_threads(1)  # one thread per process, so worker counts compare fairly
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        write_7scenes(
            root,
            "bench",
            {"seq-01": args.frames, "seq-02": args.frames},
            train=[1, 2],
            test=[2],
            size=(640, 480),
            noise=8.0,
        )
        scene = open_scene("7scenes", root, "bench")
        train = scene.sequences("train")
        t0 = time.perf_counter()
        stats = compute_statistics(train, size=256)
        stats_s = time.perf_counter() - t0
        transform = make_transform(size=256, statistics=stats, crop="random")
        ds = ClipDataset(train, steps=7, transform=transform)
        shape = tuple(ds[0]["images"].shape)
        rates = {w: _time_loader(ds, w, args.clips, args.batch) for w in (0, 2)}
    result = {
        "benchmark": "data_throughput",
        "device": "cpu (data loading)",
        "clip": {"steps": 7, "source_size": [640, 480], "output_shape": list(shape)},
        "clips_per_s": {"workers_0": round(rates[0], 2), "workers_2": round(rates[2], 2)},
        "frames_per_s": {"workers_0": round(7 * rates[0], 1), "workers_2": round(7 * rates[2], 1)},
        "speedup_2_over_0": round(rates[2] / rates[0], 2),
        "statistics_s_per_frame": round(stats_s / (2 * args.frames), 4),
        "clips_timed": args.clips,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
