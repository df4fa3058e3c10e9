"""The demo's comparison over several seeds: per-method median errors and the paper's ratios.

Each seed renders its own synthetic scene and trains every method with the same budget
(``geoloc.demo.DemoBudget``). The last line printed is one JSON object:
``{"seeds": [...], "methods": {name: {"median_translation_m": [...], ...}},
"full_over_posenet": r, "full_over_basic": r, "content_over_basic": r, ...}`` where each
ratio is the mean over seeds of the ratio of median translation errors.

    .venv/bin/python benchmarks/ablation.py [--seeds 0 1 2] [--out DIR] [--steps N]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

from geoloc.demo import DemoBudget, ablation_summary, run_demo


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--out", type=Path, help="keep each seed's demo output here")
    parser.add_argument("--steps", type=int, help="optimizer steps per method")
    args = parser.parse_args()

    budget = DemoBudget()
    if args.steps is not None:
        budget = dataclasses.replace(budget, steps=args.steps)
    out = args.out or Path(tempfile.mkdtemp(prefix="geoloc-ablation-"))
    results, started = [], time.perf_counter()
    for seed in args.seeds:
        print(f"[ablation] seed {seed}", file=sys.stderr, flush=True)
        results.append(
            run_demo(
                out / f"seed{seed}",
                seed=seed,
                budget=budget,
                progress=False,
                log=lambda s: print(s, file=sys.stderr, flush=True),
            )
        )
    summary = ablation_summary(results)
    line = {
        "seeds": args.seeds,
        "steps": budget.steps,
        "methods": summary["methods"],
        **{name: r["mean"] for name, r in summary["ratios"].items()},
        "per_seed_ratios": {name: r["per_seed"] for name, r in summary["ratios"].items()},
        "wall_s": time.perf_counter() - started,
        "out": str(out),
    }
    print(json.dumps(line))
    return 0


if __name__ == "__main__":
    sys.exit(main())
