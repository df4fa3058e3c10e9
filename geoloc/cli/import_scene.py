"""``geoloc import {colmap,transforms}``: a capture as a scene (:mod:`geoloc.data.importing`)."""

from __future__ import annotations

import argparse
import sys

from geoloc.cli.common import Subparsers, add_out_argument
from geoloc.data.importing.build import GRAVITY_CHOICES, ImportOptions


def _names(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise argparse.ArgumentTypeError(f"expected NAME[,NAME...], got {text!r}")
    return names


def _shared(p: argparse.ArgumentParser) -> None:
    d = ImportOptions()
    add_out_argument(p, "parent folder of the scene (ROOT)")
    p.add_argument("--name", required=True, help="scene folder name: the scene is ROOT/NAME")
    g = p.add_argument_group("sequences and splits")
    g.add_argument(
        "--group",
        choices=["folder", "prefix", "none"],
        default=d.group,
        help="sequences: one per sub-folder (default), per folder and name prefix "
        "(seq1_0001.png), or one for everything",
    )
    g.add_argument(
        "--max-gap",
        type=int,
        metavar="N",
        help="also cut a sequence where the frame number jumps by more than N",
    )
    g.add_argument(
        "--split",
        choices=["sequences", "blocks"],
        default=d.split,
        help="test split: the sequences named by --test-seqs (default), or contiguous blocks "
        "of a single capture",
    )
    g.add_argument(
        "--test-seqs",
        type=_names,
        default=(),
        metavar="A,B",
        help="test sequences: full names (images/seq3) or, where unique, their last part (seq3)",
    )
    g.add_argument(
        "--val-seqs", type=_names, default=(), metavar="A,B", help="validation sequences"
    )
    g.add_argument(
        "--test-fraction",
        type=float,
        default=d.test_fraction,
        help=f"--split blocks: fraction of blocks to test (default {d.test_fraction})",
    )
    g.add_argument(
        "--block-size",
        type=int,
        default=d.block_size,
        help=f"--split blocks: frames per block (default {d.block_size})",
    )
    g.add_argument(
        "--min-frames",
        type=int,
        default=d.min_frames,
        help=f"sequences shorter than this are left out and listed (default {d.min_frames}, "
        "the paper's clip)",
    )
    w = p.add_argument_group("world")
    scale = w.add_mutually_exclusive_group()
    scale.add_argument("--scale", type=float, metavar="S", help="metres per model unit")
    scale.add_argument(
        "--scale-from",
        metavar="KNOWN.txt",
        help="lines 'NAME_A NAME_B METRES': known distances between camera centres",
    )
    w.add_argument(
        "--gravity",
        choices=GRAVITY_CHOICES,
        default=d.gravity,
        help="rotate the world so that up is -y: the source's up axis (+y for ARKit and "
        "OpenGL worlds), 'cameras' (their mean up vector), or none (default)",
    )
    i = p.add_argument_group("images")
    i.add_argument(
        "--shorter-side",
        type=int,
        metavar="PX",
        help="resize every image so its shorter side is PX (default: keep the size)",
    )
    i.add_argument(
        "--allow-distortion",
        action="store_true",
        help="import cameras with lens distortion (fisheye, k1 ...) with their images as they "
        "are, instead of refusing them (default: undistort them first)",
    )
    i.add_argument("--workers", type=int, default=d.workers, help="image writer threads")
    p.add_argument("--overwrite", action="store_true", help="replace an existing ROOT/NAME")
    p.set_defaults(func=run)


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "import",
        help="turn a COLMAP model or a transforms.json capture into a scene",
        description="Writes ROOT/NAME in the 7-Scenes layout with scene.json "
        "(docs/datasets.md, 'Your own scene'); open it with --dataset 7scenes.",
    )
    kinds = p.add_subparsers(dest="source", metavar="SOURCE", required=True)
    c = kinds.add_parser("colmap", help="a COLMAP sparse model (text or binary) and its images")
    c.add_argument("--model", required=True, help="model folder (sparse/0)")
    c.add_argument("--images", required=True, help="the images folder COLMAP ran on")
    c.add_argument(
        "--format",
        choices=["text", "binary"],
        help="model format (default: binary when cameras.bin and images.bin exist)",
    )
    _shared(c)
    t = kinds.add_parser("transforms", help="a nerfstudio / instant-ngp transforms.json capture")
    t.add_argument("--file", required=True, help="transforms.json")
    t.add_argument(
        "--orthonormalize",
        action="store_true",
        help="project rotation blocks off by up to 1e-2 onto rotations instead of failing",
    )
    _shared(t)


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from geoloc.data.importing import import_colmap, import_transforms

    options = ImportOptions(
        group=args.group,
        max_gap=args.max_gap,
        split=args.split,
        test_seqs=args.test_seqs,
        val_seqs=args.val_seqs,
        test_fraction=args.test_fraction,
        block_size=args.block_size,
        min_frames=args.min_frames,
        scale=args.scale,
        scale_from=None if args.scale_from is None else Path(args.scale_from),
        gravity=args.gravity,
        shorter_side=args.shorter_side,
        workers=args.workers,
        overwrite=args.overwrite,
        allow_distortion=args.allow_distortion,
    )
    if args.source == "colmap":
        result = import_colmap(
            args.model, args.images, args.out, args.name, options, format=args.format
        )
    else:
        result = import_transforms(
            args.file, args.out, args.name, options, orthonormalize=args.orthonormalize
        )
    for folder, seq in result.summary["sequences"].items():
        print(
            f"geoloc import: {folder}: {seq['source']} ({seq['split']}, {seq['frames']} frames)",
            file=sys.stderr,
        )
    for reason, count in result.summary["left_out"].items():
        print(
            f"geoloc import: left out {count} image(s): {reason.replace('_', ' ')} "
            f"(listed in {result.scene_dir / 'scene.json'})",
            file=sys.stderr,
        )
    print(json.dumps(result.summary))
    return 0
