"""The ``geoloc`` command: argument parsing only; each subcommand calls one library entry point.

Each subcommand is a pair: ``_add_NAME(subparsers)`` declares its arguments and sets
``func`` to ``_run_NAME(args) -> int``, which imports its layer lazily (so ``geoloc --help``
stays fast) and calls one library function. The choices of ``--dataset``, ``--model`` and
``--variant`` are the registries' names: :data:`geoloc.data.DATASETS`, the config's
``MODEL_NAMES`` (those of :data:`geoloc.models.MODELS`, without importing the networks) and
:data:`geoloc.engine.variants.VARIANTS`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from geoloc._version import __version__
from geoloc.data.registry import DATASETS
from geoloc.engine.config import MODEL_NAMES
from geoloc.engine.variants import VARIANTS


class UsageError(Exception):
    """Bad user input found by a library entry point; printed without a traceback."""


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="geoloc",
        description="Camera relocalization from image sequences (Local Supports Global, ICCV 2019).",
    )
    parser.add_argument("--version", action="version", version=f"geoloc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in _SUBCOMMANDS:
        add(sub)
    return parser


def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected WIDTHxHEIGHT such as 160x120, got {text!r}"
        ) from None
    return width, height


def _add_synth(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "synth",
        help="render a synthetic scene in the 7-Scenes format at OUT/NAME",
        description="Options left out take geoloc.data.synth.SynthConfig's defaults "
        "(docs/datasets.md, 'Synthetic scenes').",
    )
    p.add_argument("--out", required=True, help="parent folder of the scene")
    p.add_argument("--name", help="scene folder name (default synth)")
    p.add_argument("--seed", type=int, help="random seed (default 0)")
    p.add_argument("--size", type=_size, metavar="WxH", help="image size (default 160x120)")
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
    p.set_defaults(func=_run_synth)


def _run_synth(args: argparse.Namespace) -> int:
    from geoloc.data.synth import synthesize_scene

    skip = {"command", "func", "out", "overwrite"}
    options = {k: v for k, v in vars(args).items() if k not in skip and v is not None}
    print(synthesize_scene(args.out, overwrite=args.overwrite, **options))
    return 0


def _add_inspect(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("inspect", help="validate a dataset scene and print a JSON summary")
    p.add_argument("--dataset", required=True, choices=list(DATASETS))
    p.add_argument("--root", required=True, help="dataset root folder")
    p.add_argument("--scene", required=True, help="scene name (RobotCar: loop, full, full1..full8)")
    p.add_argument("--steps", type=int, default=7, help="clip length that must fit (default 7)")
    p.set_defaults(func=_run_inspect)


def _run_inspect(args: argparse.Namespace) -> int:
    import json

    from geoloc.data import inspect_scene

    print(json.dumps(inspect_scene(args.dataset, args.root, args.scene, steps=args.steps)))
    return 0


def _add_prepare(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("prepare", help="preprocess a dataset (demosaic, resize, ground truth)")
    p.add_argument("dataset", choices=["robotcar"])
    p.add_argument("--root", required=True, help="folder holding the traverse (date) folders")
    p.add_argument(
        "--date",
        action="extend",
        nargs="+",
        default=None,
        help="traverse(s) to prepare, e.g. 2014-06-26-08-53-56 (default: every one under --root)",
    )
    p.add_argument("--size", type=int, default=256, help="shorter image side after resizing")
    p.add_argument("--workers", type=int, default=2, help="threads demosaicing in parallel")
    p.set_defaults(func=_run_prepare)


def _run_prepare(args: argparse.Namespace) -> int:
    import json

    from geoloc.data import prepare_robotcar

    report = prepare_robotcar(args.root, args.date, size=args.size, workers=args.workers)
    print(json.dumps(report))
    return 0


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train a model; checkpoints and logs go to --out")
    p.add_argument("--dataset", required=True, choices=list(DATASETS))
    p.add_argument("--root", required=True, help="dataset root folder")
    p.add_argument("--scene", required=True, help="scene name")
    p.add_argument("--model", required=True, choices=MODEL_NAMES)
    p.add_argument("--variant", choices=list(VARIANTS), help="ablation (lsg)")
    p.add_argument("--config", help="YAML config (see configs/ and docs/training.md)")
    p.add_argument("--out", required=True, help="run folder (RUN_DIR)")
    length = p.add_mutually_exclusive_group()
    length.add_argument("--max-steps", type=int, help="stop after this many optimizer steps")
    length.add_argument("--epochs", type=int, help="number of epochs (overrides the config)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.set_defaults(func=_run_train)


def _run_train(args: argparse.Namespace) -> int:
    import json

    from geoloc.engine import NonFiniteLossError, train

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


def _add_eval(sub: argparse._SubParsersAction) -> None:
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
    p.add_argument("--attention", action="store_true", help="save attention maps of sample frames")
    p.add_argument(
        "--split",
        choices=["test", "val", "train"],
        default="test",
        help="evaluate the test split (default), the validation sequences (where "
        "hyperparameters such as --pgo-alpha are chosen) or the training sequences "
        "(the generalization gap)",
    )
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=_run_eval)


def _run_eval(args: argparse.Namespace) -> int:
    import json

    from geoloc.engine import evaluate

    m = evaluate(
        dataset=args.dataset,
        root=args.root,
        scene=args.scene,
        out=args.out,
        run=args.run,
        checkpoint=args.checkpoint,
        pgo=args.pgo,
        pgo_alpha=args.pgo_alpha,
        attention=args.attention,
        split=args.split,
    ).metrics
    print(
        json.dumps(
            {
                k: m[k]
                for k in (
                    "frames",
                    "median_translation_m",
                    "median_rotation_deg",
                    "mean_translation_m",
                    "mean_rotation_deg",
                )
            }
        )
    )
    return 0


def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="render a synthetic scene, train and evaluate PoseNet, MapNet and SeqRelocNet "
        "(basic, content, full) with the same budget, and write a side-by-side report",
    )
    p.add_argument("--out", default="demo-out", help="output folder (default: demo-out)")
    p.add_argument("--seed", type=int, default=0, help="scene and training seed (default: 0)")
    p.add_argument("--steps", type=int, help="optimizer steps per method (default: the demo's)")
    p.add_argument("--quiet", action="store_true", help="no per-step progress lines")
    p.set_defaults(func=_run_demo)


def _run_demo(args: argparse.Namespace) -> int:
    import dataclasses

    from geoloc.demo import DemoBudget, run_demo

    budget = DemoBudget()
    if args.steps is not None:
        if args.steps < 1:
            raise UsageError(f"--steps: expected a positive number, got {args.steps}")
        budget = dataclasses.replace(budget, steps=args.steps)
    run_demo(args.out, seed=args.seed, budget=budget, progress=not args.quiet)
    return 0


_SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    _add_synth,
    _add_inspect,
    _add_prepare,
    _add_train,
    _add_eval,
    _add_demo,
]


def main(argv: Sequence[str] | None = None) -> int:
    parser = _build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (UsageError, ValueError, FileNotFoundError, NotADirectoryError) as err:
        print(f"geoloc {args.command}: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"geoloc {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
