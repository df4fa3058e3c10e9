"""The training loop: ``geoloc.engine.train(config, ...) -> RunResult``.

Conventions:

- One optimizer step per global batch of ``train.batch_size`` clips; the batch order is a pure
  function of ``(train.seed, epoch)`` (:class:`~geoloc.engine.distributed.EpochBatchSampler`).
  An epoch is ``floor(clips / batch_size)`` steps. ``train.max_steps`` (``--max-steps``), when
  set, ends training at that step whatever ``train.epochs`` says.
- Adam (``optim.lr``, ``optim.weight_decay`` on the network's weights; the loss's ``beta`` and
  ``gamma`` get no weight decay: their ``+ beta`` term already bounds them). The rate follows
  ``optim.schedule`` (:mod:`geoloc.engine.schedule`, a function of the step alone).
- ``last.pt`` is written every ``train.checkpoint_every`` steps, after each validation and at
  the end; ``best.pt`` whenever validation (``train.validate_every`` steps, default each epoch)
  improves ``train.best_metric``. Both hold everything needed to continue exactly
  (:mod:`geoloc.engine.checkpoint`): ``resume=True`` restores model, optimizer, loss weights,
  RNG states and the sampler position, so on CPU a killed and resumed run ends with the same
  weights as an uninterrupted one.
- A non-finite loss stops training at once (:class:`NonFiniteLossError`, naming the step and
  the last good checkpoint); nothing is saved after it. Parameters are checked to be finite
  before every save.
- Under ``torchrun`` the model and the loss weights are wrapped together in
  DistributedDataParallel; BatchNorm becomes SyncBatchNorm on GPUs (``train.sync_bn``); on CPUs
  each process normalizes with its own statistics unless ``model.freeze_bn`` is set.

Which function to use: :func:`train`; the command ``geoloc train`` calls it.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pypose as pp
import torch
from torch import nn
from torch.utils.data import DataLoader

import geoloc
from geoloc.engine.checkpoint import (
    CheckpointError,
    load_checkpoint,
    load_state,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from geoloc.engine.config import Config, ConfigError, dump_config, load_config
from geoloc.engine.distributed import Dist, EpochBatchSampler, setup, teardown
from geoloc.engine.inputs import build_datasets, open_run_scene, stats_from_state, stats_to_state
from geoloc.engine.losses import build_loss, loss_weights
from geoloc.engine.metrics import frame_errors, summarize
from geoloc.engine.network import model_from_config
from geoloc.engine.predict import predict_sequences
from geoloc.engine.rundir import ScalarLog, git_revision, prepare_run_dir
from geoloc.engine.schedule import learning_rate
from geoloc.io import write_json

__all__ = ["NonFiniteLossError", "RunResult", "resolve_config", "train"]

# Keys that may change when a run is resumed (how long and where it runs, not what it learns).
_RESUMABLE_CHANGES = {
    "train.epochs",
    "train.max_steps",
    "train.log_every",
    "train.device",
    "data.num_workers",
    "eval.batch_size",
    "eval.attention_frames",
}


class NonFiniteLossError(RuntimeError):
    """The loss (or a weight) became NaN or infinite; training stopped without saving."""


@dataclass
class RunResult:
    """What :func:`train` returns."""

    run_dir: Path
    step: int
    epoch: int
    last_checkpoint: Path
    best_checkpoint: Path | None
    best: dict[str, Any] | None
    final_loss: float
    config: Config


class _TrainStep(nn.Module):
    """Model and loss in one module, so that DDP synchronizes the loss weights too."""

    def __init__(self, model: nn.Module, loss: nn.Module) -> None:
        super().__init__()
        self.model = model
        self.loss = loss

    def forward(
        self, images: torch.Tensor, poses: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        terms = self.loss(self.model(images), pp.SE3(poses))
        return terms.total, terms.parts


def resolve_config(
    config: Config | str | os.PathLike | None,
    *,
    model: str | None = None,
    variant: str | None = None,
    max_steps: int | None = None,
    epochs: int | None = None,
) -> Config:
    """The config file (or defaults) with the command line's choices applied and checked.

    A file that names another ``model.name`` than ``model`` is an error (its loss initial
    weights and sizes belong to that model).
    """
    if max_steps is not None and epochs is not None:
        raise ConfigError("give --max-steps or --epochs, not both")
    cfg = config if isinstance(config, Config) else load_config(config)
    source = "config" if isinstance(config, Config) or config is None else str(config)
    base = cfg.to_dict()
    if model is not None and config is not None and base["model"]["name"] != model:
        raise ConfigError(
            f"{source}: model.name is {base['model']['name']!r} but --model {model} was given; "
            f"use the config made for {model}"
        )
    overrides: dict[str, Any] = {"model": {}, "train": {}}
    if model is not None:
        overrides["model"]["name"] = model
    if variant is not None:
        overrides["model"]["variant"] = variant
    if max_steps is not None:
        overrides["train"]["max_steps"] = max_steps
    if epochs is not None:
        overrides["train"]["epochs"] = epochs
        overrides["train"]["max_steps"] = None
    from geoloc.engine.config import config_from_dict

    merged = base
    for section, values in overrides.items():
        merged[section] = {**merged[section], **values}
    return config_from_dict(merged, f"{source} with command-line choices")


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and k not in ("options", "scene_options"):
            out.update(_flat(v, key + "."))
        else:
            out[key] = v
    return out


def _check_resume_config(saved: dict[str, Any], cfg: Config, path: Path) -> None:
    a, b = _flat(saved), _flat(cfg.to_dict())
    diff = sorted(
        k for k in set(a) | set(b) if a.get(k) != b.get(k) and k not in _RESUMABLE_CHANGES
    )
    if diff:
        detail = ", ".join(f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in diff[:6])
        raise CheckpointError(
            f"checkpoint {path} was trained with another config ({detail}); resume with the "
            "run's own config.yaml"
        )


def _build(cfg: Config, dist: Dist) -> tuple[nn.Module, nn.Module]:
    m = cfg.model
    model = model_from_config(m, m.weights)
    c = cfg.loss
    loss = build_loss(
        m.name,
        m.variant,
        beta=c.beta,
        gamma=c.gamma,
        learnable=c.learnable,
        joint_beta=c.joint_beta,
        joint_gamma=c.joint_gamma,
    )
    if dist.enabled and dist.device.type == "cuda" and cfg.train.sync_bn:
        model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
    return model.to(dist.device), loss.to(dist.device)


def _set_train_mode(model: nn.Module, freeze_bn: bool) -> None:
    model.train()
    if freeze_bn:
        for mod in model.modules():
            if isinstance(mod, nn.modules.batchnorm._BatchNorm):
                mod.eval()


def _seed_all(seed: int) -> None:
    import random

    import numpy as np

    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 (libraries draw from the global generator)
    random.seed(seed)


def _all_finite(module: nn.Module) -> bool:
    return all(bool(torch.isfinite(p).all()) for p in module.parameters())


class _Progress:
    """One stderr line per log step: step, epoch, loss, frames per second."""

    def __init__(self, total: int | None, enabled: bool) -> None:
        self.total, self.enabled = total, enabled
        self.tty = enabled and sys.stderr.isatty()

    def show(self, step: int, epoch: int, loss: float, fps: float) -> None:
        if not self.enabled:
            return
        of = f"/{self.total}" if self.total else ""
        line = f"step {step}{of}  epoch {epoch}  loss {loss:.4f}  {fps:.1f} frames/s"
        print(("\r" + line) if self.tty else line, end="" if self.tty else "\n", file=sys.stderr)

    def close(self) -> None:
        if self.tty:
            print(file=sys.stderr)


def _validate(model: nn.Module, data: Any, cfg: Config, device: torch.device) -> dict[str, Any]:
    preds = predict_sequences(model, data.val, batch_size=cfg.eval.batch_size, device=device)
    errors = {
        name: frame_errors(data.scene.denormalize(p.poses), data.scene.denormalize(p.ground_truth))
        for name, p in preds.items()
    }
    return summarize(errors)


def train(
    config: Config | str | os.PathLike | None = None,
    *,
    dataset: str,
    root: str | os.PathLike,
    scene: str,
    out: str | os.PathLike,
    model: str | None = None,
    variant: str | None = None,
    max_steps: int | None = None,
    epochs: int | None = None,
    resume: bool = False,
    progress: bool = True,
) -> RunResult:
    """Train ``model`` on ``dataset``/``scene`` under ``root``; checkpoints go to ``out``.

    ``config`` is a :class:`Config`, a YAML file or ``None`` (defaults); ``model``, ``variant``,
    ``max_steps`` and ``epochs`` override it. Everything that can be checked (config, run
    folder, dataset, model construction) is checked before the first step.
    """
    cfg = resolve_config(config, model=model, variant=variant, max_steps=max_steps, epochs=epochs)
    dist = setup(cfg.train.device)
    try:
        return _train(cfg, dist, dataset, root, scene, Path(out), resume, progress)
    finally:
        teardown(dist)


def _train(
    cfg: Config,
    dist: Dist,
    dataset: str,
    root: str | os.PathLike,
    scene_name: str,
    out: Path,
    resume: bool,
    progress: bool,
) -> RunResult:
    t = cfg.train
    if dist.is_main:
        prepare_run_dir(out, resume=resume)
    dist.barrier()
    ckpt = None
    if resume:
        ckpt = load_checkpoint(out / "last.pt")
        _check_resume_config(ckpt["config"], cfg, out / "last.pt")
        if ckpt.get("world_size", 1) != dist.world_size:
            warnings.warn(
                f"resuming a run of {ckpt.get('world_size', 1)} process(es) with "
                f"{dist.world_size}: the data order is kept, per-process RNG streams are not",
                stacklevel=2,
            )
    scene = open_run_scene(dataset, root, scene_name, cfg)
    data = build_datasets(
        scene, cfg, stats=None if ckpt is None else stats_from_state(ckpt["stats"])
    )
    steps_per_epoch = EpochBatchSampler.batches_per_epoch(len(data.train), t.batch_size)
    EpochBatchSampler(
        len(data.train), t.batch_size, seed=t.seed, epoch=0, world_size=dist.world_size
    )  # raises now if the batch does not fit the data or the processes

    _seed_all(t.seed)  # identical initial weights in every process
    net, loss = _build(cfg, dist)
    optimizer = torch.optim.Adam(
        [
            {"params": list(net.parameters()), "weight_decay": cfg.optim.weight_decay},
            {"params": list(loss.parameters()), "weight_decay": 0.0},
        ],
        lr=cfg.optim.lr,
    )
    step, epoch, batch, best = 0, 0, 0, None
    if ckpt is not None:
        load_state(net, ckpt["model"], "model", out / "last.pt")
        load_state(loss, ckpt["loss"], "loss weights", out / "last.pt")
        try:
            optimizer.load_state_dict(ckpt["optimizer"])
        except (ValueError, KeyError) as err:
            raise CheckpointError(f"checkpoint {out / 'last.pt'}: optimizer state: {err}") from err
        step, epoch, batch, best = ckpt["step"], ckpt["epoch"], ckpt["batch"], ckpt["best"]
        states = ckpt["rng"]
        set_rng_state(states[dist.rank] if dist.rank < len(states) else states[0])
    else:
        _seed_all(t.seed + dist.rank)  # dropout and augmentation differ between processes

    step_module: nn.Module = _TrainStep(net, loss)
    if dist.enabled:
        step_module = nn.parallel.DistributedDataParallel(
            step_module, device_ids=[dist.device.index] if dist.device.type == "cuda" else None
        )

    log = val_log = None
    if dist.is_main:
        dump_config(cfg, out / "config.yaml")
        info = {
            "git_revision": git_revision(),
            "command": sys.argv,
            "world_size": dist.world_size,
            "device": str(dist.device),
        }
        if ckpt is not None and (out / "run.json").is_file():
            # Keep what the run started with; record each resume beside it.
            run_info = json.loads((out / "run.json").read_text())
            run_info.setdefault("resumed", []).append({"step": step, **info})
            write_json(out / "run.json", run_info)
        else:
            write_json(
                out / "run.json",
                {
                    "dataset": dataset,
                    "root": str(Path(root).resolve()),
                    "scene": scene_name,
                    "model": cfg.model.name,
                    "variant": cfg.model.variant,
                    "train_sequences": data.train_names,
                    "val_sequences": data.val_names,
                    "geoloc_version": geoloc.__version__,
                    "torch_version": torch.__version__,
                    **info,
                },
            )
        log = ScalarLog(out / "train_log.csv", out / "tensorboard")
        val_log = ScalarLog(out / "val_log.csv")
        log.truncate_after(step)
        val_log.truncate_after(step)

    last_path, best_path = out / "last.pt", out / "best.pt"
    last_good = last_path if ckpt is not None else None

    def state(next_epoch: int, next_batch: int) -> dict[str, Any]:
        return {
            "step": step,
            "epoch": next_epoch,
            "batch": next_batch,
            "model": net.state_dict(),
            "loss": loss.state_dict(),
            "optimizer": optimizer.state_dict(),
            "rng": rngs,
            "config": cfg.to_dict(),
            "best": best,
            "stats": stats_to_state(data.stats),
            "world_size": dist.world_size,
            "dataset": dataset,
            "scene": scene_name,
        }

    total = t.max_steps or steps_per_epoch * t.epochs
    done = (t.max_steps is not None and step >= t.max_steps) or (
        t.max_steps is None and epoch >= t.epochs
    )
    bar = _Progress(total, progress and dist.is_main)
    final_loss = float("nan")
    tick, frames_since = time.perf_counter(), 0
    while not done:
        sampler = EpochBatchSampler(
            len(data.train),
            t.batch_size,
            seed=t.seed,
            epoch=epoch,
            start=batch,
            rank=dist.rank,
            world_size=dist.world_size,
        )
        loader = DataLoader(
            data.train,
            batch_sampler=sampler,
            num_workers=cfg.data.num_workers,
            # its own generator: creating the iterator must not draw from the global RNG
            generator=torch.Generator().manual_seed(t.seed * 7919 + epoch),
            pin_memory=dist.device.type == "cuda",
        )
        for sample in loader:
            _set_train_mode(net, cfg.model.freeze_bn)
            images = sample["images"].to(dist.device, non_blocking=True)
            poses = sample["poses"].to(dist.device, non_blocking=True)
            total_loss, parts = step_module(images, poses)
            mean_loss = float(dist.mean(total_loss.detach()))
            if not math.isfinite(mean_loss):
                where = (
                    f"last good checkpoint: {last_good}" if last_good else "no checkpoint was saved"
                )
                named = ", ".join(f"{k}={float(v.detach()):.4g}" for k, v in parts.items())
                raise NonFiniteLossError(
                    f"step {step + 1}: the loss is {mean_loss} ({named}); training stopped, "
                    f"nothing saved for this step; {where}"
                )
            optimizer.zero_grad(set_to_none=True)
            total_loss.backward()
            for group in optimizer.param_groups:
                group["lr"] = learning_rate(cfg.optim, step, total)
            optimizer.step()
            step += 1
            batch += 1
            final_loss = mean_loss
            frames_since += images.shape[0] * images.shape[1] * dist.world_size
            if batch == steps_per_epoch:
                epoch, batch = epoch + 1, 0
            done = (t.max_steps is not None and step >= t.max_steps) or (
                t.max_steps is None and epoch >= t.epochs
            )
            if step % t.log_every == 0 or done:
                now = time.perf_counter()
                fps = frames_since / max(now - tick, 1e-9)
                tick, frames_since = now, 0
                bar.show(step, epoch, mean_loss, fps)
                part_means = {k: float(dist.mean(v.detach())) for k, v in parts.items()}
                if log is not None:  # (the means above are collectives: every process takes part)
                    row = {"step": step, "epoch": epoch, "loss": mean_loss, "frames_per_s": fps}
                    row["lr"] = optimizer.param_groups[0]["lr"]
                    row.update(part_means)
                    for name, w in loss_weights(loss).items():
                        row[f"{name}.beta"], row[f"{name}.gamma"] = w["beta"], w["gamma"]
                    log.log(row)
            end_of_epoch = batch == 0
            validate = data.val is not None and (
                (t.validate_every is not None and step % t.validate_every == 0)
                or (t.validate_every is None and end_of_epoch)
                or done
            )
            improved = False
            if validate:
                if dist.is_main:
                    summary = _validate(net, data, cfg, dist.device)
                    value = float(summary[t.best_metric])
                    improved = best is None or value < best["value"]
                    if improved:
                        best = {"metric": t.best_metric, "value": value, "step": step}
                    val_log.log(
                        {
                            "step": step,
                            "epoch": epoch,
                            **{k: v for k, v in summary.items() if isinstance(v, int | float)},
                        }
                    )
                best, improved = dist.broadcast((best, improved))
            if validate or done or step % t.checkpoint_every == 0:
                rngs = dist.gather(rng_state())
                if not _all_finite(net) or not _all_finite(loss):
                    raise NonFiniteLossError(
                        f"step {step}: a weight is NaN or infinite; not saved; last good "
                        f"checkpoint: {last_good or 'none'}"
                    )
                if dist.is_main:
                    st = state(epoch, batch)
                    save_checkpoint(last_path, st)
                    if improved:
                        save_checkpoint(best_path, st)
                last_good = last_path
                dist.barrier()
            if done:
                break
    bar.close()
    if log is not None:
        log.close()
        val_log.close()
    return RunResult(
        run_dir=out,
        step=step,
        epoch=epoch,
        last_checkpoint=last_path,
        best_checkpoint=best_path if best_path.exists() else None,
        best=best,
        final_loss=final_loss,
        config=cfg,
    )
