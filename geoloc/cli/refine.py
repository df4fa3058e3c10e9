"""``geoloc refine``: refine any method's poses against a scene map (:mod:`geoloc.mapping.files`)."""

from __future__ import annotations

import argparse

from geoloc.cli.common import Subparsers, add_out_argument


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "refine",
        help="refine poses (a TUM file or an hloc-style pose list) against a scene map",
        description="Each prior pose is refined against the map with the image it belongs "
        "to (a TUM file's lines by stamp, e.g. eval's predictions/SEQ.txt with the sequence "
        "folder; a pose list's lines by image name). Writes OUT/trajectory.txt (TUM), "
        "OUT/frames.jsonl and OUT/refinement.json; prints the summary. See docs/mapping.md.",
    )
    p.add_argument("--map", required=True, help="a map folder (geoloc map build)")
    p.add_argument("--images", required=True, help="the image folder the poses belong to")
    p.add_argument(
        "--poses",
        required=True,
        help="a TUM file 'stamp tx ty tz qx qy qz qw' (camera-to-world) or a pose list "
        "'name qw qx qy qz tx ty tz' (world-to-camera, as hloc writes)",
    )
    p.add_argument(
        "--format",
        choices=["auto", "tum", "list"],
        default="auto",
        help="format of --poses (default: from its first line)",
    )
    add_out_argument(p, "output folder (not inside --images or --map)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json

    from geoloc.localize.frames import list_images, stamps_from_names
    from geoloc.mapping.files import refine_pose_file

    images = list_images(args.images)
    stamps, unit = stamps_from_names([p.name for p in images])
    result = refine_pose_file(
        args.map, images, stamps, args.poses, args.out, stamp_unit=unit, format=args.format
    )
    s = result.summary
    print(
        json.dumps(
            {
                "out": str(result.out),
                "frames": s["frames"],
                "refined": s["refined"],
                "reasons": s["reasons"],
                "ms_per_frame": round(s["ms_per_frame"]["total"], 2),
            }
        )
    )
    return 0
