"""The demo's comparison over several seeds: per-method median errors and the paper's ratios.

Each seed renders its own synthetic scene and trains every method with the same budget
(``geoloc.demo.DemoBudget``), into ``OUT/seedN`` (a ``geoloc demo`` folder each). The last
line printed is one JSON object: ``{"seeds": [...], "methods": {name: {"median_translation_m":
[...], ...}}, "full_over_posenet": r, "full_over_basic": r, "content_over_basic": r, ...,
"tours": {ratio: r, ...}, "walks": {...}, "lookalike_frames": {...}}``; each ratio is the
mean over seeds of the ratio of median translation errors, over all test frames, and under
``tours`` / ``walks`` / ``lookalike_frames`` over the test sequences that tour the room, those
that are look-alike walks, and the frames that look into one of the two identical alcoves.
``mean_error_ratios`` holds the same ratios of *mean* translation errors over all test
frames (the paper's ablation table reports means).

``--uncertainty`` trains PoseNet and SeqRelocNet full with ``model.uncertainty`` instead
(``geoloc.demo.UNCERTAINTY_METHODS``; ``--uncertainty --with-baselines`` also the demo's own
methods, for the ``unc_`` ratios) and adds ``uncertainty``: per method with
per-frame scales and per seed, their calibration over all test frames (coverage within 1 and 2
scales, Spearman, AUSE and the random ordering's) and the sparsification on the look-alike
frames.

    .venv/bin/python benchmarks/ablation.py [--seeds 0 1 2] [--out DIR] [--steps N] [--uncertainty]
    .venv/bin/python benchmarks/ablation.py --summarize DIR   # re-read a finished run

Each seed's numbers are those its demo wrote (``results.json``, ``subsets.json``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

from geoloc.demo import (
    DEMO_METHODS,
    SUBSETS,
    UNCERTAINTY_METHODS,
    DemoBudget,
    ablation_summary,
    run_demo,
)


def _log(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _calibration(metrics: dict, lookalike: dict | None) -> dict:
    """One method's calibration figures of one seed (translation and rotation)."""
    out = {}
    for kind in ("translation", "rotation"):
        c = metrics["uncertainty"][kind]
        row = {
            "coverage_1": c["coverage"]["1"],
            "coverage_2": c["coverage"]["2"],
            "spearman": c["spearman"],
            "ause": c["sparsification"]["ause"],
            "ause_random": c["sparsification"]["ause_random"],
        }
        if lookalike and "uncertainty" in lookalike:
            u = lookalike["uncertainty"][kind]
            row["lookalike"] = {
                "spearman": u["spearman"],
                "ause": u["sparsification"]["ause"],
                "ause_random": u["sparsification"]["ause_random"],
                "curve": u["sparsification"]["curve"],
                "oracle": u["sparsification"]["oracle"],
            }
        out[kind] = row
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--out", type=Path, help="keep each seed's demo output here")
    parser.add_argument("--steps", type=int, help="optimizer steps per method")
    parser.add_argument(
        "--summarize", type=Path, metavar="DIR", help="summarize DIR/seedN of an earlier run"
    )
    parser.add_argument(
        "--uncertainty",
        action="store_true",
        help="PoseNet and SeqRelocNet full with model.uncertainty",
    )
    parser.add_argument(
        "--with-baselines",
        action="store_true",
        help="with --uncertainty: the demo's methods too, side by side",
    )
    args = parser.parse_args()

    started = time.perf_counter()
    budget = DemoBudget()
    if args.steps is not None:
        budget = dataclasses.replace(budget, steps=args.steps)
    out = args.summarize or args.out or Path(tempfile.mkdtemp(prefix="geoloc-ablation-"))
    results, subsets = [], []
    for seed in args.seeds:
        seed_dir = out / f"seed{seed}"
        if args.summarize:
            seed_results = json.loads((seed_dir / "results.json").read_text())
        else:
            _log(f"[ablation] seed {seed}")
            methods = DEMO_METHODS
            if args.uncertainty:
                methods = UNCERTAINTY_METHODS
                if args.with_baselines:
                    methods = DEMO_METHODS + UNCERTAINTY_METHODS
            seed_results = run_demo(
                seed_dir, seed=seed, budget=budget, methods=methods, progress=False, log=_log
            )
        results.append(seed_results)
        subsets.append(json.loads((seed_dir / "subsets.json").read_text()))
    summary = ablation_summary(results, subsets)
    line = {
        "seeds": args.seeds,
        "steps": None if args.summarize else budget.steps,
        "methods": summary["methods"],
        **{name: r["mean"] for name, r in summary["ratios"].items()},
        "per_seed_ratios": {name: r["per_seed"] for name, r in summary["ratios"].items()},
        "mean_error_ratios": {name: r["mean"] for name, r in summary["mean_ratios"].items()},
        **{
            subset: {name: r["mean"] for name, r in summary["subset_ratios"][subset].items()}
            for subset in SUBSETS
        },
        "uncertainty": {
            method: [
                _calibration(r[method], s[method]["lookalike_frames"])
                for r, s in zip(results, subsets, strict=True)
            ]
            for method in sorted(results[0])
            if "uncertainty" in results[0][method]
        },
        "wall_s": time.perf_counter() - started,
        "out": str(out),
    }
    print(json.dumps(line))
    return 0


if __name__ == "__main__":
    sys.exit(main())
