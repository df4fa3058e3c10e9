"""Test-time PGO variants on one trained ``lsg`` run: how much each improves on no PGO.

Evaluates the run (``geoloc.engine.evaluate``, the same as ``geoloc eval``) once per variant:
``clip`` (the config's default: eq. (4) per clip), ``clip-huber``, ``clip-cauchy``,
``sequence`` (one chain per sequence, bridge clips for the cross-clip VO edges), and
``sequence-huber`` / ``sequence-cauchy``. Each variant's ratios are errors with PGO over errors
without (``pgo_over_nopgo``): median and mean translation, median and mean rotation.

Why PGO can or cannot help is measured beside it on the predictions without PGO:
``shared_error_fraction`` is the share of the squared translation error that is common to all
frames of a clip (the clip-mean error vector; VO edges fix relative poses only, so no
weighting of eq. (4) can remove that part), and ``relative_error_m`` the median error of the
motion between consecutive frames (of each interleaved subsequence) without and with PGO.

    .venv/bin/python benchmarks/pgo_variants.py --run RUN --root ROOT --scene NAME
        [--dataset 7scenes] [--robust-scale K] [--sequence-iterations N]

The last line printed is one JSON object: ``{"run": ..., "variants": {name: {ratios...,
"converged_windows", "windows"}}, "shared_error_fraction": f, "relative_error_m": {...}}``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from geoloc.data import eval_windows
from geoloc.engine import evaluate
from geoloc.engine.config import load_config
from geoloc.engine.evaluation import Evaluation

KEYS = {
    "median_translation": "median_translation_m",
    "mean_translation": "mean_translation_m",
    "median_rotation": "median_rotation_deg",
    "mean_rotation": "mean_rotation_deg",
}


def _variants(scale: float, iterations: int) -> dict[str, dict[str, Any]]:
    seq = {"scope": "sequence", "max_iterations": iterations}
    return {
        "clip": {},
        "clip-huber": {"robust": "huber", "robust_scale": scale},
        "clip-cauchy": {"robust": "cauchy", "robust_scale": scale},
        "sequence": seq,
        "sequence-huber": seq | {"robust": "huber", "robust_scale": scale},
        "sequence-cauchy": seq | {"robust": "cauchy", "robust_scale": scale},
    }


def _shared_fraction(ev: Evaluation, steps: int, skip: int) -> float:
    """Share of the squared error that the clip-mean error vector holds (clips as eval tiles)."""
    shared = total = 0.0
    for p in ev.predictions.values():
        err = (p.poses.tensor()[:, :3] - p.ground_truth.tensor()[:, :3]).double()
        windows, _ = eval_windows(len(err), steps, skip)
        for w in windows:
            e = err[w]
            shared += float(len(w) * e.mean(0).square().sum())
            total += float(e.square().sum())
    return shared / total


def _relative_error(ev: Evaluation, skip: int) -> float:
    """Median |(t_{i+k} - t_i) - (gt_{i+k} - gt_i)| over all consecutive pairs, metres."""
    out = []
    for p in ev.predictions.values():
        t, g = p.poses.tensor()[:, :3], p.ground_truth.tensor()[:, :3]
        out.append(((t[skip:] - t[:-skip]) - (g[skip:] - g[:-skip])).norm(dim=1))
    return float(torch.cat(out).median())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--root", type=Path, required=True)
    parser.add_argument("--scene", required=True)
    parser.add_argument("--dataset", default="7scenes")
    parser.add_argument("--robust-scale", type=float, default=6.0)
    parser.add_argument("--sequence-iterations", type=int, default=500)
    args = parser.parse_args()

    started = time.perf_counter()
    cfg = load_config(args.run / "config.yaml")
    steps, skip = cfg.data.steps, cfg.data.skip
    variants: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="geoloc-pgo-variants-") as tmp:

        def run(name: str, pgo: bool, options: dict[str, Any]) -> Evaluation:
            print(f"[pgo_variants] {name}", file=sys.stderr, flush=True)
            return evaluate(
                dataset=args.dataset,
                root=args.root,
                scene=args.scene,
                out=Path(tmp) / name,
                run=args.run,
                pgo=pgo,
                pgo_options=options,
                plots=False,
            )

        raw = run("without_pgo", False, {})
        shared = _shared_fraction(raw, steps, skip)
        relative = {"without_pgo": _relative_error(raw, skip)}
        for name, options in _variants(args.robust_scale, args.sequence_iterations).items():
            ev = run(name, True, options)
            m = ev.metrics
            variants[name] = {k: m[key] / raw.metrics[key] for k, key in KEYS.items()} | {
                "converged_windows": m["pgo"]["converged_windows"],
                "windows": m["pgo"]["windows"],
                "mean_iterations": m["pgo"]["mean_iterations"],
            }
            relative[name] = _relative_error(ev, skip)
    variants["without_pgo"] = {key: raw.metrics[key] for key in KEYS.values()}
    print(
        json.dumps(
            {
                "run": str(args.run),
                "robust_scale": args.robust_scale,
                "variants": variants,
                "shared_error_fraction": shared,
                "relative_error_m": relative,
                "wall_s": time.perf_counter() - started,
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
