"""Training losses, all computed through :class:`geoloc.geometry.PoseDistance` (``D``, eq. 7).

Conventions: poses are camera-to-world SE3; relative poses are ``T_{i,i+1} = P_i^-1 P_{i+1}``
(:func:`geoloc.geometry.consecutive_relative_poses`). Each term owns one ``PoseDistance`` with
its own learnable ``beta`` (translation) and ``gamma`` (rotation). A clip term sums ``D`` over
the frames (or frame pairs) of a clip, as the paper's equations do, and averages over clips.

- :class:`SeqRelocLoss` (``lsg``): eq. (8) ``L_total = L_g + L_vo + L_joint`` with
  eq. (5) ``L_g = sum_i D(P_hat_i, P_i)``, eq. (6) ``L_vo = sum_i D(T_hat_{i,i+1}, T_{i,i+1})`` and
  eq. (3) ``L_joint = sum_i D(P_{i+1}, P_i T_{i,i+1})`` on the predictions alone (the paper's
  ``P^vo_{i+1,i} P_i`` in world-to-camera notation is ``P_i T_{i,i+1}`` here). ``joint=False``
  (the ``basic`` and ``content`` ablation variants) drops ``L_joint``.
- :class:`PoseNetLoss`: ``D(P_hat, P)`` per frame, averaged (Kendall et al. 2017, learnt weights).
- :class:`MapNetLoss`: the absolute term plus ``D`` between true SE(3) relative poses of
  consecutive ground-truth and predicted frames (Brahmbhatt et al. 2018), each averaged.

With ``uncertainty=True`` (the model predicts log-scales ``[s_t, s_r]`` per pose) the terms on
the network's own outputs take their weights from those scales instead of one learnt pair,
:func:`geoloc.geometry.heteroscedastic_distance` per sample: ``L_g`` and ``L_vo`` for ``lsg``,
``L_abs`` for PoseNet and MapNet. ``L_joint`` and MapNet's ``L_rel`` compare poses derived from
two predictions, with no scale of their own, and keep their learnt ``beta``/``gamma``.

Which function to use: :func:`build_loss` from a model name and the config's ``loss`` section
(:class:`geoloc.runtime.config.LossConfig`), the variant's ``joint_loss`` switch and whether the
model predicts uncertainty; every loss returns a :class:`LossTerms` (``total`` plus
named parts).
"""

from __future__ import annotations

from dataclasses import dataclass

import pypose as pp
import torch
from torch import nn

from geoloc.geometry import (
    PoseDistance,
    compose,
    consecutive_relative_poses,
    heteroscedastic_distance,
    pose_to_logq,
)
from geoloc.models.output import PoseOutput
from geoloc.runtime.config import LossConfig

__all__ = [
    "LossTerms",
    "MapNetLoss",
    "PoseNetLoss",
    "SeqRelocLoss",
    "build_loss",
    "loss_weights",
]


@dataclass
class LossTerms:
    """``total`` (a scalar to back-propagate) and the named parts it is the sum of."""

    total: torch.Tensor
    parts: dict[str, torch.Tensor]


def _clip_sum(d: torch.Tensor) -> torch.Tensor:
    """Sum ``D`` over a clip's frames (last dim), mean over the clips of the batch."""
    return d.sum(-1).mean()


def _pred_logq(poses: pp.LieTensor, logq: torch.Tensor | None) -> torch.Tensor:
    # The raw head output is what is regressed; falling back to the pose keeps losses usable
    # for models that return poses only.
    return logq if logq is not None else pose_to_logq(poses)


def _distance(beta: float, gamma: float, learnable: bool) -> PoseDistance:
    return PoseDistance(beta=beta, gamma=gamma, learnable=learnable, reduction="none")


class PerSampleDistance(nn.Module):
    """``D`` weighted by the log-scales the network predicts for each pose (no parameters)."""

    def forward(
        self, v_hat: torch.Tensor, v: torch.Tensor, log_scale: torch.Tensor | None
    ) -> torch.Tensor:
        if log_scale is None:
            raise ValueError(
                "the loss was built with uncertainty=True but the model predicts no log-scales "
                "(build it with uncertainty=True too)"
            )
        return heteroscedastic_distance(v_hat, v, log_scale)


def _term(
    beta: float, gamma: float, learnable: bool, uncertainty: bool
) -> PoseDistance | PerSampleDistance:
    return PerSampleDistance() if uncertainty else _distance(beta, gamma, learnable)


def _logq_term(
    distance: nn.Module, v_hat: torch.Tensor, v: torch.Tensor, log_scale: torch.Tensor | None
) -> torch.Tensor:
    """``D`` per sample of a term on the network's own outputs (learnt pair or per-sample)."""
    if isinstance(distance, PerSampleDistance):
        return distance(v_hat, v, log_scale)
    assert isinstance(distance, PoseDistance)
    return distance.logq_distance(v_hat, v)


def _pose_term(
    distance: nn.Module,
    poses: pp.LieTensor,
    logq: torch.Tensor | None,
    target: pp.LieTensor,
    log_scale: torch.Tensor | None,
) -> torch.Tensor:
    """``D`` per sample between the network's poses (its raw ``logq`` where it has one) and the
    ``target`` poses."""
    return _logq_term(distance, _pred_logq(poses, logq), pose_to_logq(target), log_scale)


