"""``report.md`` of an evaluation: what was evaluated, the headline numbers, per-sequence tables,
the PGO comparison (and alpha sweep) when there is one, and links to the plots.

Numbers come from ``metrics.json`` as :func:`geoloc.engine.evaluate` writes it; translation in
metres (and centimetres in the tables), rotation in degrees. 7-Scenes and Cambridge usually quote
medians, RobotCar means: the report shows both.

Which function to use: :func:`write_report`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

__all__ = ["render_report", "write_report"]


def _row(name: str, m: dict[str, Any], recall_keys: list[str]) -> str:
    cells = [
        name,
        str(m["frames"]),
        f"{m['median_translation_m']:.4f}",
        f"{m['median_rotation_deg']:.3f}",
        f"{m['mean_translation_m']:.4f}",
        f"{m['mean_rotation_deg']:.3f}",
        *(f"{100 * m['recall'][k]:.1f}%" for k in recall_keys),
    ]
    return "| " + " | ".join(cells) + " |"


def _table(rows: list[tuple[str, dict[str, Any]]], first: str) -> list[str]:
    recall_keys = list(rows[0][1]["recall"])
    head = [
        first,
        "frames",
        "median t (m)",
        "median r (deg)",
        "mean t (m)",
        "mean r (deg)",
        *recall_keys,
    ]
    return [
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
        *(_row(n, m, recall_keys) for n, m in rows),
    ]


def render_report(metrics: dict[str, Any], plots: list[str]) -> str:
    """The Markdown text for ``metrics`` (as in metrics.json) and plot paths relative to it."""
    run = metrics.get("run", {})
    lines = ["# geoloc evaluation", ""]
    for key in ("dataset", "scene", "model", "variant", "checkpoint", "step"):
        if key in run:
            lines.append(f"- {key}: `{run[key]}`")
    pgo = metrics.get("pgo", {})
    if pgo.get("enabled"):
        lines.append(
            f"- test-time PGO (eq. 4): on, alpha = {pgo['alpha']:g}, model `{pgo['model']}`, "
            f"prior weights {pgo['prior_weights']}, edge weights {pgo['edge_weights']}"
        )
    else:
        lines.append("- test-time PGO (eq. 4): off")
    lines += ["", "## All test frames", ""]
    rows = [("with PGO" if pgo.get("enabled") else "prediction", metrics)]
    if "without_pgo" in metrics:
        rows.append(("without PGO", metrics["without_pgo"]))
    lines += _table(rows, "")
    lines += ["", "## Per sequence", ""]
    lines += _table(sorted(metrics["sequences"].items()), "sequence")
    if metrics.get("pgo_sweep"):
        lines += ["", "## PGO alpha sweep", ""]
        lines += _table([(f"alpha = {s['alpha']:g}", s) for s in metrics["pgo_sweep"]], "")
    if plots:
        lines += ["", "## Plots", ""]
        lines += [f"![{Path(p).stem}]({p})" for p in plots]
    return "\n".join(lines) + "\n"


def write_report(out_dir: str | os.PathLike, metrics: dict[str, Any], plots: list[str]) -> Path:
    """Write ``out_dir/report.md`` atomically and return its path."""
    path = Path(out_dir) / "report.md"
    tmp = path.with_name(".report.md.tmp")
    tmp.write_text(render_report(metrics, plots))
    os.replace(tmp, path)
    return path
