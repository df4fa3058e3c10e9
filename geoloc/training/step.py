"""One optimizer step (:func:`train_step`) and what it changes (:class:`Learner`).

Conventions: the network and the loss run as one module (:class:`ModelAndLoss`), so that
DistributedDataParallel synchronizes the learnable ``beta``/``gamma`` too. The loss is averaged
over processes before it is checked, so every process stops at the same step; a NaN or
infinite loss raises :class:`NonFiniteLossError` before ``backward``, so nothing is updated.

Mixed precision (``train.precision``): the network's forward pass runs under ``torch.autocast``
in bfloat16 or float16; its pose heads, the pose algebra and the loss run in float32 with
autocast off (:class:`ModelAndLoss`), and the optimizer updates float32 weights. float16 scales
the loss with a :class:`torch.amp.GradScaler` whose state is saved in the checkpoint
(``scaler``), so a resumed fp16 run continues exactly; a step whose scaled gradients overflow
is skipped by the scaler, as ``GradScaler`` does. A clip transform that runs on the device
(``transform``: random crop, colour jitter and mean subtraction of frames read from the frame
cache, :class:`geoloc.data.BatchTransform`) is applied to the batch before the forward pass.

Which function to use: :func:`train_step` for a batch; :meth:`Learner.state_dict` /
:meth:`Learner.restore` for the checkpoint entries ``model``, ``loss``, ``optimizer`` (and
``scaler`` for fp16); :meth:`Learner.all_finite` before a save; :func:`autocast` for a forward
pass at a configured precision elsewhere (benchmarks, inference).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pypose as pp
import torch
from torch import nn

from geoloc.runtime.checkpoint import CheckpointError, load_state
from geoloc.training.distributed import Dist
from geoloc.training.state import TrainState

__all__ = [
    "PRECISIONS",
    "Learner",
    "ModelAndLoss",
    "NonFiniteLossError",
    "StepOutput",
    "autocast",
    "compile_network",
    "grad_scaler",
    "train_step",
]

#: ``train.precision`` -> the autocast dtype (``None``: float32, no autocast)
PRECISIONS: dict[str, torch.dtype | None] = {
    "fp32": None,
    "bf16": torch.bfloat16,
    "fp16": torch.float16,
}


def autocast(device: torch.device, precision: str) -> contextlib.AbstractContextManager[Any]:
    """The autocast context of ``precision`` on ``device`` (a no-op for ``"fp32"``)."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision: expected one of {', '.join(PRECISIONS)}, got {precision!r}")
    dtype = PRECISIONS[precision]
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=dtype)


def compile_network(net: nn.Module) -> nn.Module:
    """``torch.compile`` the network's tensor computation (``forward_logq``) in place.

    Only that part: the pose algebra after it runs on pypose LieTensors, a tensor subclass
    that torch.compile's autograd tracing rejects (``aten.detach`` dispatch fails).
    """
    forward = getattr(net, "forward_logq")  # noqa: B009 (every geoloc network has one)
    setattr(net, "forward_logq", torch.compile(forward))  # noqa: B010
    return net


def grad_scaler(device: torch.device, precision: str) -> torch.amp.GradScaler | None:
    """A gradient scaler for ``"fp16"`` (float16 gradients underflow without one), else None."""
    return torch.amp.GradScaler(device.type) if precision == "fp16" else None


class NonFiniteLossError(RuntimeError):
    """The loss (or a weight) became NaN or infinite; training stopped without saving."""


