"""Evaluation: ``geoloc.evaluation.evaluate(...) -> Evaluation`` (metrics, predictions, errors).

Conventions: nothing is computed before the inputs are checked: the checkpoint (and, in a run
folder, that it belongs to the same run as ``run.json`` and ``config.yaml``), the scene, and
that ``out`` can be written. Every output file is built from a plain sequence name inside
``out`` (:func:`geoloc.io.output_path`), so predictions and ground truth never share a file.
Every test frame is predicted exactly once (``ClipDataset(mode="eval")`` and its
``eval_assignment``); with test-time PGO (eq. 4) each clip's global poses are refined with its
own VO edges fixed before frames are picked (``pgo.scope: clip``), or each sequence is solved as
one chain (``pgo.scope: sequence``, :mod:`geoloc.runtime.sequence_pgo`). Weights of eq. (4): ``pgo.prior_weights`` and
``pgo.edge_weights`` when the config gives them, else the learnt ones: ``(e^-beta, e^-gamma)``
of ``L_g`` for the priors and of ``L_joint`` (or ``L_vo`` without it) for the edges; for a
``model.uncertainty`` model each frame's and edge's own ``(e^-s_t, e^-s_r)``
(:mod:`geoloc.runtime.predict`; ``pgo.prior_weights`` then reads ``"per frame"``). Poses are
denormalized (``scene.denormalize``) before errors are measured and files written.

``OUT/`` receives:

- ``metrics.json``: ``frames``, ``median_translation_m``, ``median_rotation_deg``,
  ``mean_translation_m``, ``mean_rotation_deg``, ``recall`` and ``sequences`` (per test
  sequence) for the headline predictions (with PGO when it is on); ``without_pgo`` (the same
  numbers before PGO) when PGO ran; ``pgo`` (settings, iterations, convergence);
  ``pgo_sweep`` (one summary per ``--pgo-alpha`` value, with its converged windows) when
  several alphas were given; ``run`` (what was evaluated, and under ``trained_on`` what the
  model was trained on: dataset, scene, training sequences, the source of its image and
  translation statistics); ``warnings`` when there are any: the evaluated scene is not the one
  trained on, or PGO stopped before converging in some windows. Each is also a ``UserWarning``.
  ``translation_unit`` (``"m"``, or ``"model units"`` for an imported scene without a metric
  scale: translations and the recall thresholds' centimetres are then in the scene's own unit).
  ``uncertainty`` for a model trained with ``model.uncertainty``: the calibration of its
  per-frame scales over all test frames, before PGO (:mod:`geoloc.evaluation.calibration`:
  ``translation`` and ``rotation``, each with ``median_scale``, ``coverage`` and
  ``nominal_coverage`` at 1 and 2 scales, ``sparsification`` and ``spearman``).
- ``predictions/SEQUENCE.txt`` and ``ground_truth/SEQUENCE.txt``: TUM lines
  ``timestamp tx ty tz qx qy qz qw``, camera-to-world, one per frame (:mod:`geoloc.io.tum`);
  with uncertainty also ``uncertainty/SEQUENCE.txt``, lines ``timestamp scale_t_m scale_r_deg``
  (each frame's predicted translation scale in metres and rotation scale in degrees);
  with a map ``refinement/SEQUENCE.jsonl``, one line per frame: ``stamp``, ``source`` (the
  image), ``refined``, ``reason``, ``inliers``, ``matches``, ``inlier_ratio``,
  ``reprojection_px`` and ``ms`` per stage.
- ``plots/``: ``trajectory_SEQUENCE.png``, ``errors_SEQUENCE.png`` and ``cdf.png``;
  ``attention/`` maps of sample frames with ``attention=True``.
- ``report.md``. The figures and the report are drawn by :mod:`geoloc.reporting`, from the
  objects computed here; nothing written is read back.

Which function to use: :func:`evaluate` (the command ``geoloc eval`` calls it); its
:class:`Evaluation` carries the predictions and errors to callers that report further (the
demo) as :meth:`Evaluation.sequence_errors`.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pypose as pp
import torch

from geoloc.data import ClipDataset, FramePool, Scene
from geoloc.data.images import read_image
from geoloc.data.importing import translation_unit
from geoloc.evaluation.attention import attention_maps
from geoloc.evaluation.calibration import l1_residuals, uncertainty_summary
from geoloc.evaluation.metrics import frame_errors, summarize
from geoloc.io import (
    StampUnit,
    ensure_writable_folder,
    format_stamp,
    output_path,
    write_json,
    write_text,
    write_tum,
)
from geoloc.mapping import (
    FrameRefinement,
    Refiner,
    SceneMap,
    refine_and_fuse,
    refine_frames,
    refinement_summary,
)
from geoloc.reporting import SequenceErrors, plot_attention, write_evaluation_report
from geoloc.runtime.config import Config
from geoloc.runtime.inputs import eval_dataset, open_run_scene, split_train_val
from geoloc.runtime.predict import (
    ClipPredictions,
    SequencePrediction,
    assemble,
    per_frame_weights,
    predict_clips,
    resolve_pgo,
    resolve_weights,
)
from geoloc.runtime.scales import frame_scales
from geoloc.runtime.sequence_pgo import (
    dataset_vo_chains,
    metric_chains,
    predict_bridges,
    refine_scoped,
)
from geoloc.runtime.trained import TrainedModel, find_checkpoint

__all__ = ["Evaluation", "evaluate"]


Scales = dict[str, tuple[torch.Tensor, torch.Tensor]]


def _sequence_errors(
    preds: dict[str, SequencePrediction],
    errors: dict[str, tuple[torch.Tensor, torch.Tensor]],
    scales: Scales | None = None,
    refined: dict[str, np.ndarray] | None = None,
) -> dict[str, SequenceErrors]:
    return {
        name: SequenceErrors(
            stamps=p.stamps.numpy(),
            predicted=p.poses.tensor()[:, :3].numpy(),
            truth=p.ground_truth.tensor()[:, :3].numpy(),
            translation_m=errors[name][0].numpy(),
            rotation_deg=errors[name][1].numpy(),
            translation_scale_m=None if scales is None else scales[name][0].numpy(),
            rotation_scale_deg=None if scales is None else scales[name][1].numpy(),
            refined=None if refined is None else refined[name],
        )
        for name, p in preds.items()
    }


def _frame_scales(preds: dict[str, SequencePrediction], scene: Scene) -> Scales | None:
    """Each sequence's ``(b_t metres, b_r degrees)`` per frame, or None without uncertainty."""
    stats = scene.translation_stats
    out = {}
    for name, p in preds.items():
        if p.log_scale is None:
            return None
        out[name] = frame_scales(p.log_scale, None if stats is None else stats[1])
    return out


