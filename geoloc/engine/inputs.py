"""From a dataset on disk to the clip datasets a run trains, validates and tests on.

Conventions: validation sequences are never test sequences. ``data.val_sequences`` names them
(training sequences named there are held out of training); by default a scene's own validation
split is used (``ValSplit.txt``, as ``geoloc synth`` writes), else the last training sequence
is held out when there are at least two, else there is no validation (and no ``best.pt``).
Test sequences are never used for validation or statistics. Pixel statistics (the
per-scene mean image the paper subtracts) are computed from the remaining training sequences,
cached in the scene's cache folder (``.geoloc_cache`` for 7-Scenes) for the next run, and
stored in every checkpoint, so evaluation normalizes its images exactly as training did.

Which function to use: :func:`open_run_scene` (fails early, naming a bad root, scene or
sequence), :func:`split_train_val`, :func:`build_datasets` (train / val), :func:`eval_dataset`;
:func:`eval_transform` for frames that come from elsewhere (``geoloc localize``).
"""

from __future__ import annotations

import dataclasses
import inspect
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from geoloc.data import (
    DATASETS,
    ClipDataset,
    ClipTransform,
    ImageStatistics,
    Scene,
    Sequence,
    compute_statistics,
    make_transform,
    open_scene,
)
from geoloc.engine.checkpoint import CheckpointError
from geoloc.engine.config import Config, ConfigError

__all__ = [
    "RunData",
    "build_datasets",
    "eval_dataset",
    "eval_transform",
    "open_run_scene",
    "split_train_val",
    "stats_from_state",
    "stats_to_state",
    "translation_from_checkpoint",
    "translation_to_state",
]


@dataclass
class RunData:
    """The scene, the clip datasets of a run and the statistics its transform uses."""

    scene: Scene
    train: ClipDataset
    val: ClipDataset | None
    train_names: list[str]
    val_names: list[str]
    stats: ImageStatistics | None


def open_run_scene(dataset: str, root: str | Path, scene: str, cfg: Config) -> Scene:
    """``open_scene`` and read every split now, so that bad data fails before any training."""
    root = Path(root)
    if not root.exists():
        raise FileNotFoundError(f"--root {root}: no such folder")
    s = open_scene(dataset, root, scene, **cfg.data.scene_options)
    for split in ("train", "val", "test"):
        if s.has_split(split):
            s.sequences(split)
    return s


def split_train_val(scene: Scene, cfg: Config) -> tuple[list[Sequence], list[Sequence]]:
    """``(train, val)`` sequences by ``data.val_sequences`` (see the module docstring)."""
    train, test = scene.sequences("train"), scene.sequences("test")
    own_val = scene.sequences("val") if scene.has_split("val") else []
    names = [s.name for s in train]
    wanted = cfg.data.val_sequences
    if wanted is None:
        if own_val:  # the scene's own validation split (ValSplit.txt)
            return train, own_val
        wanted = names[-1:] if len(names) >= 2 else []
    test_names = {s.name for s in test}
    val_names = [s.name for s in own_val]
    for name in wanted:
        if name in test_names:
            raise ConfigError(
                f"data.val_sequences: {name!r} is a test sequence; validation must be held out "
                "of the training sequences"
            )
        if name not in names and name not in val_names:
            raise ConfigError(
                f"data.val_sequences: no training or validation sequence {name!r} (training "
                f"sequences: {', '.join(names)}"
                + (f"; validation: {', '.join(val_names)})" if val_names else ")")
            )
    val = [s for s in [*train, *own_val] if s.name in wanted]
    rest = [s for s in train if s.name not in wanted]
    if not rest:
        raise ConfigError("data.val_sequences: holds out every training sequence; none left")
    return rest, val


