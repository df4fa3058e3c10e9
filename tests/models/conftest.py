"""Tiny models for fast tests: width 0.125 (64 trunk channels) on 64x64 / 64x96 clips."""

from __future__ import annotations

import pytest
import torch

from geoloc.models import build_model

TINY = {"backbone": "resnet18", "width": 0.125, "weights": "random"}


@pytest.fixture
def tiny_lsg():
    torch.manual_seed(0)
    return build_model("lsg", **TINY)


def make_clip(B: int = 2, N: int = 3, H: int = 64, W: int = 64, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(B, N, 3, H, W, generator=g)
