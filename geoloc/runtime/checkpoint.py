"""Training checkpoints: written atomically, loaded without running code.

A checkpoint is a ``dict`` of tensors and plain Python values (``torch.save``):
``format`` ("geoloc-checkpoint"), ``version``, ``step`` (optimizer steps done), ``epoch`` and
``batch`` (the data sampler position: the next batch of that epoch), ``model``, ``loss`` (the
learnable ``beta``/``gamma`` of each ``D``), ``optimizer`` state dicts, ``rng`` (torch, numpy and
python generator states, one entry per process), ``config`` (the resolved run config as a dict),
``best`` (``{"metric", "value", "step"}`` or ``None``) and ``stats`` (data statistics the model
was trained with, or ``None``). Training adds what the run was (:mod:`geoloc.training.loop`):
``run_id``, ``dataset``, ``scene``, ``train_sequences``, ``train_clips``, ``translation_stats``
and ``world_size``; checkpoints of older versions may lack them.

Writes are atomic (:func:`geoloc.io.atomic_open`: a temporary file in the same folder, fsynced,
then renamed over the target), so a crash or a full disk never leaves a half-written file under
the final name: a failed write (a full disk: ``OSError``, which torch's writer reports as a
``RuntimeError``) is a :class:`CheckpointError` naming the file and the cause, the temporary
file is removed and the previous checkpoint stays.
Loads use ``torch.load(weights_only=True)``: a checkpoint cannot execute code. Anything that is
not a readable geoloc checkpoint (an empty file, a text file, a truncated one) is a
:class:`CheckpointError` naming the file.

Which function to use: :func:`save_checkpoint`, :func:`load_checkpoint`, then
:func:`load_state` to put its weights into a model (clear errors when they do not fit);
:func:`rng_state` / :func:`set_rng_state` for the generator states; :func:`read_run_id` for
the run a checkpoint belongs to (without reading its tensors).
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
    "read_run_id",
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
    except (OSError, RuntimeError) as err:
        # torch's zip writer turns the OSError of a failed write into a RuntimeError of its own
        # ("unexpected pos"); the OSError it chains says what happened.
        cause = _os_error(err)
        reason = (cause.strerror or str(cause)) if cause is not None else _first_line(err)
        raise CheckpointError(f"cannot write checkpoint {path}: {reason}") from err
    return path


def _os_error(err: BaseException | None) -> OSError | None:
    """The first ``OSError`` in the chain of ``err`` (itself, its cause or its context)."""
    seen = set()
    while err is not None and id(err) not in seen:
        if isinstance(err, OSError):
            return err
        seen.add(id(err))
        err = err.__cause__ or err.__context__
    return None


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return f"{type(err).__name__}: {text.splitlines()[0]}" if text else type(err).__name__


def load_checkpoint(path: str | os.PathLike, *, mmap: bool = False) -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True``; ``CheckpointError`` if it is not one.

    ``mmap=True`` maps the tensors instead of reading them (for a look at the plain entries).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path}: no such file")
    if path.stat().st_size == 0:
        raise CheckpointError(
            f"checkpoint {path}: the file is empty (not a geoloc checkpoint, or a write that "
            "never finished)"
        )
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True, mmap=mmap)
    except pickle.UnpicklingError as err:
        # (torch's message advises weights_only=False, which would run the file's code)
        raise CheckpointError(
            f"checkpoint {path}: not a geoloc checkpoint; it cannot be read safely (it holds "
            "Python objects other than tensors and plain values, which geoloc never writes and "
            "will not load)"
        ) from err
    except (RuntimeError, EOFError, OSError) as err:
        raise CheckpointError(
            f"checkpoint {path}: cannot be read safely (corrupt, truncated, or not a geoloc "
            f"checkpoint): {str(err).splitlines()[0]}"
        ) from err
    except Exception as err:  # torch.load fails on other files with IndexError, KeyError, ...
        raise CheckpointError(
            f"checkpoint {path}: cannot be read (not a geoloc checkpoint): {_first_line(err)}"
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


def read_run_id(path: str | os.PathLike) -> str | None:
    """The ``run_id`` of the checkpoint at ``path`` (``None`` for one of an older version)."""
    run_id = load_checkpoint(path, mmap=True).get("run_id")
    return None if run_id is None else str(run_id)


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
