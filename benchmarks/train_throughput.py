"""Training throughput: the demo's training steps (against another revision's), and
SeqRelocNet at the paper's size per precision.

``demo`` (the default on the CPU): each demo method's training step exactly as
``geoloc demo`` trains it (:mod:`benchmarks.demo_step`, one process per method and
revision, on the demo's scene: seed 0, 160x120 frames, shorter side 64, ResNet18 at width
1/4, 40 frames a step), timed in turns (this revision, then ``--baseline``'s, method after
method, ``--rounds`` times; the median of each is kept). Per method: training frames/s, the
share of each step spent waiting for the batch, FLOPs per frame (forward and backward,
counted as ``benchmarks/model_throughput.py`` counts them), achieved GFLOP/s and its
fraction of the fp32 matmul peak measured in the same process. With ``--baseline DIR``
(a checkout of another revision, e.g. ``git worktree add DIR REV``) the same steps run with
that revision's ``geoloc``, in the environment this script was started with, and the ratio
of frames/s and whether both took the same losses are reported. ``paper`` is the reference
at the paper's size timed in this process: ResNet34 at width 1, ``--batch`` clips of
``--steps`` frames at ``--size``, random clips (no data wait), fp32. Without ``--scene`` the
demo's scene is rendered first, into a temporary folder (about 20 s).

``train``, ``inference``, ``compile`` (the default with a GPU): the training step
(:func:`geoloc.training.step.train_step`; channels_last on CUDA, as ``geoloc train``
builds it) at each of ``--precisions`` at the paper's size, its peak memory on CUDA; bf16
inference in eval mode; the bf16 step under ``train.compile``'s
:func:`~geoloc.training.step.compile_network` (its first step, which compiles, apart).

    python benchmarks/train_throughput.py --baseline ../base [--scene DIR] [--rounds 2]
    python benchmarks/train_throughput.py --device cuda [--precisions fp32 bf16] [--parts ...]

``--smoke`` runs every part but ``compile`` at tiny sizes in seconds (the demo part: one
method, one step, on a small rendering of the demo's scene; a check that the script works,
its figures mean nothing). The last line printed is one JSON object: ``frames_per_s`` and
``demo_step_fraction_of_peak`` per demo method, ``speedup`` (frames/s over the baseline's),
``demo_train_estimate_s`` (the demo's training of those methods at those rates), and the
other parts' figures (``bf16_over_fp32``: the ratio of steps/s).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.openmp import bound_spin_waiting, given_environment

bound_spin_waiting()  # before torch loads: OpenMP threads spin only briefly (geoloc.openmp)

import torch
from demo_step import matmul_gflops, render_demo_scene, step_flops

from geoloc.paper.demo.pipeline import DEMO_METHODS, DemoBudget
from geoloc.runtime.config import load_config
from geoloc.runtime.network import model_from_config
from geoloc.training.distributed import Dist
from geoloc.training.losses import build_loss
from geoloc.training.state import TrainState
from geoloc.training.step import (
    Learner,
    ModelAndLoss,
    autocast,
    compile_network,
    grad_scaler,
    train_step,
)

ROOT = Path(__file__).resolve().parents[1]
SMOKE: dict[str, Any] = {
    "parts": ["demo", "paper", "train", "inference"],
    "methods": ["lsg-full"],
    "rounds": 1,
    "demo_steps": 1,
    "demo_warmup": 0,
    "scene_frames": 16,
    "batch": 1,
    "steps": 2,
    "size": (64, 64),
    "width": 0.125,
    "repeats": 2,
    "warmup": 1,
    "matmul_size": 256,
}
"""``--smoke``'s defaults: every part but ``compile`` (its compiling takes minutes); one demo
method for one step on 16-frame sequences; the other parts on 2-frame clips of 64x64 through a
network of width 1/8; a small matmul."""


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _learner(device: torch.device, precision: str, width: float, compile_: bool) -> Learner:
    cfg = load_config(overrides={"model": {"width": width, "weights": "random"}})
    net = model_from_config(cfg.model, "random")
    if device.type == "cuda":
        net = net.to(memory_format=torch.channels_last)
    net = net.to(device)
    loss = build_loss("lsg", cfg.loss, joint=True).to(device)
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


def _timed(call: Callable[[], Any], device: torch.device, warmup: int, repeats: int) -> dict:
    """``{"first_s", "seconds", "last"}``: the first call (warm-up), the mean of ``repeats``
    calls after ``warmup`` in all, and the last call's result; synchronized on CUDA."""
    start = time.perf_counter()
    call()
    _sync(device)
    first_s = time.perf_counter() - start
    for _ in range(warmup - 1):
        call()
    _sync(device)
    start = time.perf_counter()
    for _ in range(repeats):
        last = call()
    _sync(device)
    return {"first_s": first_s, "seconds": (time.perf_counter() - start) / repeats, "last": last}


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
    count_flops: bool = False,
) -> dict[str, Any]:
    """Steps/s, frames/s and peak memory (GiB, CUDA) of the training step at ``precision``;
    with ``count_flops``, its FLOPs per frame (forward and backward) too."""
    torch.manual_seed(0)
    learner = _learner(device, precision, width, compile_)
    sample = _batch(batch, steps, size)
    state = TrainState()
    if device.type == "cuda":
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats(device)
    losses: list[float] = []

    def step() -> float:
        losses.append(train_step(learner, sample, 1e-4, state).loss)
        return losses[-1]

    t = _timed(step, device, warmup, repeats)
    out: dict[str, Any] = {
        "steps_per_s": round(1 / t["seconds"], 3),
        "frames_per_s": round(batch * steps / t["seconds"], 1),
        "first_step_s": round(t["first_s"], 2),
        "loss_first": round(losses[0], 3),
        "loss_last": round(t["last"], 3),
    }
    if device.type == "cuda":
        out["peak_memory_gib"] = round(torch.cuda.max_memory_allocated(device) / 2**30, 2)
    if count_flops:
        out["gflop_per_frame"] = round(step_flops(step) / (batch * steps) / 1e9, 3)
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
        t = _timed(lambda: net(clip), device, 2, repeats)
    return {
        "frames_per_s": round(batch * steps / t["seconds"], 1),
        "precision": precision,
        "via": "model",
    }


