"""Localizing offline against streaming, side by side in one run: time per frame and memory.

The default SeqRelocNet (ResNet34, width 1, full variant, clips of 7 frames) with random
weights, through :class:`geoloc.Relocalizer` exactly as ``geoloc localize`` runs it (the
evaluation transform: 256x341 frames, mean image subtracted, centre-cropped to 256x320):

- offline: ``Relocalizer.localize`` over ``--frames`` frames (eval's clip tiling, batches of
  ``eval.batch_size`` clips), time per frame and frames/s;
- stream: ``session.push`` frame by frame over the same frames, per-frame latency p50 / p95 /
  mean over the frames whose window is full, for ``carried`` (the default), ``window`` and
  ``carried`` with fixed-lag PGO;
- ``stream_over_offline``: the default stream's mean time per frame over offline's (bar
  <= 1.3); ``window_over_offline`` likewise;
- ``gflop_per_frame``: FLOPs (``torch.utils.flop_counter``: convolutions and matrix
  products) of offline per frame and of a steady-state ``push`` in each mode, and their
  ratios: the cost without the machine's noise;
- ``trunk_batch1_over_batched``: the trunk alone on one frame against the same frames as one
  batch, per frame: what any frame-by-frame run pays for batch 1 (small convolutions
  parallelize worse, and every op's fixed cost is paid per frame), the floor under
  ``stream_over_offline``;
- memory: resident set size after ``--memory-frames`` / 10 and after ``--memory-frames``
  streamed frames (``memory_growth_mb``, bar <= 50). Streaming 2,000 frames through the full
  network takes over ten minutes on a 2-core CPU, so by default the memory part streams
  through the same pipeline with a ResNet18 at width 1/4 (``--memory-model small``) at the
  same image size; ``--memory-model default`` uses the full network. ``--model small`` times
  that small network instead of the default one.

Offline and stream runs are interleaved ``--repeats`` times and medians taken, so a shared,
noisy machine affects both alike; the 1-minute load average is recorded before and after. CPU: ``--threads`` torch threads (default 2), fp32. CUDA
(when available, or ``--device cuda``): bf16 autocast (``precision="bf16"``).

    .venv/bin/python benchmarks/localize.py [--threads 2] [--frames 28] [--repeats 3] [--smoke]

``--smoke`` runs the same path at tiny sizes in seconds (a check that the script works, its
figures mean nothing). The last line of the output is one JSON object.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

from _smoke import parse_with_smoke

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.openmp import bound_spin_waiting

bound_spin_waiting()  # before torch loads: OpenMP threads spin only briefly (geoloc.openmp)

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from geoloc.data import ImageStatistics
from geoloc.localize import Relocalizer
from geoloc.runtime.config import Config, config_from_dict
from geoloc.runtime.network import model_from_config

BARS = {"stream_over_offline": 1.3, "memory_growth_mb": 50.0}
MODELS = {"default": "resnet34 width 1", "small": "resnet18 width 0.25"}
SMOKE = {
    "frames": 8,
    "repeats": 1,
    "height": 64,
    "image_width": 85,
    "memory_frames": 20,
    "model": "small",
    "threads": 1,
}
"""``--smoke``'s defaults: the small network on one clip and a frame of small images, once,
on one thread (a busy machine's second thread is what makes small ops slow)."""


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=28, help="frames per timed run (4 clips of 7)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--height", type=int, default=256)
    p.add_argument("--image-width", type=int, default=341)
    p.add_argument("--threads", type=int, default=2, help="CPU threads")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    p.add_argument("--memory-frames", type=int, default=2000)
    p.add_argument("--model", default="default", choices=MODELS, help="the timed network")
    p.add_argument("--memory-model", default="small", choices=MODELS)
    args = parse_with_smoke(p, SMOKE)
    return args


def config(small: bool, height: int) -> Config:
    model = {"weights": "random"}
    if small:
        model.update(backbone="resnet18", width=0.25, options={"fc_hidden": 512})
    return config_from_dict({"model": model, "data": {"shorter_side": height}}, "benchmark")


