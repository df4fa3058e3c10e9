"""From a dataset on disk to the clip datasets a run trains, validates and tests on.

Conventions: validation sequences are never test sequences. ``data.validation`` chooses them:
``"split"`` (the default) validates on the scene's own validation split (``ValSplit.txt``, as
``geoloc synth`` writes) and, where there is none (7-Scenes, Cambridge, RobotCar), trains on
every training sequence without validation, the paper's protocol (no ``best.pt``; evaluation
takes ``last.pt``); ``"holdout"`` validates on ``data.val_sequences``, held out of training
(null: the scene's own validation split, else the last training sequence); ``"none"`` never
validates. Test sequences are never used for validation or statistics. Pixel statistics (the
per-scene mean image the paper subtracts) are computed from the remaining training sequences,
cached in the scene's cache folder (``.geoloc_cache`` for 7-Scenes) for the next run, and
stored in every checkpoint, so evaluation normalizes its images exactly as training did.

Frames come from the frame cache (``geoloc prepare``, :mod:`geoloc.data.framecache`) when
``data.frame_cache`` allows it and every sequence of the split is cached at
``data.shorter_side``; else the training and validation frames are decoded and resized once
and held in memory when they fit in ``data.preload_mib`` (:mod:`geoloc.data.memframes`: the
same numbers as decoding clip by clip), and otherwise decoded from the images clip by clip. With the cache, training clips
leave the loader as uint8 and :attr:`RunData.train_transform` (crop, colour jitter, mean
subtraction) runs on the training device over each batch; without it, the loader
transforms each clip on the CPU as before. Validation and evaluation clips are transformed
in the loader either way (a centre crop and a subtraction).

Which function to use: :func:`open_run_scene` (fails early, naming a bad root, scene,
sequence, or an image that is broken or of another size than the rest), :func:`split_train_val`, :func:`eval_dataset`
(training's datasets: :func:`geoloc.training.datasets.build_datasets`);
:func:`eval_transform` for frames that come from elsewhere (``geoloc localize``).
"""

from __future__ import annotations

import dataclasses
import inspect
import os
from pathlib import Path
from typing import Any

import pypose as pp
import torch

from geoloc.data import (
    DATASETS,
    ClipDataset,
    ClipTransform,
    FramePool,
    FrameStore,
    ImageStatistics,
    MemoryFrames,
    Scene,
    Sequence,
    make_transform,
    open_frame_cache,
    open_scene,
    preload_frames,
)
from geoloc.data.images import check_same_size
from geoloc.data.scene import Split
from geoloc.geometry import affine_translation
from geoloc.runtime.checkpoint import CheckpointError
from geoloc.runtime.config import Config, ConfigError

__all__ = [
    "eval_dataset",
    "eval_transform",
    "frame_store",
    "open_run_scene",
    "poses_to_world",
    "preloaded_frames",
    "split_train_val",
    "stats_from_state",
    "stats_to_state",
    "train_transform",
    "translation_from_checkpoint",
    "translation_to_state",
]


def open_run_scene(dataset: str, root: str | os.PathLike[str], scene: str, cfg: Config) -> Scene:
    """``open_scene`` and read every split now, and check every image's header (complete, one
    size for all), so that bad data fails before any training, not at the step that reads it."""
    root = Path(root)
    if not root.exists():
        raise FileNotFoundError(f"--root {root}: no such folder")
    s = open_scene(dataset, root, scene, **cfg.data.scene_options)
    splits: list[Split] = [split for split in ("train", "val", "test") if s.has_split(split)]
    for split in splits:
        s.sequences(split)
    check_same_size(
        p for split in splits for seq in s.raw_sequences(split) for p in seq.image_paths
    )
    return s