def _calibration(
    preds: dict[str, SequencePrediction],
    errors: dict[str, tuple[torch.Tensor, torch.Tensor]],
    scales: Scales,
) -> dict[str, Any]:
    names = list(preds)
    residuals = [l1_residuals(preds[n].poses, preds[n].ground_truth) for n in names]

    def cat(rows: list[tuple[torch.Tensor, torch.Tensor]]) -> tuple[torch.Tensor, torch.Tensor]:
        return torch.cat([r[0] for r in rows]), torch.cat([r[1] for r in rows])

    return uncertainty_summary(
        cat([scales[n] for n in names]), cat(residuals), cat([errors[n] for n in names])
    )


def _scales_text(stamps: torch.Tensor, unit: StampUnit, scale: tuple[torch.Tensor, ...]) -> str:
    lines = ["# timestamp scale_t_m scale_r_deg (predicted per-frame scales, before PGO)"]
    lines += [
        f"{format_stamp(int(k), unit)} {float(t):.6g} {float(r):.6g}"
        for k, t, r in zip(stamps.tolist(), scale[0].tolist(), scale[1].tolist(), strict=True)
    ]
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class Evaluation:
    """What :func:`evaluate` computed (and wrote to its ``out`` folder).

    ``metrics`` is the content of ``metrics.json``; ``predictions`` the headline poses of each
    test sequence (denormalized, after PGO when it ran) with their ground truth and stamps;
    ``errors`` their per-frame ``(translation_m, rotation_deg)`` float64 tensors; ``scales``
    the predicted per-frame ``(translation_m, rotation_deg)`` scales (before PGO) of a model
    with uncertainty, else ``None``.
    """

    metrics: dict[str, Any]
    predictions: dict[str, SequencePrediction]
    errors: dict[str, tuple[torch.Tensor, torch.Tensor]]
    scales: Scales | None = None
    refined: dict[str, np.ndarray] | None = None  # with a map: per sequence, refined frames

    def sequence_errors(self) -> dict[str, SequenceErrors]:
        """Per sequence, positions and errors as numpy arrays (what the reports draw)."""
        return _sequence_errors(self.predictions, self.errors, self.scales, self.refined)


