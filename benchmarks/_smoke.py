"""The ``--smoke`` option the benchmark scripts share: the same run with a script's smoke
defaults (tiny sizes, seconds), options given on the command line still winning."""

from __future__ import annotations

import argparse
from typing import Any


def parse_with_smoke(p: argparse.ArgumentParser, smoke: dict[str, Any]) -> argparse.Namespace:
    """``p``'s arguments, with ``smoke`` as the defaults when ``--smoke`` is given."""
    p.add_argument("--smoke", action="store_true", help="tiny sizes, seconds: a check")
    args = p.parse_args()
    if args.smoke:
        p.set_defaults(**smoke)
        args = p.parse_args()
    return args
