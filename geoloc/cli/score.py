"""``geoloc score``: score any method's poses against ground truth (:func:`geoloc.evaluation.score`)."""

from __future__ import annotations

import argparse

from geoloc.cli.common import (
    Subparsers,
    add_out_argument,
    add_scene_arguments,
    add_split_argument,
)


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "score",
        help="score estimated poses (TUM files, hloc pose lists) with geoloc eval's metrics",
        description="Every ground-truth frame counts: one without an estimate is a failure. "
        "Writes metrics.json, report.md and plots/ as geoloc eval does.",
    )
    p.add_argument(
        "--estimates",
        required=True,
        help="a TUM file, a folder of TUM files (one per sequence, e.g. eval's predictions/), "
        "or a pose list 'name qw qx qy qz tx ty tz' (world-to-camera, as hloc writes)",
    )
    truth = p.add_argument_group("ground truth: a file or a scene")
    truth.add_argument(
        "--ground-truth", metavar="FILE_OR_DIR", help="a TUM file or folder, or a pose list"
    )
    add_scene_arguments(truth, required=False, scene_help="scene name (its ground truth)")
    add_split_argument(truth, "test", "the scene's split to score (default test)")
    p.add_argument(
        "--format",
        choices=["auto", "tum", "list"],
        default="auto",
        help="format of --estimates (default: from its first line)",
    )
    p.add_argument(
        "--source-frame",
        action="store_true",
        help="the estimates are in the frame of an imported scene's source (COLMAP model, "
        "transforms.json): apply the import's scale and gravity rotation first",
    )
    p.add_argument("--label", help="the method's name in the report (default: the file's stem)")
    p.add_argument("--no-plots", action="store_true", help="write metrics and report only")
    add_out_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json
    import math
    import sys

    from geoloc.evaluation.scoring import finite_or_null, score

    m = score(
        estimates=args.estimates,
        out=args.out,
        ground_truth=args.ground_truth,
        dataset=args.dataset,
        root=args.root,
        scene=args.scene,
        split=args.split,
        format=args.format,
        source_frame=args.source_frame,
        label=args.label,
        plots=not args.no_plots,
    ).metrics
    keys = ("frames", "missing", "median_translation_m", "median_rotation_deg", "recall")
    shown = {k: m[k] for k in keys} | {"translation_unit": m["translation_unit"]}
    infinite = [k for k, v in shown.items() if isinstance(v, float) and math.isinf(v)]
    if infinite:
        # JSON has no infinity: the keys are null, named, and the reason goes to stderr.
        shown["infinite"] = infinite
        print(
            f"geoloc score: {', '.join(infinite)} null: infinite, because {m['missing']} of "
            f"{m['frames']} frames have no estimate (a missing frame's error is infinite)",
            file=sys.stderr,
        )
    print(json.dumps(finite_or_null(shown), allow_nan=False))
    return 0
