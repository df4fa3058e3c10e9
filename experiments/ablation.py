"""The demo's comparison over several seeds: per-method median errors and the paper's ratios.

Each seed renders its own synthetic scene and trains every method with the same budget
(``geoloc.paper.demo.DemoBudget``), into ``OUT/seedN`` (a ``geoloc demo`` folder each). The last
line printed is one JSON object: ``{"seeds": [...], "methods": {name: {"median_translation_m":
[...], ...}}, "full_over_posenet": r, "full_over_basic": r, "content_over_basic": r, ...,
"tours": {ratio: r, ...}, "walks": {...}, "lookalike_frames": {...}}``; each ratio is the
mean over seeds of the ratio of median translation errors, over all test frames, and under
``tours`` / ``walks`` / ``lookalike_frames`` over the test sequences that tour the room, those
that are look-alike walks, and the frames that look into one of the two identical alcoves.
``mean_error_ratios`` holds the same ratios of *mean* translation errors over all test
frames (the paper's ablation table reports means). Rotation stands beside translation:
``rotation_ratios`` (median rotation errors, all frames), ``mean_rotation_ratios`` and, under
``rotation``, each subset's ratios of median rotation errors; ``methods`` lists each method's
median and mean errors, translation and rotation, per seed.

``--uncertainty`` trains PoseNet and SeqRelocNet basic and full with ``model.uncertainty``
instead (``geoloc.paper.demo.UNCERTAINTY_METHODS``, or those of them ``--methods`` names;
``--uncertainty --with-baselines`` also the demo's own methods, or those ``--methods`` names,
for the ``unc_`` ratios; ``--methods`` alone may name either kind) and adds ``uncertainty``: per method with
per-frame scales and per seed, their calibration over all test frames (coverage within 1 and 2
scales, Spearman, AUSE and the random ordering's) and the sparsification on the look-alike
frames.

    .venv/bin/python experiments/ablation.py [--seeds 0 1 2] [--out DIR] [--steps N]
        [--methods posenet lsg-full ...] [--novel-views P MAX_T_M MAX_R_DEG] [--train-gap]
        [--gamma G] [--lsg-option KEY=JSON ...]
        [--uncertainty [--with-baselines]]
    .venv/bin/python experiments/ablation.py --summarize DIR   # re-read a finished run

``--novel-views`` trains every method with ``data.novel_views`` (probability, largest offset
in metres and degrees; the fewest valid pixels 0.6); ``--train-gap`` also evaluates each
trained method on its training sequences (``train_medians``: the generalization gap).
``--gamma`` sets the initial rotation weight of every term but ``L_joint``;
``--lsg-option memory='"cell"'`` passes a constructor option to every SeqRelocNet
(``model.options``).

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

from geoloc.evaluation import evaluate
from geoloc.paper.demo import (
    DEMO_METHODS,
    SUBSETS,
    UNCERTAINTY_METHODS,
    DemoBudget,
    ablation_summary,
    run_demo,
)


def _log(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _train_medians(seed_dir: Path, methods: tuple, *, fresh: bool) -> dict[str, dict]:
    """Each trained method's errors on its own training sequences (``eval --split train``)."""
    out = {}
    for m in methods:
        if not m.trains:
            continue
        target = seed_dir / "eval_train" / m.name
        if fresh or not (target / "metrics.json").is_file():
            evaluate(
                dataset="7scenes",
                root=seed_dir / "scene",
                scene="synth",
                out=target,
                run=seed_dir / "runs" / m.name,
                pgo=m.pgo,
                plots=False,
                split="train",
            )
        metrics = json.loads((target / "metrics.json").read_text())
        out[m.name] = {k: metrics[k] for k in ("median_translation_m", "median_rotation_deg")}
    return out


