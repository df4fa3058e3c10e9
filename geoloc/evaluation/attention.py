"""Where a network looks: maps over the input images of sample frames (the paper's Fig. 12).

- SeqRelocNet with content augmentation: the channel norm ``|X'_t|`` of the augmented feature
  map that the estimator sees (eq. 2: hidden states re-weighted by the temporal and per-channel
  attention), captured with a forward hook on ``model.attention`` and upsampled to the image.
- PoseNet, MapNet and the basic variant (no attention): gradient saliency as MapNet visualizes
  it, ``max_c |d s / d I_c|`` over colour channels ``c`` with ``s`` the norm of the predicted
  ``[t, log q]`` of the frame.

Each map is scaled to ``[0, 1]`` per frame. Which function to use: :func:`attention_maps`; the
figures are drawn by :func:`geoloc.reporting.plot_attention`.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["attention_maps"]


def _unit(m: torch.Tensor) -> torch.Tensor:
    flat = m.flatten(-2)
    lo, hi = flat.min(-1).values, flat.max(-1).values
    return (m - lo[..., None, None]) / (hi - lo).clamp_min(1e-12)[..., None, None]


def attention_maps(model: nn.Module, clip: torch.Tensor) -> tuple[torch.Tensor, str]:
    """``(maps (B, N, H, W) in [0, 1], kind)`` for a clip ``(B, N, 3, H, W)``.

    ``kind`` is ``"content attention"`` or ``"gradient saliency"``. The model's mode is kept
    (evaluation mode is expected).
    """
    H, W = clip.shape[-2:]
    module = getattr(model, "attention", None)
    if isinstance(module, nn.Module):
        captured: list[torch.Tensor] = []
        hook = module.register_forward_hook(lambda _m, _i, out: captured.append(out[0].detach()))
        try:
            with torch.no_grad():
                model(clip)
        finally:
            hook.remove()
        aug = captured[-1]  # (B, N, C, h, w)
        energy = torch.linalg.vector_norm(aug, dim=2)
        up = F.interpolate(energy, size=(H, W), mode="bilinear", align_corners=False)
        return _unit(up), "content attention"
    x = clip.detach().clone().requires_grad_(True)
    out = model(x)
    torch.linalg.vector_norm(out.global_logq, dim=-1).sum().backward()
    assert x.grad is not None  # x is a leaf that requires grad
    return _unit(x.grad.abs().amax(dim=2)), "gradient saliency"
