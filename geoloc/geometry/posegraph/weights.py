"""Per-factor weight arguments of :class:`~geoloc.geometry.PoseGraph`: checks and layout.

A weight argument is a pair ``(w_translation, w_rotation)``, the same for every factor of its
kind, or a tensor broadcastable to ``(B, K, 2)`` (``K`` factors per window): ``prior_weights``
to ``(B, N, 2)``, ``edge_weights`` to ``(B, N-1, 2)``. Tensors keep their autograd graph (the
solve is differentiable in them) and are cast to the poses' dtype and device.

Which function to use: :func:`factor_weights`.
"""

from __future__ import annotations

import math

import torch

__all__ = ["WeightsArg", "factor_weights"]

WeightsArg = tuple[float, float] | torch.Tensor


def _pair(value: object, name: str, strict: bool) -> tuple[float, float]:
    try:
        wt, wr = (float(v) for v in value)  # type: ignore[attr-defined]
    except (TypeError, ValueError):
        raise ValueError(
            f"{name}: expected a pair (w_translation, w_rotation) or a torch.Tensor of "
            f"weights, got {value!r}"
        ) from None
    for label, v in (("translation", wt), ("rotation", wr)):
        if not math.isfinite(v):
            raise ValueError(f"{name}: {label} weight must be finite, got {v}")
        if v < 0 or (strict and v == 0):
            want = "positive" if strict else "non-negative"
            raise ValueError(f"{name}: {label} weight must be {want}, got {v}")
    return wt, wr


def factor_weights(
    value: WeightsArg,
    name: str,
    shape: tuple[int, int, int],
    strict: bool,
    like: torch.Tensor,
) -> torch.Tensor:
    """``(1, K, 2)`` for a pair, ``(B, K, 2)`` for a tensor; dtype and device of ``like``.

    ``shape`` is ``(B, K, 2)``; ``strict``: weights must be ``> 0`` (priors), else ``>= 0``.
    """
    K = shape[1]
    if not isinstance(value, torch.Tensor):
        wt, wr = _pair(value, name, strict)
        pair = torch.tensor([wt, wr], dtype=like.dtype, device=like.device)
        return pair.expand(1, K, 2)
    if value.dtype == torch.bool or value.dtype.is_complex:
        raise ValueError(f"{name}: expected real weights, got dtype {value.dtype}")
    dims = tuple(value.shape)
    fits = len(dims) <= 3 and all(
        d in (1, n) for d, n in zip(dims[::-1], shape[::-1], strict=False)
    )
    if not fits:
        raise ValueError(
            f"{name}: shape {tuple(value.shape)} does not broadcast to {shape} "
            "(windows, factors, (w_translation, w_rotation))"
        )
    w = value.to(dtype=like.dtype, device=like.device).expand(shape)
    plain = w.detach()
    bad = ~torch.isfinite(plain)
    if bool(bad.any()):
        raise ValueError(
            f"{name}: {int(bad.sum())} of {plain.numel()} weights are NaN or infinite, e.g. "
            f"at index {tuple(torch.nonzero(bad)[0].tolist())}"
        )
    bad = plain <= 0 if strict else plain < 0
    if bool(bad.any()):
        at = tuple(torch.nonzero(bad)[0].tolist())
        want = "positive" if strict else "non-negative"
        raise ValueError(
            f"{name}: weights must be {want}; the one at index {at} is {float(plain[at])}"
        )
    return w
