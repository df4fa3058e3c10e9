"""``geoloc eval``: evaluate a trained model on a scene (:func:`geoloc.evaluation.evaluate`)."""

from __future__ import annotations

import argparse

from geoloc.cli.common import Subparsers
from geoloc.data.registry import DATASETS


def add(sub: Subparsers) -> None:
    p = sub.add_parser("eval", help="evaluate a trained model on a scene's test split")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--run", help="run folder (uses best.pt, else last.pt)")
    which.add_argument("--checkpoint", help="checkpoint file")
    p.add_argument("--dataset", required=True, choices=list(DATASETS))
    p.add_argument("--root", required=True, help="dataset root folder")
    p.add_argument("--scene", required=True, help="scene name")
    p.add_argument(
        "--pgo",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="test-time PGO (default: on for lsg full, off otherwise)",
    )
    p.add_argument(
        "--pgo-alpha",
        type=float,
        nargs="+",
        metavar="A",
        help="alpha of eq. (4); several values are swept",
    )
    p.add_argument(
        "--pgo-scope",
        choices=["clip", "sequence"],
        help="solve eq. (4) per clip (the config's default) or over each whole sequence",
    )
    p.add_argument(
        "--pgo-robust",
        choices=["huber", "cauchy"],
        help="robust kernel on the PGO priors (needs --pgo-robust-scale)",
    )
    p.add_argument(
        "--pgo-robust-scale",
        type=float,
        metavar="K",
        help="the kernel's scale: the weighted prior distance beyond which a prior is "
        "down-weighted (docs/posegraph.md)",
    )
    p.add_argument("--attention", action="store_true", help="save attention maps of sample frames")
    p.add_argument(
        "--split",
        choices=["test", "val", "train"],
        default="test",
        help="evaluate the test split (default), the validation sequences (where "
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
    p.add_argument("--out", required=True, help="output folder")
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
        pgo_alpha=args.pgo_alpha,
        pgo_options={
            key: value
            for key, value in (
                ("scope", args.pgo_scope),
                ("robust", args.pgo_robust),
                ("robust_scale", args.pgo_robust_scale),
            )
            if value is not None
        },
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
