"""The ``geoloc`` program: ``python -m geoloc``, ``torchrun -m geoloc`` and the ``geoloc``
console script. It owns its process, so it bounds OpenMP's spin-waiting before torch loads
(:mod:`geoloc.openmp`), then runs the command line (:mod:`geoloc.cli`)."""

from __future__ import annotations

import sys
from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``geoloc`` command with ``argv`` (default: ``sys.argv[1:]``)."""
    from geoloc.openmp import bound_spin_waiting

    bound_spin_waiting()
    from geoloc.cli import main as cli_main

    return cli_main(argv)


if __name__ == "__main__":
    sys.exit(main())
