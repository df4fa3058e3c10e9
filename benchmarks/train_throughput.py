"""Training steps per second of SeqRelocNet at each precision, side by side, and bf16 inference.

Times geoloc's own training step (:func:`geoloc.engine.trainstep.train_step`: forward under
autocast, the paper's loss in float32, backward, Adam; channels_last on CUDA, as
``geoloc train`` builds it) on random clips at the paper's size by default: batch 16 clips x
7 frames, 256x320 (after the crop), ResNet34 at width 1, random weights. Each precision is
warmed up (cuDNN picks its kernels), then timed over ``--repeats`` steps, synchronized; on
CUDA the peak memory of each is reported. Inference: frames per second of the same network
in eval mode under bf16 autocast (``torch.inference_mode``), batch of ``--batch`` clips.
``--parts`` chooses what runs: ``train`` (each of ``--precisions``), ``inference``,
``compile`` (the bf16 step with ``train.compile``'s :func:`~geoloc.engine.trainstep.compile_network`,
its first step, which compiles, reported apart).

    python benchmarks/train_throughput.py [--device cuda] [--precisions fp32 bf16] [--parts ...]
    python benchmarks/train_throughput.py --device cpu --batch 2 --size 64x96 --width 0.25

The last line printed is one JSON object (``bf16_over_fp32`` is the ratio of steps/s).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.engine.config import load_config
from geoloc.engine.distributed import Dist
from geoloc.engine.losses import build_loss
from geoloc.engine.network import model_from_config
from geoloc.engine.trainstate import TrainState
from geoloc.engine.trainstep import (
    Learner,
    ModelAndLoss,
    autocast,
    compile_network,
    grad_scaler,
    train_step,
)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _learner(device: torch.device, precision: str, width: float, compile_: bool) -> Learner:
    cfg = load_config(overrides={"model": {"width": width, "weights": "random"}})
    net = model_from_config(cfg.model, "random")
    if device.type == "cuda":
        net = net.to(memory_format=torch.channels_last)
    net = net.to(device)
    loss = build_loss("lsg", joint=True, beta=-3.0, gamma=0.0).to(device)
    optimizer = torch.optim.Adam([*net.parameters(), *loss.parameters()], lr=1e-4)
    if compile_:
        compile_network(net)
    module: torch.nn.Module = ModelAndLoss(net, loss)
    return Learner(
        net,
        loss,
        optimizer,
        module,
        Dist(0, 1, 0, device),
        False,
        precision=precision,
        scaler=grad_scaler(device, precision),
    )


def _batch(batch: int, steps: int, size: tuple[int, int]) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    poses = torch.zeros(batch, steps, 7)
    poses[..., :3] = torch.randn(batch, steps, 3, generator=g)
    poses[..., 6] = 1.0
    return {"images": torch.randn(batch, steps, 3, *size, generator=g), "poses": poses}


def time_training(
    device: torch.device,
    precision: str,
    *,
    batch: int = 16,
    steps: int = 7,
    size: tuple[int, int] = (256, 320),
    width: float = 1.0,
    repeats: int = 10,
    warmup: int = 3,
    compile_: bool = False,
) -> dict[str, Any]:
    """Steps/s, frames/s and peak memory (GiB, CUDA) of the training step at ``precision``."""
    torch.manual_seed(0)
    learner = _learner(device, precision, width, compile_)
    sample = _batch(batch, steps, size)
    state = TrainState()
    if device.type == "cuda":
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats(device)
    start = time.perf_counter()
    first_loss = train_step(learner, sample, 1e-4, state).loss
    _sync(device)
    first_s = time.perf_counter() - start
    for _ in range(warmup - 1):
        train_step(learner, sample, 1e-4, state)
    _sync(device)
    start = time.perf_counter()
    for _ in range(repeats):
        last = train_step(learner, sample, 1e-4, state)
    _sync(device)
    seconds = (time.perf_counter() - start) / repeats
    out: dict[str, Any] = {
        "steps_per_s": round(1 / seconds, 3),
        "frames_per_s": round(batch * steps / seconds, 1),
        "first_step_s": round(first_s, 2),
        "loss_first": round(first_loss, 3),
        "loss_last": round(last.loss, 3),
    }
    if device.type == "cuda":
        out["peak_memory_gib"] = round(torch.cuda.max_memory_allocated(device) / 2**30, 2)
    return out


@torch.inference_mode()
def time_inference(
    device: torch.device,
    precision: str,
    *,
    batch: int = 16,
    steps: int = 7,
    size: tuple[int, int] = (256, 320),
    width: float = 1.0,
    repeats: int = 10,
) -> dict[str, Any]:
    """Frames/s of the network alone (eval mode) at ``precision``."""
    net = _learner(device, precision, width, False).net.eval()
    clip = _batch(batch, steps, size)["images"].to(device)
    with autocast(device, precision):
        for _ in range(2):
            net(clip)
        _sync(device)
        start = time.perf_counter()
        for _ in range(repeats):
            net(clip)
        _sync(device)
    seconds = (time.perf_counter() - start) / repeats
    return {
        "frames_per_s": round(batch * steps / seconds, 1),
        "precision": precision,
        "via": "model",
    }


def _size(text: str) -> tuple[int, int]:
    h, w = (int(v) for v in text.lower().split("x"))
    return h, w


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="auto", help="auto (CUDA when available), cpu, cuda")
    p.add_argument("--precisions", nargs="+", default=["fp32", "bf16"])
    p.add_argument("--batch", type=int, default=16, help="clips per step")
    p.add_argument("--steps", type=int, default=7, help="frames per clip")
    p.add_argument("--size", type=_size, default=(256, 320), help="HxW after the crop")
    p.add_argument("--width", type=float, default=1.0)
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument(
        "--parts",
        nargs="+",
        choices=["train", "inference", "compile"],
        default=["train", "inference"],
        help="what to time (compile: the bf16 step under torch.compile)",
    )
    args = p.parse_args()
    auto = "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(auto if args.device == "auto" else args.device)
    shape = {"batch": args.batch, "steps": args.steps, "size": list(args.size), "width": args.width}
    kw: dict[str, Any] = {**shape, "size": args.size}
    result: dict[str, Any] = {
        "benchmark": "train_throughput",
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "torch": torch.__version__,
        "shape": shape,
    }
    if "train" in args.parts:
        result["train"] = {
            prec: time_training(device, prec, repeats=args.repeats, warmup=args.warmup, **kw)
            for prec in args.precisions
        }
        tr = result["train"]
        if "fp32" in tr and "bf16" in tr:
            result["bf16_over_fp32"] = round(
                tr["bf16"]["steps_per_s"] / tr["fp32"]["steps_per_s"], 2
            )
    if "inference" in args.parts:
        result["inference_bf16"] = time_inference(device, "bf16", repeats=args.repeats, **kw)
    if "compile" in args.parts:
        try:
            result["compile_bf16"] = time_training(
                device, "bf16", repeats=args.repeats, warmup=args.warmup, compile_=True, **kw
            )
        except Exception as err:  # report why it does not compile, keep the other figures
            result["compile_bf16"] = {"error": f"{type(err).__name__}: {str(err)[:300]}"}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
