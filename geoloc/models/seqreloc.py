"""SeqRelocNet: the paper's network (Sec. 3): shared trunk, VO branch, content augmentation,
global-pose estimator.

Conventions (docs/model.md gives the reasons for each choice):

- ``forward(clip)``: clip ``(B, N, 3, H, W)``, ``N >= 2``, ``H`` and ``W`` multiples of 32.
  The trunk runs once over all ``B * N`` frames as one batch.
- VO: the raw features of frames ``i`` and ``i+1`` are concatenated (``2C`` channels), fused
  by a stage of BasicBlocks (``2C -> C``, no pooling, no stride; as many blocks as the
  trunk's last stage: 3 for ResNet34), run through a ConvLSTM (hidden ``C``, zero initial
  state); its output ``h_i`` -> GAP -> head gives ``T_{i,i+1} = P_i^-1 P_{i+1}``, ``N - 1``
  of them.
- Content augmentation (``content_augmentation=True``): every frame attends to all ``N - 1``
  hidden states of its clip (eq. 2, :class:`~geoloc.models.attention.ContentAugmentation`);
  ``memory="hidden"`` takes ``H_i = h_i`` (the ConvLSTM output), ``"cell"`` its cell state.
  ``fusion`` says what the estimator sees: ``"augmented"`` ``X'_t`` (eq. 2 as written),
  ``"residual"`` ``X_t + X'_t``, ``"concat"`` ``[X_t, X'_t]`` (``2C`` channels).
  ``content_augmentation=False`` is the paper's "basic" ablation: the estimator sees ``X_t``.
- Estimator: two 3x3 conv-BN-ReLU (``C`` channels) -> GAP -> head -> ``[t, log q]`` per frame.
- Heads: ``FC (2048 * width) -> ReLU -> dropout -> FC 3 + FC 3``; ``uncertainty=True`` adds an
  FC 2 of log-scales ``[s_t, s_r]`` to both the global and the VO head (raw outputs of 8).
- Initialization: trunk from ``weights`` (see :mod:`geoloc.models.backbone`), everything else
  MSRA (:func:`geoloc.models.init.msra_init_`).

Which to use: :func:`geoloc.models.build_model` ``("lsg", ...)``, or this class.
"""

from __future__ import annotations

from typing import Any, Literal

import torch
from torch import nn

from geoloc.models.attention import ContentAugmentation, SpatialNorm, TemporalNorm
from geoloc.models.backbone import (
    BACKBONES,
    WeightsSpec,
    build_trunk,
    resnet_stage,
    scaled_channels,
)
from geoloc.models.convlstm import ConvLSTM
from geoloc.models.heads import EstimatorConvs, PoseHead, global_pool
from geoloc.models.init import msra_init_
from geoloc.models.inputs import check_clip
from geoloc.models.output import AttentionWeights, PoseOutput, make_output

__all__ = ["Fusion", "Memory", "SeqRelocNet"]

Fusion = Literal["augmented", "residual", "concat"]
Memory = Literal["hidden", "cell"]


