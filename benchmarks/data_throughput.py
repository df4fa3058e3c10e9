"""Frames per second of the training data path, with and without the frame cache, side by side.

Writes its own 7-Scenes-format fixture (640x480 noisy PNGs, like the real colour frames) to
a temporary folder and times training clips of 7 frames through a ``DataLoader`` in one run:

- ``uncached``: the loader decodes each PNG and runs the paper's pipeline on the CPU (resize
  to shorter side 256, pixel-wise mean subtraction, random crop to 256x320), as training does
  without a frame cache;
- ``cached``: ``geoloc prepare``'s frame cache (decoded and resized once, memory-mapped); the
  loader hands uint8 frames over, and the crop and mean subtraction run over the whole batch
  on the device (:class:`geoloc.data.BatchTransform`), timed apart as ``device_transform``.

Both with 0 worker processes (the main process loads: the rate of one worker) and with 2.
``cached_over_uncached`` is the ratio of the per-worker rates. With a GPU present, the device
transform runs there and the frames/s of a training step of SeqRelocNet at the paper's size
(bf16, batch 16 x 7 frames, 256x320; ``benchmarks/train_throughput.py``) is reported beside.

    .venv/bin/python benchmarks/data_throughput.py [--clips 48] [--frames 40] [--smoke]

``--smoke`` runs the same path at tiny sizes in seconds (a check that the script works, its
figures mean nothing). The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.openmp import bound_spin_waiting

bound_spin_waiting()  # before torch loads: OpenMP threads spin only briefly (geoloc.openmp)

import torch
from torch.utils.data import DataLoader

from geoloc.data import (
    BatchTransform,
    ClipDataset,
    compute_statistics,
    make_transform,
    open_frame_cache,
    open_scene,
    prepare_frames,
)
from tests.data.fixtures import write_7scenes

SMOKE = {"clips": 4, "frames": 8, "batch": 2, "cached_factor": 2, "source_size": (160, 120)}
"""``--smoke``'s defaults: a few clips of small frames, every setting still timed."""
CLIP = 7  # frames per training clip


def _size(text: str) -> tuple[int, int]:
    w, h = text.lower().split("x")
    return int(w), int(h)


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


def _time_transform(transform: BatchTransform, batch: torch.Tensor, repeats: int) -> float:
    """Clips per second of the batched transform on ``batch``'s device (median of runs)."""
    sync = torch.cuda.synchronize if batch.is_cuda else (lambda: None)
    transform(batch)
    sync()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        transform(batch)
        sync()
        times.append(time.perf_counter() - start)
    return batch.shape[0] / sorted(times)[len(times) // 2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=48, help="uncached clips timed per setting")
    parser.add_argument("--frames", type=int, default=40, help="frames per fixture sequence")
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument(
        "--cached-factor",
        type=int,
        default=10,
        help="cached settings time this many times more clips",
    )
    parser.add_argument(
        "--source-size", type=_size, default=(640, 480), help="WxH of the fixture's PNGs"
    )
    parser.add_argument("--smoke", action="store_true", help="tiny sizes, seconds: a check")
    args = parser.parse_args()
    if args.smoke:  # the same run with SMOKE's defaults; options given still win
        parser.set_defaults(**SMOKE)
        args = parser.parse_args()
    if args.frames < CLIP:
        parser.error(f"--frames: at least {CLIP} (one clip), got {args.frames}")
    torch.set_num_threads(1)  # one thread per process, so worker counts compare fairly
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        # two training sequences and a one-clip test sequence (a scene needs both splits)
        write_7scenes(
            root,
            "bench",
            {"seq-01": args.frames, "seq-02": args.frames, "seq-03": CLIP},
            train=[1, 2],
            test=[3],
            size=args.source_size,
            noise=8.0,
        )
        scene = open_scene("7scenes", root, "bench")
        train = scene.sequences("train")
        t0 = time.perf_counter()
        stats = compute_statistics(train, size=256)
        stats_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        prepared = prepare_frames(scene, size=256, workers=1)["frames"]
        prepare_s = time.perf_counter() - t0
        frames = open_frame_cache(scene, train, 256, "require")
        transform = make_transform(size=256, statistics=stats, crop="random")
        uncached = ClipDataset(train, steps=CLIP, transform=transform)
        cached = ClipDataset(train, steps=CLIP, frames=frames, as_uint8=True)
        shape = tuple(uncached[0]["images"].shape)
        rates = {("uncached", w): _time_loader(uncached, w, args.clips, args.batch) for w in (0, 2)}
        rates.update(
            {
                ("cached", w): _time_loader(cached, w, args.clips * args.cached_factor, args.batch)
                for w in (0, 2)
            }
        )
        device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
        batch = torch.stack([cached[k]["images"] for k in range(min(16, len(cached)))]).to(device)
        on_device = BatchTransform(make_transform(size=256, statistics=stats, crop="random"))
        transform_rate = _time_transform(on_device, batch, repeats=5)
        assert tuple(on_device(batch).shape[1:]) == shape
    gpu_step = None
    if torch.cuda.is_available():
        from benchmarks.train_throughput import time_training

        repeats = 2 if args.smoke else 10
        gpu_step = time_training(
            torch.device("cuda"), "bf16", batch=16, steps=7, size=(256, 320), repeats=repeats
        )["frames_per_s"]

    def fps(kind: str, w: int) -> float:
        return round(CLIP * rates[(kind, w)], 1)

    result = {
        "benchmark": "data_throughput",
        "device_transform_on": str(device),
        "smoke": args.smoke,
        "clip": {"steps": CLIP, "source_size": list(args.source_size), "output_shape": list(shape)},
        "frames_per_s_per_worker": {"uncached": fps("uncached", 0), "cached": fps("cached", 0)},
        "frames_per_s_2_workers": {"uncached": fps("uncached", 2), "cached": fps("cached", 2)},
        "cached_over_uncached": round(rates[("cached", 0)] / rates[("uncached", 0)], 2),
        "cached_over_uncached_2_workers": round(rates[("cached", 2)] / rates[("uncached", 2)], 2),
        "device_transform_frames_per_s": round(CLIP * transform_rate, 1),
        "gpu_training_step_frames_per_s": gpu_step,
        "prepare_s_per_frame": round(prepare_s / prepared, 4),
        "statistics_s_per_frame": round(stats_s / (2 * args.frames), 4),
        "clips_timed": {"uncached": args.clips, "cached": args.clips * args.cached_factor},
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
