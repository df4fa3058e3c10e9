"""``geoloc train``: train a model into a run folder (:func:`geoloc.training.train`)."""

from __future__ import annotations

import argparse

from geoloc.cli.common import Subparsers, UsageError, add_out_argument, add_scene_arguments
from geoloc.runtime.config import MODEL_NAMES
from geoloc.runtime.variants import VARIANTS


def add(sub: Subparsers) -> None:
    p = sub.add_parser("train", help="train a model; checkpoints and logs go to --out")
    add_scene_arguments(p)
    p.add_argument("--model", required=True, choices=MODEL_NAMES)
    p.add_argument("--variant", choices=list(VARIANTS), help="ablation (lsg)")
    p.add_argument("--config", help="YAML config (see configs/ and docs/training.md)")
    add_out_argument(p, "run folder (RUN_DIR)")
    length = p.add_mutually_exclusive_group()
    length.add_argument("--max-steps", type=int, help="stop after this many optimizer steps")
    length.add_argument("--epochs", type=int, help="number of epochs (overrides the config)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json

    from geoloc.training import NonFiniteLossError, train

    try:
        r = train(
            args.config,
            dataset=args.dataset,
            root=args.root,
            scene=args.scene,
            out=args.out,
            model=args.model,
            variant=args.variant,
            max_steps=args.max_steps,
            epochs=args.epochs,
            resume=args.resume,
        )
    except NonFiniteLossError as err:
        raise UsageError(str(err)) from err
    print(
        json.dumps(
            {
                "run_dir": str(r.run_dir),
                "step": r.step,
                "epoch": r.epoch,
                "last": str(r.last_checkpoint),
                "best": r.best,
                "loss": r.final_loss,
            }
        )
    )
    return 0
