"""Where the predicted log-scales of trained ``model.uncertainty`` runs sit against their floor.

For each run folder, predicts every frame of the training and the test split (no PGO) and
reports, per split and per kind (``s_t``, ``s_r``), the minimum, the 1st, 50th and 99th
percentiles and the fraction of frames within 0.5 of :data:`geoloc.models.heads.LOG_SCALE_MIN`
(a collapse would pile the training frames up there). The last line printed is one JSON
object ``{"floor": -6.0, "runs": {RUN: {"train": {"s_t": {...}, "s_r": {...}}, "test": ...}}}``.

    .venv/bin/python experiments/log_scale_floor.py --root SCENE_ROOT --scene NAME RUN [RUN ...]

The demo's runs: ``--root OUT/seedN/scene --scene synth OUT/seedN/runs/posenet-unc ...``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from geoloc.evaluation import evaluate
from geoloc.models.heads import LOG_SCALE_MIN


def _stats(s: np.ndarray) -> dict[str, float]:
    return {
        "min": float(s.min()),
        "p1": float(np.percentile(s, 1)),
        "p50": float(np.percentile(s, 50)),
        "p99": float(np.percentile(s, 99)),
        "near_floor": float(np.mean(s < LOG_SCALE_MIN + 0.5)),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, required=True)
    parser.add_argument("--scene", required=True)
    parser.add_argument("--dataset", default="7scenes")
    parser.add_argument("runs", type=Path, nargs="+")
    args = parser.parse_args()
    out: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for run in args.runs:
            out[str(run)] = {}
            for split in ("train", "test"):
                ev = evaluate(
                    dataset=args.dataset,
                    root=args.root,
                    scene=args.scene,
                    out=Path(tmp) / run.name / split,
                    run=run,
                    pgo=False,
                    plots=False,
                    split=split,
                )
                scales = [p.log_scale for p in ev.predictions.values()]
                if any(s is None for s in scales):
                    raise SystemExit(f"{run}: not a model.uncertainty run")
                s = torch.cat([x for x in scales if x is not None]).numpy()
                out[str(run)][split] = {"s_t": _stats(s[:, 0]), "s_r": _stats(s[:, 1])}
                print(f"{run} {split}: {out[str(run)][split]}", file=sys.stderr, flush=True)
    print(json.dumps({"floor": LOG_SCALE_MIN, "runs": out}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
