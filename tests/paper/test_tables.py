"""The paper's published figures are transcribed exactly: every cell against the LaTeX source."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from geoloc.paper.tables import (
    TABLE_1,
    TABLE_2,
    TABLE_3,
    PaperFigure,
    paper_figure,
)

REPO = Path(__file__).resolve().parents[2]


def _paper() -> str:
    # shared/ sits beside the repository (a clone's CI, the main checkout) or above a worktree
    for folder in REPO.parents:
        tex = folder / "shared" / "paper" / "lsg-iccv2019.tex"
        if tex.is_file():
            return tex.read_text()
    pytest.skip("the paper's source (shared/paper/lsg-iccv2019.tex) is not beside this checkout")


def _cell(text: str) -> PaperFigure:
    """``0.32\\n m, $8.12^\\circ$`` or ``\\textbf{0.09}m, $\\mathbf{3.28}^\\circ$`` -> figure."""
    plain = re.sub(r"\\(textbf|mathbf)\{([^}]*)\}", r"\2", text)
    numbers = re.findall(r"\d+(?:\.\d+)?|NA", plain.replace("^\\circ", ""))
    t, r = numbers
    return PaperFigure(float(t), None if r == "NA" else float(r))


def _table(tex: str, label: str) -> list[list[str]]:
    """The rows (cells as LaTeX text) of the tabular before ``\\label{label}``."""
    body = tex[: tex.index(f"\\label{{{label}}}")]
    body = body[body.rindex("\\begin{tabular}") : body.rindex("\\end{tabular}")]
    rows = []
    for line in body.split("\\\\"):
        cells = [c.strip() for c in line.replace("\\hline", "").split("&")]
        if len(cells) > 2 and re.match(r"(\\textbf\{)?\d", cells[1]):  # not a header
            rows.append(cells)
    return rows


def _name(cell: str) -> str:
    return re.sub(r"\\cite\{[^}]*\}|\\textbf\{|\}|~|-$", "", cell).strip()


def test_tables_1_and_2_are_the_source_cell_by_cell() -> None:
    tex = _paper()
    rows = _table(tex, "tab:7scenes_image")  # methods down, scenes across
    assert [_name(r[0]) for r in rows] == list(TABLE_1)
    for row, method in zip(rows, TABLE_1, strict=True):
        assert [_cell(c) for c in row[1:]] == list(TABLE_1[method].values()), method
    rows = _table(tex, "tab:scenes_sequence")  # scenes down, methods across
    assert len(rows) == 8
    for k, scene in enumerate(TABLE_2["MapNet"]):
        cells = [_cell(c) for c in rows[k][1:]]
        assert cells == [TABLE_2[m][scene] for m in TABLE_2], scene


def test_table_3_is_the_source_cell_by_cell() -> None:
    rows = _table(_paper(), "tab:error_robotcar")
    assert [r[0] for r in rows] == ["LOOP1", "LOOP2", "FULL1", "FULL2", "Avg"]
    for k, route in enumerate(TABLE_3["Ours"]):
        assert [_cell(c) for c in rows[k][1:]] == [TABLE_3[m][route] for m in TABLE_3], route


def test_spot_checks_typed_from_the_printed_paper() -> None:
    assert TABLE_1["PoseNet17"]["stairs"] == PaperFigure(0.35, 12.40)
    assert TABLE_1["Ours"]["pumpkin"] == PaperFigure(0.20, 3.66)
    assert TABLE_2["Ours"]["pumpkin"] == PaperFigure(0.20, 3.69)  # as printed: differs
    assert TABLE_2["VidLoc"]["heads"] == PaperFigure(0.14, None)
    assert TABLE_2["MapNet"]["average"] == PaperFigure(0.21, 7.77)
    assert TABLE_3["Ours"]["full2"] == PaperFigure(53.45, 8.60)
    assert TABLE_3["PoseNet"]["full1"] == PaperFigure(125.6, 27.1)


def test_paper_figure_names_its_source() -> None:
    assert paper_figure("7scenes", "lsg", "redkitchen") == (
        "Table 2, Ours",
        PaperFigure(0.23, 4.92),
    )
    assert paper_figure("7scenes", "posenet", "chess") == (
        "Table 1, PoseNet17",
        PaperFigure(0.13, 4.48),
    )
    assert paper_figure("robotcar", "mapnet", "loop2") == (
        "Table 3, MapNet",
        PaperFigure(9.84, 3.96),
    )
    assert paper_figure("cambridge", "lsg", "KingsCollege") is None  # the paper reports none
    assert paper_figure("7scenes", "lsg", "my_room") is None


def test_docs_reproduce_quotes_the_same_figures() -> None:
    text = (REPO / "docs" / "reproduce.md").read_text()
    for table, columns in (
        (TABLE_1, ["PoseNet17"]),
        (TABLE_2, ["MapNet", "Ours"]),
        (TABLE_3, ["PoseNet", "MapNet", "Ours"]),
    ):
        for column in columns:
            for row, fig in table[column].items():
                line = next(ln for ln in text.splitlines() if ln.startswith(f"| {row} |"))
                if table is TABLE_3 and row == "average":
                    line = [ln for ln in text.splitlines() if ln.startswith("| average |")][1]
                cell = f"{fig.translation_m:.2f} m, {fig.rotation_deg:.2f}°"
                assert cell in line, (column, row, cell, line)