def _per_method(per_seed: list[dict[str, dict]]) -> dict[str, dict[str, list[float]]]:
    names = sorted({m for seed in per_seed for m in seed})
    return {
        m: {
            k: [s[m][k] for s in per_seed if m in s]
            for k in ("median_translation_m", "median_rotation_deg")
        }
        for m in names
    }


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
    names = [m.name for m in DEMO_METHODS + UNCERTAINTY_METHODS]
    parser.add_argument(
        "--methods",
        nargs="+",
        choices=names,
        help="the methods to run (default: the demo's; with --uncertainty, those with it)",
    )
    parser.add_argument(
        "--novel-views", type=float, nargs=3, metavar=("P", "MAX_T_M", "MAX_R_DEG"), default=None
    )
    parser.add_argument("--train-gap", action="store_true", help="also evaluate on train")
    parser.add_argument(
        "--lsg-option",
        action="append",
        default=[],
        metavar="KEY=JSON",
        help="a SeqRelocNet constructor option for the lsg methods (model.options), repeatable",
    )
    parser.add_argument(
        "--gamma",
        type=float,
        help="initial rotation weight gamma of every loss term but L_joint (default: the demo's)",
    )
    parser.add_argument(
        "--uncertainty",
        action="store_true",
        help="PoseNet and SeqRelocNet basic and full with model.uncertainty",
    )
    parser.add_argument(
        "--with-baselines",
        action="store_true",
        help="with --uncertainty: the demo's methods too, side by side",
    )
    args = parser.parse_args()
    chosen = set(args.methods or [])
    demo = tuple(m for m in DEMO_METHODS if not chosen or m.name in chosen)
    with_unc = tuple(m for m in UNCERTAINTY_METHODS if m.name in chosen)
    if args.uncertainty:
        with_unc = with_unc or UNCERTAINTY_METHODS
        if not args.with_baselines:
            demo = ()
        elif chosen and not any(m.name in chosen for m in DEMO_METHODS):
            demo = DEMO_METHODS
    elif chosen and not any(m.name in chosen for m in DEMO_METHODS):
        demo = ()
    methods = demo + with_unc
    if not methods:
        parser.error("--methods: no method to run")
    missing = {m.weights_of for m in methods if m.weights_of} - {m.name for m in methods}
    if missing:
        parser.error(f"--methods: {', '.join(sorted(missing))} trains the weights it evaluates")

    started = time.perf_counter()
    budget = DemoBudget()
    if args.steps is not None:
        budget = dataclasses.replace(budget, steps=args.steps)
    if args.gamma is not None:
        budget = dataclasses.replace(budget, gamma=args.gamma)
    if args.lsg_option:
        options = {}
        for item in args.lsg_option:
            key, sep, value = item.partition("=")
            if not sep:
                parser.error(f"--lsg-option {item}: expected KEY=JSON")
            try:
                options[key] = json.loads(value)
            except json.JSONDecodeError:
                parser.error(f'--lsg-option {item}: the value must be JSON (true, 0.5, "cell")')
        budget = dataclasses.replace(budget, lsg_options=options)
    if args.novel_views is not None:
        p, max_t, max_r = args.novel_views
        nv = {"probability": p, "max_translation_m": max_t, "max_rotation_deg": max_r}
        budget = dataclasses.replace(budget, novel_views={**nv, "min_valid_fraction": 0.6})
    out = args.summarize or args.out or Path(tempfile.mkdtemp(prefix="geoloc-ablation-"))
    results, subsets, train_medians = [], [], []
    for seed in args.seeds:
        seed_dir = out / f"seed{seed}"
        if args.summarize:
            seed_results = json.loads((seed_dir / "results.json").read_text())
        else:
            _log(f"[ablation] seed {seed}")
            seed_results = run_demo(
                seed_dir, seed=seed, budget=budget, methods=methods, progress=False, log=_log
            )
        if args.train_gap:
            train_medians.append(_train_medians(seed_dir, methods, fresh=not args.summarize))
        results.append(seed_results)
        subsets.append(json.loads((seed_dir / "subsets.json").read_text()))
    summary = ablation_summary(results, subsets)
    line = {
        "seeds": args.seeds,
        "steps": None if args.summarize else budget.steps,
        "methods": summary["methods"],
        **{name: r["mean"] for name, r in summary["ratios"].items()},
        "per_seed_ratios": {name: r["per_seed"] for name, r in summary["ratios"].items()},
        "rotation_ratios": {name: r["mean"] for name, r in summary["rotation_ratios"].items()},
        "mean_error_ratios": {name: r["mean"] for name, r in summary["mean_ratios"].items()},
        "mean_rotation_ratios": {
            name: r["mean"] for name, r in summary["mean_rotation_ratios"].items()
        },
        **{
            subset: {name: r["mean"] for name, r in summary["subset_ratios"][subset].items()}
            for subset in SUBSETS
        },
        "rotation": {
            subset: {
                name: r["mean"] for name, r in summary["subset_rotation_ratios"][subset].items()
            }
            for subset in SUBSETS
        },
        **({"train_medians": _per_method(train_medians)} if args.train_gap else {}),
        "novel_views": budget.novel_views or None,
        "gamma": budget.gamma,
        "lsg_options": budget.lsg_options or None,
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
