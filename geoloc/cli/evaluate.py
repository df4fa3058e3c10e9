"""``geoloc eval``: evaluate a trained model on a scene (:func:`geoloc.evaluation.evaluate`)."""

from __future__ import annotations

import argparse

from geoloc.cli.common import (
    Subparsers,
    add_out_argument,
    add_pgo_arguments,
    add_run_arguments,
    add_scene_arguments,
    add_split_argument,
    pgo_overrides,
)


def add(sub: Subparsers) -> None:
    p = sub.add_parser("eval", help="evaluate a trained model on a scene's test split")
    add_run_arguments(p)
    add_scene_arguments(p)
    add_pgo_arguments(p, sweep=True)
    p.add_argument("--attention", action="store_true", help="save attention maps of sample frames")
    add_split_argument(
        p,
        "test",
        "evaluate the test split (default), the validation sequences (where "
        "hyperparameters such as --pgo-alpha are chosen) or the training sequences "
        "(the generalization gap)",
    )
    p.add_argument(
        "--map",
        help="refine every pose against this scene map (geoloc map build; docs/mapping.md)",
    )
    p.add_argument(
        "--map-fusion",
        action="store_true",
        help="with --map: fuse the refined poses with the network's poses and VO edges over "
        "each sequence (SeqRelocNet)",
    )
    add_out_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json

    from geoloc.evaluation import evaluate

    m = evaluate(
        dataset=args.dataset,
        root=args.root,
        scene=args.scene,
        out=args.out,
        run=args.run,
        checkpoint=args.checkpoint,
        pgo=args.pgo,
        overrides=pgo_overrides(args),
        pgo_sweep=args.pgo_alpha if args.pgo_alpha and len(args.pgo_alpha) > 1 else None,
        attention=args.attention,
        split=args.split,
        scene_map=args.map,
        map_fusion=args.map_fusion,
    ).metrics
    printed = {
        k: m[k]
        for k in (
            "frames",
            "median_translation_m",
            "median_rotation_deg",
            "mean_translation_m",
            "mean_rotation_deg",
        )
    }
    if m["pgo"]["enabled"]:
        printed["pgo_windows"] = m["pgo"]["windows"]
        printed["pgo_converged_windows"] = m["pgo"]["converged_windows"]
    if "refinement" in m:
        printed["refined_fraction"] = m["refinement"]["refined_fraction"]
        printed["refine_ms_per_frame"] = m["refinement"]["ms_per_frame"]["total"]
    print(json.dumps(printed))
    return 0
