"""Causal localization, frame by frame: ``session = relocalizer.stream()``, ``session.push(frame)``.

The pose of a frame uses that frame and earlier ones only, and is final when ``push`` returns.

Semantics. Frames are numbered ``n = 0, 1, ...`` as they are localized (a frame that fails, an
unreadable image say, is returned with ``pose=None`` and its ``error`` and takes no part in
later poses). With the model's clip length ``N`` and skip ``k`` (``data.steps``,
``data.skip``), frame ``n``'s *chain* is ``n mod k, ..., n - 2k, n - k, n``, as evaluation splits
a sequence into ``k`` interleaved subsequences, and its *window* is the last
``min(N, len(chain))`` frames of the chain: the clip that ends at ``n``. SeqRelocNet:

- ``mode="window"``: frame ``n``'s pose is the network's output for the last frame of that
  clip, exactly ``model(window)`` on the same transformed frames (up to float rounding). The
  ConvLSTM is re-run from a zero state over the window's pairs for every frame.
- ``mode="carried"`` (the default): the ConvLSTM state is carried along the chain, one step
  per frame, ``(h_n, c_n) = step(fuse(x_{n-k}, x_n), (h_{n-k}, c_{n-k}))`` from a zero state at
  the chain's first pair: the ConvLSTM's outputs are those of one offline pass over the whole
  chain so far. The relative pose of the pair ending at ``n`` is the VO head of ``h_n``; the
  global pose is the estimator on ``x_n`` after content augmentation over the window's
  hidden states ``h`` (the last ``N - 1`` of the chain), as within a training clip. Without
  content augmentation (the basic variant) that is ``model(chain)``'s last pose.
- A window of one frame (the chain's first frame: the first ``k`` frames of a stream) is
  predicted as the clip ``(frame, frame)``, a camera at rest. Frames whose window is shorter
  than ``N`` say ``partial=True``.
- ``pgo=True``: fixed-lag PGO, eq. (4) over the window's frames, with their streamed poses
  (before PGO) as priors and their streamed relative poses (each computed when the later
  frame of its pair came) as the fixed edges; the frame gets the optimized pose of its node.
  Earlier frames' poses are not revised.

PoseNet and MapNet predict each frame from itself: the pose is ``model(frame)``.

With a scene map (:meth:`geoloc.Relocalizer.from_checkpoint` ``map=``) the frame's pose (after
fixed-lag PGO when it runs) is then refined against the map as the frame arrives; with
``map_fusion`` the refined poses of the window's frames (each as it was when its frame came;
else the pose before refinement) and the streamed VO edges between them go into one
:func:`geoloc.mapping.fuse_sequence` graph, and the frame gets its node's pose. Only the
window's past frames take part, so the stream stays causal.

A model trained with ``model.uncertainty`` gives each frame the scales of its network pose
(before PGO) in metres and degrees; fixed-lag PGO then weighs the window as offline PGO does
(:func:`geoloc.runtime.predict.refine_with_pgo`, from the window's predicted log-scales).

Cost and memory: each frame goes through the trunk once, each pair through the VO fusion and
the input half of the ConvLSTM's gates once. ``"carried"`` adds one hidden-state convolution
per frame, ``"window"`` ``N - 2``. The session keeps the last ``(N - 1) k`` frames' features
and ConvLSTM states in a bounded deque; nothing grows with the stream.

Which to use: :meth:`geoloc.Relocalizer.stream` returns a :class:`StreamSession`.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, cast

import pypose as pp
import torch

from geoloc.geometry import logq_to_pose
from geoloc.io import StampUnit
from geoloc.localize.stamps import Stamp, StampOrder
from geoloc.localize.trajectory import FramePose, frame_label, map_fields
from geoloc.mapping import FrameRefinement, fuse_sequence
from geoloc.models.heads import split_log_scales
from geoloc.runtime.predict import ClipPredictions
from geoloc.runtime.sequence_pgo import metric_chains

if TYPE_CHECKING:
    from geoloc.localize.relocalizer import Frame, Relocalizer
    from geoloc.models import PoseNet, SeqRelocNet

__all__ = ["MODES", "StreamMode", "StreamSession"]

StreamMode = Literal["carried", "window"]
MODES: tuple[str, ...] = ("carried", "window")


@dataclass
class _Past:
    """What a frame leaves for later ones (SeqRelocNet)."""

    features: torch.Tensor  # trunk output (1, C, h, w)
    gates: torch.Tensor | None  # "window": input gates of the pair ending here
    state: tuple[torch.Tensor, torch.Tensor] | None  # "carried": (h, c) after that pair
    raw: torch.Tensor  # global pose (7,) float64, network frame, before PGO
    relative: torch.Tensor | None  # the pair's relative pose (7,) float64
    scale: torch.Tensor | None  # log-scales (2,) of raw (model.uncertainty), else None
    relative_scale: torch.Tensor | None  # log-scales (2,) of relative
    # with a map: the frame's pose before refinement (metres) and its refinement
    prior: pp.LieTensor | None = None
    refinement: FrameRefinement | None = None


@dataclass
class _Step:
    """One frame's outcome: ``(raw pose, window frames, pose, PGO status, log-scales of the raw
    pose or None)`` and what it leaves for later frames (SeqRelocNet), all float64 SE3 storage."""

    raw: torch.Tensor
    window: int
    pose: torch.Tensor
    status: str
    log_scale: torch.Tensor | None
    past: _Past | None

    def finite(self) -> bool:
        """Whether everything the frame gives, and leaves for later frames, is finite."""
        parts = [self.raw, self.pose]
        if self.past is not None and self.past.relative is not None:
            parts.append(self.past.relative)
        if self.past is not None:
            parts += [self.past.features, *(self.past.state or ())]
        return all(bool(torch.isfinite(p).all()) for p in parts)


def _split(logq: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
    """A head's ``(6,)`` or ``(8,)`` output -> SE3 storage float64 and the log-scales (or None)."""
    v, s = split_log_scales(logq)
    return _pose(v), None if s is None else s.double()


