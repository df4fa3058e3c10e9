"""The demo's report: paper-style tables, side-by-side plots and the ratios between methods.

Errors are re-read from each method's written TUM files (``eval/METHOD/predictions`` against
``eval/METHOD/ground_truth``), so the tables describe exactly what was written. Besides all
test frames, every table and ratio is also given on three subsets (:data:`SUBSETS`): the
test sequences that are tours of the room, those that are look-alike walks along the far
wall, and the "look-alike frames" that ``scene.json`` lists as looking into one of the two
identical alcoves: a single image cannot tell which alcove it sees, a sequence can.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from matplotlib.figure import Figure

from geoloc.engine.plots import plot_cdf
from geoloc.engine.rundir import write_json
from geoloc.engine.tum import read_tum
from geoloc.geometry import error_summary, pose_errors

__all__ = [
    "RATIOS",
    "SUBSETS",
    "ablation_summary",
    "lookalike_frames",
    "subset_results",
    "write_demo_report",
]


RATIOS = {
    "full_over_posenet": ("lsg-full", "posenet"),
    "full_over_mapnet": ("lsg-full", "mapnet"),
    "full_over_basic": ("lsg-full", "lsg-basic"),
    "content_over_basic": ("lsg-content", "lsg-basic"),
    "pgo_over_nopgo": ("lsg-full", "lsg-full-nopgo"),
}
"""Ratio name -> (numerator, denominator) methods, compared by median translation error."""

SUBSETS = {
    "tours": "tour sequences",
    "walks": "look-alike walks",
    "lookalike_frames": "look-alike frames",
}
"""Subset of the test frames -> its name in the report."""

_PAPER = (
    "For context, the paper's 7-Scenes averages (median): PoseNet17 0.23 m, 8.12 deg; "
    "MapNet 0.21 m, 7.77 deg; LSG 0.19 m, 7.47 deg (Tables 1-2). Its ablation (supplementary) "
    "orders basic > content > full in error. Those are full-size networks trained for 200 "
    "epochs on real images; this demo trains narrow networks for minutes on a CPU."
)


def lookalike_frames(lookalike: dict[str, dict[str, list[int]]], sequence: str) -> np.ndarray:
    """Frame numbers of ``sequence`` that look into a look-alike alcove (may be empty).

    ``lookalike`` is :func:`geoloc.data.synth.read_lookalike_frames` of the scene.
    """
    frames = [i for alcove in lookalike.get(sequence, {}).values() for i in alcove]
    return np.unique(np.asarray(frames, dtype=int))


def _errors(eval_dir: Path) -> dict[str, dict[str, np.ndarray]]:
    """Per test sequence: stamps, predicted and true positions, translation and rotation errors."""
    out = {}
    for pred_file in sorted((eval_dir / "predictions").glob("*.txt")):
        stamps, pred = read_tum(pred_file)
        gt_stamps, gt = read_tum(eval_dir / "ground_truth" / pred_file.name)
        if not np.array_equal(stamps.numpy(), gt_stamps.numpy()):
            raise ValueError(f"{pred_file}: timestamps differ from the ground truth file's")
        t_err, r_err = pose_errors(pred, gt)
        out[pred_file.stem] = {
            "stamps": stamps.numpy().astype(int),
            "pred_t": pred.tensor()[:, :3].numpy(),
            "gt_t": gt.tensor()[:, :3].numpy(),
            "t_err": t_err.numpy(),
            "r_err": r_err.numpy(),
        }
    if not out:
        raise ValueError(f"{eval_dir / 'predictions'}: no prediction files")
    return out


def _subset_masks(
    sequence: str, stamps: np.ndarray, lookalike: dict, plans: dict[str, str]
) -> dict[str, np.ndarray]:
    plan = plans.get(sequence, "tour")
    return {
        "tours": np.full(stamps.shape, plan == "tour"),
        "walks": np.full(stamps.shape, plan == "walk"),
        "lookalike_frames": np.isin(stamps, lookalike_frames(lookalike, sequence)),
    }


def _subset_summaries(
    errs: dict[str, dict[str, np.ndarray]], lookalike: dict, plans: dict[str, str]
) -> dict[str, dict[str, Any] | None]:
    """Per subset, the error summary of its frames (``None`` when it has none)."""
    t: dict[str, list[np.ndarray]] = {name: [] for name in SUBSETS}
    r: dict[str, list[np.ndarray]] = {name: [] for name in SUBSETS}
    for seq, e in errs.items():
        for name, mask in _subset_masks(seq, e["stamps"], lookalike, plans).items():
            t[name].append(e["t_err"][mask])
            r[name].append(e["r_err"][mask])
    out: dict[str, dict[str, Any] | None] = {}
    for name in SUBSETS:
        t_all, r_all = np.concatenate(t[name]), np.concatenate(r[name])
        out[name] = (
            error_summary(torch.from_numpy(t_all), torch.from_numpy(r_all)) if t_all.size else None
        )
    return out


def subset_results(
    out: str | os.PathLike,
    methods: list[str],
    lookalike: dict[str, dict[str, list[int]]],
    plans: dict[str, str],
) -> dict[str, dict[str, dict[str, Any] | None]]:
    """Per method, per subset of :data:`SUBSETS`, the error summary of its written predictions.

    ``lookalike`` and ``plans`` are :func:`geoloc.data.synth.read_lookalike_frames` and
    :func:`geoloc.data.synth.read_sequence_plans` of the scene.
    """
    out = Path(out)
    return {m: _subset_summaries(_errors(out / "eval" / m), lookalike, plans) for m in methods}


def _fmt(m: dict[str, Any] | None, kind: str) -> str:
    if m is None:
        return "n/a"
    return f"{m[f'{kind}_translation_m']:.3f} m, {m[f'{kind}_rotation_deg']:.2f}°"


def _plot_trajectories(
    path: Path, errs: dict[str, dict[str, dict[str, np.ndarray]]], sequence: str
) -> Path:
    names = list(errs)
    cols = 3
    rows = (len(names) + cols - 1) // cols
    fig = Figure(figsize=(4.2 * cols, 3.8 * rows), layout="constrained")
    first = errs[names[0]][sequence]
    a, b = np.sort(np.argsort(np.ptp(first["gt_t"], axis=0))[-2:])
    vmax = float(max(np.percentile(errs[n][sequence]["t_err"], 95) for n in names))
    for k, name in enumerate(names):
        e = errs[name][sequence]
        ax = fig.add_subplot(rows, cols, k + 1)
        ax.plot(e["gt_t"][:, a], e["gt_t"][:, b], "k-", lw=1.0, label="ground truth")
        sc = ax.scatter(
            e["pred_t"][:, a],
            e["pred_t"][:, b],
            c=e["t_err"],
            s=5,
            cmap="viridis",
            vmin=0,
            vmax=vmax,
        )
        ax.set_title(f"{name}: median {np.median(e['t_err']):.2f} m", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("xyz"[a] + " (m)")
        ax.set_ylabel("xyz"[b] + " (m)")
    fig.colorbar(sc, ax=fig.axes, shrink=0.7, label="translation error (m)")
    fig.suptitle(f"{sequence}: predicted positions (top view) against ground truth")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=100)
    os.replace(tmp, path)
    return path


def _ratios(results: list[dict[str, Any]], key: str = "median_translation_m") -> dict[str, Any]:
    ratios: dict[str, Any] = {}
    for name, (num, den) in RATIOS.items():
        values = [r[num][key] / r[den][key] for r in results if r.get(num) and r.get(den)]
        if values:
            ratios[name] = {"per_seed": values, "mean": float(np.mean(values))}
    return ratios


def ablation_summary(
    results: list[dict[str, Any]],
    subsets: list[dict[str, dict[str, Any]]] | None = None,
) -> dict[str, Any]:
    """Per method, the median errors of each seed; per ratio, its value per seed and the mean.

    Ratios compare median translation errors (the issue's bar); ``mean_ratios`` compares the
    mean translation errors, the measure of the paper's own ablation table, where a few far
    outliers weigh in. ``subsets`` (one :func:`subset_results` per seed) adds, under
    ``subset_ratios``, the median ratios computed on each subset of :data:`SUBSETS` alone.
    """
    methods = sorted({m for r in results for m in r})
    per_method = {
        m: {
            "median_translation_m": [r[m]["median_translation_m"] for r in results if m in r],
            "median_rotation_deg": [r[m]["median_rotation_deg"] for r in results if m in r],
        }
        for m in methods
    }
    summary: dict[str, Any] = {
        "methods": per_method,
        "ratios": _ratios(results),
        "mean_ratios": _ratios(results, "mean_translation_m"),
    }
    if subsets is not None:
        summary["subset_ratios"] = {
            name: _ratios([{m: per.get(name) for m, per in seed.items()} for seed in subsets])
            for name in SUBSETS
        }
    return summary


def write_demo_report(
    out: str | os.PathLike,
    *,
    results: dict[str, dict[str, Any]],
    timings: dict[str, dict[str, float]],
    scene_meta: dict[str, Any],
    lookalike: dict[str, dict[str, list[int]]],
    plans: dict[str, str],
    budget: dict[str, Any],
    seed: int,
    total_s: float,
) -> Path:
    """Write ``out/report.md``, ``out/subsets.json`` (:func:`subset_results`) and
    ``out/plots/*.png``; returns the report's path."""
    out = Path(out)
    errs = {name: _errors(out / "eval" / name) for name in results}
    subsets = {name: _subset_summaries(e, lookalike, plans) for name, e in errs.items()}
    write_json(out / "subsets.json", subsets)
    sequences = sorted(next(iter(errs.values())))
    # Of the tours and of the walks, the sequence with the most look-alike frames shows the
    # point of the paper best.
    showcase = [
        max(group, key=lambda s: lookalike_frames(lookalike, s).size)
        for plan in ("tour", "walk")
        if (group := [s for s in sequences if plans.get(s, "tour") == plan])
    ]
    plots = [
        *(
            _plot_trajectories(out / "plots" / f"trajectories_{seq}.png", errs, seq)
            for seq in showcase
        ),
        plot_cdf(
            out / "plots" / "cdf.png",
            {
                name: (
                    np.concatenate([e["t_err"] for e in per.values()]),
                    np.concatenate([e["r_err"] for e in per.values()]),
                )
                for name, per in errs.items()
            },
            title="cumulative error distributions, all test frames",
        ),
    ]
    cfg = scene_meta["config"]
    splits = scene_meta["splits"]
    walks = {split: sum(plans.get(s) == "walk" for s in seqs) for split, seqs in splits.items()}
    summary = ablation_summary([results], [subsets])
    lines = [
        "# geoloc demo: sequence enhancement on a synthetic scene",
        "",
        f"Scene: `geoloc synth` seed {seed}, {cfg['size'][0]}x{cfg['size'][1]}, "
        + ", ".join(
            f"{len(splits.get(split, []))} {split} ({walks.get(split, 0)} look-alike "
            f"walk{'' if walks.get(split, 0) == 1 else 's'})"
            for split in ("train", "val", "test")
        )
        + f" sequences of {cfg['frames']} frames, hard cases {scene_meta['hard_cases']}.",
        f"Budget, the same for every method: {budget['steps']} Adam steps of "
        f"{budget['clips_per_step']} clips x {budget['clip_frames']} frames "
        f"(PoseNet: as many single frames), {budget['backbone']} at width {budget['width']}, "
        f"shorter side {budget['shorter_side']} px, lr {budget['lr']}, initial beta "
        f"{budget['beta']} / gamma {budget['gamma']} for every loss term but L_joint "
        f"(SeqRelocNet full: {budget['joint_beta']} / {budget['joint_gamma']}). "
        f"Total wall time {total_s / 60:.1f} min (scene rendering {timings['scene']['render_s']:.0f} s).",
        "",
        "## Comparison (median and mean over all test frames; median over each subset)",
        "",
        "| method | median | mean | "
        + " | ".join(f"median, {label}" for label in SUBSETS.values())
        + " | 10cm_10deg | train | eval |",
        "|---|---|---|" + "---|" * len(SUBSETS) + "---|---|---|",
    ]
    for name, m in results.items():
        t = timings.get(name, {})
        cells = [_fmt(subsets[name][subset], "median") for subset in SUBSETS]
        lines.append(
            f"| {name} | {_fmt(m, 'median')} | {_fmt(m, 'mean')} | " + " | ".join(cells) + " | "
            f"{m['recall'].get('10cm_10deg', float('nan')):.2f} | {t.get('train_s', 0):.0f} s | "
            f"{t.get('eval_s', 0):.0f} s |"
        )
    lines += ["", "## Per test sequence (median translation, rotation)", ""]
    lines.append(
        "| method | " + " | ".join(f"{s} ({plans.get(s, 'tour')})" for s in sequences) + " |"
    )
    lines.append("|---|" + "---|" * len(sequences))
    for name, m in results.items():
        cells = [_fmt(m["sequences"][s], "median") for s in sequences]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Ratios of median translation error (all test frames; each subset)",
        "",
    ]
    for name, r in summary["ratios"].items():
        num, den = RATIOS[name]
        parts = []
        for subset, label in SUBSETS.items():
            ratio = summary["subset_ratios"][subset].get(name)
            parts.append(f"{label} {ratio['mean']:.3f}" if ratio else f"{label} n/a")
        mean_error = summary["mean_ratios"][name]["mean"]
        lines.append(
            f"- `{name}` ({num} / {den}): {r['mean']:.3f}; "
            + "; ".join(parts)
            + f" (ratio of mean errors, all frames: {mean_error:.3f})"
        )
    lines += ["", _PAPER, "", "## Plots", ""]
    lines += [f"![{p.stem}](plots/{p.name})" for p in plots]
    lines += [
        "",
        "Each method's own report, metrics.json, TUM predictions and per-sequence plots are in "
        "`eval/METHOD/`; its checkpoints and training logs in `runs/METHOD/`.",
        "",
    ]
    path = out / "report.md"
    tmp = path.with_name(".report.md.tmp")
    tmp.write_text("\n".join(lines))
    os.replace(tmp, path)
    return path
