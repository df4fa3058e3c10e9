"""Inference throughput of SeqRelocNet against PoseNet with the same backbone, in one run.

Per-frame time of both networks on ``--frames``-frame clips, their FLOPs per frame (counted
with ``torch.utils.flop_counter.FlopCounterMode``: convolutions and matrix products, the
elementwise work is not counted), and the achieved FLOP rate as a fraction of a same-run
2048 x 2048 matmul (``--matmul-size``; this machine's practical peak; fp32 on the CPU, bf16
under CUDA autocast). Timings are interleaved (SeqRelocNet, PoseNet, matmul, repeat) and the
median of each is used, so a shared, noisy machine affects all three alike.

Input size: the trunk needs multiples of 32, so the default 256x341 images (shorter side 256,
4:3) are zero-padded on the right to 256x352 (11 columns; no pixel is lost, the padded
columns are counted in the FLOPs). ``--crop`` centre-crops to 256x320 instead.

CPU: ``torch.inference_mode``, channels_last weights, ``--threads`` threads. CUDA (when
available, or ``--device cuda``): bf16 autocast and channels_last.

    .venv/bin/python benchmarks/model_throughput.py [--threads 2] [--repeats 5] [--smoke]

``--smoke`` runs the same path at tiny sizes in seconds (a check that the script works, its
figures mean nothing). The last line of the output is one JSON object (lsg_over_posenet,
lsg_frames_per_s, fraction_of_matmul_peak, ...).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

from _smoke import parse_with_smoke

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.openmp import bound_spin_waiting

bound_spin_waiting()  # before torch loads: OpenMP threads spin only briefly (geoloc.openmp)

import torch
import torch.nn.functional as F
from torch.utils.flop_counter import FlopCounterMode

from geoloc.models import build_model
from geoloc.models.inputs import STRIDE

SMOKE = {
    "backbone": "resnet18",
    "width": 0.25,
    "frames": 2,
    "height": 64,
    "image_width": 85,
    "repeats": 1,
    "matmul_size": 256,
    "threads": 1,
}
"""``--smoke``'s defaults: a small network on two small frames, one repetition, one thread."""


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--backbone", default="resnet34", choices=["resnet18", "resnet34"])
    p.add_argument("--width", type=float, default=1.0, help="channel-width multiplier")
    p.add_argument("--frames", type=int, default=7, help="frames per clip")
    p.add_argument("--batch", type=int, default=1, help="clips per forward pass")
    p.add_argument("--height", type=int, default=256)
    p.add_argument("--image-width", type=int, default=341)
    p.add_argument(
        "--crop", action="store_true", help="centre-crop to a multiple of 32 instead of padding"
    )
    p.add_argument("--repeats", type=int, default=5, help="timed repetitions of each model")
    p.add_argument("--threads", type=int, default=None, help="CPU threads (default: torch's)")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    p.add_argument("--matmul-size", type=int, default=2048, help="the peak's square matmul")
    args = parse_with_smoke(p, SMOKE)
    return args


