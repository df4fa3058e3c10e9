"""``geoloc reproduce``: the paper's table from a dataset folder (:func:`geoloc.paper.reproduce.reproduce`)."""

from __future__ import annotations

import argparse

from geoloc.cli.common import Subparsers, add_out_argument, add_root_argument
from geoloc.runtime.config import MODEL_NAMES

BENCHMARKS = ("7scenes", "cambridge", "robotcar")  # geoloc.paper.reproduce.BENCHMARKS


def _names(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"expected comma-separated names, got {text!r}")
    return names


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "reproduce",
        help="train and evaluate every scene and method; the table beside the paper's",
        description="Prepare, train (the paper's configs) and evaluate each scene with "
        "PoseNet, MapNet and SeqRelocNet, then write OUT/table.md and OUT/table.json beside "
        "the paper's published figures. Run again to resume where it stopped.",
    )
    p.add_argument("benchmark", choices=BENCHMARKS)
    add_root_argument(p)
    add_out_argument(p, "folder for runs, evaluations and the table")
    p.add_argument("--scenes", type=_names, help="comma-separated scenes (default: all)")
    p.add_argument(
        "--methods",
        type=_names,
        help=f"comma-separated methods among {','.join(MODEL_NAMES)} (default: all)",
    )
    p.add_argument(
        "--tiny", action="store_true", help="tiny networks, a few steps: a smoke test of the path"
    )
    p.add_argument("--configs", help="folder of the paper's configs (default: the repository's)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json
    import sys

    from geoloc.paper.reproduce import reproduce

    table = reproduce(
        args.benchmark,
        args.root,
        args.out,
        scenes=args.scenes,
        methods=args.methods,
        tiny=args.tiny,
        configs=args.configs,
        log=lambda line: print(line, file=sys.stderr),
    )
    print(json.dumps({"table": f"{args.out}/table.md", "rows": len(table["rows"])}))
    return 0
