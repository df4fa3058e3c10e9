"""The training loop: ``geoloc.training.train(config, ...) -> RunResult``.

Conventions:

- One optimizer step per global batch of ``train.batch_size`` clips; the batch order is a pure
  function of ``(train.seed, epoch)`` (:class:`~geoloc.training.distributed.EpochBatchSampler`).
  An epoch is ``floor(clips / batch_size)`` steps. ``train.max_steps`` (``--max-steps``), when
  set, ends training at that step whatever ``train.epochs`` says.
- Adam (``optim.lr``, ``optim.weight_decay`` on the network's weights; the loss's ``beta`` and
  ``gamma`` get no weight decay: their ``+ beta`` term already bounds them). The rate follows
  ``optim.schedule`` (:mod:`geoloc.training.schedule`, a function of the step alone).
- ``last.pt`` is written every ``train.checkpoint_every`` steps, after each validation and at
  the end; ``best.pt`` whenever validation (``train.validate_every`` steps, default each epoch)
  improves ``train.best_metric``. Both hold everything needed to continue exactly
  (:mod:`geoloc.runtime.checkpoint`): ``resume=True`` restores model, optimizer, loss weights,
  RNG states and the sampler position, so on CPU a killed and resumed run ends with the same
  weights as an uninterrupted one.
- A non-finite loss stops training at once (:class:`NonFiniteLossError`, naming the step and
  the last good checkpoint); nothing is saved after it. Parameters are checked to be finite
  before every save.
- Under ``torchrun`` the model and the loss weights are wrapped together in
  DistributedDataParallel; BatchNorm becomes SyncBatchNorm on GPUs (``train.sync_bn``); on CPUs
  each process normalizes with its own statistics unless ``model.freeze_bn`` is set.

The parts, in the order :func:`train` runs them: ``open_run_dir`` creates, locks and checks the
run folder (the lock is held until the run ends); ``_read_resume`` reads and checks ``last.pt``
against the folder and the command (same run, dataset, scene and config, steps left to train;
it writes nothing); the data are opened and, on a resume, checked to give the clips the
checkpoint's sampler position counts; the :class:`~geoloc.training.step.Learner` and the
:class:`~geoloc.training.state.TrainState` are built and restored; ``_open_run_folder``
makes the run's first writes (``config.yaml``, ``run.json``, the logs); ``_loop`` calls
:func:`~geoloc.training.step.train_step` until ``TrainState.done``, and after each step
``_after_step`` runs the hooks in a fixed order, each when due: log row, validation,
checkpoint. So a run that fails before its first step leaves its folder as it was (a new folder
is removed again).

Which function to use: :func:`train`; the command ``geoloc train`` calls it.
"""

from __future__ import annotations

import itertools
import math
import os
import sys
import uuid
import warnings
from collections.abc import Iterator
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.utils.data import DataLoader

