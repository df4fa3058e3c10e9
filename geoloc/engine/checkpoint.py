"""Training checkpoints: written atomically, loaded without running code.

A checkpoint is a ``dict`` of tensors and plain Python values (``torch.save``):
``format`` ("geoloc-checkpoint"), ``version``, ``step`` (optimizer steps done), ``epoch`` and
``batch`` (the data sampler position: the next batch of that epoch), ``model``, ``loss`` (the
learnable ``beta``/``gamma`` of each ``D``), ``optimizer`` state dicts, ``rng`` (torch, numpy and
python generator states, one entry per process), ``config`` (the resolved run config as a dict),
``best`` (``{"metric", "value", "step"}`` or ``None``) and ``stats`` (data statistics the model
was trained with, or ``None``).

Writes are atomic (:func:`geoloc.io.atomic_open`: a temporary file in the same folder, fsynced,
then renamed over the target), so a crash or a full disk never leaves a half-written file under
the final name.
Loads use ``torch.load(weights_only=True)``: a checkpoint cannot execute code.

Which function to use: :func:`save_checkpoint`, :func:`load_checkpoint`, then
:func:`load_state` to put its weights into a model (clear errors when they do not fit);
:func:`rng_state` / :func:`set_rng_state` for the generator states.
"""

from __future__ import annotations

import os
import pickle
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from geoloc.io import atomic_open

__all__ = [
    "FORMAT",
    "CheckpointError",
    "load_checkpoint",
    "load_state",
    "rng_state",
    "save_checkpoint",
    "set_rng_state",
]

FORMAT = "geoloc-checkpoint"
VERSION = 1
_REQUIRED = ("step", "epoch", "batch", "model", "loss", "optimizer", "rng", "config")


class CheckpointError(ValueError):
    """A checkpoint cannot be written or read, or does not fit the model or config."""


def save_checkpoint(path: str | os.PathLike, state: dict[str, Any]) -> Path:
    """Write ``state`` (plus ``format``/``version``) to ``path`` atomically."""
    path = Path(path)
    payload = {"format": FORMAT, "version": VERSION, **state}
    try:
        with atomic_open(path, "wb") as f:
            torch.save(payload, f)
    except OSError as err:
        reason = err.strerror or str(err)
        raise CheckpointError(f"cannot write checkpoint {path}: {reason}") from err
    return path


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True``; ``CheckpointError`` if it is not one."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path}: no such file")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError) as err:
        raise CheckpointError(
            f"checkpoint {path}: cannot be read safely (corrupt, truncated, or not a geoloc "
            f"checkpoint): {str(err).splitlines()[0]}"
        ) from err
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {path}: not a geoloc checkpoint")
    if ckpt.get("version") != VERSION:
        raise CheckpointError(
            f"checkpoint {path}: format version {ckpt.get('version')!r}, expected {VERSION}"
        )
    missing = [k for k in _REQUIRED if k not in ckpt]
    if missing:
        raise CheckpointError(f"checkpoint {path}: missing entries {missing}")
    return ckpt


def load_state(
    module: nn.Module, state: dict[str, Any], what: str, path: str | os.PathLike
) -> None:
    """``module.load_state_dict(state)`` (strict), with an error that says what does not fit."""
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = [
        f"{k}: checkpoint {tuple(state[k].shape)} vs {tuple(own[k].shape)}"
        for k in own
        if k in state and hasattr(state[k], "shape") and state[k].shape != own[k].shape
    ]
    if missing or unexpected or shapes:
        detail = []
        if missing:
            detail.append(f"{len(missing)} missing (e.g. {missing[:3]})")
        if unexpected:
            detail.append(f"{len(unexpected)} unexpected (e.g. {unexpected[:3]})")
        if shapes:
            detail.append(f"{len(shapes)} of another shape (e.g. {shapes[:3]})")
        raise CheckpointError(
            f"checkpoint {path}: its {what} does not fit the {what} built from the config: "
            + "; ".join(detail)
        )
    module.load_state_dict(state)


def rng_state() -> dict[str, Any]:
    """The torch, numpy and python generator states, as tensors and plain values."""
    kind, keys, pos, has_gauss, cached = np.random.get_state(legacy=True)  # noqa: NPY002 (the global generator is what others use)
    py_version, py_internal, py_gauss = random.getstate()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "kind": kind,
            "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
        "python": {
            "version": py_version,
            "internal": torch.tensor(py_internal, dtype=torch.int64),
            "gauss": py_gauss,
        },
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`rng_state` returned."""
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(  # noqa: NPY002
        (
            n["kind"],
            n["keys"].numpy().astype(np.uint32),
            n["pos"],
            n["has_gauss"],
            n["cached_gaussian"],
        )
    )
    p = state["python"]
    random.setstate((p["version"], tuple(int(v) for v in p["internal"].tolist()), p["gauss"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