def _summaries(
    scene: Any, dataset: Any, clip_poses: pp.LieTensor, log_scale: torch.Tensor | None = None
) -> tuple[dict[str, SequencePrediction], dict[str, tuple[torch.Tensor, torch.Tensor]]]:
    preds = assemble(dataset, clip_poses, log_scale)
    out = {}
    for name, p in preds.items():
        p.poses = scene.denormalize(p.poses)
        p.ground_truth = scene.denormalize(p.ground_truth)
        out[name] = frame_errors(p.poses, p.ground_truth)
    return preds, out


def _weights_record(w: tuple[float, float] | torch.Tensor) -> list[float] | str:
    """Eq. (4) weights as metrics.json records them: the pair, or per frame (from the scales)."""
    return "per frame" if isinstance(w, torch.Tensor) else [float(v) for v in w]


def _provenance_warnings(trained: dict[str, Any], dataset: str, scene: Scene) -> list[str]:
    """Warnings when the evaluated scene is not the one the model was trained on."""
    if trained["dataset"] is None:
        return []
    if (trained["dataset"], trained["scene"]) != (dataset, scene.name):
        return [
            f"the model was trained on {trained['dataset']} scene {trained['scene']!r} but is "
            f"evaluated on {dataset} scene {scene.name!r}: its image statistics and translation "
            "frame are those of its training data"
        ]
    own, used = scene.translation_stats, trained["translation_statistics"]
    if own is not None and used is not None:
        same = all(
            torch.allclose(torch.tensor(used[k], dtype=torch.float64), v, rtol=1e-9, atol=1e-12)
            for k, v in zip(("mean", "std"), own, strict=True)
        )
        if not same:
            return [
                f"scene {scene.name!r} now normalizes translations with other statistics than "
                "the model was trained with (its training data changed since)"
            ]
    return []


def _convergence_warning(alpha: float, converged: int, windows: int, cfg: Config) -> list[str]:
    if converged == windows:
        return []
    return [
        f"PGO converged in {converged} of {windows} windows (alpha {alpha:g}, at most "
        f"{cfg.pgo.max_iterations} iterations): the other windows stopped before converging, so "
        "the 'with PGO' numbers are not those of eq. (4)'s optimum; try a smaller --pgo-alpha "
        "or a larger pgo.max_iterations"
    ]


def _refine_path(
    refiner: Refiner, paths: list[Path], i: int, prior: pp.LieTensor
) -> FrameRefinement:
    return refiner.refine(read_image(paths[i]), prior)


def _display_image(path: Path, cfg: Config) -> np.ndarray:
    from geoloc.data import make_transform

    raw = torch.from_numpy(read_image(path)).permute(2, 0, 1)[None]
    shown = make_transform(size=cfg.data.shorter_side, normalization="none", crop="center")(raw)
    return shown[0].permute(1, 2, 0).clamp(0, 1).numpy()


def _save_attention(model, dataset, cfg: Config, out: Path, device: torch.device) -> list[str]:
    k = max(1, cfg.eval.attention_frames)
    picks = np.unique(
        np.linspace(0, len(dataset) - 1, num=min(k, len(dataset))).round().astype(int)
    )
    files = []
    for c in picks.tolist():
        sample = dataset[c]
        maps, kind = attention_maps(model, sample["images"][None].to(device))
        seq = next(s for s in dataset.sequences if s.name == sample["sequence"])
        slot = maps.shape[1] // 2
        frame = int(sample["indices"][slot])
        name = f"{seq.name}_frame{frame:06d}.png"
        plot_attention(
            output_path(out, "attention", name),
            _display_image(seq.image_paths[frame], cfg),
            maps[0, slot].cpu().numpy(),
            f"{seq.name} frame {frame}: {kind}",
        )
        files.append(f"attention/{name}")
    return files


