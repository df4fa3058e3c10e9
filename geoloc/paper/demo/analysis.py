"""The demo's analysis: errors on subsets of the test frames, and ratios between methods.

It works on what the evaluations hand over in memory (:meth:`geoloc.evaluation.Evaluation.sequence_errors`),
never on files read back. Besides all test frames, every summary and ratio is also given on
three subsets (:data:`SUBSETS`): the test sequences that are tours of the room, those that are
look-alike walks along the far wall, and the "look-alike frames" that ``scene.json`` lists as
looking into one of the two identical alcoves: a single image cannot tell which alcove it
sees, a sequence can. The report itself is drawn by :func:`geoloc.reporting.write_demo_report`.

Which function to use: :func:`subset_summaries` (one method), :func:`ablation_summary` (ratios,
over one seed or several), :func:`showcase_sequences` (which sequences to draw).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from geoloc.evaluation.calibration import sparsification, spearman
from geoloc.geometry import error_summary
from geoloc.reporting import SequenceErrors

__all__ = [
    "RATIOS",
    "SUBSETS",
    "ablation_summary",
    "lookalike_frames",
    "showcase_sequences",
    "subset_summaries",
]


RATIOS = {
    "full_over_posenet": ("lsg-full", "posenet"),
    "full_over_mapnet": ("lsg-full", "mapnet"),
    "full_over_basic": ("lsg-full", "lsg-basic"),
    "content_over_basic": ("lsg-content", "lsg-basic"),
    "pgo_over_nopgo": ("lsg-full", "lsg-full-nopgo"),
    "unc_over_posenet": ("posenet-unc", "posenet"),
    "unc_over_basic": ("lsg-basic-unc", "lsg-basic"),
    "unc_over_full": ("lsg-full-unc-nopgo", "lsg-full-nopgo"),
    "unc_pgo_over_nopgo": ("lsg-full-unc", "lsg-full-unc-nopgo"),
}
"""Ratio name -> (numerator, denominator) methods, compared by median translation error and,
beside it, median rotation error (the ``unc_`` ones when the methods with
``model.uncertainty`` ran)."""

SUBSETS = {
    "tours": "tour sequences",
    "walks": "look-alike walks",
    "lookalike_frames": "look-alike frames",
}
"""Subset of the test frames -> its name in the report."""


def lookalike_frames(lookalike: dict[str, dict[str, list[int]]], sequence: str) -> np.ndarray:
    """Frame numbers of ``sequence`` that look into a look-alike alcove (may be empty).

    ``lookalike`` is :func:`geoloc.data.synth.read_lookalike_frames` of the scene.
    """
    frames = [i for alcove in lookalike.get(sequence, {}).values() for i in alcove]
    return np.unique(np.asarray(frames, dtype=int))


def _subset_masks(
    sequence: str, stamps: np.ndarray, lookalike: dict, plans: dict[str, str]
) -> dict[str, np.ndarray]:
    plan = plans.get(sequence, "tour")
    return {
        "tours": np.full(stamps.shape, plan == "tour"),
        "walks": np.full(stamps.shape, plan == "walk"),
        "lookalike_frames": np.isin(stamps, lookalike_frames(lookalike, sequence)),
    }


def subset_summaries(
    sequences: dict[str, SequenceErrors],
    lookalike: dict[str, dict[str, list[int]]],
    plans: dict[str, str],
) -> dict[str, dict[str, Any] | None]:
    """Per subset of :data:`SUBSETS`, the error summary of one method's frames (``None`` when
    the subset has none).

    ``sequences`` are the method's test sequences; ``lookalike`` and ``plans`` are
    :func:`geoloc.data.synth.read_lookalike_frames` and
    :func:`geoloc.data.synth.read_sequence_plans` of the scene. When the sequences carry
    predicted scales (``model.uncertainty``), each summary has ``uncertainty``: per kind the
    sparsification curve of the subset's frames and the Spearman correlation of scale and error
    (:mod:`geoloc.evaluation.calibration`).
    """
    t: dict[str, list[np.ndarray]] = {name: [] for name in SUBSETS}
    r: dict[str, list[np.ndarray]] = {name: [] for name in SUBSETS}
    st: dict[str, list[np.ndarray]] = {name: [] for name in SUBSETS}
    sr: dict[str, list[np.ndarray]] = {name: [] for name in SUBSETS}
    scaled = all(e.translation_scale_m is not None for e in sequences.values())
    for seq, e in sequences.items():
        for name, mask in _subset_masks(seq, e.stamps, lookalike, plans).items():
            t[name].append(e.translation_m[mask])
            r[name].append(e.rotation_deg[mask])
            if scaled:
                assert e.translation_scale_m is not None and e.rotation_scale_deg is not None
                st[name].append(e.translation_scale_m[mask])
                sr[name].append(e.rotation_scale_deg[mask])
    out: dict[str, dict[str, Any] | None] = {}
    for name in SUBSETS:
        t_all, r_all = np.concatenate(t[name]), np.concatenate(r[name])
        summary = (
            error_summary(torch.from_numpy(t_all), torch.from_numpy(r_all)) if t_all.size else None
        )
        if summary is not None and scaled:
            summary["uncertainty"] = {
                kind: {"sparsification": sparsification(s, err), "spearman": spearman(s, err)}
                for kind, s, err in (
                    ("translation", np.concatenate(st[name]), t_all),
                    ("rotation", np.concatenate(sr[name]), r_all),
                )
            }
        out[name] = summary
    return out


def showcase_sequences(
    sequences: list[str], lookalike: dict[str, dict[str, list[int]]], plans: dict[str, str]
) -> list[str]:
    """Of the tours and of the walks, the sequence with the most look-alike frames: they show
    the point of the paper best."""
    return [
        max(group, key=lambda s: lookalike_frames(lookalike, s).size)
        for plan in ("tour", "walk")
        if (group := [s for s in sorted(sequences) if plans.get(s, "tour") == plan])
    ]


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

    Ratios compare median translation errors; ``rotation_ratios`` the median rotation errors
    beside them; ``mean_ratios`` and ``mean_rotation_ratios`` the mean errors, the measure of the
    paper's own ablation table, where a few far outliers weigh in. ``subsets`` (per seed,
    method -> :func:`subset_summaries`) adds, under ``subset_ratios`` and
    ``subset_rotation_ratios``, the median ratios computed on each subset of :data:`SUBSETS`.
    """
    methods = sorted({m for r in results for m in r})
    keys = (
        "median_translation_m",
        "median_rotation_deg",
        "mean_translation_m",
        "mean_rotation_deg",
    )
    per_method = {m: {k: [r[m][k] for r in results if m in r] for k in keys} for m in methods}
    summary: dict[str, Any] = {
        "methods": per_method,
        "ratios": _ratios(results),
        "rotation_ratios": _ratios(results, "median_rotation_deg"),
        "mean_ratios": _ratios(results, "mean_translation_m"),
        "mean_rotation_ratios": _ratios(results, "mean_rotation_deg"),
    }
    if subsets is not None:
        per_subset = {
            name: [{m: per.get(name) for m, per in seed.items()} for seed in subsets]
            for name in SUBSETS
        }
        summary["subset_ratios"] = {name: _ratios(r) for name, r in per_subset.items()}
        summary["subset_rotation_ratios"] = {
            name: _ratios(r, "median_rotation_deg") for name, r in per_subset.items()
        }
    return summary
