"""The shared feature trunk: a ResNet without its average pool and FC, at any width.

Conventions:

- Input ``(B, 3, H, W)`` with ``H`` and ``W`` multiples of 32; output ``(B, C, H/32, W/32)``
  with ``C = 512 * width`` (``width=1``: torchvision's ResNet18/34 exactly, module names
  included, so torchvision state dicts load onto it).
- ``width`` scales every channel count (stem 64, stages 64/128/256/512) and is rounded to the
  nearest integer; ``width=0.25`` gives a 128-channel trunk. Blocks are torchvision's
  ``BasicBlock``.
- ``weights``: ``None`` (random MSRA initialization, with one :class:`RandomInitWarning`),
  ``"random"`` (the same, silently: for a model whose weights come from a checkpoint),
  ``"imagenet"`` (torchvision's ImageNet weights through its weights API: the file in the
  torch hub cache, ``$TORCH_HOME/hub/checkpoints/resnet34-b627a593.pth`` by default, else
  downloaded there once with torchvision's progress bar; offline, an error that names the
  URL and where to put the file) or a path to a state dict of the same architecture (an
  ``fc.*`` entry is ignored).

Which function to use: :func:`build_trunk` for the trunk, :func:`resnet_stage` for a stage of
BasicBlocks elsewhere (the VO ResBlock), :func:`scaled_channels` for a width-scaled count.
"""

from __future__ import annotations

import math
import os
import pickle
import warnings
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torchvision.models import ResNet18_Weights, ResNet34_Weights
from torchvision.models.resnet import BasicBlock

from geoloc.models.init import msra_init_

__all__ = [
    "BACKBONES",
    "RandomInitWarning",
    "ResNetTrunk",
    "WeightsSpec",
    "build_trunk",
    "imagenet_state_dict",
    "imagenet_weights_path",
    "resnet_stage",
    "scaled_channels",
]

#: blocks per stage of each supported backbone
BACKBONES: dict[str, tuple[int, int, int, int]] = {
    "resnet18": (2, 2, 2, 2),
    "resnet34": (3, 4, 6, 3),
}
_IMAGENET = {"resnet18": ResNet18_Weights.IMAGENET1K_V1, "resnet34": ResNet34_Weights.IMAGENET1K_V1}

WeightsSpec = str | os.PathLike | None


class RandomInitWarning(UserWarning):
    """The trunk starts from random weights because no pretrained weights were given."""


def scaled_channels(channels: int, width: float) -> int:
    """``round(channels * width)``, checked to be at least one."""
    if not (isinstance(width, int | float) and math.isfinite(width) and width > 0):
        raise ValueError(f"width: expected a positive finite number, got {width!r}")
    n = round(channels * width)
    if n < 1:
        raise ValueError(f"width={width} leaves {channels} channels with none; use width >= 1/64")
    return int(n)


def resnet_stage(in_channels: int, channels: int, blocks: int, stride: int = 1) -> nn.Sequential:
    """``blocks`` BasicBlocks from ``in_channels`` to ``channels``; a 1x1 projection when needed."""
    if blocks < 1:
        raise ValueError(f"blocks: expected at least 1, got {blocks}")
    downsample = None
    if stride != 1 or in_channels != channels:
        downsample = nn.Sequential(
            nn.Conv2d(in_channels, channels, 1, stride=stride, bias=False),
            nn.BatchNorm2d(channels),
        )
    layers = [BasicBlock(in_channels, channels, stride, downsample)]
    layers += [BasicBlock(channels, channels) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)


