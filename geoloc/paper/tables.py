"""The paper's published figures (Xue et al., ICCV 2019), transcribed as printed.

Which figure is which (each table as a mapping ``method -> row -> PaperFigure``):

- :data:`TABLE_1` (the paper's Table 1, ``tab:7scenes_image``): 7-Scenes, median
  translation (m) and rotation (degrees) errors of single-image methods and of the paper's
  model (``"Ours"``).
- :data:`TABLE_2` (Table 2, ``tab:scenes_sequence``): 7-Scenes medians of sequence methods;
  VidLoc reports no rotation (``rotation_deg=None``, "NA" in the paper).
- :data:`TABLE_3` (Table 3, ``tab:error_robotcar``): Oxford RobotCar, *mean* errors on
  LOOP1, LOOP2, FULL1 and FULL2 (PoseNet's and MapNet's from the MapNet paper).

Rows are keyed by geoloc's names: the 7-Scenes scene folders (``chess``, ``fire``, ``heads``,
``office``, ``pumpkin``, ``redkitchen`` (the paper's "Kitchen"), ``stairs``), RobotCar's test
traverses (``loop1``, ``loop2``, ``full1``, ``full2``), and ``average`` (the paper's "Avg").
The paper prints "Ours" on Pumpkin as 3.66 degrees in Table 1 and 3.69 in Table 2; both are
kept as printed. It reports nothing on Cambridge Landmarks.

:data:`COMPARED` says which published row stands beside each of geoloc's methods
(``posenet`` -> PoseNet17, Kendall et al. 2017's learnt loss weights, as geoloc trains it;
``mapnet`` -> MapNet; ``lsg`` -> the paper's model), and which statistic the paper reports
(:data:`STATISTIC`).

Which function to use: :func:`paper_figure`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

__all__ = [
    "COMPARED",
    "ROWS",
    "STATISTIC",
    "TABLE_1",
    "TABLE_2",
    "TABLE_3",
    "PaperFigure",
    "paper_figure",
]


@dataclass(frozen=True)
class PaperFigure:
    """One published cell: translation error (m) and rotation error (degrees, or None: "NA")."""

    translation_m: float
    rotation_deg: float | None


def _row(*cells: tuple[float, float | None]) -> list[PaperFigure]:
    return [PaperFigure(t, r) for t, r in cells]


SEVEN_SCENES = ("chess", "fire", "heads", "office", "pumpkin", "redkitchen", "stairs", "average")
ROBOTCAR = ("loop1", "loop2", "full1", "full2", "average")


def _table(
    rows: tuple[str, ...], methods: dict[str, list[PaperFigure]]
) -> dict[str, dict[str, PaperFigure]]:
    return {m: dict(zip(rows, cells, strict=True)) for m, cells in methods.items()}


TABLE_1 = _table(
    SEVEN_SCENES,
    {
        "PoseNet15": _row(
            (0.32, 8.12), (0.47, 14.4), (0.29, 12.0), (0.48, 7.68),
            (0.47, 8.42), (0.59, 8.64), (0.47, 13.8), (0.44, 10.4),
        ),
        "PoseNet16": _row(
            (0.37, 7.24), (0.43, 13.7), (0.31, 12.0), (0.48, 8.04),
            (0.61, 7.08), (0.58, 7.54), (0.48, 13.1), (0.47, 9.81),
        ),
        "PoseNet17": _row(
            (0.13, 4.48), (0.27, 11.30), (0.17, 13.00), (0.19, 5.55),
            (0.26, 4.75), (0.23, 5.35), (0.35, 12.40), (0.23, 8.12),
        ),
        "Hourglass": _row(
            (0.15, 6.17), (0.27, 10.84), (0.19, 11.63), (0.21, 8.48),
            (0.25, 7.01), (0.27, 10.15), (0.29, 12.46), (0.23, 9.53),
        ),
        "LSTM-Pose": _row(
            (0.24, 5.77), (0.34, 11.9), (0.21, 13.7), (0.30, 8.08),
            (0.33, 7.00), (0.37, 8.83), (0.40, 13.7), (0.31, 9.85),
        ),
        "Ours": _row(
            (0.09, 3.28), (0.26, 10.92), (0.17, 12.70), (0.18, 5.45),
            (0.20, 3.66), (0.23, 4.92), (0.23, 11.3), (0.19, 7.47),
        ),
    },
)  # fmt: skip

TABLE_2 = _table(
    SEVEN_SCENES,
    {
        "DSO": _row(
            (0.17, 8.13), (0.19, 65.0), (0.61, 68.2), (1.51, 16.8),
            (0.61, 15.8), (0.23, 10.9), (0.26, 21.3), (0.26, 29.4),
        ),
        "VidLoc": _row(
            (0.18, None), (0.26, None), (0.14, None), (0.26, None),
            (0.36, None), (0.31, None), (0.26, None), (0.25, None),
        ),
        "MapNet": _row(
            (0.08, 3.25), (0.27, 11.69), (0.18, 13.25), (0.17, 5.15),
            (0.22, 4.02), (0.23, 4.93), (0.30, 12.08), (0.21, 7.77),
        ),
        "Ours": _row(
            (0.09, 3.28), (0.26, 10.92), (0.17, 12.70), (0.18, 5.45),
            (0.20, 3.69), (0.23, 4.92), (0.23, 11.3), (0.19, 7.47),
        ),
    },
)  # fmt: skip

TABLE_3 = _table(
    ROBOTCAR,
    {
        "PoseNet": _row((28.81, 19.62), (25.29, 17.45), (125.6, 27.1), (131.06, 26.05), (77.85, 22.56)),
        "MapNet": _row((8.76, 3.46), (9.84, 3.96), (41.4, 12.5), (59.30, 14.81), (29.83, 8.68)),
        "Ours": _row((9.07, 3.31), (9.19, 3.53), (31.65, 4.51), (53.45, 8.60), (25.84, 4.99)),
    },
)  # fmt: skip

Table = dict[str, dict[str, PaperFigure]]

#: (dataset, geoloc method) -> (table name, the table, its method column)
COMPARED: dict[tuple[str, str], tuple[str, Table, str]] = {
    ("7scenes", "posenet"): ("Table 1", TABLE_1, "PoseNet17"),
    ("7scenes", "mapnet"): ("Table 2", TABLE_2, "MapNet"),
    ("7scenes", "lsg"): ("Table 2", TABLE_2, "Ours"),
    ("robotcar", "posenet"): ("Table 3", TABLE_3, "PoseNet"),
    ("robotcar", "mapnet"): ("Table 3", TABLE_3, "MapNet"),
    ("robotcar", "lsg"): ("Table 3", TABLE_3, "Ours"),
}

#: the statistic each dataset's published errors are
STATISTIC: dict[str, Literal["median", "mean"]] = {
    "7scenes": "median",
    "cambridge": "median",
    "robotcar": "mean",
}

#: each dataset's published rows, in the paper's order
ROWS: dict[str, tuple[str, ...]] = {"7scenes": SEVEN_SCENES, "robotcar": ROBOTCAR, "cambridge": ()}


def paper_figure(dataset: str, method: str, row: str) -> tuple[str, PaperFigure] | None:
    """``(source, figure)`` the paper publishes for ``method`` on ``row``, or None if none.

    ``source`` names the table and column, e.g. ``"Table 2, MapNet"``.
    """
    entry = COMPARED.get((dataset, method))
    if entry is None:
        return None
    name, table, column = entry
    figure = table[column].get(row)
    return None if figure is None else (f"{name}, {column}", figure)