from geoloc._version import __version__
from geoloc.data import FramePool, MemoryFrames
from geoloc.evaluation.metrics import frame_errors, summarize
from geoloc.io import remove_temporaries
from geoloc.runtime.checkpoint import (
    CheckpointError,
    load_checkpoint,
    read_run_id,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from geoloc.runtime.config import (
    Config,
    ConfigError,
    TrainConfig,
    dump_config,
    load_config,
    saved_config,
)
from geoloc.runtime.inputs import (
    open_run_scene,
    stats_from_state,
    stats_to_state,
    translation_to_state,
)
from geoloc.runtime.network import init_log_scales, model_from_config
from geoloc.runtime.predict import predict_sequences
from geoloc.runtime.trained import RunDirError, check_run_identity
from geoloc.training.datasets import RunData, build_datasets
from geoloc.training.distributed import Dist, EpochBatchSampler, setup, teardown
from geoloc.training.log import Progress, TrainLog, open_log_files, write_run_info
from geoloc.training.losses import build_loss
from geoloc.training.rundir import git_revision, open_run_dir
from geoloc.training.schedule import learning_rate
from geoloc.training.state import TrainState
from geoloc.training.step import (
    Learner,
    ModelAndLoss,
    NonFiniteLossError,
    StepOutput,
    compile_network,
    grad_scaler,
    train_step,
)

__all__ = ["NonFiniteLossError", "RunResult", "resolve_config", "train"]

# Keys that may change when a run is resumed (how long and where it runs, not what it learns).
_RESUMABLE_CHANGES = {
    "train.epochs",
    "train.max_steps",
    "train.log_every",
    "train.device",
    "data.num_workers",
    "data.frame_cache",
    "data.preload_mib",
    "train.compile",
    "eval.batch_size",
    "eval.attention_frames",
}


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
    from geoloc.runtime.config import config_from_dict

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
    loss = build_loss(m.name, cfg.loss, joint=m.switches.joint_loss, uncertainty=m.uncertainty)
    if m.uncertainty:  # the per-frame scales start where the paper's learnt pair starts
        init_log_scales(model, cfg.loss.beta, cfg.loss.gamma)
    if dist.enabled and dist.device.type == "cuda" and cfg.train.sync_bn:
        model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
    if dist.device.type == "cuda":  # the layout cuDNN's convolutions are fastest in
        model = model.to(memory_format=torch.channels_last)
    return model.to(dist.device), loss.to(dist.device)


def _seed_all(seed: int) -> None:
    import random

    import numpy as np

    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 (libraries draw from the global generator)
    random.seed(seed)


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
    frame_pool: FramePool | None = None,
) -> RunResult:
    """Train ``model`` on ``dataset``/``scene`` under ``root``; checkpoints go to ``out``.

    ``config`` is a :class:`Config`, a YAML file or ``None`` (defaults); ``model``, ``variant``,
    ``max_steps`` and ``epochs`` override it. Everything that can be checked (config, run
    folder, dataset, model construction) is checked before the first step. ``frame_pool``:
    the frames held in memory (``data.preload_mib``) are taken from it where it has them and
    kept in it for later runs and evaluations of the process.
    """
    cfg = resolve_config(config, model=model, variant=variant, max_steps=max_steps, epochs=epochs)
    dist = setup(cfg.train.device)
    try:
        return _train(cfg, dist, dataset, root, scene, Path(out), resume, progress, frame_pool)
    finally:
        teardown(dist)


@dataclass(frozen=True)
class _Run:
    """What the loop works with, fixed for the whole run."""

    cfg: Config
    dist: Dist
    dataset: str
    root: str | os.PathLike
    scene: str
    out: Path
    data: RunData
    steps_per_epoch: int
    learner: Learner
    run_id: str

    @property
    def total_steps(self) -> int:
        """The steps the learning-rate schedule spans and the progress line counts to."""
        t = self.cfg.train
        return t.max_steps or self.steps_per_epoch * t.epochs

    @property
    def last(self) -> Path:
        return self.out / "last.pt"

    @property
    def best(self) -> Path:
        return self.out / "best.pt"


def _train(
    cfg: Config,
    dist: Dist,
    dataset: str,
    root: str | os.PathLike,
    scene: str,
    out: Path,
    resume: bool,
    progress: bool,
    frame_pool: FramePool | None = None,
) -> RunResult:
    """Check, build, restore, then open the run folder and loop.

    The run folder's files are written only once the checkpoint to resume, the data and the
    model have been read and checked; the folder is locked (rank 0) until the run ends.
    """
    folder: AbstractContextManager[Path] = (
        open_run_dir(out, resume=resume) if dist.is_main else nullcontext(out)
    )
    with folder:
        dist.barrier()
        saved = _read_resume(out, cfg, dist, dataset, scene) if resume else None
        data = _run_data(dataset, root, scene, cfg, saved, frame_pool)
        steps_per_epoch = _steps_per_epoch(data, cfg.train, dist)
        if saved is not None:
            _check_position(saved, data, steps_per_epoch, out / "last.pt")
        run_id = str((saved or {}).get("run_id") or uuid.uuid4().hex)  # a resume keeps its id
        learner = _learner(cfg, dist)
        run = _Run(cfg, dist, dataset, root, scene, out, data, steps_per_epoch, learner, run_id)
        state = _start(run, saved)
        log = _open_run_folder(run, state, resumed=saved is not None, progress=progress)
        final_loss = _loop(run, state, log)
        log.close()
    return RunResult(
        run_dir=out,
        step=state.step,
        epoch=state.epoch,
        last_checkpoint=run.last,
        best_checkpoint=run.best if run.best.exists() else None,
        best=state.best,
        final_loss=final_loss,
        config=cfg,
    )