def relocalizer(cfg: Config, height: int, width: int, device: str) -> Relocalizer:
    torch.manual_seed(0)
    mean = torch.full((3, height, width), 0.5)
    stats = ImageStatistics(mean, torch.full((3,), 0.5), torch.full((3,), 0.25), height, 1, "")
    precision = "bf16" if torch.device(device).type == "cuda" else "fp32"
    net = model_from_config(cfg.model, "random")
    weights = ((1.0, 1.0), (1.0, 1.0))
    return Relocalizer(
        net, cfg, image_stats=stats, pgo_weights=weights, device=device, precision=precision
    )


def sync(device: str) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def time_offline(reloc: Relocalizer, frames: list[np.ndarray], device: str) -> float:
    """Seconds per frame of one offline pass."""
    sync(device)
    start = time.perf_counter()
    reloc.localize(frames)
    sync(device)
    return (time.perf_counter() - start) / len(frames)


def time_stream(reloc: Relocalizer, frames: list[np.ndarray], **options: object) -> list[float]:
    """Seconds of each push whose window is full (the steady state)."""
    session = reloc.stream(**options)  # type: ignore[arg-type]
    out = []
    for f in frames:
        start = time.perf_counter()
        result = session.push(f)
        if reloc.device.type == "cuda":
            torch.cuda.synchronize()
        if not result.partial:
            out.append(time.perf_counter() - start)
    return out


def time_trunk(reloc: Relocalizer, frames: list[np.ndarray]) -> tuple[float, float]:
    """Seconds per frame of the trunk at batch 1 and on all ``frames`` as one batch."""
    x = reloc.to_input([reloc.prepare(f, i) for i, f in enumerate(frames)]).to(reloc.device)
    net = reloc.model
    with torch.inference_mode(), reloc.autocast():
        sync(str(reloc.device))
        start = time.perf_counter()
        for i in range(len(x)):
            net.encode(x[i : i + 1])
        sync(str(reloc.device))
        one = (time.perf_counter() - start) / len(x)
        start = time.perf_counter()
        net.encode(x)
        sync(str(reloc.device))
        return one, (time.perf_counter() - start) / len(x)


def flops(fn: object) -> int:
    with FlopCounterMode(display=False) as counter:
        fn()  # type: ignore[operator]
    return int(counter.get_total_flops())


def gflop_per_frame(reloc: Relocalizer, frames: list[np.ndarray]) -> dict[str, float]:
    """Offline per frame, and one steady-state push per stream mode (no PGO: not counted)."""
    n = reloc.steps
    clip = frames[:n]
    out = {"offline": flops(lambda: reloc.localize(clip)) / n}
    for mode in ("carried", "window"):
        session = reloc.stream(mode=mode)
        for f in clip:
            session.push(f)
        out[mode] = flops(lambda s=session: s.push(frames[n]))
    return {k: round(v / 1e9, 3) for k, v in out.items()}


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


