"""``geoloc demo``: the whole comparison on a synthetic scene (:func:`geoloc.paper.demo.run_demo`)."""

from __future__ import annotations

import argparse

from geoloc.cli.common import Subparsers, UsageError, add_out_argument


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "demo",
        help="render a synthetic scene, train and evaluate PoseNet, MapNet and SeqRelocNet "
        "(basic, content, full) with the same budget, and write a side-by-side report",
    )
    add_out_argument(p, "output folder (default: demo-out)", default="demo-out")
    p.add_argument("--seed", type=int, default=0, help="scene and training seed (default: 0)")
    p.add_argument("--steps", type=int, help="optimizer steps per method (default: the demo's)")
    p.add_argument("--quiet", action="store_true", help="no per-step progress lines")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from geoloc.paper.demo import DemoBudget, run_demo

    budget = DemoBudget()
    if args.steps is not None:
        if args.steps < 1:
            raise UsageError(f"--steps: expected a positive number, got {args.steps}")
        budget = dataclasses.replace(budget, steps=args.steps)
    run_demo(args.out, seed=args.seed, budget=budget, progress=not args.quiet)
    return 0
