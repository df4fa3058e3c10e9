"""``geoloc demo``: the paper's comparison, end to end, on a synthetic scene and a CPU.

It renders a scene with the hard cases (texture-less walls, repetitive textures, look-alike
alcoves; :mod:`geoloc.data.synth`), trains PoseNet, MapNet and SeqRelocNet in its three
variants (basic, content, full) with the same budget — the same number of optimizer steps
over the same number of frames per step — evaluates each (SeqRelocNet full with and without
test-time PGO), refines PoseNet's and SeqRelocNet full's poses against a map of the training
frames (``posenet+map``; ``lsg-full+map``, fused with its VO over each sequence in passes:
:func:`geoloc.mapping.refine_and_fuse`) and writes ``OUT/report.md`` and ``OUT/results.json``.

``OUT/`` receives ``scene/`` (the rendered scene), ``map/`` (its map), ``runs/METHOD/``
(checkpoints, logs),
``eval/METHOD/`` (each method's metrics.json, predictions, plots, report), ``plots/``
(trajectories and error CDFs side by side), ``results.json`` (method name -> metrics.json),
``subsets.json`` (method name -> errors on the tours, the look-alike walks and the look-alike
frames) and ``report.md``.

Which function to use: :func:`run_demo`; ``geoloc demo`` calls it, ``experiments/ablation.py``
runs it over several seeds.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from geoloc.data import FramePool, isotropic_std, open_scene
from geoloc.data.synth import read_lookalike_frames, read_sequence_plans, synthesize_scene
from geoloc.evaluation import evaluate
from geoloc.io import write_json
from geoloc.mapping import SceneMap
from geoloc.paper.demo.analysis import (
    RATIOS,
    SUBSETS,
    ablation_summary,
    showcase_sequences,
    subset_summaries,
)
from geoloc.reporting import write_demo_report
from geoloc.runtime.config import Config, config_from_dict
from geoloc.training import train

__all__ = [
    "DEMO_METHODS",
    "DEMO_SCENE",
    "UNCERTAINTY_METHODS",
    "DemoBudget",
    "DemoMethod",
    "demo_config",
    "run_demo",
]


@dataclass(frozen=True)
class DemoMethod:
    """One row of the comparison: which network, which variant, and test-time PGO or not."""

    name: str
    model: str
    variant: str
    pgo: bool = False
    trains: bool = True  # False: evaluates the checkpoint of the method named by ``weights_of``
    weights_of: str | None = None
    uncertainty: bool = False  # model.uncertainty: per-frame scales, calibrated in eval
    map: bool = False  # every pose refined against the scene's map (geoloc eval --map)
    map_fusion: bool = False  # and fused with the network's VO (--map-fusion)


DEMO_METHODS: tuple[DemoMethod, ...] = (
    DemoMethod("posenet", "posenet", "full"),
    DemoMethod("mapnet", "mapnet", "full"),
    DemoMethod("lsg-basic", "lsg", "basic"),
    DemoMethod("lsg-content", "lsg", "content"),
    DemoMethod("lsg-full", "lsg", "full", pgo=True),
    DemoMethod("lsg-full-nopgo", "lsg", "full", trains=False, weights_of="lsg-full"),
    DemoMethod("posenet+map", "posenet", "full", trains=False, weights_of="posenet", map=True),
    DemoMethod(
        "lsg-full+map",
        "lsg",
        "full",
        pgo=True,
        trains=False,
        weights_of="lsg-full",
        map=True,
        map_fusion=True,
    ),
)

UNCERTAINTY_METHODS: tuple[DemoMethod, ...] = (
    DemoMethod("posenet-unc", "posenet", "full", uncertainty=True),
    DemoMethod("lsg-basic-unc", "lsg", "basic", uncertainty=True),
    DemoMethod("lsg-full-unc", "lsg", "full", pgo=True, uncertainty=True),
    DemoMethod(
        "lsg-full-unc-nopgo",
        "lsg",
        "full",
        trains=False,
        weights_of="lsg-full-unc",
        uncertainty=True,
    ),
)
"""PoseNet, SeqRelocNet basic and full (full with and without test-time PGO) with ``model.uncertainty``
(``experiments/ablation.py --uncertainty``; too long for ``geoloc demo``'s budget). Run beside
:data:`DEMO_METHODS` (``methods=DEMO_METHODS + UNCERTAINTY_METHODS``), the ``unc_`` ratios of
:data:`geoloc.paper.demo.analysis.RATIOS` compare them with the same methods without it."""


DEMO_SCENE: dict[str, Any] = {
    "train_seqs": 6,
    "train_walks": 2,
    "val_seqs": 2,
    "val_walks": 1,
    "test_seqs": 4,
    "test_walks": 2,
}
"""The demo scene's sequences (:class:`~geoloc.data.synth.SynthConfig` fields): in each split
tours of the whole room and look-alike walks along the far wall, whose glances into the two
identical alcoves make up 10-27 % of their frames (a tour's: 5-10 %)."""


@dataclass(frozen=True)
class DemoBudget:
    """What every method gets: the same steps, clips of the same length, the same frames per step.

    The defaults were chosen on a development scene (``geoloc synth --seed 100``), never on
    the demo's own seeds: the paper's initial ``beta = -3, gamma = 0`` for every loss term
    (with MapNet's ``0, -3`` no method learnt positions within the budget), no dropout for
    any method (with PoseNet's 0.5, MapNet's relative term only learnt to cancel the dropout
    noise), clips spread over ``clip_skip`` frames so that a clip reaches back beyond a
    glance into a look-alike alcove, translations normalized with one scale for all axes.
    ``L_joint`` (SeqRelocNet full only) starts at ``joint_beta = 0, joint_gamma = 3``, a
    weight e^-3 of the others': from random initialization, tying the global poses to the
    still-poor VO chain with the same weight made full worse than basic (0.53 against
    0.43 m on the development scene; 0.40 m with the smaller weight).
    """

    steps: int = 800
    clip_frames: int = 5
    clip_skip: int = 3
    clips_per_step: int = 8
    lr: float = 1e-3
    width: float = 0.25
    backbone: str = "resnet18"
    shorter_side: int = 64
    fc_hidden: int = 256
    baseline_dropout: float = 0.0
    normalize_translation: bool = True
    beta: float = -3.0
    gamma: float = 0.0
    joint_beta: float = 0.0
    joint_gamma: float = 3.0
    synth: dict[str, Any] = field(default_factory=lambda: dict(DEMO_SCENE))
    # data.novel_views for every method (views rendered from depth); empty: off.
    novel_views: dict[str, float] = field(default_factory=dict)
    # Extra SeqRelocNet constructor options (model.options) for the lsg methods; empty: none.
    lsg_options: dict[str, Any] = field(default_factory=dict)


def isotropic_translation_stats(root: Path, scene: str) -> list[list[float]]:
    """Mean of the training positions and one standard deviation shared by the three axes.

    The other datasets' loaders normalize this way by default; a 7-Scenes-format scene is
    never normalized unless given numbers, so the demo computes them here.
    """
    train = open_scene("7scenes", root, scene).raw_sequences("train")
    t = torch.cat([s.poses.tensor()[:, :3].to(torch.float64) for s in train])
    return [t.mean(0).tolist(), [float(isotropic_std(t))] * 3]


def demo_config(
    method: DemoMethod,
    budget: DemoBudget,
    seed: int,
    translation_stats: list[list[float]] | None = None,
) -> Config:
    """The training config of one method under ``budget``.

    PoseNet trains on single frames, ``clip_frames * clips_per_step`` of them per step, so
    it sees as many images per step as the sequence models. Every loss term of every method
    starts from the same ``beta``, ``gamma``.
    """
    single = method.model == "posenet"
    return config_from_dict(
        {
            "model": {
                "name": method.model,
                "variant": method.variant,
                "backbone": budget.backbone,
                "width": budget.width,
                "weights": "random",
                "uncertainty": method.uncertainty,
                "options": {
                    "fc_hidden": budget.fc_hidden,
                    **({"dropout": budget.baseline_dropout} if method.model != "lsg" else {}),
                    **(dict(budget.lsg_options) if method.model == "lsg" else {}),
                },
            },
            "data": {
                "steps": 1 if single else budget.clip_frames,
                "skip": 1 if single else budget.clip_skip,
                "scene_options": (
                    {"translation_stats": translation_stats} if translation_stats else {}
                ),
                "shorter_side": budget.shorter_side,
                "normalization": "mean_image",
                "crop": "center",
                "novel_views": dict(budget.novel_views),
            },
            "loss": {
                "beta": budget.beta,
                "gamma": budget.gamma,
                "joint_beta": budget.joint_beta,
                "joint_gamma": budget.joint_gamma,
            },
            "optim": {"lr": budget.lr, "weight_decay": 5e-4},
            "train": {
                "batch_size": budget.clips_per_step * (budget.clip_frames if single else 1),
                "max_steps": budget.steps,
                "epochs": 10_000,
                "seed": seed,
                "checkpoint_every": max(budget.steps // 4, 1),
                "validate_every": max(budget.steps // 4, 1),
                "log_every": max(budget.steps // 20, 1),
            },
            "pgo": {"enabled": method.pgo, "alpha": 1.0, "max_iterations": 50},
            "eval": {"batch_size": 16},
        },
        source=f"demo config for {method.name}",
    )


def run_demo(
    out: str | os.PathLike,
    *,
    seed: int = 0,
    budget: DemoBudget | None = None,
    methods: tuple[DemoMethod, ...] = DEMO_METHODS,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run the comparison into ``out``; returns ``results.json``'s content.

    Training and evaluation use the CPU unless a GPU is present (``train.device: auto``).
    """
    budget = budget or DemoBudget()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()

    log(f"[demo] rendering a synthetic scene (seed {seed}) into {out / 'scene'}")
    t0 = time.perf_counter()
    scene_dir = synthesize_scene(out / "scene", name="synth", seed=seed, **budget.synth)
    root, scene = scene_dir.parent, scene_dir.name
    stats = isotropic_translation_stats(root, scene) if budget.normalize_translation else None
    timings: dict[str, dict[str, float]] = {"scene": {"render_s": time.perf_counter() - t0}}

    results: dict[str, Any] = {}
    sequences = {}
    pool = FramePool()  # every method trains and is evaluated on the same frames: decode once
    scene_map = None
    if any(m.map for m in methods):
        log(f"[demo] building the scene's map into {out / 'map'}")
        t0 = time.perf_counter()
        scene_map = SceneMap.build("7scenes", root, scene)
        scene_map.save(out / "map", overwrite=True)
        timings["map"] = {"build_s": time.perf_counter() - t0}
    for k, method in enumerate(methods, 1):
        run_dir = out / "runs" / (method.weights_of or method.name)
        train_s = 0.0
        if method.trains:
            log(f"[demo] {k}/{len(methods)} training {method.name} ({budget.steps} steps)")
            t0 = time.perf_counter()
            train(
                demo_config(method, budget, seed, stats),
                dataset="7scenes",
                root=root,
                scene=scene,
                out=run_dir,
                progress=progress,
                frame_pool=pool,
            )
            train_s = time.perf_counter() - t0
        log(f"[demo] {k}/{len(methods)} evaluating {method.name}")
        t0 = time.perf_counter()
        evaluation = evaluate(
            dataset="7scenes",
            root=root,
            scene=scene,
            out=out / "eval" / method.name,
            run=run_dir,
            pgo=method.pgo,
            frame_pool=pool,
            scene_map=scene_map if method.map else None,
            map_fusion=method.map_fusion,
        )
        timings[method.name] = {"train_s": train_s, "eval_s": time.perf_counter() - t0}
        metrics = results[method.name] = evaluation.metrics
        sequences[method.name] = evaluation.sequence_errors()
        log(
            f"[demo] {method.name}: median {metrics['median_translation_m']:.3f} m, "
            f"{metrics['median_rotation_deg']:.2f} deg"
        )

    write_json(out / "results.json", results)
    lookalike, plans = read_lookalike_frames(scene_dir), read_sequence_plans(scene_dir)
    subsets = {m: subset_summaries(per, lookalike, plans) for m, per in sequences.items()}
    write_json(out / "subsets.json", subsets)
    report = write_demo_report(
        out,
        results=results,
        sequences=sequences,
        subsets=subsets,
        summary=ablation_summary([results], [subsets]),
        subset_labels=SUBSETS,
        ratio_methods=RATIOS,
        showcase=showcase_sequences(list(next(iter(sequences.values()))), lookalike, plans),
        timings=timings,
        scene_meta=json.loads((scene_dir / "scene.json").read_text()),
        plans=plans,
        budget=budget.__dict__,
        seed=seed,
        total_s=time.perf_counter() - started,
    )
    log(f"[demo] done in {time.perf_counter() - started:.0f} s; report: {report}")
    return results