def _transform(stats: ImageStatistics | None, cfg: Config, *, train: bool) -> ClipTransform:
    d = cfg.data
    jitter = None
    if train and d.color_jitter:
        brightness, contrast, saturation, hue = d.color_jitter  # four: the config checks it
        jitter = (brightness, contrast, saturation, hue)
    return make_transform(
        size=d.shorter_side,
        normalization=d.normalization,
        statistics=stats,
        crop=d.crop if train else "center",
        color_jitter=jitter,
    )


def eval_transform(cfg: Config, stats: ImageStatistics | None) -> ClipTransform:
    """What evaluation does to a clip's ``uint8 (N, 3, H, W)`` frames (no jitter, centre crop)."""
    return _transform(stats, cfg, train=False)


def stats_to_state(stats: ImageStatistics | None) -> dict[str, Any] | None:
    """Image statistics as plain tensors and numbers (what a checkpoint may hold)."""
    return None if stats is None else dataclasses.asdict(stats)


def stats_from_state(state: dict[str, Any] | None) -> ImageStatistics | None:
    return None if state is None else ImageStatistics(**state)


def translation_to_state(scene: Scene) -> dict[str, torch.Tensor] | None:
    """The scene's translation normalization ``{"mean", "std"}`` (float64 ``(3,)``), or None."""
    stats = scene.translation_stats
    return None if stats is None else {"mean": stats[0], "std": stats[1]}


def translation_from_checkpoint(
    ckpt: dict[str, Any], cfg: Config, source: str
) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The ``(mean, std)`` a run's poses were normalized with, or None (metric poses).

    Checkpoints hold it as ``translation_stats``; for older ones it is read from the config
    (``data.scene_options``) and the dataset's default, and where neither says, the dataset
    is needed: ``CheckpointError``.
    """
    if "translation_stats" in ckpt:
        state = ckpt["translation_stats"]
        return None if state is None else (state["mean"].double(), state["std"].double())
    options = cfg.data.scene_options
    if options.get("translation_stats") is not None:
        mean, std = (torch.as_tensor(v, dtype=torch.float64) for v in options["translation_stats"])
        return mean, std
    dataset = ckpt.get("dataset")
    loader = DATASETS.get(dataset) if isinstance(dataset, str) else None
    default = (
        None
        if loader is None
        else inspect.signature(loader.__init__).parameters["normalize_translation"].default
    )
    if options.get("normalize_translation", default) is False:
        return None
    raise CheckpointError(
        f"{source}: written before checkpoints recorded the translation normalization, for "
        f"a {dataset or 'unknown'} scene whose poses were normalized; retrain, or evaluate "
        "it on its dataset with geoloc eval"
    )


def build_datasets(scene: Scene, cfg: Config, stats: ImageStatistics | None = None) -> RunData:
    """Train and validation clip datasets; ``stats`` from a checkpoint, else computed."""
    train, val = split_train_val(scene, cfg)
    if stats is None and cfg.data.normalization != "none":
        stats = compute_statistics(train, size=cfg.data.shorter_side, cache_dir=scene.cache_dir)
    d = cfg.data
    train_ds = ClipDataset(
        train,
        steps=d.steps,
        skip=d.skip,
        random_skip=d.random_skip,
        transform=_transform(stats, cfg, train=True),
        mode="train",
    )
    val_ds = (
        ClipDataset(
            val,
            steps=d.steps,
            skip=d.skip,
            transform=_transform(stats, cfg, train=False),
            mode="eval",
        )
        if val
        else None
    )
    return RunData(
        scene=scene,
        train=train_ds,
        val=val_ds,
        train_names=[s.name for s in train],
        val_names=[s.name for s in val],
        stats=stats,
    )


def eval_dataset(
    sequences: list[Sequence], cfg: Config, stats: ImageStatistics | None
) -> ClipDataset:
    """Clips covering every frame of ``sequences`` (``mode="eval"``), transformed as in training."""
    return ClipDataset(
        sequences,
        steps=cfg.data.steps,
        skip=cfg.data.skip,
        transform=eval_transform(cfg, stats),
        mode="eval",
    )
