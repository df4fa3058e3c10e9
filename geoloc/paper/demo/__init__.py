"""geoloc.paper.demo: the comparison of the paper on a synthetic scene (``geoloc demo``).

Which function to use: :func:`run_demo` (one seed, writes a report);
:func:`ablation_summary` (ratios between methods, as ``experiments/ablation.py`` prints).
"""

from geoloc.paper.demo.analysis import SUBSETS, ablation_summary, subset_summaries
from geoloc.paper.demo.pipeline import (
    DEMO_METHODS,
    DEMO_SCENE,
    UNCERTAINTY_METHODS,
    DemoBudget,
    DemoMethod,
    demo_config,
    run_demo,
)

__all__ = [
    "DEMO_METHODS",
    "DEMO_SCENE",
    "SUBSETS",
    "UNCERTAINTY_METHODS",
    "DemoBudget",
    "DemoMethod",
    "ablation_summary",
    "demo_config",
    "run_demo",
    "subset_summaries",
]