def _demo_step(
    code: Path, method: str, scene: Path, steps: int, warmup: int, matmul_size: int
) -> dict[str, Any]:
    """One ``demo_step.py`` process timing ``method`` with the ``geoloc`` of checkout ``code``."""
    script = Path(__file__).with_name("demo_step.py")
    args = ["--method", method, "--scene", str(scene), "--steps", str(steps)]
    args += ["--warmup", str(warmup), "--matmul-size", str(matmul_size)]
    done = subprocess.run(
        [sys.executable, str(script), *args],
        # as this script was started: each revision chooses its own OpenMP wait policy
        env={**given_environment(), "PYTHONPATH": str(code)},
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        raise RuntimeError(f"demo_step.py {method} with {code} failed:\n{done.stderr[-2000:]}")
    result: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def _summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Medians over the rounds of one method and revision."""
    med = {
        k: statistics.median(r[k] for r in runs)
        for k in ("frames_per_s", "data_wait_share", "gflop_per_s", "matmul_gflop_per_s")
    }
    med["fraction_of_peak"] = statistics.median(r["fraction_of_peak"] for r in runs)
    return {
        "frames_per_s": round(med["frames_per_s"], 1),
        "data_wait_share": round(med["data_wait_share"], 3),
        "gflop_per_frame": round(runs[0]["gflop_per_frame"], 4),
        "gflop_per_s": round(med["gflop_per_s"], 2),
        "matmul_gflop_per_s": round(med["matmul_gflop_per_s"], 1),
        "fraction_of_peak": round(med["fraction_of_peak"], 4),
        "frames_per_step": runs[0]["frames_per_step"],
        "setup_s": round(statistics.median(r["setup_s"] for r in runs), 1),
        "threads": runs[0]["threads"],
    }


def time_demo(
    methods: list[str],
    scene: Path,
    baseline: Path | None,
    steps: int,
    warmup: int,
    rounds: int,
    matmul_size: int = 2048,
) -> dict[str, Any]:
    """Each method's demo step with this revision and ``baseline``'s, in turns."""
    codes = {"this": ROOT, **({"baseline": baseline} if baseline else {})}
    runs: dict[str, dict[str, list[dict[str, Any]]]] = {m: {c: [] for c in codes} for m in methods}
    for _ in range(rounds):
        for method in methods:
            for name, code in codes.items():
                run = _demo_step(code, method, scene, steps, warmup, matmul_size)
                runs[method][name].append(run)
    budget = DemoBudget()
    out: dict[str, Any] = {}
    for method, by_code in runs.items():
        entry = {name: _summary(r) for name, r in by_code.items()}
        frames = budget.steps * entry["this"]["frames_per_step"]
        entry["train_estimate_s"] = round(frames / entry["this"]["frames_per_s"], 1)
        if baseline:
            base = entry["baseline"]
            entry["speedup"] = round(entry["this"]["frames_per_s"] / base["frames_per_s"], 2)
            entry["baseline_train_estimate_s"] = round(frames / base["frames_per_s"], 1)
            entry["same_losses"] = all(
                a["losses"] == b["losses"] for a, b in zip(*by_code.values(), strict=True)
            )
        out[method] = entry
    return out


def _demo_scene(path: Path | None, work: Path, frames: int | None) -> Path:
    """The root holding the demo's scene ``synth`` (seed 0): ``path``, else rendered into
    ``work`` (``frames`` per sequence; None: the demo's)."""
    if path is not None:
        if not (path / "synth").is_dir():
            raise SystemExit(f"--scene {path}: no scene 'synth' in it (render it with this script)")
        return path
    return render_demo_scene(work, frames)


def _size(text: str) -> tuple[int, int]:
    h, w = (int(v) for v in text.lower().split("x"))
    return h, w


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="auto", help="auto (CUDA when available), cpu, cuda")
    p.add_argument("--precisions", nargs="+", default=["fp32", "bf16"])
    p.add_argument("--batch", type=int, default=None, help="clips per step (16; 1 for paper)")
    p.add_argument("--steps", type=int, default=7, help="frames per clip")
    p.add_argument("--size", type=_size, default=(256, 320), help="HxW after the crop")
    p.add_argument("--width", type=float, default=1.0)
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--warmup", type=int, default=3)
    trained = [m.name for m in DEMO_METHODS if m.trains]
    p.add_argument("--methods", nargs="+", choices=trained, default=["posenet", "lsg-full"])
    p.add_argument("--baseline", type=Path, help="a checkout of the revision to compare with")
    p.add_argument("--scene", type=Path, help="a folder holding the demo's scene 'synth'")
    p.add_argument("--demo-steps", type=int, default=10, help="timed steps per demo process")
    p.add_argument("--demo-warmup", type=int, default=2, help="untimed steps per demo process")
    p.add_argument("--rounds", type=int, default=2, help="turns of every demo method")
    p.add_argument("--scene-frames", type=int, help="frames per sequence when rendering the scene")
    p.add_argument("--matmul-size", type=int, default=2048, help="the peak's square matmul")
    p.add_argument("--smoke", action="store_true", help="tiny sizes, seconds: a check")
    p.add_argument(
        "--parts",
        nargs="+",
        choices=["demo", "paper", "train", "inference", "compile"],
        help="what to time (default: demo and paper on the CPU, train and inference on CUDA)",
    )
    args = p.parse_args()
    if args.smoke:  # the same run with SMOKE's defaults; options given still win
        p.set_defaults(**SMOKE)
        args = p.parse_args()
    auto = "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(auto if args.device == "auto" else args.device)
    parts = args.parts or (["train", "inference"] if device.type == "cuda" else ["demo", "paper"])
    batch = args.batch or (1 if "paper" in parts else 16)
    shape = {"batch": batch, "steps": args.steps, "size": list(args.size), "width": args.width}
    kw: dict[str, Any] = {**shape, "size": args.size}
    result: dict[str, Any] = {
        "benchmark": "train_throughput",
        "smoke": args.smoke,
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "machine": platform.machine(),
        "torch": torch.__version__,
        "load_average_before": [round(v, 2) for v in os.getloadavg()],
    }
    if "demo" in parts:
        with tempfile.TemporaryDirectory() as work:
            scene = _demo_scene(args.scene, Path(work), args.scene_frames)
            demo = time_demo(
                args.methods,
                scene,
                args.baseline,
                args.demo_steps,
                args.demo_warmup,
                args.rounds,
                args.matmul_size,
            )
        result["demo"] = demo
        result["frames_per_s"] = {m: d["this"]["frames_per_s"] for m, d in demo.items()}
        result["demo_step_fraction_of_peak"] = {
            m: d["this"]["fraction_of_peak"] for m, d in demo.items()
        }
        result["demo_train_estimate_s"] = {m: d["train_estimate_s"] for m, d in demo.items()}
        if args.baseline:
            result["speedup"] = {m: d["speedup"] for m, d in demo.items()}
            result["baseline"] = str(args.baseline)
    if "paper" in parts:
        paper = time_training(
            torch.device("cpu"), "fp32", repeats=3, warmup=1, count_flops=True, **kw
        )
        peak = matmul_gflops(args.matmul_size)
        paper["gflop_per_s"] = round(paper["gflop_per_frame"] * paper["frames_per_s"], 1)
        paper["matmul_gflop_per_s"] = round(peak, 1)
        paper["fraction_of_peak"] = round(paper["gflop_per_s"] / peak, 4)
        result["paper"] = {**paper, "shape": shape}
    if "train" in parts:
        result["shape"] = shape
        result["train"] = {
            prec: time_training(device, prec, repeats=args.repeats, warmup=args.warmup, **kw)
            for prec in args.precisions
        }
        tr = result["train"]
        if "fp32" in tr and "bf16" in tr:
            result["bf16_over_fp32"] = round(
                tr["bf16"]["steps_per_s"] / tr["fp32"]["steps_per_s"], 2
            )
    if "inference" in parts:
        result["inference_bf16"] = time_inference(device, "bf16", repeats=args.repeats, **kw)
    if "compile" in parts:
        try:
            result["compile_bf16"] = time_training(
                device, "bf16", repeats=args.repeats, warmup=args.warmup, compile_=True, **kw
            )
        except Exception as err:  # report why it does not compile, keep the other figures
            result["compile_bf16"] = {"error": f"{type(err).__name__}: {str(err)[:300]}"}
    result["load_average_after"] = [round(v, 2) for v in os.getloadavg()]
    print(json.dumps(result))


if __name__ == "__main__":
    main()
