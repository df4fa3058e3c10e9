"""The figure of where a network looks at one frame (the paper's Fig. 12).

The maps come from :func:`geoloc.evaluation.attention.attention_maps` (content attention or
gradient saliency, scaled to ``[0, 1]`` per frame); this module only draws them.

Which function to use: :func:`plot_attention`.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from geoloc.reporting.plots import save_figure

__all__ = ["plot_attention"]


def plot_attention(
    path: str | os.PathLike, image: np.ndarray, amap: np.ndarray, title: str = ""
) -> Path:
    """The frame ``image`` (H, W, 3 in [0, 1]), its map, and the map over the image, as a PNG."""
    fig = Figure(figsize=(10, 3.4), layout="tight")
    axes = fig.subplots(1, 3)
    axes[0].imshow(image)
    axes[0].set_title("frame")
    axes[1].imshow(amap, cmap="jet", vmin=0, vmax=1)
    axes[1].set_title("map")
    axes[2].imshow(image)
    axes[2].imshow(amap, cmap="jet", alpha=0.5, vmin=0, vmax=1)
    axes[2].set_title("overlay")
    for ax in axes:
        ax.set_axis_off()
    if title:
        fig.suptitle(title)
    return save_figure(fig, path, dpi=100)
