"""``build_model``: one entry point from a configuration to a network.

Conventions: ``name`` is a key of :data:`MODELS` (``"posenet"``, ``"mapnet"``, ``"lsg"``); any
further keyword is a constructor argument of the class (:class:`SeqRelocNet` or
:class:`PoseNet`), such as ``content_augmentation=False`` for the paper's "basic" network.
``build_model(**model.build_config(), weights="random")`` rebuilds a network to load a
checkpoint into.
"""

from __future__ import annotations

import inspect
from typing import Any

from geoloc.models.backbone import WeightsSpec
from geoloc.models.posenet import MapNet, PoseNet
from geoloc.models.seqreloc import SeqRelocNet

__all__ = ["MODELS", "build_model"]

MODELS: dict[str, type[SeqRelocNet] | type[PoseNet]] = {
    cls.name: cls for cls in (PoseNet, MapNet, SeqRelocNet)
}


def build_model(
    name: str,
    *,
    backbone: str = "resnet34",
    width: float = 1.0,
    weights: WeightsSpec = None,
    **kw: Any,
) -> SeqRelocNet | PoseNet:
    """The network ``name`` (see the module docstring for the arguments)."""
    if name not in MODELS:
        raise ValueError(f"model: expected one of {list(MODELS)}, got {name!r}")
    cls = MODELS[name]
    allowed = set(inspect.signature(cls.__init__).parameters) - {"self"}
    unknown = sorted(set(kw) - allowed)
    if unknown:
        raise ValueError(
            f"build_model({name!r}): unknown option(s) {unknown}; accepted: {sorted(allowed)}"
        )
    return cls(backbone=backbone, width=width, weights=weights, **kw)