def fit_to_stride(clip: torch.Tensor, crop: bool) -> torch.Tensor:
    """Zero-pad (right / bottom) or centre-crop ``H`` and ``W`` to multiples of the stride."""
    H, W = clip.shape[-2:]
    if crop:
        h, w = (H // STRIDE) * STRIDE, (W // STRIDE) * STRIDE
        top, left = (H - h) // 2, (W - w) // 2
        return clip[..., top : top + h, left : left + w]
    return F.pad(clip, (0, -W % STRIDE, 0, -H % STRIDE))


def timed(fn: Callable[[], object], sync: Callable[[], None]) -> float:
    sync()
    start = time.perf_counter()
    fn()
    sync()
    return time.perf_counter() - start


def flops_of(fn: Callable[[], object]) -> tuple[int, dict[str, int]]:
    with FlopCounterMode(display=False) as counter:
        fn()
    per_module = {k: sum(v.values()) for k, v in counter.get_flop_counts().items()}
    return counter.get_total_flops(), per_module


def main() -> None:
    args = parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(
        ("cuda" if torch.cuda.is_available() else "cpu") if args.device == "auto" else args.device
    )
    cuda = device.type == "cuda"
    sync = torch.cuda.synchronize if cuda else (lambda: None)
    torch.manual_seed(0)
    common = {"backbone": args.backbone, "width": args.width, "weights": "random"}
    models = {
        "lsg": build_model("lsg", **common),
        "posenet": build_model("posenet", **common),
    }
    for name, m in models.items():
        models[name] = m.eval().to(device).to(memory_format=torch.channels_last)
    raw = torch.randn(args.batch, args.frames, 3, args.height, args.image_width, device=device)
    clip = fit_to_stride(raw, args.crop)
    frames = args.batch * args.frames
    autocast = torch.autocast("cuda", dtype=torch.bfloat16) if cuda else contextlib.nullcontext()
    mm_dtype = torch.bfloat16 if cuda else torch.float32
    n = args.matmul_size
    a = torch.randn(n, n, device=device, dtype=mm_dtype)
    b = torch.randn(n, n, device=device, dtype=mm_dtype)
    mm_reps = 20 if cuda else 4

    def run(name: str) -> Callable[[], object]:
        # padding/cropping is part of the timed path: it is what a 341-wide image needs
        return lambda: models[name](fit_to_stride(raw, args.crop))

    def matmul() -> None:
        for _ in range(mm_reps):
            torch.mm(a, b)

    with torch.inference_mode(), autocast:
        flops = {name: flops_of(run(name)) for name in models}
        for name in models:  # warm-up (allocator, oneDNN / cuDNN kernel choice)
            run(name)()
        matmul()
        times: dict[str, list[float]] = {"lsg": [], "posenet": [], "matmul": []}
        for _ in range(args.repeats):
            for name in models:
                times[name].append(timed(run(name), sync))
            times["matmul"].append(timed(matmul, sync))

    med = {k: statistics.median(v) for k, v in times.items()}
    matmul_gflops = mm_reps * 2 * n**3 / med["matmul"] / 1e9
    result: dict[str, object] = {"benchmark": "model_throughput", "smoke": args.smoke}
    for name in models:
        per_frame = flops[name][0] / frames
        fps = frames / med[name]
        gflops = per_frame * fps / 1e9
        result[f"{name}_frames_per_s"] = round(fps, 3)
        result[f"{name}_ms_per_frame"] = round(1000 * med[name] / frames, 2)
        result[f"{name}_gflop_per_frame"] = round(per_frame / 1e9, 3)
        result[f"{name}_gflop_per_s"] = round(gflops, 1)
        result[f"{name}_fraction_of_matmul_peak"] = round(gflops / matmul_gflops, 3)
    result["lsg_over_posenet"] = round(med["lsg"] / med["posenet"], 3)
    result["lsg_over_posenet_flops"] = round(flops["lsg"][0] / flops["posenet"][0], 3)
    result["fraction_of_matmul_peak"] = result["lsg_fraction_of_matmul_peak"]
    result["matmul_gflop_per_s"] = round(matmul_gflops, 1)
    result["lsg_gflop_per_frame_by_module"] = {
        k.split(".", 1)[1]: round(v / frames / 1e9, 3)
        for k, v in flops["lsg"][1].items()
        if k.count(".") == 1
    }
    result["config"] = {
        "backbone": args.backbone,
        "width": args.width,
        "clip": [args.batch, args.frames, 3, args.height, args.image_width],
        "model_input": list(clip.shape),
        "fit": "centre-crop" if args.crop else "zero-pad right/bottom",
        "repeats": args.repeats,
        "matmul_size": n,
        "device": str(device),
        "dtype": "bf16 autocast" if cuda else "fp32",
        "threads": torch.get_num_threads(),
        "channels_last": True,
        "torch": torch.__version__,
        "machine": platform.machine(),
    }
    print(
        f"SeqRelocNet {result['lsg_frames_per_s']} frames/s, PoseNet "
        f"{result['posenet_frames_per_s']} frames/s (time ratio {result['lsg_over_posenet']}, "
        f"FLOP ratio {result['lsg_over_posenet_flops']}); matmul {matmul_gflops:.1f} GFLOP/s"
    )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
