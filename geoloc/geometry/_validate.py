"""Input checks shared by the geometry layer; each error names the argument and the problem."""

from __future__ import annotations

import pypose as pp
import torch


def pose_data(P: pp.LieTensor, name: str = "pose") -> torch.Tensor:
    """The ``(..., 7)`` storage of an SE3 LieTensor, or ``ValueError`` if ``P`` is not one."""
    if not isinstance(P, pp.LieTensor) or P.ltype != pp.SE3_type:
        raise ValueError(
            f"{name}: expected a pypose SE3 LieTensor, got {type(P).__name__}"
            + (f" of type {P.ltype}" if isinstance(P, pp.LieTensor) else "")
        )
    data: torch.Tensor = P.tensor()
    return data


def check_last_dims(x: torch.Tensor, dims: tuple[int, ...], name: str) -> None:
    """``ValueError`` unless the trailing dimensions of ``x`` are ``dims``."""
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if x.dim() < len(dims) or tuple(x.shape[-len(dims) :]) != dims:
        want = "(..., " + ", ".join(map(str, dims)) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {tuple(x.shape)}")


def check_finite(x: torch.Tensor, name: str) -> None:
    """``ValueError`` naming how many entries of ``x`` are NaN or infinite."""
    bad = ~torch.isfinite(x)
    if bool(bad.any()):
        raise ValueError(f"{name}: {int(bad.sum())} of {x.numel()} values are NaN or infinite")


def check_same_batch(a: torch.Tensor, b: torch.Tensor, name_a: str, name_b: str) -> None:
    """``ValueError`` unless two pose batches have the same shape."""
    if a.shape != b.shape:
        raise ValueError(
            f"{name_a} and {name_b} must have the same batch shape, "
            f"got {tuple(a.shape[:-1])} and {tuple(b.shape[:-1])}"
        )
