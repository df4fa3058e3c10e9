"""The baselines: PoseNet (as MapNet's authors re-implemented it) and MapNet.

Conventions: the trunk (ResNet34 by default, see :mod:`geoloc.models.backbone`) -> global
average pool -> ``FC 2048 -> ReLU -> dropout (0.5) -> FC 3 (t) + FC 3 (log q)``, applied to
every frame of a clip ``(B, N, 3, H, W)`` independently (the trunk runs once over all
``B * N`` frames). ``uncertainty=True`` adds the head's log-scales ``[s_t, s_r]`` per frame
(:class:`geoloc.models.heads.PoseHead`). The learned loss weights of MapNet's PoseNet are the engine's
``PoseDistance``, not part of this network. MapNet is the same network; what makes it MapNet
is training on clips with a relative-pose loss term, which the engine adds.

Which to use: :func:`geoloc.models.build_model` ``("posenet")`` / ``("mapnet")``, or these classes.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from geoloc.models.backbone import WeightsSpec, build_trunk, scaled_channels
from geoloc.models.heads import PoseHead, global_pool
from geoloc.models.init import msra_init_
from geoloc.models.inputs import check_clip
from geoloc.models.output import PoseOutput, make_output

__all__ = ["MapNet", "PoseNet"]


class PoseNet(nn.Module):
    """A global pose for every frame of a clip, each from its own image."""

    name = "posenet"

    def __init__(
        self,
        *,
        backbone: str = "resnet34",
        width: float = 1.0,
        weights: WeightsSpec = None,
        fc_hidden: int = 2048,
        dropout: float = 0.5,
        uncertainty: bool = False,
    ) -> None:
        super().__init__()
        self.trunk = build_trunk(backbone, width, weights)
        self.head = msra_init_(
            PoseHead(
                self.trunk.out_channels, scaled_channels(fc_hidden, width), dropout, uncertainty
            )
        )
        self.uncertainty = uncertainty
        if uncertainty:
            self.init_log_scales(0.0, -3.0)
        self._config: dict[str, Any] = {
            "backbone": backbone,
            "width": width,
            "fc_hidden": fc_hidden,
            "dropout": dropout,
            **({"uncertainty": True} if uncertainty else {}),
        }

    def init_log_scales(self, s_t: float, s_r: float) -> None:
        """Start the predicted log-scales at ``(s_t, s_r)`` (the loss's initial beta, gamma)."""
        self.head.init_log_scales(s_t, s_r)

    def build_config(self) -> dict[str, Any]:
        """Keyword arguments of :func:`geoloc.models.build_model` that rebuild this network."""
        return {"name": self.name, **self._config}

    def parameter_counts(self) -> dict[str, int]:
        """Number of parameters of the trunk and of the head."""
        return {n: sum(p.numel() for p in c.parameters()) for n, c in self.named_children()}

    def forward(self, clip: torch.Tensor, return_attention: bool = False) -> PoseOutput:
        """Poses of a clip ``(B, N, 3, H, W)``; ``relative_*`` are ``None``."""
        if return_attention:
            raise ValueError(f"return_attention=True: {self.name} has no content attention")
        return make_output(self.forward_logq(clip))

    def forward_logq(self, clip: torch.Tensor) -> torch.Tensor:
        """The raw head output ``(B, N, 6)`` (``(B, N, 8)`` with the log-scales)."""
        B, N = check_clip(clip, min_frames=1)
        features = self.trunk(clip.flatten(0, 1))
        return self.head(global_pool(features)).unflatten(0, (B, N))


class MapNet(PoseNet):
    """PoseNet's network under MapNet's name; the engine trains it with relative-pose terms."""

    name = "mapnet"
