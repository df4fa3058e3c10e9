"""The clip datasets a run trains and validates on.

Conventions: :func:`geoloc.runtime.inputs.split_train_val` chooses the training and validation
sequences (``data.validation``); pixel statistics are computed from the training sequences
(cached in the scene's cache folder) unless a checkpoint brings its own. Training clips come
from the frame cache as uint8 when there is one (then :attr:`RunData.train_transform` runs on
the training device over each batch), else from frames held in memory within
``data.preload_mib``, else decoded clip by clip; ``data.novel_views`` adds views rendered from
depth (:mod:`geoloc.data.novelviews`).

Which function to use: :func:`build_datasets` -> :class:`RunData`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from geoloc.data import (
    BatchTransform,
    ClipDataset,
    FramePool,
    ImageStatistics,
    Scene,
    compute_statistics,
)
from geoloc.data.novelviews import novel_views_for
from geoloc.runtime.config import Config
from geoloc.runtime.inputs import (
    eval_dataset,
    frame_store,
    preloaded_frames,
    split_train_val,
    train_transform,
)

__all__ = ["RunData", "build_datasets"]


@dataclass
class RunData:
    """The scene, the clip datasets of a run and the statistics its transform uses.

    ``train_transform`` is set when the training clips come from the frame cache as uint8:
    the transform the training step applies to each batch on its device.
    """

    scene: Scene
    train: ClipDataset
    val: ClipDataset | None
    train_names: list[str]
    val_names: list[str]
    stats: ImageStatistics | None
    train_transform: BatchTransform | None = None


def build_datasets(
    scene: Scene,
    cfg: Config,
    stats: ImageStatistics | None = None,
    pool: FramePool | None = None,
) -> RunData:
    """Train and validation clip datasets; ``stats`` from a checkpoint, else computed. Frames
    held in memory come from ``pool`` when it has them, and stay in it."""
    train, val = split_train_val(scene, cfg)
    frames = frame_store(scene, train, cfg)
    if stats is None and cfg.data.normalization != "none":
        stats = compute_statistics(
            train, size=cfg.data.shorter_side, cache_dir=scene.cache_dir, frames=frames
        )
    d = cfg.data
    transform = train_transform(cfg, stats)
    held = preloaded_frames(train, cfg, pool=pool) if frames is None else None
    nv = d.novel_views
    hook = (
        novel_views_for(
            scene,
            train,
            **dataclasses.asdict(nv),
            shorter_side=d.shorter_side,
            statistics=stats,
            normalization=d.normalization,
        )
        if nv.probability > 0
        else None
    )
    train_ds = ClipDataset(
        train,
        steps=d.steps,
        skip=d.skip,
        random_skip=d.random_skip,
        transform=None if frames is not None else transform,
        mode="train",
        frames=frames if frames is not None else held,
        as_uint8=frames is not None,
        clip_hook=hook,
    )
    # validated again and again: worth holding too, in what the training frames leave
    val_held = 0 if held is None else held.nbytes
    return RunData(
        scene=scene,
        train=train_ds,
        val=eval_dataset(val, cfg, stats, scene, preload_used=val_held, pool=pool) if val else None,
        train_names=[s.name for s in train],
        val_names=[s.name for s in val],
        stats=stats,
        train_transform=BatchTransform(transform) if frames is not None else None,
    )