class ModelAndLoss(nn.Module):
    """Model and loss in one module, so that DDP synchronizes the loss weights too."""

    def __init__(self, model: nn.Module, loss: nn.Module) -> None:
        super().__init__()
        self.model = model
        self.loss = loss

    def forward(
        self, images: torch.Tensor, poses: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        out = self.model(images)
        with torch.autocast(images.device.type, enabled=False):
            terms = self.loss(out, pp.SE3(poses))
        return terms.total, terms.parts


@dataclass
class Learner:
    """What training changes: network, loss weights, optimizer; ``module`` runs the first two.

    ``module`` is :class:`ModelAndLoss` of ``net`` and ``loss``, wrapped in DDP under torchrun
    (``net``'s tensor part compiled with ``train.compile``, :func:`compile_network`); ``precision`` is ``train.precision``; ``scaler`` the
    fp16 gradient scaler (:func:`grad_scaler`), ``None`` otherwise.
    """

    net: nn.Module
    loss: nn.Module
    optimizer: torch.optim.Optimizer
    module: nn.Module
    dist: Dist
    freeze_bn: bool
    precision: str = "fp32"
    scaler: torch.amp.GradScaler | None = None

    def train_mode(self) -> None:
        """Training mode, but frozen BatchNorm layers keep using their running statistics."""
        self.net.train()
        if self.freeze_bn:
            for mod in self.net.modules():
                if isinstance(mod, nn.modules.batchnorm._BatchNorm):
                    mod.eval()

    def all_finite(self) -> bool:
        return all(
            bool(torch.isfinite(p).all()) for m in (self.net, self.loss) for p in m.parameters()
        )

    def state_dict(self) -> dict[str, Any]:
        """The checkpoint entries ``model``, ``loss``, ``optimizer`` and, for fp16, ``scaler``."""
        state = {
            "model": self.net.state_dict(),
            "loss": self.loss.state_dict(),
            "optimizer": self.optimizer.state_dict(),
        }
        if self.scaler is not None:
            state["scaler"] = self.scaler.state_dict()
        return state

    def restore(self, ckpt: dict[str, Any], path: Path) -> None:
        """Load what :meth:`state_dict` saved; ``CheckpointError`` naming what does not fit."""
        load_state(self.net, ckpt["model"], "model", path)
        load_state(self.loss, ckpt["loss"], "loss weights", path)
        try:
            self.optimizer.load_state_dict(ckpt["optimizer"])
        except (ValueError, KeyError) as err:
            raise CheckpointError(f"checkpoint {path}: optimizer state: {err}") from err
        if self.scaler is not None:
            if "scaler" not in ckpt:
                raise CheckpointError(
                    f"checkpoint {path}: no gradient scaler state (scaler) for an fp16 run"
                )
            self.scaler.load_state_dict(ckpt["scaler"])


@dataclass(frozen=True)
class StepOutput:
    """What a step reports: the loss averaged over processes, this process's loss terms
    (detached), the learning rate it used and the frames it trained on over all processes."""

    loss: float
    parts: dict[str, torch.Tensor]
    lr: float
    frames: int


def train_step(
    learner: Learner,
    sample: dict[str, torch.Tensor],
    lr: float,
    state: TrainState,
    transform: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> StepOutput:
    """Forward, loss, backward and an optimizer step at rate ``lr`` on one batch of clips.

    ``transform`` maps the batch's images on the device before the forward pass (frames from
    the frame cache arrive as uint8 and are augmented there). ``state`` is read only, to name
    the step and the last good checkpoint in an error.
    """
    device = learner.dist.device
    learner.train_mode()
    images = sample["images"].to(device, non_blocking=True)
    poses = sample["poses"].to(device, non_blocking=True)
    if transform is not None:
        images = transform(images)
    with autocast(device, learner.precision):
        total, parts = learner.module(images, poses)
    loss = float(learner.dist.mean(total.detach()))
    if not math.isfinite(loss):
        raise _non_finite_loss(loss, parts, state)
    learner.optimizer.zero_grad(set_to_none=True)
    for group in learner.optimizer.param_groups:
        group["lr"] = lr
    if learner.scaler is None:
        total.backward()
        learner.optimizer.step()
    else:
        learner.scaler.scale(total).backward()
        learner.scaler.step(learner.optimizer)
        learner.scaler.update()
    return StepOutput(
        loss=loss,
        parts={k: v.detach() for k, v in parts.items()},
        lr=lr,
        frames=images.shape[0] * images.shape[1] * learner.dist.world_size,
    )


def _non_finite_loss(
    loss: float, parts: dict[str, torch.Tensor], state: TrainState
) -> NonFiniteLossError:
    where = (
        f"last good checkpoint: {state.last_good}" if state.last_good else "no checkpoint was saved"
    )
    named = ", ".join(f"{k}={float(v.detach()):.4g}" for k, v in parts.items())
    return NonFiniteLossError(
        f"step {state.step + 1}: the loss is {loss} ({named}); training stopped, nothing saved "
        f"for this step; {where}"
    )