class SeqRelocNet(nn.Module):
    """Global poses of every frame and relative poses between consecutive frames of a clip."""

    name = "lsg"

    def __init__(
        self,
        *,
        backbone: str = "resnet34",
        width: float = 1.0,
        weights: WeightsSpec = None,
        content_augmentation: bool = True,
        fusion: Fusion = "augmented",
        memory: Memory = "hidden",
        temporal_norm: TemporalNorm = "softmax",
        spatial_norm: SpatialNorm = "cosine",
        temperature: float = 1.0,
        lstm_kernel: int = 3,
        vo_blocks: int | None = None,
        fc_hidden: int = 2048,
        dropout: float = 0.0,
        uncertainty: bool = False,
    ) -> None:
        super().__init__()
        if fusion not in ("augmented", "residual", "concat"):
            raise ValueError(
                f"fusion: expected 'augmented', 'residual' or 'concat', got {fusion!r}"
            )
        if memory not in ("hidden", "cell"):
            raise ValueError(f"memory: expected 'hidden' or 'cell', got {memory!r}")
        self.trunk = build_trunk(backbone, width, weights)
        c = self.trunk.out_channels
        hidden = scaled_channels(fc_hidden, width)
        blocks = BACKBONES[backbone][-1] if vo_blocks is None else vo_blocks
        self.vo_fusion = resnet_stage(2 * c, c, blocks)
        self.convlstm = ConvLSTM(c, c, lstm_kernel)
        self.vo_head = PoseHead(c, hidden, dropout, uncertainty)
        self.attention = (
            ContentAugmentation(temporal_norm, spatial_norm, temperature)
            if content_augmentation
            else None
        )
        concat = content_augmentation and fusion == "concat"
        self.estimator = EstimatorConvs(2 * c if concat else c, c)
        self.global_head = PoseHead(c, hidden, dropout, uncertainty)
        for part in (self.vo_fusion, self.convlstm, self.vo_head, self.estimator, self.global_head):
            msra_init_(part)
        self.uncertainty = uncertainty
        if uncertainty:
            self.init_log_scales(-3.0, 0.0)
        self.fusion = fusion
        self.memory = memory
        self._config: dict[str, Any] = {
            "backbone": backbone,
            "width": width,
            "content_augmentation": content_augmentation,
            "fusion": fusion,
            "memory": memory,
            "temporal_norm": temporal_norm,
            "spatial_norm": spatial_norm,
            "temperature": temperature,
            "lstm_kernel": lstm_kernel,
            "vo_blocks": blocks,
            "fc_hidden": fc_hidden,
            "dropout": dropout,
            **({"uncertainty": True} if uncertainty else {}),
        }

    def init_log_scales(self, s_t: float, s_r: float) -> None:
        """Start the global and VO heads' log-scales at ``(s_t, s_r)`` (the loss's beta, gamma)."""
        self.global_head.init_log_scales(s_t, s_r)
        self.vo_head.init_log_scales(s_t, s_r)

    def build_config(self) -> dict[str, Any]:
        """Keyword arguments of :func:`geoloc.models.build_model` that rebuild this network."""
        return {"name": self.name, **self._config}

    def parameter_counts(self) -> dict[str, int]:
        """Number of parameters of each component (trunk, vo_fusion, convlstm, ...)."""
        return {
            name: sum(p.numel() for p in child.parameters())
            for name, child in self.named_children()
            if any(True for _ in child.parameters())
        }

    def forward(self, clip: torch.Tensor, return_attention: bool = False) -> PoseOutput:
        """Poses of a clip ``(B, N, 3, H, W)``; ``return_attention`` adds eq. (2)'s weights."""
        if return_attention and self.attention is None:
            raise ValueError(
                "return_attention=True: built with content_augmentation=False (the basic "
                "variant), this network has no content attention"
            )
        global_logq, relative_logq, weights = self.forward_logq(clip)
        return make_output(global_logq, relative_logq, weights if return_attention else None)

    def forward_logq(
        self, clip: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, AttentionWeights | None]:
        """The raw head outputs ``(B, N, 6)``, ``(B, N-1, 6)`` (8 values each with the
        log-scales) and the attention (or ``None``)."""
        B, N = check_clip(clip, min_frames=2)
        x = self.encode(clip.flatten(0, 1)).unflatten(0, (B, N))  # (B, N, C, h, w)
        fused = self.fuse_pair(x[:, :-1].flatten(0, 1), x[:, 1:].flatten(0, 1))
        outputs, cells = self.convlstm(fused.unflatten(0, (B, N - 1)))
        global_logq, weights = self.global_logq(x, outputs, cells)
        return global_logq, self.vo_logq(outputs), weights

    # The parts of forward_logq, for running a stream one frame at a time (geoloc.localize):
    # each frame is encoded once and each consecutive pair fused once.

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """Trunk features of frames: ``(B, 3, H, W) -> (B, C, h, w)``."""
        return self.trunk(images)

    def fuse_pair(self, first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
        """The VO fusion of two frames' features, ``(B, C, h, w)`` each -> ``(B, C, h, w)``; its
        ConvLSTM steps are ``convlstm.step(convlstm.input_gates(fused), state)``."""
        return self.vo_fusion(torch.cat([first, second], dim=1))

    def vo_logq(self, hidden: torch.Tensor) -> torch.Tensor:
        """``[t, log q]`` of ``T_{i,i+1}`` from ConvLSTM outputs ``(..., C, h, w) -> (..., 6)``."""
        return self.vo_head(global_pool(hidden))

    def global_logq(
        self, features: torch.Tensor, outputs: torch.Tensor, cells: torch.Tensor
    ) -> tuple[torch.Tensor, AttentionWeights | None]:
        """Global ``[t, log q]`` ``(B, K, 6)`` of ``K`` frames from their trunk features
        ``(B, K, C, h, w)``, each attending to the ``M`` ConvLSTM outputs and cell states
        ``(B, M, C, h, w)`` of its clip (unused without content augmentation)."""
        B, K = features.shape[:2]
        weights = None
        if self.attention is None:
            fused = features
        else:
            memory = outputs if self.memory == "hidden" else cells
            augmented, weights = self.attention(features, memory)
            if self.fusion == "augmented":
                fused = augmented
            elif self.fusion == "residual":
                fused = features + augmented
            else:
                fused = torch.cat([features, augmented], dim=2)
        g = self.estimator(fused.flatten(0, 1))
        return self.global_head(global_pool(g)).unflatten(0, (B, K)), weights
