"""``geoloc inspect``: validate a scene and print its summary (:func:`geoloc.data.inspect_scene`)."""

from __future__ import annotations

import argparse

from geoloc.cli.common import Subparsers, add_scene_arguments


def add(sub: Subparsers) -> None:
    p = sub.add_parser("inspect", help="validate a dataset scene and print a JSON summary")
    add_scene_arguments(p, scene_help="scene name (RobotCar: loop, full, full1..full8)")
    p.add_argument("--steps", type=int, default=7, help="clip length that must fit (default 7)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json

    from geoloc.data import inspect_scene

    print(json.dumps(inspect_scene(args.dataset, args.root, args.scene, steps=args.steps)))
    return 0
