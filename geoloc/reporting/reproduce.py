"""The table of ``geoloc reproduce``: our errors beside the paper's, as Markdown.

Input: the dict ``table.json`` holds (:func:`geoloc.paper.reproduce.reproduce` builds it):
``benchmark``, ``statistic`` (``"median"`` or ``"mean"``), ``tiny``, ``methods``, ``rows``
(each ``{"row", "ours": {method: {translation_m, rotation_deg}}, "paper": {method:
{translation_m, rotation_deg, source}}}``) and ``units`` (steps and seconds per scene and
method). Translation in metres, rotation in degrees; a figure the paper does not give is
``-`` (``NA`` where it printed NA).

Which function to use: :func:`write_reproduce_table` (:func:`render_reproduce_table` for the text).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from geoloc.io import write_text

__all__ = ["render_reproduce_table", "write_reproduce_table"]

_NAMES = {"posenet": "PoseNet", "mapnet": "MapNet", "lsg": "SeqRelocNet (LSG)"}


def _cell(value: dict[str, Any] | None) -> str:
    if value is None:
        return "-"
    r = value["rotation_deg"]
    rotation = "NA" if r is None else f"{r:.2f}°"
    return f"{value['translation_m']:.2f} m, {rotation}"


def render_reproduce_table(table: dict[str, Any]) -> str:
    """The Markdown of ``table`` (see the module doc)."""
    methods, stat = table["methods"], table["statistic"]
    lines = [f"# geoloc reproduce {table['benchmark']}", ""]
    if table["tiny"]:
        lines += [
            "**Tiny mode**: networks 1/16 of the paper's width trained for a few steps. This checks "
            "the path from the data to the table; its errors are not comparable to the paper's.",
            "",
        ]
    sources = sorted(
        {f"{_NAMES[m]}: {p['source']}" for row in table["rows"] for m, p in row["paper"].items()}
    )
    lines += [
        f"{stat.capitalize()} translation and rotation errors over each test set, ours beside "
        "the paper's published figures"
        + (f" ({'; '.join(sources)})." if sources else " (the paper publishes none here)."),
        "",
    ]
    header = ["row"]
    for m in methods:
        header += [f"{_NAMES[m]}, ours", f"{_NAMES[m]}, paper"]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in table["rows"]:
        cells = [row["row"]]
        for m in methods:
            cells += [_cell(row["ours"].get(m)), _cell(row["paper"].get(m))]
        lines.append("| " + " | ".join(cells) + " |")
    if not any(r["row"] == "average" for r in table["rows"]):
        lines += ["", "No average row: not every scene and method is done yet."]
    lines += ["", "| scene/method | steps | train s | eval s |", "|---|---|---|---|"]
    for name, unit in table["units"].items():
        lines.append(f"| {name} | {unit['steps']} | {unit['train_s']} | {unit['eval_s']} |")
    return "\n".join(lines) + "\n"


def write_reproduce_table(path: str | os.PathLike, table: dict[str, Any]) -> Path:
    """Write :func:`render_reproduce_table` of ``table`` to ``path`` (atomically)."""
    return write_text(path, render_reproduce_table(table))
