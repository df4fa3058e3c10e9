"""``geoloc localize``: where a camera is, from images, a video or a camera
(:func:`geoloc.localize.localize_to_folder`)."""

from __future__ import annotations

import argparse

from geoloc.cli.common import Subparsers, add_device_argument, add_out_argument

# geoloc.localize.MODES, kept here so that `geoloc --help` imports no network
STREAM_MODES = ("carried", "window")


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "localize",
        help="localize new frames (images, a video, a camera) with a trained model",
        description="Writes OUT/trajectory.txt (TUM), OUT/frames.jsonl and OUT/trajectory.png "
        "(docs/localize.md).",
    )
    p.add_argument(
        "--checkpoint", required=True, help="run folder (best.pt, else last.pt) or checkpoint file"
    )
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--images", metavar="DIR", help="folder of images, in natural order")
    which.add_argument("--video", metavar="FILE", help="video file (read through OpenCV)")
    which.add_argument("--camera", type=int, metavar="INDEX", help="camera index (OpenCV)")
    add_out_argument(p)
    p.add_argument(
        "--stream", action="store_true", help="causal, frame by frame (default: offline)"
    )
    p.add_argument(
        "--stream-mode",
        choices=STREAM_MODES,
        default="carried",
        help="carried: ConvLSTM state carried frame to frame (default); window: re-run over "
        "each frame's clip",
    )
    p.add_argument(
        "--pgo",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="test-time PGO (offline default: as geoloc eval, on for lsg full); with "
        "--stream, fixed-lag PGO over the last window (default off)",
    )
    add_device_argument(p)
    p.add_argument(
        "--stamps", metavar="FILE", help="'stamp name' lines (TUM rgb.txt style) for the frames"
    )
    p.add_argument("--max-frames", type=int, metavar="N", help="localize the first N frames")
    p.add_argument(
        "--map",
        metavar="MAP",
        help="refine every pose against this scene map (geoloc map build; docs/mapping.md)",
    )
    p.add_argument(
        "--map-fusion",
        action="store_true",
        help="with --map (SeqRelocNet): fuse the refined poses with the network's poses and VO "
        "edges, over the whole sequence offline, over each frame's window of past frames with "
        "--stream",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json
    import sys

    from geoloc.localize import localize_to_folder

    summary = localize_to_folder(
        checkpoint=args.checkpoint,
        out=args.out,
        images=args.images,
        video=args.video,
        camera=args.camera,
        stream=args.stream,
        mode=args.stream_mode,
        pgo=args.pgo,
        device=args.device,
        stamps=args.stamps,
        max_frames=args.max_frames,
        scene_map=args.map,
        map_fusion=args.map_fusion,
        progress=lambda line: print(f"geoloc localize: {line}", file=sys.stderr, flush=True),
    )
    print(json.dumps(summary))
    return 0
