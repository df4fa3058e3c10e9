"""``geoloc map build``: a scene's map for geometric refinement (:meth:`geoloc.mapping.SceneMap.build`)."""

from __future__ import annotations

import argparse

from geoloc.cli.common import (
    Subparsers,
    add_out_argument,
    add_scene_arguments,
    add_split_argument,
)

BUILD_OPTIONS = ("split", "every", "features", "source", "depth_dir")
"""The options of ``map build`` that go to :meth:`SceneMap.build` as they are."""


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "map",
        help="build a scene's map (local features with 3D points) to refine poses against",
        description="See docs/mapping.md.",
    )
    actions = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    b = actions.add_parser(
        "build",
        help="build the map from a scene's training frames (depth maps or SfM points)",
        description="Every K-th frame of the split becomes a map frame: its pose, keypoints, "
        "descriptors and their 3D points, from the scene's depth maps or, for a scene "
        "imported from a COLMAP model with points3D, from the model's points. Prints a JSON "
        "summary with the map's size per map frame.",
    )
    add_scene_arguments(b)
    add_out_argument(b, "the map folder to write")
    add_split_argument(b, "train", "the split whose frames make the map (default train)")
    b.add_argument(
        "--every",
        type=int,
        default=16,
        help="every K-th frame is a map frame (16: about 0.5 m apart on the demo scene)",
    )
    b.add_argument("--features", choices=["sift", "orb"], default="sift")
    b.add_argument(
        "--source",
        choices=["auto", "depth", "sfm"],
        default="auto",
        help="3D points from SfM when the scene has them, else depth (auto); or force one",
    )
    b.add_argument(
        "--depth-dir",
        help="read depth maps from DIR/seq-XX/frame-XXXXXX.depth.png (e.g. rendered depth "
        "registered to the colour images) instead of beside the images",
    )
    b.add_argument("--overwrite", action="store_true", help="replace an existing map folder")
    b.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from geoloc.mapping import SceneMap

    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise ValueError(f"--out {out}: already exists (pass --overwrite to replace it)")
    if (Path(args.root) / args.scene).resolve() in [out.resolve(), *out.resolve().parents]:
        raise ValueError(f"--out {out}: inside the scene folder; choose another folder")
    options = {name: getattr(args, name) for name in BUILD_OPTIONS}
    scene_map = SceneMap.build(args.dataset, args.root, args.scene, **options)
    scene_map.save(out, overwrite=args.overwrite)
    print(
        json.dumps(
            {
                "map": str(out),
                "source": scene_map.source["kind"],
                "map_frames": len(scene_map),
                "points": len(scene_map.points),
                "bytes_per_frame": round(scene_map.bytes_per_frame(), 1),
                "dropped_keypoints": scene_map.build_info["dropped_keypoints"],
            }
        )
    )
    return 0
