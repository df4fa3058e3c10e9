"""One method's training step as ``geoloc demo`` trains it, timed in this process.

Run by ``benchmarks/train_throughput.py`` (its ``demo`` part), once per method and code
revision, with the ``geoloc`` to time on ``PYTHONPATH`` (this file adds nothing to
``sys.path``, so a checkout of another revision can be timed with the same script). It
builds the run exactly as :func:`geoloc.training.train` does (the demo's config from
:func:`geoloc.paper.demo.pipeline.demo_config`, its datasets, learner and batch order), then takes
``--warmup`` steps and times ``--steps`` more: the wait for each batch (the loader: reading,
decoding, transforming) apart from the step itself (forward, loss, backward, Adam). FLOPs
of one step are counted as ``benchmarks/model_throughput.py`` counts them
(``FlopCounterMode``: convolutions and matrix products), forward and backward. The fp32
matmul peak is measured in the same process right after (2048 x 2048, ``--matmul-size``,
median of 5). Without ``--scene`` the demo's scene (seed 0) is rendered first, into a
temporary folder.

    PYTHONPATH=. python benchmarks/demo_step.py [--method lsg-full] [--scene ROOT] [--steps 10]

``--smoke`` takes one timed step, no warm-up, on a small rendering of the demo's scene,
in seconds (a check that the script works, its figures mean nothing). Prints one JSON object.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from _smoke import parse_with_smoke

# Bound OpenMP's spin-waiting before torch loads (geoloc.openmp). The revisions without
# geoloc.openmp did it on `import geoloc`, which find_spec runs.
if importlib.util.find_spec("geoloc.openmp") is not None:
    from geoloc.openmp import bound_spin_waiting

    bound_spin_waiting()

from geoloc.data.synth import synthesize_scene
from geoloc.paper.demo.pipeline import (
    DEMO_METHODS,
    DEMO_SCENE,
    DemoBudget,
    demo_config,
    isotropic_translation_stats,
)
from geoloc.training import loop as T
from geoloc.training.distributed import setup

SMOKE = {"steps": 1, "warmup": 0, "scene_frames": 16, "matmul_size": 256}
"""``--smoke``'s defaults: one timed step, no warm-up, 16 frames a sequence, a small matmul."""


def matmul_gflops(size: int = 2048) -> float:
    """This process's fp32 ``size`` x ``size`` matmul rate (GFLOP/s), median of 5."""
    import torch

    a, b = torch.randn(size, size), torch.randn(size, size)
    torch.mm(a, b)
    times = []
    for _ in range(5):
        start = time.perf_counter()
        torch.mm(a, b)
        times.append(time.perf_counter() - start)
    return 2 * size**3 / statistics.median(times) / 1e9


def step_flops(step: Any) -> int:
    """Convolution and matmul FLOPs of one call of ``step`` (forward and backward)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        step()
    return int(counter.get_total_flops())


def render_demo_scene(work: Path, frames: int | None = None) -> Path:
    """Render the demo's scene ``synth`` (seed 0) into ``work``, ``frames`` per sequence (the
    demo's own when None); returns ``work``, the root holding it."""
    sizes = {} if frames is None else {"frames": frames}
    synthesize_scene(work, name="synth", seed=0, **{**DEMO_SCENE, **sizes})
    return work


def demo_run(method: str, root: Path, scene: str) -> T._Run:
    """The run ``geoloc demo`` trains for ``method`` (seed 0), built as ``train`` builds it."""
    m = next(m for m in DEMO_METHODS if m.name == method)
    cfg = demo_config(m, DemoBudget(), 0, isotropic_translation_stats(root, scene))
    dist = setup(cfg.train.device)
    data = T._run_data("7scenes", root, scene, cfg, None)
    learner = T._learner(cfg, dist)
    per_epoch = T._steps_per_epoch(data, cfg.train, dist)
    return T._Run(cfg, dist, "7scenes", root, scene, Path("unused"), data, per_epoch, learner, "")


def time_demo(method: str, root: Path, scene: str, warmup: int, steps: int) -> dict[str, Any]:
    start = time.perf_counter()
    run = demo_run(method, root, scene)
    setup_s = time.perf_counter() - start
    state = T._start(run, None)
    samples = T._samples(run, 0, 0)
    wait = compute = 0.0
    losses, frames = [], 0
    for k in range(warmup + steps):
        t0 = time.perf_counter()
        batch = next(samples)
        t1 = time.perf_counter()
        out = T.train_step(run.learner, batch, run.cfg.optim.lr, state, run.data.train_transform)
        t2 = time.perf_counter()
        state.advance(run.steps_per_epoch)
        losses.append(out.loss)
        if k >= warmup:
            wait, compute, frames = wait + t1 - t0, compute + t2 - t1, frames + out.frames
    flops = step_flops(
        lambda: T.train_step(run.learner, batch, run.cfg.optim.lr, state, run.data.train_transform)
    )
    return {
        "frames_per_step": out.frames,
        "frames_per_s": frames / (wait + compute),
        "data_wait_share": wait / (wait + compute),
        "gflop_per_frame": flops / out.frames / 1e9,
        "setup_s": setup_s,
        "losses": losses,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    trained = [m.name for m in DEMO_METHODS if m.trains]
    p.add_argument("--method", default="lsg-full", choices=trained)
    p.add_argument(
        "--scene", type=Path, help="the root of the demo's scene 'synth' (default: rendered now)"
    )
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--scene-frames", type=int, help="frames per sequence when rendering the scene")
    p.add_argument("--matmul-size", type=int, default=2048, help="the peak's square matmul")
    args = parse_with_smoke(p, SMOKE)
    import torch

    with tempfile.TemporaryDirectory(prefix="demo-step-") as work:
        scene = args.scene or render_demo_scene(Path(work), args.scene_frames)
        out = time_demo(args.method, scene, "synth", args.warmup, args.steps)
    peak = matmul_gflops(args.matmul_size)
    out["gflop_per_s"] = out["gflop_per_frame"] * out["frames_per_s"]
    out["matmul_gflop_per_s"] = peak
    out["fraction_of_peak"] = out["gflop_per_s"] / peak
    out["threads"] = torch.get_num_threads()
    out["smoke"] = args.smoke
    print(json.dumps(out))


if __name__ == "__main__":
    main()
