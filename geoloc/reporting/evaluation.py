"""The report of one evaluation: ``report.md`` and the plots it shows.

``report.md`` says what was evaluated and what the model was trained on, the warnings of the
evaluation first (another scene than trained on, PGO windows that did not converge), the
headline numbers, per-sequence tables, the PGO comparison (with how many windows converged,
and the alpha sweep) when there is one, and shows the plots. Numbers come from the
metrics dict that ``metrics.json`` holds (:func:`geoloc.evaluation.evaluate` or
:func:`geoloc.evaluation.scoring.score` computes it); translation in metres (or in the unit
``metrics["translation_unit"]`` names, "model units" for a scene without a metric scale),
rotation in degrees. 7-Scenes and Cambridge usually quote medians,
RobotCar means: the report shows both. ``plots/`` receives ``trajectory_SEQUENCE.png``,
``errors_SEQUENCE.png`` and ``cdf.png`` (with and without PGO when PGO ran); for a model with
per-frame uncertainty (``metrics["uncertainty"]``) also ``sparsification.png`` and
``scale_vs_error.png`` (:mod:`geoloc.reporting.uncertainty`), and the report a table of it.

Which function to use: :func:`write_evaluation_report` (plots and ``report.md``);
:func:`render_report` for the Markdown text alone. Per-sequence inputs are
:class:`SequenceErrors` (numpy arrays, no model or dataset objects).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from geoloc.io import output_path, write_text
from geoloc.reporting.plots import plot_cdf, plot_errors_over_time, plot_trajectory
from geoloc.reporting.uncertainty import (
    plot_scale_vs_error,
    plot_sparsification,
    uncertainty_lines,
)

__all__ = ["SequenceErrors", "render_report", "write_evaluation_report"]


@dataclass(frozen=True)
class SequenceErrors:
    """One sequence as the reports draw it, one row per frame (numpy).

    ``stamps`` int ``(M,)`` (frame numbers or microseconds, as the sequence keys its frames),
    ``predicted`` and ``truth`` camera positions ``(M, 3)`` in metres (camera-to-world
    translations), ``translation_m`` and ``rotation_deg`` the frame errors ``(M,)``. NaN marks
    a frame that has no prediction (``geoloc score``): it is left out of the drawings, and the
    error CDF never reaches 1. ``translation_scale_m`` and ``rotation_scale_deg`` ``(M,)`` are the
    network's predicted scales of the frames (:mod:`geoloc.evaluation.calibration`), when it has them.
    ``refined`` ``(M,)`` bool: the frames refined against a scene map (``geoloc eval --map``),
    which the trajectory plot marks.
    """

    stamps: np.ndarray
    predicted: np.ndarray
    truth: np.ndarray
    translation_m: np.ndarray
    rotation_deg: np.ndarray
    translation_scale_m: np.ndarray | None = None
    rotation_scale_deg: np.ndarray | None = None
    refined: np.ndarray | None = None


def _row(name: str, m: dict[str, Any], recall_keys: list[str], max_cm_deg: bool) -> str:
    cells = [
        name,
        str(m["frames"]),
        f"{m['median_translation_m']:.4f}",
        f"{m['median_rotation_deg']:.3f}",
        f"{m['mean_translation_m']:.4f}",
        f"{m['mean_rotation_deg']:.3f}",
        *(f"{100 * m['recall'][k]:.1f}%" for k in recall_keys),
        *([f"{m['median_max_cm_deg']:.2f}"] if max_cm_deg else []),
    ]
    return "| " + " | ".join(cells) + " |"


def _table(rows: list[tuple[str, dict[str, Any]]], first: str, unit: str = "m") -> list[str]:
    recall_keys = list(rows[0][1]["recall"])
    max_cm_deg = "median_max_cm_deg" in rows[0][1]
    head = [
        first,
        "frames",
        f"median t ({unit})",
        "median r (deg)",
        f"mean t ({unit})",
        "mean r (deg)",
        *recall_keys,
        *(["median max(cm, deg)"] if max_cm_deg else []),
    ]
    return [
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
        *(_row(n, m, recall_keys, max_cm_deg) for n, m in rows),
    ]


def render_report(metrics: dict[str, Any], plots: list[str]) -> str:
    """The Markdown text for ``metrics`` (as in metrics.json) and plot paths relative to it."""
    run = metrics.get("run", {})
    unit = metrics.get("translation_unit", "m")
    lines = ["# geoloc evaluation", ""]
    if metrics.get("warnings"):
        lines += [f"> **Warning:** {w}" for w in metrics["warnings"]] + [""]
    for key in (
        "dataset",
        "scene",
        "model",
        "variant",
        "checkpoint",
        "step",
        "estimates",
        "ground_truth",
    ):
        if key in run:
            lines.append(f"- {key}: `{run[key]}`")
    trained = run.get("trained_on") or {}
    if trained.get("dataset") is not None:
        sequences = ", ".join(trained.get("train_sequences") or [])
        lines.append(
            f"- trained on: `{trained['dataset']}` scene `{trained['scene']}`"
            + (f" ({sequences})" if sequences else "")
        )
    if unit != "m":
        lines.append(
            f"- translations in {unit}: the scene has no metric scale, so the recall "
            f"thresholds' centimetres are hundredths of {unit}"
        )
    if metrics.get("missing"):
        lines.append(
            f"- {metrics['missing']} of {metrics['frames']} frames have no estimate: each counts "
            "as a failure (infinite error)"
        )
    pgo = metrics.get("pgo", {})
    if pgo.get("enabled"):
        lines.append(
            f"- test-time PGO (eq. 4): on, alpha = {pgo['alpha']:g}, model `{pgo['model']}`, "
            f"prior weights {pgo['prior_weights']}, edge weights {pgo['edge_weights']}"
            + (
                f"; converged in {pgo['converged_windows']} of {pgo['windows']} windows"
                if "windows" in pgo
                else ""
            )
        )
    elif "pgo" in metrics:
        lines.append("- test-time PGO (eq. 4): off")
    lines += ["", "## All test frames", ""]
    rows = [("with PGO" if pgo.get("enabled") else "prediction", metrics)]
    if "without_pgo" in metrics:
        rows.append(("without PGO", metrics["without_pgo"]))
    lines += _table(rows, "", unit)
    lines += ["", "## Per sequence", ""]
    lines += _table(sorted(metrics["sequences"].items()), "sequence", unit)
    if metrics.get("uncertainty"):
        lines += ["", *uncertainty_lines(metrics["uncertainty"], unit)]
    if metrics.get("pgo_sweep"):
        lines += ["", "## PGO alpha sweep", ""]
        lines += _table([(f"alpha = {s['alpha']:g}", s) for s in metrics["pgo_sweep"]], "", unit)
    if plots:
        lines += ["", "## Plots", ""]
        lines += [f"![{Path(p).stem}]({p})" for p in plots]
    return "\n".join(lines) + "\n"


def _all_frames(sequences: dict[str, SequenceErrors]) -> tuple[np.ndarray, np.ndarray]:
    return (
        np.concatenate([s.translation_m for s in sequences.values()]),
        np.concatenate([s.rotation_deg for s in sequences.values()]),
    )


def _uncertainty_plots(
    out: Path, metrics: dict[str, Any], raw: dict[str, SequenceErrors], unit: str
) -> list[str]:
    summary = metrics.get("uncertainty")
    if not summary:
        return []
    name = metrics["run"]["model"]
    plot_sparsification(
        out / "plots" / "sparsification.png", summary, f"{name}: sparsification", unit=unit
    )
    files = ["plots/sparsification.png"]
    parts = list(raw.values())
    if parts and all(
        s.translation_scale_m is not None and s.rotation_scale_deg is not None for s in parts
    ):
        plot_scale_vs_error(
            out / "plots" / "scale_vs_error.png",
            (
                np.concatenate([s.translation_scale_m for s in parts]),
                np.concatenate([s.rotation_scale_deg for s in parts]),
            ),
            _all_frames(raw),
            f"{name}: predicted scale and error per frame",
            unit=unit,
        )
        files.append("plots/scale_vs_error.png")
    return files


def write_evaluation_report(
    out_dir: str | os.PathLike,
    metrics: dict[str, Any],
    sequences: dict[str, SequenceErrors],
    *,
    without_pgo: dict[str, SequenceErrors] | None = None,
    figures: list[str] | None = None,
    plots: bool = True,
) -> Path:
    """Write ``out_dir/plots/*.png`` (when ``plots``) and ``out_dir/report.md``; returns the latter.

    ``sequences`` are the headline predictions, ``without_pgo`` the same frames before PGO
    (when it ran: a second CDF curve); ``figures`` are further images (paths relative to
    ``out_dir``, such as the attention maps) to show after the plots.
    """
    out = Path(out_dir)
    unit = metrics.get("translation_unit", "m")
    files: list[str] = []
    if plots:
        for name, s in sequences.items():
            plot_trajectory(
                output_path(out, "plots", f"trajectory_{name}.png"),
                s.predicted,
                s.truth,
                s.translation_m,
                f"{name}: prediction vs ground truth",
                unit=unit,
                refined=s.refined,
            )
            plot_errors_over_time(
                output_path(out, "plots", f"errors_{name}.png"),
                s.translation_m,
                s.rotation_deg,
                name,
                unit=unit,
            )
            files += [f"plots/trajectory_{name}.png", f"plots/errors_{name}.png"]
        run = metrics["run"]
        curves = {}
        if without_pgo is not None:
            curves["without PGO"] = _all_frames(without_pgo)
        curves["with PGO" if without_pgo is not None else run["model"]] = _all_frames(sequences)
        variant = f" ({run['variant']})" if "variant" in run else ""
        plot_cdf(
            out / "plots" / "cdf.png",
            curves,
            f"{run['model']}{variant} on {run['scene']}",
            unit=unit,
        )
        files.append("plots/cdf.png")
        files += _uncertainty_plots(out, metrics, without_pgo or sequences, unit)
    files += figures or []
    return write_text(out / "report.md", render_report(metrics, files))
