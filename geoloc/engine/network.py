"""The network a config describes: ``model_from_config(cfg.model, weights)``."""

from __future__ import annotations

import warnings

from torch import nn

from geoloc.engine.config import ModelConfig
from geoloc.models import build_model

__all__ = ["model_from_config"]


def model_from_config(m: ModelConfig, weights: str | None) -> nn.Module:
    """Build ``m``'s network with ``weights`` (``"random"`` when a checkpoint will fill it).

    A run from scratch is a choice made in the config, so the random-start warning is muted.
    """
    options = dict(m.options)
    if m.name == "lsg":  # the baselines have no content augmentation to switch
        options["content_augmentation"] = m.switches.content_augmentation
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*starts from random weights.*")
        return build_model(m.name, backbone=m.backbone, width=m.width, weights=weights, **options)
