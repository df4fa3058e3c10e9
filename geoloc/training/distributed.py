"""Data-parallel training across processes (``torchrun``), and the deterministic batch order.

Conventions: ``torchrun --nproc-per-node K -m geoloc train ...`` sets ``RANK``, ``WORLD_SIZE``,
``LOCAL_RANK``, ``MASTER_ADDR`` and ``MASTER_PORT``; :func:`setup` then joins the process group
(NCCL when the processes use GPUs, gloo on CPUs) and each process takes GPU ``LOCAL_RANK``.
Without those variables training runs in one process and nothing here communicates.

The order of training clips is a pure function of ``(seed, epoch)``: every process draws the same
permutation and takes its own contiguous share of each global batch, so ``K`` processes with
``batch_size / K`` clips each see exactly the clips one process sees with ``batch_size``, and a
resumed run can start mid-epoch at ``(epoch, batch)`` without replaying anything.

Which function to use: :func:`setup` / :func:`teardown`, :class:`Dist` (rank, world size, the
collectives the loop needs), :class:`EpochBatchSampler`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
from torch.utils.data import Sampler

__all__ = ["Dist", "EpochBatchSampler", "setup", "teardown"]


@dataclass(frozen=True)
class Dist:
    """Where this process stands: ``rank`` of ``world_size``, and the device it trains on."""

    rank: int
    world_size: int
    local_rank: int
    device: torch.device

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def mean(self, value: torch.Tensor) -> torch.Tensor:
        """The mean of a tensor over processes (itself in one process)."""
        if not self.enabled:
            return value
        v = value.detach().clone().to(self.device)
        dist.all_reduce(v)
        return v / self.world_size

    def gather(self, obj: Any) -> list[Any]:
        """``obj`` of every process, by rank (a one-element list in one process)."""
        if not self.enabled:
            return [obj]
        out: list[Any] = [None] * self.world_size
        dist.all_gather_object(out, obj)
        return out

    def broadcast(self, obj: Any) -> Any:
        """Rank 0's ``obj`` on every process."""
        if not self.enabled:
            return obj
        box = [obj]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def barrier(self) -> None:
        if self.enabled:
            dist.barrier()


def _pick_device(requested: str, local_rank: int) -> torch.device:
    if requested == "auto":
        return torch.device(f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu")
    device = torch.device(requested)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"train.device: {requested!r} asked for, but CUDA is not available")
        if device.index is None:
            device = torch.device(f"cuda:{local_rank}")
    return device


def setup(device: str = "auto") -> Dist:
    """Join the ``torchrun`` process group if there is one; pick this process's device."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    dev = _pick_device(device, local)
    if world > 1:
        if dev.type == "cuda":
            torch.cuda.set_device(dev)
        if not dist.is_initialized():
            dist.init_process_group(
                backend="nccl" if dev.type == "cuda" else "gloo", rank=rank, world_size=world
            )
    return Dist(rank=rank, world_size=world, local_rank=local, device=dev)


def teardown(d: Dist) -> None:
    """Leave the process group (after a final barrier)."""
    if d.enabled and dist.is_initialized():
        dist.destroy_process_group()


class EpochBatchSampler(Sampler[list[int]]):
    """This process's share of each global batch of one epoch, from batch ``start`` on.

    The epoch's order is ``randperm(n)`` from a generator seeded with ``(seed, epoch)``; the
    ``k``-th global batch is ``order[k*B:(k+1)*B]`` (incomplete tail dropped) and rank ``r``
    takes its slice ``[r*b:(r+1)*b]`` with ``b = B / world_size``.
    """

    def __init__(
        self,
        n: int,
        batch_size: int,
        *,
        seed: int,
        epoch: int,
        start: int = 0,
        rank: int = 0,
        world_size: int = 1,
    ) -> None:
        if batch_size % world_size:
            raise ValueError(
                f"train.batch_size: {batch_size} clips cannot be split evenly over "
                f"{world_size} processes"
            )
        if n < batch_size:
            raise ValueError(
                f"train.batch_size: {batch_size} clips per batch, but the training split has "
                f"only {n} clips"
            )
        self.n, self.batch_size, self.start = n, batch_size, start
        self.per_rank = batch_size // world_size
        self.rank = rank
        g = torch.Generator().manual_seed(int(seed) * 100_003 + int(epoch))
        self.order = torch.randperm(n, generator=g)

    @staticmethod
    def batches_per_epoch(n: int, batch_size: int) -> int:
        return n // batch_size

    def __len__(self) -> int:
        return self.batches_per_epoch(self.n, self.batch_size) - self.start

    def __iter__(self) -> Iterator[list[int]]:
        lo = self.rank * self.per_rank
        for k in range(self.start, self.batches_per_epoch(self.n, self.batch_size)):
            batch = self.order[k * self.batch_size : (k + 1) * self.batch_size]
            yield batch[lo : lo + self.per_rank].tolist()
