"""Training clips seen from displaced cameras: novel views rendered from depth.

A clip is replaced, with probability ``probability``, by the view of every frame from its
camera moved by one body-frame offset ``Delta`` (``P_i' = P_i Delta``, so the clip's relative
poses become ``Delta^-1 T_{i,i+1} Delta`` and the VO labels stay what the frames show),
rendered with the frame's depth map (:func:`geoloc.geometry.warp_to_offset`). ``Delta`` has a
translation of uniform length up to ``max_translation_m`` metres and a rotation of uniform
angle up to ``max_rotation_deg``, each about a uniform direction; when any frame keeps fewer
than ``min_valid_fraction`` of its pixels valid (the offset looks past the recorded view, or
uncovers too much), a new offset is drawn, up to :data:`MAX_DRAWS` times; after that the clip
is trained on as recorded.

Pixels no source pixel reaches are filled with the per-scene mean image (the mean colour per
channel with ``normalization: channel``, mid-grey with none), so after mean subtraction they
are zero: the network's input is masked there, the same as a zero-padded border. Frames are
warped at the training size (the shorter side ``data.shorter_side``; larger frames are
resized first, as the clip transform would) before the clip transform (crop, jitter,
normalization), and leave as they came: uint8 from the images or the frame cache, float32
from memory (:mod:`geoloc.data.memframes`).

Poses whose translations a scene normalizes (``(t - mean) / std``, one std for all axes)
get the offset's translation divided by that std, so labels stay consistent; a per-axis
normalization cannot carry a rigid offset and is refused.

Random draws use torch's global generator, as the crop does (DataLoader seeds it per worker).

Which function to use: :func:`novel_views_for` (from a config section and a scene), then call
the :class:`NovelViews` on each clip (:class:`~geoloc.data.clips.ClipDataset` does).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pypose as pp
import torch
import torch.nn.functional as F

from geoloc.data.depth import SceneDepth, scene_depth
from geoloc.data.scene import Scene
from geoloc.data.sequence import Sequence
from geoloc.data.transforms import resize_short_side
from geoloc.geometry import affine_translation, displace_clip, random_offsets, warp_to_offset

if TYPE_CHECKING:
    from geoloc.data.statistics import ImageStatistics

__all__ = ["MAX_DRAWS", "NovelViews", "novel_views_for"]

MAX_DRAWS = 8
"""Offsets drawn for one clip before it is kept as recorded."""


class NovelViews:
    """The clip hook: ``(uint8 (N, 3, H, W) frames, sequence, frame indices, float (N, 7)
    poses) -> (frames, poses)``, warped with probability ``probability``."""

    def __init__(
        self,
        depth: SceneDepth,
        *,
        probability: float,
        max_translation_m: float,
        max_rotation_deg: float,
        min_valid_fraction: float,
        shorter_side: int,
        fill: torch.Tensor,
        translation_scale: float = 1.0,
    ) -> None:
        self.depth = depth
        self.probability = probability
        self.max_translation_m, self.max_rotation_deg = max_translation_m, max_rotation_deg
        self.min_valid_fraction = min_valid_fraction
        self.shorter_side = shorter_side
        self.fill = fill  # float (3, h, w) at the training size, or (3, 1, 1); in [0, 1]
        self.translation_scale = translation_scale

    def __call__(
        self, images: torch.Tensor, sequence: Sequence, indices: list[int], poses: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if self.probability <= 0 or float(torch.rand(())) >= self.probability:
            return images, poses
        warped = self.warp_clip(images, sequence, indices, poses)
        return (images, poses) if warped is None else warped[:2]

    def warp_clip(
        self, images: torch.Tensor, sequence: Sequence, indices: list[int], poses: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
        """The clip from a random offset: ``(frames at the training size, poses, valid
        (N, H, W))``, or None when no offset of :data:`MAX_DRAWS` keeps enough pixels. The
        frames come back as they came: uint8, or float32 in ``[0, 1]`` (held in memory,
        :mod:`geoloc.data.memframes`, already at the training size) and then not rounded."""
        as_uint8 = images.dtype == torch.uint8
        frames = images.to(torch.float32) / 255.0 if as_uint8 else images
        frames = resize_short_side(frames, self.shorter_side)
        h, w = frames.shape[-2:]
        if self.fill.shape[-2:] not in ((1, 1), (h, w)):
            raise ValueError(
                f"data.novel_views: the mean image is {tuple(self.fill.shape[-2:])} but the "
                f"frames are {(h, w)} at the training size; compute the statistics at that size"
            )
        depth = torch.from_numpy(
            np.stack([self.depth.read(sequence.image_paths[i]) for i in indices])
        )
        depth = F.interpolate(depth[:, None], size=(h, w), mode="nearest-exact")[:, 0]
        K = self.depth.intrinsics_at(w, h).to(torch.float32)
        for _ in range(MAX_DRAWS):
            offset = random_offsets(1, self.max_translation_m, self.max_rotation_deg)[0]
            view = warp_to_offset(frames, depth, K, offset.to(torch.float32))
            if float(view.valid_fraction().min()) >= self.min_valid_fraction:
                break
        else:
            return None
        out = torch.where(view.valid[:, None], view.image, self.fill.to(view.image)[None])
        if as_uint8:
            out = (out * 255.0).round().clamp(0, 255).to(torch.uint8)
        label = affine_translation(offset, self.translation_scale)  # metres -> pose units
        moved = displace_clip(pp.SE3(poses.to(torch.float64)), label)
        return out, moved.tensor().to(poses.dtype), view.valid


def novel_views_for(
    scene: Scene,
    sequences: list[Sequence],
    *,
    probability: float,
    max_translation_m: float,
    max_rotation_deg: float,
    min_valid_fraction: float,
    shorter_side: int,
    statistics: ImageStatistics | None,
    normalization: str,
) -> NovelViews:
    """The hook for ``sequences`` of ``scene`` (``data.novel_views``' keys, then the data
    section's ``shorter_side``, ``normalization`` and the run's image statistics).

    Refuses a dataset without depth (``ValueError`` naming it), a frame without a depth map
    (naming it), and a per-axis translation normalization.
    """
    depth = scene_depth(scene, sequences)
    scale = 1.0
    stats = scene.translation_stats
    if stats is not None:
        std = stats[1]
        if not bool(torch.allclose(std, std[0].expand_as(std))):
            raise ValueError(
                f"data.novel_views: scene {scene.name!r} normalizes each translation axis with "
                f"its own std ({std.tolist()}), which no rigid offset survives; use "
                "translation_scale 'isotropic'"
            )
        scale = 1.0 / float(std[0])
    if statistics is not None and normalization == "mean_image":
        fill = statistics.mean_image.to(torch.float32)
    elif statistics is not None and normalization == "channel":
        fill = statistics.channel_mean.to(torch.float32)[:, None, None]
    else:
        fill = torch.full((3, 1, 1), 0.5)
    return NovelViews(
        depth,
        probability=probability,
        max_translation_m=max_translation_m,
        max_rotation_deg=max_rotation_deg,
        min_valid_fraction=min_valid_fraction,
        shorter_side=shorter_side,
        fill=fill,
        translation_scale=scale,
    )
