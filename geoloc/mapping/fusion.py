"""Fuse a sequence's refined poses with the network's: one pose graph over the whole sequence.

Local supports global, geometrically: a frame refined against the map has a pose good to a
few centimetres; a frame that could not be refined (a texture-less wall, a blurred glance)
has only the network's. The network's VO edges tie consecutive frames together, so a pose
graph over the sequence carries the unrefined frames from their refined neighbours.

The graph (:class:`geoloc.geometry.PoseGraph`, model ``"se3"``: GTSAM's prior and between
factors with diagonal sigmas, inverse variances as weights) has, for each chain of frames
(a sequence evaluated with skip ``k`` is ``k`` interleaved chains ``r, r + k, ...``, as
``pgo.scope: sequence`` solves it):

- one **prior per frame**: the refined pose where the frame was refined, else the network's;
- the **weights** of a prior are ``(1 / sigma_t^2, 1 / sigma_r^2)`` (metres, radians):
  - a refined pose with ``n`` inliers: ``sigma = refined_sigma / sqrt(g)``, with the gain
    ``g = min(n / reference_inliers, max_gain)``: the sigmas of a PnP pose shrink as the
    square root of its inliers (independent, equally noisy observations), from
    ``refined_sigma`` (2 cm, 0.5 deg) at ``reference_inliers`` (50); the cap keeps a frame
    with hundreds of inliers on one wall from pinning its neighbours;
  - the network's pose: ``network_sigma`` (0.3 m, 10 deg), or per frame the network's own
    predicted scales when the model has them (``network_sigmas``);
- one **edge per consecutive pair** of the chain, the network's VO ``T_{i,i+k}``, with
  ``vo_sigma`` (3 cm, 1 deg) for every edge;
- a **robust kernel on every prior** (Cauchy by default, scale ``robust_scale`` = 3 in
  sigmas, the whitened distance): a prior more than a few sigmas from what the VO edges and
  the other priors allow (a refinement that locked onto the wrong look-alike alcove, a
  network pose in the wrong alcove) loses its pull instead of dragging its neighbours.

**Passes.** The fused pose of an unrefined frame, carried by VO from refined neighbours, is a
far better prior than the network's own: :func:`refine_and_fuse` refines the frames still
unrefined again from their fused poses and fuses again, ``passes`` times in all (fewer when a
pass refines nothing new). Its poses are each frame's refined pose where a pass refined it
(the measurement, not moved by the graph) and the fused pose elsewhere.

Which function to use: :func:`refine_and_fuse` (one sequence: a way to refine frame ``i``
from a prior, the first pass's results, the network's poses and VO chains) ->
:class:`SequenceRefinement`; :func:`fuse_sequence` for one graph -> :class:`FusedSequence`;
:func:`prior_weights` for the weights alone.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import pypose as pp
import torch

from geoloc.geometry import PoseGraph
from geoloc.mapping.refine import FrameRefinement

__all__ = [
    "Chain",
    "FusedSequence",
    "FusionOptions",
    "SequenceRefinement",
    "fuse_sequence",
    "prior_weights",
    "refine_and_fuse",
]

#: one chain of a sequence: the frame indices ``(L,)`` int64 and the VO edges between
#: consecutive ones, SE3 ``(L - 1,)`` in metres (``T = P_a^-1 P_b`` for frames ``a, b``)
Chain = tuple[torch.Tensor, pp.LieTensor]


@dataclass(frozen=True)
class FusionOptions:
    """The sigmas and the kernel of the fusion graph (module doc states the rule)."""

    refined_sigma_m: float = 0.02
    refined_sigma_deg: float = 0.5
    reference_inliers: int = 50
    max_gain: float = 4.0
    network_sigma_m: float = 0.3
    network_sigma_deg: float = 10.0
    vo_sigma_m: float = 0.03
    vo_sigma_deg: float = 1.0
    robust: Literal["cauchy", "huber"] | None = "cauchy"
    robust_scale: float = 3.0
    max_iterations: int = 50
    passes: int = 3

    def __post_init__(self) -> None:
        for name in (
            "refined_sigma_m",
            "refined_sigma_deg",
            "network_sigma_m",
            "network_sigma_deg",
            "vo_sigma_m",
            "vo_sigma_deg",
            "max_gain",
            "robust_scale",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"fusion.{name}: must be finite and > 0, got {v}")
        if self.passes < 1:
            raise ValueError(f"fusion.passes: must be >= 1, got {self.passes}")
        if self.reference_inliers < 1:
            raise ValueError(
                f"fusion.reference_inliers: must be >= 1, got {self.reference_inliers}"
            )


def _inverse_variances(sigma_m: torch.Tensor, sigma_deg: torch.Tensor) -> torch.Tensor:
    return torch.stack([sigma_m.double() ** -2, torch.deg2rad(sigma_deg.double()) ** -2], -1)


def prior_weights(
    refinements: Sequence[FrameRefinement],
    options: FusionOptions,
    network_sigmas: torch.Tensor | None = None,
) -> torch.Tensor:
    """``(M, 2)`` float64 ``(w_t, w_r)`` of each frame's prior (module doc's rule);
    ``network_sigmas`` ``(M, 2)``: the network's predicted ``(metres, degrees)`` per frame."""
    m = len(refinements)
    o = options
    if network_sigmas is None:
        sig = torch.tensor([[o.network_sigma_m, o.network_sigma_deg]], dtype=torch.float64)
        net = _inverse_variances(sig[:, 0], sig[:, 1]).expand(m, 2).clone()
    else:
        if tuple(network_sigmas.shape) != (m, 2):
            raise ValueError(
                f"network_sigmas: expected ({m}, 2) (metres, degrees) per frame, got "
                f"{tuple(network_sigmas.shape)}"
            )
        if not bool(torch.isfinite(network_sigmas).all() and (network_sigmas > 0).all()):
            raise ValueError("network_sigmas: every sigma must be finite and > 0")
        net = _inverse_variances(network_sigmas[:, 0], network_sigmas[:, 1])
    gain = torch.tensor(
        [min(r.inliers / o.reference_inliers, o.max_gain) for r in refinements],
        dtype=torch.float64,
    )
    sig = torch.tensor([o.refined_sigma_m, o.refined_sigma_deg], dtype=torch.float64)
    refined = _inverse_variances(sig[0:1], sig[1:2]) * gain[:, None]
    mask = torch.tensor([r.refined for r in refinements], dtype=torch.bool)
    return torch.where(mask[:, None], refined, net)