class SeqRelocLoss(nn.Module):
    """The paper's total loss (eq. 8); ``joint=False`` for the basic and content variants."""

    def __init__(
        self,
        beta: float = -3.0,
        gamma: float = 0.0,
        learnable: bool = True,
        joint: bool = True,
        joint_beta: float | None = None,
        joint_gamma: float | None = None,
        uncertainty: bool = False,
    ) -> None:
        super().__init__()
        self.global_distance = _term(beta, gamma, learnable, uncertainty)  # L_g, eq. (5)
        self.vo_distance = _term(beta, gamma, learnable, uncertainty)  # L_vo, eq. (6)
        self.joint_distance = (  # L_joint, eq. (3)
            _distance(
                beta if joint_beta is None else joint_beta,
                gamma if joint_gamma is None else joint_gamma,
                learnable,
            )
            if joint
            else None
        )

    def forward(self, out: PoseOutput, target: pp.LieTensor) -> LossTerms:
        """``out``: a PoseOutput with relative poses; ``target``: ground truth SE3 ``(B, N)``."""
        if out.relative_poses is None:
            raise ValueError("SeqRelocLoss needs relative poses (a VO head); this model has none")
        l_g = _clip_sum(
            _pose_term(
                self.global_distance,
                out.global_poses,
                out.global_logq,
                target,
                out.global_log_scale,
            )
        )
        l_vo = _clip_sum(
            _pose_term(
                self.vo_distance,
                out.relative_poses,
                out.relative_logq,
                consecutive_relative_poses(target),
                out.relative_log_scale,
            )
        )
        parts = {"L_g": l_g, "L_vo": l_vo}
        total = l_g + l_vo
        if self.joint_distance is not None:
            chained = compose(out.global_poses[:, :-1], out.relative_poses)
            parts["L_joint"] = _clip_sum(self.joint_distance(out.global_poses[:, 1:], chained))
            total = total + parts["L_joint"]
        return LossTerms(total=total, parts=parts)


class PoseNetLoss(nn.Module):
    """``D(P_hat, P)`` averaged over every frame (PoseNet with learnt weights)."""

    relative = False  # MapNet's relative term, with a learnt pair of its own

    def __init__(
        self,
        beta: float = 0.0,
        gamma: float = -3.0,
        learnable: bool = True,
        uncertainty: bool = False,
    ) -> None:
        super().__init__()
        self.global_distance = _term(beta, gamma, learnable, uncertainty)
        if self.relative:
            self.relative_distance = _distance(beta, gamma, learnable)

    def absolute_term(self, out: PoseOutput, target: pp.LieTensor) -> torch.Tensor:
        """``D`` of every frame's global pose against the ground truth, averaged."""
        return _pose_term(
            self.global_distance, out.global_poses, out.global_logq, target, out.global_log_scale
        ).mean()

    def forward(self, out: PoseOutput, target: pp.LieTensor) -> LossTerms:
        l_abs = self.absolute_term(out, target)
        return LossTerms(total=l_abs, parts={"L_abs": l_abs})


class MapNetLoss(PoseNetLoss):
    """MapNet: absolute ``D`` plus ``D`` of consecutive relative poses, each averaged."""

    relative = True

    def forward(self, out: PoseOutput, target: pp.LieTensor) -> LossTerms:
        l_abs = self.absolute_term(out, target)
        l_rel = self.relative_distance(
            consecutive_relative_poses(out.global_poses), consecutive_relative_poses(target)
        ).mean()
        return LossTerms(total=l_abs + l_rel, parts={"L_abs": l_abs, "L_rel": l_rel})


_BASELINE_LOSSES: dict[str, type[PoseNetLoss | MapNetLoss]] = {
    "posenet": PoseNetLoss,
    "mapnet": MapNetLoss,
}


def build_loss(
    model: str, loss: LossConfig, *, joint: bool, uncertainty: bool = False
) -> nn.Module:
    """The loss for ``model`` (``"lsg"``, ``"posenet"`` or ``"mapnet"``) from the config's
    ``loss`` section.

    ``joint`` (the variant's ``joint_loss`` switch; ``lsg`` only) adds ``L_joint``.
    ``loss.beta`` and ``loss.gamma`` initialise every ``D`` of the loss, except ``L_joint``'s
    when ``loss.joint_beta`` / ``loss.joint_gamma`` are given. ``uncertainty``: the terms on
    the network's outputs are weighted per sample by its predicted log-scales (see the module
    doc).
    """
    c = loss
    if model == "lsg":
        return SeqRelocLoss(
            c.beta,
            c.gamma,
            c.learnable,
            joint=joint,
            joint_beta=c.joint_beta,
            joint_gamma=c.joint_gamma,
            uncertainty=uncertainty,
        )
    if model not in _BASELINE_LOSSES:
        raise ValueError(f"model: expected one of {['lsg', *_BASELINE_LOSSES]}, got {model!r}")
    if joint:
        raise ValueError(f"joint=True: L_joint needs relative poses; {model} predicts none")
    return _BASELINE_LOSSES[model](c.beta, c.gamma, c.learnable, uncertainty)


def loss_weights(loss: nn.Module) -> dict[str, dict[str, float]]:
    """Current ``beta``/``gamma`` of each ``D`` of a loss, by attribute name (for logs, reports)."""
    return {
        name: {"beta": float(m.beta.detach()), "gamma": float(m.gamma.detach())}
        for name, m in loss.named_children()
        if isinstance(m, PoseDistance)
    }
