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
from torch import nn

__all__ = ["ConvLSTM"]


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

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if x.dim() != 5:
            raise ValueError(f"x: expected (B, T, C, h, w), got shape {tuple(x.shape)}")
        B, T = x.shape[:2]
        C = self.hidden_channels
        gates_x = self.input_conv(x.flatten(0, 1)).unflatten(0, (B, T))
        outputs, cells = [], []
        h = c = None
        for t in range(T):
            g = gates_x[:, t] if h is None else gates_x[:, t] + self.hidden_conv(h)
            # few, large elementwise ops: on a busy CPU each op costs a thread hand-off
            i, f, o = torch.sigmoid(g[:, : 3 * C]).chunk(3, dim=1)
            u = torch.tanh(g[:, 3 * C :])
            c = i * u if c is None else torch.addcmul(f * c, i, u)
            h = o * torch.tanh(c)
            outputs.append(h)
            cells.append(c)
        return torch.stack(outputs, 1), torch.stack(cells, 1)