def _refine_with_map(
    scene_map: SceneMap,
    scene: Scene,
    dataset: ClipDataset,
    preds: dict[str, SequencePrediction],
    scales: Scales | None,
    fusion: tuple[ClipPredictions, ClipPredictions | None] | None,
) -> tuple[
    dict[str, SequencePrediction],
    dict[str, tuple[torch.Tensor, torch.Tensor]],
    dict[str, Any],
    dict[str, list[str]],
    dict[str, np.ndarray],
]:
    """Every headline pose refined against ``scene_map`` (its prior; with uncertainty, the
    frame's predicted scales widen the search and the gate) and, with ``fusion`` (the clips'
    and bridges' network outputs), fused with the network's VO over each sequence. Returns
    the new predictions and errors, the ``refinement`` block of ``metrics.json``, each
    sequence's ``refinement/SEQUENCE.jsonl`` lines and its refined frames ``(M,)`` bool."""
    refiner = Refiner(scene_map)
    chains = raw = None
    if fusion is not None:
        clips, bridges = fusion
        assert bridges is not None
        chains = dataset_vo_chains(dataset, clips, bridges)
        raw = assemble(dataset, clips.global_poses)  # network units, as the chains
    new_preds, new_errors, lines = {}, {}, {}
    flags: dict[str, np.ndarray] = {}
    everything = []
    per_sequence: dict[str, Any] = {}
    fusion_ms = 0.0
    for seq in dataset.sequences:
        p = preds[seq.name]
        prior_scales = None if scales is None else torch.stack(scales[seq.name], 1).numpy()
        results = refine_frames(refiner, seq.image_paths, p.poses, prior_scales)
        poses = pp.SE3(torch.stack([r.pose.tensor() for r in results]))
        passes = None
        if chains is not None and raw is not None:
            t0 = time.perf_counter()
            metric = metric_chains(chains[seq.name], raw[seq.name].poses, scene.denormalize)
            done = refine_and_fuse(
                functools.partial(_refine_path, refiner, seq.image_paths),
                results,
                p.poses,
                metric,
            )
            poses, results, passes = done.poses, done.refinements, done.refined_after_pass
            fusion_ms += (time.perf_counter() - t0) * 1e3
        new_preds[seq.name] = SequencePrediction(
            name=seq.name,
            poses=poses,
            ground_truth=p.ground_truth,
            stamps=p.stamps,
            stamp_unit=p.stamp_unit,
            log_scale=p.log_scale,
        )
        new_errors[seq.name] = frame_errors(poses, p.ground_truth)
        lines[seq.name] = [
            json.dumps(
                {
                    "stamp": format_stamp(int(k), p.stamp_unit)
                    if p.stamp_unit != "frame"
                    else int(k),
                    "source": path.name,
                    **r.record(),
                    "ms": {stage: round(v, 3) for stage, v in r.ms.items()},
                }
            )
            for k, path, r in zip(p.stamps.tolist(), seq.image_paths, results, strict=True)
        ]
        per_sequence[seq.name] = {
            "frames": len(results),
            "refined": sum(r.refined for r in results),
            **({} if passes is None else {"refined_after_pass": passes}),
        }
        flags[seq.name] = np.array([r.refined for r in results], dtype=bool)
        everything += results
    block = refinement_summary(everything)
    block["fusion"] = fusion is not None
    if fusion is not None:
        block["ms_per_frame"]["fusion"] = fusion_ms / max(len(everything), 1)
    block["map_frames"] = len(scene_map)
    block["sequences"] = per_sequence
    return new_preds, new_errors, block, lines, flags


