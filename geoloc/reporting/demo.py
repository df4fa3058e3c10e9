"""The demo's report: paper-style tables, side-by-side plots and the ratios between methods.

It draws what :mod:`geoloc.paper.demo` hands it, all in memory: each method's metrics, the frames of
each test sequence (:class:`~geoloc.reporting.SequenceErrors`), the summaries on the subsets
of the test frames (tours, look-alike walks, look-alike frames) and the ratios between methods
(:func:`geoloc.paper.demo.ablation_summary`). Which subsets and ratios there are, and what they are
called, comes with them (``subset_labels``, ``ratio_methods``).

``OUT/`` receives ``plots/trajectories_SEQUENCE.png`` (every method's predicted positions
side by side, for each ``showcase`` sequence), ``plots/cdf.png`` (every method's error CDFs)
and ``report.md``.

Which function to use: :func:`write_demo_report`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from geoloc.io import write_text
from geoloc.reporting.evaluation import SequenceErrors
from geoloc.reporting.plots import plot_cdf, save_figure

__all__ = ["write_demo_report"]

_PAPER = (
    "For context, the paper's 7-Scenes averages (median): PoseNet17 0.23 m, 8.12 deg; "
    "MapNet 0.21 m, 7.77 deg; LSG 0.19 m, 7.47 deg (Tables 1-2). Its ablation (supplementary) "
    "orders basic > content > full in error. Those are full-size networks trained for 200 "
    "epochs on real images; this demo trains narrow networks for minutes on a CPU."
)


def _fmt(m: dict[str, Any] | None, kind: str) -> str:
    if m is None:
        return "n/a"
    return f"{m[f'{kind}_translation_m']:.3f} m, {m[f'{kind}_rotation_deg']:.2f}°"


def _map_paragraph(results: dict[str, Any], subsets: dict[str, Any]) -> list[str]:
    """What the sequence model adds to refinement against the map: posenet+map against
    lsg-full+map, over all frames and on the look-alike frames (empty without both rows)."""
    if not {"posenet", "posenet+map", "lsg-full", "lsg-full+map"} <= set(results):
        return []

    def refined(name: str) -> str:
        return f"{100 * results[name]['refinement']['refined_fraction']:.0f} %"

    def recall(name: str) -> str:
        return f"{100 * results[name]['recall'].get('5cm_5deg', float('nan')):.1f} %"

    look = {n: subsets[n].get("lookalike_frames") for n in ("posenet+map", "lsg-full+map")}
    return [
        "",
        "## Refinement against the scene's map",
        "",
        f"Refined against a map of the training frames, PoseNet's poses go from "
        f"{_fmt(results['posenet'], 'median')} to {_fmt(results['posenet+map'], 'median')} "
        f"in the median ({refined('posenet+map')} of the frames refined, {recall('posenet+map')} "
        f"within 5 cm and 5°) and SeqRelocNet full's, fused with its VO over each sequence, "
        f"from {_fmt(results['lsg-full'], 'median')} to {_fmt(results['lsg-full+map'], 'median')}"
        f" ({refined('lsg-full+map')}, {recall('lsg-full+map')}). What the sequence model adds "
        f"is where the refinement starts: on the look-alike frames PoseNet's prior falls between "
        f"the two identical alcoves and its refined poses stay at "
        f"{_fmt(look['posenet+map'], 'median')}, while SeqRelocNet's prior is in the right one "
        f"and reaches {_fmt(look['lsg-full+map'], 'median')}; its VO carries the frames the map "
        "cannot refine from their refined neighbours, and their fused poses are priors good "
        f"enough to refine many of them on a second pass (mean error "
        f"{_fmt(results['posenet+map'], 'mean')} against {_fmt(results['lsg-full+map'], 'mean')}).",
    ]


def _plot_trajectories(
    path: Path, sequences: dict[str, dict[str, SequenceErrors]], sequence: str
) -> Path:
    names = list(sequences)
    cols = 3
    rows = (len(names) + cols - 1) // cols
    fig = Figure(figsize=(4.2 * cols, 3.8 * rows), layout="constrained")
    first = sequences[names[0]][sequence]
    a, b = np.sort(np.argsort(np.ptp(first.truth, axis=0))[-2:])
    vmax = float(max(np.percentile(sequences[n][sequence].translation_m, 95) for n in names))
    for k, name in enumerate(names):
        e = sequences[name][sequence]
        ax = fig.add_subplot(rows, cols, k + 1)
        ax.plot(e.truth[:, a], e.truth[:, b], "k-", lw=1.0, label="ground truth")
        sc = ax.scatter(
            e.predicted[:, a],
            e.predicted[:, b],
            c=e.translation_m,
            s=5,
            cmap="viridis",
            vmin=0,
            vmax=vmax,
        )
        ax.set_title(f"{name}: median {np.median(e.translation_m):.2f} m", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("xyz"[a] + " (m)")
        ax.set_ylabel("xyz"[b] + " (m)")
    fig.colorbar(sc, ax=fig.axes, shrink=0.7, label="translation error (m)")
    fig.suptitle(f"{sequence}: predicted positions (top view) against ground truth")
    return save_figure(fig, path, dpi=100)


def _uncertainty_table(
    results: dict[str, dict[str, Any]], subsets: dict[str, dict[str, Any]]
) -> list[str]:
    """Calibration of the methods with per-frame scales (none: no lines)."""
    rows = []
    for name, m in results.items():
        u = m.get("uncertainty")
        if not u:
            continue
        c = u["translation"]
        look = (subsets[name].get("lookalike_frames") or {}).get("uncertainty")
        ls = look["translation"] if look else None
        rho = "n/a" if c["spearman"] is None else f"{c['spearman']:.2f}"
        look_cells = (
            "n/a | n/a"
            if ls is None
            else (
                f"{'n/a' if ls['spearman'] is None else format(ls['spearman'], '.2f')} | "
                f"{ls['sparsification']['ause']:.3f} / {ls['sparsification']['ause_random']:.3f} m"
            )
        )
        rows.append(
            f"| {name} | {100 * c['coverage']['1']:.1f}% | {100 * c['coverage']['2']:.1f}% | "
            f"{rho} | {c['sparsification']['ause']:.3f} / "
            f"{c['sparsification']['ause_random']:.3f} m | {look_cells} |"
        )
    if not rows:
        return []
    return [
        "",
        "## Per-frame uncertainty (translation; before PGO)",
        "",
        "Within 1 / 2 predicted scales (nominal 63.2% / 86.5%), Spearman of scale and error, "
        "AUSE against the random ordering's, over all test frames and the look-alike frames.",
        "",
        "| method | within 1 | within 2 | Spearman | AUSE / random | look-alike Spearman "
        "| look-alike AUSE / random |",
        "|---|---|---|---|---|---|---|",
        *rows,
    ]


def write_demo_report(
    out: str | os.PathLike,
    *,
    results: dict[str, dict[str, Any]],
    sequences: dict[str, dict[str, SequenceErrors]],
    subsets: dict[str, dict[str, dict[str, Any] | None]],
    summary: dict[str, Any],
    subset_labels: dict[str, str],
    ratio_methods: dict[str, tuple[str, str]],
    showcase: list[str],
    timings: dict[str, dict[str, float]],
    scene_meta: dict[str, Any],
    plans: dict[str, str],
    budget: dict[str, Any],
    seed: int,
    total_s: float,
) -> Path:
    """Write ``out/plots/*.png`` and ``out/report.md``; returns the report's path.

    Per method (in table order): ``results`` its metrics, ``sequences`` its frames per test
    sequence, ``subsets`` its summary per subset (``None`` for an empty one). ``summary`` is
    :func:`geoloc.paper.demo.ablation_summary` of this seed; ``subset_labels`` names each subset,
    ``ratio_methods`` gives each ratio's ``(numerator, denominator)`` methods. ``showcase``
    lists the sequences to draw side by side. ``timings`` (per method ``train_s``, ``eval_s``;
    ``scene.render_s``), ``scene_meta`` (``scene.json``), ``plans`` (sequence -> ``tour`` or
    ``walk``), ``budget`` (:class:`geoloc.paper.demo.DemoBudget` fields), ``seed`` and ``total_s``
    describe the run.
    """
    out = Path(out)
    test_sequences = sorted(next(iter(sequences.values())))
    plots = [
        *(
            _plot_trajectories(out / "plots" / f"trajectories_{seq}.png", sequences, seq)
            for seq in showcase
        ),
        plot_cdf(
            out / "plots" / "cdf.png",
            {
                method: (
                    np.concatenate([s.translation_m for s in per.values()]),
                    np.concatenate([s.rotation_deg for s in per.values()]),
                )
                for method, per in sequences.items()
            },
            title="cumulative error distributions, all test frames",
        ),
    ]
    cfg = scene_meta["config"]
    splits = scene_meta["splits"]
    walks = {split: sum(plans.get(s) == "walk" for s in seqs) for split, seqs in splits.items()}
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
        + (f"Novel views: {budget['novel_views']}. " if budget.get("novel_views") else "")
        + (f"SeqRelocNet options: {budget['lsg_options']}. " if budget.get("lsg_options") else "")
        + f"Total wall time {total_s / 60:.1f} min (scene rendering {timings['scene']['render_s']:.0f} s).",
        "",
        "## Comparison (median and mean over all test frames; median over each subset)",
        "",
        "| method | median | mean | "
        + " | ".join(f"median, {label}" for label in subset_labels.values())
        + " | 10cm_10deg | train | eval |",
        "|---|---|---|" + "---|" * len(subset_labels) + "---|---|---|",
    ]
    for name, m in results.items():
        t = timings.get(name, {})
        cells = [_fmt(subsets[name][subset], "median") for subset in subset_labels]
        lines.append(
            f"| {name} | {_fmt(m, 'median')} | {_fmt(m, 'mean')} | " + " | ".join(cells) + " | "
            f"{m['recall'].get('10cm_10deg', float('nan')):.2f} | {t.get('train_s', 0):.0f} s | "
            f"{t.get('eval_s', 0):.0f} s |"
        )
    lines += _map_paragraph(results, subsets)
    lines += ["", "## Per test sequence (median translation, rotation)", ""]
    lines.append(
        "| method | " + " | ".join(f"{s} ({plans.get(s, 'tour')})" for s in test_sequences) + " |"
    )
    lines.append("|---|" + "---|" * len(test_sequences))
    for name, m in results.items():
        cells = [_fmt(m["sequences"][s], "median") for s in test_sequences]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Ratios of median errors, translation and rotation (all test frames; each subset)",
        "",
    ]
    for name, r in summary["ratios"].items():
        num, den = ratio_methods[name]
        rot = summary["rotation_ratios"][name]["mean"]
        parts = []
        for subset, label in subset_labels.items():
            ratio = summary["subset_ratios"][subset].get(name)
            ratio_r = summary["subset_rotation_ratios"][subset].get(name)
            parts.append(
                f"{label} {ratio['mean']:.3f} / {ratio_r['mean']:.3f}"
                if ratio and ratio_r
                else f"{label} n/a"
            )
        mean_t = summary["mean_ratios"][name]["mean"]
        mean_r = summary["mean_rotation_ratios"][name]["mean"]
        lines.append(
            f"- `{name}` ({num} / {den}): translation {r['mean']:.3f}, rotation {rot:.3f}; "
            + "; ".join(parts)
            + f" (ratios of mean errors, all frames: {mean_t:.3f} / {mean_r:.3f})"
        )
    lines += _uncertainty_table(results, subsets)
    lines += ["", _PAPER, "", "## Plots", ""]
    lines += [f"![{p.stem}](plots/{p.name})" for p in plots]
    lines += [
        "",
        "Each method's own report, metrics.json, TUM predictions and per-sequence plots are in "
        "`eval/METHOD/`; its checkpoints and training logs in `runs/METHOD/`.",
        "",
    ]
    return write_text(out / "report.md", "\n".join(lines))