@dataclass(frozen=True)
class FusedSequence:
    """The fused poses SE3 ``(M,)`` float64, each frame's prior source (``"refined"`` or
    ``"network"``) and weights ``(M, 2)``, and each chain's solver status and iterations."""

    poses: pp.LieTensor
    sources: list[str]
    weights: torch.Tensor
    status: list[str]
    iterations: list[int]


def fuse_sequence(
    network_poses: pp.LieTensor,
    chains: Sequence[Chain],
    refinements: Sequence[FrameRefinement],
    options: FusionOptions | None = None,
    network_sigmas: torch.Tensor | None = None,
) -> FusedSequence:
    """One pose graph per chain of the sequence (module doc).

    ``network_poses``: SE3 ``(M,)`` the network's camera-to-world poses in metres;
    ``chains``: every frame in exactly one chain, with its VO edges; ``refinements``: one per
    frame (the refined pose or, unrefined, its prior: only ``pose``, ``refined`` and
    ``inliers`` are read).
    """
    o = options or FusionOptions()
    net = network_poses.tensor().detach().to(torch.float64).reshape(-1, 7)
    m = net.shape[0]
    if len(refinements) != m:
        raise ValueError(f"refinements: {len(refinements)} for {m} network poses")
    seen = torch.zeros(m, dtype=torch.int64)
    for idx, edges in chains:
        if idx.dim() != 1 or (len(idx) and (int(idx.min()) < 0 or int(idx.max()) >= m)):
            raise ValueError(f"chains: frame indices must be a 1-D tensor within 0..{m - 1}")
        got = tuple(edges.tensor().shape[:-1])
        if got != (max(len(idx) - 1, 0),):
            raise ValueError(
                f"chains: a chain of {len(idx)} frames needs {max(len(idx) - 1, 0)} VO edges, "
                f"got {got}"
            )
        seen[idx] += 1
    if bool((seen != 1).any()):
        k = int(torch.nonzero(seen != 1)[0])
        raise ValueError(f"chains: frame {k} is in {int(seen[k])} chains, expected exactly one")
    priors = net.clone()
    for k, r in enumerate(refinements):
        if r.refined:
            priors[k] = r.pose.tensor().detach().to(torch.float64).reshape(7)
    weights = prior_weights(refinements, o, network_sigmas)
    vo = _inverse_variances(
        torch.tensor([o.vo_sigma_m], dtype=torch.float64),
        torch.tensor([o.vo_sigma_deg], dtype=torch.float64),
    )[0]
    out = priors.clone()
    status, iterations = [], []
    for idx, edges in chains:
        if len(idx) < 2:
            status.append("single frame")
            iterations.append(0)
            continue
        graph = PoseGraph(
            pp.SE3(priors[idx][None]),
            pp.SE3(edges.tensor().detach().to(torch.float64)[None]),
            alpha=1.0,
            model="se3",
            prior_weights=weights[idx][None],
            edge_weights=(float(vo[0]), float(vo[1])),
            robust=o.robust,
            robust_scale=o.robust_scale if o.robust else None,
        )
        poses, result = graph.optimize(max_iterations=o.max_iterations, warn=False)
        out[idx] = poses.tensor().detach()[0]
        status.append(result.status[0])
        iterations.append(int(result.iterations[0]))
    sources = ["refined" if r.refined else "network" for r in refinements]
    return FusedSequence(pp.SE3(out), sources, weights, status, iterations)


