"""geoloc.reporting: the figures and Markdown reports of evaluations and of the demo.

It draws and writes; it computes no metric and runs no model. Its inputs are plain data:
metrics dicts as ``metrics.json`` holds them, numpy arrays, and :class:`SequenceErrors` (one
sequence's positions and per-frame errors). The engine (:func:`geoloc.evaluation.evaluate`) and
the demo (:func:`geoloc.paper.demo.run_demo`) compute those and call it, so it imports neither:
only :mod:`geoloc.io` (every file is written atomically) and matplotlib, whose bare
``Figure`` renders with Agg (no display, no pyplot state).

Conventions: translation errors in metres, rotation errors in degrees, positions are the
camera-to-world translations in metres; every figure is a PNG.

Which function to use:

- one evaluation's plots and ``report.md``: :func:`write_evaluation_report`
  (:func:`render_report` for the Markdown alone)
- the demo's side-by-side plots and ``report.md``: :func:`write_demo_report`
- ``geoloc reproduce``'s table beside the paper's: :func:`write_reproduce_table`
- a single plot: :func:`plot_trajectory`, :func:`plot_cdf`, :func:`plot_errors_over_time`,
  :func:`plot_attention` (the paper's Fig. 12), :func:`plot_top_view` (a trajectory without
  ground truth); any figure: :func:`save_figure`
"""

from geoloc.reporting.attention import plot_attention
from geoloc.reporting.demo import write_demo_report
from geoloc.reporting.evaluation import SequenceErrors, render_report, write_evaluation_report
from geoloc.reporting.plots import (
    plot_cdf,
    plot_errors_over_time,
    plot_top_view,
    plot_trajectory,
    save_figure,
)
from geoloc.reporting.reproduce import render_reproduce_table, write_reproduce_table

__all__ = [
    "SequenceErrors",
    "plot_attention",
    "plot_cdf",
    "plot_errors_over_time",
    "plot_top_view",
    "plot_trajectory",
    "render_report",
    "render_reproduce_table",
    "save_figure",
    "write_demo_report",
    "write_evaluation_report",
    "write_reproduce_table",
]