def _read_resume(out: Path, cfg: Config, dist: Dist, dataset: str, scene: str) -> dict[str, Any]:
    """``out/last.pt``, checked to continue a run of ``cfg`` on ``dataset``/``scene``: the folder
    holds one run, of that data and config, with steps left to train. Writes nothing."""
    path = out / "last.pt"
    ckpt = load_checkpoint(path)
    ids = {path.name: ckpt.get("run_id")}
    if (out / "best.pt").is_file():
        ids["best.pt"] = read_run_id(out / "best.pt")
    check_run_identity(out, ids)
    trained = (ckpt.get("dataset", dataset), ckpt.get("scene", scene))
    if trained != (dataset, scene):
        raise RunDirError(
            f"run folder {out} was trained on --dataset {trained[0]} --scene {trained[1]}; this "
            f"command gives --dataset {dataset} --scene {scene}: resume with the run's own data, "
            "or train into another --out"
        )
    _check_resume_config(saved_config(ckpt["config"], f"checkpoint {path}").to_dict(), cfg, path)
    _check_steps_left(ckpt, cfg.train, path)
    saved_world = ckpt.get("world_size", 1)
    if saved_world != dist.world_size:
        warnings.warn(
            f"resuming a run of {saved_world} process(es) with {dist.world_size}: the data "
            "order is kept, per-process RNG streams are not",
            stacklevel=3,
        )
    return ckpt


def _check_steps_left(ckpt: dict[str, Any], t: TrainConfig, path: Path) -> None:
    """``RunDirError`` when the checkpoint already reached where ``t`` says training ends."""
    step, epoch = ckpt["step"], ckpt["epoch"]
    if t.max_steps is not None and step >= t.max_steps:
        raise RunDirError(
            f"{path}: the run is at step {step}; --max-steps {t.max_steps} (train.max_steps) "
            f"leaves nothing to train: give more than {step} steps"
        )
    if t.max_steps is None and epoch >= t.epochs:
        raise RunDirError(
            f"{path}: the run is at epoch {epoch}; --epochs {t.epochs} (train.epochs) leaves "
            f"nothing to train: give more than {epoch} epochs"
        )


def _check_position(saved: dict[str, Any], data: RunData, steps_per_epoch: int, path: Path) -> None:
    """``RunDirError`` unless the data give the clips the checkpoint's sampler position counts
    (the same training clips and sequences, its batch inside an epoch)."""
    clips, names = saved.get("train_clips"), saved.get("train_sequences")
    if (clips is not None and clips != len(data.train)) or (
        names is not None and list(names) != data.train_names
    ):
        raise RunDirError(
            f"{path} was trained on {clips} training clips of {names}; the data now give "
            f"{len(data.train)} of {data.train_names}: its batch order cannot be continued; "
            "resume with the data it was trained on, or train into another --out"
        )
    batch, epoch = saved["batch"], saved["epoch"]
    if not 0 <= batch < steps_per_epoch:
        raise RunDirError(
            f"{path} stopped at batch {batch} of epoch {epoch}, but an epoch of the data now has "
            f"only {steps_per_epoch} batches: resume with the data it was trained on, or train "
            "into another --out"
        )


def _run_data(
    dataset: str,
    root: str | os.PathLike,
    scene: str,
    cfg: Config,
    saved: dict[str, Any] | None,
    pool: FramePool | None = None,
) -> RunData:
    """The run's datasets; a resumed run normalizes with its checkpoint's statistics."""
    opened = open_run_scene(dataset, root, scene, cfg)
    stats = None if saved is None else stats_from_state(saved["stats"])
    return build_datasets(opened, cfg, stats=stats, pool=pool)