def memory(reloc: Relocalizer, frames: list[np.ndarray], total: int) -> dict[str, float]:
    session = reloc.stream()
    marks = {}
    early = max(total // 10, 1)
    for i in range(total):
        session.push(frames[i % len(frames)])
        if i + 1 in (early, total):
            gc.collect()
            marks[i + 1] = rss_mb()
    return {
        f"rss_mb_after_{early}": round(marks[early], 1),
        f"rss_mb_after_{total}": round(marks[total], 1),
        "memory_growth_mb": round(marks[total] - marks[early], 1),
    }


def stats_ms(seconds: list[float]) -> dict[str, float]:
    ms = np.array(seconds) * 1000
    return {
        "p50_ms": round(float(np.percentile(ms, 50)), 1),
        "p95_ms": round(float(np.percentile(ms, 95)), 1),
        "mean_ms": round(float(ms.mean()), 1),
    }


def main() -> None:
    args = parse_args()
    load_before = os.getloadavg()[0]
    torch.set_num_threads(args.threads)
    device = (
        ("cuda" if torch.cuda.is_available() else "cpu") if args.device == "auto" else args.device
    )
    rng = np.random.default_rng(0)
    frames = [
        rng.integers(0, 256, (args.height, args.image_width, 3), dtype=np.uint8)
        for _ in range(args.frames)
    ]
    reloc = relocalizer(
        config(args.model == "small", args.height), args.height, args.image_width, device
    )
    if args.frames <= reloc.steps:
        raise SystemExit(f"--frames: more than one clip ({reloc.steps}) needed, got {args.frames}")
    variants = {
        "carried": {"mode": "carried"},
        "window": {"mode": "window"},
        "carried_pgo": {"mode": "carried", "pgo": True},
    }
    with torch.inference_mode():
        reloc.localize(frames[: 2 * reloc.steps])  # warm-up: allocator, oneDNN kernel choice
        time_stream(reloc, frames[: reloc.steps + 1])
    offline: list[float] = []
    trunk: list[float] = []
    stream: dict[str, list[float]] = {name: [] for name in variants}
    means: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(args.repeats):
        offline.append(time_offline(reloc, frames, device))
        one, batched = time_trunk(reloc, frames)
        trunk.append(one / batched)
        for name, options in variants.items():
            seconds = time_stream(reloc, frames, **options)
            stream[name] += seconds
            means[name].append(statistics.fmean(seconds))
    off = statistics.median(offline)
    result: dict[str, object] = {
        "benchmark": "localize",
        "smoke": args.smoke,
        "offline_frames_per_s": round(1 / off, 3),
        "offline_ms_per_frame": round(1000 * off, 1),
    }
    for name in variants:
        result[f"stream_{name}"] = stats_ms(stream[name])
    result["stream_over_offline"] = round(statistics.median(means["carried"]) / off, 3)
    result["window_over_offline"] = round(statistics.median(means["window"]) / off, 3)
    result["pgo_stream_over_offline"] = round(statistics.median(means["carried_pgo"]) / off, 3)
    result["trunk_batch1_over_batched"] = round(statistics.median(trunk), 3)
    g = gflop_per_frame(reloc, frames)
    result["gflop_per_frame"] = g
    result["stream_over_offline_flops"] = round(g["carried"] / g["offline"], 3)
    result["window_over_offline_flops"] = round(g["window"] / g["offline"], 3)
    same = args.memory_model == args.model
    small = args.memory_model == "small"
    mem_reloc = (
        reloc
        if same
        else relocalizer(config(small, args.height), args.height, args.image_width, device)
    )
    result["memory"] = {
        **memory(mem_reloc, frames, args.memory_frames),
        "model": MODELS[args.memory_model] + (" (the timed one)" if same else ""),
    }
    growth = result["memory"]["memory_growth_mb"]  # type: ignore[index]
    result["bars"] = BARS
    result["bars_hold"] = bool(
        result["stream_over_offline"] <= BARS["stream_over_offline"]  # type: ignore[operator]
        and growth <= BARS["memory_growth_mb"]
    )
    result["config"] = {
        "model": f"lsg full, {MODELS[args.model]}, clips of 7, random weights",
        "frames": [args.height, args.image_width],
        "model_input": [args.height, (args.image_width // 32) * 32],
        "timed_frames": args.frames,
        "repeats": args.repeats,
        "device": device,
        "precision": reloc.precision,
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "machine": platform.machine(),
        # the 1-minute load average before and after: batch-1 work suffers most from a busy CPU
        "load_average": [round(load_before, 2), round(os.getloadavg()[0], 2)],
    }
    print(
        f"offline {result['offline_frames_per_s']} frames/s; stream (carried) p50 "
        f"{result['stream_carried']['p50_ms']} ms, over offline {result['stream_over_offline']}; "  # type: ignore[index]
        f"window over offline {result['window_over_offline']}; memory growth {growth} MB"
    )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
