"""Figures and Markdown of a model's per-frame uncertainty (``metrics.json``'s ``uncertainty``).

- :func:`plot_sparsification`: median error of the most confident fraction of frames, with the
  oracle ordering and the random (flat) line, translation and rotation side by side.
- :func:`plot_scale_vs_error`: each frame's predicted scale against its error (log axes), with
  the line error = scale.
- :func:`uncertainty_lines`: the report's table of coverage, Spearman and sparsification areas.

Inputs are the calibration dicts :func:`geoloc.evaluation.calibration.calibration` returns and
numpy arrays; translation in metres (or the scene's ``unit``), rotation in degrees.

Which function to use: :func:`geoloc.reporting.write_evaluation_report` calls them all.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from geoloc.reporting.plots import save_figure

__all__ = ["plot_scale_vs_error", "plot_sparsification", "uncertainty_lines"]

_KINDS = (("translation", "translation error"), ("rotation", "rotation error (deg)"))


def plot_sparsification(
    path: str | os.PathLike, summary: dict[str, Any], title: str = "", *, unit: str = "m"
) -> Path:
    """Sparsification curves of ``summary`` (``{"translation": ..., "rotation": ...}``)."""
    fig = Figure(figsize=(10, 4), layout="tight")
    for i, (kind, label) in enumerate(_KINDS):
        s = summary[kind]["sparsification"]
        x = 100 * np.asarray(s["fractions"])
        ax = fig.add_subplot(1, 2, i + 1)
        ax.plot(x, s["curve"], "o-", label=f"by predicted scale (AUSE {s['ause']:.3g})")
        ax.plot(x, s["oracle"], "k--", label="oracle (by error)")
        ax.axhline(s["random"], color="0.5", ls=":", label=f"random (AUSE {s['ause_random']:.3g})")
        ax.set_xlabel("most confident frames kept (%)")
        ax.set_ylabel(f"median {label}" + (f" ({unit})" if kind == "translation" else ""))
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def plot_scale_vs_error(
    path: str | os.PathLike,
    scales: tuple[np.ndarray, np.ndarray],
    errors: tuple[np.ndarray, np.ndarray],
    title: str = "",
    *,
    unit: str = "m",
) -> Path:
    """Per-frame predicted scale against error, translation and rotation (log-log)."""
    fig = Figure(figsize=(10, 4), layout="tight")
    for i, (kind, label) in enumerate(_KINDS):
        ax = fig.add_subplot(1, 2, i + 1)
        s, e = np.asarray(scales[i]), np.maximum(np.asarray(errors[i]), 1e-6)
        ax.scatter(s, e, s=4, alpha=0.4)
        lo, hi = min(s.min(), e.min()), max(s.max(), e.max())
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8, label="error = scale")
        ax.set_xscale("log")
        ax.set_yscale("log")
        u = unit if kind == "translation" else "deg"
        ax.set_xlabel(f"predicted {kind} scale ({u})")
        ax.set_ylabel(label if kind == "rotation" else f"{label} ({unit})")
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def _pct(x: float) -> str:
    return f"{100 * x:.1f}%"


def uncertainty_lines(summary: dict[str, Any], unit: str = "m") -> list[str]:
    """The report's section on the predicted scales (a heading, a note and a table)."""
    lines = [
        "## Uncertainty",
        "",
        "Per-frame scales predicted by the network (before test-time PGO). Coverage: the "
        "fraction of frames whose L1 residual is within 1 and 2 predicted scales (nominal "
        "values of the Laplace / exponential model beside them). AUSE: mean gap between the "
        "sparsification curve and the oracle's (0 is a perfect ranking; the random ordering's "
        "gap beside it).",
        "",
        "| | median scale | within 1 scale | within 2 scales | Spearman | AUSE | AUSE random |",
        "|---|---|---|---|---|---|---|",
    ]
    for kind, u in (("translation", unit), ("rotation", "deg")):
        c = summary[kind]
        s = c["sparsification"]
        rho = "n/a" if c["spearman"] is None else f"{c['spearman']:.3f}"
        lines.append(
            f"| {kind} | {c['median_scale']:.4g} {u} "
            f"| {_pct(c['coverage']['1'])} (nominal {_pct(c['nominal_coverage']['1'])}) "
            f"| {_pct(c['coverage']['2'])} (nominal {_pct(c['nominal_coverage']['2'])}) "
            f"| {rho} | {s['ause']:.4g} {u} | {s['ause_random']:.4g} {u} |"
        )
    return lines
