"""``Relocalizer``: a trained model that says where a camera is, from frames without poses.

Conventions:

- Everything inference needs comes from the checkpoint: the model config, the image
  statistics, the translation normalization, the clip length and skip, and the learnt
  weights of test-time PGO (eq. 4). A run folder copied to another machine works without its
  dataset.
- A frame is an image file's path, an RGB ``(H, W, 3)`` numpy array (OpenCV's images after
  ``cv2.cvtColor(image, cv2.COLOR_BGR2RGB)``) or a ``(3, H, W)`` tensor, with ``uint8`` values
  0-255 or float values in ``[0, 1]``, finite and at least one pixel; any other type or range
  is refused naming the frame and what it holds (:meth:`Relocalizer.prepare`). Frames get the evaluation transform of training
  (:func:`geoloc.runtime.inputs.eval_transform`: shorter side resized to ``data.shorter_side``,
  normalized, centre-cropped to multiples of 32). A frame of another size is resized by that
  rule; one of another aspect ratio than the training frames (whose size the checkpoint's
  image statistics record) is refused with both sizes named. A model trained without image
  normalization records no size and takes any. Frames of one clip may differ in size when
  they resize to one size.
- Stamps are kept as given, integers or float seconds (:mod:`geoloc.localize.stamps`).
- Poses come back in metres in the scene's world frame: SE3 camera-to-world, float64. A model
  trained with ``model.uncertainty`` also gives each frame's predicted scales in metres and
  degrees (``FramePose.translation_scale_m``, ``rotation_scale_deg``;
  :func:`geoloc.evaluation.calibration.frame_scales`).
- Offline (:meth:`Relocalizer.localize`) is ``geoloc eval`` without the ground truth: the same
  clip tiling (:func:`geoloc.data.eval_windows`), network pass
  (:func:`geoloc.runtime.predict.predict_clips`) and test-time PGO per clip
  (:func:`~geoloc.runtime.predict.refine_with_pgo`; with ``pgo.scope: sequence`` one chain per
  subsequence, :mod:`geoloc.runtime.sequence_pgo`), so the poses of a scene's test sequence
  are ``geoloc eval``'s predictions for it.
- A stream (:meth:`Relocalizer.stream`) is causal, frame by frame; its semantics are
  :mod:`geoloc.localize.stream`'s.
- With a scene map (``from_checkpoint(run, map=MAP)``) every pose is then refined against it
  (:class:`geoloc.mapping.Refiner`, the pose so far the prior, the predicted scales widening
  the search and the gate), as ``geoloc eval --map`` refines; with ``map_fusion`` offline
  poses are fused over the sequence, and the frames left unrefined refined again from their
  fused poses, as ``geoloc eval --map-fusion`` does (:func:`geoloc.mapping.refine_and_fuse`). ``FramePose.refined``, ``prior``, ``inliers`` and
  ``reason`` say what happened per frame.

Which to use: :meth:`Relocalizer.from_checkpoint`, then :meth:`~Relocalizer.localize` or
:meth:`~Relocalizer.stream`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import time
from collections.abc import Sequence as SequenceOf
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import pypose as pp
import torch
from torch import nn
from torch.utils.data import Dataset

from geoloc.data import ImageStatistics, eval_windows
from geoloc.data.images import read_image, short_side_size
from geoloc.geometry import PoseGraphResult
from geoloc.io import StampUnit
from geoloc.localize.stamps import Stamp, StampOrder
from geoloc.localize.trajectory import FramePose, Trajectory, frame_label, map_fields
from geoloc.mapping import (
    FrameRefinement,
    FusionOptions,
    MapError,
    RefineOptions,
    Refiner,
    SceneMap,
    refine_and_fuse,
)
from geoloc.runtime.checkpoint import CheckpointError
from geoloc.runtime.config import Config
from geoloc.runtime.inputs import eval_transform, poses_to_world
from geoloc.runtime.predict import (
    ClipPredictions,
    frame_poses,
    per_frame_weights,
    predict_clips,
    refine_with_pgo,
    resolve_pgo,
    resolve_weights,
)
from geoloc.runtime.scales import frame_scales
from geoloc.runtime.sequence_pgo import (
    bridge_windows,
    metric_chains,
    refine_sequence,
    vo_chains,
)
from geoloc.runtime.trained import TrainedModel

if TYPE_CHECKING:
    from geoloc.localize.stream import StreamSession

__all__ = ["Frame", "NetworkSequence", "Precision", "Relocalizer"]

Frame = str | os.PathLike | np.ndarray | torch.Tensor
Precision = Literal["fp32", "bf16"]

_ACCEPTED = "a frame is uint8 0-255 or float in [0, 1]"


def _unit_pixels(x: torch.Tensor, label: str | int) -> torch.Tensor:
    """``x`` as float32 in ``[0, 1]``: ``uint8`` divided by 255, float checked to lie there."""
    height, width = x.shape[1:]
    if height == 0 or width == 0:
        raise ValueError(f"frame {label}: {width}x{height} pixels: the frame has no pixels")
    if x.dtype == torch.uint8:
        return x.to(torch.float32) / 255.0
    if not x.is_floating_point():
        raise ValueError(
            f"frame {label}: {str(x.dtype).removeprefix('torch.')} values; {_ACCEPTED}"
        )
    bad = ~torch.isfinite(x)
    if bool(bad.any()):
        raise ValueError(
            f"frame {label}: {int(bad.sum())} of {x.numel()} values are NaN or infinite"
        )
    low, high = float(x.min()), float(x.max())
    if low < 0.0 or high > 1.0:
        hint = " (0-255 as floats? divide by 255)" if high > 1.0 and low >= 0.0 else ""
        raise ValueError(
            f"frame {label}: {str(x.dtype).removeprefix('torch.')} values from {low:g} to "
            f"{high:g}; {_ACCEPTED}{hint}"
        )
    return x.to(torch.float32)


@dataclass(frozen=True)
class NetworkSequence:
    """:meth:`Relocalizer.network_sequence`: ``poses`` SE3 ``(M,)`` metres; ``chains``, one per
    interleaved subsequence, ``(frame indices (L,), VO edges SE3 (L - 1,) in metres)``;
    ``sigmas`` ``(M, 2)`` (metres, degrees) for a model with uncertainty, else ``None``."""

    poses: pp.LieTensor
    chains: list[tuple[torch.Tensor, pp.LieTensor]]
    sigmas: torch.Tensor | None


def _device(device: str | torch.device) -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {device}: CUDA is not available on this machine")
    if dev.type not in ("cpu", "cuda"):
        raise ValueError(f"--device {device}: expected cpu, cuda or auto")
    return dev


def _check_weights(state: dict[str, Any], what: str, where: str) -> None:
    """``CheckpointError`` naming the first tensor of ``state`` holding NaN or infinite values."""
    for name, value in state.items():
        if isinstance(value, torch.Tensor) and value.is_floating_point():
            bad = ~torch.isfinite(value)
            if bool(bad.any()):
                raise CheckpointError(
                    f"{where}: {what} {name} holds {int(bad.sum())} of {value.numel()} values "
                    "that are NaN or infinite (a run that diverged?): it cannot localize"
                )


class Relocalizer:
    """A trained network with what it needs to localize frames (see the module doc).

    Build it with :meth:`from_checkpoint`; the constructor takes the parts themselves (a
    network with random weights is enough to time it). ``pgo``: test-time PGO, ``None`` as
    ``geoloc eval`` decides (the config's ``pgo.enabled``; on for ``lsg`` ``full``);
    ``pgo_weights`` ``(prior, edge)``, an entry ``None`` taking them from the predicted scales
    (:func:`geoloc.runtime.predict.resolve_weights`).
    ``precision="bf16"`` runs the network under bfloat16 autocast (for GPUs); poses and PGO
    stay in float32 / float64.
    """

    def __init__(
        self,
        model: nn.Module,
        config: Config,
        *,
        image_stats: ImageStatistics | None,
        translation_stats: tuple[torch.Tensor, torch.Tensor] | None = None,
        pgo: bool | None = None,
        pgo_weights: tuple[tuple[float, float] | None, tuple[float, float] | None] | None = None,
        device: str | torch.device = "cpu",
        precision: Precision = "fp32",
        source: str = "model",
        scene_map: SceneMap | None = None,
        map_source: str = "scene map",
        map_fusion: bool = False,
        refine_options: RefineOptions | None = None,
        fusion_options: FusionOptions | None = None,
    ) -> None:
        if precision not in ("fp32", "bf16"):
            raise ValueError(f"precision: expected 'fp32' or 'bf16', got {precision!r}")
        self.config = config
        self.device = _device(device)
        self.precision = precision
        self.source = source
        self.pgo = resolve_pgo(config, pgo)
        if self.pgo and pgo_weights is None:
            raise ValueError("pgo_weights: test-time PGO needs the prior and edge weights")
        self.pgo_weights = pgo_weights
        self.image_stats = image_stats
        self.translation_stats = (
            None
            if translation_stats is None
            else (translation_stats[0].double(), translation_stats[1].double())
        )
        self.model = model.to(self.device).eval()
        self.transform = eval_transform(config, image_stats)
        # The training frames' size after resizing, (width, height); unknown without statistics.
        self.frame_size = (
            None
            if image_stats is None
            else (int(image_stats.mean_image.shape[2]), int(image_stats.mean_image.shape[1]))
        )
        self.map_source = map_source
        self.refiner = None if scene_map is None else Refiner(scene_map, refine_options)
        if map_fusion and scene_map is None:
            raise ValueError("map_fusion=True (--map-fusion) needs a map (map=MAP, --map MAP)")
        if map_fusion and not self.has_vo:
            raise ValueError(
                f"map_fusion=True (--map-fusion): model {config.model.name} predicts no "
                "relative poses (no VO head) to fuse the refined poses with"
            )
        self.map_fusion = bool(map_fusion)
        self.fusion_options = fusion_options or FusionOptions()
        if scene_map is not None:
            self._check_map_aspect(scene_map)

    @classmethod
    def from_checkpoint(
        cls,
        path: str | os.PathLike,
        device: str | torch.device = "cpu",
        pgo: bool | None = None,
        precision: Precision = "fp32",
        overrides: dict[str, Any] | None = None,
        *,
        map: str | os.PathLike | SceneMap | None = None,
        map_fusion: bool = False,
        refine_options: RefineOptions | None = None,
        fusion_options: FusionOptions | None = None,
    ) -> Relocalizer:
        """Load a run folder (``best.pt``, else ``last.pt``) or a checkpoint file.

        ``overrides``: config sections over the run's own, merged once before anything runs,
        as ``geoloc eval``'s (``{"pgo": {"scope": "sequence", "robust": "huber", ...}}``).

        ``map``: a scene map (its folder, read with :meth:`SceneMap.load`, or a loaded
        :class:`~geoloc.mapping.SceneMap`): every pose is then refined against it, the
        network's pose being the prior (:class:`~geoloc.mapping.Refiner` with
        ``refine_options``). ``map_fusion`` (SeqRelocNet): offline, the refined poses are
        fused with the network's poses and VO edges over the sequence, in passes, as ``geoloc
        eval --map-fusion`` does (:func:`~geoloc.mapping.refine_and_fuse`); in a stream, once
        over the frame's window of past frames (:func:`~geoloc.mapping.fuse_sequence`); both
        with ``fusion_options``. A map of another
        scene than the checkpoint's, or of another aspect ratio than its frames, is a
        :class:`~geoloc.mapping.MapError` naming the map.

        ``CheckpointError`` names the file when it is not a geoloc checkpoint, comes from an
        incompatible geoloc version (another format version, a config or network this version
        does not build), or lacks what inference needs.
        """
        trained = TrainedModel.load(path, overrides=overrides)
        where = trained.where
        _check_weights(trained.state["model"], "model weight", where)
        if isinstance(trained.state.get("loss"), dict):
            _check_weights(trained.state["loss"], "loss weight", where)
        scene_map, map_source = None, "scene map"
        if map is not None:
            if isinstance(map, SceneMap):
                scene_map = map
            else:
                scene_map, map_source = SceneMap.load(map), str(map)
            _check_map_scene(scene_map, map_source, trained.trained_on(), where)
        return cls(
            trained.network,
            trained.config,
            image_stats=trained.image_stats,
            translation_stats=trained.translation_stats,
            pgo=pgo,
            pgo_weights=trained.pgo_weights,
            device=device,
            precision=precision,
            source=str(trained.checkpoint),
            scene_map=scene_map,
            map_source=map_source,
            map_fusion=map_fusion,
            refine_options=refine_options,
            fusion_options=fusion_options,
        )

    @property
    def scene_map(self) -> SceneMap | None:
        """The map poses are refined against, or None."""
        return None if self.refiner is None else self.refiner.map

    def _check_map_aspect(self, scene_map: SceneMap) -> None:
        """:class:`MapError` when the map's camera has another aspect ratio than the model's
        training frames (a map of another camera: its intrinsics would not fit the frames)."""
        if self.frame_size is None:
            return
        w, h = self.frame_size
        mw, mh = scene_map.image_size
        if abs(w / h - mw / mh) > 0.01:
            raise MapError(
                _manifest(self.map_source),
                f"a map of {mw}x{mh} images, but the model {self.source} was trained on {w}x{h} "
                "frames (after resizing): another camera's aspect ratio; build the map from "
                "the scene the model localizes",
            )

    def refine_frame(
        self,
        x: torch.Tensor,
        prior: pp.LieTensor,
        scale: tuple[float | None, float | None],
        label: str | int,
    ) -> FrameRefinement:
        """A prepared frame ``x`` (:meth:`prepare`) refined against the map from ``prior`` (SE3
        metres; ``scale``: its predicted ``(metres, degrees)`` or ``(None, None)``, widening the
        search and the gate as ``geoloc eval --map`` does). ``ValueError`` naming the frame and
        the map for a frame of another aspect ratio than the map's."""
        assert self.refiner is not None
        rgb = (x * 255.0).round().clamp(0, 255).to(torch.uint8).permute(1, 2, 0).numpy()
        prior_scale = None if scale[0] is None or scale[1] is None else (scale[0], scale[1])
        try:
            return self.refiner.refine(rgb, prior, prior_scale)
        except ValueError as err:
            raise ValueError(f"frame {label}: map {self.map_source}: {err}") from None

    @property
    def steps(self) -> int:
        """Frames per clip (``data.steps``)."""
        return self.config.data.steps

    @property
    def skip(self) -> int:
        """Frames between consecutive frames of a clip (``data.skip``)."""
        return self.config.data.skip

    @property
    def has_vo(self) -> bool:
        """Whether the model predicts relative poses (SeqRelocNet); PGO needs them."""
        return self.config.model.name == "lsg"

    def autocast(self) -> contextlib.AbstractContextManager[Any]:
        """The context the network runs in: bfloat16 autocast, or nothing for fp32."""
        if self.precision == "bf16":
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    # frames

    def prepare(self, frame: Frame, label: str | int) -> torch.Tensor:
        """One frame as float32 ``(3, H, W)`` in ``[0, 1]`` at its own size, checked.

        A frame is ``uint8`` 0-255 or float in ``[0, 1]``, finite and not empty. ``label`` names
        it in errors (a path names itself); raises ``DatasetError`` for an unreadable image
        file, ``ValueError`` for anything else wrong with it.
        """
        if isinstance(frame, str | os.PathLike):
            frame = read_image(Path(frame))
        if isinstance(frame, np.ndarray):
            if frame.ndim != 3 or frame.shape[2] != 3:
                raise ValueError(
                    f"frame {label}: expected an RGB array (H, W, 3), got {frame.dtype} "
                    f"{tuple(frame.shape)}"
                )
            if frame.dtype != np.uint8 and frame.dtype.kind != "f":
                raise ValueError(f"frame {label}: an array of {frame.dtype}; {_ACCEPTED}")
            x = torch.from_numpy(np.ascontiguousarray(frame)).permute(2, 0, 1)
        elif isinstance(frame, torch.Tensor):
            if frame.dim() != 3 or frame.shape[0] != 3:
                raise ValueError(
                    f"frame {label}: expected a (3, H, W) tensor, got {tuple(frame.shape)}"
                )
            x = frame.detach().cpu()
        else:
            raise ValueError(
                f"frame {label}: expected an image path, a numpy array or a tensor, got "
                f"{type(frame).__name__}"
            )
        x = _unit_pixels(x, label)
        self._check_size(x, label)
        return x

    def input_size(self, x: torch.Tensor) -> tuple[int, int]:
        """``(width, height)`` of a prepared frame after the resize of the transform."""
        height, width = x.shape[1:]
        size = self.config.data.shorter_side
        return short_side_size(width, height, size)

    def _check_size(self, x: torch.Tensor, label: str | int) -> None:
        if self.frame_size is None:
            return
        height, width = x.shape[1:]
        resized = self.input_size(x)
        if resized != self.frame_size:
            w, h = self.frame_size
            raise ValueError(
                f"frame {label}: {width}x{height} pixels, {resized[0]}x{resized[1]} after "
                f"resizing its shorter side to {self.config.data.shorter_side}; the model was "
                f"trained on {w}x{h} frames (after that resize): give frames of the training "
                "aspect ratio"
            )

    def to_input(
        self, frames: list[torch.Tensor], labels: SequenceOf[str | int] | None = None
    ) -> torch.Tensor:
        """Prepared frames of one clip -> the network's ``(N, 3, H', W')`` input.

        Frames of different sizes are fine when they resize to one size (a 128x96 frame among
        64x48 ones); otherwise the first that differs is named (``labels``, default indices).
        """
        names = list(range(len(frames))) if labels is None else list(labels)
        sizes = [self.input_size(f) for f in frames]
        for f, size, name in zip(frames, sizes, names, strict=True):
            if size != sizes[0]:
                h0, w0 = frames[0].shape[1:]
                raise ValueError(
                    f"frame {name}: {f.shape[2]}x{f.shape[1]} pixels ({size[0]}x{size[1]} "
                    f"after resizing), but frame {names[0]} is {w0}x{h0} ({sizes[0][0]}x"
                    f"{sizes[0][1]}): the frames of a clip must resize to one size"
                )
        if len({tuple(f.shape) for f in frames}) == 1:
            return self.transform(torch.stack(frames))
        return torch.cat([self.transform(f[None]) for f in frames])

    def to_world(self, poses: pp.LieTensor) -> pp.LieTensor:
        """Network poses (translations normalized as in training) -> metres, float64."""
        return poses_to_world(poses, self.translation_stats)

    def scales(self, log_scale: torch.Tensor) -> list[tuple[float, float]]:
        """Log-scales ``(M, 2)`` of network poses -> ``(metres, degrees)`` per pose."""
        std = None if self.translation_stats is None else self.translation_stats[1]
        b_t, b_r = frame_scales(log_scale.reshape(-1, 2), std)
        return list(zip(b_t.tolist(), b_r.tolist(), strict=True))

    def refine(self, clips: ClipPredictions) -> tuple[pp.LieTensor, PoseGraphResult]:
        """Eq. (4) on each clip's global poses with its VO edges fixed, as ``geoloc eval``
        with ``pgo.scope: clip`` (the stream's fixed-lag PGO uses it at either scope)."""
        assert self.pgo_weights is not None
        prior, edge = self.pgo_weights
        return refine_with_pgo(
            clips,
            self.config.pgo,
            prior_weights=prior,
            edge_weights=edge,
            per_frame=per_frame_weights(self.config),
        )

    def _bridged(
        self, items: list[Any], windows: list[list[int]], predicted: ClipPredictions, bs: int
    ) -> tuple[ClipPredictions, list[list[int]]]:
        """The tiling's predictions followed by those of its bridge clips (which link the
        interleaved subsequences into one chain), and the bridges."""
        bridges = bridge_windows(windows, len(items), self.skip)
        if not bridges:
            return predicted, bridges
        with self.autocast():
            extra = predict_clips(
                self.model, _Clips(self, items, bridges), batch_size=bs, device=self.device
            )
        return predicted.then(extra), bridges

    def _refine_sequence(
        self, items: list[Any], windows: list[list[int]], predicted: ClipPredictions, bs: int
    ) -> tuple[pp.LieTensor, list[str]]:
        """``pgo.scope: sequence``: per-frame poses ``(M,)`` and each frame's chain status."""
        assert predicted.relative_poses is not None
        count = len(items)
        everything, bridges = self._bridged(items, windows, predicted, bs)
        assert everything.relative_poses is not None
        _, assignment = eval_windows(count, self.steps, self.skip)
        assert self.pgo_weights is not None
        per_frame = per_frame_weights(self.config)
        # one pair: the tiling's mean, as geoloc eval takes it; per pose: the bridges' too
        prior, edge = resolve_weights(
            everything if per_frame else predicted, *self.pgo_weights, per_frame
        )
        poses, result = refine_sequence(
            everything.global_poses,
            everything.relative_poses,
            windows + bridges,
            torch.from_numpy(assignment),
            self.skip,
            self.config.pgo,
            prior_weights=prior,
            edge_weights=edge,
        )
        return poses, [result.status[i % self.skip] for i in range(count)]

    def network_sequence(
        self, frames: SequenceOf[Frame], *, batch_size: int | None = None
    ) -> NetworkSequence:
        """The network alone on a whole sequence, what the fusion with a map's refined poses
        takes (:func:`geoloc.mapping.fusion.fuse_sequence`): every frame's pose in metres
        (no PGO: the tiling's, as :meth:`localize`'s ``raw_pose``), the VO edges of every
        chain in metres (the tiling's clips and the bridges of ``pgo.scope: sequence``;
        :func:`geoloc.runtime.sequence_pgo.vo_chains`) and, for a model with uncertainty, each
        frame's predicted ``(metres, degrees)``. ``ValueError`` for a model without VO."""
        if not self.has_vo:
            raise ValueError(
                f"network_sequence: model {self.config.model.name} predicts no relative poses "
                "(no VO head) to carry frames between refined ones"
            )
        items = list(frames)
        count = len(items)
        bs = batch_size or self.config.eval.batch_size
        windows, assignment = self._tiling(count, "network_sequence")
        bridges = bridge_windows(windows, count, self.skip)
        with self.autocast():
            predicted = predict_clips(
                self.model,
                _Clips(self, items, windows + bridges),
                batch_size=bs,
                device=self.device,
            )
        assert predicted.relative_poses is not None
        rows = torch.from_numpy(assignment)
        frames_net = frame_poses(predicted.global_poses, rows)
        chains = vo_chains(predicted.relative_poses, windows + bridges, count, self.skip)
        sigmas = None
        if predicted.global_log_scale is not None:
            picked = predicted.global_log_scale[rows[:, 0], rows[:, 1]]
            sigmas = torch.tensor(self.scales(picked), dtype=torch.float64)
        return NetworkSequence(
            poses=self.to_world(frames_net),
            chains=metric_chains(chains, frames_net, self.to_world),
            sigmas=sigmas,
        )

    # offline

    def min_frames(self) -> int:
        """The fewest frames :meth:`localize` takes: every interleaved subsequence fills a clip."""
        return self.steps * self.skip

    def _tiling(
        self, count: int, caller: str, hint: str = ""
    ) -> tuple[list[list[int]], np.ndarray]:
        """``eval_windows`` of ``count`` frames, or an error of ``caller`` saying how many it needs."""
        try:
            return eval_windows(count, self.steps, self.skip)
        except ValueError:
            raise ValueError(
                f"{caller}: {count} frames are too few for the model's clips of {self.steps} "
                f"frames {self.skip} apart (at least {self.min_frames()} frames){hint}"
            ) from None

    def localize(
        self,
        frames: SequenceOf[Frame] | np.ndarray | torch.Tensor,
        stamps: SequenceOf[Stamp] | torch.Tensor | np.ndarray | None = None,
        *,
        batch_size: int | None = None,
    ) -> Trajectory:
        """Every frame's pose from the whole sequence at once (see the module doc).

        ``frames``: a sequence of frames, or all of them as one ``(M, H, W, 3)`` array or
        ``(M, 3, H, W)`` tensor. ``stamps``: one per frame, integers or float seconds, kept as
        given and increasing (:mod:`geoloc.localize.stamps`; default: the indices).
        Image files are decoded clip by clip. ``latency_ms`` of each frame is the run's time
        divided by the frames. Raises (naming the frame) on any frame that cannot be used.
        """
        started = time.perf_counter()
        items = list(frames)
        count = len(items)
        values, unit = _stamps(stamps, count)
        windows, assignment = self._tiling(
            count, "localize", "; a stream (--stream) gives poses from the first frame on"
        )
        clips = _Clips(self, items, windows)
        with self.autocast():
            predicted = predict_clips(
                self.model,
                clips,
                batch_size=batch_size or self.config.eval.batch_size,
                device=self.device,
            )
        rows = torch.from_numpy(assignment)
        self._check_finite(predicted, items, windows)
        raw = self.to_world(frame_poses(predicted.global_poses, rows))
        poses, status = raw, ["off"] * count
        if self.pgo and self.config.pgo.scope == "sequence":
            refined_frames, status = self._refine_sequence(
                items, windows, predicted, batch_size or self.config.eval.batch_size
            )
            poses = self.to_world(refined_frames)
        elif self.pgo:
            refined, result = self.refine(predicted)
            poses = self.to_world(frame_poses(refined, rows))
            status = [result.status[c] for c in rows[:, 0].tolist()]
        per_frame_ms = 1000 * (time.perf_counter() - started) / count
        scales: list[tuple[float | None, float | None]] = [(None, None)] * count
        if predicted.global_log_scale is not None:
            picked = predicted.global_log_scale[rows[:, 0], rows[:, 1]]
            scales = list(self.scales(picked))
        out = [
            FramePose(
                index=i,
                stamp=values[i],
                source=frame_label(items[i], i),
                pose=poses[i],
                raw_pose=raw[i],
                latency_ms=per_frame_ms,
                window=self.steps,
                clip=int(c),
                pgo=status[i],
                translation_scale_m=scales[i][0],
                rotation_scale_deg=scales[i][1],
            )
            for i, c in enumerate(rows[:, 0].tolist())
        ]
        if self.refiner is None:
            return Trajectory(out, unit, mode="offline")
        return self._with_map(out, unit, items, windows, predicted, rows, batch_size, started)

    def _with_map(
        self,
        frames: list[FramePose],
        unit: StampUnit,
        items: list[Any],
        windows: list[list[int]],
        predicted: ClipPredictions,
        rows: torch.Tensor,
        batch_size: int | None,
        started: float,
    ) -> Trajectory:
        """Offline: every frame's pose refined against the map (its pose so far the prior)
        and, with :attr:`map_fusion`, fused over the sequence with the network's VO (the
        tiling's clips and the bridges, as ``geoloc eval --map-fusion``)."""
        results = []
        for f, item in zip(frames, items, strict=True):
            assert f.pose is not None
            x = self.prepare(item, f.source)
            scale = (f.translation_scale_m, f.rotation_scale_deg)
            results.append(self.refine_frame(x, f.pose, scale, f.source))
        poses = pp.SE3(torch.stack([r.pose.tensor() for r in results]))
        mode = "offline, refined against a map"
        if self.map_fusion:
            bs = batch_size or self.config.eval.batch_size
            everything, bridges = self._bridged(items, windows, predicted, bs)
            assert everything.relative_poses is not None
            chains = vo_chains(everything.relative_poses, windows + bridges, len(items), self.skip)
            network = frame_poses(predicted.global_poses, rows)  # network units, as the chains
            priors = pp.SE3(torch.stack([f.pose.tensor() for f in frames if f.pose is not None]))

            def again(i: int, prior: pp.LieTensor) -> FrameRefinement:
                x = self.prepare(items[i], frames[i].source)
                return self.refine_frame(x, prior, (None, None), frames[i].source)

            done = refine_and_fuse(
                again,
                results,
                priors,
                metric_chains(chains, network, self.to_world),
                self.fusion_options,
            )
            poses, results = done.poses, done.refinements
            mode = "offline, refined against a map and fused"
        per_frame_ms = 1000 * (time.perf_counter() - started) / len(frames)
        out = [
            dataclasses.replace(
                f,
                pose=poses[i],
                latency_ms=per_frame_ms,
                **map_fields(f.pose, r),
            )
            for i, (f, r) in enumerate(zip(frames, results, strict=True))
        ]
        return Trajectory(out, unit, mode=mode)

    def _check_finite(
        self, predicted: ClipPredictions, items: list[Any], windows: list[list[int]]
    ) -> None:
        """``ValueError`` naming the frames and the checkpoint when the network's poses are not
        finite (the frames were checked to be finite: the weights or the precision are not)."""
        bad = ~torch.isfinite(predicted.global_poses.tensor()).all(dim=-1)
        if predicted.relative_poses is not None:
            bad[:, 1:] |= ~torch.isfinite(predicted.relative_poses.tensor()).all(dim=-1)
        if not bool(bad.any()):
            return
        frames = sorted({windows[c][j] for c, j in bad.nonzero().tolist()})
        names = [frame_label(items[i], i) for i in frames[:3]]
        raise ValueError(
            f"checkpoint {self.source}: the network's poses are NaN or infinite for "
            f"{len(frames)} frames (the first: {', '.join(map(str, names))}); the frames are "
            f"finite, so the weights or the precision ({self.precision}) give them"
        )

    def stream(
        self, *, mode: str = "carried", pgo: bool | None = None, map_fusion: bool | None = None
    ) -> StreamSession:
        """A causal session (:class:`geoloc.localize.stream.StreamSession`): ``push`` frames.

        ``mode``: ``"carried"`` (default) or ``"window"``; ``pgo``: fixed-lag PGO over the last
        window (``None``: off; see :mod:`geoloc.localize.stream`). With a map every frame is
        refined as it arrives; ``map_fusion`` (``None``: the relocalizer's) fuses it with the
        refined poses and VO edges of its window's past frames.
        """
        from geoloc.localize.stream import StreamSession

        return StreamSession(self, mode=mode, pgo=pgo, map_fusion=map_fusion)