def evaluate(
    *,
    dataset: str,
    root: str | os.PathLike,
    scene: str,
    out: str | os.PathLike,
    run: str | os.PathLike | None = None,
    checkpoint: str | os.PathLike | None = None,
    pgo: bool | None = None,
    overrides: dict[str, Any] | None = None,
    pgo_sweep: list[float] | None = None,
    attention: bool = False,
    device: str = "auto",
    plots: bool = True,
    split: str = "test",
    frame_pool: FramePool | None = None,
    scene_map: str | os.PathLike | SceneMap | None = None,
    map_fusion: bool = False,
) -> Evaluation:
    """Evaluate a trained model on the scene's test split; writes ``out`` (see module doc).

    ``split="val"`` evaluates the validation sequences training used instead (the scene's
    own val split, or ``data.val_sequences``): that is where hyperparameters such as the PGO
    alpha are chosen, never on the test split. ``split="train"`` evaluates the sequences it
    trained on, to measure the generalization gap.

    ``pgo=None`` follows the config (``pgo.enabled``), whose default is on for ``lsg``
    ``full`` and off otherwise. ``overrides``: config sections over the run's own, merged once
    before anything runs (``{"pgo": {"alpha": 2.0, "scope": "sequence"}}``).
    ``pgo_sweep``: alphas of eq. (4) that each get a summary under ``pgo_sweep`` beside the
    headline figures (``pgo.alpha``'s).
    ``frame_pool``: the frames are held in memory (within ``data.preload_mib``), taken from
    the pool where it has them (training with the same pool put them there) and kept in it.
    ``scene_map``: a map of the scene (its folder or a :class:`~geoloc.mapping.SceneMap`):
    every headline pose is refined against it (:func:`_refine_with_map`); ``map_fusion``
    fuses the refined poses with the network's poses and VO edges over each sequence and
    refines the frames left unrefined again from their fused poses, in passes
    (:func:`geoloc.mapping.refine_and_fuse`; a model with VO).
    """
    trained = TrainedModel.load(find_checkpoint(run, checkpoint), overrides=overrides)
    path, cfg = trained.checkpoint, trained.config
    m = cfg.model
    if pgo_sweep is not None and (not pgo_sweep or min(pgo_sweep) < 0):
        raise ValueError(f"--pgo-alpha: need one or more values >= 0, got {pgo_sweep}")
    use_pgo = resolve_pgo(cfg, pgo)
    if pgo_sweep is not None and not use_pgo:
        raise ValueError("--pgo-alpha needs PGO on (--pgo)")
    if split not in ("test", "val", "train"):
        raise ValueError(f"--split: must be 'test', 'val' or 'train', got {split!r}")

    dev = torch.device(
        ("cuda" if torch.cuda.is_available() else "cpu") if device == "auto" else device
    )
    the_scene = open_run_scene(dataset, root, scene, cfg)
    if map_fusion and scene_map is None:
        raise ValueError("--map-fusion needs a map (--map MAP)")
    if map_fusion and m.name != "lsg":
        raise ValueError(
            f"--map-fusion: model {m.name} predicts no relative poses (no VO head) to fuse "
            "the refined poses with; drop --map-fusion"
        )
    the_map = (
        scene_map
        if isinstance(scene_map, SceneMap) or scene_map is None
        else SceneMap.load(scene_map, scene=scene, dataset=dataset)
    )
    out = ensure_writable_folder(out, "--out")
    trained_on = trained.trained_on()
    notes = _provenance_warnings(trained_on, dataset, the_scene)

    model = trained.network.to(dev)
    if split == "test":
        test = the_scene.sequences("test")
    else:
        test = split_train_val(the_scene, cfg)[split == "val"]
    if not test:
        why = (
            f" (the run trained with data.validation {cfg.data.validation!r}: no validation "
            "sequences; 'holdout' holds one out)"
            if split == "val"
            else ""
        )
        raise ValueError(f"--split {split}: scene {scene} has no such sequences{why}")
    ds = eval_dataset(test, cfg, trained.image_stats, the_scene, pool=frame_pool)
    clips = predict_clips(model, ds, batch_size=cfg.eval.batch_size, device=dev)

    raw_preds, raw_errors = _summaries(the_scene, ds, clips.global_poses, clips.global_log_scale)
    scales = _frame_scales(raw_preds, the_scene)
    metrics: dict[str, Any]
    pgo_info: dict[str, Any] = {"enabled": bool(use_pgo)}
    preds, errors = raw_preds, raw_errors
    bridges = None
    if use_pgo:
        per_frame = per_frame_weights(cfg)
        assert trained.pgo_weights is not None  # PGO is for lsg, whose checkpoints hold them
        prior_w, edge_w = resolve_weights(clips, *trained.pgo_weights, per_frame)
        alphas = [cfg.pgo.alpha, *(a for a in pgo_sweep or [] if a != cfg.pgo.alpha)]
        if cfg.pgo.scope == "sequence":
            bridges = predict_bridges(model, ds, batch_size=cfg.eval.batch_size, device=dev)
        sweep: dict[float, dict[str, Any]] = {}
        for i, alpha in enumerate(alphas):
            refined, result = refine_scoped(
                dataclasses.replace(cfg.pgo, alpha=alpha),
                ds,
                clips,
                bridges,
                prior_weights=prior_w,
                edge_weights=edge_w,
            )
            p, e = _summaries(the_scene, ds, refined)
            windows, converged = int(result.converged.numel()), int(result.converged.sum())
            notes += _convergence_warning(alpha, converged, windows, cfg)
            if i == 0:
                preds, errors = p, e
                pgo_info.update(
                    alpha=alpha,
                    model=cfg.pgo.model,
                    scope=cfg.pgo.scope,
                    robust=cfg.pgo.robust,
                    robust_scale=cfg.pgo.robust_scale,
                    prior_weights=_weights_record(prior_w),
                    edge_weights=_weights_record(edge_w),
                    per_frame_weights=per_frame,
                    windows=windows,
                    converged_windows=converged,
                    mean_iterations=float(result.iterations.double().mean()),
                )
            sweep[alpha] = {
                "alpha": alpha,
                "windows": windows,
                "converged_windows": converged,
            } | summarize(e)
        metrics = summarize(errors)
        metrics["without_pgo"] = summarize(raw_errors)
        if pgo_sweep:  # in the order asked for
            metrics["pgo_sweep"] = [sweep[alpha] for alpha in pgo_sweep]
    else:
        metrics = summarize(errors)
    metrics["pgo"] = pgo_info
    refinement_lines: dict[str, list[str]] = {}
    refined_frames: dict[str, np.ndarray] | None = None
    if the_map is not None:
        if map_fusion and bridges is None:
            bridges = predict_bridges(model, ds, batch_size=cfg.eval.batch_size, device=dev)
        without_map = summarize(errors)
        preds, errors, block, refinement_lines, refined_frames = _refine_with_map(
            the_map,
            the_scene,
            ds,
            preds,
            scales,
            (clips, bridges) if map_fusion else None,
        )
        if isinstance(scene_map, str | os.PathLike):
            block["map"] = str(scene_map)
        metrics.update(summarize(errors))
        metrics["without_map"] = without_map
        metrics["refinement"] = block
    if scales is not None:
        metrics["uncertainty"] = _calibration(raw_preds, raw_errors, scales)
    metrics["translation_unit"] = translation_unit(Path(root), scene)  # "model units" if unscaled
    metrics["run"] = {
        "dataset": dataset,
        "scene": scene,
        "model": m.name,
        "variant": m.variant,
        "checkpoint": str(path),
        "step": trained.step,
        "split": split,
        "test_sequences": [s.name for s in test],
        "trained_on": trained_on,
    }
    if notes:
        metrics["warnings"] = notes
    for note in notes:
        warnings.warn(note, stacklevel=2)

    for name, seq in preds.items():
        write_tum(
            output_path(out, "predictions", f"{name}.txt"),
            seq.stamps,
            seq.poses,
            stamp_unit=seq.stamp_unit,
        )
        write_tum(
            output_path(out, "ground_truth", f"{name}.txt"),
            seq.stamps,
            seq.ground_truth,
            stamp_unit=seq.stamp_unit,
        )
        if name in refinement_lines:
            write_text(
                output_path(out, "refinement", f"{name}.jsonl"),
                "\n".join(refinement_lines[name]) + "\n",
            )
        if scales is not None:
            write_text(
                output_path(out, "uncertainty", f"{name}.txt"),
                _scales_text(seq.stamps, seq.stamp_unit, scales[name]),
            )
    evaluation = Evaluation(metrics, preds, errors, scales, refined_frames)
    figures = _save_attention(model, ds, cfg, out, dev) if attention else []
    write_json(out / "metrics.json", metrics)
    write_evaluation_report(
        out,
        metrics,
        evaluation.sequence_errors(),
        without_pgo=_sequence_errors(raw_preds, raw_errors, scales) if use_pgo else None,
        figures=figures,
        plots=plots,
    )
    return evaluation