@dataclass(frozen=True)
class SequenceRefinement:
    """:func:`refine_and_fuse`'s outcome: ``poses`` SE3 ``(M,)`` (refined where a pass refined
    the frame, else fused), each frame's last :class:`~geoloc.mapping.FrameRefinement`, the
    last pass's graph, and how many frames were refined after each pass."""

    poses: pp.LieTensor
    refinements: list[FrameRefinement]
    fused: FusedSequence
    refined_after_pass: list[int]


def refine_and_fuse(
    refine: Callable[[int, pp.LieTensor], FrameRefinement],
    first: Sequence[FrameRefinement],
    network_poses: pp.LieTensor,
    chains: Sequence[Chain],
    options: FusionOptions | None = None,
    network_sigmas: torch.Tensor | None = None,
) -> SequenceRefinement:
    """Refine and fuse a sequence in passes (module doc). ``refine(i, prior)`` refines frame
    ``i`` from ``prior`` (SE3); ``first``: every frame refined from the network's pose (the
    first pass, which the caller runs with what it knows of the network's uncertainty)."""
    o = options or FusionOptions()
    results = list(first)
    fused = fuse_sequence(network_poses, chains, results, o, network_sigmas)
    counts = [sum(r.refined for r in results)]
    for _ in range(1, o.passes):
        if counts[-1] == len(results):
            break
        for i, r in enumerate(results):
            if not r.refined:
                results[i] = refine(i, fused.poses[i])
        counts.append(sum(r.refined for r in results))
        if counts[-1] == counts[-2]:
            break
        fused = fuse_sequence(network_poses, chains, results, o, network_sigmas)
    poses = torch.stack(
        [r.pose.tensor() if r.refined else fused.poses[i].tensor() for i, r in enumerate(results)]
    )
    return SequenceRefinement(pp.SE3(poses), results, fused, counts)