class ResNetTrunk(nn.Module):
    """ResNet stem and four stages, without average pool and FC (stride 32)."""

    # set by name in __init__, so that the state-dict keys are torchvision's
    layer1: nn.Sequential
    layer2: nn.Sequential
    layer3: nn.Sequential
    layer4: nn.Sequential

    def __init__(self, backbone: str = "resnet34", width: float = 1.0) -> None:
        super().__init__()
        if backbone not in BACKBONES:
            raise ValueError(f"backbone: expected one of {sorted(BACKBONES)}, got {backbone!r}")
        self.backbone = backbone
        self.width = width
        stem = scaled_channels(64, width)
        self.conv1 = nn.Conv2d(3, stem, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(stem)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        c_in = stem
        for k, (base, blocks) in enumerate(
            zip((64, 128, 256, 512), BACKBONES[backbone], strict=True), 1
        ):
            c = scaled_channels(base, width)
            setattr(self, f"layer{k}", resnet_stage(c_in, c, blocks, stride=1 if k == 1 else 2))
            c_in = c
        self.out_channels = c_in

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


def imagenet_weights_path(backbone: str) -> Path:
    """Where torchvision caches the ImageNet weights of ``backbone`` (the file may be absent)."""
    url = _IMAGENET[backbone].url
    return Path(torch.hub.get_dir()) / "checkpoints" / os.path.basename(url)


def imagenet_state_dict(backbone: str) -> dict[str, torch.Tensor]:
    """torchvision's ImageNet state dict of ``backbone``: cached, else downloaded once."""
    weights, path = _IMAGENET[backbone], imagenet_weights_path(backbone)
    try:
        state: dict[str, torch.Tensor] = weights.get_state_dict(
            progress=True, map_location="cpu", weights_only=True
        )
    except OSError as err:  # URLError (no network) and other I/O errors
        if path.is_file():
            raise ValueError(f"weights='imagenet': cannot read {path}: {err}") from err
        raise FileNotFoundError(
            f"weights='imagenet': {path} is not in the torch hub cache and could not be "
            f"downloaded ({getattr(err, 'reason', err)}); download {weights.url} on a machine "
            f"with network access and put it at {path} (the folder follows $TORCH_HOME), or "
            "pass the file's path as weights"
        ) from err
    except (RuntimeError, pickle.UnpicklingError, EOFError) as err:  # a truncated file
        raise ValueError(
            f"weights='imagenet': {path} cannot be read as a state dict ({err}); delete it to "
            "download it again"
        ) from err
    return state


def _read_state(path: Path, origin: str) -> Any:
    if not path.is_file():
        raise FileNotFoundError(f"weights: {origin} file {path} does not exist")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # a truncated or foreign file: say which one
        raise ValueError(f"weights: cannot read {path} as a torch state dict: {err}") from err


def _load_state(trunk: ResNetTrunk, state: Any, path: Path) -> None:
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise ValueError(f"weights: {path} holds a {type(state).__name__}, not a state dict")
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    own = trunk.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        raise ValueError(
            f"weights: {path} does not match a {trunk.backbone} trunk of width {trunk.width}: "
            f"{len(missing)} missing keys (e.g. {missing[:3]}), "
            f"{len(unexpected)} unexpected keys (e.g. {unexpected[:3]})"
        )
    for k, v in state.items():
        if tuple(v.shape) != tuple(own[k].shape):
            raise ValueError(
                f"weights: {path}: {k} has shape {tuple(v.shape)}, the trunk needs "
                f"{tuple(own[k].shape)} ({trunk.backbone}, width {trunk.width})"
            )
    trunk.load_state_dict(state)


def build_trunk(
    backbone: str = "resnet34", width: float = 1.0, weights: WeightsSpec = None
) -> ResNetTrunk:
    """The trunk, initialized as ``weights`` says (see the module docstring)."""
    trunk = msra_init_(ResNetTrunk(backbone, width))
    if weights is None:
        warnings.warn(
            f"{backbone} trunk (width {width}) starts from random weights: pass weights='imagenet' "
            "(torchvision's weights, cached or downloaded) or a state-dict path for the paper's "
            "ImageNet start, or weights='random' to silence this",
            RandomInitWarning,
            stacklevel=3,
        )
    elif weights == "random":
        pass
    elif weights == "imagenet":
        if width != 1.0:
            raise ValueError(f"weights='imagenet' needs width=1.0, got width={width}")
        _load_state(trunk, imagenet_state_dict(backbone), imagenet_weights_path(backbone))
    elif isinstance(weights, str | os.PathLike):
        _load_state(trunk, _read_state(Path(weights), "weights"), Path(weights))
    else:
        raise ValueError(
            f"weights: expected None, 'random', 'imagenet' or a path, got {type(weights).__name__}"
        )
    return trunk