def split_train_val(scene: Scene, cfg: Config) -> tuple[list[Sequence], list[Sequence]]:
    """``(train, val)`` sequences by ``data.validation`` (see the module docstring)."""
    train, test = scene.sequences("train"), scene.sequences("test")
    own_val = scene.sequences("val") if scene.has_split("val") else []
    mode = cfg.data.validation
    if mode == "none":
        return train, []
    if mode == "split":
        return train, own_val
    names = [s.name for s in train]
    wanted = cfg.data.val_sequences
    if wanted is None:
        if own_val:  # the scene's own validation split (ValSplit.txt)
            return train, own_val
        if len(names) < 2:
            raise ConfigError(
                f"data.validation: 'holdout' needs two or more training sequences to hold one "
                f"out; scene {scene.name!r} has {len(names)} ({', '.join(names)}); use 'split'"
            )
        wanted = names[-1:]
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


def train_transform(cfg: Config, stats: ImageStatistics | None) -> ClipTransform:
    """What training does to a clip's frames: ``data.crop`` and ``data.color_jitter``."""
    return _transform(stats, cfg, train=True)


def stats_to_state(stats: ImageStatistics | None) -> dict[str, Any] | None:
    """Image statistics as plain tensors and numbers (what a checkpoint may hold)."""
    return None if stats is None else dataclasses.asdict(stats)


def stats_from_state(state: dict[str, Any] | None) -> ImageStatistics | None:
    return None if state is None else ImageStatistics(**state)


def frame_store(scene: Scene | None, sequences: list[Sequence], cfg: Config) -> FrameStore | None:
    if scene is None:
        return None
    return open_frame_cache(scene, sequences, cfg.data.shorter_side, cfg.data.frame_cache)


def preloaded_frames(
    sequences: list[Sequence], cfg: Config, used: int = 0, pool: FramePool | None = None
) -> MemoryFrames | None:
    """The frames held in memory for a run, within ``data.preload_mib`` less the ``used``
    bytes already held (reused from ``pool`` where it has them); None: decode each clip's
    frames."""
    limit = cfg.data.preload_mib * 2**20 - used
    return preload_frames(sequences, cfg.data.shorter_side, limit_bytes=limit, pool=pool)


def translation_to_state(scene: Scene) -> dict[str, list[float]] | None:
    """The scene's translation normalization ``{"mean", "std"}`` (3 floats each), or None.

    Plain lists, so that ``metrics.json`` can record them as they are."""
    stats = scene.translation_stats
    return None if stats is None else {"mean": stats[0].tolist(), "std": stats[1].tolist()}


def poses_to_world(
    poses: pp.LieTensor, translation_stats: tuple[torch.Tensor, torch.Tensor] | None
) -> pp.LieTensor:
    """Network poses (translations normalized as in training by ``(mean, std)``, or not at all
    for ``None``) -> the scene's units, float64 on the CPU."""
    x = pp.SE3(poses.tensor().detach().to("cpu", torch.float64))
    if translation_stats is None:
        return x
    mean, std = translation_stats
    return affine_translation(x, std, mean)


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
        if state is None:
            return None
        mean, std = (torch.as_tensor(state[k], dtype=torch.float64) for k in ("mean", "std"))
        return mean, std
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


def eval_dataset(
    sequences: list[Sequence],
    cfg: Config,
    stats: ImageStatistics | None,
    scene: Scene | None = None,
    *,
    preload_used: int | None = None,
    pool: FramePool | None = None,
) -> ClipDataset:
    """Clips covering every frame of ``sequences`` (``mode="eval"``), transformed as in training;
    read from ``scene``'s frame cache when ``data.frame_cache`` allows it. With
    ``preload_used`` (bytes already held) and no frame cache, the frames are held in memory
    when they fit in what ``data.preload_mib`` leaves (worth it for validation, which reads
    the same frames again and again; a test set is read once), and with a ``pool`` (frames
    shared with other runs of the process) too."""
    frames: FrameStore | MemoryFrames | None = frame_store(scene, sequences, cfg)
    if frames is None and (preload_used is not None or pool is not None):
        frames = preloaded_frames(sequences, cfg, preload_used or 0, pool)
    return ClipDataset(
        sequences,
        steps=cfg.data.steps,
        skip=cfg.data.skip,
        transform=eval_transform(cfg, stats),
        mode="eval",
        frames=frames,
    )