def _steps_per_epoch(data: RunData, t: TrainConfig, dist: Dist) -> int:
    """Optimizer steps per epoch; raises now if the batch does not fit the data or processes."""
    EpochBatchSampler(
        len(data.train), t.batch_size, seed=t.seed, epoch=0, world_size=dist.world_size
    )
    return EpochBatchSampler.batches_per_epoch(len(data.train), t.batch_size)


def _learner(cfg: Config, dist: Dist) -> Learner:
    """Network, loss and Adam, with the same initial weights in every process."""
    _seed_all(cfg.train.seed)
    net, loss = _build(cfg, dist)
    optimizer = torch.optim.Adam(
        [
            {"params": list(net.parameters()), "weight_decay": cfg.optim.weight_decay},
            {"params": list(loss.parameters()), "weight_decay": 0.0},
        ],
        lr=cfg.optim.lr,
    )
    if cfg.train.compile:
        compile_network(net)
    module: nn.Module = ModelAndLoss(net, loss)
    if dist.enabled:
        module = nn.parallel.DistributedDataParallel(
            module, device_ids=[dist.device.index] if dist.device.type == "cuda" else None
        )
    t = cfg.train
    return Learner(
        net,
        loss,
        optimizer,
        module,
        dist,
        cfg.model.freeze_bn,
        precision=t.precision,
        scaler=grad_scaler(dist.device, t.precision),
    )


def _start(run: _Run, saved: dict[str, Any] | None) -> TrainState:
    """The state to train from: the checkpoint's, with its weights and generator states put
    back; else step 0, with generators seeded per process."""
    if saved is None:
        _seed_all(run.cfg.train.seed + run.dist.rank)  # dropout and augmentation differ
        return TrainState()
    run.learner.restore(saved, run.last)
    states = saved["rng"]
    set_rng_state(states[run.dist.rank] if run.dist.rank < len(states) else states[0])
    return TrainState.from_checkpoint(saved, run.last)


def _open_run_folder(run: _Run, state: TrainState, *, resumed: bool, progress: bool) -> TrainLog:
    """Write ``config.yaml`` and ``run.json`` and open the logs at ``state.step`` (rank 0)."""
    files = None
    if run.dist.is_main:
        try:
            if resumed:  # what a killed run left; the lock says no other process writes here
                remove_temporaries(run.out)
            dump_config(run.cfg, run.out / "config.yaml", run_id=run.run_id)
            write_run_info(
                run.out / "run.json",
                _run_start(run),
                _session(run.dist),
                resumed_at=state.step if resumed else None,
            )
            files = open_log_files(run.out, state.step)
        except OSError as err:
            raise RunDirError(
                f"run folder {run.out}: cannot write its files ({err.strerror or err})"
            ) from err
    return TrainLog(files, Progress(run.total_steps, progress and run.dist.is_main), run.dist)


def _run_start(run: _Run) -> dict[str, Any]:
    """What ``run.json`` records of the run as it starts."""
    return {
        "run_id": run.run_id,
        "dataset": run.dataset,
        "root": str(Path(run.root).resolve()),
        "scene": run.scene,
        "model": run.cfg.model.name,
        "variant": run.cfg.model.variant,
        "train_sequences": run.data.train_names,
        "val_sequences": run.data.val_names,
        "validation": run.cfg.data.validation,
        "train_frames_from": _frames_from(run.data),
        "precision": run.cfg.train.precision,
        "geoloc_version": __version__,
        "torch_version": torch.__version__,
    }


def _frames_from(data: RunData) -> str:
    """Where the training frames are read from, as ``run.json`` records it."""
    if data.train_transform is not None:
        return "frame cache"
    return "memory" if isinstance(data.train.frames, MemoryFrames) else "image files"


def _session(dist: Dist) -> dict[str, Any]:
    """What ``run.json`` records of each session: the first and every resume."""
    return {
        "git_revision": git_revision(),
        "command": sys.argv,
        "world_size": dist.world_size,
        "device": str(dist.device),
    }


def _loop(run: _Run, state: TrainState, log: TrainLog) -> float:
    """Train from ``state`` until it is done; the last step's loss (NaN if none was taken)."""
    samples = _samples(run, state.epoch, state.batch)
    loss = math.nan
    while not state.done(run.cfg.train):
        lr = learning_rate(run.cfg.optim, state.step, run.total_steps)
        out = train_step(run.learner, next(samples), lr, state, run.data.train_transform)
        state.advance(run.steps_per_epoch)
        loss = out.loss
        _after_step(run, state, out, log)
    return loss


