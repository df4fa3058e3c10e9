"""``geoloc prepare``: preprocess a dataset once (:func:`geoloc.data.prepare.prepare`)."""

from __future__ import annotations

import argparse

from geoloc.cli.common import Subparsers, add_root_argument
from geoloc.data.registry import DATASETS


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "prepare",
        help="preprocess a dataset: cache its frames resized (and demosaic RobotCar)",
        description="7scenes, cambridge, tum: decode and resize every frame of each --scene "
        "once into its frame cache. robotcar: demosaic, resize and interpolate the ground "
        "truth of the traverses; with --scene, also cache those scenes' frames.",
    )
    p.add_argument("dataset", choices=list(DATASETS))
    add_root_argument(p)
    p.add_argument(
        "--scene",
        action="extend",
        nargs="+",
        default=None,
        help="scene(s) whose frames to cache, e.g. chess (required except for robotcar)",
    )
    p.add_argument(
        "--date",
        action="extend",
        nargs="+",
        default=None,
        help="robotcar: traverse(s) to prepare, e.g. 2014-06-26-08-53-56 (default: every one)",
    )
    p.add_argument(
        "--size", type=int, default=256, help="shorter image side after resizing (1 to 4096)"
    )
    p.add_argument("--workers", type=int, default=2, help="threads decoding in parallel")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json

    from geoloc.data.prepare import prepare

    report = prepare(
        args.dataset,
        args.root,
        scenes=args.scene,
        size=args.size,
        workers=args.workers,
        dates=args.date,
    )
    print(json.dumps(report))
    return 0
