"""The training losses: eqs. (3), (5), (6), (8) through PoseDistance, and the baselines'."""

from __future__ import annotations

from types import SimpleNamespace

import pypose as pp
import pytest
import torch
from torch import nn

from geoloc.geometry import (
    compose,
    consecutive_relative_poses,
    logq_to_pose,
    pose_to_logq,
)
from geoloc.runtime.config import (
    MODEL_NAMES,
    ConfigError,
    LossConfig,
    config_from_dict,
    saved_config,
)
from geoloc.training.losses import MapNetLoss, PoseNetLoss, SeqRelocLoss, build_loss, loss_weights


def _random_poses(b: int, n: int, seed: int) -> pp.LieTensor:
    g = torch.Generator().manual_seed(seed)
    v = torch.randn(b, n, 6, generator=g, dtype=torch.float64) * 0.5
    return logq_to_pose(v)


def _output(
    global_poses: pp.LieTensor,
    relative_poses: pp.LieTensor | None,
    global_log_scale: torch.Tensor | None = None,
    relative_log_scale: torch.Tensor | None = None,
) -> SimpleNamespace:
    return SimpleNamespace(
        global_poses=global_poses,
        global_logq=pose_to_logq(global_poses),
        relative_poses=relative_poses,
        relative_logq=None if relative_poses is None else pose_to_logq(relative_poses),
        global_log_scale=global_log_scale,
        relative_log_scale=relative_log_scale,
    )


def _d(a: pp.LieTensor, b: pp.LieTensor, beta: float, gamma: float) -> torch.Tensor:
    """eq. (7) written out from the paper, independent of PoseDistance."""
    va, vb = pose_to_logq(a), pose_to_logq(b)
    dt = (va[..., :3] - vb[..., :3]).abs().sum(-1)
    dw = (va[..., 3:] - vb[..., 3:]).abs().sum(-1)
    return dt * torch.exp(torch.tensor(-beta)) + beta + dw * torch.exp(torch.tensor(-gamma)) + gamma


def test_total_loss_is_sum_of_equations_3_5_6() -> None:
    gt = _random_poses(3, 5, 0)
    pred = _random_poses(3, 5, 1)
    vo = _random_poses(3, 4, 2)
    loss = SeqRelocLoss(beta=-3.0, gamma=0.0).double()
    terms = loss(_output(pred, vo), gt)
    l_g = _d(pred, gt, -3.0, 0.0).sum(-1).mean()
    l_vo = _d(vo, consecutive_relative_poses(gt), -3.0, 0.0).sum(-1).mean()
    l_joint = _d(pred[:, 1:], compose(pred[:, :-1], vo), -3.0, 0.0).sum(-1).mean()
    torch.testing.assert_close(terms.parts["L_g"], l_g)
    torch.testing.assert_close(terms.parts["L_vo"], l_vo)
    torch.testing.assert_close(terms.parts["L_joint"], l_joint)
    torch.testing.assert_close(terms.total, l_g + l_vo + l_joint)


def test_joint_loss_vanishes_for_consistent_predictions() -> None:
    pred = _random_poses(2, 7, 3)
    vo = consecutive_relative_poses(pred)
    loss = SeqRelocLoss(beta=0.5, gamma=-1.0).double()
    terms = loss(_output(pred, vo), _random_poses(2, 7, 4))
    # D of identical poses is beta + gamma per pair: 6 pairs per clip.
    torch.testing.assert_close(terms.parts["L_joint"], torch.tensor(6 * (0.5 - 1.0)).double())
    vo_bad = consecutive_relative_poses(_random_poses(2, 7, 5))
    assert loss(_output(pred, vo_bad), pred).parts["L_joint"] > terms.parts["L_joint"] + 1


def test_without_joint_switch_there_is_no_joint_loss() -> None:
    loss = build_loss("lsg", LossConfig(beta=-3.0, gamma=0.0), joint=False)
    assert loss.joint_distance is None
    terms = loss.double()(
        _output(_random_poses(1, 3, 0), _random_poses(1, 2, 1)), _random_poses(1, 3, 2)
    )
    assert set(terms.parts) == {"L_g", "L_vo"}
    assert set(loss_weights(loss)) == {"global_distance", "vo_distance"}


def test_each_term_learns_its_own_weights() -> None:
    loss = build_loss("lsg", LossConfig(beta=-3.0, gamma=0.0), joint=True).double()
    pred = _random_poses(2, 4, 0).tensor().requires_grad_(True)
    vo = _random_poses(2, 3, 1).tensor().requires_grad_(True)
    terms = loss(_output(pp.SE3(pred), pp.SE3(vo)), _random_poses(2, 4, 2))
    terms.total.backward()
    params = dict(loss.named_parameters())
    assert len(params) == 6
    grads = {k: float(p.grad) for k, p in params.items()}
    assert len(set(grads.values())) == 6, grads  # independent parameters, independent gradients
    assert pred.grad.abs().sum() > 0 and vo.grad.abs().sum() > 0
    assert loss_weights(loss)["joint_distance"] == {"beta": -3.0, "gamma": 0.0}