def _pose(logq: torch.Tensor) -> torch.Tensor:
    """``[t, log q]`` -> SE3 storage, float64, as the offline path makes it (float32 first)."""
    return logq_to_pose(logq.float()).tensor().double()


def _stacked(scales: list[torch.Tensor | None]) -> torch.Tensor | None:
    """Log-scales of a window's poses ``(1, K, 2)``, or None when the model predicts none."""
    if any(s is None for s in scales):
        return None
    return torch.stack([s for s in scales if s is not None])[None]


class StreamSession:
    """A causal localization session (see the module doc for what each pose equals)."""

    def __init__(
        self,
        reloc: Relocalizer,
        *,
        mode: str = "carried",
        pgo: bool | None = None,
        map_fusion: bool | None = None,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode: expected one of {', '.join(MODES)}, got {mode!r}")
        if pgo and not reloc.has_vo:
            raise ValueError(
                f"pgo=True: model {reloc.config.model.name} predicts no relative poses; "
                "fixed-lag PGO needs them"
            )
        if pgo and reloc.pgo_weights is None:
            raise ValueError("pgo=True: the relocalizer has no PGO weights")
        fusion = reloc.map_fusion if map_fusion is None else bool(map_fusion)
        if fusion and reloc.refiner is None:
            raise ValueError("map_fusion=True: the relocalizer has no map (map=MAP)")
        if fusion and not reloc.has_vo:
            raise ValueError(
                f"map_fusion=True: model {reloc.config.model.name} predicts no relative poses "
                "to fuse the refined poses with"
            )
        self.map_fusion = fusion
        self.reloc = reloc
        self.mode = mode
        self.pgo = bool(pgo)
        self.frames = 0  # frames pushed, failed ones included
        self.localized = 0
        n, k = reloc.steps, reloc.skip
        self._past: deque[_Past] = deque(maxlen=max((n - 1) * k, 1))
        self._size: tuple[int, int] | None = None  # (width, height) of the network's input
        self._stamps = StampOrder()

    @property
    def stamp_unit(self) -> StampUnit:
        """``"frame"`` when the stamps are integers (the default), ``"us"`` for seconds."""
        return self._stamps.unit or "frame"

    def reset(self) -> None:
        """Forget the frames so far (a cut in the video): the next frame starts new chains."""
        self._past.clear()
        self._size = None

    def push(
        self, frame: Frame, stamp: Stamp | None = None, *, source: str | int | None = None
    ) -> FramePose:
        """Localize the next frame; ``stamp`` defaults to its index, ``source`` names it.

        ``stamp`` is an integer or float seconds, kept as given (:mod:`geoloc.localize.stamps`);
        stamps must increase, and a stamp that does not raises ``ValueError`` (the frame is
        not counted). A frame that cannot be used (unreadable, empty, of another size, of
        another type or range, non-finite pixels) comes back with ``pose=None`` and the reason
        in ``error``, and the session goes on as if it had not come.
        """
        started = time.perf_counter()
        index = self.frames
        label = source if source is not None else frame_label(frame, index)
        value, key = self._next_stamp(stamp, index)
        try:
            x = self.reloc.prepare(frame, label)
            size = self.reloc.input_size(x)
            if self._size is not None and size != self._size:
                raise ValueError(
                    f"frame {label}: {x.shape[2]}x{x.shape[1]} pixels resize to {size[0]}x"
                    f"{size[1]}, the stream's frames to {self._size[0]}x{self._size[1]}"
                )
        except ValueError as err:  # DatasetError (unreadable image files) is one
            return self._failed(value, key, label, str(err), started)
        with torch.inference_mode(), self.reloc.autocast():
            image = self.reloc.to_input([x]).to(self.reloc.device)
            if self.reloc.has_vo:
                step = self._sequence_step(image)
            else:
                single = cast("PoseNet", self.reloc.model)  # or MapNet, the same network
                raw, log_scale = _split(single.forward_logq(image[None])[0, 0])
                step = _Step(raw, 1, raw, "off", log_scale, None)
        if not step.finite():
            error = (
                f"frame {label}: the network's pose is NaN or infinite (checkpoint "
                f"{self.reloc.source}); the frame takes no part in later poses"
            )
            return self._failed(value, key, label, error, started)
        scale = (None, None) if step.log_scale is None else self.reloc.scales(step.log_scale)[0]
        pose = self.reloc.to_world(pp.SE3(step.pose))
        extra: dict[str, Any] = {}
        if self.reloc.refiner is not None:
            try:
                refinement = self.reloc.refine_frame(x, pose, scale, label)
            except ValueError as err:  # a frame of another aspect than the map's
                return self._failed(value, key, label, str(err), started)
            extra = map_fields(pose, refinement)
            if step.past is not None:
                step.past.prior, step.past.refinement = pose, refinement
            pose = refinement.pose
            if self.map_fusion and step.past is not None:
                pose = self._fuse(step.past)
        if step.past is not None:
            self._past.append(step.past)
        self._size = size
        self._stamps.accept(value, key)
        self.frames += 1
        self.localized += 1
        return FramePose(
            index=index,
            stamp=value,
            source=label,
            pose=pose,
            raw_pose=self.reloc.to_world(pp.SE3(step.raw)),
            latency_ms=1000 * (time.perf_counter() - started),
            window=step.window,
            partial=self.reloc.has_vo and step.window < self.reloc.steps,
            pgo=step.status,
            translation_scale_m=scale[0],
            rotation_scale_deg=scale[1],
            **extra,
        )

    def _chain(self) -> list[_Past]:
        """The earlier frames of the window that ends at the next frame, oldest first (frame
        ``t - jk`` sits at ``past[-jk]``)."""
        n, k, past = self.reloc.steps, self.reloc.skip, self._past
        return [past[-j * k] for j in range(n - 1, 0, -1) if j * k <= len(past)]

    def _fuse(self, entry: _Past) -> pp.LieTensor:
        """Fixed-lag fusion: :func:`geoloc.mapping.fuse_sequence` over the window's frames
        (the past ones as they were streamed, and ``entry``, the new frame): each frame's
        refined pose (else its pose before refinement) as its prior, the streamed VO edges
        between them; the new frame gets its node's pose. Earlier frames are not revised."""
        nodes = [*self._chain(), entry]
        assert all(p.prior is not None and p.refinement is not None for p in nodes)
        if len(nodes) < 2:
            assert entry.refinement is not None
            return entry.refinement.pose
        edges = [p.relative for p in nodes[1:]]
        assert all(e is not None for e in edges)
        raw = pp.SE3(torch.stack([p.raw for p in nodes]))
        chain = (
            torch.arange(len(nodes)),
            pp.SE3(torch.stack([e for e in edges if e is not None])),
        )
        fused = fuse_sequence(
            pp.SE3(torch.stack([p.prior.tensor() for p in nodes if p.prior is not None])),
            metric_chains([chain], raw, self.reloc.to_world),
            [p.refinement for p in nodes if p.refinement is not None],
            self.reloc.fusion_options,
        )
        return fused.poses[-1]

    def fail(
        self, error: str, stamp: Stamp | None = None, *, source: str | int | None = None
    ) -> FramePose:
        """Record the next frame as failed (``error`` says why) without localizing it: a frame
        the source could not give (a damaged video frame). It takes no part in later poses."""
        started = time.perf_counter()
        value, key = self._next_stamp(stamp, self.frames)
        return self._failed(value, key, self.frames if source is None else source, error, started)

    def _failed(
        self, value: Stamp, key: int, label: str | int, error: str, started: float
    ) -> FramePose:
        self._stamps.accept(value, key)
        index = self.frames
        self.frames += 1
        ms = 1000 * (time.perf_counter() - started)
        extra = {} if self.reloc.refiner is None else map_fields(None, None)
        return FramePose(index, value, label, None, latency_ms=ms, error=error, **extra)

    def _next_stamp(self, stamp: Stamp | None, index: int) -> tuple[Stamp, int]:
        if stamp is None and self._stamps.unit == "us":
            raise ValueError(
                f"frame {index}: no stamp, but the stream's stamps are seconds; give every "
                "frame its stamp"
            )
        return self._stamps.check(index if stamp is None else stamp)

    def _sequence_step(self, image: torch.Tensor) -> _Step:
        """SeqRelocNet on the next frame; what it leaves for later frames is in the step's
        ``past``, kept only when the step is finite."""
        net = cast("SeqRelocNet", self.reloc.model)
        lstm = net.convlstm
        x = net.encode(image)
        chain = self._chain()
        if not chain:
            gates = lstm.input_gates(net.fuse_pair(x, x))
            h, c = lstm.step(gates, None)
            logq, _ = net.global_logq(x[:, None], h[:, None], c[:, None])
            raw, scale = _split(logq[0, 0])
            status = "off" if not self.pgo else "skipped: one frame"
            return _Step(raw, 1, raw, status, scale, _Past(x, None, None, raw, None, scale, None))
        gates = lstm.input_gates(net.fuse_pair(chain[-1].features, x))
        if self.mode == "window":
            state = None
            outputs, cells = [], []
            for g in [*(p.gates for p in chain[1:]), gates]:
                assert g is not None
                state = lstm.step(g, state)
                outputs.append(state[0])
                cells.append(state[1])
            own: tuple[torch.Tensor | None, tuple[torch.Tensor, torch.Tensor] | None]
            own = (gates, None)
        else:
            state = lstm.step(gates, chain[-1].state)
            earlier = [p.state for p in chain[1:]]
            outputs = [*(s[0] for s in earlier if s is not None), state[0]]
            cells = [*(s[1] for s in earlier if s is not None), state[1]]
            own = (None, state)
        logq, _ = net.global_logq(x[:, None], torch.stack(outputs, 1), torch.stack(cells, 1))
        raw, scale = _split(logq[0, 0])
        relative, relative_scale = _split(net.vo_logq(outputs[-1])[0])
        entry = _Past(x, own[0], own[1], raw, relative, scale, relative_scale)
        window = len(chain) + 1
        if not self.pgo:
            return _Step(raw, window, raw, "off", scale, entry)
        if not (bool(torch.isfinite(raw).all()) and bool(torch.isfinite(relative).all())):
            return _Step(raw, window, raw, "skipped: non-finite pose", scale, entry)
        nodes = torch.stack([*(p.raw for p in chain), raw])
        edges = [
            (e, s)
            for e, s in [
                *((p.relative, p.relative_scale) for p in chain[1:]),
                (relative, relative_scale),
            ]
            if e is not None
        ]
        clip = ClipPredictions(
            global_poses=pp.SE3(nodes[None]),
            relative_poses=pp.SE3(torch.stack([e for e, _ in edges])[None]),
            global_log_scale=_stacked([*(p.scale for p in chain), scale]),
            relative_log_scale=_stacked([s for _, s in edges]),
        )
        refined, result = self.reloc.refine(clip)
        return _Step(raw, window, refined.tensor()[0, -1], result.status[0], scale, entry)
