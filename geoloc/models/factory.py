"""``build_model``: one entry point from a configuration to a network.

Conventions: ``name`` is ``"posenet"``, ``"mapnet"`` or ``"lsg"``; ``variant`` (``"basic"``,
``"content"``, ``"full"``) applies to ``"lsg"`` only: ``"basic"`` switches content
augmentation off, ``"content"`` and ``"full"`` build the same network (joint loss and PGO
are the engine's). ``posenet`` / ``mapnet`` take ``variant="full"`` only. Any further keyword
is a constructor argument of the class (:class:`SeqRelocNet` or :class:`PoseNet`).
``build_model(**model.build_config(), weights="random")`` rebuilds a network to load a
checkpoint into.
"""

from __future__ import annotations

import inspect
from typing import Any

from torch import nn

from geoloc.models.backbone import WeightsSpec
from geoloc.models.posenet import MapNet, PoseNet
from geoloc.models.seqreloc import SeqRelocNet

__all__ = ["MODELS", "VARIANTS", "build_model"]

MODELS: dict[str, type[nn.Module]] = {"posenet": PoseNet, "mapnet": MapNet, "lsg": SeqRelocNet}
VARIANTS = ("basic", "content", "full")


def build_model(
    name: str,
    *,
    variant: str = "full",
    backbone: str = "resnet34",
    width: float = 1.0,
    weights: WeightsSpec = None,
    **kw: Any,
) -> SeqRelocNet | PoseNet:
    """The network ``name`` (see the module docstring for the arguments)."""
    if name not in MODELS:
        raise ValueError(f"model: expected one of {sorted(MODELS)}, got {name!r}")
    if variant not in VARIANTS:
        raise ValueError(f"variant: expected one of {list(VARIANTS)}, got {variant!r}")
    cls = MODELS[name]
    allowed = set(inspect.signature(cls.__init__).parameters) - {"self", "content_augmentation"}
    unknown = sorted(set(kw) - allowed)
    if unknown:
        raise ValueError(
            f"build_model({name!r}): unknown option(s) {unknown}; accepted: {sorted(allowed)}"
        )
    if name == "lsg":
        model = SeqRelocNet(
            backbone=backbone,
            width=width,
            weights=weights,
            content_augmentation=variant != "basic",
            **kw,
        )
        model.variant = variant
        return model
    if variant != "full":
        raise ValueError(
            f"variant={variant!r} applies to model 'lsg' only; {name} has no variants (use 'full')"
        )
    return cls(backbone=backbone, width=width, weights=weights, **kw)
