"""MSRA (Kaiming) initialization for every layer that does not come from ImageNet weights.

Convolutions: ``kaiming_normal_`` with ``mode="fan_out"`` and the ReLU gain (as torchvision
initializes its ResNets); linear layers: ``kaiming_normal_`` with ``mode="fan_in"``; biases
zero; BatchNorm weight one, bias zero. Use :func:`msra_init_` on a module tree.
"""

from __future__ import annotations

from typing import TypeVar

from torch import nn

__all__ = ["msra_init_"]

M = TypeVar("M", bound=nn.Module)


def msra_init_(module: M) -> M:
    """Re-initialize every conv, linear and BatchNorm layer inside ``module`` in place."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.Linear):
            nn.init.kaiming_normal_(m.weight, mode="fan_in", nonlinearity="relu")
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)
    return module