def _samples(run: _Run, epoch: int, batch: int) -> Iterator[dict[str, torch.Tensor]]:
    """Training batches from batch ``batch`` of ``epoch`` on, epoch after epoch, without end."""
    for e in itertools.count(epoch):
        yield from _epoch_loader(run, e, start=batch if e == epoch else 0)


def _epoch_loader(run: _Run, epoch: int, start: int) -> DataLoader:
    """This process's share of the batches of ``epoch``, from batch ``start`` on."""
    t, dist = run.cfg.train, run.dist
    sampler = EpochBatchSampler(
        len(run.data.train),
        t.batch_size,
        seed=t.seed,
        epoch=epoch,
        start=start,
        rank=dist.rank,
        world_size=dist.world_size,
    )
    return DataLoader(
        run.data.train,
        batch_sampler=sampler,
        num_workers=run.cfg.data.num_workers,
        # its own generator: creating the iterator must not draw from the global RNG
        generator=torch.Generator().manual_seed(t.seed * 7919 + epoch),
        pin_memory=dist.device.type == "cuda",
    )


def _after_step(run: _Run, state: TrainState, out: StepOutput, log: TrainLog) -> None:
    """The hooks of a step taken, in this order when due: log, validate, checkpoint."""
    t = run.cfg.train
    done = state.done(t)
    log.count(out.frames)
    if done or state.step % t.log_every == 0:
        log.step(state, out, run.learner.loss)
    validated = run.data.val is not None and _validation_due(t, state, done)
    improved = _validation(run, state, log) if validated else False
    if validated or done or state.step % t.checkpoint_every == 0:
        _checkpoint(run, state, improved=improved)


def _validation_due(t: TrainConfig, state: TrainState, done: bool) -> bool:
    """Every ``validate_every`` steps, else at the end of each epoch; and at the end."""
    if t.validate_every is not None:
        return done or state.step % t.validate_every == 0
    return done or state.at_epoch_start()


def _validation(run: _Run, state: TrainState, log: TrainLog) -> bool:
    """Validate and log on rank 0 and keep the best; whether it improved, on every process."""
    metric, improved = run.cfg.train.best_metric, False
    if run.dist.is_main:
        summary = _validate(run.learner.net, run.data, run.cfg, run.dist.device)
        improved = state.record_validation(metric, float(summary[metric]))
        log.validation(state, summary)
    state.best, improved = run.dist.broadcast((state.best, improved))
    return improved


def _checkpoint(run: _Run, state: TrainState, *, improved: bool) -> None:
    """Write ``last.pt``, and ``best.pt`` when validation improved, from rank 0.

    A NaN or infinite weight raises instead, so the last good checkpoint stays.
    """
    rngs = run.dist.gather(rng_state())
    if not run.learner.all_finite():
        raise NonFiniteLossError(
            f"step {state.step}: a weight is NaN or infinite; not saved; last good "
            f"checkpoint: {state.last_good or 'none'}"
        )
    if run.dist.is_main:
        payload = _checkpoint_dict(run, state, rngs)
        save_checkpoint(run.last, payload)
        if improved:
            save_checkpoint(run.best, payload)
    state.last_good = run.last
    run.dist.barrier()


def _checkpoint_dict(run: _Run, state: TrainState, rngs: list[Any]) -> dict[str, Any]:
    """Everything a resume needs (the layout is in :mod:`geoloc.runtime.checkpoint`)."""
    return {
        **state.to_checkpoint(),
        **run.learner.state_dict(),
        "rng": rngs,
        "config": run.cfg.to_dict(),
        "stats": stats_to_state(run.data.stats),
        "translation_stats": translation_to_state(run.data.scene),
        "world_size": run.dist.world_size,
        "run_id": run.run_id,
        "dataset": run.dataset,
        "scene": run.scene,
        "train_sequences": run.data.train_names,
        "train_clips": len(run.data.train),
    }