def _manifest(map_source: str) -> Path:
    """What a map error names: the map's manifest, or the words for a map given in memory."""
    return Path(map_source) / "manifest.json" if map_source != "scene map" else Path(map_source)


def _check_map_scene(
    scene_map: SceneMap, map_source: str, trained_on: dict[str, Any], where: str
) -> None:
    """:class:`MapError` when the map is of another dataset or scene than the checkpoint says
    its model was trained on (a checkpoint that does not say is not checked)."""
    if trained_on.get("scene") is None:
        return
    have = (scene_map.scene.get("dataset"), scene_map.scene.get("scene"))
    want = (trained_on.get("dataset"), trained_on.get("scene"))
    if have != want:
        raise MapError(
            _manifest(map_source),
            f"a map of {have[0]} scene {have[1]!r}, but {where} was trained on {want[0]} scene "
            f"{want[1]!r}: give the map of the scene the model localizes",
        )


def _stamps(
    stamps: SequenceOf[Stamp] | torch.Tensor | np.ndarray | None, count: int
) -> tuple[list[Stamp], StampUnit]:
    """The stamps as given (checked to be numbers that increase) and their unit."""
    if stamps is None:
        return list(range(count)), "frame"
    values = stamps.tolist() if isinstance(stamps, torch.Tensor | np.ndarray) else list(stamps)
    if len(values) != count:
        raise ValueError(f"stamps: expected {count} (one per frame), got {len(values)}")
    order = StampOrder()
    kept = []
    for i, value in enumerate(values):
        stamp, key = order.check(value, f"stamps[{i}]")
        order.accept(stamp, key)
        kept.append(stamp)
    return kept, order.unit or "frame"


class _Clips(Dataset):
    """The tiling's clips of ``frames``, each ``{"images": (N, 3, H', W')}``, decoded on demand."""

    def __init__(self, reloc: Relocalizer, frames: list[Any], windows: list[list[int]]) -> None:
        self.reloc, self.frames, self.windows = reloc, frames, windows

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        window = self.windows[k]
        names = [frame_label(self.frames[i], i) for i in window]
        frames = [self.reloc.prepare(self.frames[i], n) for i, n in zip(window, names, strict=True)]
        return {"images": self.reloc.to_input(frames, names)}
