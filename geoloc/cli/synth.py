"""``geoloc synth``: render a synthetic scene (:func:`geoloc.data.synth.synthesize_scene`)."""

from __future__ import annotations

import argparse

from geoloc.cli.common import Subparsers, add_out_argument, size_argument


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "synth",
        help="render a synthetic scene in the 7-Scenes format at OUT/NAME",
        description="Options left out take geoloc.data.synth.SynthConfig's defaults "
        "(docs/datasets.md, 'Synthetic scenes').",
    )
    add_out_argument(p, "parent folder of the scene")
    p.add_argument("--name", help="scene folder name (default synth)")
    p.add_argument("--seed", type=int, help="random seed (default 0)")
    p.add_argument("--size", type=size_argument, metavar="WxH", help="image size (default 160x120)")
    p.add_argument("--train-seqs", type=int, help="training sequences (default 4)")
    p.add_argument("--test-seqs", type=int, help="test sequences (default 2)")
    p.add_argument("--val-seqs", type=int, help="validation sequences, in ValSplit.txt (default 1)")
    for split in ("train", "test", "val"):
        p.add_argument(
            f"--{split}-walks",
            type=int,
            help=f"how many {split} sequences (the last) are look-alike walks (default 0)",
        )
    p.add_argument("--frames", type=int, help="frames per sequence (default 400)")
    p.add_argument("--step", type=float, dest="step_m", help="metres per frame (default 0.03)")
    p.add_argument("--turn", type=float, dest="turn_deg", help="degrees per frame (default 2.5)")
    p.add_argument("--jitter-m", type=float, help="handheld shake, metres (default 0.01)")
    p.add_argument("--jitter-deg", type=float, help="handheld shake, degrees (default 0.5)")
    for case, what in (
        ("textureless", "flat south wall, ceiling and floor strip"),
        ("repetitive", "periodic bricks and stairs"),
        ("lookalike", "two alcoves that look the same"),
    ):
        p.add_argument(f"--{case}", action=argparse.BooleanOptionalAction, help=f"{what} (on)")
        p.add_argument(f"--{case}-strength", type=float, metavar="S", help="in [0, 1] (1)")
    p.add_argument("--lookalike-dwell", type=int, help="frames looking into an alcove (3)")
    p.add_argument("--glance-speed", type=float, help="turns into/out of an alcove, x (2)")
    p.add_argument("--depth-max", type=float, dest="depth_max_m", help="invalid beyond, metres")
    p.add_argument("--texel", type=float, dest="texel_m", help="texture resolution, m (0.02)")
    p.add_argument("--png-compression", type=int, help="zlib level 0-9 (default 1)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing OUT/NAME")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from geoloc.data.synth import synthesize_scene

    skip = {"command", "func", "out", "overwrite"}
    options = {k: v for k, v in vars(args).items() if k not in skip and v is not None}
    print(synthesize_scene(args.out, overwrite=args.overwrite, **options))
    return 0
