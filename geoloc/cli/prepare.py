"""``geoloc prepare``: preprocess a dataset (:func:`geoloc.data.prepare_robotcar`)."""

from __future__ import annotations

import argparse

from geoloc.cli.common import Subparsers


def add(sub: Subparsers) -> None:
    p = sub.add_parser("prepare", help="preprocess a dataset (demosaic, resize, ground truth)")
    p.add_argument("dataset", choices=["robotcar"])
    p.add_argument("--root", required=True, help="folder holding the traverse (date) folders")
    p.add_argument(
        "--date",
        action="extend",
        nargs="+",
        default=None,
        help="traverse(s) to prepare, e.g. 2014-06-26-08-53-56 (default: every one under --root)",
    )
    p.add_argument("--size", type=int, default=256, help="shorter image side after resizing")
    p.add_argument("--workers", type=int, default=2, help="threads demosaicing in parallel")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json

    from geoloc.data import prepare_robotcar

    report = prepare_robotcar(args.root, args.date, size=args.size, workers=args.workers)
    print(json.dumps(report))
    return 0
