"""PNG plots of an evaluation (matplotlib figures rendered by Agg; no display, no pyplot state).

- :func:`plot_trajectory`: predicted against ground-truth camera positions, a top view and a 3D
  view, predictions coloured by translation error. The top view shows the two world axes along
  which the ground truth spreads most (datasets disagree on which axis is "up").
- :func:`plot_cdf`: cumulative distributions of translation and rotation errors (the paper's
  Fig. 5), one curve per label (e.g. without and with PGO).
- :func:`plot_errors_over_time`: translation and rotation error per frame.
- :func:`plot_top_view`: positions without ground truth (a localized sequence), coloured by
  frame, on the two axes along which they spread most.

Inputs are numpy arrays; each function writes one PNG atomically (:func:`save_figure`, which
the other reports use too).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from geoloc.io import atomic_open

__all__ = ["plot_cdf", "plot_errors_over_time", "plot_top_view", "plot_trajectory", "save_figure"]

_AXES = "xyz"


def save_figure(fig: Figure, path: str | os.PathLike, *, dpi: int = 110) -> Path:
    """Render ``fig`` as a PNG at ``path`` atomically; returns ``path``."""
    with atomic_open(path, "wb") as f:
        fig.savefig(f, format="png", dpi=dpi)  # a bare Figure renders with Agg
    return Path(path)


def _top_axes(t: np.ndarray) -> tuple[int, int]:
    """The two axes along which positions ``(M, 3)`` spread most, in axis order."""
    a, b = np.sort(np.argsort(np.ptp(t, axis=0))[-2:])
    return int(a), int(b)


def plot_top_view(
    path: str | os.PathLike,
    positions: np.ndarray,
    title: str = "",
    *,
    refined: np.ndarray | None = None,
) -> Path:
    """Positions ``(M, 3)`` seen from above (see the module doc), coloured by frame number.

    ``refined`` ``(M,)`` bool (poses refined against a scene map): refined frames are dots,
    the others crosses, with a legend entry each."""
    a, b = _top_axes(positions)
    fig = Figure(figsize=(6, 5), layout="tight")
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(positions[:, a], positions[:, b], "-", color="0.7", lw=0.8)
    frame = np.arange(len(positions))
    if refined is None:
        sc = ax.scatter(positions[:, a], positions[:, b], c=frame, s=8)
    else:
        sc = _marked(
            ax, positions[:, [a, b]], frame, np.asarray(refined, dtype=bool), len(frame) - 1
        )
    ax.scatter(
        positions[:1, a],
        positions[:1, b],
        marker="o",
        s=60,
        facecolors="none",
        edgecolors="k",
        label="first frame",
    )
    ax.set_xlabel(f"{_AXES[a]} (m)")
    ax.set_ylabel(f"{_AXES[b]} (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best", fontsize=8)
    fig.colorbar(sc, ax=ax, shrink=0.8, label="frame")
    if title:
        ax.set_title(title)
    return save_figure(fig, path)


def _marked(
    ax: Axes,
    xy: np.ndarray,
    values: np.ndarray,
    refined: np.ndarray,
    vmax: float,
    cmap: str = "viridis",
) -> Any:
    """Points ``(M, 2)`` coloured by ``values``: refined ones as dots, the others as crosses;
    returns a scatter for the colour bar (both share the colour scale ``0..vmax``)."""
    if refined.shape != (len(xy),):
        raise ValueError(f"refined: expected ({len(xy)},) flags, got {refined.shape}")
    top = max(float(vmax), 1e-12)
    n = int(refined.sum())
    scatters = [
        ax.scatter(
            xy[which, 0],
            xy[which, 1],
            c=values[which],
            s=size,
            marker=marker,
            label=label,
            cmap=cmap,
            vmin=0.0,
            vmax=top,
        )
        for which, size, marker, label in (
            (refined, 10, "o", f"refined against the map ({n})"),
            (~refined, 18, "x", f"not refined ({len(xy) - n})"),
        )
    ]
    sc = scatters[0]
    return sc


def plot_trajectory(
    path: str | os.PathLike,
    pred_t: np.ndarray,
    gt_t: np.ndarray,
    err_t: np.ndarray,
    title: str = "",
    *,
    unit: str = "m",
    refined: np.ndarray | None = None,
) -> Path:
    """Top view and 3D view of positions ``(M, 3)``, predictions coloured by ``err_t`` (``unit``).

    ``refined`` ``(M,)`` bool (poses refined against a scene map): in the top view refined
    predictions are dots and the others crosses, with a legend entry each."""
    a, b = _top_axes(gt_t)
    fig = Figure(figsize=(11, 5))
    ax = fig.add_subplot(1, 2, 1)
    ax.plot(gt_t[:, a], gt_t[:, b], "k-", lw=1.2, label="ground truth")
    if refined is None:
        sc = ax.scatter(
            pred_t[:, a], pred_t[:, b], c=err_t, s=8, cmap="viridis", label="prediction"
        )
    else:
        top = float(np.nanmax(err_t)) if np.isfinite(err_t).any() else 1.0
        sc = _marked(ax, pred_t[:, [a, b]], err_t, np.asarray(refined, dtype=bool), top)
    ax.set_xlabel(f"{_AXES[a]} ({unit})")
    ax.set_ylabel(f"{_AXES[b]} ({unit})")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("top view")
    ax.legend(loc="best", fontsize=8)
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    ax3.plot(gt_t[:, 0], gt_t[:, 1], gt_t[:, 2], "k-", lw=1.0)
    ax3.scatter(pred_t[:, 0], pred_t[:, 1], pred_t[:, 2], c=err_t, s=6, cmap="viridis")
    ax3.set_xlabel(f"x ({unit})")
    ax3.set_ylabel(f"y ({unit})")
    ax3.set_zlabel(f"z ({unit})")
    ax3.set_title("3D")
    fig.colorbar(sc, ax=[ax, ax3], shrink=0.8, label=f"translation error ({unit})")
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def _cdf(ax: Axes, values: np.ndarray, label: str) -> None:
    x = np.sort(values)
    ax.plot(x, np.arange(1, len(x) + 1) / len(x), label=label)


def plot_cdf(
    path: str | os.PathLike,
    errors: dict[str, tuple[np.ndarray, np.ndarray]],
    title: str = "",
    *,
    unit: str = "m",
) -> Path:
    """CDFs of translation (``unit``) and rotation (deg) errors, one curve per entry of ``errors``."""
    fig = Figure(figsize=(10, 4), layout="tight")
    at, ar = fig.subplots(1, 2)
    for label, (t, r) in errors.items():
        _cdf(at, t, label)
        _cdf(ar, r, label)
    for ax, label in ((at, f"translation error ({unit})"), (ar, "rotation error (deg)")):
        ax.set_xlabel(label)
        ax.set_ylabel("fraction of frames")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def plot_errors_over_time(
    path: str | os.PathLike,
    err_t: np.ndarray,
    err_r: np.ndarray,
    title: str = "",
    *,
    unit: str = "m",
) -> Path:
    """Translation and rotation error against frame number."""
    fig = Figure(figsize=(10, 5), layout="tight")
    at, ar = fig.subplots(2, 1, sharex=True)
    at.plot(err_t, lw=0.8)
    at.set_ylabel(f"translation error ({unit})")
    ar.plot(err_r, lw=0.8, color="tab:orange")
    ar.set_ylabel("rotation error (deg)")
    ar.set_xlabel("frame")
    for ax in (at, ar):
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)