def test_joint_term_can_start_from_its_own_weights() -> None:
    loss = build_loss(
        "lsg", LossConfig(beta=-3.0, gamma=0.0, joint_beta=0.0, joint_gamma=3.0), joint=True
    )
    w = loss_weights(loss)
    assert w["joint_distance"] == {"beta": 0.0, "gamma": 3.0}
    assert w["global_distance"] == w["vo_distance"] == {"beta": -3.0, "gamma": 0.0}
    cfg = config_from_dict({"loss": {"joint_beta": 0.0}})
    assert (cfg.loss.joint_beta, cfg.loss.joint_gamma) == (0.0, None)


def test_lsg_loss_needs_relative_poses() -> None:
    with pytest.raises(ValueError, match="relative poses"):
        SeqRelocLoss()(_output(_random_poses(1, 3, 0), None), _random_poses(1, 3, 1))


def test_posenet_loss_is_mean_distance() -> None:
    gt, pred = _random_poses(2, 3, 0), _random_poses(2, 3, 1)
    terms = PoseNetLoss(beta=0.0, gamma=-3.0).double()(_output(pred, None), gt)
    torch.testing.assert_close(terms.total, _d(pred, gt, 0.0, -3.0).mean())


def test_mapnet_relative_term_uses_true_se3_relative_poses() -> None:
    gt, pred = _random_poses(2, 5, 0), _random_poses(2, 5, 1)
    loss = MapNetLoss(beta=0.0, gamma=-3.0).double()
    terms = loss(_output(pred, None), gt)
    rel = _d(consecutive_relative_poses(pred), consecutive_relative_poses(gt), 0.0, -3.0).mean()
    torch.testing.assert_close(terms.parts["L_rel"], rel)
    torch.testing.assert_close(terms.total, terms.parts["L_abs"] + rel)
    # A rigid change of world frame moves the absolute term but not the relative one.
    G = _random_poses(1, 1, 9)
    moved = loss(_output(compose(G, pred), None), compose(G, gt))
    torch.testing.assert_close(moved.parts["L_rel"], terms.parts["L_rel"])


def test_build_loss_covers_every_model() -> None:
    for name in MODEL_NAMES:
        assert isinstance(build_loss(name, LossConfig(beta=0.0, gamma=0.0), joint=False), nn.Module)
    with pytest.raises(ValueError, match="model: expected one of"):
        build_loss("vidloc", LossConfig(beta=0.0, gamma=0.0), joint=False)
    with pytest.raises(ValueError, match="mapnet predicts none"):
        build_loss("mapnet", LossConfig(beta=0.0, gamma=0.0), joint=True)


def test_removed_rotation_switches_are_refused_in_configs_and_read_from_old_runs() -> None:
    for key in ("joint_rotation", "absolute_rotation"):
        with pytest.raises(ConfigError, match=f"unknown key 'loss.{key}'"):
            config_from_dict({"loss": {key: "logq"}})
        old = {"loss": {key: "logq"}}  # a run saved before the switch was removed
        assert saved_config(old).loss == config_from_dict({}).loss
        with pytest.raises(ConfigError, match=f"trained with loss.{key}='relative'"):
            saved_config({"loss": {key: "relative"}}, "checkpoint old.pt")


@pytest.mark.parametrize("model", MODEL_NAMES)
def test_uncertainty_with_constant_scales_is_the_papers_loss(model: str) -> None:
    """Per-sample scales all equal to the initial (beta, gamma): the same loss, term by term."""
    beta, gamma = -1.5, 0.5
    joint = model == "lsg"
    pred, gt = _random_poses(2, 4, 0), _random_poses(2, 4, 1)
    vo = _random_poses(2, 3, 2) if joint else None
    pair = torch.tensor([beta, gamma], dtype=torch.float64)
    out = _output(pred, vo, pair.expand(2, 4, 2), pair.expand(2, 3, 2) if joint else None)
    paper = build_loss(model, LossConfig(beta=beta, gamma=gamma), joint=joint).double()(out, gt)
    ours = build_loss(
        model, LossConfig(beta=beta, gamma=gamma), joint=joint, uncertainty=True
    ).double()
    terms = ours(out, gt)
    assert set(terms.parts) == set(paper.parts)
    for name, value in paper.parts.items():
        torch.testing.assert_close(terms.parts[name], value)
    # the per-sample terms own no weights; L_joint and MapNet's L_rel keep theirs
    kept = {n.split(".")[0] for n, _ in ours.named_parameters()}
    assert kept == {"lsg": {"joint_distance"}, "mapnet": {"relative_distance"}}.get(model, set())


def test_uncertainty_loss_needs_scales() -> None:
    loss = build_loss("posenet", LossConfig(beta=0.0, gamma=0.0), joint=False, uncertainty=True)
    with pytest.raises(ValueError, match="predicts no log-scales"):
        loss(_output(_random_poses(1, 2, 0), None), _random_poses(1, 2, 1))
