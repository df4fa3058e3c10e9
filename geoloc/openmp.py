"""OpenMP threads spin only briefly while they wait: ``GOMP_SPINCOUNT=10000`` by default.

PyTorch's CPU kernels run in OpenMP parallel regions (two threads on a two-core machine;
PyPI's Linux wheels use GNU OpenMP, libgomp). A thread that reaches the end of a region
first spins waiting for the others, by default for about 300,000 iterations before it
sleeps. When other processes keep the cores busy, the thread it waits for is often not
running and the spinning takes the very core it needs: the many thousands of small
operations of a training step on small images then wait for the scheduler. Sleeping at once
(``OMP_WAIT_POLICY=PASSIVE``) cures that but costs a wake-up per operation on an idle
machine. Measured on a two-core machine (docs/results.md, "Training speed on the CPU"),
frames/s of the demo's SeqRelocNet basic step: idle, 328 with 10,000 spins, 341 spinning
without end (``ACTIVE``), 195 passive; at load 6-8 a step took 0.48-0.52 s with 10,000 spins,
0.41-0.47 s passive and 4.7-8.3 s with the default spinning. 10,000 spins keeps most of both.

How threads wait does not change how the work is split among them: results are the same
bit for bit. The setting must be in the environment before the OpenMP runtime is loaded (when
``torch`` is first imported). ``import geoloc`` changes nothing in the process: the programs
geoloc owns set it, the ``geoloc`` command (and ``python -m geoloc``, the demo with it) and the
scripts in ``benchmarks/``, unless the environment already sets ``GOMP_SPINCOUNT`` or
``OMP_WAIT_POLICY`` (the user's choice stands). A program of your own that imports geoloc gets
the same by calling :func:`bound_spin_waiting` before it imports torch, or by starting with
``GOMP_SPINCOUNT=10000`` in its environment.

Which function to use: :func:`bound_spin_waiting`; :func:`given_environment` for a child
process that should start as this one was started.
"""

from __future__ import annotations

import os
import sys

__all__ = ["SPIN_COUNT", "bound_spin_waiting", "given_environment"]

SPIN_COUNT = "10000"
_SET: list[str] = []  # the variables this module put into the environment


def bound_spin_waiting() -> bool:
    """Set ``GOMP_SPINCOUNT`` to :data:`SPIN_COUNT` unless the wait is configured already or
    torch is loaded; whether it was set now."""
    told = "GOMP_SPINCOUNT" in os.environ or "OMP_WAIT_POLICY" in os.environ
    if "torch" in sys.modules or told:
        return False
    os.environ["GOMP_SPINCOUNT"] = SPIN_COUNT
    _SET.append("GOMP_SPINCOUNT")
    return True


def given_environment() -> dict[str, str]:
    """The environment without what :func:`bound_spin_waiting` added to it."""
    return {k: v for k, v in os.environ.items() if k not in _SET}
