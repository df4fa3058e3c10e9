"""OpenMP threads that wait sleep instead of spinning: ``OMP_WAIT_POLICY=PASSIVE`` by default.

PyTorch's CPU kernels run in OpenMP parallel regions (two threads on a two-core machine).
By default a thread that reaches the end of a region first spins for a while waiting for
the others. When other processes keep the cores busy, the thread it waits for is often not
running, and the spinning takes the very core it needs: small operations, the many
thousands of a training step on small images, then wait for the scheduler instead of
computing. On a two-core machine shared with other jobs (load 6 to 8), a SeqRelocNet
training step at the demo's size took 8.3 s with spinning and 0.15 to 0.4 s with sleeping
threads (docs/results.md, "Where the demo's training time goes").

The policy changes how threads wait, not how the work is split among them: results are the
same bit for bit. It must be in the environment before the OpenMP runtime is loaded (when
``torch`` is first imported), so ``import geoloc`` sets it, unless the environment already
says otherwise (``OMP_WAIT_POLICY=ACTIVE`` brings the spinning back) or ``torch`` was
imported first (then it has no effect, and nothing is changed).

Which function to use: :func:`prefer_passive_waiting` (called by ``geoloc/__init__.py``);
:func:`given_environment` for a child process that should start as this one was started.
"""

from __future__ import annotations

import os
import sys

__all__ = ["given_environment", "prefer_passive_waiting"]

_SET: list[str] = []  # the variables this module put into the environment


def prefer_passive_waiting() -> bool:
    """Set ``OMP_WAIT_POLICY=PASSIVE`` unless it is set or torch is already loaded; whether it
    was set now."""
    if "torch" in sys.modules or "OMP_WAIT_POLICY" in os.environ:
        return False
    os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
    _SET.append("OMP_WAIT_POLICY")
    return True


def given_environment() -> dict[str, str]:
    """The environment without what :func:`prefer_passive_waiting` added to it."""
    return {k: v for k, v in os.environ.items() if k not in _SET}
