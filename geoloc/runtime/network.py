"""The network a config describes: ``model_from_config(cfg.model, weights)``; with
``model.uncertainty``, :func:`init_log_scales` starts its predicted log-scales for training."""

from __future__ import annotations

import warnings
from typing import cast

from torch import nn

from geoloc.models import PoseNet, SeqRelocNet, build_model
from geoloc.runtime.config import ModelConfig

__all__ = ["init_log_scales", "model_from_config"]


def model_from_config(m: ModelConfig, weights: str | None) -> nn.Module:
    """Build ``m``'s network with ``weights`` (``"random"`` when a checkpoint will fill it).

    A run from scratch is a choice made in the config, so the random-start warning is muted.
    """
    options = dict(m.options)
    if m.name == "lsg":  # the baselines have no content augmentation to switch
        options["content_augmentation"] = m.switches.content_augmentation
    if m.uncertainty:
        options["uncertainty"] = True
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*starts from random weights.*")
        return build_model(m.name, backbone=m.backbone, width=m.width, weights=weights, **options)


def init_log_scales(model: nn.Module, s_t: float, s_r: float) -> None:
    """Start the per-frame log-scales of a ``model.uncertainty`` network at ``(s_t, s_r)``."""
    cast(PoseNet | SeqRelocNet, model).init_log_scales(s_t, s_r)
