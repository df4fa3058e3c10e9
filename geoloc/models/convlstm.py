"""Convolutional LSTM (Shi et al. 2015) run over a whole clip: paper eq. (1).

Conventions:

- Input ``(B, T, C_in, h, w)``; the state starts at zero; returns the outputs ``h_t`` and the
  cell states ``c_t``, each ``(B, T, C, h, w)``.
- Gates ``i, f, o, g = split(W_x * x_t + b + W_h * h_{t-1})``; ``c_t = f c_{t-1} + i g`` with
  ``sigmoid`` for ``i, f, o`` and ``tanh`` for ``g``; ``h_t = o tanh(c_t)``. No peepholes.
- The convolution of ``[x_t, h_{t-1}]`` is split into an input part (with the bias) and a
  hidden part (no bias): the same parameters as one convolution over the concatenation,
  but the input part runs once over all ``T`` steps as one batch and the first step skips
  the hidden part (its ``h_0`` is zero).

Which class to use: :class:`ConvLSTM`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["ConvLSTM"]

# from this hidden width on, the CPU computes the gates one by one (see the module doc)
_GATEWISE_FROM = 512


class ConvLSTM(nn.Module):
    """A one-layer convolutional LSTM with ``kernel_size`` x ``kernel_size`` gates."""

    def __init__(self, in_channels: int, hidden_channels: int, kernel_size: int = 3) -> None:
        super().__init__()
        if kernel_size < 1 or kernel_size % 2 == 0:
            raise ValueError(f"kernel_size: expected an odd positive integer, got {kernel_size}")
        self.hidden_channels = hidden_channels
        pad = kernel_size // 2
        self.input_conv = nn.Conv2d(in_channels, 4 * hidden_channels, kernel_size, padding=pad)
        self.hidden_conv = nn.Conv2d(
            hidden_channels, 4 * hidden_channels, kernel_size, padding=pad, bias=False
        )

    def _gates(self, conv: nn.Conv2d, x: torch.Tensor) -> torch.Tensor:
        if x.device.type != "cpu" or self.hidden_channels < _GATEWISE_FROM:
            return conv(x)
        biases = [None] * 4 if conv.bias is None else conv.bias.chunk(4)
        return torch.cat(
            [
                F.conv2d(x, w, b, padding=conv.padding)
                for w, b in zip(conv.weight.chunk(4), biases, strict=True)
            ],
            dim=1,
        )

    def input_gates(self, x: torch.Tensor) -> torch.Tensor:
        """The input part of the gates, ``W_x * x + b``: ``(B, C_in, h, w) -> (B, 4C, h, w)``."""
        return self._gates(self.input_conv, x)

    def step(
        self, gates_x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One step from ``input_gates(x_t)`` and ``(h_{t-1}, c_{t-1})`` (``None``: zero state)."""
        C = self.hidden_channels
        g = gates_x if state is None else gates_x + self._gates(self.hidden_conv, state[0])
        # few, large elementwise ops: on a busy CPU each op costs a thread hand-off
        i, f, o = torch.sigmoid(g[:, : 3 * C]).chunk(3, dim=1)
        u = torch.tanh(g[:, 3 * C :])
        c = i * u if state is None else torch.addcmul(f * state[1], i, u)
        return o * torch.tanh(c), c

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if x.dim() != 5:
            raise ValueError(f"x: expected (B, T, C, h, w), got shape {tuple(x.shape)}")
        B, T = x.shape[:2]
        gates_x = self.input_gates(x.flatten(0, 1)).unflatten(0, (B, T))
        outputs, cells = [], []
        state = None
        for t in range(T):
            state = self.step(gates_x[:, t], state)
            outputs.append(state[0])
            cells.append(state[1])
        return torch.stack(outputs, 1), torch.stack(cells, 1)
